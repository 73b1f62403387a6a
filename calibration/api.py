"""Entry points for the pipeline: calibrate() and evaluate().

calibrate(method, observations, schedule, design) -> JSON-ready dict with
the parameter keys (s_p, s_r, A, S, l, r_p, alpha_deg, beta_deg)
plus method extras.  It sees only the observations, the schedule (commanded
q) and the design (prs_mocap.rig.design.Design: geometry as drawn, markers as
designed).  evaluate(params, truth) compares with truth (used by `prs-mocap
evaluate`, tests and benchmarks only).
"""

from __future__ import annotations

import numpy as np

from prs_mocap.common.errors import UsageError
from prs_mocap.rig.design import Design
from prs_mocap.rig.scene import Scene
from prs_mocap.rig.schedules import Capture

from prs_mocap.calibration.camera_term import CameraTerm
from prs_mocap.calibration.geometric import geometric_estimates, geometric_parameters
from prs_mocap.calibration.ml import calibrate_ml
from prs_mocap.calibration.model import tangent_basis
from prs_mocap.calibration.observations import Observations
from prs_mocap.calibration.paper import calibrate_paper
from prs_mocap.calibration.plan_checks import check_plan
from prs_mocap.calibration.validation import validate

METHODS = ("paper", "ml", "geometric")


def _jsonable(x):
    if isinstance(x, dict):
        return {k: _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    return x


def calibrate(
    method: str,
    observations: Observations,
    schedule: list[Capture] | None,
    design: Design | Scene,
    camera_term: CameraTerm | None = None,
) -> dict:
    """Identify the parameters by ``method`` ('paper' | 'ml' | 'geometric').

    design: what the user knows (a Scene stands for its design part, for
    tests); schedule: the captures (commanded q); default: the design's plan.
    The 'ml' result carries a "validation" extra (nominal vs calibrated model
    on the observed validation captures, if any).  ``camera_term``: the cameras
    the markers were triangulated with and their covariance; the ML's standard
    errors then carry the cameras' uncertainty too (calibration/camera_term.py).
    """
    if method not in METHODS:
        raise UsageError(
            f"unknown calibration method {method!r} (expected one of {', '.join(METHODS)})"
        )
    if isinstance(design, Scene):
        design = Design.from_scene(design)
    if schedule is None:
        schedule = list(design.captures)
    if method == "paper":
        return _jsonable(calibrate_paper(observations, schedule))
    if method == "geometric":
        plan = check_plan(schedule, observations, {"platform": 3, "leg": 3})
        out = geometric_parameters(geometric_estimates(observations, plan))
        out["details"] = {"method": "geometric"}
        return _jsonable(out)
    geom = design.geometry
    res = calibrate_ml(observations, schedule, geom, camera_term=camera_term)
    res.params.model.design_rail_origin = [l.rail_origin.tolist() for l in geom.legs]
    out = res.params.to_dict()
    val_caps = [c for c in schedule if c.kind == "validation" and c.id in observations.markers]
    if val_caps:
        nominal_t = design.templates()["platform"]
        v = validate(
            observations, val_caps, (geom, nominal_t), (res.geometry, res.templates["platform"])
        )
        out["validation"] = v
    out["details"] = {"method": "ml"}
    return _jsonable(out)


def _angle_deg(a, b) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    # signed: a flipped s_p (or an s_r against its sign convention) is a 180 deg error
    c = (a @ b) / (np.linalg.norm(a) * np.linalg.norm(b))
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def gauge_q_offset(truth: dict, design_rail_origin) -> list[float]:
    """Truth actuator offsets in the ML gauge (rail origin held at the design along the
    design s_p)."""
    out = []
    for i in range(3):
        o_t = np.asarray(truth["as_built"]["rail_origin"][i])
        o_d = np.asarray(design_rail_origin[i])
        sp_t = np.asarray(truth["s_p"][i])
        # design s_p is the radial inward direction of the design origin
        sp_d = -np.array([o_d[0], o_d[1], 0.0]) / np.hypot(o_d[0], o_d[1])
        e = tangent_basis(sp_d)
        _, _, t = np.linalg.solve(np.column_stack([e[0], e[1], sp_t]), o_t - o_d)
        out.append(float(truth["as_built"]["q_offset"][i] + t))
    return out


def evaluate(params: dict, truth: dict) -> dict:
    """Errors per key: unit vectors as angles (deg), points as distances (mm) and per component,
    l and r_p (mm), alpha/beta (deg); q_offset (mm) when both sides have it."""
    out: dict = {}
    for k in ("s_p", "s_r"):
        out[f"{k}_deg"] = [_angle_deg(a, b) for a, b in zip(params[k], truth[k])]
    for k in ("A", "S"):
        d = np.asarray(params[k], float) - np.asarray(truth[k], float)
        out[f"{k}_mm"] = np.linalg.norm(d, axis=1).tolist()
        out[f"{k}_component_mm"] = d.tolist()
    out["l_mm"] = (np.asarray(params["l"], float) - np.asarray(truth["l"], float)).tolist()
    out["r_p_mm"] = float(params["r_p"] - truth["r_p"])
    for k in ("alpha_deg", "beta_deg"):
        out[k] = float((params[k] - truth[k] + 180.0) % 360.0 - 180.0)
    if "q_offset" in params and "as_built" in truth:
        ref = params.get("model", {}).get("design_rail_origin")
        tq = gauge_q_offset(truth, ref) if ref is not None else truth["as_built"]["q_offset"]
        out["q_offset_mm"] = (np.asarray(params["q_offset"], float) - np.asarray(tq)).tolist()
    out["max_point_mm"] = float(
        max(max(out["A_mm"]), max(out["S_mm"]), max(np.abs(out["l_mm"])), abs(out["r_p_mm"]))
    )
    out["max_axis_deg"] = float(max(max(out["s_p_deg"]), max(out["s_r_deg"])))
    return out
