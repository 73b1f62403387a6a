"""The cameras' uncertainty carried into the ML parameters (calibration/camera_term.py).

Monte Carlo: the markers of the paper's plan on the default scene are seen
through TRUE cameras (with lens distortion) with Gaussian centroid noise and
triangulated with ESTIMATED cameras drawn around the truth from a known
camera covariance: one camera error common to every capture of a draw, as a
calibration gives.  With the camera term the ML's standard errors must cover
the parameter errors (normalised RMS near 1); with the markers-only SEs they
must not (that is what this term is for, and it shows the test can fail).
"""
from __future__ import annotations

import numpy as np
import pytest

from prs_mocap.calibration.camera_term import CameraTerm, marker_sensitivities
from prs_mocap.calibration.ml import calibrate_ml
from prs_mocap.calibration.observations import Observations
from prs_mocap.calibration.simulate import exact_marker_array
from prs_mocap.reports.evaluation import normalised_errors
from prs_mocap.lab.jobs import nominal_camera
from prs_mocap.cameras.model import Camera, CameraGroup
from prs_mocap.cameras.covariance_file import N_CAM, CameraCovariance
from prs_mocap.reconstruction.triangulation import refine_points
from prs_mocap.rig.geometry import design_geometry
from prs_mocap.rig.scene import load_scene
from prs_mocap.rig.schedules import manipulator_captures
from prs_mocap.rig.truth import truth_parameters

SIGMA_PX = 0.01      # a view's mean-centroid sigma (120 frames of 0.03 px plus the floor)
# camera SEs (rad, mm, px, 1): a camera error that moves the markers by ~0.01-0.02 mm,
# comparable to their noise, so both terms matter
CAM_SE = np.array([1e-5] * 3 + [0.03] * 3 + [0.05] * 4 + [2e-5, 0.0])
DRAWS = 10


@pytest.fixture(scope="module")
def setup():
    scene = load_scene("scenes/vandriel2009.toml")
    design = design_geometry(scene)
    caps = [c for c in manipulator_captures(scene, design) if c.kind in ("phase1", "phase2")]
    labels, exact = exact_marker_array(scene, design, caps)
    rng = np.random.default_rng(7)
    cams = []
    for spec in scene.cameras.camera:
        c = nominal_camera(spec, scene)
        cams.append(Camera(c.name, c.width, c.height, c.K, [rng.normal(0, 0.05), 0, 0, 0, 0], c.R, c.t))
    # a covariance with correlations inside each camera (as a bundle's): C = A A^T
    A = np.zeros((N_CAM * len(cams),) * 2)
    for k in range(len(cams)):
        blk = np.diag(CAM_SE) @ (np.eye(N_CAM) + 0.3 * rng.normal(size=(N_CAM, N_CAM)) * (CAM_SE > 0))
        A[k * N_CAM:(k + 1) * N_CAM, k * N_CAM:(k + 1) * N_CAM] = blk
    cov = CameraCovariance([c.name for c in cams], A @ A.T, "world", SIGMA_PX, 0)
    return scene, design, caps, labels, exact, cams, cov, A


def _observe(setup, seed: int):
    """Observations of one draw: estimated cameras, noisy views, triangulated markers."""
    scene, design, caps, labels, exact, cams, cov, A = setup
    rng = np.random.default_rng(seed)
    dp = (A @ rng.normal(size=A.shape[0])).reshape(len(cams), N_CAM)
    est = [Camera.from_params(c.name, c.width, c.height, c.to_params() + d) for c, d in zip(cams, dp)]
    P = exact.reshape(-1, 3)
    uv = np.stack([c.project(P) for c in cams]) + rng.normal(0, SIGMA_PX, (len(cams), len(P), 2))
    seen = np.stack([c.in_image(u, 5) for c, u in zip(cams, uv)])
    uv[~seen] = np.nan
    ideal = np.stack([c.undistort_points(u) for c, u in zip(est, uv)])     # through the ESTIMATED lens
    tri = refine_points(CameraGroup(est), ideal, sigma=SIGMA_PX)
    markers, covs, views = {}, {}, {}
    for k, cap in enumerate(caps):
        markers[cap.id], covs[cap.id], views[cap.id] = {}, {}, {}
        for n, lab in enumerate(labels):
            i = k * len(labels) + n
            names = tuple(c.name for c, s in zip(cams, seen[:, i]) if s)
            if len(names) < 2:
                continue
            markers[cap.id][lab] = tri.X[i]
            covs[cap.id][lab] = tri.cov[i]
            views[cap.id][lab] = (names, np.full(len(names), SIGMA_PX))
    return Observations(markers, covs, views=views), est


def test_sensitivities_match_retriangulation(setup):
    """dX/dc against re-triangulating with a perturbed camera.  Tolerance 1 % of the
    largest move: the reconstruction triangulates UNDISTORTED pixels with the views'
    sigmas, the sensitivity linearises the distorted projection; their weights differ
    by the lens's local scale, 1 + O(k1 r^2) with |k1| r^2 < 0.02 here (0.3 % measured)."""
    scene, design, caps, labels, exact, cams, cov, A = setup
    P = exact[0]
    uv = np.stack([c.project(P) for c in cams])
    views = [(tuple(c.name for c in cams), np.full(len(cams), SIGMA_PX))] * len(P)
    S = marker_sensitivities(cams, P, views, [c.name for c in cams])
    dc = 1e-3 * (A @ np.random.default_rng(3).normal(size=A.shape[0]))
    moved = [Camera.from_params(c.name, c.width, c.height, c.to_params() + d)
             for c, d in zip(cams, dc.reshape(len(cams), N_CAM))]
    ideal = np.stack([c.undistort_points(u) for c, u in zip(moved, uv)])
    dX = refine_points(CameraGroup(moved), ideal, X0=P, iterations=10).X - P
    pred = S @ dc
    assert np.abs(dX - pred).max() < 1e-2 * np.abs(dX).max(), (dX, pred)


