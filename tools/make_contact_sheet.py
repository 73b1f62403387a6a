"""Contact sheet of one capture's eight views for the README (docs/contact_sheet.png).

    .venv/bin/prs-mocap render scenes/vandriel2009.toml --out runs/sheet --captures phase2.1.1
    .venv/bin/python tools/make_contact_sheet.py runs/sheet phase2.1.1

The renders' values on a square-root scale, one panel per camera of RUN/truth/cameras.json.
"""

import sys
from pathlib import Path

from prs_mocap.cameras.model import load_cameras
from prs_mocap.reconstruction.exr import read_render
from prs_mocap.reports.figures import contact_sheet

OUT = Path(__file__).resolve().parents[1] / "docs" / "contact_sheet.png"


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if len(argv) != 2:
        print(__doc__)
        return 2
    run, capture = Path(argv[0]), argv[1]
    names = [c.name for c in load_cameras(run / "truth" / "cameras.json")]
    images = {n: read_render(run, capture, n) for n in names}
    title = f"scenes/vandriel2009.toml, capture {capture}: the eight IR views (sqrt scale)"
    print(contact_sheet(images, OUT, title))
    return 0


if __name__ == "__main__":
    sys.exit(main())
