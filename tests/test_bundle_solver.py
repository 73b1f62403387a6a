"""The bundle adjustment's solver (cameras/calibration/lm.py, analytic Jacobian, Schur steps)
against scipy's least_squares (finite differences, LSMR), the solver it replaced:
the same minimum of the same robust cost on the same observations."""
from __future__ import annotations

import numpy as np
import pytest

from prs_mocap.cameras.calibration.bundle import StaticObs, WandObs, bundle_adjust
from prs_mocap.cameras.model import Camera
from prs_mocap.rig.calibration_objects import lframe, wand_wave
from tests.test_camera_calibration import SCENE, true_cameras
from prs_mocap.rig.scene import load_scene


def _problem(seed: int = 4, frames: int = 120, sigma: float = 0.05, static: bool = True):
    """Cameras off the truth by a little (a later bundle's start), the wand's true
    poses moved a little, noisy observations of every marker inside the image."""
    scene = load_scene(SCENE)
    truth = true_cameras(scene)
    rng = np.random.default_rng(seed)
    wave = wand_wave(scene, frames)
    X = wave.markers                                   # (F, 2, 3)
    cam, frm, mk, uv = [], [], [], []
    for c, cm in enumerate(truth):
        p = cm.project(X.reshape(-1, 3)).reshape(-1, 2, 2) + rng.normal(0, sigma, (len(X), 2, 2))
        ok = np.all(cm.in_image(p.reshape(-1, 2), 5).reshape(-1, 2), 1)
        for f in np.flatnonzero(ok):
            for m in (0, 1):
                cam.append(c), frm.append(f), mk.append(m), uv.append(p[f, m])
    uv = np.array(uv)
    uv[::97] += 2.0                                    # a few outliers for the robust loss
    obs = WandObs(np.array(cam), np.array(frm), np.array(mk), uv)
    start = []
    for cm in truth:
        K = cm.K.copy()
        K[0, 0] *= 1.002
        K[1, 2] += 0.5
        start.append(Camera(cm.name, cm.width, cm.height, K, [0.0, 0, 0, 0, 0], cm.R, cm.t + rng.normal(0, 0.5, 3)))
    start[0] = Camera(truth[0].name, truth[0].width, truth[0].height, truth[0].K, [0.0, 0, 0, 0, 0],
                      truth[0].R, truth[0].t)
    cen = X.mean(1) + rng.normal(0, 0.3, (len(X), 3))
    d = X[:, 0] - X[:, 1]
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    st = None
    if static:
        lf = lframe(scene)
        sc, smk, suv = [], [], []
        for c, cm in enumerate(truth):
            p = cm.project(lf.world) + rng.normal(0, 0.005, (len(lf.world), 2))
            for m in range(len(lf.world)):
                sc.append(c), smk.append(m), suv.append(p[m])
        st = StaticObs(lf.world, np.array(sc), np.array(smk), np.array(suv), np.array([0.0, 0.0, 1e-3]),
                       np.array([0.5, -0.3, 0.2]), weight=4.5)
    return start, obs, cen, d, scene.wand.length_mm, st


@pytest.mark.parametrize("static", [False, True])
def test_lm_reaches_the_minimum_of_least_squares(static):
    start, obs, cen, d, L, st = _problem(static=static)
    kw = dict(fixed=0, f_scale_px=0.1, max_nfev=100, static=st, fix_k2=True)
    lm = bundle_adjust(start, obs, cen, d, L, solver="lm", **kw)
    trf = bundle_adjust(start, obs, cen, d, L, solver="trf", **kw)
    # both stop at ftol = 1e-12 of the cost: the costs agree to ~1e-10 relative and the
    # parameters to the flat directions' ~1e-5 (measured on the default run's bundles:
    # centres 2.6e-5 mm, K 8e-6 px, k1 4e-9), far below the calibration's errors (0.1-0.5 mm)
    assert lm.cost == pytest.approx(trf.cost, rel=1e-9)
    for a, b in zip(lm.cameras, trf.cameras):
        assert np.linalg.norm(a.center - b.center) < 1e-3
        assert np.abs(a.R - b.R).max() < 1e-7
        assert np.abs(a.K - b.K).max() < 1e-3
        assert abs(a.dist[0] - b.dist[0]) < 1e-6 and a.dist[1] == 0.0
    assert np.abs(lm.centres - trf.centres).max() < 1e-3
    if static:
        assert np.abs(lm.static_R - trf.static_R).max() < 1e-7
        assert np.abs(lm.static_t - trf.static_t).max() < 1e-3
    # a wrong Jacobian still converges, slowly: from this start the analytic one takes
    # ~10 evaluations (Gauss-Newton near a minimum)
    assert lm.nfev <= 30 and lm.status.startswith("ftol")


def test_views_used_do_not_depend_on_the_first_bundles_stop():
    """The outlier gate decides the views at a converged minimum: stopping the first
    (far-start) bundle early or late gives the same views and the same cameras.  Some
    views are a few px off (a merged blob), some far off (a stray), most 0.03 px."""
    from prs_mocap.cameras.calibration.wand import WandCalConfig, calibrate_wand
    from tests.test_camera_calibration import nominal, observe

    scene = load_scene(SCENE)
    truth = true_cameras(scene)
    rng = np.random.default_rng(7)
    uv = observe(truth, wand_wave(scene, 200).markers, 0.03, rng)
    c, f = np.nonzero(np.isfinite(uv[:, :, 0, 0]))
    pick = rng.choice(c.size, 40, replace=False)
    uv[c[pick[:30]], f[pick[:30]], 0] += rng.normal(0, 2.0, (30, 2))      # merged blobs
    uv[c[pick[30:]], f[pick[30:]], 1] += rng.normal(0, 40.0, (10, 2))     # strays
    # first_ftol 0.3 stops the first bundle after a step or two, views still px off: a
    # gate kept from there (no view back) loses 21 of these 1081 views
    out = [calibrate_wand(nominal(scene), uv, scene.wand.length_mm, WandCalConfig(first_ftol=t))
           for t in (0.3, 1e-2, 1e-6)]
    used = [np.isfinite(o.uv[:, :, 0, 0]) for o in out]
    for o, u in zip(out[1:], used[1:]):
        assert np.array_equal(u, used[0])
        for a, b in zip(o.cameras, out[0].cameras):
            # the later rounds converge to 1e-8 of the cost: the same minimum to ~1e-4 mm
            assert np.linalg.norm(a.center - b.center) < 1e-3
            assert np.abs(a.K - b.K).max() < 1e-3
