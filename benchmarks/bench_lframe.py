"""L-frame identification time against the number of stray points.

An L-frame of 5 markers (x arm 0, 160, 400 mm; y arm 110, 260 mm; 26 mm up; 0.2 mm
noise) among n seeded stray points in a 1 m box around it; identify_markers
(cameras/calibration/lframe.py, anchored distance-ratio search) against trying every
permutation (the factorial reference, lframe.identify_by_permutations), both timed
in this one process, so the ratio holds however loaded the machine is.  The
permutation search is timed only while it takes under PERM_LIMIT_S; beyond that its
time is extrapolated from the count of permutations (P! / (P - 5)!) and the measured
cost per permutation.  Prints per stray count the search and permutation times (ms),
their ratio and whether both found the true markers.

    .venv/bin/python benchmarks/bench_lframe.py
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from prs_mocap.cameras.calibration.lframe import identify_by_permutations, identify_markers
from prs_mocap.reconstruction.synthetic import LFRAME5_MM, lframe_among_strays

STRAYS = [0, 2, 4, 6, 8, 10, 20, 40, 80, 120]
PERM_LIMIT_S = 20.0


def best_of(fn, repeat: int) -> float:
    out = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        out = min(out, time.perf_counter() - t0)
    return out


def main(argv: list[str] | None = None) -> None:
    argparse.ArgumentParser(description=__doc__.splitlines()[0]).parse_args(argv)
    print(
        f"{'strays':>6} {'points':>6} {'permutations':>14} {'search ms':>10} "
        f"{'permutations ms':>16} {'ratio':>9}  right"
    )
    per_perm = None
    for ns in STRAYS:
        rng = np.random.default_rng(ns)
        pts, truth = lframe_among_strays(rng, ns, noise_mm=0.2)
        P = len(pts)
        n_perm = math.perm(P, len(LFRAME5_MM))
        t_new = best_of(lambda: identify_markers(pts, LFRAME5_MM), 3)
        right = bool(np.array_equal(identify_markers(pts, LFRAME5_MM)[0], truth))
        if per_perm is None or n_perm * per_perm < PERM_LIMIT_S:
            t_old = best_of(lambda: identify_by_permutations(pts, LFRAME5_MM), 1)
            per_perm = t_old / n_perm
            ref = identify_by_permutations(pts, LFRAME5_MM)
            right &= ref == tuple(int(i) for i in truth)
            old_s = f"{1e3 * t_old:16.1f}"
        else:
            t_old = n_perm * per_perm
            old_s = f"{1e3 * t_old:15.3g}~"
        print(
            f"{ns:6d} {P:6d} {n_perm:14d} {1e3 * t_new:10.2f} {old_s} {t_old / t_new:9.3g}  {right}"
        )
    print("~: extrapolated from the measured cost per permutation")


if __name__ == "__main__":
    main()
