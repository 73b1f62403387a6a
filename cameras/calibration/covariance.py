"""Covariance of the calibrated cameras, in the world (L-frame) frame.

The wand bundle (cameras/calibration/bundle.py) estimates the cameras, the wand poses
and, when the L-frame joins it, the L-frame's pose; the world frame is the
L-frame's.  Its first-order covariance is s^2 (J^T J)^-1 over all parameters
(J the plain Jacobian at the solution, s^2 the residuals' variance per
degree of freedom); the wand poses are nuisance parameters, marginalised by
taking the camera and L-frame block of the inverse (the Schur complement).
The cameras in the world frame are a function of those parameters (the
bundle's gauge cameras moved by the inverse of the L-frame pose), so their
covariance is D C D^T with D that function's Jacobian.

Why it matters: every marker of every capture is triangulated with the same
cameras, so a camera error is an error common to all captures (a strain of
the measured space, a world-frame offset) that the per-capture marker
covariances cannot carry.  calibration/camera_term.py propagates this
covariance into the kinematic parameters.

Parameters per camera, in Camera.to_params order: rotation vector (3, rad),
t (3, mm), fx, fy, cx, cy (px), k1, k2.  Units: rad, mm, px.
"""

from __future__ import annotations

import cv2
import numpy as np
from scipy.sparse import csr_matrix

from prs_mocap.cameras.calibration.lm import _partition

from prs_mocap.common.geometry import rodrigues
from prs_mocap.cameras.covariance_file import N_CAM, PARAMS, CameraCovariance

from prs_mocap.cameras.model import Camera

from prs_mocap.cameras.calibration.bundle import (
    N_EXTR,
    N_FRAME,
    N_INTR,
    BundleResult,
    StaticObs,
    WandObs,
    bundle_adjust,
)

__all__ = [
    "bundle_camera_covariance",
    "predicted_camera_covariance",
    "CameraCovariance",
    "PARAMS",
    "N_CAM",
]


def _columns(res: BundleResult) -> np.ndarray:
    """Bundle parameter columns of the cameras (free extrinsics, intrinsics) and the
    L-frame pose, without the held (fixed-at-zero) distortion columns."""
    L = res.layout
    cols = list(range(0, L.intr0)) + list(range(L.intr0, L.frame0)) + list(range(L.static0, L.n))
    held = set(res.held_cols)
    return np.array([c for c in cols if c not in held], int)


def _world_params(res: BundleResult, x: np.ndarray) -> np.ndarray:
    """(C, 12) world-frame camera parameters of bundle vector x (held distortion
    terms are zero in x already)."""
    L = res.layout
    p = np.array([c.to_params() for c in res.cameras])  # gauge frame; the root keeps its pose
    for c in L.free:
        p[c, :N_EXTR] = x[L.extr_col[c] : L.extr_col[c] + N_EXTR]
    p[:, N_EXTR:] = x[L.intr0 : L.frame0].reshape(L.C, N_INTR)
    if L.static0 == L.n:  # no L-frame: the gauge is the world
        return p
    Ro = rodrigues(x[L.static0 : L.static0 + 3])[0]
    to = x[L.static0 + 3 : L.static0 + 6]
    Rc = rodrigues(p[:, :3])
    # world = Ro^T (gauge - to): camera x_c = Rc x_g + tc = (Rc Ro) x_w + (tc + Rc to)
    p[:, 3:6] = p[:, 3:6] + np.einsum("cij,j->ci", Rc, to)
    p[:, :3] = np.array([cv2.Rodrigues(np.ascontiguousarray(R))[0].ravel() for R in Rc @ Ro])
    return p


def _camera_block_inverse(H: csr_matrix, pos: np.ndarray) -> np.ndarray:
    """The (pos, pos) block of H^-1, pos every column but the wand poses' (which lie
    between them, 5 x 5 blocks): the inverse of the Schur complement of those blocks."""
    gap = np.flatnonzero(np.diff(pos) > 1)
    # the wand poses: columns a..b-1 (after the cameras; before the L-frame pose, if any)
    a, b = (int(pos[gap[0]]) + 1, int(pos[gap[0] + 1])) if gap.size else (pos[-1] + 1, H.shape[0])
    Hdd, Hdf, Hff, _ = _partition(H, (a, b, N_FRAME))
    inv = np.linalg.inv(Hff)
    B, k = Hff.shape[0], N_FRAME
    M = (Hdf.reshape(-1, B, k).transpose(1, 0, 2) @ inv).transpose(1, 0, 2).reshape(len(pos), -1)
    return np.linalg.inv(Hdd - M @ Hdf.T)


