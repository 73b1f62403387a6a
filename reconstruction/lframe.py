"""L-frame: triangulate its markers, identify them by their distance pattern, and
fit the transform from the calibration frame to the world frame (Umeyama).

Units: mm.  The identification is scale invariant (pairwise distances divided
by their mean), so that a wrong wand length still identifies the markers and
is reported as a scale error rather than as a failed identification.
"""
from __future__ import annotations

from dataclasses import dataclass
from itertools import permutations

import numpy as np

from common.errors import MocapError

from .camera import Camera
from .correspondence import MatchConfig, match_views
from .triangulation import refine_points

__all__ = ["umeyama", "identify_markers", "triangulate_lframe", "LFrameFit", "fit_lframe", "LFrameError"]


class LFrameError(MocapError, ValueError):
    """The L-frame capture cannot be used (message names the problem)."""


def umeyama(src: np.ndarray, dst: np.ndarray, with_scale: bool = True):
    """s, R, t minimising sum |dst - (s R src + t)|^2 (Umeyama 1991)."""
    src, dst = np.asarray(src, float), np.asarray(dst, float)
    ms, md = src.mean(0), dst.mean(0)
    a, b = src - ms, dst - md
    U, D, Vt = np.linalg.svd(b.T @ a / len(src))
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2, 2] = -1
    R = U @ S @ Vt
    s = float(np.trace(np.diag(D) @ S) / (a ** 2).sum(1).mean()) if with_scale else 1.0
    return s, R, md - s * R @ ms


def _pd(X: np.ndarray) -> np.ndarray:
    return np.linalg.norm(X[:, None] - X[None], axis=-1)


def identify_markers(points: np.ndarray, known: np.ndarray, tol: float = 0.02) -> tuple[np.ndarray, float]:
    """Indices idx (len(known),) with points[idx[j]] = known marker j, by the
    scale-free distance pattern; returns (idx, relative RMS distance mismatch).
    Raises LFrameError when no assignment fits to ``tol`` (relative) or two do."""
    P, n = len(points), len(known)
    if P < n:
        raise LFrameError(f"L-frame: {P} markers reconstructed, {n} expected")
    dk = _pd(known)
    iu = np.triu_indices(n, 1)
    dkn = dk[iu] / dk[iu].mean()
    dp = _pd(points)
    best, second, arg = np.inf, np.inf, None
    for perm in permutations(range(P), n):
        d = dp[np.ix_(perm, perm)][iu]
        e = float(np.sqrt(np.mean((d / d.mean() - dkn) ** 2)))
        if e < best:
            best, second, arg = e, best, perm
        elif e < second:
            second = e
    if best > tol:
        raise LFrameError(f"L-frame: no subset of the {P} reconstructed markers matches the L-frame's distance "
                          f"pattern (best relative mismatch {best:.3g} > {tol:g})")
    if second < 2 * best + 1e-3 and second < tol:
        raise LFrameError("L-frame: marker identification is ambiguous (two assignments fit the distance pattern)")
    return np.array(arg), best


def triangulate_lframe(cameras: list[Camera], pts: list[np.ndarray], sigma_px: float = 0.02):
    """Triangulate unlabelled L-frame blobs (per camera (n_c, 2) distorted px) -> (P, 3) mm, n_views (P,)."""
    ideal = [c.undistort_points(np.asarray(p, float).reshape(-1, 2)) if len(p) else np.zeros((0, 2))
             for c, p in zip(cameras, pts)]
    tracks, _ = match_views(cameras, ideal, MatchConfig(), sigma_px=sigma_px)
    C, P = len(cameras), len(tracks)
    uv = np.full((C, P, 2), np.nan)
    for c in range(C):
        s = tracks[:, c] >= 0
        uv[c, s] = ideal[c][tracks[s, c]]
    if P == 0:
        return np.zeros((0, 3)), np.zeros(0, int)
    tr = refine_points(cameras, uv, iterations=8)
    return tr.X, tr.n_views


@dataclass
class LFrameFit:
    scale: float               # similarity scale calibration frame -> world (1 when the wand length is right)
    R: np.ndarray              # rigid rotation calibration frame -> world
    t: np.ndarray              # rigid translation (mm)
    rms_mm: float              # L-frame marker residual after the rigid fit
    measured: np.ndarray       # (n, 3) triangulated markers (calibration frame), in the known order
    mismatch: float


def fit_lframe(points: np.ndarray, known_world: np.ndarray, scale_tol: float = 0.003) -> LFrameFit:
    """Identify the L-frame markers among ``points`` and fit calibration frame -> world.

    The rigid part is applied (the wand fixes the scale); the similarity scale is
    reported and a scale off by more than ``scale_tol`` raises LFrameError.
    """
    idx, mism = identify_markers(points, known_world)
    X = points[idx]
    s, _, _ = umeyama(X, known_world, with_scale=True)
    if abs(s - 1) > scale_tol:
        raise LFrameError(f"wand length or L-frame inconsistent: scale off by {100 * (1 / s - 1):+.2f} % "
                          f"(L-frame reconstructed {1 / s:.4f} x its known size; tolerance {100 * scale_tol:g} %)")
    _, R, t = umeyama(X, known_world, with_scale=False)
    res = known_world - (X @ R.T + t)
    return LFrameFit(s, R, t, float(np.sqrt((res ** 2).sum(1).mean())), X, mism)
