"""L-frame marker identification among stray points (cameracal/lframe.identify_markers).

The search must give what trying every permutation gives (the reference below,
the old implementation) and stay polynomial in the number of strays: checked by
the number of candidate assignments it scores, not by a time (the timing is in
benchmarks/bench_lframe.py)."""
from __future__ import annotations

from itertools import permutations

import numpy as np
import pytest

from prs_mocap.cameras.calibration.lframe import LFrameError, _candidates, _pd, identify_markers

# a five-marker L-frame (x arm 0, 160, 400; y arm 110, 260; z 26), mm: the harder case
KNOWN = np.array([[0, 0, 26], [160, 0, 26], [400, 0, 26], [0, 110, 26], [0, 260, 26.0]])


def by_permutations(points, known, tol=0.02):
    """Every permutation of len(known) of the points: the reference (factorial)."""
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


def by_search(points, known):
    try:
        return tuple(int(i) for i in identify_markers(points, known)[0])
    except LFrameError as e:
        return "ambiguous" if "ambiguous" in str(e) else "no match"


def scene(rng, n_strays, noise_mm=0.1, scale=1.0, near=False):
    """L-frame points (scaled: a wrong wand length), plus strays, shuffled; returns (points, truth idx)."""
    pts = KNOWN * scale + rng.normal(0, noise_mm, KNOWN.shape)
    if near:      # strays close to the markers: near-misses of the distance pattern
        strays = KNOWN[rng.integers(0, len(KNOWN), n_strays)] * scale + rng.normal(0, 15, (n_strays, 3))
    else:
        strays = rng.uniform([-300, -400, 0], [700, 500, 400], (n_strays, 3))
    allp = np.concatenate([pts, strays])
    order = rng.permutation(len(allp))
    inv = np.argsort(order)
    return allp[order], inv[: len(KNOWN)]


def test_same_result_as_every_permutation():
    """300 seeded cases with 0..3 strays, noise 0.1..8 mm, scale 0.9..1.1, strays near the
    markers, and a square (a symmetric pattern: ambiguous): identical outcomes,
    including 'no match' and 'ambiguous'."""
    rng = np.random.default_rng(1)
    outcomes = {"match": 0, "no match": 0, "ambiguous": 0}
    for t in range(300):
        pts, _ = scene(rng, int(rng.integers(0, 4)), float(rng.choice([0.1, 2.0, 8.0])),
                       float(rng.uniform(0.9, 1.1)), near=t % 5 == 0)
        known = KNOWN
        if t % 7 == 0:
            known = np.array([[0, 0, 0], [100, 0, 0], [100, 100, 0], [0, 100, 0.0]])
            pts = np.concatenate([known, pts[:3]])
        ref, got = by_permutations(pts, known), by_search(pts, known)
        assert got == ref, (t, ref, got)
        outcomes[ref if isinstance(ref, str) else "match"] += 1
    assert min(outcomes.values()) >= 10, outcomes        # every outcome exercised


@pytest.mark.parametrize("n_strays", [10, 40, 120])
def test_many_strays_identified_with_few_candidates(n_strays):
    """Up to 120 strays (125! / 120! = 3e10 permutations): the right markers, and the
    search scores few candidate assignments (polynomial work: P^2 anchor pairs
    pruned to a handful), not a number that grows like the permutations."""
    rng = np.random.default_rng(n_strays)
    pts, truth = scene(rng, n_strays, noise_mm=0.2)
    idx, mismatch = identify_markers(pts, KNOWN)
    assert np.array_equal(idx, truth) and mismatch < 0.005
    cand, _ = _candidates(_pd(pts), _pd(KNOWN), 0.02)
    assert 1 <= len(cand) <= 20, len(cand)          # measured 1, 1, 7: chance near-fits only


def test_copy_of_the_lframe_among_strays_is_ambiguous():
    """A second L-frame-shaped reflective object: two assignments fit, which must be an
    error rather than a guess."""
    rng = np.random.default_rng(3)
    pts, _ = scene(rng, 20)
    R = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])
    pts = np.concatenate([pts, KNOWN @ R.T + [900.0, 300.0, 0.0]])
    with pytest.raises(LFrameError, match="ambiguous"):
        identify_markers(pts, KNOWN)


def test_too_few_points_and_no_match_are_named():
    with pytest.raises(LFrameError, match="4 markers reconstructed, 5 expected"):
        identify_markers(KNOWN[:4], KNOWN)
    rng = np.random.default_rng(4)
    with pytest.raises(LFrameError, match="no subset of the 30 reconstructed markers"):
        identify_markers(rng.uniform(-500, 500, (30, 3)), KNOWN)
