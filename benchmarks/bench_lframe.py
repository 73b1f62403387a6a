"""L-frame identification time against the number of stray points.

An L-frame of 5 markers (x arm 0, 160, 400 mm; y arm 110, 260 mm; 26 mm up; 0.2 mm
noise) among n seeded stray points in a 1 m box around it; identify_markers
(cameras/calibration/lframe.py, anchored distance-ratio search) against trying every
permutation (the factorial reference, also in tests/test_lframe_identification.py),
both timed in this one process, so the ratio holds however loaded the machine is.  The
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
from itertools import permutations

import numpy as np

from prs_mocap.cameras.calibration.lframe import _pd, identify_markers

# the L-frame's five markers (mm): x arm 0, 160, 400; y arm 110, 260; all 26 mm up
KNOWN = np.array([[0, 0, 26], [160, 0, 26], [400, 0, 26], [0, 110, 26], [0, 260, 26.0]])

STRAYS = [0, 2, 4, 6, 8, 10, 20, 40, 80, 120]
PERM_LIMIT_S = 20.0


def by_permutations(points, known, tol=0.02):
    """Every permutation of len(known) of the points: the reference (factorial).
    Returns the indices of the points that are known's markers, "no match" or
    "ambiguous"."""
    n = len(known)
    dk = _pd(known)
    iu = np.triu_indices(n, 1)
    dkn = dk[iu] / dk[iu].mean()
    dp = _pd(points)
    best, second, arg = np.inf, np.inf, None
    for perm in permutations(range(len(points)), n):
        d = dp[np.ix_(perm, perm)][iu]
        e = float(np.sqrt(np.mean((d / d.mean() - dkn) ** 2)))
        if e < best:
            best, second, arg = e, best, perm
        elif e < second:
            second = e
    if best > tol:
        return "no match"
    if second < 2 * best + 1e-3 and second < tol:
        return "ambiguous"
    return tuple(arg)


def scene(rng, n_strays, noise_mm=0.1):
    """The L-frame's points with noise plus n_strays uniform strays, shuffled;
    returns (points (P, 3) mm, indices of the L-frame's markers among them)."""
    pts = KNOWN + rng.normal(0, noise_mm, KNOWN.shape)
    strays = rng.uniform([-300, -400, 0], [700, 500, 400], (n_strays, 3))
    allp = np.concatenate([pts, strays])
    order = rng.permutation(len(allp))
    inv = np.argsort(order)
    return allp[order], inv[: len(KNOWN)]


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
