"""ML identification on the as-built manipulator: accuracy vs its own standard errors, validation.

Calibration data: Phase I + II captures with isotropic Gaussian marker noise
(sigma per coordinate, covariances sigma^2 I given to the fit).  Validation
captures are exact (noise-free) so that the pose error measures the model,
not the measurement noise of the validation markers themselves.
"""
from __future__ import annotations

import numpy as np
import pytest

from prs_mocap.calibration import calibrate, evaluate
from prs_mocap.calibration.ml import flatten_params, key_names, setup_problem
from prs_mocap.calibration.model import N_KIN
from prs_mocap.calibration.plan_checks import check_plan
from prs_mocap.calibration.simulate import exact_marker_array, simulate_observations
from prs_mocap.rig.bodies import body_transforms
from prs_mocap.rig.as_built import as_built_geometry
from prs_mocap.rig.geometry import design_geometry
from prs_mocap.rig.kinematics import forward
from prs_mocap.rig.markers import marker_set
from prs_mocap.rig.scene import load_scene
from prs_mocap.rig.schedules import manipulator_captures
from prs_mocap.rig.truth import truth_parameters
from prs_mocap.calibration.api import gauge_q_offset


@pytest.fixture(scope="module")
def built():
    scene = load_scene("scenes/as_built.toml")
    design = design_geometry(scene)
    geom = as_built_geometry(scene)
    caps = manipulator_captures(scene, design)
    exact = exact_marker_array(scene, geom, caps)
    return scene, design, geom, caps, exact


def _noisy(built, sigma, seed):
    scene, design, geom, caps, exact = built
    obs = simulate_observations(scene, geom, caps, sigma=sigma, rng=seed, exact=exact)
    clean = simulate_observations(scene, geom, caps, exact=exact)
    for c in caps:
        if c.kind == "validation":
            obs.markers[c.id] = clean.markers[c.id]
            obs.cov[c.id] = {k: np.eye(3) * sigma ** 2 for k in clean.markers[c.id]}
    return obs


def test_model_matches_rig_bodies(built):
    """The vectorised prediction equals prs_mocap.rig.bodies + prs_mocap.rig.markers at the truth (1e-9 mm: numerics)."""
    scene, design, geom, caps, exact = built
    obs = simulate_observations(scene, geom, caps, exact=exact)
    plan = check_plan(caps, obs)
    prob, _ = setup_problem(obs, plan, design, start=geom)
    ms = marker_set(scene, geom)
    th = prob.th0.copy()
    for n, lab in enumerate(prob.model.layout.labels):
        th[N_KIN + 3 * n:N_KIN + 3 * n + 3] = ms.local[ms.labels.index(lab)]
    R, p = prob.solve_poses(th)
    X, g, _ = prob.model.predict(th, R, p, prob.q)
    assert np.abs(g).max() < 1e-9
    for k, c in enumerate(plan.calibration_captures):
        W = ms.world(body_transforms(geom, c.q, forward(geom, c.q, check=False)))
        for n, lab in enumerate(prob.model.layout.labels):
            assert np.abs(X[k, n] - W[ms.labels.index(lab)]).max() < 1e-9


def test_jacobian_matches_finite_differences(built):
    """Implicit-function Jacobian vs central differences of the full residual (incl. kinematics)."""
    scene, design, geom, caps, exact = built
    obs = _noisy(built, 0.1, 5)
    prob, _ = setup_problem(obs, check_plan(caps, obs), design)
    z = prob.th0[prob.free]
    J = prob.jacobian(z)
    for k in range(0, len(z), 7):
        h = 1e-5
        e = np.zeros_like(z)
        e[k] = h
        fd = (prob.residuals(z + e) - prob.residuals(z - e)) / (2 * h)
        # whitened units (residual / sigma): 1e-4 relative to the column is FD noise, not error
        assert np.abs(fd - J[:, k]).max() <= 1e-4 * max(np.abs(J[:, k]).max(), 1.0)


