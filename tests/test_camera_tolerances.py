"""A real camera system, without rendering: drawn cameras, their truth
files (exact lens + best OpenCV fit), the L-frame laid by hand and the world frame,
the camera-model error of the evaluation and the bundle's convergence check.
(Rendering through the lens: tests/test_lens_render.py.)"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from prs_mocap.reports.evaluation import camera_pose_frame_error, model_error, working_volume_grid, world_frame_error
from prs_mocap.lab.jobs import nominal_camera
from prs_mocap.cameras.model import Camera
from prs_mocap.cameras.calibration.wand import CalibrationError, WandCalConfig, check_converged, nominal_intrinsics
from prs_mocap.rig.calibration_objects import lframe, world_from_base
from prs_mocap.rig.drawn_cameras import corner_distortion_px, drawn_cameras
from prs_mocap.rig.as_built import as_built_geometry
from prs_mocap.cameras.lens import image_grid
from prs_mocap.rig.scene import load_scene, parse_scene
from prs_mocap.rig.truth import truth_parameters

ROOT = Path(__file__).resolve().parent.parent
IDEAL = load_scene(ROOT / "tests" / "data" / "mini.toml")
REAL = load_scene(ROOT / "scenes" / "vandriel2009.toml")
BUILT = load_scene(ROOT / "scenes" / "as_built.toml")


def _edit(scene_path: Path, old: str, new: str):
    text = scene_path.read_text()
    assert old in text
    return parse_scene(text.replace(old, new), str(scene_path))


def test_zero_tolerances_are_the_nominal_pinholes():
    """No [camera_tolerances]: the drawn cameras ARE the scene's (exactly, not to a tolerance)."""
    for d, spec in zip(drawn_cameras(IDEAL), IDEAL.cameras.camera):
        n = nominal_camera(spec, IDEAL)
        t = d.truth_dict(world_from_base(IDEAL))
        assert d.polynomial is None and "lens" not in d.job_entry(40.0)
        assert np.array_equal(np.array(t["K"]), n.K) and np.array_equal(np.array(t["R"]), n.R)
        assert np.array_equal(np.array(t["t"]), n.t) and t["dist"] == [0.0] * 5
        assert d.lens_mm == spec.lens_mm and d.shift_x == spec.shift_x == 0.0
    assert np.array_equal(world_from_base(IDEAL), np.eye(4))


def test_realistic_cameras_drawn_as_specified():
    """vandriel2009: focal sigma 0.5 %, principal point sigma 3 px, 3.2-4.8 px at the
    corners with both signs, mounting sigma 3 mm / 0.3 deg; seeded (same draw twice)."""
    cams = drawn_cameras(REAL)
    again = drawn_cameras(load_scene(ROOT / "scenes" / "vandriel2009.toml"))
    assert all(np.array_equal(a.polynomial, b.polynomial) and a.lens_mm == b.lens_mm for a, b in zip(cams, again))
    corner = np.array([corner_distortion_px(c) for c in cams])
    assert np.all(np.abs(corner) >= 3.0) and np.all(np.abs(corner) <= 5.0), corner
    assert (corner < 0).sum() == 4 and (corner > 0).sum() == 4          # barrel and pincushion
    focal = np.array([c.lens_mm / 12.0 - 1 for c in cams])
    assert 0.001 < np.abs(focal).max() < 0.02                           # 8 draws of sigma 0.5 %
    pp = np.array([c.principal_point for c in cams]) - [329.0, 246.0]
    assert 0.5 < np.abs(pp).max() < 12
    for c, spec in zip(cams, REAL.cameras.camera):
        assert 0 < np.linalg.norm(c.position_mm - spec.position_mm) < 15
    # each sigma moves only its own error: no focal error, same distortion and mounting
    nofocal = drawn_cameras(_edit(ROOT / "scenes" / "vandriel2009.toml", "focal_pct = 0.5", "focal_pct = 0.0"))
    for a, b in zip(cams, nofocal):
        assert b.lens_mm == 12.0 and np.array_equal(a.position_mm, b.position_mm)
        assert a.principal_point == b.principal_point


