"""Validation on held-out captures: predicted vs measured platform pose.

For each validation capture the model predicts the platform pose from the
COMMANDED q by forward kinematics; the measured pose is the rigid fit (Kabsch)
of the model's own platform marker template (platform-frame positions, mm) to
the observed platform markers.  Both are in the model's platform frame, so
the comparison needs no truth.  Errors: position of the platform-frame origin
(mm) and rotation angle of R_pred^T R_meas (deg); summarised as mean, RMS, max.
"""
from __future__ import annotations

import numpy as np

from rig.geometry import Geometry
from rig.kinematics import Pose, UnreachablePose, forward
from rig.schedules import Capture

from .geometric import kabsch
from .observations import Observations


def measured_pose(template: dict[str, np.ndarray], markers: dict[str, np.ndarray]) -> Pose:
    """Platform pose from observed markers by rigid fit of the template (>= 3 common labels)."""
    labs = [lab for lab in template if lab in markers]
    if len(labs) < 3:
        raise ValueError(f"need 3 platform markers for a pose, got {len(labs)}")
    R, t = kabsch(np.array([template[l] for l in labs]), np.array([markers[l] for l in labs]))
    return Pose(R, t)


def _summary(v: np.ndarray) -> dict:
    v = np.asarray(v, dtype=float)
    if v.size == 0:
        return {"mean": None, "rms": None, "max": None, "n": 0}
    return {"mean": float(v.mean()), "rms": float(np.sqrt(np.mean(v ** 2))), "max": float(v.max()), "n": int(v.size)}


def pose_errors(geom: Geometry, template: dict[str, np.ndarray], obs: Observations,
                captures: list[Capture]) -> dict:
    """Per-capture and summary pose errors of ``geom`` on ``captures`` (mm, deg)."""
    per, dp, da = {}, [], []
    for c in captures:
        if c.id not in obs.markers:
            continue
        meas = measured_pose(template, obs.markers[c.id])
        try:
            pred = forward(geom, c.q, check=False)
        except UnreachablePose as e:
            per[c.id] = {"error": str(e)}
            continue
        e_p = float(np.linalg.norm(pred.p - meas.p))
        cosang = (np.trace(pred.R.T @ meas.R) - 1) / 2
        e_a = float(np.degrees(np.arccos(np.clip(cosang, -1.0, 1.0))))
        per[c.id] = {"position_mm": e_p, "orientation_deg": e_a}
        dp.append(e_p)
        da.append(e_a)
    return {"position_mm": _summary(dp), "orientation_deg": _summary(da), "captures": per}


def validate(obs: Observations, captures: list[Capture], nominal: tuple[Geometry, dict],
             calibrated: tuple[Geometry, dict]) -> dict:
    """{"nominal": ..., "calibrated": ...} pose errors; each model is (geometry, platform template)."""
    val = [c for c in captures if c.kind == "validation"]
    return {"nominal": pose_errors(*nominal, obs, val), "calibrated": pose_errors(*calibrated, obs, val)}


def joint_frame(S: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The platform frame its spherical joints define (gauge-free): origin at their
    centroid P, z normal to their plane (upward), x towards S[0]; returns (R, P)."""
    P = S.mean(axis=0)
    z = np.cross(S[1] - S[0], S[2] - S[0])
    z = z / np.linalg.norm(z) * (1.0 if z[2] >= 0 else -1.0)
    x = S[0] - P
    x = x - (x @ z) * z
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z]), P


def geometry_from_parameters(params: dict, design: Geometry) -> Geometry:
    """The manipulator a parameters file describes (mm, world).

    With an ML "model" extra: its legs exactly.  Otherwise from the Table-1
    parameters: rail s_p, axis s_r, the axis through A at q_min, leg length l,
    and the joints S at home expressed in their own joint frame.
    """
    from dataclasses import replace

    m = params.get("model")
    if m is not None and "rail_dir" in m:
        legs = tuple(replace(leg, rail_origin=np.asarray(m["rail_origin"][i], float),
                             rail_dir=np.asarray(m["rail_dir"][i], float), axis_dir=np.asarray(m["axis_dir"][i], float),
                             leg_length=float(m["leg_length"][i]), joint_platform=np.asarray(m["joint_platform"][i], float),
                             q_offset=float(params.get("q_offset", [0.0] * 3)[i]))
                     for i, leg in enumerate(design.legs))
        return replace(design, legs=legs)
    S = np.asarray(params["S"], float)
    R, P = joint_frame(S)
    legs = []
    for i, leg in enumerate(design.legs):
        sp, sr = np.asarray(params["s_p"][i], float), np.asarray(params["s_r"][i], float)
        sr = sr / np.linalg.norm(sr)
        a_home = np.asarray(params["A"][i], float) + (design.q_home - design.q_min) * sp
        centre = a_home + ((S[i] - a_home) @ sr) * sr           # foot of S on the axis at home
        legs.append(replace(leg, rail_origin=centre - design.q_home * sp, rail_dir=sp, axis_dir=sr,
                            leg_length=float(np.linalg.norm(S[i] - centre)), joint_platform=R.T @ (S[i] - P),
                            q_offset=0.0))
    return replace(design, legs=tuple(legs))


def truth_pose_errors(geom: Geometry, true_joints: dict[str, np.ndarray], captures: list[Capture]) -> dict:
    """Pose errors of ``geom`` against the TRUE platform poses (evaluation only).

    true_joints: {capture id: (3, 3) true spherical joint centres, world mm}.  Both
    poses are the joint frame (``joint_frame``), so no gauge enters: position of
    the joint centroid (mm), rotation angle (deg)."""
    dp, da, per = [], [], {}
    for c in captures:
        if c.id not in true_joints:
            continue
        try:
            pred = forward(geom, c.q, check=False)
        except UnreachablePose as e:
            per[c.id] = {"error": str(e)}
            continue
        Rp, Pp = joint_frame(pred.p + geom.joints_platform @ pred.R.T)
        Rt, Pt = joint_frame(np.asarray(true_joints[c.id], float))
        e_p = float(np.linalg.norm(Pp - Pt))
        e_a = float(np.degrees(np.arccos(np.clip((np.trace(Rp.T @ Rt) - 1) / 2, -1.0, 1.0))))
        per[c.id] = {"position_mm": e_p, "orientation_deg": e_a}
        dp.append(e_p)
        da.append(e_a)
    return {"position_mm": _summary(dp), "orientation_deg": _summary(da),
            "position_rms_mm": _summary(dp)["rms"], "orientation_rms_deg": _summary(da)["rms"], "captures": per}
