"""Levenberg-Marquardt for sparse robust least squares (the bundle adjustment's solver).

Minimises  cost(x) = 1/2 sum_i s^2 rho((f_i(x) / s)^2)  with rho the loss
("linear": rho(z) = z; "soft_l1": rho(z) = 2 (sqrt(1 + z) - 1), scipy's
definitions, so the cost is scipy.optimize.least_squares' cost) over x, given the
residuals f(x) (m,) and their analytic Jacobian J(x) (sparse, m x n).

Each iteration solves the iteratively reweighted Gauss-Newton system
(J^T W J + lambda diag(J^T W J)) dx = -J^T g (g = rho'(z) f, W = diag(rho'(z))),
solved by the Schur complement when the caller names a block-diagonal range of
columns (a bundle's 5 x 5 per-frame poses: a batched 5 x 5 inverse and a dense
system of the ~100 camera columns), else by one sparse LU (scipy's splu).  With
the Schur complement the caller may assemble the system's parts itself (``normal``:
a bundle's from its per-observation blocks, cameras/calibration/normal.py).
A step is taken when it lowers the robust cost (lambda / 3), else lambda * 4
and retry.
Its fixed points are the stationary points of the robust cost (J^T g = 0),
the same as least_squares' ones; it needs far fewer operations on a bundle than
least_squares' finite-difference Jacobian with an iterative (LSMR) trust-region
solver.

Stopping (as least_squares): the cost drops by less than ftol * cost, the
step is below xtol * (xtol + |x|), or the largest gradient component is
below gtol; or max_nfev residual evaluations.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
from scipy.sparse import diags
from scipy.sparse.linalg import splu

__all__ = ["LMResult", "levenberg_marquardt"]


@dataclass
class LMResult:
    x: np.ndarray
    fun: np.ndarray  # residuals at x
    cost: float  # robust cost at x
    nfev: int  # residual evaluations
    njev: int  # Jacobian evaluations
    message: str


def _loss(loss: str, f: np.ndarray, s: float) -> tuple[float, np.ndarray, np.ndarray]:
    """(cost, g, w) of residuals f with loss scale s: the cost's gradient is J^T g
    (g = rho'(z) f) and the iteratively reweighted Gauss-Newton Hessian J^T diag(w) J,
    w = rho'(z) (soft_l1: (1 + z)^-1/2)."""
    if loss == "linear":
        return 0.5 * float(f @ f), f, np.ones_like(f)
    if loss == "soft_l1":
        z = (f / s) ** 2
        root = np.sqrt(1.0 + z)
        return float(s * s * (root - 1.0).sum()), f / root, 1.0 / root
    raise ValueError(f"levenberg_marquardt: loss {loss!r} is not supported (linear, soft_l1)")


def _partition(H, blocks: tuple[int, int, int]):
    """(H_dd dense, H_df dense, H_ff (B, k, k) blocks, diag index) of the normal matrix."""
    a, b, k = blocks
    n = H.shape[0]
    di = np.concatenate([np.arange(a), np.arange(b, n)])
    Hd = H[di]
    Hdd = Hd[:, di].toarray()
    Hdf = Hd[:, a:b].toarray()
    Hf = H[a:b, a:b].tocoo()
    on = Hf.row // k == Hf.col // k
    Hff = np.zeros(((b - a) // k, k, k))
    Hff[Hf.row[on] // k, Hf.row[on] % k, Hf.col[on] % k] = Hf.data[on]
    return Hdd, Hdf, Hff, di


def _system(jac, normal, x, w, gw, blocks):
    """The Gauss-Newton system at x: (H or its Schur parts, gradient, H's diagonal)."""
    if normal is not None:
        parts, g = normal(x, w, gw)
        Hdd, _, Hff, di = parts
        a, b, k = blocks
        d = np.empty(g.size)
        d[di] = np.diagonal(Hdd)
        d[a:b] = np.diagonal(Hff, axis1=1, axis2=2).ravel()
        return parts, g, d
    J = jac(x).tocsr()
    H = (J.T @ (diags(w) @ J)).tocsr()
    d = H.diagonal().copy()
    return (H if blocks is None else _partition(H, blocks)), J.T @ gw, d


def _schur_solve(
    parts, g: np.ndarray, damp: np.ndarray, blocks: tuple[int, int, int]
) -> np.ndarray:
    """Solve (H + diag(damp)) x = g by eliminating the block-diagonal columns."""
    Hdd, Hdf, Hff, di = parts
    a, b, k = blocks
    B = Hff.shape[0]
    Aff = Hff + damp[a:b].reshape(B, k)[:, :, None] * np.eye(k)
    inv = np.linalg.inv(Aff)  # (B, k, k)
    M = (Hdf.reshape(-1, B, k).transpose(1, 0, 2) @ inv).transpose(1, 0, 2)  # H_df A_ff^-1
    M = M.reshape(len(di), -1)
    S = Hdd + np.diag(damp[di]) - M @ Hdf.T
    gd, gf = g[di], g[a:b]
    xd = np.linalg.solve(S, gd - M @ gf)
    xf = (inv @ (gf - Hdf.T @ xd).reshape(B, k, 1)).ravel()
    x = np.empty_like(g)
    x[di], x[a:b] = xd, xf
    return x


def levenberg_marquardt(
    fun: Callable[[np.ndarray], np.ndarray],
    jac: Callable[[np.ndarray], object],
    x0: np.ndarray,
    loss: str = "linear",
    f_scale: float = 1.0,
    max_nfev: int = 100,
    ftol: float = 1e-12,
    xtol: float = 1e-12,
    gtol: float = 1e-10,
    lam0: float = 1e-4,
    blocks: tuple[int, int, int] | None = None,
    normal: Callable | None = None,
) -> LMResult:
    """See the module docstring.  fun(x) -> (m,) residuals; jac(x) -> (m, n) scipy sparse.

    blocks: (a, b, k) when the normal matrix restricted to columns a..b-1 is block
    diagonal with k x k blocks (a bundle's per-frame poses): the steps are then
    solved by the Schur complement onto the other (few) columns, dense.
    normal: with blocks, normal(x, w, gw) -> ((H_dd, H_df, H_ff, di), g), the Schur
    parts of J^T diag(w) J and J^T gw assembled by the caller (jac is then not used;
    cameras/calibration/normal.py)."""
    x = np.array(x0, dtype=float)
    f = fun(x)
    nfev, njev = 1, 0
    cost, gw, w = _loss(loss, f, f_scale)
    lam = lam0
    message = "max_nfev reached"
    while nfev < max_nfev:
        parts, g, d = _system(jac, normal, x, w, gw, blocks)
        njev += 1
        if np.max(np.abs(g), initial=0.0) < gtol:
            message = "gtol satisfied"
            break
        d[d <= 0] = 1.0
        stop = False
        while nfev < max_nfev:
            if blocks is None:
                dx = -splu((parts + diags(lam * d)).tocsc(), permc_spec="MMD_AT_PLUS_A").solve(g)
            else:
                dx = -_schur_solve(parts, g, lam * d, blocks)
            x_new = x + dx
            f_new = fun(x_new)
            nfev += 1
            cost_new, gw_new, w_new = _loss(loss, f_new, f_scale)
            if np.isfinite(cost_new) and cost_new <= cost:
                dcost = cost - cost_new
                small_step = np.linalg.norm(dx) < xtol * (xtol + np.linalg.norm(x))
                x, f, gw, w = x_new, f_new, gw_new, w_new
                cost_old, cost = cost, cost_new
                lam = max(lam / 3.0, 1e-12)
                if dcost < ftol * cost_old:
                    message, stop = "ftol satisfied", True
                elif small_step:
                    message, stop = "xtol satisfied", True
                break
            if np.isfinite(cost_new) and cost_new - cost <= ftol * cost:
                message, stop = "ftol satisfied", True  # at the minimum to rounding
                break
            lam *= 4.0
            if lam > 1e16:
                message, stop = "no step lowers the cost", True
                break
        if stop:
            break
    return LMResult(x, f, cost, nfev, njev, message)
