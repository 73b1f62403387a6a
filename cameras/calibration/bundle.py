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

import cv2
import numpy as np
from scipy.optimize import least_squares
from scipy.sparse import coo_matrix, csr_matrix

from prs_mocap.common.geometry import rodrigues, rot_z_to

from prs_mocap.cameras.model import Camera
from prs_mocap.cameras.projection import project_camera_frame

from prs_mocap.cameras.calibration.lm import levenberg_marquardt

__all__ = [
    "WandObs",
    "StaticObs",
    "BundleResult",
    "bundle_adjust",
    "project_params",
    "rodrigues",
    "rot_z_to",
]

N_INTR = 6  # fx, fy, cx, cy, k1, k2
N_EXTR = 6  # rvec, t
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
    centres: np.ndarray  # (F, 3) mm
    directions: np.ndarray  # (F, 3) unit
    residuals: np.ndarray  # (N, 2) px, projection - observation
    cost: float
    nfev: int
    status: str
    static_R: np.ndarray | None = None  # object -> gauge frame rotation
    static_t: np.ndarray | None = None  # (3,) mm
    static_residuals: np.ndarray | None = None  # (K, 2) px, unweighted
    # for the covariance (cameras/calibration/covariance.py): the solution vector, its layout,
    # the PLAIN (not loss-scaled) sparse Jacobian of the residuals at it (held
    # distortion columns zero), those columns, and the residual vector
    x: np.ndarray | None = None
    layout: "_Layout | None" = None
    jac: object = None
    held_cols: tuple = ()
    fun: np.ndarray | None = None


def project_params(rvec, t, intr, X, R=None):
    """Per-observation projection, vectorised over observations: rvec (N,3), t (N,3),
    intr (N,6) = fx, fy, cx, cy, k1, k2 (Camera.to_params), X (N,3) -> (N,2) px;
    the camera model of cameras/projection.py (zero skew, p1 = p2 = k3 = 0),
    z clamped at 1e-6 mm so that residuals stay finite.  R: rodrigues(rvec) when the
    caller has it (e.g. one per camera, indexed per observation: the same values)."""
    R = rodrigues(rvec) if R is None else R
    Xc = np.einsum("nij,nj->ni", R, X) + t
    return project_camera_frame(
        Xc,
        intr[:, 0],
        intr[:, 1],
        0.0,
        intr[:, 2],
        intr[:, 3],
        (intr[:, 4], intr[:, 5], 0.0, 0.0, 0.0),
        min_z=1e-6,
    )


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


def _assemble(
    parts: list[np.ndarray], blocks: list[np.ndarray], n_rows: int, n: int, free_cols: np.ndarray
) -> csr_matrix:
    """The sparse Jacobian (n_rows, free columns) of observation blocks: parts[k]
    (n_k, 2, m_k) derivatives of the u and v rows by the parameters blocks[k]
    (n_k, m_k) (column -1: not a parameter)."""
    rows, cols, data, r0 = [], [], [], 0
    for val, cc in zip(parts, blocks):
        nk = len(cc)
        ok = cc >= 0
        rr = np.broadcast_to(np.arange(nk)[:, None], cc.shape)[ok]
        rows += [r0 + 2 * rr, r0 + 2 * rr + 1]
        cols += [cc[ok], cc[ok]]
        data += [val[:, 0][ok], val[:, 1][ok]]
        r0 += 2 * nk
    remap = -np.ones(n, int)
    remap[free_cols] = np.arange(free_cols.size)
    c = remap[np.concatenate(cols)]
    keep = c >= 0
    return csr_matrix(
        (np.concatenate(data)[keep], (np.concatenate(rows)[keep], c[keep])),
        shape=(n_rows, free_cols.size),
    )