def test_camera_term_makes_standard_errors_honest(setup):
    """Over 10 draws (~40 first-order parameters each): normalised RMS 0.7-1.4 with the
    camera term (the band of the issue; N(0,1) over 400 correlated values scatters
    by ~0.1-0.15), and at least 1.5x that without it."""
    scene, design, caps, labels, exact, cams, cov, A = setup
    truth = truth_parameters(design)
    z, z_markers = [], []
    for k in range(DRAWS):
        obs, est = _observe(setup, 1000 + k)
        res = calibrate_ml(obs, caps, design, camera_term=CameraTerm(est, cov))
        p = res.params.to_dict()
        assert p["camera_term"]["frame"] == "world"
        z += list(normalised_errors(p, truth)["per_parameter"].values())
        zm = normalised_errors({**p, "standard_errors": p["standard_errors_markers"]}, truth)
        z_markers += list(zm["per_parameter"].values())
    rms, rms_m = (float(np.sqrt(np.mean(np.square(v)))) for v in (z, z_markers))
    print(f"normalised RMS: {rms:.3f} with the camera term, {rms_m:.3f} markers only ({len(z)} values)")
    assert 0.7 < rms < 1.4, (rms, rms_m)
    assert rms_m > 1.5 * rms, (rms, rms_m)


BIAS_PX = 0.04       # a view's centroid bias shared by every capture: 4x its noise


def test_view_sensitivities_match_retriangulation(setup):
    """dX / d(centroid of one view) against re-triangulating with that view's pixel moved by
    0.01 px; tolerance 1 % of the largest move (the distorted/undistorted weights differ by
    the lens's local scale, as in the camera sensitivities above)."""
    scene, design, caps, labels, exact, cams, cov, A = setup
    P = exact[0]
    uv = np.stack([c.project(P) for c in cams])
    views = [(tuple(c.name for c in cams), np.full(len(cams), SIGMA_PX))] * len(P)
    _, Sv = marker_sensitivities(cams, P, views, [c.name for c in cams], with_views=True)
    du = np.random.default_rng(4).normal(0, 0.01, uv.shape)
    ideal = np.stack([c.undistort_points(u) for c, u in zip(cams, uv + du)])
    dX = refine_points(CameraGroup(cams), ideal, X0=P, iterations=10).X - P
    pred = np.einsum("nak,nk->na", Sv, np.transpose(du, (1, 0, 2)).reshape(len(P), -1))
    assert np.abs(dX - pred).max() < 1e-2 * np.abs(dX).max(), (dX, pred)


def test_view_bias_term_makes_standard_errors_honest(setup):
    """Exact cameras; every view (label, camera) has a centroid bias of BIAS_PX per axis,
    drawn once per draw and shared by all 20 captures, on top of independent noise.
    Over 10 draws: normalised RMS 0.7-1.4 with the view-bias term at BIAS_PX (the
    issue's band), and at least 1.5x that without it: the bias does not average over
    captures (the ML's s^2 absorbs part of it, and the free marker positions another).
    Measured: 1.03 with the term, 1.79 without (310 values)."""
    scene, design, caps, labels, exact, cams, cov, A = setup
    truth = truth_parameters(design)
    names = [c.name for c in cams]
    zero = CameraCovariance(names, np.zeros((N_CAM * len(cams),) * 2), "world", SIGMA_PX, 0)
    L = len(labels)
    z, z_plain = [], []
    for k in range(DRAWS):
        rng = np.random.default_rng(2000 + k)
        bias = rng.normal(0, BIAS_PX, (len(cams), L, 2))
        P = exact.reshape(-1, 3)
        uv = (np.stack([c.project(P) for c in cams]) + np.tile(bias, (1, len(caps), 1))
              + rng.normal(0, SIGMA_PX, (len(cams), len(P), 2)))
        seen = np.stack([c.in_image(u, 5) for c, u in zip(cams, uv)])
        uv[~seen] = np.nan
        ideal = np.stack([c.undistort_points(u) for c, u in zip(cams, uv)])
        # the reconstruction's covariance of the mean: its noise only (a bias does not
        # show in the frame-to-frame scatter it is measured from)
        sig = SIGMA_PX
        tri = refine_points(CameraGroup(cams), ideal, sigma=sig)
        markers, covs, views = {}, {}, {}
        for kc, cap in enumerate(caps):
            markers[cap.id], covs[cap.id], views[cap.id] = {}, {}, {}
            for n, lab in enumerate(labels):
                i = kc * L + n
                vn = tuple(c.name for c, s in zip(cams, seen[:, i]) if s)
                if len(vn) < 2:
                    continue
                markers[cap.id][lab], covs[cap.id][lab] = tri.X[i], tri.cov[i]
                views[cap.id][lab] = (vn, np.full(len(vn), sig))
        obs = Observations(markers, covs, views=views)
        for b, out in ((BIAS_PX, z), (0.0, z_plain)):
            term = CameraTerm(cams, zero, view_bias_px=b)
            p = calibrate_ml(obs, caps, design, camera_term=term).params.to_dict()
            assert p["camera_term"]["view_bias_px"] == b
            out += list(normalised_errors(p, truth)["per_parameter"].values())
    rms, rms_p = (float(np.sqrt(np.mean(np.square(v)))) for v in (z, z_plain))
    print(f"normalised RMS: {rms:.3f} with the view-bias term, {rms_p:.3f} without ({len(z)} values)")
    assert 0.7 < rms < 1.4, (rms, rms_p)
    assert rms_p > 1.5 * rms, (rms, rms_p)
