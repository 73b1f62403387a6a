"""The report's "Predicted against achieved" section: the plan's predicted SE per parameter
(planning/prediction.py, from the run's design scene: cameras, sensor, markers, plan),
the ML fit's own SE, and, where RUN/truth exists, the achieved error (mm, deg).

The prediction is written once to RUN/results/prediction.json.  Pose errors are
against the true poses in the spherical-joint frame over the prediction's pose
grid (prs_mocap.calibration.validation.joint_pose_errors).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from prs_mocap.planning.prediction import (
    DEFAULT_LIMITS,
    QUANTITIES,
    SE_FRACTION,
    UNITS,
    Setup,
    expand_targets,
    predict,
)
from prs_mocap.calibration.validation import geometry_from_parameters, joint_pose_errors
from prs_mocap.common.io import read_json, write_json
from prs_mocap.common.rundir import RunDir
from prs_mocap.rig.design import load_run_design


def prediction(run: Path) -> dict:
    """RUN/results/prediction.json, computed from RUN/design.toml and plan.json when absent."""
    path = RunDir(run).prediction
    if path.exists():
        return read_json(path, "prediction")
    design = load_run_design(run)
    setup = Setup.from_design(design)
    pred = predict(setup, list(design.captures)).to_json()
    pred["pose_grid_q_mm"] = setup.pose_grid().tolist()
    write_json(path, pred)
    return pred


def _fit_se(params: dict) -> dict[str, float]:
    """The ML fit's own SE per quantity, from its key covariance (same aggregation as the
    prediction)."""
    cov = params.get("covariance")
    if not cov:
        return {}
    keys, C = cov["keys"], np.asarray(cov["matrix"], float)
    out = {}
    for q, key, kind in QUANTITIES:
        ix = [keys.index(key)] if kind == "scalar" else [keys.index(f"{key}.{a}") for a in "xyz"]
        v = float(np.sqrt(max(np.trace(C[np.ix_(ix, ix)]), 0.0)))
        out[q] = float(np.degrees(v)) if kind == "dir" else v
    return out


def quantity_errors(e: dict) -> dict:
    """The prediction's quantities (A_i, S_i, l_i, s_p_i, s_r_i, r_p: mm, deg) from the
    evaluation's ML errors (prs_mocap.calibration.api.evaluate): distances, |l|, |r_p|, angles."""
    out = {}
    for i in range(3):
        out[f"A_{i + 1}"] = e["A_mm"][i]
        out[f"S_{i + 1}"] = e["S_mm"][i]
        out[f"l_{i + 1}"] = abs(e["l_mm"][i])
        out[f"s_p_{i + 1}"] = e["s_p_deg"][i]
        out[f"s_r_{i + 1}"] = e["s_r_deg"][i]
    out["r_p"] = abs(e["r_p_mm"])
    return out


def _achieved(run: Path, ev: dict, params: dict, grid: np.ndarray) -> dict[str, float]:
    e = ev.get("calibration", {}).get("ml", {}).get("errors")
    truth_p = RunDir(run).truth_parameters
    if not e or not truth_p.exists():
        return {}
    out = quantity_errors(e)
    limits = load_run_design(run).geometry
    pe = joint_pose_errors(
        geometry_from_parameters(params, limits),
        geometry_from_parameters(read_json(truth_p, "truth parameters"), limits),
        grid,
    )
    out["pose_position"] = pe["position_mm"]["rms"]
    out["pose_orientation"] = pe["orientation_deg"]["rms"]
    return out


PREDICTION_HEAD = [
    "parameter",
    "unit",
    "predicted SE (plan)",
    "ML fit SE",
    "achieved error",
    "achieved / predicted",
    "limit",
    "within limit",
]


def prediction_table(run: Path, ev: dict) -> tuple[list[list[str]] | None, list[list[str]], str]:
    """(rows, cell classes, note) of the section; rows None when the ML fit has not run.
    The ratio cell is coloured by achieved / predicted (reports/page.py ``z_class``: an
    achieved error of more than 3 predicted SEs is red), the limit cell by yes / NO."""
    from prs_mocap.reports.page import z_class

    ml = RunDir(run).parameters("ml")
    if not ml.exists():
        return None, [], "The ML fit has not run."
    params = read_json(ml, "ML parameters")
    pred = prediction(run)
    se = pred["predicted_se"]
    fit = _fit_se(params)
    ach = _achieved(run, ev, params, np.asarray(pred["pose_grid_q_mm"], float))
    lim = expand_targets(DEFAULT_LIMITS)
    rows, classes, ratios = [list(PREDICTION_HEAD)], [], []
    for q, s in se.items():
        a = ach.get(q)
        if a is not None:
            ratios.append(a / s)
        ok = None if a is None else a <= lim[q]
        rows.append(
            [
                q,
                UNITS[q],
                f"{s:.4f}",
                f"{fit[q]:.4f}" if q in fit else "-",
                f"{a:.4f}" if a is not None else "-",
                f"{a / s:.2f}" if a is not None else "-",
                f"{lim[q]:.3f}",
                ("yes" if ok else "NO") if a is not None else "-",
            ]
        )
        ratio_cls = z_class(a / s) if a is not None else ""
        limit_cls = "" if ok is None else ("z0" if ok else "z3")
        classes.append(["", "", "", "", "", ratio_cls, "", limit_cls])
    return rows, classes, _note(pred, ratios)


def _note(pred: dict, ratios: list[float]) -> str:
    mp = pred["marker_precision"]
    note = (
        "Predicted before any render by `prs-mocap plan` from the design scene "
        f"({pred['n_captures']} calibration captures, modelled marker noise "
        f"{mp['sigma_per_coordinate_rms_mm']:.4f} mm per coordinate); the plan is designed for "
        f"predicted SE <= {SE_FRACTION:.2g} x limit. Achieved: |estimate - truth| (distances "
        f"for A, S; angles for s_p, s_r); pose: RMS over {len(pred['pose_grid_q_mm'])} "
        "reachable poses against the true poses, spherical-joint frame."
    )
    if ratios:
        rms = float(np.sqrt(np.mean(np.square(ratios))))
        note += f" Normalised RMS of achieved / predicted: {rms:.2f}."
    return note


def predicted_rows(run: Path, ev: dict) -> tuple[list[list[str]] | None, str]:
    """(rows, note) of the section; rows None when the ML fit has not run."""
    rows, _, note = prediction_table(run, ev)
    return rows, note


def skipped_note(run: Path) -> str | None:
    """The paper method's skip reason, when it could not use the plan."""
    p = RunDir(run).skipped("paper")
    return read_json(p, "skip note")["reason"] if p.exists() else None
