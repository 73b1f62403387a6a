"""Reconstruct one static capture: images -> sensor frames -> blobs -> masks ->
per-camera blob tracks -> correspondence (once, on the mean centroids) ->
per-frame triangulation -> 120-frame mean, scatter and covariance -> labels.

Units: mm (world = manipulator base frame, z up), px. The per-blob centroid
sigma is measured from the frame-to-frame scatter of that blob in the capture
(floored at sigma_min_px); the covariance of the mean is per-frame covariance /
n_frames plus a systematic centroid floor sigma_sys_px (centroid bias that
does not average out over frames), propagated through the same normal matrix.
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass, field
from typing import Mapping

import numpy as np
from scipy.spatial import cKDTree
from scipy.special import chdtrc  # chi-square survival function (scipy.stats costs ~1 s to import)

from prs_mocap.common.io import write_json

from prs_mocap.reconstruction.blobs import BlobConfig, Blobs, detect_blobs_many
from prs_mocap.cameras.model import Camera, CameraGroup
from prs_mocap.reconstruction.correspondence import MatchConfig, match_views
from prs_mocap.reconstruction.flux import flux_outliers, window_flux
from prs_mocap.reconstruction.labelling import LabelConfig, label_points
from prs_mocap.reconstruction.masks import CameraMask, apply_masks
from prs_mocap.reconstruction.occlusion import Solid, keep_two_views, view_clearance_mm
from prs_mocap.reconstruction.sensor import SensorModel, frame_rng
from prs_mocap.reconstruction.triangulation import refine_points

__all__ = ["ReconConfig", "CaptureResult", "reconstruct_capture", "link_blobs", "sensor_and_blobs"]


def sensor_and_blobs(scene) -> tuple[SensorModel, BlobConfig]:
    """The sensor model and blob detector of a scene's [sensor] and [blobs] sections
    (any object with those two dataclass attributes: rig's Scene, as read from
    RUN/design.toml); shared by the reconstruction and camera-calibration stages."""
    return (
        SensorModel(**dataclasses.asdict(scene.sensor)),
        BlobConfig(**dataclasses.asdict(scene.blobs)),
    )


@dataclass
class ReconConfig:
    link_px: float = 1.0  # max centroid motion between frames of a static capture (px)
    min_presence: float = 0.5  # a blob must be seen in this fraction of frames
    sigma_min_px: float = 0.005  # floor of the measured per-blob sigma (px)
    # systematic centroid error floor of the mean (px): the render's own centroid
    # bias, 0.0069-0.0074 px RMS on clean views of the 32-sample default renders
    # (reconstruction/blobs.py, weight_floor); 0.011 px before weight_floor 0
    sigma_sys_px: float = 0.0075
    # the part of a marker image's centroid bias that repeats over captures, per axis and
    # per (label, camera) (px): it does not average over captures, so the ML and the
    # planner carry it as a term common to all captures (calibration/camera_term.py).
    # 0.005 px: the render's centroid floor that more samples do not lower (0.0046 px,
    # benchmarks/bench_render.py --skip-cost --curve 32,256,1024,4096); with it the ML's
    # and the planner's SEs meet the achieved errors (benchmarks/bench_plan_predictions.py)
    view_bias_px: float = 0.005
    split_sigma_factor: float = 10.0  # sigma inflation for SPLIT blobs
    outlier_sigma: float = 5.0  # per-view normalised residual gate on the mean
    full_presence: float = 0.95  # a view seen in fewer frames is a partial view (below)
    # views of one marker agree in normalised flux to 0.44 % RMS on the rendered
    # default scene, so 1.5 % is a 3.4-sigma gate (reconstruction/flux.py); 0: off
    flux_tol: float = 0.015
    flux_margin_px: float = 2.5  # flux window radius = core radius + this (px)
    # views a known solid may cut into (reconstruction/occlusion.py), from the design
    # bodies at the commanded pose: on the rendered default scene, isolated leg-marker
    # views with a solid within 5 mm of the silhouette cone had 0.02-0.4 px centroid
    # errors (0.0095 px RMS at 5-10 mm); with a cylinder's strobe glint within 4 mm of
    # the disc 0.012-0.12 px RMS (0.0074 px at 4-7 mm, 0.0071 px beyond 20 mm)
    hidden_margin_mm: float = 5.0
    glint_margin_mm: float = 4.0
    # views those margins keep, but within marginal_mm more of them, are marginal: the
    # as-built bodies and the glued markers sit ~1 mm each from the drawing the margins
    # are measured on. A point of 3 or more views whose views disagree (chi-square
    # p-value < marginal_p) drops the view whose removal agrees best, if that one is
    # marginal (_drop_marginal_views): a 3-view point with one view biased by 0.06 px is
    # 2-3 sigma in each residual, under outlier_sigma, but p ~ 0.002 as a whole
    marginal_mm: float = 3.0
    marginal_p: float = 0.01
    match: MatchConfig = field(default_factory=MatchConfig)
    label: LabelConfig = field(default_factory=LabelConfig)


@dataclass
class CaptureResult:
    capture: str
    markers: dict
    unlabelled: list
    frames: int
    scatter_mm: dict
    warnings: list
    points: np.ndarray = field(repr=False, default=None)  # (P,3) mean xyz mm
    per_frame: np.ndarray = field(repr=False, default=None)  # (F,P,3) mm
    tracks: np.ndarray = field(repr=False, default=None)  # (P,C) blob-track ids
    blob_sigma: dict = field(repr=False, default_factory=dict)  # camera -> (n,) px

    def to_json(self) -> dict:
        return {
            "capture": self.capture,
            "markers": self.markers,
            "unlabelled": self.unlabelled,
            "frames": self.frames,
            "scatter_mm": self.scatter_mm,
            "warnings": self.warnings,
        }

    def save(self, path: str | os.PathLike) -> None:
        """Atomic write of to_json() (RUN/reconstruction/<capture>.json)."""
        write_json(path, self.to_json(), indent=1, newline=False)


def link_blobs(frames: list[Blobs], link_px: float, min_presence: float):
    """Link the blobs of a static capture's frames into per-blob tracks.

    A track's reference is where its blob was first seen.  Frame by frame, each blob
    joins the nearest reference within link_px (the first blob of the frame to name
    a reference takes it); every other blob starts a track of its own.

    Returns xy (F, n, 2) px (NaN where missing), flags (n,) OR of the flags,
    area (n,) mean core area (px) over the frames that see the blob.
    """
    F = len(frames)
    refs = np.zeros((0, 2))
    tree = None  # of refs, rebuilt when a track starts
    parts: list[tuple[int, np.ndarray, Blobs]] = []  # (frame, track of each blob, blobs)
    for f, b in enumerate(frames):
        xy = b.xy
        if len(xy) == 0:
            continue
        track = np.full(len(xy), -1, np.int64)
        if len(refs):
            if tree is None:
                tree = cKDTree(refs)
            d, k = tree.query(xy, distance_upper_bound=link_px)
            near = np.flatnonzero(np.isfinite(d))
            first = near[np.unique(k[near], return_index=True)[1]]
            track[first] = k[first]
        new = np.flatnonzero(track < 0)
        if new.size:
            track[new] = len(refs) + np.arange(new.size)
            refs = np.concatenate([refs, xy[new]])
            tree = None
        parts.append((f, track, b))
    n = len(refs)
    out = np.full((F, n, 2), np.nan)
    fl = np.zeros(n, np.int64)
    area = np.zeros(n)
    if parts:
        tr = np.concatenate([t for _, t, _ in parts])
        fr = np.concatenate([np.full(t.size, f) for f, t, _ in parts])
        out[fr, tr] = np.concatenate([b.xy for _, _, b in parts])
        np.bitwise_or.at(fl, tr, np.concatenate([b.flags for _, _, b in parts]).astype(np.int64))
        # in frame order, as the tracks grow: the same sums as one blob at a time
        np.add.at(area, tr, np.concatenate([b.area for _, _, b in parts]).astype(np.float64))
    seen = np.isfinite(out[..., 0]).sum(0)
    keep = seen >= max(1, int(np.ceil(min_presence * F)))
    if not n:
        return out[:, keep], np.zeros(0, np.uint8), np.zeros(0)
    return out[:, keep], fl.astype(np.uint8)[keep], (area / np.maximum(seen, 1))[keep]


def _gather(
    tracks: np.ndarray, per_cam: list[np.ndarray], tail: tuple = (), fill: float = np.nan
) -> np.ndarray:
    """(C, P, *tail) array: per_cam[c][tracks[p, c]] where camera c sees point p
    (tracks (P, C) >= 0), fill elsewhere."""
    P, C = tracks.shape
    out = np.full((C, P, *tail), fill)
    for c in range(C):
        s = tracks[:, c] >= 0
        out[c, s] = per_cam[c][tracks[s, c]]
    return out


def _camera_tracks(
    img: np.ndarray | None,
    cam: Camera,
    sensor: SensorModel,
    blob_cfg: BlobConfig,
    masks: Mapping[str, CameraMask] | None,
    seed: int,
    capture: str,
    cfg: ReconConfig,
    warnings: list[str],
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One camera's blob tracks over the capture's sensor frames: ideal pixels
    (F, n, 2) (NaN where a frame misses the blob), OR-ed flags (n,) and the window
    flux (n,) of each track on the mean frame.  No image or a wrong size: no tracks."""
    F = sensor.frames
    empty = (np.full((F, 0, 2), np.nan), np.zeros(0, np.uint8), np.zeros(0))
    if img is None:
        warnings.append(f"capture {capture!r} camera {cam.name!r}: no image")
        return empty
    if img.shape != (cam.height, cam.width):
        warnings.append(
            f"capture {capture!r} camera {cam.name!r}: image {img.shape} "
            f"!= camera {(cam.height, cam.width)}; skipped"
        )
        return empty
    floor = blob_cfg.frame_floor()
    rng = frame_rng(seed, capture, cam.name)
    fb = []
    nsat = 0
    # frame sum for the flux test, over the pixels the sensor simulates (the
    # others are 0 in every frame): ~1/100 of the image
    pix = sensor.simulated_pixels(img, floor)
    acc = np.zeros(img.size)
    for frames in sensor.frame_chunks(img, rng, floor=floor, pixels=pix):
        for frame in frames:
            if pix is None:
                acc += frame.reshape(-1)
            else:
                acc[pix] += frame.reshape(-1)[pix]
        # the chunk's frames in one pass: the same blobs as one by one
        for b in detect_blobs_many(frames, blob_cfg, candidates=[pix] * len(frames)):
            b = apply_masks(b, cam.name, masks)
            nsat += int((~b.valid).sum())
            fb.append(b.select(b.valid))
    if nsat:
        warnings.append(
            f"camera {cam.name!r}: {nsat} saturated blob detections rejected over {F} frames"
        )
    xy, fl, area = link_blobs(fb, cfg.link_px, cfg.min_presence)
    if xy.shape[1] == 0:
        warnings.append(f"capture {capture!r} camera {cam.name!r}: no blobs")
    # the window holds the blob's core, its anti-aliased rim and the sensor's
    # faint fringe: core radius + flux_margin_px
    with np.errstate(invalid="ignore"):
        centre = np.nanmean(xy, axis=0) if xy.shape[1] else np.zeros((0, 2))
    flux = window_flux(
        acc.reshape(img.shape) / max(F, 1), centre, np.sqrt(area / np.pi) + cfg.flux_margin_px
    )
    # distorted -> ideal px
    shp = xy.shape
    ideal = cam.undistort_points(xy.reshape(-1, 2)).reshape(shp) if shp[1] else xy
    return ideal, fl, flux


