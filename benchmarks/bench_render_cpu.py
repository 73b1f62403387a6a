"""CPU cost of a study's renders: warm one-thread renderers of one or more blender/ trees.

    .venv/bin/python benchmarks/bench_render_cpu.py compare JOB.json --tree new=blender \
        --tree base=/tmp/base/blender [--repeat 2] [--out DIR]
    .venv/bin/python benchmarks/bench_render_cpu.py fit JOB.json [--out DIR]

JOB.json: a render job, e.g. STUDY/draw-0/jobs/study_manipulator_000.json of a study
(`prs-mocap study ... --draws 1`); its images go to DIR/<tree><rep>/renders.

compare: each tree's blender/render_server.py (THREADS 1, as in a study) renders the
job, the trees alternately (a busy machine inflates CPU time: compare within one
run), repeat times.  Per leg: the renderer's CPU seconds for the job, its wall time,
its threads' CPU seconds (the busiest four: Cycles, the main thread, an idle task
pool worker spinning) and a digest of every EXR written (equal digests: the same
bytes).

fit: this tree's renderer, with every Cycles call of the probe render timed in CPU
seconds of the process; per sample count, the least-squares cost of a call in
seconds = overhead + per pixel-sample * pixels * samples (render.py's
PROBE_OVERHEAD_PIXEL_SAMPLES and BAND_OVERHEAD_PIXEL_SAMPLES).
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent

# run inside the renderer's Python: every _render_crop timed in process CPU seconds
_FIT = """
import json, sys, time
sys.path.insert(0, {blender!r})
import render_server
render_server._import_bpy(1)
import render, render_job
render_server._fixed_threads(render, 1)
crop, rows = render._render_crop, []
def timed(scene, rect, n, *a):
    c0 = time.process_time()
    out = crop(scene, rect, n, *a)
    rows.append((n, (rect[1] - rect[0]) * (rect[3] - rect[2]), time.process_time() - c0))
    return out
render._render_crop = timed
render_job.main(["fit", {job!r}])
print("FIT " + json.dumps(rows))
"""


def _job_copy(job: Path, run: Path) -> Path:
    if run.exists():
        shutil.rmtree(run)
    run.mkdir(parents=True)
    path = run / "job.json"
    path.write_text(json.dumps(dict(json.loads(job.read_text()), run_dir=str(run))))
    return path


def _digest(run: Path) -> tuple[int, str]:
    h = hashlib.sha256()
    files = sorted((run / "renders").rglob("*.exr"))
    for f in files:
        h.update(f.read_bytes())
    return len(files), h.hexdigest()[:12]


def render_leg(blender_dir: Path, job_path: Path) -> dict:
    """One warm renderer of blender_dir (THREADS 1) renders job_path: its costs."""
    import psutil

    cmd = [sys.executable, str(blender_dir / "render_server.py"), "1"]
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    p = subprocess.Popen(
        cmd,
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        bufsize=1,
        env=env,
    )
    assert p.stdin is not None and p.stdout is not None
    for line in p.stdout:
        if line.startswith("render_server: ready"):
            break
    ps = psutil.Process(p.pid)
    c0, t0 = sum(ps.cpu_times()[:2]), time.perf_counter()
    p.stdin.write(f"{job_path}\n")
    p.stdin.flush()
    for line in p.stdout:
        if line.startswith("render_server: done"):
            code = int(line.split()[2])
            break
    out = {
        "code": code,
        "cpu_s": sum(ps.cpu_times()[:2]) - c0,
        "wall_s": time.perf_counter() - t0,
        "threads_cpu_s": sorted((t.user_time + t.system_time for t in ps.threads()), reverse=True)[
            :4
        ],
    }
    p.stdin.write("\n")
    p.stdin.close()
    p.wait()
    return out


def compare(job: Path, trees: dict[str, Path], repeat: int, out: Path) -> None:
    cpu: dict[str, list[float]] = {name: [] for name in trees}
    for rep in range(repeat):
        for name, blender_dir in trees.items():
            run = out / f"{name}{rep}"
            r = render_leg(blender_dir, _job_copy(job, run))
            n, digest = _digest(run)
            cpu[name].append(r["cpu_s"])
            print(
                f"{name} rep {rep}: CPU {r['cpu_s']:.2f} s, wall {r['wall_s']:.2f} s, {n} images "
                f"(exit {r['code']}), threads' CPU {[round(x, 1) for x in r['threads_cpu_s']]} s "
                f"(bpy import included), EXR digest {digest}",
                flush=True,
            )
    for name, v in cpu.items():
        print(f"{name}: CPU s per leg {[round(x, 2) for x in v]}, mean {np.mean(v):.2f}")


def fit(job: Path, out: Path) -> None:
    code = _FIT.format(blender=str(ROOT / "blender"), job=str(_job_copy(job, out / "fit")))
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    line = next(ln for ln in res.stdout.splitlines() if ln.startswith("FIT "))
    rows = np.array(json.loads(line[4:]), float)
    for n in np.unique(rows[:, 0]):
        r = rows[rows[:, 0] == n]
        A = np.c_[np.ones(len(r)), r[:, 1] * n]
        (a, b), *_ = np.linalg.lstsq(A, r[:, 2], rcond=None)
        per_call = f"= {a / b:.0f} pixel-samples per call" if b > 0 else "no fit"
        print(
            f"{int(n):3d} samples: {len(r)} calls, {r[:, 2].sum():.2f} CPU s: overhead "
            f"{a * 1e3:.1f} ms per call, {b * 1e6:.2f} us per pixel-sample ({per_call})"
        )


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    sub = ap.add_subparsers(dest="what", required=True)
    c = sub.add_parser("compare")
    c.add_argument("job", type=Path)
    c.add_argument("--tree", action="append", required=True, help="NAME=BLENDER_DIR")
    c.add_argument("--repeat", type=int, default=2)
    f = sub.add_parser("fit")
    f.add_argument("job", type=Path)
    for p in (c, f):
        p.add_argument("--out", type=Path, default=Path(tempfile.gettempdir()) / "bench_render_cpu")
    a = ap.parse_args()
    if a.what == "compare":
        trees = {k: Path(v).resolve() for k, v in (t.split("=", 1) for t in a.tree)}
        compare(a.job.resolve(), trees, a.repeat, a.out)
    else:
        fit(a.job.resolve(), a.out)


if __name__ == "__main__":
    main()
