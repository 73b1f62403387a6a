"""L-frame marker identification among stray points (cameracal/lframe.identify_markers).

The search must give what trying every permutation gives (the reference,
lframe.identify_by_permutations, the old implementation) and stay polynomial in
the number of strays: checked by the number of candidate assignments it scores,
not by a time (the timing is in benchmarks/bench_lframe.py)."""
from __future__ import annotations

import numpy as np
import pytest

from prs_mocap.cameras.calibration.lframe import (
    LFrameError,
    _candidates,
    _pd,
    identify_by_permutations,
    identify_markers,
)
from prs_mocap.reconstruction.synthetic import LFRAME5_MM, lframe_among_strays

KNOWN = LFRAME5_MM  # five markers, two on the y arm (mm): the harder case


def by_search(points, known):
    try:
        return tuple(int(i) for i in identify_markers(points, known)[0])
    except LFrameError as e:
        return "ambiguous" if "ambiguous" in str(e) else "no match"


def test_same_result_as_every_permutation():
    """300 seeded cases with 0..3 strays, noise 0.1..8 mm, scale 0.9..1.1, strays near the
    markers, and a square (a symmetric pattern: ambiguous): identical outcomes,
    including 'no match' and 'ambiguous'."""
    rng = np.random.default_rng(1)
    outcomes = {"match": 0, "no match": 0, "ambiguous": 0}
    for t in range(300):
        pts, _ = lframe_among_strays(rng, int(rng.integers(0, 4)), float(rng.choice([0.1, 2.0, 8.0])),
                                     float(rng.uniform(0.9, 1.1)), near=t % 5 == 0)
        known = KNOWN
        if t % 7 == 0:
            known = np.array([[0, 0, 0], [100, 0, 0], [100, 100, 0], [0, 100, 0.0]])
            pts = np.concatenate([known, pts[:3]])
        ref, got = identify_by_permutations(pts, known), by_search(pts, known)
        assert got == ref, (t, ref, got)
        outcomes[ref if isinstance(ref, str) else "match"] += 1
    assert min(outcomes.values()) >= 10, outcomes        # every outcome exercised


@pytest.mark.parametrize("n_strays", [10, 40, 120])
def test_many_strays_identified_with_few_candidates(n_strays):
    """Up to 120 strays (125! / 120! = 3e10 permutations): the right markers, and the
    search scores few candidate assignments (polynomial work: P^2 anchor pairs
    pruned to a handful), not a number that grows like the permutations."""
    rng = np.random.default_rng(n_strays)
    pts, truth = lframe_among_strays(rng, n_strays, noise_mm=0.2)
    idx, mismatch = identify_markers(pts, KNOWN)
    assert np.array_equal(idx, truth) and mismatch < 0.005
    cand, _ = _candidates(_pd(pts), _pd(KNOWN), 0.02)
    assert 1 <= len(cand) <= 20, len(cand)          # measured 1, 1, 7: chance near-fits only


def test_copy_of_the_lframe_among_strays_is_ambiguous():
    """A second L-frame-shaped reflective object: two assignments fit, which must be an
    error rather than a guess."""
    rng = np.random.default_rng(3)
    pts, _ = lframe_among_strays(rng, 20)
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
