"""L-frame identification time against the number of stray points (issue 17).

The default scene's L-frame (5 markers, 0.2 mm noise) among n seeded stray points
in a 1 m box around it; identify_markers (anchored distance-ratio search) against
trying every permutation (the implementation it replaced, the reference of
tests/test_lframe_identification.py), both timed in this one process, so the ratio
holds however loaded the machine is.  The permutation search is timed only while
it takes under PERM_LIMIT_S; beyond that its time is extrapolated from the count
of permutations (P! / (P - 5)!) and the measured cost per permutation.

    PYTHONPATH=. python benchmarks/bench_lframe.py
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
from prs_mocap.cameras.calibration.lframe import identify_markers  # noqa: E402
from tests.test_lframe_identification import KNOWN, by_permutations, scene  # noqa: E402

STRAYS = [0, 2, 4, 6, 8, 10, 20, 40, 80, 120]
PERM_LIMIT_S = 20.0


def best_of(fn, repeat: int) -> float:
    out = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        out = min(out, time.perf_counter() - t0)
    return out


def main() -> None:
    print(
        f"{'strays':>6} {'points':>6} {'permutations':>14} {'search ms':>10} {'permutations ms':>16} {'ratio':>9}  right"
    )
    per_perm = None
    for ns in STRAYS:
        rng = np.random.default_rng(ns)
        pts, truth = scene(rng, ns, noise_mm=0.2)
        P = len(pts)
        n_perm = math.perm(P, len(KNOWN))
        t_new = best_of(lambda: identify_markers(pts, KNOWN), 3)
        right = bool(np.array_equal(identify_markers(pts, KNOWN)[0], truth))
        if per_perm is None or n_perm * per_perm < PERM_LIMIT_S:
            t_old = best_of(lambda: by_permutations(pts, KNOWN), 1)
            per_perm = t_old / n_perm
            ref = by_permutations(pts, KNOWN)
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
