"""Honest standard errors over draws: the as-built image chain repeated over seeds.

Each draw is a whole `prs-mocap run` of the scene with its seed replaced by
seed + k (`prs-mocap study`, dask.distributed), so it renders another build,
another camera system, another gluing and another sensor noise.  For every
draw the ML fit's error / standard error of each first-order parameter
(reports/evaluation.py normalised_errors) is collected; printed per parameter
group: the RMS of z over draws and parameters (1 for honest SEs; the target
band is 0.7-1.4), the largest |z|, and the true-pose validation after
calibration.

    .venv/bin/python benchmarks/bench_normalised_errors.py [SCENE] [--draws 3] [--out DIR]
        [--workers 2]

Default: tests/data/as_built_mini.toml (all of as_built's tolerances, a small
plan), 3 draws, into runs/bench_normalised_errors (resumable: a rerun only
does what is missing).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import sys
from pathlib import Path

import numpy as np

from prs_mocap.studies.study import run_study

ROOT = Path(__file__).resolve().parent.parent

GROUPS = ("s_p", "s_r", "A", "S", "l", "r_p")


def group_of(name: str) -> str:
    return re.match(r"[a-zA-Z_]+?(?=\[|$)", name).group(0)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scene", nargs="?", default=str(ROOT / "tests" / "data" / "as_built_mini.toml"))
    ap.add_argument("--draws", type=int, default=3)
    ap.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1))
    ap.add_argument("--out", type=Path, default=ROOT / "runs" / "bench_normalised_errors")
    a = ap.parse_args()
    run_study(a.scene, a.out, a.draws, workers=a.workers)
    z: dict[str, list[float]] = {g: [] for g in GROUPS}
    per_draw = []
    for k in range(a.draws):
        ev_path = a.out / f"draw-{k}" / "results" / "evaluation.json"
        if not ev_path.exists():
            print(f"draw {k}: no evaluation ({ev_path}); see STUDY/study.json for its reason")
            continue
        ev = json.loads(ev_path.read_text())
        ml = ev["calibration"]["ml"]
        ne = ml["normalised_error"]
        for name, v in ne["per_parameter"].items():
            z[group_of(name)].append(v)
        vt = ml.get("validation_truth", {}).get("calibrated", {})
        per_draw.append(
            (
                k,
                ne["rms"],
                ne["max_abs"],
                ne["worst"],
                vt.get("position_rms_mm"),
                vt.get("orientation_rms_deg"),
            )
        )
    print(f"{a.scene}: {len(per_draw)} draws")
    print(f"{'draw':>4} {'z RMS':>7} {'max |z|':>8} {'worst':>10} {'pose mm':>8} {'pose deg':>9}")
    for k, r, m, w, p, o in per_draw:
        pose = f"{p if p is None else f'{p:8.4f}'} {o if o is None else f'{o:9.5f}'}"
        print(f"{k:>4} {r:7.3f} {m:8.3f} {w:>10} {pose}")
    print(f"{'group':>6} {'n':>4} {'z RMS':>7} {'max |z|':>8}")
    allz = []
    for g in GROUPS:
        v = np.asarray(z[g])
        allz += v.tolist()
        if v.size:
            print(f"{g:>6} {v.size:4d} {np.sqrt(np.mean(v**2)):7.3f} {np.abs(v).max():8.3f}")
    v = np.asarray(allz)
    if v.size:
        print(f"{'all':>6} {v.size:4d} {np.sqrt(np.mean(v**2)):7.3f} {np.abs(v).max():8.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
