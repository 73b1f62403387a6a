"""Static trials as a mocap system records them: labelled per-frame 3D points.

A :class:`Trial` is what one static capture leaves after triangulation, frame
by frame: ``X`` (F, n, 3) marker positions in mm in the mocap system's world
frame, NaN where the marker was not triangulated in that frame (a gap), with
the frame rate.  This module is format-free: the image route fills a trial
from :class:`~prs_mocap.reconstruction.capture.CaptureResult` (:func:`labelled_frames`)
and keeps it as an .npz beside the capture (:func:`save_npz`, :func:`load_npz`);
formats/c3d_import.py reads and writes trials as C3D.

:func:`summarise` turns a trial into the per-marker records of
``RUN/reconstruction/<capture>.json``: the mean over the frames that see the
marker, and a covariance of that mean from the frame scatter plus a floor.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np

from prs_mocap.common.atomic import atomic_path
from prs_mocap.common.errors import RunFileError, UsageError

__all__ = [
    "Trial",
    "TrialConfig",
    "COMMON_SHAPES",
    "labelled_frames",
    "save_npz",
    "load_npz",
    "pooled_shape",
    "summarise",
    "unit_shape",
]


@dataclass
class Trial:
    """Labelled per-frame points of one static capture.

    labels: (n,) marker labels; X: (F, n, 3) mm, NaN = gap; rate_hz: frame rate.
    """

    labels: list[str]
    X: np.ndarray
    rate_hz: float

    def __post_init__(self) -> None:
        self.X = np.asarray(self.X, float).reshape(-1, len(self.labels), 3)

    @property
    def frames(self) -> int:
        return int(self.X.shape[0])


COMMON_SHAPES = ("trial", "own")


@dataclass(frozen=True)
class TrialConfig:
    """How a trial is summarised into one static observation per marker.

    The covariance of a marker's mean over n frames is
    ``S / n + common_ratio s P + cov_floor_mm^2 I``: S the marker's frame
    scatter (sample covariance), P a shape (3x3, det 1) and s the marker's scale
    in that shape (s = tr(P^-1 S) / 3).  S / n alone holds only if the frames
    are independent; a real system's frames share the camera calibration, the
    marker's centroid bias and slow drifts, none of which average out.  Two
    floors stand for them:

    common_ratio: the error common to all frames of a trial, as a fraction of one
      frame's scatter (variance ratio; the frames' correlation is
      common_ratio / (1 + common_ratio)).  The default 0.05 is the image route's
      own on the rendered default scene: its systematic centroid floor
      (sigma_sys_px 0.0075 px) against ~0.035 px of per-frame centroid noise
      gives 0.046 (5-95 %: 0.038-0.088) over its 600 markers.  With 120 frames
      this common part is 6 times the S / n part: it is most of the weight.
    common_shape: the shape P of that common part.
      "trial" (default): the mean of the unit-determinant shapes of the
      scatters of all the trial's markers.  A common error is a centroid bias
      carried through the triangulation: its shape is the camera geometry's,
      which the markers of one static capture share (seen from the same
      cameras, 2-4 m away, within half a metre of each other), not the frame
      noise of one marker's own blobs; and the pool is the mean of many
      markers' scatters, where one marker's 3x3 scatter from 120 frames has
      ~13 % noise in each element.  The round trip's ML parameters against the
      image route's, max |diff| / SE (RMS) over the 31 first-order parameters
      (benchmarks/bench_c3d_round_trip.py), "trial" against "own": rendered
      default scene 0.209 (0.125) against 0.425 (0.207); its seed-7 copy 0.497
      (0.249) against 0.558 (0.262); tests/data/as_built_mini.toml 1.37 (0.55)
      against 1.17 (0.61).
      "own": P is the marker's own scatter shape, i.e. cov = S (1/n +
      common_ratio) + cov_floor_mm^2 I.  A trial with one marker is "own".
    cov_floor_mm: isotropic sigma (mm) added in quadrature, for what the scatter
      cannot show at all (a real system's calibration error, say 0.02-0.05 mm
      for a Vicon's static repeatability); 0 by default.
    min_frames: a trial with fewer frames is refused, a marker seen in fewer
      frames is dropped (reported).
    min_presence: a marker seen in fewer than this fraction of the trial's
      frames is dropped (reported): a flickering trajectory is a ghost or a
      marker at the edge of visibility.
    """

    cov_floor_mm: float = 0.0
    common_ratio: float = 0.05
    common_shape: str = "trial"
    min_frames: int = 10
    min_presence: float = 0.5

    def __post_init__(self) -> None:
        if not (self.cov_floor_mm >= 0 and np.isfinite(self.cov_floor_mm)):
            raise UsageError(f"cov floor must be a finite sigma >= 0 mm, got {self.cov_floor_mm}")
        if not (self.common_ratio >= 0 and np.isfinite(self.common_ratio)):
            raise UsageError(
                f"common ratio must be a finite variance ratio >= 0, got {self.common_ratio}"
            )
        if self.min_frames < 2:
            raise UsageError(
                f"min frames must be >= 2 (a scatter needs two frames), got {self.min_frames}"
            )
        if not 0.0 <= self.min_presence <= 1.0:
            raise UsageError(f"min presence must be in [0, 1], got {self.min_presence}")
        if self.common_shape not in COMMON_SHAPES:
            raise UsageError(
                f"common shape must be one of {', '.join(COMMON_SHAPES)}, got {self.common_shape!r}"
            )


def labelled_frames(result, rate_hz: float) -> Trial:
    """The labelled per-frame points of a reconstructed capture, as a trial.

    ``result`` is a :class:`~prs_mocap.reconstruction.capture.CaptureResult`: its
    ``per_frame`` (F, P, 3) holds every triangulated point per frame and
    ``points`` (P, 3) their means; a label's point is the one whose mean is the
    label's ``xyz`` (the same float64 numbers, so the match is exact).
    """
    labels = sorted(result.markers)
    P = np.asarray(result.points, float).reshape(-1, 3)
    Xf = np.asarray(result.per_frame, float).reshape(-1, len(P), 3)
    idx = []
    for lab in labels:
        hit = np.flatnonzero((P == np.asarray(result.markers[lab]["xyz"], float)).all(axis=1))
        if len(hit) != 1:
            raise ValueError(
                f"capture {result.capture!r}: label {lab!r} matches {len(hit)} reconstructed points"
            )
        idx.append(int(hit[0]))
    return Trial(labels, Xf[:, idx] if idx else np.zeros((Xf.shape[0], 0, 3)), float(rate_hz))


def save_npz(path: str | os.PathLike, trial: Trial) -> None:
    """Atomic write of a trial as .npz (labels, X mm, rate_hz)."""
    with atomic_path(path, ".npz") as tmp, open(tmp, "wb") as fh:
        np.savez(fh, labels=np.array(trial.labels, dtype=str), X=trial.X, rate_hz=trial.rate_hz)


def load_npz(path: str | os.PathLike) -> Trial:
    with np.load(os.fspath(path)) as d:
        return Trial([str(s) for s in d["labels"]], d["X"], float(d["rate_hz"]))


@dataclass
class Summary:
    """markers: {label: record of the reconstruction schema}; dropped: {label: reason}."""

    markers: dict
    dropped: dict = field(default_factory=dict)


def unit_shape(S: np.ndarray) -> np.ndarray:
    """(k, 3, 3) covariances scaled to determinant 1 (their shapes); NaN where
    a covariance is not positive definite."""
    S = np.asarray(S, float).reshape(-1, 3, 3)
    with np.errstate(invalid="ignore"):
        det = np.linalg.det(S) if len(S) else np.zeros(0)
        pd = np.isfinite(det) & (det > 0)
        pd[pd] &= np.all(np.linalg.eigvalsh(S[pd]) > 0, axis=1)
        return np.where(
            pd[:, None, None], S / np.cbrt(np.where(pd, det, 1.0))[:, None, None], np.nan
        )


def pooled_shape(S: np.ndarray) -> np.ndarray | None:
    """The mean of the unit-determinant shapes of the positive-definite
    covariances among ``S`` (k, 3, 3), itself scaled to determinant 1; None if
    none is positive definite."""
    U = unit_shape(S)
    ok = np.isfinite(U).all(axis=(1, 2))
    if not ok.any():
        return None
    return unit_shape(U[ok].mean(axis=0))[0]


def summarise(trial: Trial, cfg: TrialConfig | None = None) -> Summary:
    """Per-marker mean, covariance of the mean and frame counts of a static trial.

    For marker m seen (no gap) in n_m frames: xyz = mean of those frames;
    cov = S_m / n_m + common_ratio s_m P + cov_floor_mm^2 I (mm^2), S_m the sample
    covariance (ddof 1) of its frames, P the common shape (TrialConfig.common_shape:
    pooled over the markers kept, or S_m's own), s_m = tr(P^-1 S_m) / 3 (with
    P = S_m's own shape this is S_m (1/n_m + common_ratio)).  n_views is None
    (a trial carries no per-view record) and rms_px None (no image residuals).
    Raises RunFileError if the trial has fewer than ``min_frames`` frames (the
    caller adds the file name).
    """
    cfg = cfg or TrialConfig()
    F = trial.frames
    if F < cfg.min_frames:
        raise RunFileError(
            f"{F} frames, fewer than the {cfg.min_frames} a static trial needs (--min-frames)"
        )
    X = trial.X
    ok = np.isfinite(X).all(axis=2)  # (F, n)
    n = ok.sum(axis=0)
    need = max(cfg.min_frames, int(np.ceil(cfg.min_presence * F)))
    Xz = np.where(ok[..., None], X, 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = Xz.sum(axis=0) / n[:, None]
        D = np.where(ok[..., None], X - mean[None], 0.0)
        S = np.einsum("fni,fnj->nij", D, D) / np.maximum(n - 1, 1)[:, None, None]
    kept = n >= need
    P = pooled_shape(S[kept]) if cfg.common_shape == "trial" and kept.sum() > 1 else None
    if P is None:  # "own": S (1/n + common_ratio)
        common = S
    else:  # s_m P, s_m = tr(P^-1 S_m) / 3
        common = np.trace(np.linalg.solve(P, S), axis1=1, axis2=2)[:, None, None] / 3.0 * P
    cov = (
        S / np.maximum(n, 1)[:, None, None]
        + cfg.common_ratio * common
        + cfg.cov_floor_mm**2 * np.eye(3)
    )
    std = np.sqrt(np.maximum(np.einsum("nii->ni", S), 0.0))
    out, dropped = {}, {}
    for j, lab in enumerate(trial.labels):
        if not kept[j]:
            dropped[lab] = f"seen in {int(n[j])} of {F} frames (needs {need})"
            continue
        out[lab] = {
            "xyz": mean[j].tolist(),
            "cov": cov[j].tolist(),
            "n_views": None,
            "rms_px": None,
            "scatter_mm": std[j].tolist(),
            "frames": int(n[j]),
        }
    return Summary(dict(sorted(out.items())), dropped)
