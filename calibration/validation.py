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

from prs_mocap.common.geometry import kabsch
from prs_mocap.rig.geometry import Geometry
from prs_mocap.rig.kinematics import Pose, UnreachablePose, forward
from prs_mocap.rig.schedules import Capture

from prs_mocap.calibration.observations import Observations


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
    return {
        "mean": float(v.mean()),
        "rms": float(np.sqrt(np.mean(v**2))),
        "max": float(v.max()),
        "n": int(v.size),
    }


def pose_errors(
    geom: Geometry, template: dict[str, np.ndarray], obs: Observations, captures: list[Capture]
) -> dict:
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


def validate(
    obs: Observations,
    captures: list[Capture],
    nominal: tuple[Geometry, dict],
    calibrated: tuple[Geometry, dict],
) -> dict:
    """{"nominal": ..., "calibrated": ...} pose errors; each model is (geometry, platform
    template)."""
    val = [c for c in captures if c.kind == "validation"]
    return {
        "nominal": pose_errors(*nominal, obs, val),
        "calibrated": pose_errors(*calibrated, obs, val),
    }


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


def _triangle_error(Sm: np.ndarray, St: np.ndarray) -> tuple[float, float]:
    """Position (mm) and rotation (deg) of the model's joint triangle against the true one:
    centroid distance, and the rotation carrying the true triangle onto the model's (Kabsch),
    its angle from the chord |R - I|_F = 2 sqrt(2) sin(angle / 2) (exact near zero, unlike
    arccos)."""
    R, _ = kabsch(St - St.mean(axis=0), Sm - Sm.mean(axis=0))
    return (
        float(np.linalg.norm(Sm.mean(axis=0) - St.mean(axis=0))),
        float(np.degrees(2 * np.arcsin(min(np.linalg.norm(R - np.eye(3)) / np.sqrt(8.0), 1.0)))),
    )


def joint_pose_errors(model: Geometry, truth: Geometry, q: np.ndarray) -> dict:
    """Pose error of a model against the truth at commanded q (n, 3), in the spherical-joint frame.

    The frame of the three joint centres S_i (world): their centroid and the
    rotation that carries the true triangle onto the model's.  It needs no gauge
    convention, so a calibrated model and the truth compare directly in the
    world frame (mm, deg).  Evaluation and benchmarks only.
    """
    from prs_mocap.rig.kinematics import joint_centres

    errs = [
        _triangle_error(
            joint_centres(model, forward(model, qq, check=False)),
            joint_centres(truth, forward(truth, qq, check=False)),
        )
        for qq in np.asarray(q, float)
    ]
    dp, da = zip(*errs) if errs else ((), ())
    return {"position_mm": _summary(dp), "orientation_deg": _summary(da)}


def geometry_from_parameters(params: dict, limits: Geometry) -> Geometry:
    """The manipulator a parameters file describes (mm, world; workspace limits from ``limits``).

    An ML file (its "model": the fit's own gauge; the kinematics do not depend on
    it), a truth file (its "as_built" extras), or Table-1 parameters alone (the
    paper's method): rail s_p, axis s_r through A at q_min, leg length l, and the
    joints S at home in their own joint frame.  Evaluation and benchmarks only.
    """
    from dataclasses import replace

    from prs_mocap.rig.geometry import LegGeometry

    if "model" in params or "as_built" in params:
        if "model" in params:
            m = params["model"]
            dirs, axes = m["rail_dir"], m["axis_dir"]
        else:
            m = params["as_built"]
            dirs, axes = params["s_p"], params["s_r"]
        off = params.get("q_offset", m.get("q_offset", [0.0] * 3))
        legs = tuple(
            LegGeometry(
                rail_origin=np.asarray(m["rail_origin"][i], float),
                rail_dir=np.asarray(dirs[i], float),
                axis_dir=np.asarray(axes[i], float),
                leg_length=float(m["leg_length"][i]),
                joint_platform=np.asarray(m["joint_platform"][i], float),
                q_offset=float(off[i]),
            )
            for i in range(3)
        )
        return replace(limits, legs=legs)
    S = np.asarray(params["S"], float)
    R, P = joint_frame(S)
    legs = []
    for i, leg in enumerate(limits.legs):
        sp, sr = np.asarray(params["s_p"][i], float), np.asarray(params["s_r"][i], float)
        sr = sr / np.linalg.norm(sr)
        a_home = np.asarray(params["A"][i], float) + (limits.q_home - limits.q_min) * sp
        centre = a_home + ((S[i] - a_home) @ sr) * sr  # foot of S on the axis at home
        legs.append(
            replace(
                leg,
                rail_origin=centre - limits.q_home * sp,
                rail_dir=sp,
                axis_dir=sr,
                leg_length=float(np.linalg.norm(S[i] - centre)),
                joint_platform=R.T @ (S[i] - P),
                q_offset=0.0,
            )
        )
    return replace(limits, legs=tuple(legs))


def truth_pose_errors(
    geom: Geometry, true_joints: dict[str, np.ndarray], captures: list[Capture]
) -> dict:
    """Pose errors of ``geom`` against the TRUE platform poses (evaluation only).

    true_joints: {capture id: (3, 3) true spherical joint centres, world mm}.  As
    ``joint_pose_errors``: the spherical-joint frame, so no gauge enters."""
    dp, da, per = [], [], {}
    for c in captures:
        if c.id not in true_joints:
            continue
        try:
            pred = forward(geom, c.q, check=False)
        except UnreachablePose as e:
            per[c.id] = {"error": str(e)}
            continue
        e_p, e_a = _triangle_error(
            pred.p + geom.joints_platform @ pred.R.T, np.asarray(true_joints[c.id], float)
        )
        per[c.id] = {"position_mm": e_p, "orientation_deg": e_a}
        dp.append(e_p)
        da.append(e_a)
    return {
        "position_mm": _summary(dp),
        "orientation_deg": _summary(da),
        "position_rms_mm": _summary(dp)["rms"],
        "orientation_rms_deg": _summary(da)["rms"],
        "captures": per,
    }
