"""Multi-view triangulation: batched linear DLT and Gauss-Newton refinement.

Observations are ideal (undistorted) pixels, shape (C, N, 2) with NaN where a
camera does not see a point; sigma (C, N) is the per-observation centroid
standard deviation (px, isotropic). Points are world mm. Covariances are
(J^T W J)^-1 with W = 1/sigma^2: honest when sigma is the true centroid noise.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # annotations only: camera.py imports this module
    from prs_mocap.cameras.model import Camera, CameraGroup


__all__ = ["triangulate_dlt", "refine_points", "Triangulated"]


class _Geom:
    """Stacked camera arrays (C,3,3) R, (C,3) t, (C,3,3) K and derived terms."""

    __slots__ = ("R", "t", "K", "RT", "Kinv", "P", "fx", "fy", "sk", "cx", "cy")

    def __init__(self, cams):
        self.R = np.stack([c.R for c in cams])
        self.t = np.stack([c.t for c in cams])
        self.K = np.stack([c.K for c in cams])
        self.RT = np.ascontiguousarray(self.R.transpose(0, 2, 1))
        self.Kinv = np.linalg.inv(self.K)
        self.P = np.concatenate([self.R, self.t[:, :, None]], axis=2)  # (C,3,4) normalised
        K = self.K
        self.fx, self.fy, self.sk = K[:, 0, 0, None], K[:, 1, 1, None], K[:, 0, 1, None]
        self.cx, self.cy = K[:, 0, 2, None], K[:, 1, 2, None]


def _geom(cams) -> _Geom:
    """The stacked arrays of a CameraGroup (built once per group) or of a list of
    cameras (built on each call: a few microseconds against the triangulation)."""
    stacked = getattr(cams, "stacked", None)
    return stacked if stacked is not None else _Geom(cams)


def _stack(cams: list[Camera] | CameraGroup):
    g = _geom(cams)
    return g.R, g.t, g.K


def _to_cam(g: _Geom, X: np.ndarray) -> np.ndarray:
    """World points (N,3) -> camera frames (C,N,3)."""
    return np.matmul(X[None], g.RT) + g.t[:, None, :]


def triangulate_dlt(cams: list[Camera] | CameraGroup, uv: np.ndarray) -> np.ndarray:
    """Linear DLT on normalised coordinates. uv: (C,N,2) ideal px, NaN = unseen.
    Returns (N,3) mm; NaN where fewer than 2 views."""
    g = _geom(cams)
    C, N, _ = uv.shape
    seen = np.all(np.isfinite(uv), axis=-1)  # (C,N)
    Kinv = g.Kinv
    # normalised coordinates
    uv0 = np.nan_to_num(uv)
    xn0 = (
        Kinv[:, 0, 0, None] * uv0[..., 0] + Kinv[:, 0, 1, None] * uv0[..., 1] + Kinv[:, 0, 2, None]
    )
    xn1 = (
        Kinv[:, 1, 0, None] * uv0[..., 0] + Kinv[:, 1, 1, None] * uv0[..., 1] + Kinv[:, 1, 2, None]
    )
    P = g.P  # (C,3,4)
    sf = seen.astype(np.float64)[..., None]
    A = np.empty((N, 2 * C, 4))
    At = A.reshape(N, C, 2, 4).transpose(1, 0, 2, 3)  # (C,N,2,4) view
    At[:, :, 0, :] = (xn0[..., None] * P[:, None, 2, :] - P[:, None, 0, :]) * sf
    At[:, :, 1, :] = (xn1[..., None] * P[:, None, 2, :] - P[:, None, 1, :]) * sf
    # scale columns for conditioning (mm vs 1)
    s = np.array([1e-3, 1e-3, 1e-3, 1.0])
    _, _, Vt = np.linalg.svd(A * s, full_matrices=False)
    h = Vt[:, -1, :] * s
    with np.errstate(divide="ignore", invalid="ignore"):
        X = h[:, :3] / h[:, 3:4]
    X[seen.sum(0) < 2] = np.nan
    return X


def _adj3(H: np.ndarray):
    """Adjugate (N,3,3) and determinant (N,) of a batch of 3x3 matrices."""
    a, b, c = H[:, 0, 0], H[:, 0, 1], H[:, 0, 2]
    d, e, f = H[:, 1, 0], H[:, 1, 1], H[:, 1, 2]
    p, q, r = H[:, 2, 0], H[:, 2, 1], H[:, 2, 2]
    A00 = e * r - f * q
    A01 = c * q - b * r
    A02 = b * f - c * e
    A10 = f * p - d * r
    A11 = a * r - c * p
    A12 = c * d - a * f
    A20 = d * q - e * p
    A21 = b * p - a * q
    A22 = a * e - b * d
    det = a * A00 + b * A10 + c * A20
    adj = np.stack([A00, A01, A02, A10, A11, A12, A20, A21, A22], axis=1).reshape(-1, 3, 3)
    return adj, det


def _solve3(H: np.ndarray, g: np.ndarray):
    """Batched 3x3 solve H x = g by the adjugate; returns (x, det)."""
    adj, det = _adj3(H)
    with np.errstate(invalid="ignore", divide="ignore"):
        x = np.matmul(adj, g[:, :, None])[:, :, 0] / det[:, None]
    return x, det


@dataclass
class Triangulated:
    """Refined points: X (N,3) mm, cov (N,3,3) mm^2, rms_px (N,), n_views (N,),
    residuals (C,N,2) px (NaN where unseen), chi2 (N,) (sum of squared
    normalised residuals)."""

    X: np.ndarray
    cov: np.ndarray
    rms_px: np.ndarray
    n_views: np.ndarray
    residuals: np.ndarray
    chi2: np.ndarray


def refine_points(
    cams: list[Camera] | CameraGroup,
    uv: np.ndarray,
    X0: np.ndarray | None = None,
    sigma: np.ndarray | float = 1.0,
    iterations: int = 6,
) -> Triangulated:
    """Gauss-Newton minimisation of the weighted reprojection error, batched over
    points. uv (C,N,2) ideal px (NaN unseen), sigma (C,N) or scalar px, X0 (N,3)
    initial mm (DLT when None). cov = (J^T W J)^-1 at the solution."""
    gm = _geom(cams)
    R = gm.R
    C, N, _ = uv.shape
    seen = np.all(np.isfinite(uv), axis=-1)
    sig = np.broadcast_to(np.asarray(sigma, float), (C, N))
    wgt = np.where(seen, 1.0 / np.square(np.where(seen, sig, 1.0)), 0.0)  # (C,N)
    obs = np.nan_to_num(uv)
    X = triangulate_dlt(cams, uv) if X0 is None else np.array(X0, float, copy=True)
    bad = ~np.all(np.isfinite(X), axis=1)
    X[bad] = 0.0
    fx, fy, sk = gm.fx, gm.fy, gm.sk
    cx, cy = gm.cx, gm.cy
    H = np.zeros((N, 3, 3))
    # J in (N, C, 2, 3) layout so that J^T W J is one batched matmul
    J = np.empty((N, C, 2, 3))
    Jc = J.transpose(1, 0, 2, 3)  # (C,N,2,3) view
    r = np.empty((C, N, 2))
    wT = np.repeat(wgt.T, 2, axis=1)  # (N, 2C)
    R0, R1, R2 = R[:, None, 0, :], R[:, None, 1, :], R[:, None, 2, :]  # (C,1,3)
    for it in range(iterations + 1):
        Xc = _to_cam(gm, X)
        z = Xc[..., 2]
        zs = np.where(np.abs(z) > 1e-9, z, 1e-9)
        iz = 1.0 / zs
        x, y = Xc[..., 0] * iz, Xc[..., 1] * iz
        fxx = fx * x + sk * y  # ideal projection (projection.py) inline with its Jacobian
        r[..., 0] = obs[..., 0] - (fxx + cx)
        r[..., 1] = obs[..., 1] - (fy * y + cy)
        # d(u,v)/dX = d(u,v)/dXc R
        a0, a1, a2 = (fx * iz)[..., None], (sk * iz)[..., None], (-fxx * iz)[..., None]
        Jc[:, :, 0, :] = a0 * R0 + a1 * R1 + a2 * R2
        b1, b2 = (fy * iz)[..., None], (-fy * y * iz)[..., None]
        Jc[:, :, 1, :] = b1 * R1 + b2 * R2
        J2 = J.reshape(N, 2 * C, 3)
        JtW = J2.transpose(0, 2, 1) * wT[:, None, :]  # (N,3,2C)
        H = np.matmul(JtW, J2)
        if it == iterations:
            break
        rT = r.transpose(1, 0, 2).reshape(N, 2 * C, 1)
        g = np.matmul(JtW, rT)[..., 0]
        dx, det = _solve3(H, g)
        ok = det > 1e-30
        dx[~ok] = 0.0
        X = X + dx
        if np.nanmax(np.abs(dx), initial=0.0) < 1e-7:
            # one more pass to get residuals/H at the final X
            iterations = it + 1
    nv = seen.sum(0)
    with np.errstate(invalid="ignore", divide="ignore"):
        adj, det = _adj3(H)
        ok = (nv >= 2) & (det > 1e-30)
        cov = np.where(ok[:, None, None], adj / np.where(ok, det, 1.0)[:, None, None], np.nan)
        r2 = np.where(seen, (r**2).sum(-1), 0.0)
        rms = np.sqrt(r2.sum(0) / np.maximum(nv, 1))
        chi2 = (wgt * r2).sum(0)
    res = np.where(seen[..., None], r, np.nan)
    X[bad | (nv < 2)] = np.nan
    rms[nv < 2] = np.nan
    return Triangulated(X, cov, rms, nv, res, chi2)
