"""Static trials as C3D files, the way a Vicon, OptiTrack or Qualisys system exports them.

One file per trial: POINT:LABELS (often ``Subject:marker``), POINT:UNITS (mm,
cm or m), POINT:RATE, per-frame points and residuals; a gap (marker not
reconstructed in a frame) is a residual < 0, or a point of exact zeros, or
NaN (ezc3d turns residual < 0 into NaN on reading).  The binary format is
ezc3d's business; this module only maps a file to a
:class:`prs_mocap.reconstruction.trials.Trial` (mm) and back.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import ezc3d
import numpy as np

from prs_mocap.common.atomic import atomic_path
from prs_mocap.common.errors import MissingFileError, RunFileError
from prs_mocap.reconstruction.trials import Trial

UNITS_TO_MM = {"mm": 1.0, "cm": 10.0, "m": 1000.0}


@dataclass
class C3DTrial:
    """A trial read from a C3D file: the points in mm, with the file's own labels (prefix kept)."""

    path: Path
    raw_labels: list[str]
    trial: Trial
    units: str
    gaps: int  # (frame, marker) samples marked as gaps


def _labels(point: dict) -> list[str]:
    """POINT:LABELS, continued in LABELS2, LABELS3, ... when a file has more than 255 points."""
    out = list(point["LABELS"]["value"])
    k = 2
    while f"LABELS{k}" in point:
        out += list(point[f"LABELS{k}"]["value"])
        k += 1
    return [s.strip() for s in out]


def read_trial(path: str | Path) -> C3DTrial:
    """Read a C3D trial; points converted to mm, gaps to NaN.  Errors name the file."""
    p = Path(path)
    if not p.is_file():
        raise MissingFileError(f"{p}: trial not found")
    try:
        c = ezc3d.c3d(str(p))
    except Exception as e:  # ezc3d raises plain RuntimeError/IOError on a bad file
        raise RunFileError(f"{p}: not a readable C3D file ({e})") from None
    point = c["parameters"]["POINT"]
    units = "".join(point["UNITS"]["value"]).strip().lower() if "UNITS" in point else "mm"
    if units not in UNITS_TO_MM:
        raise RunFileError(
            f"{p}: POINT:UNITS is {units!r}; expected one of {', '.join(UNITS_TO_MM)}"
        )
    n = int(point["USED"]["value"][0])
    labels = _labels(point)[:n]
    if len(labels) != n:
        raise RunFileError(f"{p}: POINT:USED is {n} but POINT:LABELS has {len(labels)} labels")
    rate = float(point["RATE"]["value"][0])
    pts = np.asarray(c["data"]["points"], float)[:3, :n]  # (3, n, F) file units
    res = (
        np.asarray(c["data"]["meta_points"]["residuals"], float).reshape(-1, n, pts.shape[2])[0]
        if n
        else np.zeros((0, pts.shape[2]))
    )
    X = pts.transpose(2, 1, 0) * UNITS_TO_MM[units]  # (F, n, 3) mm
    gap = ~np.isfinite(X).all(axis=2) | (X == 0).all(axis=2) | (res.T < 0)
    X[gap] = np.nan
    return C3DTrial(p, labels, Trial(labels, X, rate), units, int(gap.sum()))


def write_trial(path: str | Path, trial: Trial, subject: str = "", capture: str = "") -> None:
    """Write a trial (mm) as a C3D file (atomic), labels ``subject:label``, gaps as residual -1.

    ``capture`` goes to the parameter PRS_MOCAP:CAPTURE (a real system's trial
    has its own name; the importer does not need it)."""
    p = Path(path)
    labels = [f"{subject}:{lab}" if subject else lab for lab in trial.labels]
    X = trial.X  # (F, n, 3)
    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [float(trial.rate_hz)]
    c["parameters"]["POINT"]["LABELS"]["value"] = labels
    c["parameters"]["POINT"]["UNITS"]["value"] = ["mm"]
    pts = np.ones((4, len(labels), X.shape[0]))
    pts[:3] = X.transpose(2, 1, 0)
    c["data"]["points"] = pts
    # residuals: 0 valid (no per-frame residual kept), -1 a gap
    res = np.where(np.isnan(X).any(axis=2).T, -1.0, 0.0)[None]
    c["data"]["meta_points"] = {
        "residuals": res,
        "camera_masks": np.zeros((7, len(labels), X.shape[0]), bool),
    }
    if capture:
        c.add_parameter("PRS_MOCAP", "CAPTURE", [capture])
    with atomic_path(p, ".c3d") as tmp:
        c.write(str(tmp))
