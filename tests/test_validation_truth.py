"""Validation against the true platform poses: the model a parameters file describes,
and the gauge-free joint frame it is compared in."""
from __future__ import annotations

import numpy as np

from prs_mocap.calibration.validation import geometry_from_parameters, joint_frame, truth_pose_errors
from prs_mocap.rig.as_built import as_built_geometry
from prs_mocap.rig.design import Design
from prs_mocap.rig.kinematics import forward, joint_centres
from prs_mocap.rig.scene import load_scene
from prs_mocap.rig.truth import truth_parameters

BUILT = load_scene("scenes/as_built.toml")


def _true_joints(geom, captures):
    return {c.id: joint_centres(geom, forward(geom, c.q)) for c in captures}


def test_table1_parameters_rebuild_the_manipulator():
    """From s_p, s_r, A, S, l alone the as-built poses come back (to round-off), so
    the paper's method can be validated against the true poses too."""
    d = Design.from_scene(BUILT)
    truth = as_built_geometry(BUILT)
    params = truth_parameters(truth)
    params.pop("as_built")
    # the actuator offsets (0.5 mm sigma here) are not Table-1 parameters: on a straight
    # rail the rebuilt model absorbs them into its rail origin, exactly
    assert np.abs(truth.q_offsets).max() > 0.1
    g = geometry_from_parameters(params, d.geometry)
    val = [c for c in d.captures if c.kind == "validation"]
    e = truth_pose_errors(g, _true_joints(truth, val), val)
    assert e["position_mm"]["n"] == len(val) > 0
    assert e["position_mm"]["max"] < 1e-6 and e["orientation_deg"]["max"] < 1e-6
    # the nominal model is off by the tolerances: tenths of a millimetre, not microns
    nominal = truth_pose_errors(d.geometry, _true_joints(truth, val), val)
    assert nominal["position_rms_mm"] > 0.05


def test_ml_model_extra_rebuilds_the_manipulator_exactly():
    d = Design.from_scene(BUILT)
    truth = as_built_geometry(BUILT)
    tp = truth_parameters(truth)
    ab = tp.pop("as_built")
    params = dict(tp, q_offset=ab["q_offset"], model={
        "rail_origin": ab["rail_origin"], "rail_dir": [l.rail_dir.tolist() for l in truth.legs],
        "axis_dir": [l.axis_dir.tolist() for l in truth.legs], "leg_length": ab["leg_length"],
        "joint_platform": ab["joint_platform"]})
    g = geometry_from_parameters(params, d.geometry)
    val = [c for c in d.captures if c.kind == "validation"]
    e = truth_pose_errors(g, _true_joints(truth, val), val)
    assert e["position_mm"]["max"] < 1e-9 and e["orientation_deg"]["max"] < 1e-6


def test_joint_frame_is_gauge_free():
    rng = np.random.default_rng(1)
    S = rng.normal(size=(3, 3)) * 80 + [0, 0, 230]
    R, P = joint_frame(S)
    Q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    Q *= np.sign(np.linalg.det(Q))
    # a rigid motion of the joints moves their frame with them (z kept upward: small tilt)
    small = np.array([[1, 0, 0], [0, np.cos(0.2), -np.sin(0.2)], [0, np.sin(0.2), np.cos(0.2)]])
    R2, P2 = joint_frame(S @ small.T + [1, 2, 3])
    np.testing.assert_allclose(R2, small @ R, atol=1e-12)
    np.testing.assert_allclose(P2, small @ P + [1, 2, 3], atol=1e-9)
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)


def test_axis_errors_keep_their_sign():
    """A flipped s_p is a 180 deg error, not 0 deg (prs_mocap.calibration.api.evaluate)."""
    from prs_mocap.calibration.api import evaluate
    tp = truth_parameters(as_built_geometry(BUILT))
    flipped = dict(tp, s_p=[[-x for x in tp["s_p"][0]], *tp["s_p"][1:]])
    ev = evaluate(flipped, tp)
    assert abs(ev["s_p_deg"][0] - 180.0) < 1e-6 and max(ev["s_p_deg"][1:]) < 1e-6
