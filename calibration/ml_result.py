"""The result of the maximum-likelihood identification (prs_mocap.calibration.ml).

MLParameters holds what RUN/results/parameters_ml.json records: the paper's
parameters of the fitted geometry (Table 1 keys), their standard errors and
covariance, the fit's statistics and the as-built model.  ``to_dict()`` is that
file's layout (keys in this order; calibrate() adds "validation" and "details").

Units: mm for points, lengths and offsets; degrees in the *_deg keys; unit vectors
in s_p, s_r, rail_dir and axis_dir; every vector in the world (L-frame) frame.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

__all__ = ["KeyCovariance", "MLCameraTerm", "MLModel", "MLParameters", "Observability"]

# a flat parameter set in the KEYS layout of prs_mocap.calibration.ml: s_p, s_r, A, S
# (3 x 3 each), l (3,), r_p, alpha_deg, beta_deg (floats), q_offset (3,)
ParameterSet = dict


@dataclass
class KeyCovariance:
    """Covariance of the flat parameter keys: ``keys`` their names (key_names() order),
    ``matrix`` (K, K) in the keys' units squared (mm^2, deg^2, unit-vector components)."""

    keys: list[str]
    matrix: np.ndarray

    def to_dict(self) -> dict:
        return {"keys": self.keys, "matrix": self.matrix.tolist()}


@dataclass
class MLCameraTerm:
    """The cameras' uncertainty the standard errors carry (calibration/camera_term.py):
    the cameras of the covariance, its frame ("world": the L-frame's), the bundle's
    residual sigma per axis (px) and the per-view centroid bias common to all
    captures (px)."""

    cameras: list[str]
    frame: str
    sigma_px: float
    view_bias_px: float

    def to_dict(self) -> dict:
        return {
            "cameras": self.cameras,
            "frame": self.frame,
            "sigma_px": self.sigma_px,
            "view_bias_px": self.view_bias_px,
        }


@dataclass
class Observability:
    """Observability of the plan: condition number of the column-scaled Jacobian and
    Borm & Menq's O1 = (sigma_1 ... sigma_m)^(1/m) / sqrt(n) (dimensionless)."""

    condition: float
    O1: float

    def to_dict(self) -> dict:
        return {"condition": self.condition, "O1": self.O1}


@dataclass
class MLModel:
    """The fitted as-built model in the ML gauge (each rail origin held at the design's
    along the design s_p): per leg the rail origin (mm), rail direction and revolute
    axis (unit), leg length (mm) and platform joint (mm, platform frame); each
    marker's position in its body frame (mm).  ``design_rail_origin`` (mm): the
    design's rail origins, the gauge's reference, set by calibrate()."""

    Q_OFFSET_NOTE: ClassVar[str] = "relative to the design rail origin along s_p (gauge)"

    rail_origin: list[list[float]]
    rail_dir: list[list[float]]
    axis_dir: list[list[float]]
    leg_length: list[float]
    joint_platform: list[list[float]]
    markers: dict[str, list[float]]
    design_rail_origin: list[list[float]] | None = None

    def to_dict(self) -> dict:
        out = {
            "rail_origin": self.rail_origin,
            "rail_dir": self.rail_dir,
            "axis_dir": self.axis_dir,
            "leg_length": self.leg_length,
            "joint_platform": self.joint_platform,
            "q_offset_note": self.Q_OFFSET_NOTE,
            "markers": self.markers,
        }
        if self.design_rail_origin is not None:
            out["design_rail_origin"] = self.design_rail_origin
        return out


@dataclass
class MLParameters:
    """The identified parameters and the fit's statistics.

    s_p, s_r (3 x 3, unit), A, S (3 x 3, mm), l (3,) mm, r_p mm, alpha_deg, beta_deg
    (deg): the paper's parameters of the fitted geometry (prs_mocap.rig.truth);
    q_offset (3,) mm: the actuator zero offsets in the ML gauge (MLModel).
    """

    s_p: list[list[float]]
    s_r: list[list[float]]
    A: list[list[float]]
    S: list[list[float]]
    l: list[float]
    r_p: float
    alpha_deg: float
    beta_deg: float
    q_offset: list[float]
    standard_errors: ParameterSet  # of every key, cameras' term included when given
    covariance: KeyCovariance
    standard_errors_markers: ParameterSet  # from the markers' covariances alone
    camera_term: MLCameraTerm | None
    observability: Observability
    rank: int  # free parameters after the gauge and rank fixes
    n_parameters: int  # parameters of the model
    n_observations: int  # whitened residual rows (3 per observed marker)
    fixed_parameters: list[str]  # gauge-fixed, then rank-deficient parameter names
    rank_deficient_fixed: list[str]  # fixed by the rank check at the start
    residual_rms_mm: float  # RMS of the raw (unwhitened) marker residuals, mm
    s2: float  # residual variance factor r^T r / (n - m) of the whitened residuals
    weighted: bool  # residuals whitened by the markers' covariances
    nfev: int  # residual evaluations of the solver
    status: int  # scipy.optimize.least_squares status
    model: MLModel

    def to_dict(self) -> dict:
        """The JSON layout of RUN/results/parameters_ml.json (before calibrate()'s extras)."""
        out = {k: getattr(self, k) for k in _PLAIN_BEFORE}
        out.update(
            standard_errors=self.standard_errors,
            covariance=self.covariance.to_dict(),
            standard_errors_markers=self.standard_errors_markers,
            camera_term=None if self.camera_term is None else self.camera_term.to_dict(),
            observability=self.observability.to_dict(),
        )
        out.update({k: getattr(self, k) for k in _PLAIN_AFTER})
        out["model"] = self.model.to_dict()
        return out


_PLAIN_BEFORE = ("s_p", "s_r", "A", "S", "l", "r_p", "alpha_deg", "beta_deg", "q_offset")
_PLAIN_AFTER = (
    "rank",
    "n_parameters",
    "n_observations",
    "fixed_parameters",
    "rank_deficient_fixed",
    "residual_rms_mm",
    "s2",
    "weighted",
    "nfev",
    "status",
)