def bundle_camera_covariance(
    res: BundleResult, step: float = 1e-6, sigma_px: float | None = None
) -> CameraCovariance:
    """The world-frame camera covariance of a bundle result (see the module docstring).

    s^2 = sum of squared residuals / (rows - parameters); the inverse's camera and
    L-frame block is the inverse of the Schur complement of J^T J's wand-pose
    5 x 5 blocks; D by central differences of :func:`_world_params` (step in the
    parameters' own units: rad, mm, px; the map is smooth, so 1e-6 is far inside
    its linear range and far above rounding).  ``sigma_px``: the residuals' sigma
    when known (a prediction from noise-free observations), else estimated.
    """
    if res.x is None or res.jac is None or res.layout is None:
        raise ValueError("bundle result without its Jacobian (not from bundle_adjust)")
    L = res.layout
    held = set(res.held_cols)
    keep = np.array([c for c in range(L.n) if c not in held], int)
    J = res.jac.tocsc()[:, keep]
    n_rows, n_par = J.shape
    dof = max(n_rows - n_par, 1)
    s2 = float(res.fun @ res.fun / dof) if sigma_px is None else float(sigma_px) ** 2
    cols = _columns(res)
    Hinv_A = _camera_block_inverse(csr_matrix(J.T @ J), np.searchsorted(keep, cols))
    cov_A = s2 * 0.5 * (Hinv_A + Hinv_A.T)
    D = np.zeros((L.C * N_CAM, len(cols)))
    for j, c in enumerate(cols):
        xp, xm = res.x.copy(), res.x.copy()
        xp[c] += step
        xm[c] -= step
        D[:, j] = (_world_params(res, xp) - _world_params(res, xm)).ravel() / (2 * step)
    # rotation vectors near |r| = pi flip sign: differences there are not derivatives
    if not np.all(np.isfinite(D)) or np.abs(D).max() > 1e6:
        raise ValueError("bundle covariance: the world-frame camera map is not smooth here")
    frame = "root camera" if L.static0 == L.n else "world"
    return CameraCovariance(
        [c.name for c in res.cameras], D @ cov_A @ D.T, frame, float(np.sqrt(s2)), int(n_rows)
    )


def predicted_camera_covariance(
    cameras: list[Camera],
    wand_markers: np.ndarray,
    length_mm: float,
    lframe_world: np.ndarray,
    sigma_wand_px: float,
    sigma_lframe_px: float,
    radial_terms: int = 2,
    margin_px: float = 5.0,
    min_separation_px: float = 12.0,
) -> CameraCovariance:
    """The covariance a wand wave and an L-frame will give, before anything is rendered.

    cameras: the cameras as designed (world frame); wand_markers (F, 2, 3) mm, the
    planned wave; lframe_world (n, 3) mm its markers (its frame taken as the world).
    A wand frame is observed by a camera when both markers project inside the image
    (``margin_px``) in front of it and ``min_separation_px`` apart (two blobs), and used
    when two cameras observe it.  The bundle runs from the exact, noise-free
    projections (it is at its minimum at once), so its Jacobian is the design's; the
    residual sigma is the given one (``sigma_wand_px`` per axis; the L-frame's mean
    centroids weighted by ``sigma_wand_px / sigma_lframe_px``, as calibrate_cameras does).
    """
    X = np.asarray(wand_markers, float)
    F = len(X)
    ok = np.zeros((len(cameras), F), bool)
    uv = np.zeros((len(cameras), F, 2, 2))
    for c, cam in enumerate(cameras):
        p = cam.project(X.reshape(-1, 3)).reshape(F, 2, 2)
        inside = np.all(np.isfinite(p), axis=2) & cam.in_image(p.reshape(-1, 2), margin_px).reshape(
            F, 2
        )
        ok[c] = np.all(inside, axis=1) & (
            np.linalg.norm(p[:, 0] - p[:, 1], axis=1) > min_separation_px
        )
        uv[c] = p
    ok &= ok.sum(axis=0) >= 2
    fr = np.flatnonzero(ok.any(axis=0))
    remap = -np.ones(F, int)
    remap[fr] = np.arange(fr.size)
    cam_i, frm_i = np.nonzero(ok)
    obs = WandObs(
        np.repeat(cam_i, 2),
        np.repeat(remap[frm_i], 2),
        np.tile([0, 1], cam_i.size),
        uv[cam_i, frm_i].reshape(-1, 2),
    )
    L = np.asarray(lframe_world, float)
    sc, sm, suv = [], [], []
    for c, cam in enumerate(cameras):
        p = cam.project(L)
        vis = np.all(np.isfinite(p), axis=1) & cam.in_image(p, margin_px)
        sc += [c] * int(vis.sum())
        sm += list(np.flatnonzero(vis))
        suv.append(p[vis])
    static = StaticObs(
        L,
        np.array(sc, int),
        np.array(sm, int),
        np.concatenate(suv),
        np.zeros(3),
        np.zeros(3),
        weight=float(sigma_wand_px / sigma_lframe_px),
    )
    d = X[fr, 0] - X[fr, 1]
    res = bundle_adjust(
        cameras,
        obs,
        X[fr].mean(axis=1),
        d / np.linalg.norm(d, axis=1, keepdims=True),
        length_mm,
        fixed=0,
        loss="linear",
        max_nfev=5,
        static=static,
        fix_k2=radial_terms < 2,
    )
    return bundle_camera_covariance(res, sigma_px=sigma_wand_px)
