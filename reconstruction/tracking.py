"""Frame-to-frame marker tracking: labelled 3D points of a stream of
multi-camera frames at camera speed.

The unlabelled path finds markers with no knowledge of the last frame: every
blob pair of every camera pair is a candidate (match_points), the tracks are
refined (refine_points) and labelled by the bodies' distance signatures
(label_points). A stream's next frame is nearly the last one, which a mocap
system uses: once every template marker is labelled, MarkerTracker predicts
each marker from its last two positions (constant velocity), takes the nearest
blob of every camera within gate_px of the prediction's projection as that
marker's view when the marker's prediction is that blob's nearest too (two
markers merged into one blob give one of them the view, and the residual
gate decides), and refines the views from the prediction. The frame is
accepted when every marker keeps min_views views within max_rms_px, and every
body's marker distances match its template within dist_tol_mm. Otherwise, or
while a marker is missing, the frame goes through the unlabelled path, with the
last labelled positions as the priors.

Both paths end in the same refinement (refine_points with sigma_px, from a
start it converges from). Where they keep the same views a tracked frame gives
the unlabelled path's points; they can differ where two markers' blobs merge
in a camera (benchmarks/bench_reconstruction.py compares both with the truth).

Input per frame: ideal (undistorted) blob centroids per camera, (n_c, 2) px.
Output: {label: (3,) world mm}.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Mapping

import numpy as np

from prs_mocap.cameras.model import Camera, CameraGroup
from prs_mocap.reconstruction.correspondence import MatchConfig, _gather, match_points
from prs_mocap.reconstruction.labelling import LabelConfig, label_points
from prs_mocap.reconstruction.triangulation import _geom, _to_cam, refine_points

__all__ = ["TrackConfig", "TrackedFrame", "MarkerTracker", "unlabelled_frame"]


@dataclass
class TrackConfig:
    """gate_px: a prediction's view is the nearest blob within this radius
    (ideal px): one frame's prediction error (the acceleration's, ~0.05 mm at
    2 m/s^2 and 200 Hz) plus the centroid noise, far inside it, and under half
    the spacing at which two blobs still separate; max_rms_px, min_views: the
    unlabelled path's track gates (MatchConfig); sigma_px: the refinement's
    centroid sigma (px), as the caller's unlabelled path uses; iterations:
    Gauss-Newton steps from the prediction (it stops when a step is < 1e-7 mm)."""

    gate_px: float = 3.0
    max_rms_px: float = 0.8
    min_views: int = 2
    sigma_px: float = 0.03
    iterations: int = 4

    def __post_init__(self) -> None:
        if not self.gate_px > 0:
            raise ValueError(f"TrackConfig.gate_px must be > 0, got {self.gate_px}")
        if self.min_views < 2:
            raise ValueError(f"TrackConfig.min_views must be >= 2, got {self.min_views}")


@dataclass
class TrackedFrame:
    """One frame's result: labels {label: (3,) mm}; tracked: True when the
    prediction path gave it, False when the unlabelled path did; warnings."""

    labels: dict
    tracked: bool
    warnings: list = field(default_factory=list)


def unlabelled_frame(
    cams: list[Camera],
    pts: list[np.ndarray],
    templates,
    priors: Mapping[str, np.ndarray],
    match: MatchConfig | None = None,
    label: LabelConfig | None = None,
    sigma_px: float = 0.03,
    iterations: int = 4,
) -> tuple[dict, list[str]]:
    """The unlabelled path on one frame: match_points, refine_points (sigma_px, from
    the match's points) and label_points with priors. Returns ({label: (3,) mm}, warnings)."""
    T, X0, warnings = match_points(cams, pts, match)
    if not len(T):
        return {}, warnings
    tri = refine_points(cams, _gather(pts, T), X0=X0, sigma=sigma_px, iterations=iterations)
    res = label_points(tri.X, templates, priors, label)
    return {lb: tri.X[i] for lb, i in res.labels.items()}, warnings + res.warnings


class MarkerTracker:
    """Labelled markers of a stream of frames (see the module docstring).

    cams: the cameras (ideal pixels are their undistorted coordinates);
    templates {body: {label: xyz body frame mm}}; priors {label: xyz world mm}
    for the first frame (the nominal model, as label_points takes them)."""

    def __init__(
        self,
        cams: list[Camera] | CameraGroup,
        templates: Mapping[str, Mapping[str, np.ndarray]],
        priors: Mapping[str, np.ndarray] | None = None,
        *,
        match: MatchConfig | None = None,
        label: LabelConfig | None = None,
        track: TrackConfig | None = None,
    ):
        self.cams = cams.cameras if isinstance(cams, CameraGroup) else list(cams)
        self.templates = {
            b: {lb: np.asarray(x, float) for lb, x in t.items()} for b, t in templates.items()
        }
        self.priors = {lb: np.asarray(x, float) for lb, x in (priors or {}).items()}
        self.match = match or MatchConfig()
        self.label = label or LabelConfig()
        self.cfg = track or TrackConfig()
        self.labels = [lb for t in self.templates.values() for lb in t]
        # the template's marker pairs within each body, for the rigidity check
        idx = {lb: i for i, lb in enumerate(self.labels)}
        pa, pb, dt = [], [], []
        for t in self.templates.values():
            ls = list(t)
            for i in range(len(ls)):
                for j in range(i + 1, len(ls)):
                    pa.append(idx[ls[i]])
                    pb.append(idx[ls[j]])
                    dt.append(float(np.linalg.norm(t[ls[i]] - t[ls[j]])))
        self._pa, self._pb, self._dt = np.array(pa, int), np.array(pb, int), np.array(dt)
        self._g = _geom(self.cams)
        self._X = self._V = (
            None  # last positions (L,3) and velocities (L,3) mm / frame, all markers
        )
        self.booted = 0  # frames that went through the unlabelled path

    def reset(self) -> None:
        """Forget the stream: the next frame goes through the unlabelled path."""
        self._X = self._V = None

    def frame(self, pts: list[np.ndarray]) -> TrackedFrame:
        """Labelled points of one frame from its ideal blob centroids per camera."""
        if len(pts) != len(self.cams):
            raise ValueError(
                f"MarkerTracker.frame: {len(pts)} blob lists for {len(self.cams)} cameras"
            )
        pts = [np.asarray(p, float).reshape(-1, 2) for p in pts]
        if self._X is not None:
            X = self._predicted(pts)
            if X is not None:
                self._V = X - self._X
                self._X = X
                return TrackedFrame(dict(zip(self.labels, X)), True)
            self.priors.update(zip(self.labels, self._X))  # the last frame's markers
        return self._boot(pts)

    # -------------------------------------------------------------- the paths
    def _predicted(self, pts: list[np.ndarray]) -> np.ndarray | None:
        """The prediction path: (L,3) mm, or None when a gate refuses the frame."""
        cfg = self.cfg
        Xp = self._X + self._V
        g = self._g
        C, L = len(self.cams), len(self.labels)
        Xc = _to_cam(g, Xp)  # (C,L,3)
        z = Xc[..., 2]
        if not np.all(z > 0):
            return None
        x, y = Xc[..., 0] / z, Xc[..., 1] / z
        proj = np.stack([g.fx * x + g.sk * y + g.cx, g.fy * y + g.cy], axis=-1)  # (C,L,2)
        nmax = max(len(p) for p in pts)
        if nmax == 0:
            return None
        pad = np.full((C, nmax, 2), 1e9)  # padding: never near
        for c, p in enumerate(pts):
            pad[c, : len(p)] = p
        d2 = ((proj[:, :, None, :] - pad[:, None]) ** 2).sum(-1)  # (C,L,nmax)
        k = d2.argmin(2)  # (C,L)
        cc, ll = np.indices((C, L))
        # the nearest blob within the gate, when the prediction is that blob's nearest too
        # (the unlabelled path takes the nearest blob to a track's projection)
        one = (d2[cc, ll, k] < cfg.gate_px**2) & (d2.argmin(1)[cc, k] == ll)
        uv = np.where(one[..., None], pad[cc, k], np.nan)
        tri = refine_points(self.cams, uv, X0=Xp, sigma=cfg.sigma_px, iterations=cfg.iterations)
        if np.any(tri.n_views < cfg.min_views) or not np.all(tri.rms_px <= cfg.max_rms_px):
            return None
        d = np.linalg.norm(tri.X[self._pa] - tri.X[self._pb], axis=1)
        if not np.all(np.abs(d - self._dt) < self.label.dist_tol_mm):
            return None
        return tri.X

    def _boot(self, pts: list[np.ndarray]) -> TrackedFrame:
        """The unlabelled path; the stream's state restarts from its labels."""
        self.booted += 1
        labels, warnings = unlabelled_frame(
            self.cams,
            pts,
            self.templates,
            self.priors,
            self.match,
            self.label,
            self.cfg.sigma_px,
            self.cfg.iterations,
        )
        self.priors.update(labels)
        if all(lb in labels for lb in self.labels):
            X = np.array([labels[lb] for lb in self.labels])
            self._V = X - self._X if self._X is not None else np.zeros_like(X)
            self._X = X
        else:
            self._X = self._V = None
        return TrackedFrame(labels, False, warnings)