def test_truth_camera_fit_and_exact_projection():
    """The truth file's OpenCV fit reproduces the rendered lens to < 0.01 px over the image
    (and a pinhole would be off by the distortion, > 3 px at the corners)."""
    Tw = world_from_base(REAL)
    for d in drawn_cameras(REAL):
        t = d.truth_dict(Tw)
        assert t["lens"]["model"] == "fisheye_lens_polynomial" and t["opencv_fit"]["max_px"] < 0.01
        cam = Camera.from_dict(t)
        # points on the rays of an image grid, 2 m away, through both models
        xn = d.lens.normalized(image_grid(d.width, d.height))
        X = (np.hstack([xn, np.ones((len(xn), 1))]) * 2000.0 - cam.t) @ cam.R
        exact = d.project(X, Tw)
        assert np.abs(exact - image_grid(d.width, d.height)).max() < 1e-6
        assert np.abs(cam.project(X) - exact).max() < 0.01
        assert np.linalg.norm(cam.project(X, distort=False) - exact, axis=1).max() > 3.0


def test_lframe_laid_by_hand_defines_the_world_frame(tmp_path):
    """as_built: the L-frame is off the base by a few mm and a fraction of a degree;
    every truth file is in its frame: its markers at their L-frame coordinates, the
    cameras and parameters moved with it (distances unchanged)."""
    from prs_mocap.lab.calibration_jobs import write_calibration_truth
    from prs_mocap.rig.calibration_objects import wand_wave

    lf = lframe(BUILT)
    off = np.linalg.norm(lf.placement[:2, 3])
    tilt = math.degrees(math.acos(lf.placement[2, 2]))
    yaw = math.degrees(math.atan2(lf.placement[1, 0], lf.placement[0, 0]))
    assert 0.5 < off < 15 and 0 < tilt < 0.25 and 0.01 < abs(yaw) < 2.5, (off, tilt, yaw)
    write_calibration_truth(BUILT, tmp_path, wand_wave(BUILT, 3))
    mk = json.loads((tmp_path / "truth" / "markers" / "lframe.json").read_text())["markers"]
    assert np.abs(np.array([mk[k] for k in lf.labels]) - lf.local).max() < 1e-9
    Tw = world_from_base(BUILT)
    base, world = truth_parameters(as_built_geometry(BUILT)), truth_parameters(as_built_geometry(BUILT), Tw)
    S_b, S_w = np.array(base["S"]), np.array(world["S"])
    assert np.abs(S_b @ Tw[:3, :3].T + Tw[:3, 3] - S_w).max() < 1e-9
    assert np.allclose(base["l"], world["l"], atol=1e-9) and abs(base["r_p"] - world["r_p"]) < 1e-9
    assert np.abs(S_w - S_b).max() > 0.5            # the world frame is not the base frame here
    cams = json.loads((tmp_path / "truth" / "cameras.json").read_text())
    for c, d in zip(cams, drawn_cameras(BUILT)):
        C = -np.array(c["R"]).T @ np.array(c["t"])
        assert np.abs(C - (Tw[:3, :3] @ d.position_mm + Tw[:3, 3])).max() < 1e-9


