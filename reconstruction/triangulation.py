"""Multi-view triangulation: batched linear DLT and Gauss-Newton refinement.

Observations are ideal (undistorted) pixels, shape (C, N, 2) with NaN where a
camera does not see a point; sigma (C, N) is the per-observation centroid
standard deviation (px, isotropic). Points are world mm. Covariances are
(J^T W J)^-1 with W = 1/sigma^2: honest when sigma is the true centroid noise.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .camera import Camera

__all__ = ["triangulate_dlt", "refine_points", "Triangulated", "project_ideal"]


def _stack(cams: list[Camera]):
    R = np.stack([c.R for c in cams])
    t = np.stack([c.t for c in cams])
    K = np.stack([c.K for c in cams])
    return R, t, K


def project_ideal(cams: list[Camera], X: np.ndarray) -> np.ndarray:
    """World points (N,3) mm -> ideal pixels (C,N,2) (no distortion)."""
    R, t, K = _stack(cams)
    Xc = np.einsum("cij,nj->cni", R, X) + t[:, None, :]
    with np.errstate(divide="ignore", invalid="ignore"):
        x = Xc[..., 0] / Xc[..., 2]
        y = Xc[..., 1] / Xc[..., 2]
    u = K[:, 0, 0, None] * x + K[:, 0, 1, None] * y + K[:, 0, 2, None]
    v = K[:, 1, 1, None] * y + K[:, 1, 2, None]
    out = np.stack([u, v], -1)
    out[Xc[..., 2] <= 0] = np.nan
    return out


def triangulate_dlt(cams: list[Camera], uv: np.ndarray) -> np.ndarray:
    """Linear DLT on normalised coordinates. uv: (C,N,2) ideal px, NaN = unseen.
    Returns (N,3) mm; NaN where fewer than 2 views."""
    R, t, K = _stack(cams)
    C, N, _ = uv.shape
    seen = np.all(np.isfinite(uv), axis=-1)  # (C,N)
    Kinv = np.linalg.inv(K)
    # normalised coordinates
    xn = np.einsum("cij,cnj->cni", Kinv[:, :2, :], np.concatenate([np.nan_to_num(uv), np.ones((C, N, 1))], -1))
    P = np.concatenate([R, t[:, :, None]], axis=2)  # (C,3,4)
    A1 = xn[..., 0, None] * P[:, None, 2, :] - P[:, None, 0, :]  # (C,N,4)
    A2 = xn[..., 1, None] * P[:, None, 2, :] - P[:, None, 1, :]
    A = np.concatenate([A1, A2], axis=0) * np.concatenate([seen, seen], 0)[..., None]  # (2C,N,4)
    A = np.transpose(A, (1, 0, 2))  # (N,2C,4)
    # scale columns for conditioning (mm vs 1)
    s = np.array([1e-3, 1e-3, 1e-3, 1.0])
    _, _, Vt = np.linalg.svd(A * s, full_matrices=False)
    h = Vt[:, -1, :] * s
    with np.errstate(divide="ignore", invalid="ignore"):
        X = h[:, :3] / h[:, 3:4]
    X[seen.sum(0) < 2] = np.nan
    return X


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
    cams: list[Camera],
    uv: np.ndarray,
    X0: np.ndarray | None = None,
    sigma: np.ndarray | float = 1.0,
    iterations: int = 6,
) -> Triangulated:
    """Gauss-Newton minimisation of the weighted reprojection error, batched over
    points. uv (C,N,2) ideal px (NaN unseen), sigma (C,N) or scalar px, X0 (N,3)
    initial mm (DLT when None). cov = (J^T W J)^-1 at the solution."""
    R, t, K = _stack(cams)
    C, N, _ = uv.shape
    seen = np.all(np.isfinite(uv), axis=-1)
    sig = np.broadcast_to(np.asarray(sigma, float), (C, N))
    wgt = np.where(seen, 1.0 / np.square(np.where(seen, sig, 1.0)), 0.0)  # (C,N)
    obs = np.nan_to_num(uv)
    X = triangulate_dlt(cams, uv) if X0 is None else np.array(X0, float, copy=True)
    bad = ~np.all(np.isfinite(X), axis=1)
    X[bad] = 0.0
    fx, fy, sk = K[:, 0, 0, None], K[:, 1, 1, None], K[:, 0, 1, None]
    cx, cy = K[:, 0, 2, None], K[:, 1, 2, None]
    H = np.zeros((N, 3, 3))
    for it in range(iterations + 1):
        Xc = np.einsum("cij,nj->cni", R, X) + t[:, None, :]
        z = Xc[..., 2]
        zs = np.where(np.abs(z) > 1e-9, z, 1e-9)
        x, y = Xc[..., 0] / zs, Xc[..., 1] / zs
        u = fx * x + sk * y + cx
        v = fy * y + cy
        r = np.stack([obs[..., 0] - u, obs[..., 1] - v], -1)  # (C,N,2)
        # d(u,v)/dXc
        Ju = np.stack([fx / zs, sk / zs, -(fx * x + sk * y) / zs], -1)
        Jv = np.stack([np.zeros_like(zs), fy / zs, -fy * y / zs], -1)
        Ju = np.einsum("cnk,ckj->cnj", Ju, R)
        Jv = np.einsum("cnk,ckj->cnj", Jv, R)
        H = np.einsum("cn,cni,cnj->nij", wgt, Ju, Ju) + np.einsum("cn,cni,cnj->nij", wgt, Jv, Jv)
        if it == iterations:
            break
        g = np.einsum("cn,cni->ni", wgt * r[..., 0], Ju) + np.einsum("cn,cni->ni", wgt * r[..., 1], Jv)
        ok = np.linalg.det(H) > 1e-30
        dx = np.zeros_like(X)
        if np.any(ok):
            dx[ok] = np.linalg.solve(H[ok], g[ok][..., None])[..., 0]
        X = X + dx
        if np.nanmax(np.abs(dx), initial=0.0) < 1e-7:
            # one more pass to get residuals/H at the final X
            iterations = it + 1
    nv = seen.sum(0)
    with np.errstate(invalid="ignore", divide="ignore"):
        cov = np.full((N, 3, 3), np.nan)
        ok = (nv >= 2) & (np.linalg.det(H) > 1e-30)
        cov[ok] = np.linalg.inv(H[ok])
        r2 = np.where(seen, (r**2).sum(-1), 0.0)
        rms = np.sqrt(r2.sum(0) / np.maximum(nv, 1))
        chi2 = (wgt * r2).sum(0)
    res = np.where(seen[..., None], r, np.nan)
    X[bad | (nv < 2)] = np.nan
    rms[nv < 2] = np.nan
    return Triangulated(X, cov, rms, nv, res, chi2)
