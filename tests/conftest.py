"""Shared fixtures: one small real render of the default scene, made once per session."""
from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import settings

# the same examples on every run: a CI failure must be reproducible, not luck
settings.register_profile("deterministic", derandomize=True, print_blob=True)
settings.load_profile("deterministic")

ROOT = Path(__file__).resolve().parent.parent
# the masking capture, the lowest and highest Phase I poses and one tilted Phase II pose
CHAIN_CAPTURES = "mask,phase1.1,phase1.5,phase2.1.1"


def prs_mocap(*args: str, check: bool = True, **kw) -> subprocess.CompletedProcess:
    """Run the command line as a user would (same interpreter, repo root as cwd)."""
    return subprocess.run([sys.executable, "-m", "pipeline.cli", *args], cwd=ROOT, capture_output=True,
                          text=True, check=check, **kw)


@pytest.fixture(scope="session")
def rendered_run(tmp_path_factory) -> Path:
    """RUN with a few captures of scenes/vandriel2009.toml rendered by the bpy module, all 8 cameras."""
    run = tmp_path_factory.mktemp("chain") / "run"
    p = prs_mocap("render", "scenes/vandriel2009.toml", "--out", str(run), "--captures", CHAIN_CAPTURES,
                  check=False)
    assert p.returncode == 0, p.stdout[-2000:] + p.stderr[-2000:]
    return run


def clone_run(src: Path, dst: Path, design_edit: dict | None = None) -> Path:
    """A second RUN sharing src's renders (symlink) with copies of its scene, design, plan,
    truth and jobs; ``design_edit`` ({section: {key: value}}) changes keys of design.toml,
    what the analysis side reads."""
    import tomllib

    from rig.design import dump_toml
    dst.mkdir(parents=True)
    os.symlink((src / "renders").resolve(), dst / "renders")
    for name in ("truth", "jobs", "cameras"):
        if (src / name).exists():
            shutil.copytree(src / name, dst / name)
    for name in ("scene.toml", "plan.json"):
        shutil.copy(src / name, dst / name)
    design = tomllib.loads((src / "design.toml").read_text())
    for sec, kv in (design_edit or {}).items():
        design[sec].update(kv)
    (dst / "design.toml").write_text(dump_toml(design))
    return dst