def test_model_error_of_the_truth_fit_and_of_a_wrong_camera():
    """The evaluation's model error: the truth file's own OpenCV fit is within its fit
    residual; a principal point 1 px off (pose kept) shows ~1 px over the whole image;
    a camera moved by a rigid world-frame error shows that error."""
    Tw = world_from_base(REAL)
    d = drawn_cameras(REAL)[0]
    t = d.truth_dict(Tw)
    cam = Camera.from_dict(t)
    e = model_error(cam, t, cam)
    assert e["model_error_px"]["rms"] < 0.005 and e["principal_point_error_px"] < 1e-9
    assert e["distortion_error_px"]["max"] < 0.01 and abs(e["distortion_error_px"]["corner_true_px"]) > 3
    K = cam.K.copy()
    K[0, 2] += 1.0
    off = Camera(cam.name, cam.width, cam.height, K, cam.dist, cam.R, cam.t)
    e = model_error(off, t, cam)
    assert 0.95 < e["model_error_px"]["rms"] < 1.05 and abs(e["principal_point_error_px"] - 1) < 1e-9
    # world frame error: X_est = G X_true with G a 0.01 deg rotation about z and 0.2 mm offset
    a = math.radians(0.01)
    G = np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1.0]])
    g = np.array([0.2, 0.0, 0.0])
    dicts = [c.truth_dict(Tw) for c in drawn_cameras(REAL)]
    truth = [Camera.from_dict(d) for d in dicts]
    moved = [Camera(c.name, c.width, c.height, c.K, c.dist, c.R @ G.T, c.t + c.R @ G.T @ g) for c in truth]
    wf = camera_pose_frame_error(moved, truth)
    assert abs(wf["rotation_deg"] - 0.01) < 1e-6 and abs(wf["origin_mm"] - 0.2) < 1e-6
    # the frame of the measurements: points of the working volume triangulated by the
    # moved cameras from the exact rendered projection.  The OpenCV fit's own residual
    # (< 0.005 px, above) is all that separates it from G: 0.005 px is 1 um at 2.5 m
    vol = working_volume_grid(np.array([[-350.0, -350.0, 0.0], [350.0, 350.0, 350.0]]))
    wf = world_frame_error(moved, dicts, vol)
    assert wf["points"] == len(vol)
    assert abs(wf["rotation_deg"] - 0.01) < 2e-4 and abs(wf["origin_mm"] - 0.2) < 0.005, wf
    assert wf["rms_after_rigid_fit_mm"] < 0.005, wf
    # ... and the cameras' poses moved without moving the measured space: each camera
    # slid 0.3 mm along its optical axis with its focal length scaled to match at the
    # working distance is a 0.3 mm pose "frame" error, but barely a world-frame one
    slid = []
    for c, d in zip(truth, dicts):
        z = d["lens"]["working_distance_mm"]
        K = c.K.copy()
        K[:2, :2] *= (z + 0.3) / z
        slid.append(Camera(c.name, c.width, c.height, K, c.dist, c.R, c.t + np.array([0.0, 0.0, 0.3])))
    assert camera_pose_frame_error(slid, truth)["origin_mm"] > 0.05
    wf = world_frame_error(slid, dicts, vol)
    assert wf["origin_mm"] < 0.02 and wf["rotation_deg"] < 1e-3, wf


def test_convergence_check_names_the_camera():
    sc = REAL.cameras
    nominal = [nominal_intrinsics(c.name, sc.width, sc.height, c.lens_mm, sc.sensor_width_mm) for c in sc.camera]
    f = nominal[0].K[0, 0]
    per = [{"camera": n.name, "frames": 300, "image_rms_px": 0.05, "fx": f, "fy": f, "cx": 329.0, "cy": 246.0,
            "k1": 0.08} for n in nominal]
    check_converged(per, nominal, WandCalConfig())          # a converged bundle passes
    per[5] = {**per[5], "image_rms_px": 1.7}
    with pytest.raises(CalibrationError, match=r"camera 'cam6': the bundle adjustment did not converge \(wand "
                                               r"reprojection RMS 1\.700 px"):
        check_converged(per, nominal, WandCalConfig())
    per[5] = {**per[5], "image_rms_px": 0.05, "fx": 1.3 * f}
    with pytest.raises(CalibrationError, match=r"camera 'cam6'.*focal"):
        check_converged(per, nominal, WandCalConfig())
