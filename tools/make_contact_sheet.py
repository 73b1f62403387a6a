"""Contact sheet of one capture's eight views for the README.

prs-mocap render scenes/vandriel2009.toml --out runs/sheet --captures phase2.1.1
.venv/bin/python docs/make_contact_sheet.py runs/sheet phase2.1.1
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from prs_mocap.reports.figures import contact_sheet  # noqa: E402
from prs_mocap.cameras.model import load_cameras  # noqa: E402
from prs_mocap.reconstruction.exr import read_render  # noqa: E402

run, capture = Path(sys.argv[1]), sys.argv[2]
names = [c.name for c in load_cameras(run / "truth" / "cameras.json")]
images = {n: read_render(run, capture, n) for n in names}
out = contact_sheet(
    images,
    Path(__file__).parent / "contact_sheet.png",
    f"scenes/vandriel2009.toml, capture {capture}: the eight IR views (sqrt scale)",
)
print(out)
