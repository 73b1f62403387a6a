"""Camera calibration from a wand wave and an L-frame, as a Vicon system does it.

No camera truth enters: the cameras start from the NOMINAL intrinsics of the
scene (fx = fy = lens * W / sensor_width, cx = (W-1)/2, cy = (H-1)/2, no
distortion) and know nothing of their poses.

1. 2D labelling: a camera's wand frame is used when it holds exactly two blobs
   (else dropped for that camera).  The two wand markers look alike, so which
   blob is which is resolved by epipolar geometry (below).
2. Pairwise relative poses: for each camera pair, the midpoints of the two blobs
   (one unambiguous correspondence per frame, a few px off the projected wand
   centre) give a rough essential matrix (RANSAC); it picks the blob assignment
   per frame; the labelled markers give the essential matrix (cv2.findEssentialMat,
   cv2.recoverPose on normalised points) and the wand length its scale.
3. Chaining: maximum spanning tree of the camera graph weighted by the number
   of inlier frames a pair shares; the root camera is the gauge.
4. Global labelling per frame (epipolar consistency with the cameras labelled
   before), wand poses by triangulation (centre + direction).
5. Bundle adjustment (cameras/calibration/bundle.py) over fx, fy, cx, cy, k1, k2 and
   extrinsics of every camera and all wand poses with the length fixed; robust
   loss, outlier rejection and relabelling in rounds (_bundle_round: the views used
   are decided at a converged minimum), then a final pass.
6. L-frame: its markers are triangulated with the calibrated cameras, identified
   by their distance pattern, and the rigid transform to their known world
   coordinates (Umeyama) is applied to all cameras: the world frame is the
   L-frame's (docs/architecture.md, "Conventions").  The similarity scale is reported; a scale
   off by more than the tolerance means the wand length or the L-frame is wrong.

Degenerate input raises CalibrationError naming the problem: a camera that sees
no wand frame, a camera not connected to the others, all wand positions in one
plane, an inconsistent wand length.

Units: mm, px.  Observations: uv (C, F, 2, 2) distorted px, NaN where camera c
dropped frame f; the order of the two blobs is arbitrary.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from prs_mocap.common.errors import MocapError
from prs_mocap.common.geometry import skew

from prs_mocap.reconstruction.blobs import Blobs
from prs_mocap.cameras.model import Camera
from prs_mocap.reconstruction.triangulation import refine_points, triangulate_dlt

from prs_mocap.cameras.calibration.bundle import BundleResult, StaticObs, WandObs, bundle_adjust
from prs_mocap.cameras.calibration.lframe import (
    LFrameError,
    fit_lframe,
    identify_markers,
    triangulate_lframe,
)
from prs_mocap.cameras.calibration.report import (
    BundleReport,
    CameraCalibrationReport,
    LFrameReport,
    WandReport,
)

__all__ = [
    "CalibrationError",
    "WandCalConfig",
    "WandCalibration",
    "wand_uv",
    "nominal_intrinsics",
    "label_frames",
    "calibrate_wand",
    "calibrate_cameras",
    "check_converged",
    "wand_lengths",
    "held_out_lengths",
    "transform_cameras",
    "format_report",
]


class CalibrationError(MocapError, ValueError):
    """Degenerate or inconsistent calibration input; the message names the problem."""


# an L-frame marker's centroid (px): per-frame sensor noise (rendered default scene), and
# the render's error of a static centroid, measured against the exact projection
# (benchmarks/bench_render.py --curve, 98 isolated markers): 0.0071 px RMS at 32 samples,
# 0.0047 at 256, 0.0046 at 1024 and 4096: a floor (the pixels' bias of the centroid,
# the same in every frame), which a real camera has too
LFRAME_FRAME_SIGMA_PX = 0.044
CENTROID_FLOOR_PX = 0.0046


def lframe_centroid_sigma_px(frames: int) -> float:
    """The sigma (px) of an L-frame marker's mean centroid over ``frames`` sensor frames
    of a static capture: sensor noise / sqrt(frames), and the centroid floor, which no
    frame averages away.  (What the user knows: the capture's length, not render settings.)"""
    return float(np.hypot(LFRAME_FRAME_SIGMA_PX / np.sqrt(max(frames, 1)), CENTROID_FLOOR_PX))


@dataclass
class WandCalConfig:
    min_frames_warn: int = 20  # a camera seeing fewer wand frames gets a warning (Vicon-like)
    min_pair_frames: int = 8  # frames a camera pair must share to give an edge
    min_camera_frames: int = 6  # below: the camera cannot be calibrated (error)
    planar_min_std_mm: float = 15.0  # smallest principal std of the wand marker positions
    mid_ransac_px: float = 8.0  # RANSAC gate of the rough midpoint essential matrix
    ransac_px: float = 1.0  # RANSAC gate of the labelled essential matrix
    f_scale_px: float = 0.1  # robust-loss scale of the bundle adjustment
    outlier_px: float = 0.5  # absolute floor of the outlier gate
    outlier_sigma: float = 6.0  # robust-sigma multiple of the outlier gate
    lframe_scale_tol: float = 0.003  # |scale - 1| above: wand length or L-frame inconsistent
    max_nfev: int = 100
    max_rounds: int = 4  # bundle rounds of the outlier gate (ends at one that changes nothing)
    # the bundle rounds (_bundle_round): the relative cost change that ends the first
    # bundle, its gate (px; gross outliers only: on its way a view can be ~4 px off
    # where the minimum has 0.5), and the later wand bundles' cost change (1e-8 of
    # the cost: ~0.01 standard errors of a parameter; the L-frame bundle's: 1e-12)
    first_ftol: float = 1e-3
    first_gate_px: float = 5.0
    round_ftol: float = 1e-8
    held_out_every: int = 10  # every n-th wand frame is left out of the bundle and
    # checks the wand length afterwards (0: none held out)
    lframe_in_bundle: bool = (
        True  # final bundle with the L-frame's markers (known shape, pose free)
    )
    lframe_sigma_px: float = 0.0061  # L-frame mean centroids (lframe_centroid_sigma_px(120));
    # the stage sets it from the scene's [lframe] frames
    lframe_match_px: float = 1.5  # projected identified L-frame marker to its blob
    # convergence: a camera whose wand RMS exceeds this multiple of the median camera's
    # (and the floor) or whose intrinsics left these bounds did not converge
    converged_rms_ratio: float = 4.0
    converged_rms_floor_px: float = 0.25
    converged_focal_rel: float = 0.1  # |f / f_nominal - 1|
    converged_centre_frac: float = 0.2  # principal point offset / image size
    converged_max_k1: float = 1.0
    radial_terms: int = 2  # distortion estimated: 2 (k1, k2) or 1 (k1 only)

    @classmethod
    def for_scene(cls, scene, **overrides) -> "WandCalConfig":
        """The configuration a scene asks for (a prs_mocap.rig.scene.Scene, read by duck typing: its
        [cameras] radial_terms, and its [lframe] frames for the L-frame's weight)."""
        return cls(
            **{
                "radial_terms": scene.cameras.radial_terms,
                "lframe_sigma_px": lframe_centroid_sigma_px(scene.lframe.frames),
                **overrides,
            }
        )


@dataclass
class WandCalibration:
    cameras: list[Camera]
    report: CameraCalibrationReport
    uv: np.ndarray = field(repr=False, default=None)  # (C, F, 2, 2) labelled observations used
    centres: np.ndarray = field(
        repr=False, default=None
    )  # (F, 3) wand centres (final frame), NaN = unused
    directions: np.ndarray = field(repr=False, default=None)
    warnings: list = field(default_factory=list)
    bundle: BundleResult | None = field(
        repr=False, default=None
    )  # the last bundle (its Jacobian: the covariance)


# ------------------------------------------------------------------ input


def wand_uv(blobs: list[list[Blobs | None]]) -> np.ndarray:
    """blobs[c][f] (valid blobs of camera c in wand frame f, or None) -> uv (C, F, 2, 2):
    the frame is kept for that camera only when it holds exactly two blobs."""
    C, F = len(blobs), len(blobs[0]) if blobs else 0
    uv = np.full((C, F, 2, 2), np.nan)
    for c in range(C):
        for f, b in enumerate(blobs[c]):
            if b is not None and len(b) == 2:
                uv[c, f] = b.xy
    return uv


def nominal_intrinsics(
    name: str, width: int, height: int, lens_mm: float, sensor_width_mm: float
) -> Camera:
    """A camera with the nominal lens intrinsics and no pose (R = I, t = 0)."""
    f = lens_mm * width / sensor_width_mm
    K = np.array([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1.0]])
    return Camera(name, width, height, K)


