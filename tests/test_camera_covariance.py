"""The calibrated cameras' covariance (cameras/calibration/covariance.py) against Monte Carlo truth.

Synthetic wand waves and L-frames of the default scene, seen through true
cameras whose intrinsics differ from the nominal lens, with Gaussian centroid
noise; the full calibrate path starts from the nominal intrinsics.  Over
several noise draws the errors of the world-frame camera parameters, divided
by the standard errors the bundle predicts, must scatter like N(0, 1): that is
what "honest standard errors" means, and what the kinematic calibration's
camera term (calibration/camera_term.py) relies on.
"""
from __future__ import annotations

import numpy as np
import pytest

from prs_mocap.cameras.calibration.covariance import bundle_camera_covariance
from prs_mocap.cameras.calibration.wand import WandCalConfig, calibrate_cameras
from prs_mocap.cameras.covariance_file import CameraCovariance, N_CAM
from prs_mocap.rig.calibration_objects import lframe, wand_wave

from tests.test_camera_calibration import nominal, observe, scene, true_cameras  # noqa: F401  (fixture)

SIGMA_PX = 0.03       # per-frame centroid noise of the sensor model
FRAMES = 120
DRAWS = 8


def _draw(scene, seed: int):
    truth = true_cameras(scene)
    rng = np.random.default_rng(seed)
    wave = wand_wave(scene, FRAMES)
    uv = observe(truth, wave.markers, SIGMA_PX, rng)
    cfg = WandCalConfig(held_out_every=0)
    W = lframe(scene).world
    # the L-frame's mean centroids with the noise the bundle weights them by
    lf = [cam.project(W) + rng.normal(0, cfg.lframe_sigma_px, (len(W), 2)) for cam in truth]
    cal = calibrate_cameras(nominal(scene), uv, scene.wand.length_mm, lf, W, cfg)
    return cal, truth


@pytest.fixture(scope="module")
def draws(scene):
    return [_draw(scene, 100 + k) for k in range(DRAWS)]


def test_standard_errors_cover_the_camera_errors(draws):
    """z = (estimate - truth) / SE over the 96 world-frame camera parameters of 8 noise
    draws (768 values): RMS within 0.75-1.33 (for N(0, 1) the RMS of 768 values,
    correlated within a draw, scatters by ~0.1; a covariance that missed the world
    frame's or the wand poses' share would be off by far more: the markers-only
    figure of the kinematic calibration was 3x too small), and none beyond 4.5."""
    z = []
    for cal, truth in draws:
        cov = bundle_camera_covariance(cal.bundle)
        assert cov.frame == "world"
        se = np.sqrt(np.diag(cov.matrix))
        est = np.concatenate([c.to_params() for c in cal.cameras])
        tru = np.concatenate([c.to_params() for c in truth])
        keep = se > 0                                            # k2 held at zero has no SE
        z.append((est - tru)[keep] / se[keep])
    z = np.concatenate(z)
    rms = float(np.sqrt(np.mean(z ** 2)))
    print(f"camera parameters over {DRAWS} draws: normalised RMS {rms:.3f}, max {np.abs(z).max():.2f} ({z.size} values)")
    assert 0.75 < rms < 1.33, rms
    assert np.abs(z).max() < 4.5, np.abs(z).max()


def test_covariance_file_round_trip(draws, tmp_path):
    cal, _ = draws[0]
    cov = bundle_camera_covariance(cal.bundle)
    p = tmp_path / "covariance.json"
    cov.save(p)
    back = CameraCovariance.load(p)
    assert back.names == cov.names and back.frame == cov.frame
    np.testing.assert_array_equal(back.matrix, cov.matrix)
    assert back.matrix.shape == (N_CAM * len(cal.cameras),) * 2
    p.write_text(p.read_text()[:-200])                          # a half-written file
    with pytest.raises(Exception, match="covariance.json"):
        CameraCovariance.load(p)
