"""Photometric view test (reconstruction/flux.py) and the centroid weight floor."""
import numpy as np
import pytest

from prs_mocap.reconstruction.blobs import BlobConfig, detect_blobs
from prs_mocap.reconstruction.capture import ReconConfig, reconstruct_capture
from prs_mocap.reconstruction.flux import flux_outliers, window_flux
from prs_mocap.reconstruction.sensor import SensorModel
from prs_mocap.reconstruction.synthetic import camera_ring, random_markers, render_markers
from tests.helpers import disc_image


def _law(rng, C=8, P=20, gains=None, scatter=0.004):
    """Fluxes that follow flux = gain_c * b_p / (d^4 cos^3) with a multiplicative scatter."""
    d = rng.uniform(1800, 2800, (C, P))
    ct = rng.uniform(0.96, 1.0, (C, P))
    g = np.ones(C) if gains is None else np.asarray(gains)
    b = rng.uniform(0.8, 1.2, P)
    flux = g[:, None] * b[None, :] * 1e14 / (d ** 4 * ct ** 3) * np.exp(rng.normal(0, scatter, (C, P)))
    return flux, d, ct


def test_consistent_views_pass_and_camera_gains_are_absorbed():
    rng = np.random.default_rng(1)
    # cameras with strobes 30 % apart: the camera term of the median polish takes it
    flux, d, ct = _law(rng, gains=[1.0, 1.3, 0.8, 1.1, 0.9, 1.2, 1.0, 0.7])
    # 0.4 % scatter (the rendered scene's 0.44 %) against a 1.5 % gate: ~3.7 sigma
    assert flux_outliers(flux, d, ct, 0.015).sum() <= 1


def test_hidden_and_brightened_views_are_found():
    rng = np.random.default_rng(2)
    flux, d, ct = _law(rng)
    flux[3, 5] *= 0.95      # 5 % of the sphere hidden by a body
    flux[6, 11] *= 1.04     # a neighbour's light in the window
    flux[0, 7] *= 0.9
    flux[1, 7] *= 0.93      # two bad views of one marker: worst first, then the next
    odd = flux_outliers(flux, d, ct, 0.015)
    assert odd[3, 5] and odd[6, 11] and odd[0, 7] and odd[1, 7]
    assert odd.sum() <= 5    # at most one false alarm besides


def test_two_views_cannot_be_judged_and_missing_views_are_ignored():
    rng = np.random.default_rng(3)
    flux, d, ct = _law(rng, C=3, P=4)
    flux[2:, 0] = np.nan     # point 0 seen by two cameras
    flux[0, 0] *= 0.5
    flux[1, 1] *= 0.5        # point 1: three views, one bad
    odd = flux_outliers(flux, d, ct, 0.015)
    assert not odd[:, 0].any()
    assert odd[1, 1] and odd[:, 1].sum() == 1


def test_window_flux_sums_the_disc_and_skips_the_border():
    img = disc_image([(100.3, 200.7), (2.0, 100.0)], r=4.0, peak=0.6)
    f = window_flux(img, np.array([[100.3, 200.7], [2.0, 100.0]]), np.array([6.5, 6.5]))
    patch = img[190:212, 90:112].sum()
    assert f[0] == pytest.approx(patch, rel=1e-6)
    assert np.isnan(f[1])    # the window leaves the image


def test_weight_floor_zero_is_the_less_biased_centroid():
    """Anti-aliased discs: weights I - 0 over the dilated core beat I - 0.05.

    The floor cuts the faint rim unevenly with the pixel phase; with no floor the
    centroid of the 8x8-supersampled disc is within its own sampling grid error.
    """
    rng = np.random.default_rng(4)
    err = {0.0: [], 0.05: []}
    for _ in range(60):
        x, y, r = 100 + rng.uniform(0, 1), 100 + rng.uniform(0, 1), rng.uniform(3.0, 4.5)
        img = disc_image([(x, y)], r=r, peak=rng.uniform(0.3, 0.9))
        for wf in err:
            b = detect_blobs(img, BlobConfig(weight_floor=wf))
            err[wf].append(np.hypot(b.x[0] - x, b.y[0] - y))
    rms = {wf: float(np.sqrt(np.mean(np.square(e)))) for wf, e in err.items()}
    print(rms)
    assert BlobConfig().weight_floor == 0.0
    assert rms[0.0] < 0.7 * rms[0.05]


def _strobe_lit_images(cams, X):
    """render_markers with a strobe's 1/d^2 radiance per marker (its radius is f R / z)."""
    imgs = {}
    for c in cams:
        d = np.linalg.norm(X - c.center, axis=1)
        img = np.zeros((c.height, c.width), np.float32)
        for k in range(len(X)):
            img += render_markers(c, X[k:k + 1], peak=0.6 * (2000.0 / d[k]) ** 2)
        imgs[c.name] = img
    return imgs


def test_capture_drops_a_partly_hidden_view():
    """One camera sees a marker with a thin cap (beyond 0.8 r) cut off. The
    reprojection gate keeps that view (the point is 0.09 mm off); the flux test
    drops it, which leaves the point as good as the other seven views make it."""
    cams = camera_ring()
    X = random_markers(np.random.default_rng(5), 8, min_sep_mm=80)
    imgs = _strobe_lit_images(cams, X)
    cam = cams[2]
    u, v = cam.project(X[:1])[0]
    r = cam.K[0, 0] * 7.0 / cam.to_camera(X[:1])[0, 2]
    ys, xs = np.mgrid[0:cam.height, 0:cam.width]
    cut = ((xs - u) > 0.8 * r) & ((xs - u) ** 2 + (ys - v) ** 2 < (r + 2) ** 2)
    imgs[cam.name] = np.where(cut, 0, imgs[cam.name]).astype(np.float32)
    out = {}
    for tol in (0.015, 0.0):
        res = reconstruct_capture(imgs, cams, SensorModel(frames=20), seed=3, capture="t", cfg=ReconConfig(flux_tol=tol))
        j = int(np.argmin(np.linalg.norm(res.points - X[0], axis=1)))
        out[tol] = (float(np.linalg.norm(res.points[j] - X[0])), bool(res.tracks[j, 2] >= 0), res.warnings)
    print(out)
    (e_on, kept_on, w_on), (e_off, kept_off, _) = out[0.015], out[0.0]
    assert kept_off and not kept_on
    assert any("flux disagrees" in w for w in w_on)
    # measured 0.091 mm kept, 0.035 mm dropped (the 20-frame noise of 7 views)
    assert e_on < 0.5 * e_off