class _Layout:
    def __init__(self, C: int, F: int, fixed: int, static: bool = False):
        self.C, self.F, self.fixed = C, F, fixed
        self.free = [c for c in range(C) if c != fixed]
        self.extr_col = {c: N_EXTR * k for k, c in enumerate(self.free)}
        self.intr0 = N_EXTR * len(self.free)
        self.frame0 = self.intr0 + N_INTR * C
        self.static0 = self.frame0 + N_FRAME * F
        self.n = self.static0 + (6 if static else 0)


def bundle_adjust(
    cameras: list[Camera],
    obs: WandObs,
    centres: np.ndarray,
    directions: np.ndarray,
    length_mm: float,
    fixed: int = 0,
    loss: str = "soft_l1",
    f_scale_px: float = 0.1,
    max_nfev: int = 200,
    fix_distortion: bool = False,
    static: StaticObs | None = None,
    fix_k2: bool = False,
    solver: str = "lm",
) -> BundleResult:
    """Refine cameras and wand poses (and the static object's pose); see the module docstring.

    solver: "lm" (cameras/calibration/lm.py: analytic Jacobian, sparse direct steps) or "trf"
    (scipy.optimize.least_squares with finite differences and LSMR, the solver this
    module used before; both minimise the same robust cost, see
    tests/test_bundle_solver.py)."""
    C, F = len(cameras), len(centres)
    L = _Layout(C, F, fixed, static is not None)
    R0f = rot_z_to(np.asarray(directions, float))
    p0 = np.array([c.to_params() for c in cameras])  # (C, 12): extrinsics, intrinsics
    rv0, t0 = p0[:, :3].copy(), p0[:, 3:6].copy()
    x0 = np.zeros(L.n)
    for c in L.free:
        x0[L.extr_col[c] : L.extr_col[c] + N_EXTR] = p0[c, :N_EXTR]
    for c in range(C):
        x0[L.intr0 + N_INTR * c : L.intr0 + N_INTR * (c + 1)] = p0[c, N_EXTR:]
    fr = x0[L.frame0 : L.static0].reshape(F, N_FRAME)
    fr[:, :3] = centres
    if static is not None:
        x0[L.static0 : L.static0 + 3] = np.asarray(static.rvec0, float).ravel()
        x0[L.static0 + 3 : L.static0 + 6] = np.asarray(static.t0, float).ravel()
    sign = np.where(obs.marker == 0, 0.5, -0.5) * length_mm
    cam_i, frm_i = obs.cam, obs.frame
    dist_cols = []
    if fix_distortion or fix_k2:  # held at 0 (fix_k2: a one-term radial lens, k1 only)
        dist_cols = [
            L.intr0 + N_INTR * c + k for c in range(C) for k in ((4, 5) if fix_distortion else (5,))
        ]

    def unpack(x):
        rv, tt = rv0.copy(), t0.copy()
        for c in L.free:
            rv[c] = x[L.extr_col[c] : L.extr_col[c] + 3]
            tt[c] = x[L.extr_col[c] + 3 : L.extr_col[c] + 6]
        intr = x[L.intr0 : L.frame0].reshape(C, N_INTR)
        f = x[L.frame0 : L.static0].reshape(F, N_FRAME)
        v = np.concatenate([f[:, 3:5], np.ones((F, 1))], axis=1)
        d = np.einsum("fij,fj->fi", R0f, v / np.linalg.norm(v, axis=1, keepdims=True))
        return rv, tt, intr, f[:, :3], d

    def resid(x):
        if dist_cols:
            x = x.copy()
            x[dist_cols] = 0.0
        rv, tt, intr, cen, d = unpack(x)
        X = cen[frm_i] + sign[:, None] * d[frm_i]
        r = (
            project_params(rv[cam_i], tt[cam_i], intr[cam_i], X, rodrigues(rv)[cam_i]) - obs.uv
        ).ravel()
        if static is None:
            return r
        return np.concatenate([r, static.weight * static_resid(x, rv, tt, intr).ravel()])

    def static_resid(x, rv, tt, intr):
        Ro = rodrigues(x[L.static0 : L.static0 + 3])[0]
        Xs = static.local[static.marker] @ Ro.T + x[L.static0 + 3 : L.static0 + 6]
        sc = static.cam
        return project_params(rv[sc], tt[sc], intr[sc], Xs, rodrigues(rv)[sc]) - static.uv

    def jac(x):
        """Analytic Jacobian (sparse, the layout of the sparsity pattern): per camera,
        cv2.projectPoints' derivatives by rvec, t, fx, fy, cx, cy, k1, k2 (the camera
        model of project_params), chained to the wand pose (centre, a, b) and the
        static object's pose through d uv / d X = (d uv / d t) R."""
        rv, tt, intr, cen, d = unpack(x)
        f = x[L.frame0 : L.static0].reshape(F, N_FRAME)
        v = np.concatenate([f[:, 3:5], np.ones((F, 1))], axis=1)
        nv = np.linalg.norm(v, axis=1)
        u = v / nv[:, None]
        # d d / d(a, b) = R0f (I - u u^T) / |v| restricted to the first two columns: (F, 3, 2)
        P = (np.eye(3)[None, :, :2] - u[:, :, None] * u[:, None, :2]) / nv[:, None, None]
        ddab = np.einsum("fij,fjk->fik", R0f, P)
        X = cen[frm_i] + sign[:, None] * d[frm_i]
        vals = np.zeros((N, 2, 12 + N_FRAME))
        dXs = None
        if static is not None:
            Ro, dRo = cv2.Rodrigues(x[L.static0 : L.static0 + 3])
            loc = static.local[static.marker]
            Xs = loc @ Ro.T + x[L.static0 + 3 : L.static0 + 6]
            # d Xs / d rvec_o: (K, 3, 3), column k = (dRo / d r_k) local
            dXs = np.einsum("kij,nj->nik", dRo.reshape(3, 3, 3), loc)
            svals = np.zeros((len(static.cam), 2, 12 + 6))
        for c in range(C):
            Rc = cv2.Rodrigues(rv[c])[0]
            K = np.array(
                [[intr[c, 0], 0.0, intr[c, 2]], [0.0, intr[c, 1], intr[c, 3]], [0.0, 0.0, 1.0]]
            )
            dist = np.array([intr[c, 4], intr[c, 5], 0.0, 0.0, 0.0])
            for pts, sel, tail in (
                (X, cam_rows[c], "frame"),
                (None if static is None else Xs, stat_rows[c], "static"),
            ):
                if pts is None or sel.size == 0:
                    continue
                Jc = cv2.projectPoints(pts[sel], rv[c], tt[c], K, dist)[1].reshape(-1, 2, 15)
                dX = Jc[:, :, 3:6] @ Rc  # d uv / d X
                blk = np.concatenate(
                    [Jc[:, :, 6:12], Jc[:, :, 0:6]], axis=2
                )  # intrinsics, extrinsics
                if tail == "frame":
                    ab = np.einsum("nij,njk->nik", dX, sign[sel, None, None] * ddab[frm_i[sel]])
                    vals[sel] = np.concatenate([blk, dX, ab], axis=2)
                else:
                    svals[sel] = static.weight * np.concatenate([blk, dX @ dXs[sel], dX], axis=2)
        parts = [vals]
        if static is not None:
            parts.append(svals)
        return _assemble(parts, jac_cols, n_rows, L.n, free_cols)

    N = len(obs)
    blocks = [
        np.concatenate(
            [_camera_cols(L, cam_i), L.frame0 + N_FRAME * frm_i[:, None] + np.arange(N_FRAME)],
            axis=1,
        )
    ]
    if static is not None:
        K = len(static.cam)
        blocks.append(
            np.concatenate(
                [_camera_cols(L, static.cam), np.broadcast_to(L.static0 + np.arange(6), (K, 6))],
                axis=1,
            )
        )
    r_all, c_all, n_rows = _sparsity(blocks)
    if solver == "trf":  # scipy's trust-region solver, finite differences and LSMR (the reference)
        S = coo_matrix((np.ones(r_all.size, np.int8), (r_all, c_all)), shape=(n_rows, L.n))
        res = least_squares(
            resid,
            x0,
            jac_sparsity=S.tocsr(),
            loss=loss,
            f_scale=f_scale_px,
            x_scale="jac",
            method="trf",
            max_nfev=max_nfev,
            xtol=1e-12,
            ftol=1e-12,
            gtol=1e-10,
            tr_solver="lsmr",
            tr_options={"atol": 1e-14, "btol": 1e-14, "maxiter": 5000},
        )
    elif solver == "lm":
        cam_rows = [np.flatnonzero(cam_i == c) for c in range(C)]
        stat_rows = [
            np.flatnonzero(static.cam == c) if static is not None else np.zeros(0, int)
            for c in range(C)
        ]
        jac_cols = blocks
        free_cols = np.setdiff1d(np.arange(L.n), dist_cols)
        x0 = x0.copy()
        x0[dist_cols] = 0.0
        xf = x0[free_cols]

        def full(xr):
            xx = x0.copy()
            xx[free_cols] = xr
            return xx

        fun, jf = (lambda xr: resid(full(xr))), (lambda xr: jac(full(xr)))
        nd = int(np.sum(np.asarray(dist_cols, int) < L.frame0))  # fixed columns before the frames
        fblocks = (L.frame0 - nd, L.static0 - nd, N_FRAME)  # per-frame poses: 5 x 5 blocks
        nfev = 0
        if loss != "linear" and np.median(np.abs(fun(xf))) > f_scale_px:
            # from a far start (the first bundle: chained essential matrices, most
            # residuals beyond the loss scale) the robust loss is nearly L1, where
            # reweighted Gauss-Newton crawls: least squares first brings them down
            pre = levenberg_marquardt(
                fun,
                jf,
                xf,
                loss="linear",
                max_nfev=max(1, max_nfev // 4),
                ftol=1e-4,
                blocks=fblocks,
            )
            xf, nfev = pre.x, pre.nfev
        res = levenberg_marquardt(
            fun,
            jf,
            xf,
            loss=loss,
            f_scale=f_scale_px,
            max_nfev=max(1, max_nfev - nfev),
            ftol=1e-12,
            xtol=1e-12,
            gtol=1e-10,
            blocks=fblocks,
        )
        res.x = full(res.x)
        res.nfev += nfev
    else:
        raise ValueError(f"bundle_adjust: unknown solver {solver!r} (lm, trf)")
    x = res.x
    if dist_cols:
        x[dist_cols] = 0.0
    rv, tt, intr, cen, d = unpack(x)
    cams = [
        Camera.from_params(cam.name, cam.width, cam.height, np.concatenate([rv[c], tt[c], intr[c]]))
        for c, cam in enumerate(cameras)
    ]
    fun = resid(x)
    if solver == "trf":
        jac_plain = _plain_jacobian(res.jac, res.fun, loss, f_scale_px)
    else:  # the analytic Jacobian at the solution, held columns zero
        Jf = jac(x).tocoo()
        jac_plain = csr_matrix((Jf.data, (Jf.row, free_cols[Jf.col])), shape=(Jf.shape[0], L.n))
    out = BundleResult(
        cams,
        cen,
        d,
        fun[: 2 * N].reshape(-1, 2),
        float(res.cost),
        int(res.nfev),
        res.message,
        x=x.copy(),
        layout=L,
        jac=jac_plain,
        held_cols=tuple(dist_cols),
        fun=fun,
    )
    if static is not None:
        out.static_R = rodrigues(x[L.static0 : L.static0 + 3])[0]
        out.static_t = x[L.static0 + 3 : L.static0 + 6].copy()
        out.static_residuals = static_resid(x, rv, tt, intr)
    return out
