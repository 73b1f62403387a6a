"""`pip install .` without the render extra: every module outside prs_mocap.blender imports
without bpy, and a render asked of the bpy route is a one-line error saying what to do."""
import subprocess
import sys

from tests.helpers import ROOT

# `import bpy` fails in the child as it does where bpy is not installed
NO_BPY = "import sys; sys.modules['bpy'] = None\n"

IMPORT_ALL = NO_BPY + """
import importlib, pkgutil, tomllib
packages = tomllib.load(open("pyproject.toml", "rb"))["tool"]["setuptools"]["packages"]
names = []
for pkg in packages:
    if pkg != "prs_mocap.blender":                      # the scripts that run inside Blender
        for m in pkgutil.iter_modules(importlib.import_module(pkg).__path__, pkg + "."):
            importlib.import_module(m.name)
            names.append(m.name)
print(len(names))
"""

RENDER = NO_BPY + """
from prs_mocap.cli import main
sys.exit(main(sys.argv[1:]))
"""


def test_every_analysis_module_imports_without_bpy():
    p = subprocess.run([sys.executable, "-c", IMPORT_ALL], cwd=ROOT, capture_output=True, text=True)
    assert p.returncode == 0, p.stderr[-3000:]
    assert int(p.stdout) >= 80         # every module of the package but blender/'s (89 now)


def test_render_without_bpy_says_install_the_extra_or_pass_blender(tmp_path):
    argv = ["render", "tests/data/mini.toml", "--out", str(tmp_path / "run"), "--captures",
            "phase1.1", "--cameras", "cam1"]
    p = subprocess.run([sys.executable, "-c", RENDER, *argv], cwd=ROOT, capture_output=True,
                       text=True)
    assert p.returncode == 2, p.stderr[-3000:]
    (line,) = p.stderr.strip().splitlines()
    assert line.startswith("prs-mocap render: error: no bpy module in ")
    assert "pip install 'prs-mocap[render]'" in line and "--blender PATH" in line