# ------------------------------------------------------------------ geometry helpers


def _norm_pts(cam: Camera, uv: np.ndarray) -> np.ndarray:
    shp = uv.shape
    flat = uv.reshape(-1, 2)
    out = np.full_like(flat, np.nan)
    ok = np.all(np.isfinite(flat), axis=1)
    if np.any(ok):
        out[ok] = cam.pixel_to_normalized(flat[ok])
    return out.reshape(shp)


def _sampson(E: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Sampson distance^2 of normalised points a (n,2) in view 1, b (n,2) in view 2
    (b^T E a = 0)."""
    ah = np.hstack([a, np.ones((len(a), 1))])
    bh = np.hstack([b, np.ones((len(b), 1))])
    Ea = ah @ E.T
    Etb = bh @ E
    num = np.einsum("ni,ni->n", bh, Ea) ** 2
    return num / (Ea[:, 0] ** 2 + Ea[:, 1] ** 2 + Etb[:, 0] ** 2 + Etb[:, 1] ** 2)


def _relative(a: Camera, b: Camera):
    R = b.R @ a.R.T
    return R, b.t - R @ a.t


def label_frames(
    cameras: list[Camera], uv: np.ndarray, order: list[int] | None = None
) -> np.ndarray:
    """Consistent marker labels across cameras per frame: the first camera (in
    ``order``) that sees a frame keeps its blob order; every other camera takes
    the order with the smaller Sampson error against the cameras labelled before.
    Returns a copy of uv with the two blobs swapped where needed."""
    C, F = uv.shape[:2]
    order = list(range(C)) if order is None else order
    xn = np.stack([_norm_pts(cameras[c], uv[c]) for c in range(C)])
    E = {}
    for i in range(C):
        for j in range(C):
            if i != j:
                R, t = _relative(cameras[i], cameras[j])
                E[i, j] = skew(t / max(np.linalg.norm(t), 1e-12)) @ R
    out = uv.copy()
    seen = np.all(np.isfinite(uv), axis=(2, 3))
    done = np.zeros((C, F), bool)
    for c in order:
        prev = [p for p in order if p != c and np.any(done[p])]
        fs = np.flatnonzero(seen[c])
        cost = np.zeros((2, fs.size))
        nref = np.zeros(fs.size)
        for p in prev:
            m = done[p, fs]
            if not np.any(m):
                continue
            ff = fs[m]
            a0, a1 = xn[p, ff, 0], xn[p, ff, 1]
            b0, b1 = xn[c, ff, 0], xn[c, ff, 1]
            cost[0, m] += _sampson(E[p, c], a0, b0) + _sampson(E[p, c], a1, b1)
            cost[1, m] += _sampson(E[p, c], a0, b1) + _sampson(E[p, c], a1, b0)
            nref[m] += 1
        swap = (nref > 0) & (cost[1] < cost[0])
        sf = fs[swap]
        out[c, sf] = uv[c, sf][:, ::-1]
        xn[c, sf] = xn[c, sf][:, ::-1]
        done[c, fs] = True
    return out


def _triangulate_wand(cameras: list[Camera], uv: np.ndarray, refine: bool = True):
    """Labelled uv (C, F, 2, 2) -> marker points (F, 2, 3) mm (NaN for < 2 views), each marker
    independently."""
    C, F = uv.shape[:2]
    ideal = np.full((C, F * 2, 2), np.nan)
    for c in range(C):
        flat = uv[c].reshape(-1, 2)
        ok = np.all(np.isfinite(flat), axis=1)
        if np.any(ok):
            ideal[c, ok] = cameras[c].undistort_points(flat[ok])
    if refine:
        tr = refine_points(cameras, ideal, iterations=6)
        X = tr.X
        X[tr.n_views < 2] = np.nan
    else:
        X = triangulate_dlt(cameras, ideal)
    return X.reshape(F, 2, 3)


def wand_lengths(cameras: list[Camera], uv: np.ndarray, labelled: bool = False) -> np.ndarray:
    """Wand length per frame (mm) from both markers triangulated independently (NaN where
    unseen)."""
    if not labelled:
        uv = label_frames(cameras, uv)
        seen = np.all(np.isfinite(uv), axis=(2, 3))
        for _ in range(3):  # fix the views whose labels disagree with the majority
            X = _triangulate_wand(cameras, uv)
            ok = seen & np.all(np.isfinite(X), axis=(1, 2))[None, :]
            uv, n = _swap_by_projection(cameras, uv, ok, np.nan_to_num(X))
            if n == 0:
                break
    X = _triangulate_wand(cameras, uv)
    return np.linalg.norm(X[:, 0] - X[:, 1], axis=1)


def held_out_lengths(
    cameras: list[Camera], uv: np.ndarray, length_mm: float, min_views: int = 4
) -> dict:
    """Wand-length errors (mm) of wand frames the calibration did not use (uv (C, F, 2, 2)).

    The mean (with its standard error) is the calibration's scale error; the RMS
    of one frame is mostly the single-frame centroid noise (a moving wand is seen
    once), so it is also given over the frames both markers of which at least
    ``min_views`` cameras see."""
    none = {
        "frames": int(uv.shape[1]),
        "frames_measured": 0,
        "length_error_mean_mm": None,
        "length_error_sem_mm": None,
        "length_error_rms_mm": None,
        "length_error_max_mm": None,
        "min_views": min_views,
        "frames_min_views": 0,
        "length_error_rms_min_views_mm": None,
    }
    if uv.shape[1] == 0:
        return none
    dl = wand_lengths(cameras, uv) - length_mm
    views = np.all(np.isfinite(uv), axis=(2, 3)).sum(0)
    ok = np.isfinite(dl)
    d, dv = dl[ok], dl[ok & (views >= min_views)]
    if not d.size:
        return none
    return {
        **none,
        "frames_measured": int(d.size),
        "length_error_mean_mm": float(d.mean()),
        "length_error_sem_mm": float(d.std(ddof=1) / np.sqrt(d.size)) if d.size > 1 else None,
        "length_error_rms_mm": float(np.sqrt((d**2).mean())),
        "length_error_max_mm": float(np.abs(d).max()),
        "frames_min_views": int(dv.size),
        "length_error_rms_min_views_mm": float(np.sqrt((dv**2).mean())) if dv.size else None,
    }


def transform_cameras(
    cameras: list[Camera], R: np.ndarray, t: np.ndarray, scale: float = 1.0
) -> list[Camera]:
    """Cameras re-expressed after the point map X' = scale R X + t (the image is unchanged)."""
    out = []
    for c in cameras:
        Rn = c.R @ R.T
        tn = scale * c.t - Rn @ t
        out.append(Camera(c.name, c.width, c.height, c.K, c.dist, Rn, tn))
    return out


# ------------------------------------------------------------------ initialisation


@dataclass
class _Edge:
    i: int
    j: int
    R: np.ndarray
    t: np.ndarray  # metric (wand length)
    weight: int


def _pair(
    ci: Camera, cj: Camera, xi: np.ndarray, xj: np.ndarray, L: float, cfg: WandCalConfig
) -> _Edge | None:
    """Relative pose of camera j w.r.t. i from labelled-later wand blobs; xi, xj (S, 2, 2)
    normalised."""
    fi = 0.5 * (ci.K[0, 0] + cj.K[0, 0])
    mid_i, mid_j = xi.mean(1), xj.mean(1)
    Em, mm = cv2.findEssentialMat(
        mid_i, mid_j, np.eye(3), method=cv2.RANSAC, prob=0.999, threshold=cfg.mid_ransac_px / fi
    )
    if Em is None or Em.shape[0] < 3:
        return None
    Em = Em[:3]
    c0 = _sampson(Em, xi[:, 0], xj[:, 0]) + _sampson(Em, xi[:, 1], xj[:, 1])
    c1 = _sampson(Em, xi[:, 0], xj[:, 1]) + _sampson(Em, xi[:, 1], xj[:, 0])
    swap = c1 < c0
    clear = np.maximum(c0, c1) > 16 * np.minimum(c0, c1)  # the assignment is not ambiguous
    xj = np.where(swap[:, None, None], xj[:, ::-1], xj)
    xi, xj = xi[clear], xj[clear]
    S = len(xi)
    if S < cfg.min_pair_frames:
        return None
    a = np.concatenate([xi[:, 0], xi[:, 1]])
    b = np.concatenate([xj[:, 0], xj[:, 1]])
    E, mask = cv2.findEssentialMat(
        a, b, np.eye(3), method=cv2.RANSAC, prob=0.9999, threshold=cfg.ransac_px / fi
    )
    if E is None or E.shape[0] < 3:
        return None
    E = E[:3]
    n, R, t, mask2 = cv2.recoverPose(E, a, b, np.eye(3), mask=mask.copy())
    inl = mask2.ravel() > 0
    both = inl[:S] & inl[S:]
    if both.sum() < cfg.min_pair_frames:
        return None
    P1 = np.hstack([np.eye(3), np.zeros((3, 1))])
    P2 = np.hstack([R, t])
    Xh = cv2.triangulatePoints(P1, P2, a.T, b.T)
    X = (Xh[:3] / Xh[3]).T
    lengths = np.linalg.norm(X[:S] - X[S:], axis=1)[both]
    s = L / np.median(lengths)
    return _Edge(-1, -1, R, t.ravel() * s, int(both.sum()))


def _calibration_pairs(
    nominal: list[Camera], uv: np.ndarray, L: float, cfg: WandCalConfig
) -> dict[tuple[int, int], _Edge]:
    """Every camera pair sharing at least min_pair_frames wand frames, with its
    relative pose from the essential matrix (scaled by the wand length L, mm)."""
    C = len(nominal)
    seen = np.all(np.isfinite(uv), axis=(2, 3))  # (C, F)
    xn = np.stack([_norm_pts(nominal[c], uv[c]) for c in range(C)])
    edges: dict[tuple[int, int], _Edge] = {}
    for i in range(C):
        for j in range(i + 1, C):
            S = np.flatnonzero(seen[i] & seen[j])
            if S.size < cfg.min_pair_frames:
                continue
            e = _pair(nominal[i], nominal[j], xn[i, S], xn[j, S], L, cfg)
            if e is not None:
                e.i, e.j = i, j
                edges[i, j] = e
    return edges


def _spanning_tree(C: int, edges: dict[tuple[int, int], _Edge]) -> tuple[int, list[_Edge]]:
    """Maximum spanning tree of the pair graph (Prim, weight = shared frames), rooted
    at the camera with the largest total edge weight: (root, edges in the order
    they reach a new camera)."""
    tot = np.zeros(C)
    for (i, j), e in edges.items():
        tot[i] += e.weight
        tot[j] += e.weight
    root = int(np.argmax(tot))
    reached = {root}
    tree = []
    while True:
        best = None
        for (i, j), e in edges.items():
            if (i in reached) != (j in reached) and (best is None or e.weight > best.weight):
                best = e
        if best is None:
            break
        reached.add(best.j if best.i in reached else best.i)
        tree.append(best)
    return root, tree


def _chain_poses(
    root: int, tree: list[_Edge]
) -> tuple[dict[int, np.ndarray], dict[int, np.ndarray], list[int]]:
    """Camera poses in the root camera's frame, composed along the tree's edges
    (X_j = R_ij X_i + t_ij): R, t by camera index and the order they were reached."""
    R = {root: np.eye(3)}
    t = {root: np.zeros(3)}
    order = [root]
    for e in tree:
        if e.i in R:
            a, b, Rr, tr = e.i, e.j, e.R, e.t
        else:
            a, b, Rr, tr = e.j, e.i, e.R.T, -e.R.T @ e.t
        R[b] = Rr @ R[a]
        t[b] = Rr @ t[a] + tr
        order.append(b)
    return R, t, order


def _initialise(nominal: list[Camera], uv: np.ndarray, L: float, cfg: WandCalConfig):
    """Initial cameras: pairs -> maximum spanning tree -> chained poses (the root
    camera's frame, wand-length scale); names the cameras the tree cannot reach."""
    C = len(nominal)
    edges = _calibration_pairs(nominal, uv, L, cfg)
    root, tree = _spanning_tree(C, edges)
    R, t, order = _chain_poses(root, tree)
    missing = [nominal[c].name for c in range(C) if c not in R]
    if missing:
        raise CalibrationError(
            f"camera(s) {', '.join(repr(m) for m in missing)} share fewer than "
            f"{cfg.min_pair_frames} usable wand frames with the other cameras: "
            f"cannot be calibrated (wave the wand where they can see it)"
        )
    cams = [
        Camera(n.name, n.width, n.height, n.K, n.dist, R[c], t[c]) for c, n in enumerate(nominal)
    ]
    return cams, order, root, edges


def _planarity(X: np.ndarray, cfg: WandCalConfig, where: str) -> float:
    P = X.reshape(-1, 3)
    P = P[np.all(np.isfinite(P), axis=1)]
    if len(P) < 4:
        raise CalibrationError(f"wand: only {len(P)} marker positions reconstructed ({where})")
    sd = np.sqrt(np.linalg.eigvalsh(np.cov(P.T)))
    if sd[0] < cfg.planar_min_std_mm:
        raise CalibrationError(
            f"wand positions are (nearly) in one plane: smallest principal spread "
            f"{sd[0]:.1f} mm < {cfg.planar_min_std_mm:g} mm ({where}); wave the wand through "
            f"the whole volume, at varied heights and orientations"
        )
    return float(sd[0])


def _obs(uv: np.ndarray, use: np.ndarray) -> WandObs:
    c, f = np.nonzero(use)
    cam = np.repeat(c, 2)
    frm = np.repeat(f, 2)
    mk = np.tile([0, 1], c.size)
    return WandObs(cam, frm, mk, uv[cam, frm, mk])


def _swap_by_projection(
    cams: list[Camera], uv: np.ndarray, use: np.ndarray, X: np.ndarray
) -> tuple[np.ndarray, int]:
    """Swap the blobs of an observation when the other order fits the wand projection better."""
    out = uv.copy()
    n = 0
    for c, cam in enumerate(cams):
        fs = np.flatnonzero(use[c])
        if fs.size == 0:
            continue
        p0 = cam.project(X[fs, 0])
        p1 = cam.project(X[fs, 1])
        o = uv[c, fs]
        e0 = np.linalg.norm(o[:, 0] - p0, axis=1) + np.linalg.norm(o[:, 1] - p1, axis=1)
        e1 = np.linalg.norm(o[:, 1] - p0, axis=1) + np.linalg.norm(o[:, 0] - p1, axis=1)
        sw = fs[e1 < e0]
        out[c, sw] = uv[c, sw][:, ::-1]
        n += sw.size
    return out, n


def _wand_markers(res: BundleResult, length_mm: float) -> np.ndarray:
    """(F, 2, 3) marker positions (mm) of the bundle's wand poses: centre +- L/2 direction."""
    half = 0.5 * length_mm * res.directions
    return np.stack([res.centres + half, res.centres - half], axis=1)


def _per_camera(
    cams: list[Camera], obs: WandObs, res: np.ndarray, X: np.ndarray, keep: np.ndarray, C: int
):
    rep = []
    for c, cam in enumerate(cams):
        m = (obs.cam == c) & keep
        r = res[m]
        if m.sum() == 0:
            rep.append(
                {"camera": cam.name, "frames": 0, "image_rms_px": None, "world_rms_mm": None}
            )
            continue
        rays = cam.rays(obs.uv[m])
        P = X[obs.frame[m], obs.marker[m]] - cam.center
        perp = P - (P * rays).sum(1, keepdims=True) * rays
        rep.append(
            {
                "camera": cam.name,
                "frames": int(np.unique(obs.frame[m]).size),
                "image_rms_px": float(np.sqrt((r**2).sum(1).mean())),
                "world_rms_mm": float(np.sqrt((perp**2).sum(1).mean())),
                "fx": float(cam.K[0, 0]),
                "fy": float(cam.K[1, 1]),
                "cx": float(cam.K[0, 2]),
                "cy": float(cam.K[1, 2]),
                "k1": float(cam.dist[0]),
                "k2": float(cam.dist[1]),
            }
        )
    return rep


def _check_views(nominal: list[Camera], uv: np.ndarray, cfg: WandCalConfig) -> np.ndarray:
    """The (C, F) frames each camera sees the wand in; a camera with none or too few
    is a CalibrationError naming it."""
    C = uv.shape[0]
    if C != len(nominal):
        raise ValueError(f"wand observations for {C} cameras, {len(nominal)} cameras given")
    seen = np.all(np.isfinite(uv), axis=(2, 3))
    for c, cam in enumerate(nominal):
        n = int(seen[c].sum())
        if n == 0:
            raise CalibrationError(
                f"camera {cam.name!r} sees no wand frame (no frame with exactly two blobs): "
                f"check it is connected, aimed at the volume and not blinded"
            )
        if n < cfg.min_camera_frames:
            raise CalibrationError(
                f"camera {cam.name!r} sees only {n} wand frames (< {cfg.min_camera_frames}): "
                f"cannot be calibrated"
            )
    return seen


@dataclass
class _WandState:
    """The wand calibration between bundle rounds: cameras, labelled observations uvl
    (C, F, 2, 2) px, the (camera, frame) observations in use (C, F) bool, the wand's
    markers X (F, 2, 3) mm (NaN where a frame is not reconstructed), and the
    observations the outlier gate may use (C, F) bool (those of the initial
    reconstruction: a view beyond the gate leaves ``use`` and comes back when a later
    round's minimum brings it within)."""

    cams: list[Camera]
    uvl: np.ndarray
    use: np.ndarray
    X: np.ndarray
    cand: np.ndarray


@dataclass
class _Round:
    """One bundle round: its result, its observations, the wave frames they index
    (fidx), and its summary (BundleReport fields)."""

    res: BundleResult
    obs: WandObs
    fidx: np.ndarray
    stats: dict


def _gate(st: _WandState, fidx: np.ndarray, e: np.ndarray, cfg: WandCalConfig, floor: float):
    """The outlier gate (px) from the bundle's residual norms e (N,) of the views in
    use, and the views it keeps (C, F): every candidate view of the bundle's frames
    whose worse marker projects within it (views dropped before come back), the
    views of the other frames as they are."""
    sig = 1.4826 * np.median(e) / 1.1774 if e.size else 0.0  # Rayleigh median -> per-axis sigma
    gate = max(cfg.outlier_px, cfg.outlier_sigma * sig, floor)
    keep = st.use.copy()
    for c, cam in enumerate(st.cams):
        fs = fidx[st.cand[c, fidx]]
        if not fs.size:
            continue
        p = cam.project(st.X[fs].reshape(-1, 3)).reshape(-1, 2, 2)
        worst = np.linalg.norm(p - st.uvl[c, fs], axis=2).max(1)
        keep[c, fs] = worst <= gate
    return gate, keep


def _bundle_round(
    st: _WandState, it: int, root: int, length_mm: float, cfg: WandCalConfig
) -> tuple[_Round, bool]:
    """Round ``it``: bundle adjustment over the frames two cameras see, then labels
    re-checked by projection and the views re-decided by the outlier gate (st is
    updated); returns the round and whether nothing changed.

    The first bundle starts far off (chained essential matrices) and stops early
    (cfg.first_ftol): on its way a weakly seen frame's views can still be pixels off,
    so its gate drops the gross outliers only (cfg.first_gate_px).  The later ones
    start near their minimum and converge (cfg.round_ftol); their gate decides every
    candidate view at that minimum (dropped views come back), so which views are used
    depends on the minimum, not on the solver's way to it, and the loop never ends
    at the first round."""
    F = st.uvl.shape[1]
    valid_f = st.use.sum(0) >= 2
    st.use &= valid_f[None, :]
    fidx = np.flatnonzero(valid_f)
    remap = -np.ones(F, int)
    remap[fidx] = np.arange(fidx.size)
    obs = _obs(st.uvl, st.use)
    obs.frame = remap[obs.frame]
    cen = st.X[fidx].mean(1)
    d = st.X[fidx, 0] - st.X[fidx, 1]
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    res = bundle_adjust(
        st.cams,
        obs,
        cen,
        d,
        length_mm,
        fixed=root,
        f_scale_px=cfg.f_scale_px,
        max_nfev=cfg.max_nfev,
        fix_k2=cfg.radial_terms < 2,
        ftol=cfg.first_ftol if it == 0 else cfg.round_ftol,
    )
    st.cams = res.cameras
    st.X = np.full((F, 2, 3), np.nan)
    st.X[fidx] = _wand_markers(res, length_mm)
    in_frames = np.zeros(F, bool)
    in_frames[fidx] = True
    st.uvl, nsw = _swap_by_projection(st.cams, st.uvl, st.cand & in_frames[None, :], st.X)
    floor = cfg.first_gate_px if it == 0 else 0.0
    gate, keep = _gate(st, fidx, np.linalg.norm(res.residuals, axis=1), cfg, floor)
    dropped = int((st.use & ~keep).sum())
    stats = {
        "iteration": it + 1,
        "gate_px": gate,
        "dropped": dropped,
        "swapped": nsw,
        "rms_px": float(np.sqrt((res.residuals**2).sum(1).mean())),
        "nfev": res.nfev,
    }  # of res: the last bundle
    done = it > 0 and nsw == 0 and np.array_equal(keep, st.use)
    st.use = keep
    return _Round(res, obs, fidx, stats), done


def _wand_report(
    nominal: list[Camera],
    st: _WandState,
    rnd: _Round,
    spread: float,
    tree: tuple[int, list[int]],
    length_mm: float,
    cfg: WandCalConfig,
) -> tuple[CameraCalibrationReport, np.ndarray]:
    """The report of the last bundle round (observations used in it) and the
    observations in use (C, F, 2, 2) px (NaN elsewhere); tree: (root camera, the
    spanning tree's order)."""
    root, order = tree
    C, F = st.uvl.shape[:2]
    per = _per_camera(
        st.cams, rnd.obs, rnd.res.residuals, st.X[rnd.fidx], np.ones(len(rnd.obs), bool), C
    )
    warnings = [
        f"camera {p['camera']!r} sees only {p['frames']} wand frames "
        f"(< {cfg.min_frames_warn}): its calibration is weak"
        for p in per
        if p["frames"] < cfg.min_frames_warn
    ]
    used = np.zeros_like(st.uvl)
    used[:] = np.nan
    used[st.use] = st.uvl[st.use]
    lengths = wand_lengths(st.cams, used, labelled=True)
    dl = lengths[np.isfinite(lengths)] - length_mm
    report = CameraCalibrationReport(
        cameras=per,
        wand=WandReport(
            length_mm=length_mm,
            frames=int(F),
            frames_used=int((st.use.sum(0) >= 2).sum()),
            length_error_mean_mm=float(dl.mean()) if dl.size else None,
            length_error_rms_mm=float(np.sqrt((dl**2).mean())) if dl.size else None,
            smallest_principal_spread_mm=spread,
        ),
        bundle=BundleReport(
            observations=int(len(rnd.obs)), root_camera=nominal[root].name, **rnd.stats
        ),
        spanning_tree=[nominal[c].name for c in order],
        warnings=warnings,
    )
    return report, used


def calibrate_wand(
    nominal: list[Camera], uv: np.ndarray, length_mm: float, cfg: WandCalConfig | None = None
) -> WandCalibration:
    """Calibrate cameras from a wand wave (no L-frame: the gauge is the root camera's frame).

    nominal: cameras with the nominal intrinsics (their poses are ignored); uv (C, F, 2, 2).
    """
    cfg = cfg or WandCalConfig()
    uv = np.asarray(uv, float)
    seen = _check_views(nominal, uv, cfg)
    cams, order, root, edges = _initialise(
        [Camera(n.name, n.width, n.height, n.K) for n in nominal], uv, length_mm, cfg
    )
    uvl = label_frames(cams, uv, order)
    X = _triangulate_wand(cams, uvl, refine=True)
    _planarity(X, cfg, "initial reconstruction")
    use = seen & np.all(np.isfinite(X), axis=(1, 2))[None, :]
    st = _WandState(cams, uvl, use, X, use.copy())
    for it in range(cfg.max_rounds):
        rnd, done = _bundle_round(st, it, root, length_mm, cfg)
        if done:
            break
    spread = _planarity(st.X, cfg, "after bundle adjustment")
    report, used = _wand_report(nominal, st, rnd, spread, (root, order), length_mm, cfg)
    F = uv.shape[1]
    centres = np.full((F, 3), np.nan)
    dirs = np.full((F, 3), np.nan)
    centres[rnd.fidx], dirs[rnd.fidx] = rnd.res.centres, rnd.res.directions
    return WandCalibration(st.cams, report, used, centres, dirs, report.warnings, bundle=rnd.res)


def calibrate_cameras(
    nominal: list[Camera],
    uv: np.ndarray,
    length_mm: float,
    lframe_pts: list[np.ndarray] | None,
    lframe_world: np.ndarray | None,
    cfg: WandCalConfig | None = None,
) -> WandCalibration:
    """Wand wave, then the L-frame sets the world frame (see the module docstring).

    lframe_pts: per camera (n_c, 2) distorted px of the L-frame's blobs (mean
    centroids over the static frames), unlabelled; lframe_world (n, 3) mm.
    """
    cfg = cfg or WandCalConfig()
    uv = np.asarray(uv, float)
    held = np.zeros(uv.shape[1], bool)
    if cfg.held_out_every > 1:
        held[cfg.held_out_every - 1 :: cfg.held_out_every] = True
    train = uv.copy()
    train[:, held] = np.nan
    cal = calibrate_wand(nominal, train, length_mm, cfg)
    if lframe_pts is not None and not cfg.lframe_in_bundle:
        cal.bundle = None  # its covariance would miss the L-frame fit: none rather than a wrong one
    if lframe_pts is None:
        cal.report.lframe = None
        cal.warnings.append("no L-frame: cameras are in the frame of the root camera")
    else:
        _apply_lframe(cal, nominal, lframe_pts, np.asarray(lframe_world, float), length_mm, cfg)
    cal.report.wand.held_out = held_out_lengths(cal.cameras, uv[:, held], length_mm)
    check_converged(cal.report.cameras, nominal, cfg)
    return cal


def check_converged(per_camera: list[dict], nominal: list[Camera], cfg: WandCalConfig) -> None:
    """Raise CalibrationError naming the first camera the bundle adjustment did not
    bring to a plausible solution: wand reprojection RMS far above the other cameras',
    or intrinsics far from the nominal lens (a start too far off, a wrong lens)."""
    per = [p for p in per_camera if p["frames"]]
    med = float(np.median([p["image_rms_px"] for p in per])) if per else 0.0
    nom = {c.name: c for c in nominal}
    for p in per:
        n = nom[p["camera"]]
        f0, W, H = n.K[0, 0], n.width, n.height
        why = []
        if p["image_rms_px"] > max(cfg.converged_rms_floor_px, cfg.converged_rms_ratio * med):
            why.append(
                f"wand reprojection RMS {p['image_rms_px']:.3f} px against {med:.3f} px "
                f"(median camera)"
            )
        if max(abs(p["fx"] / f0 - 1), abs(p["fy"] / f0 - 1)) > cfg.converged_focal_rel:
            why.append(f"focal {p['fx']:.1f}, {p['fy']:.1f} px against the nominal {f0:.1f} px")
        if (
            abs(p["cx"] - (W - 1) / 2) > cfg.converged_centre_frac * W
            or abs(p["cy"] - (H - 1) / 2) > cfg.converged_centre_frac * H
        ):
            why.append(
                f"principal point ({p['cx']:.1f}, {p['cy']:.1f}) px far from the image centre"
            )
        if abs(p["k1"]) > cfg.converged_max_k1:
            why.append(f"k1 {p['k1']:.3f}")
        if why:
            raise CalibrationError(
                f"camera {p['camera']!r}: the bundle adjustment did not converge ("
                + "; ".join(why)
                + "): check its lens (nominal lens_mm), its view of the "
                "wand wave and the wand length"
            )


def _lframe_observations(cams: list[Camera], pts: list[np.ndarray], X: np.ndarray, tol_px: float):
    """Label each camera's L-frame blobs by the nearest projection of the identified
    markers X (n, 3), mutual nearest within tol_px: (cam, marker, uv) arrays."""
    cam_i, mk_i, uvs = [], [], []
    for c, cam in enumerate(cams):
        p = np.asarray(pts[c], float).reshape(-1, 2)
        if not len(p):
            continue
        d = np.linalg.norm(cam.project(X)[:, None] - p[None], axis=2)  # (n, n_c)
        for m in range(len(X)):
            j = int(np.argmin(d[m]))
            if d[m, j] < tol_px and int(np.argmin(d[:, j])) == m:
                cam_i.append(c)
                mk_i.append(m)
                uvs.append(p[j])
    return np.array(cam_i, int), np.array(mk_i, int), np.array(uvs, float).reshape(-1, 2)


def _apply_lframe(
    cal: WandCalibration,
    nominal: list[Camera],
    pts: list[np.ndarray],
    world: np.ndarray,
    length_mm: float,
    cfg: WandCalConfig,
) -> None:
    """L-frame: identify its markers (distance pattern), check the wand length
    against its size, optionally refine cameras and wand poses together with its
    markers (its pose free, its shape known), then move everything to its frame."""
    X, _ = triangulate_lframe(cal.cameras, pts)
    try:
        fit = fit_lframe(X, world, scale_tol=cfg.lframe_scale_tol)
    except LFrameError as e:
        raise CalibrationError(str(e)) from None
    # pose of the L-frame (world) in the gauge frame: x_gauge = Ro x_world + to
    Ro, to = fit.R.T, -fit.R.T @ fit.t
    joint = None
    if cfg.lframe_in_bundle:
        cam_i, mk_i, luv = _lframe_observations(cal.cameras, pts, fit.measured, cfg.lframe_match_px)
        fidx = np.flatnonzero(np.all(np.isfinite(cal.centres), axis=1))
        uvf = cal.uv[:, fidx]
        obs = _obs(uvf, np.all(np.isfinite(uvf), axis=(2, 3)))
        sigma_wand = cal.report.bundle.rms_px / np.sqrt(2.0)
        weight = float(sigma_wand / cfg.lframe_sigma_px)
        static = StaticObs(world, cam_i, mk_i, luv, cv2.Rodrigues(Ro)[0].ravel(), to, weight)
        root = [c.name for c in nominal].index(cal.report.bundle.root_camera)
        res = bundle_adjust(
            cal.cameras,
            obs,
            cal.centres[fidx],
            cal.directions[fidx],
            length_mm,
            fixed=root,
            f_scale_px=cfg.f_scale_px,
            max_nfev=cfg.max_nfev,
            static=static,
            fix_k2=cfg.radial_terms < 2,
        )
        Ro, to = res.static_R, res.static_t
        cal.cameras = res.cameras
        cal.bundle = res
        cal.centres[fidx], cal.directions[fidx] = res.centres, res.directions
        cal.report.cameras = _per_camera(
            res.cameras,
            obs,
            res.residuals,
            _wand_markers(res, length_mm),
            np.ones(len(obs), bool),
            len(nominal),
        )
        cal.report.bundle.with_lframe = joint = {
            "observations": int(len(cam_i)),
            "weight": weight,
            "nfev": res.nfev,
            "wand_rms_px": float(np.sqrt((res.residuals**2).sum(1).mean())),
            "lframe_rms_px": float(np.sqrt((res.static_residuals**2).sum(1).mean()))
            if len(cam_i)
            else None,
        }
    # world = Ro^T (gauge - to)
    R, t = Ro.T, -Ro.T @ to
    cal.cameras = transform_cameras(cal.cameras, R, t)
    cal.centres = cal.centres @ R.T + t
    cal.directions = cal.directions @ R.T
    Xw, _ = triangulate_lframe(cal.cameras, pts)
    idx, _ = identify_markers(Xw, world)
    resid = world - Xw[idx]
    cal.report.lframe = LFrameReport(
        markers=int(len(world)),
        points_reconstructed=int(len(X)),
        scale=fit.scale,
        scale_error_percent=100 * (fit.scale - 1),
        rms_mm=float(np.sqrt((resid**2).sum(1).mean())),
        residuals_mm=resid.tolist(),
        in_bundle=joint is not None,
    )


def format_report(report: dict) -> str:
    """The Vicon-like calibration table of a report (CameraCalibrationReport.to_json(),
    the layout of RUN/cameras/report.json)."""
    lines = [
        f"{'camera':<10} {'frames':>6} {'image px':>9} {'world mm':>9} "
        f"{'fx':>9} {'fy':>9} {'cx':>8} {'cy':>8} {'k1':>8}"
    ]
    for p in report["cameras"]:
        if not p["frames"]:
            lines.append(f"{p['camera']:<10} {0:>6}")
            continue
        lines.append(
            f"{p['camera']:<10} {p['frames']:>6} "
            f"{p['image_rms_px']:>9.4f} {p['world_rms_mm']:>9.4f} "
            f"{p['fx']:>9.2f} {p['fy']:>9.2f} {p['cx']:>8.2f} {p['cy']:>8.2f} {p['k1']:>8.4f}"
        )
    w = report["wand"]
    lines.append(
        f"wand {w['length_mm']:g} mm: {w['frames_used']}/{w['frames']} frames; length error "
        f"mean {w['length_error_mean_mm']:+.4f} mm, RMS {w['length_error_rms_mm']:.4f} mm"
    )
    h = w.get("held_out")
    if h and h["frames_measured"]:
        sem = f" +- {h['length_error_sem_mm']:.4f}" if h["length_error_sem_mm"] is not None else ""
        lines.append(
            f"held-out wand frames: {h['frames_measured']}/{h['frames']} measured; length error "
            f"mean {h['length_error_mean_mm']:+.4f}{sem} mm, "
            f"RMS {h['length_error_rms_mm']:.4f} mm, "
            f"max {h['length_error_max_mm']:.4f} mm"
        )
        if h["frames_min_views"]:
            lines.append(
                f"  seen by >= {h['min_views']} cameras: {h['frames_min_views']} frames, "
                f"RMS {h['length_error_rms_min_views_mm']:.4f} mm"
            )
    b = report["bundle"]
    lines.append(
        f"bundle: RMS {b['rms_px']:.4f} px over {b['observations']} observations "
        f"(root {b['root_camera']})"
    )
    lf = report.get("lframe")
    if lf:
        lines.append(
            f"L-frame: {lf['markers']} markers, residual RMS {lf['rms_mm']:.4f} mm, "
            f"scale {lf['scale']:.6f} ({lf['scale_error_percent']:+.3f} %)"
        )
    for wn in report.get("warnings", []):
        lines.append(f"warning: {wn}")
    return "\n".join(lines)
