"""From rendered images of the default scene to labelled 3D markers (truth cameras)."""
from __future__ import annotations

import json

import numpy as np
import pytest

from prs_mocap.reports.evaluation import reconstruction_errors
from tests.helpers import clone_run, prs_mocap

pytestmark = pytest.mark.render          # every test here renders (or runs Blender)


_noise_free = {"sensor": {"noise": False, "frames": 2}}


@pytest.fixture(scope="module")
def clean_run(rendered_run, tmp_path_factory):
    run = clone_run(rendered_run, tmp_path_factory.mktemp("clean") / "run", _noise_free)
    prs_mocap("reconstruct", str(run), "--cameras", "truth")
    return run


@pytest.fixture(scope="module")
def noisy_run(rendered_run, tmp_path_factory):
    run = clone_run(rendered_run, tmp_path_factory.mktemp("noisy") / "run")
    prs_mocap("reconstruct", str(run), "--cameras", "truth")
    return run


def test_noise_free_markers_are_accurate_and_all_labelled(clean_run):
    ev = reconstruction_errors(clean_run)
    print(json.dumps({k: v for k, v in ev.items() if k != "captures"}))
    assert set(ev["captures"]) == {"phase1.1", "phase1.5", "phase2.1.1"}
    # issue targets: 0.03 mm RMS and 0.1 mm for any marker (0.03 mm is ~0.02 px at 2.2 m)
    assert ev["rms_mm"] <= 0.03
    assert ev["max_mm"] <= 0.1
    assert ev["misses"] == 0 and ev["mislabels"] == 0


def test_noisy_means_are_honest(noisy_run):
    """120-frame means within 3 sigma of truth (98 % of axes), normalised error RMS in [0.8, 1.25]."""
    z2, zs = [], []
    for cap in ("phase1.1", "phase1.5", "phase2.1.1"):
        rec = json.loads((noisy_run / "reconstruction" / f"{cap}.json").read_text())
        truth = json.loads((noisy_run / "truth" / "markers" / f"{cap}.json").read_text())["markers"]
        for lab, m in rec["markers"].items():
            e = np.asarray(m["xyz"]) - truth[lab]
            cov = np.asarray(m["cov"])
            z = np.linalg.solve(np.linalg.cholesky(cov), e)   # whitened error, 3 dof
            z2.append(z @ z / 3)
            zs += list(np.abs(e / np.sqrt(np.diag(cov))))
        sc = rec["scatter_mm"]["std_mean_mm"]
        # per-frame scatter of the order of the paper's +-0.2 mm (a 3-sigma half-range)
        assert 0.01 < max(sc) < 0.1
    nrms = float(np.sqrt(np.mean(z2)))
    zs = np.array(zs)
    print(f"normalised error RMS {nrms:.3f} over {len(z2)} markers, max |z| {zs.max():.2f}")
    # ~70 markers: the RMS of a chi2_3/3 statistic has a sampling spread of ~7 %, well inside [0.8, 1.25]
    assert 0.8 <= nrms <= 1.25
    # the means sit within 3 reported sigmas per axis: with ~216 axis errors an honest
    # Gaussian covariance puts ~0.6 of them beyond 3 sigma (P(none) = 56 %), so the
    # statement is a share (at most 2 %) plus no error beyond 4 sigma (P = 1.4 %).
    # Deterministic (seeded renders and frames): 1 of 216 beyond 3 here, max 3.6
    # (leg1.1 in phase1.1, a marker biased by 0.03 mm in every capture, views consistent)
    assert np.mean(zs > 3.0) <= 0.02
    assert zs.max() <= 4.0
