"""The covariance of a set of calibrated cameras: the file type RUN/cameras/covariance.json.

Written by the camera calibration (cameras/calibration/covariance.py), read by the
kinematic calibration (calibration/camera_term.py).  Parameters per camera, in
Camera.to_params order: rotation vector (3, rad), t (3, mm), fx, fy, cx, cy
(px), k1, k2; the frame is the world (L-frame) frame, or the root camera's
when the run had no L-frame.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from prs_mocap.common.errors import RunFileError
from prs_mocap.common.io import write_json

__all__ = ["CameraCovariance", "PARAMS", "N_CAM"]

PARAMS = ("rx", "ry", "rz", "tx", "ty", "tz", "fx", "fy", "cx", "cy", "k1", "k2")
N_CAM = len(PARAMS)


@dataclass
class CameraCovariance:
    """Covariance (12 C, 12 C) of the cameras ``names`` (PARAMS order per camera, camera-major),
    in ``frame`` ("world": the L-frame's; "root camera" without an L-frame); ``sigma_px`` the
    bundle's residual sigma per axis, ``observations`` its residual rows."""

    names: list[str]
    matrix: np.ndarray
    frame: str
    sigma_px: float
    observations: int

    def block(self, names: list[str]) -> np.ndarray:
        """The covariance of the cameras ``names`` (in that order)."""
        idx = np.concatenate([N_CAM * self.names.index(n) + np.arange(N_CAM) for n in names])
        return self.matrix[np.ix_(idx, idx)]

    def standard_errors(self) -> dict[str, dict[str, float]]:
        se = np.sqrt(np.maximum(np.diag(self.matrix), 0.0)).reshape(-1, N_CAM)
        return {n: dict(zip(PARAMS, map(float, s))) for n, s in zip(self.names, se)}

    def to_json(self) -> dict:
        return {
            "cameras": list(self.names),
            "parameters": list(PARAMS),
            "frame": self.frame,
            "units": "rad (rx, ry, rz), mm (tx, ty, tz), px (fx, fy, cx, cy), 1 (k1, k2)",
            "sigma_px": self.sigma_px,
            "observations": self.observations,
            "standard_errors": self.standard_errors(),
            "matrix": self.matrix.tolist(),
        }

    def save(self, path: str | Path) -> None:
        write_json(path, self.to_json(), indent=None)

    @classmethod
    def load(cls, path: str | Path) -> "CameraCovariance":
        path = Path(path)
        try:
            d = json.loads(path.read_text())
            names = [str(n) for n in d["cameras"]]
            M = np.asarray(d["matrix"], float)
            out = cls(names, M, str(d["frame"]), float(d["sigma_px"]), int(d["observations"]))
        except (OSError, ValueError, KeyError, TypeError) as e:
            raise RunFileError(
                f"{path}: not a camera covariance file ({type(e).__name__}: {e})"
            ) from None
        if M.shape != (N_CAM * len(names),) * 2 or not np.all(np.isfinite(M)):
            raise RunFileError(
                f"{path}: 'matrix' must be a finite {N_CAM * len(names)} x "
                f"{N_CAM * len(names)} matrix for cameras {names}"
            )
        return out
