"""Pieces the benchmarks share: Blender render jobs in both runtimes and a package
folder as it was at a git revision (before/after timings in one run).  The check of
rendered centroids against the exact projection is prs_mocap.lab.render_check.

Not a benchmark (`make bench` runs benchmarks/bench_*.py only); a benchmark imports it
as ``from _common import ...`` (a script's own folder is on sys.path).
"""

from __future__ import annotations

import importlib
import importlib.util
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

from prs_mocap.lab.render import render_command

ROOT = Path(__file__).resolve().parents[1]
# the reconstruction before detect_blobs_many and the vectorised correspondence: the
# baseline of bench_reconstruction.py and bench_blobs_run.py
BASELINE_REV = "d6550b7"
BLENDER = os.environ.get("PRS_BLENDER", shutil.which("blender") or "/usr/bin/blender")
RUNTIMES = ("bpy", "blender")

# ------------------------------------------------------------------ Blender render jobs


def job_command(runtime: str, job_path: str) -> list[str]:
    """The argv that renders job_path in-process with bpy or with Blender's binary."""
    return render_command(Path(job_path), None if runtime == "bpy" else BLENDER)


def run_render_job(runtime: str, job: dict, workdir: str) -> subprocess.CompletedProcess:
    """Write job as workdir/job.json and render it; exits with the child's output tail
    when the render fails."""
    os.makedirs(workdir, exist_ok=True)
    path = os.path.join(workdir, "job.json")
    with open(path, "w") as f:
        json.dump(job, f)
    p = subprocess.run(job_command(runtime, path), capture_output=True, text=True)
    if p.returncode:
        raise SystemExit(f"{runtime} render failed:\n" + p.stdout[-2000:] + p.stderr[-2000:])
    return p


# ------------------------------------------------------------------ a package at a git revision


def load_baseline(
    rev: str, tmp: str, folder: str, modules: tuple[str, ...], deps: tuple[str, ...] = ("common",)
) -> dict:
    """Import the package folder ``folder`` (e.g. "reconstruction") as it was at git
    revision ``rev``, as the package ``<folder>_baseline`` materialised below tmp (its
    modules import each other relatively); returns {module: the imported module}.

    The folders ``deps`` it imports by their top-level names (``from common.errors
    import ...``, the layout of that revision) are materialised from the same revision
    and imported under those names (no top-level package of today's layout has them)."""
    for dep in deps:
        if dep not in sys.modules:
            _import_package(dep, _materialise(rev, dep, os.path.join(tmp, dep)))
    name = f"{folder}_baseline"
    _import_package(name, _materialise(rev, folder, os.path.join(tmp, name)))
    return {m: importlib.import_module(f"{name}.{m}") for m in modules}


def _materialise(rev: str, folder: str, dest: str) -> str:
    """Write every module of ``folder`` at ``rev`` into dest; returns dest."""
    os.makedirs(dest, exist_ok=True)
    names = _git("ls-tree", "--name-only", rev, f"{folder}/").split()
    for m in [os.path.basename(n)[:-3] for n in names if n.endswith(".py")]:
        with open(os.path.join(dest, f"{m}.py"), "w") as fh:
            fh.write(_git("show", f"{rev}:{folder}/{m}.py"))
    return dest


def _import_package(name: str, path: str):
    spec = importlib.util.spec_from_file_location(
        name, os.path.join(path, "__init__.py"), submodule_search_locations=[path]
    )
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


def _git(*args: str) -> str:
    return subprocess.run(
        ["git", "-C", str(ROOT), *args], check=True, capture_output=True, text=True
    ).stdout
