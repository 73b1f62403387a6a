"""Render stage: one Blender child against several (lab/render.py run_jobs).

Renders the same captures of a scene twice into fresh run folders, once with one
child (Cycles' own threads on every core) and once with ``render_processes()``
children (the captures split by split_job), in one process, and prints the wall
times, their ratio and whether every image is byte-identical.

    .venv/bin/python benchmarks/bench_render_parallel.py [SCENE] [--captures GLOBS]
        [--wand-frames N] [--out DIR]

Default: scenes/vandriel2009.toml, its Phase I captures and the mask, and 80
wand frames plus the L-frame (the two kinds of job `make run` renders: few large
manipulator regions, many tiny wand regions).
"""

from __future__ import annotations

import argparse
import hashlib
import os
import shutil
import time
from pathlib import Path

import prs_mocap.lab.render as render
from prs_mocap.lab.calibration_jobs import render_calibration
from prs_mocap.stages.render import render as render_manipulator

ROOT = Path(__file__).resolve().parent.parent


def _hashes(run: Path) -> dict[str, str]:
    return {
        str(p.relative_to(run)): hashlib.sha1(p.read_bytes()).hexdigest()
        for p in sorted((run / "renders").rglob("*.exr"))
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scene", nargs="?", default=str(ROOT / "scenes" / "vandriel2009.toml"))
    ap.add_argument("--captures", default="phase1.*,mask")
    ap.add_argument("--wand-frames", type=int, default=80)
    ap.add_argument("--out", type=Path, default=ROOT / "runs" / "bench_render_parallel")
    a = ap.parse_args()
    n_par = render.render_processes()
    legs = {}
    auto = render.render_processes
    try:
        for n in (1, n_par):
            render.render_processes = lambda n=n: n
            run = a.out / f"procs{n}"
            shutil.rmtree(run, ignore_errors=True)
            t0 = time.perf_counter()
            render_manipulator(a.scene, run, captures=a.captures)
            t1 = time.perf_counter()
            render_calibration(a.scene, run, frames=a.wand_frames)
            t2 = time.perf_counter()
            legs[n] = (t1 - t0, t2 - t1, _hashes(run))
    finally:
        render.render_processes = auto
    one, par = legs[1], legs[n_par]
    n_manipulator = sum(1 for k in one[2] if not k.startswith("renders/wand"))
    print(
        f"\nscene {a.scene}: captures {a.captures} ({n_manipulator} images), {a.wand_frames} "
        f"wand frames + L-frame; load average {os.getloadavg()[0]:.1f}"
    )
    print(f"{'':<22}{'1 child':>10}{f'{n_par} children':>14}{'ratio':>8}")
    for i, what in enumerate(("manipulator (s)", "wand + L-frame (s)")):
        print(f"{what:<22}{one[i]:10.1f}{par[i]:14.1f}{one[i] / par[i]:8.2f}")
    print(f"every image byte-identical: {one[2] == par[2]} ({len(one[2])} images)")
    return 0 if one[2] == par[2] else 1


if __name__ == "__main__":
    raise SystemExit(main())
