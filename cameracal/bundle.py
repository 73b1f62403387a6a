"""Wand bundle adjustment: cameras (intrinsics fx, fy, cx, cy, k1, k2 and
extrinsics) and wand poses (centre + direction, length fixed) by
scipy.optimize.least_squares with a sparse Jacobian and a robust loss.

Observations: blob centroids (distorted px) of wand marker m (0: +L/2 end,
1: -L/2 end) in frame f seen by camera c.  Marker X = centre_f + (+-L/2) d_f,
d_f = R0_f normalize([a_f, b_f, 1]) (gnomonic parametrisation around the
initial direction: no pole).  The gauge: camera ``fixed`` keeps its extrinsics
(rotation and position), the wand length fixes the scale.

Optionally a static rigid object of known shape (the L-frame: marker
coordinates in its own frame) seen in one static capture joins the adjustment
with its 6-dof pose free; its residuals are weighted by ``StaticObs.weight``
(wand sigma over its mean-centroid sigma), so the cameras must also agree on
where its precisely known markers are.

Units: mm, px.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.sparse import coo_matrix

from common.geometry import rodrigues, rot_z_to

from reconstruction.camera import Camera
from reconstruction.projection import project_camera_frame

__all__ = ["WandObs", "StaticObs", "BundleResult", "bundle_adjust", "project_params", "rodrigues", "rot_z_to"]

N_INTR = 6   # fx, fy, cx, cy, k1, k2
N_EXTR = 6   # rvec, t
N_FRAME = 5  # centre, a, b


@dataclass
class WandObs:
    """Flat list of observations: cam (N,), frame (N,), marker (N,) in {0, 1}, uv (N, 2) px."""
    cam: np.ndarray
    frame: np.ndarray
    marker: np.ndarray
    uv: np.ndarray

    def select(self, keep: np.ndarray) -> "WandObs":
        return WandObs(self.cam[keep], self.frame[keep], self.marker[keep], self.uv[keep])

    def __len__(self) -> int:
        return int(self.cam.size)


@dataclass
class StaticObs:
    """A rigid object of known shape in one static capture: marker ``marker`` (index
    into ``local``, (M, 3) mm in the object frame) seen by camera ``cam`` at ``uv``
    (K, 2) distorted px; initial pose object -> gauge frame X = R(rvec0) x + t0."""
    local: np.ndarray
    cam: np.ndarray
    marker: np.ndarray
    uv: np.ndarray
    rvec0: np.ndarray
    t0: np.ndarray
    weight: float = 1.0


@dataclass
class BundleResult:
    cameras: list[Camera]
    centres: np.ndarray        # (F, 3) mm
    directions: np.ndarray     # (F, 3) unit
    residuals: np.ndarray      # (N, 2) px, projection - observation
    cost: float
    nfev: int
    status: str
    static_R: np.ndarray | None = None          # object -> gauge frame rotation
    static_t: np.ndarray | None = None          # (3,) mm
    static_residuals: np.ndarray | None = None  # (K, 2) px, unweighted
    # for the covariance (cameracal/covariance.py): the solution vector, its layout,
    # the PLAIN (not loss-scaled) sparse Jacobian of the residuals at it (held
    # distortion columns zero), those columns, and the residual vector
    x: np.ndarray | None = None
    layout: "_Layout | None" = None
    jac: object = None
    held_cols: tuple = ()
    fun: np.ndarray | None = None


def project_params(rvec, t, intr, X):
    """Per-observation projection, vectorised over observations: rvec (N,3), t (N,3),
    intr (N,6) = fx, fy, cx, cy, k1, k2 (Camera.to_params), X (N,3) -> (N,2) px;
    the camera model of reconstruction/projection.py (zero skew, p1 = p2 = k3 = 0),
    z clamped at 1e-6 mm so that residuals stay finite."""
    R = rodrigues(rvec)
    Xc = np.einsum("nij,nj->ni", R, X) + t
    return project_camera_frame(Xc, intr[:, 0], intr[:, 1], 0.0, intr[:, 2], intr[:, 3],
                                (intr[:, 4], intr[:, 5], 0.0, 0.0, 0.0), min_z=1e-6)


def _camera_cols(L: "_Layout", cam: np.ndarray) -> np.ndarray:
    """(n, 12) parameter columns of the cameras of n observations: intrinsics, then
    extrinsics (-1 for the fixed camera's, which are not parameters)."""
    ec = np.array([L.extr_col.get(c, -1) for c in range(L.C)])[cam]
    ecols = np.where(ec[:, None] >= 0, ec[:, None] + np.arange(N_EXTR), -1)
    return np.concatenate([L.intr0 + N_INTR * cam[:, None] + np.arange(N_INTR), ecols], axis=1)


def _sparsity(blocks: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray, int]:
    """Jacobian sparsity entries of stacked observation blocks, each (n, k) parameter
    columns (-1: none) of observations with two residual rows (u, v)."""
    rows, cols, r0 = [], [], 0
    for cc in blocks:
        n = len(cc)
        rr = np.repeat(np.arange(n), cc.shape[1]).reshape(n, -1)
        ok = cc >= 0
        rows += [r0 + 2 * rr[ok], r0 + 2 * rr[ok] + 1]
        cols += [cc[ok], cc[ok]]
        r0 += 2 * n
    return np.concatenate(rows), np.concatenate(cols), r0


def _plain_jacobian(jac, fun, loss: str, f_scale: float):
    """The Jacobian of the plain residuals from least_squares' loss-scaled one.

    scipy returns J_mod = sqrt(rho'(z) + 2 z rho''(z)) J row by row with z =
    (f / f_scale)^2 and f the true residuals (its ``fun``); for 'soft_l1' that
    factor is (1 + z)^-3/4, for 'linear' 1.
    """
    from scipy.sparse import diags
    J = jac.tocsr() if hasattr(jac, "tocsr") else np.asarray(jac)
    if loss == "linear":
        return J
    if loss != "soft_l1":
        raise ValueError(f"bundle covariance: loss {loss!r} not supported (linear, soft_l1)")
    scale = (1.0 + (np.asarray(fun, float) / f_scale) ** 2) ** 0.75
    return diags(scale) @ J if hasattr(J, "tocsr") else J * scale[:, None]


class _Layout:
    def __init__(self, C: int, F: int, fixed: int, static: bool = False):
        self.C, self.F, self.fixed = C, F, fixed
        self.free = [c for c in range(C) if c != fixed]
        self.extr_col = {c: N_EXTR * k for k, c in enumerate(self.free)}
        self.intr0 = N_EXTR * len(self.free)
        self.frame0 = self.intr0 + N_INTR * C
        self.static0 = self.frame0 + N_FRAME * F
        self.n = self.static0 + (6 if static else 0)


def bundle_adjust(cameras: list[Camera], obs: WandObs, centres: np.ndarray, directions: np.ndarray,
                  length_mm: float, fixed: int = 0, loss: str = "soft_l1", f_scale_px: float = 0.1,
                  max_nfev: int = 200, fix_distortion: bool = False,
                  static: StaticObs | None = None, fix_k2: bool = False) -> BundleResult:
    """Refine cameras and wand poses (and the static object's pose); see the module docstring."""
    C, F = len(cameras), len(centres)
    L = _Layout(C, F, fixed, static is not None)
    R0f = rot_z_to(np.asarray(directions, float))
    p0 = np.array([c.to_params() for c in cameras])           # (C, 12): extrinsics, intrinsics
    rv0, t0 = p0[:, :3].copy(), p0[:, 3:6].copy()
    x0 = np.zeros(L.n)
    for c in L.free:
        x0[L.extr_col[c]:L.extr_col[c] + N_EXTR] = p0[c, :N_EXTR]
    for c in range(C):
        x0[L.intr0 + N_INTR * c:L.intr0 + N_INTR * (c + 1)] = p0[c, N_EXTR:]
    fr = x0[L.frame0:L.static0].reshape(F, N_FRAME)
    fr[:, :3] = centres
    if static is not None:
        x0[L.static0:L.static0 + 3] = np.asarray(static.rvec0, float).ravel()
        x0[L.static0 + 3:L.static0 + 6] = np.asarray(static.t0, float).ravel()
    sign = np.where(obs.marker == 0, 0.5, -0.5) * length_mm
    cam_i, frm_i = obs.cam, obs.frame
    dist_cols = []
    if fix_distortion or fix_k2:      # held at 0 (fix_k2: a one-term radial lens, k1 only)
        dist_cols = [L.intr0 + N_INTR * c + k for c in range(C) for k in ((4, 5) if fix_distortion else (5,))]

    def unpack(x):
        rv, tt = rv0.copy(), t0.copy()
        for c in L.free:
            rv[c] = x[L.extr_col[c]:L.extr_col[c] + 3]
            tt[c] = x[L.extr_col[c] + 3:L.extr_col[c] + 6]
        intr = x[L.intr0:L.frame0].reshape(C, N_INTR)
        f = x[L.frame0:L.static0].reshape(F, N_FRAME)
        v = np.concatenate([f[:, 3:5], np.ones((F, 1))], axis=1)
        d = np.einsum("fij,fj->fi", R0f, v / np.linalg.norm(v, axis=1, keepdims=True))
        return rv, tt, intr, f[:, :3], d

    def resid(x):
        if dist_cols:
            x = x.copy()
            x[dist_cols] = 0.0
        rv, tt, intr, cen, d = unpack(x)
        X = cen[frm_i] + sign[:, None] * d[frm_i]
        r = (project_params(rv[cam_i], tt[cam_i], intr[cam_i], X) - obs.uv).ravel()
        if static is None:
            return r
        return np.concatenate([r, static.weight * static_resid(x, rv, tt, intr).ravel()])

    def static_resid(x, rv, tt, intr):
        Ro = rodrigues(x[L.static0:L.static0 + 3])[0]
        Xs = static.local[static.marker] @ Ro.T + x[L.static0 + 3:L.static0 + 6]
        sc = static.cam
        return project_params(rv[sc], tt[sc], intr[sc], Xs) - static.uv

    N = len(obs)
    blocks = [np.concatenate([_camera_cols(L, cam_i), L.frame0 + N_FRAME * frm_i[:, None] + np.arange(N_FRAME)],
                             axis=1)]
    if static is not None:
        K = len(static.cam)
        blocks.append(np.concatenate([_camera_cols(L, static.cam),
                                      np.broadcast_to(L.static0 + np.arange(6), (K, 6))], axis=1))
    r_all, c_all, n_rows = _sparsity(blocks)
    S = coo_matrix((np.ones(r_all.size, np.int8), (r_all, c_all)), shape=(n_rows, L.n))
    res = least_squares(resid, x0, jac_sparsity=S.tocsr(), loss=loss, f_scale=f_scale_px, x_scale="jac",
                        method="trf", max_nfev=max_nfev, xtol=1e-12, ftol=1e-12, gtol=1e-10,
                        tr_solver="lsmr", tr_options={"atol": 1e-14, "btol": 1e-14, "maxiter": 5000})
    x = res.x
    if dist_cols:
        x[dist_cols] = 0.0
    rv, tt, intr, cen, d = unpack(x)
    cams = [Camera.from_params(cam.name, cam.width, cam.height, np.concatenate([rv[c], tt[c], intr[c]]))
            for c, cam in enumerate(cameras)]
    fun = resid(x)
    out = BundleResult(cams, cen, d, fun[:2 * N].reshape(-1, 2), float(res.cost), int(res.nfev), res.message,
                       x=x.copy(), layout=L, jac=_plain_jacobian(res.jac, res.fun, loss, f_scale_px),
                       held_cols=tuple(dist_cols), fun=fun)
    if static is not None:
        out.static_R = rodrigues(x[L.static0:L.static0 + 3])[0]
        out.static_t = x[L.static0 + 3:L.static0 + 6].copy()
        out.static_residuals = static_resid(x, rv, tt, intr)
    return out
