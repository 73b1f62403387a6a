"""Exports for other tools: marker trajectories as C3D, cameras in aniposelib's TOML layout.

C3D: one frame per reconstructed capture, in capture order (Phase I, Phase II,
validation), points in mm with their labels; a marker not reconstructed in a
capture is written as NaN with residual -1 (C3D's "invalid").  The capture ids
of the frames are in the EVENT-free parameter PRS_MOCAP:CAPTURES.
Trials: RUN/results/trials/<capture>.c3d, one per capture with every static
frame at the sensor rate, labels ``PRS:<label>``, as a mocap system exports a
trial (formats/c3d_trials.py), from the per-frame points the reconstruction
keeps in RUN/reconstruction/frames/<capture>.npz; `prs-mocap import-c3d` reads
them back.
Cameras: aniposelib's calibration TOML ([cam_<k>] name, size, matrix,
distortions, rotation (Rodrigues vector), translation; [metadata]).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import ezc3d
import numpy as np

from prs_mocap.common.atomic import atomic_path, write_text_atomic
from prs_mocap.common.io import read_json
from prs_mocap.common.rundir import RunDir
from prs_mocap.cameras.model import Camera


def reconstructed_trajectories(
    run: Path, capture_ids: list[str]
) -> tuple[list[str], list[str], np.ndarray]:
    """(captures present, labels, (3, n_labels, n_frames) mm with NaN where missing)."""
    recs = [
        (c, read_json(RunDir(run).reconstructed(c)))
        for c in capture_ids
        if RunDir(run).reconstructed(c).exists()
    ]
    labels = sorted({lab for _, r in recs for lab in r["markers"]})
    X = np.full((3, len(labels), len(recs)), np.nan)
    for f, (_, r) in enumerate(recs):
        for j, lab in enumerate(labels):
            if lab in r["markers"]:
                X[:, j, f] = r["markers"][lab]["xyz"]
    return [c for c, _ in recs], labels, X


def write_c3d(
    path: Path, labels: list[str], X: np.ndarray, rate_hz: float, captures: list[str]
) -> None:
    """Write (3, n, f) mm points with labels to a C3D file (atomic)."""
    c = ezc3d.c3d()
    c["parameters"]["POINT"]["RATE"]["value"] = [float(rate_hz)]
    c["parameters"]["POINT"]["LABELS"]["value"] = list(labels)
    c["parameters"]["POINT"]["UNITS"]["value"] = ["mm"]
    pts = np.ones((4, len(labels), X.shape[2]))
    pts[:3] = X
    c["data"]["points"] = pts
    # residuals: 0 valid, -1 invalid
    res = np.where(np.isnan(X).any(axis=0), -1.0, 0.0)[None]
    c["data"]["meta_points"] = {
        "residuals": res,
        "camera_masks": np.zeros((7, len(labels), X.shape[2]), bool),
    }
    c.add_parameter("PRS_MOCAP", "CAPTURES", list(captures))
    with atomic_path(path, suffix=".c3d") as tmp:
        c.write(str(tmp))


def anipose_toml(cams: list[Camera]) -> str:
    """Cameras in aniposelib's CameraGroup.dump() TOML layout."""

    def arr(a) -> str:
        a = np.asarray(a, float)
        if a.ndim == 1:
            return "[ " + ", ".join(repr(float(x)) for x in a) + ",]"
        return "[ " + ", ".join(arr(r) for r in a) + ",]"

    out = []
    for k, c in enumerate(cams):
        rvec, _ = cv2.Rodrigues(np.asarray(c.R, float))
        out += [
            f"[cam_{k}]",
            f'name = "{c.name}"',
            f"size = [ {c.width}, {c.height},]",
            f"matrix = {arr(c.K)}",
            f"distortions = {arr(c.dist)}",
            f"rotation = {arr(rvec.ravel())}",
            f"translation = {arr(c.t)}",
            "",
        ]
    out += ["[metadata]", 'units = "mm"', 'source = "prs-mocap"', ""]
    return "\n".join(out)


TRIAL_SUBJECT = "PRS"  # the subject prefix of the exported trials' labels


def export_trials(run: Path, capture_ids: list[str]) -> list[Path]:
    """RUN/results/trials/<capture>.c3d for every capture whose per-frame points are kept."""
    from prs_mocap.reconstruction.trials import load_npz

    from .c3d_trials import write_trial

    written = []
    for cid in capture_ids:
        src = RunDir(run).frames(cid)
        if src.exists():
            p = RunDir(run).trial_c3d(cid)
            write_trial(p, load_npz(src), subject=TRIAL_SUBJECT, capture=cid)
            written.append(p)
    return written


def export_run(run: Path, capture_ids: list[str], rate_hz: float) -> list[Path]:
    """RUN/results/markers.c3d, trials/<capture>.c3d and cameras_anipose.toml (what the run has)."""
    from prs_mocap.cameras.model import load_cameras

    written = export_trials(run, capture_ids)
    caps, labels, X = reconstructed_trajectories(run, capture_ids)
    if caps:
        p = RunDir(run).markers_c3d
        write_c3d(p, labels, X, rate_hz, caps)
        written.append(p)
    cam_file = RunDir(run).estimated_cameras
    if cam_file.exists():
        p = RunDir(run).anipose_cameras
        write_text_atomic(p, anipose_toml(load_cameras(cam_file)))
        written.append(p)
    return written