def _track_sigmas(
    per_cam_xy: list[np.ndarray], per_cam_flags: list[np.ndarray], F: int, cfg: ReconConfig
) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Per-blob centroid sigma (px) from the frame-to-frame scatter (pooled x, y;
    floored, inflated for SPLIT blobs) and the mean centroid (n, 2) of every track."""
    sig = []
    mean_pts = []
    for xy, fl in zip(per_cam_xy, per_cam_flags):
        with np.errstate(invalid="ignore"):
            m = np.nanmean(xy, axis=0) if xy.shape[1] else np.zeros((0, 2))
            s = (
                np.sqrt(np.nanmean(np.nanvar(xy, axis=0, ddof=1), axis=-1))
                if xy.shape[1] and F > 1
                else np.full(xy.shape[1], cfg.sigma_min_px)
            )
        s = np.maximum(np.nan_to_num(s, nan=cfg.sigma_min_px), cfg.sigma_min_px)
        s = np.where((fl & 2) > 0, s * cfg.split_sigma_factor, s)
        sig.append(s)
        mean_pts.append(m)
    return sig, mean_pts


def _frame_counts(tracks: np.ndarray, per_cam_xy: list[np.ndarray]) -> np.ndarray:
    """(C, P) number of frames in which each view of each point is seen."""
    P, C = tracks.shape
    nobs = np.zeros((C, P))
    for c in range(C):
        s = tracks[:, c] >= 0
        if np.any(s):
            nobs[c, s] = np.isfinite(per_cam_xy[c][:, tracks[s, c], 0]).sum(0)
    return nobs


def _drop_partial_views(tracks: np.ndarray, nobs: np.ndarray, F: int, cfg: ReconConfig) -> int:
    """Drop (in place) the views seen in fewer than full_presence of the frames where
    the point keeps two full views; returns how many.

    A blob that comes and goes under the sensor noise is at the edge of
    visibility, most often a crescent of a partly occluded marker whose centroid
    is off by tenths of a pixel while its frame-to-frame scatter makes it look
    merely noisy (the residual gate of _drop_outlier_views would keep it)."""
    partial = (tracks >= 0) & (nobs.T < cfg.full_presence * F)
    full = ((tracks >= 0) & ~partial).sum(1) >= 2
    drop = partial & full[:, None]
    tracks[drop] = -1
    nobs[drop.T] = 0
    return int(drop.sum())


def _drop_hidden_views(
    tracks: np.ndarray,
    nobs: np.ndarray,
    X0: np.ndarray,
    cams: list[Camera],
    solids: list[Solid],
    marker_radius_mm: float,
    cfg: ReconConfig,
) -> tuple[int, np.ndarray]:
    """Drop (in place) the views a body of the design may cut into or glint into
    (reconstruction/occlusion.py), the riskiest first, while a point keeps two
    views; returns how many, and the (C, P) kept views within cfg.marginal_mm of a
    margin (marginal)."""
    centres = np.array([c.center for c in cams])
    clear = view_clearance_mm(
        centres, X0, marker_radius_mm, solids, cfg.hidden_margin_mm, cfg.glint_margin_mm
    )
    seen = tracks >= 0  # (P, C)
    drop = seen & ~keep_two_views(seen, clear.T)
    tracks[drop] = -1
    nobs[drop.T] = 0
    return int(drop.sum()), (clear < cfg.marginal_mm) & (tracks.T >= 0)


def _drop_flux_outliers(
    tracks: np.ndarray,
    nobs: np.ndarray,
    X0: np.ndarray,
    cams: list[Camera],
    per_cam_flux: list[np.ndarray],
    cfg: ReconConfig,
) -> int:
    """Photometric test (reconstruction/flux.py): drop (in place) the views whose flux,
    normalised for distance and field angle, disagrees with the marker's other
    views (partly hidden, or a neighbour's light in it); returns how many."""
    C, P = nobs.shape
    dist = np.full((C, P), np.nan)
    cos_t = np.full((C, P), np.nan)
    for c, cam in enumerate(cams):
        Xc = cam.to_camera(np.nan_to_num(X0))
        dist[c] = np.linalg.norm(Xc, axis=1)
        cos_t[c] = Xc[:, 2] / np.maximum(dist[c], 1e-9)
    odd = flux_outliers(_gather(tracks, per_cam_flux), dist, cos_t, cfg.flux_tol)
    odd &= np.isfinite(X0[:, 0])[None, :]
    tracks[odd.T] = -1
    nobs[odd] = 0
    return int(odd.sum())


def _drop_outlier_views(
    tracks: np.ndarray,
    cams: list[Camera],
    mean_pts: list[np.ndarray],
    sig_mean: np.ndarray,
    cfg: ReconConfig,
):
    """Drop (in place) the worst view of each point while its normalised residual on
    the mean centroids exceeds outlier_sigma and the point keeps three views
    (occluded, crescent or split blobs); returns (refined mean points, their
    observations (C, P, 2) ideal px, how many views were dropped)."""
    C = len(cams)
    P = len(tracks)
    n_dropped = 0
    for _ in range(C):
        uvm = _gather(tracks, mean_pts, (2,))
        tm = refine_points(cams, uvm, sigma=sig_mean, iterations=8)
        rn = np.linalg.norm(tm.residuals, axis=-1) / sig_mean  # (C,P)
        rn = np.where(np.isfinite(rn), rn, -1.0)
        worst = np.argmax(rn, axis=0)
        bad = (rn[worst, np.arange(P)] > cfg.outlier_sigma) & ((tracks >= 0).sum(1) > 2)
        if not np.any(bad):
            break
        tracks[np.flatnonzero(bad), worst[bad]] = -1
        n_dropped += int(bad.sum())
    return tm, uvm, n_dropped


def _drop_marginal_views(
    tracks: np.ndarray,
    cams: list[Camera],
    mean_pts: list[np.ndarray],
    sig_mean: np.ndarray,
    marginal: np.ndarray,
    tm,
    cfg: ReconConfig,
):
    """Drop (in place) a view of each point of three or more views whose mean centroids
    disagree beyond their sigmas (chi-square p-value below cfg.marginal_p): the view
    whose removal leaves the smallest chi-square, when that one is marginal ((C, P)
    bool, _drop_hidden_views), again while the test fails. A point whose culprit is
    not marginal keeps its views (the 5-sigma gate had its chance). tm: the points as
    they stand; returns (refined mean points, their observations (C, P, 2) ideal px,
    how many views were dropped)."""
    C = len(cams)
    n_dropped = 0
    uvm = _gather(tracks, mean_pts, (2,))
    for _ in range(C):
        kept = tracks.T >= 0  # (C, P)
        n = kept.sum(0)
        with np.errstate(invalid="ignore"):
            p = chdtrc(np.maximum(2 * n - 3, 1), np.nan_to_num(tm.chi2, nan=0.0))
        sel = np.flatnonzero((n > 2) & (p < cfg.marginal_p) & (marginal & kept).any(0))
        if sel.size == 0:
            break
        left = np.full((C, sel.size), np.inf)  # chi-square without view c
        for c in range(C):
            on = kept[c, sel]
            if not on.any():
                continue
            pts = sel[on]
            uv2 = uvm[:, pts].copy()
            uv2[c] = np.nan
            left[c, on] = np.nan_to_num(
                refine_points(
                    cams, uv2, X0=np.nan_to_num(tm.X[pts]), sigma=sig_mean[:, pts], iterations=4
                ).chi2,
                nan=np.inf,
            )
        culprit = np.argmin(left, axis=0)
        bad = marginal[culprit, sel] & np.isfinite(left[culprit, np.arange(sel.size)])
        if not bad.any():
            break
        tracks[sel[bad], culprit[bad]] = -1
        n_dropped += int(bad.sum())
        uvm = _gather(tracks, mean_pts, (2,))
        tm = refine_points(cams, uvm, sigma=sig_mean, iterations=8)
    return tm, uvm, n_dropped


def _mean_points(
    cams: list[Camera],
    tracks: np.ndarray,
    per_cam_xy: list[np.ndarray],
    tm,
    uvm: np.ndarray,
    sgF: np.ndarray,
    F: int,
    cfg: ReconConfig,
):
    """Every frame triangulated from the kept views, and their mean: returns Xmean
    (P, 3) mm, the per-frame points Xf (F, P, 3), their scatter std (P, 3) mm, the
    frames per point nfr (P,) and the covariance of the mean (P, 3, 3) mm^2."""
    C, P = len(cams), len(tracks)
    uvF = np.full((C, F, P, 2), np.nan)
    for c in range(C):
        s = tracks[:, c] >= 0
        if np.any(s):
            uvF[c][:, s] = per_cam_xy[c][:, tracks[s, c]]
    uvm[~np.isfinite(uvm)] = np.nan
    tm_frame = refine_points(cams, uvm, X0=np.nan_to_num(tm.X), sigma=sgF, iterations=0)
    X0 = np.tile(np.nan_to_num(tm.X), (F, 1))
    tf = refine_points(
        cams, uvF.reshape(C, F * P, 2), X0=X0, sigma=np.tile(sgF, (1, F)), iterations=3
    )
    Xf = tf.X.reshape(F, P, 3)
    nfr = np.isfinite(Xf[..., 0]).sum(0)
    with np.errstate(invalid="ignore"):
        Xmean = np.nanmean(Xf, axis=0)
        std = np.nanstd(Xf, axis=0, ddof=1)
    # covariance of the mean: per-frame (at the mean point) / n + systematic floor
    sys = refine_points(
        cams, uvm, X0=np.nan_to_num(tm.X), sigma=np.full_like(sgF, cfg.sigma_sys_px), iterations=0
    )
    cov_frame = tm_frame.cov
    cov_mean = cov_frame / np.maximum(nfr, 1)[:, None, None] + sys.cov
    # a mean point whose views disagree more than their sigmas allow (a partly
    # occluded crescent, a grazing glint) carries an error the noise model does
    # not know: scale its covariance by the reduced chi-square (Birge ratio)
    dof = 2 * tm.n_views - 3
    with np.errstate(invalid="ignore", divide="ignore"):
        birge = np.where(dof > 0, tm.chi2 / np.maximum(dof, 1), 1.0)
    cov_mean = cov_mean * np.maximum(np.nan_to_num(birge, nan=1.0), 1.0)[:, None, None]
    return Xmean, Xf, std, nfr, cov_mean


@dataclass
class _Capture:
    """One capture being reconstructed: its id, settings, frame count and the warnings
    it has collected so far (in order)."""

    capture: str
    cfg: ReconConfig
    frames: int
    warnings: list[str]

    def warn(self, message: str) -> None:
        self.warnings.append(f"capture {self.capture!r}: {message}")


@dataclass
class _Views:
    """Every camera's blob tracks: ideal px (F, n, 2), OR-ed flags (n,), window flux
    (n,), centroid sigma (n,) px and mean centroid (n, 2) ideal px, one entry a camera."""

    xy: list[np.ndarray]
    flags: list[np.ndarray]
    flux: list[np.ndarray]
    sig: list[np.ndarray]
    mean_pts: list[np.ndarray]


def _views(
    images: Mapping[str, np.ndarray],
    cams: list[Camera],
    sensor: SensorModel,
    blob_cfg: BlobConfig,
    masks: Mapping[str, CameraMask] | None,
    seed: int,
    cap: _Capture,
) -> _Views:
    """The blob tracks of every camera (_camera_tracks) and their sigmas."""
    xys, flags, fluxes = [], [], []
    for cam in cams:
        xy, fl, flux = _camera_tracks(
            images.get(cam.name),
            cam,
            sensor,
            blob_cfg,
            masks,
            seed,
            cap.capture,
            cap.cfg,
            cap.warnings,
        )
        xys.append(xy)
        flags.append(fl)
        fluxes.append(flux)
    sig, mean_pts = _track_sigmas(xys, flags, cap.frames, cap.cfg)
    return _Views(xys, flags, fluxes, sig, mean_pts)


def _drop_unreliable_views(
    tracks: np.ndarray,
    views: _Views,
    cams: list[Camera],
    solids: list[Solid] | None,
    marker_radius_mm: float,
    cap: _Capture,
) -> tuple[np.ndarray, np.ndarray | None]:
    """Drop (in place) the partial, hidden and flux-outlier views, warning of each;
    returns the frames per view (C, P) and the marginal views (C, P) (None without
    solids)."""
    cfg, F = cap.cfg, cap.frames
    nobs = _frame_counts(tracks, views.xy)
    n_partial = _drop_partial_views(tracks, nobs, F, cfg)
    if n_partial:
        cap.warn(
            f"{n_partial} partial view(s) dropped "
            f"(blob seen in < {100 * cfg.full_presence:g} % of the frames)"
        )
    X0 = refine_points(
        cams, _gather(tracks, views.mean_pts, (2,)), sigma=cfg.sigma_sys_px, iterations=3
    ).X
    n_hidden, marginal = (
        _drop_hidden_views(tracks, nobs, X0, cams, solids, marker_radius_mm, cfg)
        if solids
        else (0, None)
    )
    if n_hidden:
        cap.warn(
            f"{n_hidden} view(s) dropped that a body of the design may hide "
            f"or glint into (within {cfg.hidden_margin_mm:g} / {cfg.glint_margin_mm:g} mm)"
        )
    n_flux = _drop_flux_outliers(tracks, nobs, X0, cams, views.flux, cfg) if cfg.flux_tol > 0 else 0
    if n_flux:
        cap.warn(
            f"{n_flux} view(s) dropped whose blob flux disagrees with "
            f"the marker's other views by more than {100 * cfg.flux_tol:g} % (partly hidden)"
        )
    return nobs, marginal


def _drop_disagreeing_views(
    tracks: np.ndarray,
    views: _Views,
    cams: list[Camera],
    sig_mean: np.ndarray,
    marginal: np.ndarray | None,
    cap: _Capture,
):
    """Drop (in place) the reprojection-outlier views, then the marginal views of points
    whose views disagree, warning of each; returns the mean points and their
    observations (C, P, 2) ideal px."""
    cfg = cap.cfg
    tm, uvm, n_dropped = _drop_outlier_views(tracks, cams, views.mean_pts, sig_mean, cfg)
    if n_dropped:
        cap.warn(f"{n_dropped} outlier view(s) dropped (reprojection > {cfg.outlier_sigma} sigma)")
    if marginal is not None and cfg.marginal_p > 0:
        tm, uvm, n_marginal = _drop_marginal_views(
            tracks, cams, views.mean_pts, sig_mean, marginal, tm, cfg
        )
        if n_marginal:
            cap.warn(
                f"{n_marginal} view(s) dropped within {cfg.marginal_mm:g} mm of the "
                f"hidden-view margins whose point's views disagree "
                f"(chi-square p < {cfg.marginal_p:g})"
            )
    return tm, uvm


def _point_records(
    cams: list[Camera], tm, uvm: np.ndarray, sig_mean: np.ndarray, mean: tuple
) -> list[dict]:
    """The JSON record of every point; mean: (Xmean, Xf, std, nfr, cov_mean) of
    _mean_points.  Each carries the views it was triangulated from and their centroid
    sigmas: what the calibration needs to carry the cameras' own uncertainty
    (calibration/camera_term.py)."""
    Xmean, _, std, nfr, cov_mean = mean
    used = np.isfinite(uvm[..., 0])  # (C, P)
    return [
        {
            "xyz": Xmean[p].tolist(),
            "cov": cov_mean[p].tolist(),
            "n_views": int(tm.n_views[p]),
            "rms_px": float(tm.rms_px[p]),
            "scatter_mm": std[p].tolist(),
            "frames": int(nfr[p]),
            "views": [cams[c].name for c in np.flatnonzero(used[:, p])],
            "view_sigma_px": [float(sig_mean[c, p]) for c in np.flatnonzero(used[:, p])],
        }
        for p in range(len(Xmean))
    ]


def _labels(
    Xmean: np.ndarray,
    templates: Mapping[str, Mapping[str, np.ndarray]] | None,
    priors: Mapping[str, np.ndarray] | None,
    tm,
    sig_mean: np.ndarray,
    cap: _Capture,
) -> tuple[dict[str, int], list[int]]:
    """Labels {label: point} of the mean points by the templates, and the unlabelled
    points (all of them without templates)."""
    if not templates:
        return {}, list(range(len(Xmean)))
    # points whose views disagree beyond the outlier gate (two views: no view can be
    # dropped) lose a label to any candidate made of points whose views agree
    with np.errstate(invalid="ignore"):
        rn = np.linalg.norm(tm.residuals, axis=-1) / sig_mean
    suspect = np.nanmax(np.where(np.isfinite(rn), rn, -1.0), axis=0) > cap.cfg.outlier_sigma
    lr = label_points(Xmean, templates, priors, cap.cfg.label, suspect=suspect)
    for w in lr.warnings:
        cap.warn(w)
    return {lb: i for lb, i in lr.labels.items()}, lr.unlabelled


def _scatter(Xmean: np.ndarray, Xf: np.ndarray, std: np.ndarray) -> dict:
    """The capture's scatter summary (mm): mean and largest std per axis, largest
    deviation of a frame from the mean."""
    return {
        "std_mean_mm": np.nanmean(std, axis=0).tolist(),
        "std_max_mm": np.nanmax(std, axis=0).tolist(),
        "range_max_mm": float(np.nanmax(np.abs(Xf - Xmean[None]))) if len(Xmean) else 0.0,
    }


def reconstruct_capture(
    images: Mapping[str, np.ndarray],
    cameras: list[Camera],
    sensor: SensorModel,
    blob_cfg: BlobConfig | None = None,
    masks: Mapping[str, CameraMask] | None = None,
    templates: Mapping[str, Mapping[str, np.ndarray]] | None = None,
    priors: Mapping[str, np.ndarray] | None = None,
    seed: int = 0,
    capture: str = "capture",
    cfg: ReconConfig | None = None,
    solids: list[Solid] | None = None,
    marker_radius_mm: float = 7.0,
) -> CaptureResult:
    """Reconstruct a static capture from noise-free radiance images {camera: (H,W)}.

    Steps: blob tracks per camera (_camera_tracks) -> their sigmas -> views matched
    across cameras (match_views) -> partial, hidden, flux-outlier and
    reprojection-outlier views dropped -> per-frame and mean points -> labels.
    solids: the bodies where the design and the commanded pose put them (world, mm);
    views they may partly hide or glint into are dropped (ReconConfig.hidden_margin_mm)."""
    blob_cfg = blob_cfg or BlobConfig()
    cfg = cfg or ReconConfig()
    cams = [c for c in cameras]
    F = sensor.frames
    cap = _Capture(capture, cfg, F, [])
    views = _views(images, cams, sensor, blob_cfg, masks, seed, cap)
    sig = views.sig
    tracks, w2 = match_views(
        CameraGroup(cams),
        views.mean_pts,
        cfg.match,
        sigma_px=float(np.median(np.concatenate(sig))) if any(len(s) for s in sig) else 0.05,
    )
    for w in w2:
        if "no blobs" not in w:
            cap.warn(w)
    if len(tracks) == 0:
        cap.warn("no 3D points reconstructed")
        return CaptureResult(
            capture, {}, [], F, {}, cap.warnings, np.zeros((0, 3)), np.zeros((F, 0, 3)), tracks, {}
        )
    sgF = _gather(tracks, sig, fill=1.0)  # per-view centroid sigmas (px), (C, P)
    nobs, marginal = _drop_unreliable_views(tracks, views, cams, solids, marker_radius_mm, cap)
    # the sigma of a view's mean centroid: frame noise over its frames plus the systematic floor
    sig_mean = np.sqrt(sgF**2 / np.maximum(nobs, 1) + cfg.sigma_sys_px**2)
    tm, uvm = _drop_disagreeing_views(tracks, views, cams, sig_mean, marginal, cap)
    mean = _mean_points(cams, tracks, views.xy, tm, uvm, sgF, F, cfg)
    Xmean, Xf, std = mean[:3]
    pts_out = _point_records(cams, tm, uvm, sig_mean, mean)
    labels, unl = _labels(Xmean, templates, priors, tm, sig_mean, cap)
    return CaptureResult(
        capture,
        {lb: pts_out[i] for lb, i in sorted(labels.items())},
        [pts_out[i] for i in unl],
        F,
        _scatter(Xmean, Xf, std),
        cap.warnings,
        Xmean,
        Xf,
        tracks,
        {c.name: s for c, s in zip(cams, sig)},
    )
