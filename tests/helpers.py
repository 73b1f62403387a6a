"""Helpers the test files share (import them from here, not from conftest or from
another test file): the command line as a user runs it, run-directory clones,
Blender render jobs in both runtimes and synthetic disc images (renders are
checked against truth with prs_mocap.lab.render_check).

The repository root is on sys.path (pytest's rootdir, or PYTHONPATH), so
``tests.helpers``, ``blender.<module>`` and ``benchmarks.<module>`` import as
packages and no test edits sys.path; a blender/ module that imports its
siblings as Blender does (top-level) comes from :func:`blender_module`.
"""
from __future__ import annotations

import importlib
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np

from prs_mocap.lab.render_check import read_exr

ROOT = Path(__file__).resolve().parent.parent
# the masking capture, the lowest and highest Phase I poses and one tilted Phase II pose
CHAIN_CAPTURES = "mask,phase1.1,phase1.5,phase2.1.1"

# ------------------------------------------------------------------ the command line


def prs_mocap(*args: str, check: bool = True, **kw) -> subprocess.CompletedProcess:
    """Run the command line as a user would (same interpreter, repo root as cwd)."""
    return subprocess.run([sys.executable, "-m", "prs_mocap.cli", *args], cwd=ROOT, capture_output=True,
                          text=True, check=check, **kw)


def clone_run(src: Path, dst: Path, design_edit: dict | None = None) -> Path:
    """A second RUN sharing src's renders (symlink) with copies of its scene, design, plan,
    truth and jobs; ``design_edit`` ({section: {key: value}}) changes keys of design.toml,
    what the analysis side reads."""
    import tomllib

    from prs_mocap.rig.design import dump_toml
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


# ------------------------------------------------------------------ Blender render jobs

SCRIPT = os.path.join(ROOT, "blender", "render_job.py")
TINY = os.path.join(ROOT, "tests", "data", "tiny_job.json")
BLENDER = os.environ.get("PRS_BLENDER", shutil.which("blender") or "/usr/bin/blender")
RUNTIMES = ["bpy", "blender"]


def command(runtime, job_path):
    if runtime == "bpy":
        return [sys.executable, SCRIPT, job_path]
    return [BLENDER, "-b", "--factory-startup", "--python-exit-code", "1", "--python", SCRIPT, "--", job_path]


def run_job(runtime, job, workdir, name="job.json", check=True):
    os.makedirs(workdir, exist_ok=True)
    path = os.path.join(workdir, name)
    with open(path, "w") as f:
        json.dump(job, f)
    p = subprocess.run(command(runtime, path), capture_output=True, text=True, timeout=900)
    if check and p.returncode != 0:
        raise AssertionError("%s failed (%d):\n%s\n%s" % (runtime, p.returncode, p.stdout[-3000:], p.stderr[-3000:]))
    return p


def tiny_job(run_dir, **over):
    with open(TINY) as f:
        job = json.load(f)
    job["run_dir"] = str(run_dir)
    job.update(over)
    return job


def images(run_dir):
    """{(capture, camera): image} of every render below run_dir."""
    renders = os.path.join(run_dir, "renders")
    return {(cap, fn[:-4]): read_exr(os.path.join(renders, cap, fn))
            for cap in sorted(os.listdir(renders)) for fn in sorted(os.listdir(os.path.join(renders, cap)))}


def blender_module(name: str):
    """blender/<name>.py imported as Blender runs it: its siblings (cameras, exrmeta,
    ...) are top-level modules there, so blender/ goes on sys.path, appended (it
    never shadows a project module).  The one place the tests touch sys.path."""
    d = os.path.join(ROOT, "blender")
    if d not in sys.path:
        sys.path.append(d)
    return importlib.import_module(name)


# ------------------------------------------------------------------ synthetic images

def disc_image(centres, r=4.2, peak=0.7, W=659, H=493):
    """Radiance image (H, W) of anti-aliased discs of radius r px at pixel centres."""
    from prs_mocap.cameras.model import Camera
    from prs_mocap.reconstruction.synthetic import render_markers
    cam = Camera("c", W, H, [[1000, 0, 0], [0, 1000, 0], [0, 0, 1]])
    # extra_discs draws in pixels directly
    return render_markers(cam, np.zeros((0, 3)), extra_discs=[(x, y, r, peak) for x, y in centres])


