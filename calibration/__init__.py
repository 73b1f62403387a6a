"""Kinematic calibration of the 3-PRS from labelled marker observations.

Public API:
    calibrate(method, observations, schedule, design_scene) -> dict   (api)
    evaluate(params, truth_params) -> dict                            (api)
    Observations, load_reconstruction, load_exact_markers              (observations)
    check_plan, PlanError                                             (plan)
    calibrate_paper (paper), calibrate_ml, cramer_rao (ml), validate (validation)
"""

from prs_mocap.calibration.api import calibrate, evaluate
from prs_mocap.calibration.ml import calibrate_ml, cramer_rao
from prs_mocap.calibration.observations import (
    Observations,
    from_arrays,
    load_exact_markers,
    load_reconstruction,
)
from prs_mocap.calibration.paper import calibrate_paper
from prs_mocap.calibration.plan_checks import PlanError, check_plan
from prs_mocap.calibration.validation import pose_errors, validate

__all__ = [
    "calibrate",
    "evaluate",
    "Observations",
    "from_arrays",
    "load_exact_markers",
    "load_reconstruction",
    "calibrate_paper",
    "calibrate_ml",
    "cramer_rao",
    "PlanError",
    "check_plan",
    "pose_errors",
    "validate",
]