def test_exact_as_built_recovered(built):
    """Noise-free as-built data: the ML model is the true model, so every key to <1e-6."""
    scene, design, geom, caps, exact = built
    obs = simulate_observations(scene, geom, caps, exact=exact)
    res = calibrate("ml", obs, caps, scene)
    truth = truth_parameters(geom)
    err = np.abs(flatten_params(res) - np.concatenate([flatten_params(truth)[:-3],
                                                        gauge_q_offset(truth, res["model"]["design_rail_origin"])]))
    assert err.max() < 1e-6


@pytest.fixture(scope="module")
def noisy_fit(built):
    scene, design, geom, caps, exact = built
    obs = _noisy(built, 0.1, 11)
    res = calibrate("ml", obs, caps, scene)
    return res, truth_parameters(geom)


def test_errors_consistent_with_standard_errors(noisy_fit):
    """Normalised errors z = (estimate - truth) / SE over the 45 keys (A_y, s_r1_y-like zero-SE keys dropped).

    One realisation: z should look standard normal.  Tolerances: the mean of
    z^2 of ~40 correlated keys within [0.2, 3] and no |z| > 4 (a 4-sigma outlier
    among 40 has probability < 0.3%)."""
    res, truth = noisy_fit
    t = flatten_params(truth)
    t[-3:] = gauge_q_offset(truth, res["model"]["design_rail_origin"])
    e = flatten_params(res) - t
    se = flatten_params(res["standard_errors"])
    ok = se > 1e-9
    z = e[ok] / se[ok]
    assert ok.sum() >= 38
    assert 0.2 < np.mean(z ** 2) < 3.0, dict(zip(np.array(key_names())[ok], z.round(2)))
    assert np.abs(z).max() < 4.0
    assert 0.14 < res["residual_rms_mm"] < 0.19     # sqrt(3) * 0.1 * sqrt((n - p) / n) ~ 0.167


def test_validation_sigma_0p1(noisy_fit):
    """sigma = 0.1 mm per capture: calibrated pose error within 0.05 mm RMS, ~40x better than nominal.

    Orientation: three platform markers ~60 mm apart, 20 captures: the template
    and pose prediction carry ~sigma sqrt(p/n) ~ 0.04 mm, i.e. ~0.04 deg, so
    0.005 deg is not attainable at this noise (see the 120-frame test below).
    Recorded (seed 11): nominal ~1.8 mm / ~1.9 deg RMS, calibrated ~0.04 mm / ~0.04 deg."""
    res, _ = noisy_fit
    v = res["validation"]
    assert v["calibrated"]["position_mm"]["rms"] <= 0.05
    assert v["calibrated"]["orientation_deg"]["rms"] <= 0.08
    assert v["nominal"]["position_mm"]["rms"] > 1.0
    assert v["nominal"]["position_mm"]["rms"] > 20 * v["calibrated"]["position_mm"]["rms"]
    assert v["nominal"]["orientation_deg"]["rms"] > 20 * v["calibrated"]["orientation_deg"]["rms"]


def test_validation_120_frame_average(built):
    """sigma = 0.1 mm per frame averaged over a 120-frame static capture: 0.1/sqrt(120) mm.

    Then the brief's targets hold: at most 0.05 mm and 0.005 deg (max over captures)."""
    scene, design, geom, caps, exact = built
    obs = _noisy(built, 0.1 / np.sqrt(120), 12)
    res = calibrate("ml", obs, caps, scene)
    v = res["validation"]
    assert v["calibrated"]["position_mm"]["max"] <= 0.05
    assert v["calibrated"]["orientation_deg"]["max"] <= 0.005
    assert v["nominal"]["position_mm"]["rms"] > 1.0


def test_paper_method_bias_on_as_built(built):
    """Noise-free as-built: the paper's Phase II assumes the stationary joints stay put, which is
    only true for the ideal symmetric rig - its S and l carry a mm-level bias that ML does not."""
    scene, design, geom, caps, exact = built
    obs = simulate_observations(scene, geom, caps, exact=exact)
    truth = truth_parameters(geom)
    ev = evaluate(calibrate("paper", obs, caps, scene), truth)
    assert max(ev["s_p_deg"]) < 1e-9 and max(ev["s_r_deg"]) < 1e-9 and max(ev["A_mm"]) < 1e-9
    assert 0.3 < max(ev["S_mm"]) < 5.0          # recorded ~1.36 mm