def assert_planner_predicts_the_views_kept(run: Path) -> None:
    """The planner's visibility model (planning/marker_precision.py, with the reconstruction's
    hidden-view rule on the design's bodies) against the views the reconstruction kept:
    mean cameras per model marker (prs_mocap.calibration.ml.MODEL_BODIES) in the calibration
    captures within 20 %.  On six rendered runs (default scene seeds 2009, 11, 12, 13;
    planned vandriel2009 and as_built) it predicts 6-18 % more than the reconstruction
    keeps (which also drops views by flux and by their disagreement), 9-10 % on the two
    test chains; without the hidden views 7.2-7.5, 43-64 % more.  Prediction:
    RUN/results/prediction.json (reports/plan_section.py); kept: RUN/reconstruction."""
    from prs_mocap.calibration.ml import MODEL_BODIES
    from prs_mocap.calibration.observations import body_of, load_reconstruction
    from prs_mocap.reports.plan_section import prediction
    from prs_mocap.rig.design import load_run_design

    pred = prediction(run)["marker_precision"]["mean_views"]          # computed and kept when absent
    cal = [c.id for c in load_run_design(run).captures if c.kind != "validation"]
    obs = load_reconstruction([run / "reconstruction" / f"{c}.json" for c in cal])
    kept = float(np.mean([len(v[0]) for rec in obs.views.values() for lab, v in rec.items()
                          if body_of(lab) in MODEL_BODIES]))
    print(f"views per model marker: predicted {pred:.2f}, kept {kept:.2f}")
    assert abs(pred - kept) < 0.2 * kept, (pred, kept)


# ------------------------------------------------------------------ Dask processes

DASK = Path(sys.executable).parent / "dask"  # this environment's `dask` command


def free_port() -> int:
    """A TCP port of 127.0.0.1 that nothing listens on now."""
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class DaskProcesses:
    """`dask scheduler` and `dask worker` processes on 127.0.0.1 as a user starts them,
    each in its own process group (a worker's nanny, its worker process and the
    renderers the worker starts share one), logs in ``logs``.  :meth:`stop` ends every
    group that is left, SIGTERM first and SIGKILL after ``grace`` seconds; use it as a
    context manager so that a failing test stops them too."""

    def __init__(self, logs: Path, grace: float = 10.0):
        self.logs, self.grace = Path(logs), grace
        self.logs.mkdir(parents=True, exist_ok=True)
        self.procs: dict[str, subprocess.Popen] = {}

    def __enter__(self) -> DaskProcesses:
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    def _start(self, name: str, argv: list[str], cwd: Path | None = None,
               env: dict | None = None) -> subprocess.Popen:
        log = open(self.logs / f"{name}.log", "w")
        p = subprocess.Popen(argv, cwd=cwd or self.logs, env=env, stdout=log,
                             stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                             start_new_session=True)
        log.close()
        self.procs[name] = p
        return p

    def scheduler(self, name: str = "scheduler", timeout: float = 120.0) -> str:
        """Start a scheduler on free ports; its address once it accepts connections."""
        import socket
        import time

        port, dash = free_port(), free_port()
        p = self._start(name, [str(DASK), "scheduler", "--host", "127.0.0.1", "--port", str(port),
                               "--dashboard-address", f"127.0.0.1:{dash}"])
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            assert p.poll() is None, (self.logs / f"{name}.log").read_text()[-2000:]
            try:
                socket.create_connection(("127.0.0.1", port), timeout=1).close()
                return f"tcp://127.0.0.1:{port}"
            except OSError:
                time.sleep(0.2)
        raise TimeoutError(f"dask scheduler {name} not up after {timeout} s")

    def worker(self, address: str, name: str, nthreads: int = 1, python: str | None = None,
               prefix: tuple[str, ...] = (), env: dict | None = None) -> subprocess.Popen:
        """Start `dask worker ADDRESS --nthreads N --name NAME` (with ``python -m dask`` of
        another interpreter if given, behind ``prefix``, e.g. an unshare command)."""
        cmd = [python, "-m", "dask"] if python else [str(DASK)]
        local = self.logs / f"{name}-space"
        return self._start(name, [*prefix, *cmd, "worker", address, "--nthreads", str(nthreads),
                                  "--name", name, "--host", "127.0.0.1", "--no-dashboard",
                                  "--local-directory", str(local)], env=env)

    def kill(self, name: str, sig: int = 9) -> None:
        """Signal the whole process group of ``name`` (SIGKILL: a machine gone) and reap it."""
        import signal

        p = self.procs.pop(name)
        try:
            os.killpg(p.pid, sig)
        except ProcessLookupError:
            pass
        try:
            p.wait(timeout=self.grace)
        except subprocess.TimeoutExpired:
            pass
        try:  # what is left of the group (a renderer the leader did not stop)
            os.killpg(p.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        p.wait()

    def stop(self) -> None:
        import signal

        for name in reversed(list(self.procs)):
            self.kill(name, signal.SIGTERM)
