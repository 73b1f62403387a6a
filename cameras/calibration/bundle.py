"""Wand bundle adjustment: cameras (intrinsics fx, fy, cx, cy, k1, k2 and
extrinsics) and wand poses (centre + direction, length fixed) under a robust loss,
by cameras/calibration/lm.py (analytic Jacobian, Schur steps, normal equations of
cameras/calibration/normal.py) or, as the reference, scipy.optimize.least_squares.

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
from prs_mocap.cameras.calibration.normal import NormalPlan, ObservationBlock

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


def _held_columns(L: _Layout, fix_distortion: bool, fix_k2: bool) -> list[int]:
    """Columns held at 0: k1 and k2 of every camera (fix_distortion), or k2 only
    (fix_k2: a one-term radial lens)."""
    if not (fix_distortion or fix_k2):
        return []
    ks = (4, 5) if fix_distortion else (5,)
    return [L.intr0 + N_INTR * c + k for c in range(L.C) for k in ks]


def _start_vector(
    L: _Layout, p0: np.ndarray, centres: np.ndarray, static: StaticObs | None
) -> np.ndarray:
    """The parameter vector (L.n,) of the start: free extrinsics, intrinsics, wand
    centres (mm) with a = b = 0 (the initial directions), the static object's pose."""
    x0 = np.zeros(L.n)
    for c in L.free:
        x0[L.extr_col[c] : L.extr_col[c] + N_EXTR] = p0[c, :N_EXTR]
    for c in range(L.C):
        x0[L.intr0 + N_INTR * c : L.intr0 + N_INTR * (c + 1)] = p0[c, N_EXTR:]
    fr = x0[L.frame0 : L.static0].reshape(L.F, N_FRAME)
    fr[:, :3] = centres
    if static is not None:
        x0[L.static0 : L.static0 + 3] = np.asarray(static.rvec0, float).ravel()
        x0[L.static0 + 3 : L.static0 + 6] = np.asarray(static.t0, float).ravel()
    return x0


def _observation_blocks(L: _Layout, obs: WandObs, static: StaticObs | None) -> list[np.ndarray]:
    """Parameter columns (n, k) of each observation block: the wand's (camera, then
    the frame's pose), then the static object's (camera, then its pose)."""
    frame_cols = L.frame0 + N_FRAME * obs.frame[:, None] + np.arange(N_FRAME)
    blocks = [np.concatenate([_camera_cols(L, obs.cam), frame_cols], axis=1)]
    if static is not None:
        K = len(static.cam)
        pose_cols = np.broadcast_to(L.static0 + np.arange(6), (K, 6))
        blocks.append(np.concatenate([_camera_cols(L, static.cam), pose_cols], axis=1))
    return blocks


def _projection_derivatives(
    rv: np.ndarray, t: np.ndarray, intr: np.ndarray, pts: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """One camera's derivatives at points pts (n, 3) mm, from cv2.projectPoints (the
    camera model of project_params): (n, 2, 12) by the intrinsics fx, fy, cx, cy, k1,
    k2 then the extrinsics rvec, t; and d uv / d X (n, 2, 3) = (d uv / d t) R."""
    Rc = cv2.Rodrigues(rv)[0]
    K = np.array([[intr[0], 0.0, intr[2]], [0.0, intr[1], intr[3]], [0.0, 0.0, 1.0]])
    dist = np.array([intr[4], intr[5], 0.0, 0.0, 0.0])
    Jc = cv2.projectPoints(pts, rv, t, K, dist)[1].reshape(-1, 2, 15)
    dX = Jc[:, :, 3:6] @ Rc
    return np.concatenate([Jc[:, :, 6:12], Jc[:, :, 0:6]], axis=2), dX


@dataclass
class _Problem:
    """One adjustment's fixed data; its residuals (px) and their analytic Jacobian as
    functions of the full parameter vector x (layout ``L``)."""

    L: _Layout
    obs: WandObs
    static: StaticObs | None
    R0f: np.ndarray  # (F, 3, 3): the frames of the initial wand directions
    rv0: np.ndarray  # (C, 3) start rotation vectors (the fixed camera keeps its own)
    t0: np.ndarray  # (C, 3) start translations, mm
    sign: np.ndarray  # (N,) mm: +L/2 for marker 0, -L/2 for marker 1
    dist_cols: list[int]  # columns held at 0
    blocks: list[np.ndarray]  # parameter columns of each observation block
    sparsity: tuple[np.ndarray, np.ndarray, int]  # Jacobian rows, columns, row count
    cam_rows: list[np.ndarray]  # per camera: its wand observations
    stat_rows: list[np.ndarray]  # per camera: its static observations

    @classmethod
    def build(
        cls,
        cameras: list[Camera],
        obs: WandObs,
        directions: np.ndarray,
        length_mm: float,
        L: _Layout,
        static: StaticObs | None,
        dist_cols: list[int],
    ) -> "_Problem":
        p0 = np.array([c.to_params() for c in cameras])  # (C, 12): extrinsics, intrinsics
        blocks = _observation_blocks(L, obs, static)
        no_rows = np.zeros(0, int)
        return cls(
            L,
            obs,
            static,
            rot_z_to(np.asarray(directions, float)),
            p0[:, :3].copy(),
            p0[:, 3:6].copy(),
            np.where(obs.marker == 0, 0.5, -0.5) * length_mm,
            dist_cols,
            blocks,
            _sparsity(blocks),
            [np.flatnonzero(obs.cam == c) for c in range(L.C)],
            [no_rows if static is None else np.flatnonzero(static.cam == c) for c in range(L.C)],
        )

    def unpack(self, x):
        """x -> rvecs (C, 3), t (C, 3) mm, intrinsics (C, 6), centres (F, 3) mm,
        unit directions (F, 3)."""
        L = self.L
        rv, tt = self.rv0.copy(), self.t0.copy()
        for c in L.free:
            rv[c] = x[L.extr_col[c] : L.extr_col[c] + 3]
            tt[c] = x[L.extr_col[c] + 3 : L.extr_col[c] + 6]
        intr = x[L.intr0 : L.frame0].reshape(L.C, N_INTR)
        f = x[L.frame0 : L.static0].reshape(L.F, N_FRAME)
        v = np.concatenate([f[:, 3:5], np.ones((L.F, 1))], axis=1)
        d = np.einsum("fij,fj->fi", self.R0f, v / np.linalg.norm(v, axis=1, keepdims=True))
        return rv, tt, intr, f[:, :3], d

    def resid(self, x):
        """The residual vector: wand (u, v) per observation, then the weighted static ones."""
        if self.dist_cols:
            x = x.copy()
            x[self.dist_cols] = 0.0
        rv, tt, intr, cen, d = self.unpack(x)
        cam_i, frm_i = self.obs.cam, self.obs.frame
        X = cen[frm_i] + self.sign[:, None] * d[frm_i]
        r = (
            project_params(rv[cam_i], tt[cam_i], intr[cam_i], X, rodrigues(rv)[cam_i]) - self.obs.uv
        ).ravel()
        if self.static is None:
            return r
        return np.concatenate([r, self.static.weight * self.static_resid(x, rv, tt, intr).ravel()])

    def static_resid(self, x, rv, tt, intr):
        """(K, 2) px, unweighted: the static object's projections minus observations."""
        L, st = self.L, self.static
        Ro = rodrigues(x[L.static0 : L.static0 + 3])[0]
        Xs = st.local[st.marker] @ Ro.T + x[L.static0 + 3 : L.static0 + 6]
        sc = st.cam
        return project_params(rv[sc], tt[sc], intr[sc], Xs, rodrigues(rv)[sc]) - st.uv

    def _direction_jacobian(self, x) -> np.ndarray:
        """d direction / d(a, b) = R0f (I - u u^T) / |v|, its first two columns: (F, 3, 2)."""
        L = self.L
        f = x[L.frame0 : L.static0].reshape(L.F, N_FRAME)
        v = np.concatenate([f[:, 3:5], np.ones((L.F, 1))], axis=1)
        nv = np.linalg.norm(v, axis=1)
        u = v / nv[:, None]
        P = (np.eye(3)[None, :, :2] - u[:, :, None] * u[:, None, :2]) / nv[:, None, None]
        return np.einsum("fij,fjk->fik", self.R0f, P)

    def _static_points(self, x) -> tuple[np.ndarray, np.ndarray]:
        """The static markers in the gauge frame (K, 3) mm and d Xs / d rvec_o (K, 3, 3)
        (column k = (dRo / d r_k) local)."""
        L, st = self.L, self.static
        Ro, dRo = cv2.Rodrigues(x[L.static0 : L.static0 + 3])
        loc = st.local[st.marker]
        Xs = loc @ Ro.T + x[L.static0 + 3 : L.static0 + 6]
        return Xs, np.einsum("kij,nj->nik", dRo.reshape(3, 3, 3), loc)

    def jac(self, x, free_cols: np.ndarray) -> csr_matrix:
        """Analytic Jacobian (sparse, columns ``free_cols``) of :meth:`parts`."""
        return _assemble(self.parts(x), self.blocks, self.sparsity[2], self.L.n, free_cols)

    def parts(self, x) -> list[np.ndarray]:
        """The analytic derivatives of each observation block's u and v rows by its
        parameter columns (``blocks``): (n, 2, m) per block.  Per camera,
        cv2.projectPoints' derivatives by rvec, t, fx, fy, cx, cy, k1, k2 (the camera
        model of project_params), chained to the wand pose (centre, a, b) and the
        static object's pose through d uv / d X = (d uv / d t) R."""
        rv, tt, intr, cen, d = self.unpack(x)
        ddab = self._direction_jacobian(x)
        frm_i, st = self.obs.frame, self.static
        X = cen[frm_i] + self.sign[:, None] * d[frm_i]
        parts = [np.zeros((len(self.obs), 2, 12 + N_FRAME))]
        if st is not None:
            Xs, dXs = self._static_points(x)
            parts.append(np.zeros((len(st.cam), 2, 12 + 6)))
        for c in range(self.L.C):
            sel = self.cam_rows[c]
            if sel.size:
                blk, dX = _projection_derivatives(rv[c], tt[c], intr[c], X[sel])
                ab = np.einsum("nij,njk->nik", dX, self.sign[sel, None, None] * ddab[frm_i[sel]])
                parts[0][sel] = np.concatenate([blk, dX, ab], axis=2)
            sel = self.stat_rows[c]
            if st is not None and sel.size:
                blk, dX = _projection_derivatives(rv[c], tt[c], intr[c], Xs[sel])
                parts[1][sel] = st.weight * np.concatenate([blk, dX @ dXs[sel], dX], axis=2)
        return parts


@dataclass
class _Solution:
    """A solver's result: x (L.n,) with the held columns 0, the robust cost, residual
    evaluations, its message, and the plain Jacobian (all L.n columns) at x."""

    x: np.ndarray
    cost: float
    nfev: int
    message: str
    jac_plain: object


@dataclass
class _RobustFit:
    """The solvers' settings: scipy's loss name, its scale (px), the evaluation budget."""

    loss: str
    f_scale_px: float
    max_nfev: int
    ftol: float = 1e-12


def _solve_trf(prob: _Problem, x0: np.ndarray, fit: _RobustFit) -> _Solution:
    """scipy's trust-region solver, finite differences and LSMR (the reference)."""
    r_all, c_all, n_rows = prob.sparsity
    S = coo_matrix((np.ones(r_all.size, np.int8), (r_all, c_all)), shape=(n_rows, prob.L.n))
    res = least_squares(
        prob.resid,
        x0,
        jac_sparsity=S.tocsr(),
        loss=fit.loss,
        f_scale=fit.f_scale_px,
        x_scale="jac",
        method="trf",
        max_nfev=fit.max_nfev,
        xtol=1e-12,
        ftol=fit.ftol,
        gtol=1e-10,
        tr_solver="lsmr",
        tr_options={"atol": 1e-14, "btol": 1e-14, "maxiter": 5000},
    )
    x = res.x
    if prob.dist_cols:
        x[prob.dist_cols] = 0.0
    jac_plain = _plain_jacobian(res.jac, res.fun, fit.loss, fit.f_scale_px)
    return _Solution(x, res.cost, res.nfev, res.message, jac_plain)


@dataclass
class _Reduced:
    """The problem over its free columns (the held ones stay at their x0 value, 0)."""

    prob: _Problem
    x0: np.ndarray
    free_cols: np.ndarray

    def full(self, xr: np.ndarray) -> np.ndarray:
        xx = self.x0.copy()
        xx[self.free_cols] = xr
        return xx

    def resid(self, xr: np.ndarray) -> np.ndarray:
        return self.prob.resid(self.full(xr))

    def jac(self, xr: np.ndarray) -> csr_matrix:
        return self.prob.jac(self.full(xr), self.free_cols)

    def plan(self, blocks: tuple[int, int, int]) -> NormalPlan:
        """The normal equations' scatter plan over the free columns (the order of
        the columns of Problem.parts' blocks: camera, then frame or static pose)."""
        prob, L = self.prob, self.prob.L
        remap = -np.ones(L.n + 1, int)  # index L.n: "not a parameter" stays -1
        remap[self.free_cols] = np.arange(self.free_cols.size)

        def red(cols):
            return remap[np.where(cols >= 0, cols, L.n)]

        cam_cols = red(_camera_cols(L, np.arange(L.C)))
        frames = red(L.frame0 + N_FRAME * np.arange(L.F)[:, None] + np.arange(N_FRAME))
        obs = [ObservationBlock(prob.obs.cam, cam_cols, prob.obs.frame, frames)]
        if prob.static is not None:
            K = len(prob.static.cam)
            pose = red(L.static0 + np.arange(6))[None]
            obs.append(ObservationBlock(prob.static.cam, cam_cols, np.zeros(K, int), pose))
        return NormalPlan.build(obs, self.free_cols.size, blocks)


def _solve_lm(prob: _Problem, x0: np.ndarray, fit: _RobustFit) -> _Solution:
    """cameras/calibration/lm.py over the free columns, Schur steps on the frame poses."""
    L, dist_cols = prob.L, prob.dist_cols
    free_cols = np.setdiff1d(np.arange(L.n), dist_cols)
    x0 = x0.copy()
    x0[dist_cols] = 0.0
    red = _Reduced(prob, x0, free_cols)
    xf = x0[free_cols]
    nd = int(np.sum(np.asarray(dist_cols, int) < L.frame0))  # fixed columns before the frames
    fblocks = (L.frame0 - nd, L.static0 - nd, N_FRAME)  # per-frame poses: 5 x 5 blocks
    plan = red.plan(fblocks)

    def normal(xr, w, gw):
        return plan(prob.parts(red.full(xr)), w, gw)

    nfev = 0
    if fit.loss != "linear" and np.median(np.abs(red.resid(xf))) > fit.f_scale_px:
        # from a far start (the first bundle: chained essential matrices, most
        # residuals beyond the loss scale) the robust loss is nearly L1, where
        # reweighted Gauss-Newton crawls: least squares first brings them down
        pre = levenberg_marquardt(
            red.resid,
            red.jac,
            xf,
            loss="linear",
            max_nfev=max(1, fit.max_nfev // 4),
            ftol=1e-4,
            blocks=fblocks,
            normal=normal,
        )
        xf, nfev = pre.x, pre.nfev
    res = levenberg_marquardt(
        red.resid,
        red.jac,
        xf,
        loss=fit.loss,
        f_scale=fit.f_scale_px,
        max_nfev=max(1, fit.max_nfev - nfev),
        ftol=fit.ftol,
        xtol=1e-12,
        gtol=1e-10,
        blocks=fblocks,
        normal=normal,
    )
    x = red.full(res.x)
    if dist_cols:
        x[dist_cols] = 0.0
    # the analytic Jacobian at the solution, held columns zero
    Jf = prob.jac(x, free_cols).tocoo()
    jac_plain = csr_matrix((Jf.data, (Jf.row, free_cols[Jf.col])), shape=(Jf.shape[0], L.n))
    return _Solution(x, res.cost, res.nfev + nfev, res.message, jac_plain)


def _result(prob: _Problem, cameras: list[Camera], sol: _Solution) -> BundleResult:
    """The BundleResult of a solution: refined cameras, wand poses, residuals."""
    x, L, static = sol.x, prob.L, prob.static
    rv, tt, intr, cen, d = prob.unpack(x)
    cams = [
        Camera.from_params(cam.name, cam.width, cam.height, np.concatenate([rv[c], tt[c], intr[c]]))
        for c, cam in enumerate(cameras)
    ]
    fun = prob.resid(x)
    out = BundleResult(
        cams,
        cen,
        d,
        fun[: 2 * len(prob.obs)].reshape(-1, 2),
        float(sol.cost),
        int(sol.nfev),
        sol.message,
        x=x.copy(),
        layout=L,
        jac=sol.jac_plain,
        held_cols=tuple(prob.dist_cols),
        fun=fun,
    )
    if static is not None:
        out.static_R = rodrigues(x[L.static0 : L.static0 + 3])[0]
        out.static_t = x[L.static0 + 3 : L.static0 + 6].copy()
        out.static_residuals = prob.static_resid(x, rv, tt, intr)
    return out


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
    ftol: float = 1e-12,
) -> BundleResult:
    """Refine cameras and wand poses (and the static object's pose); see the module docstring.

    solver: "lm" (cameras/calibration/lm.py: analytic Jacobian, sparse direct steps) or "trf"
    (scipy.optimize.least_squares with finite differences and LSMR, the reference;
    both minimise the same robust cost, see tests/test_bundle_solver.py).  ftol: the
    relative cost change that stops it."""
    if solver not in ("lm", "trf"):
        raise ValueError(f"bundle_adjust: unknown solver {solver!r} (lm, trf)")
    L = _Layout(len(cameras), len(centres), fixed, static is not None)
    dist_cols = _held_columns(L, fix_distortion, fix_k2)
    prob = _Problem.build(cameras, obs, directions, length_mm, L, static, dist_cols)
    p0 = np.array([c.to_params() for c in cameras])
    x0 = _start_vector(L, p0, centres, static)
    fit = _RobustFit(loss, f_scale_px, max_nfev, ftol)
    sol = _solve_trf(prob, x0, fit) if solver == "trf" else _solve_lm(prob, x0, fit)
    return _result(prob, cameras, sol)
