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

from prs_mocap.common.errors import MocapError
from prs_mocap.common.geometry import umeyama

from prs_mocap.cameras.model import Camera
from prs_mocap.reconstruction.correspondence import MatchConfig, match_views
from prs_mocap.reconstruction.triangulation import refine_points

__all__ = [
    "identify_markers",
    "identify_by_permutations",
    "triangulate_lframe",
    "LFrameFit",
    "fit_lframe",
    "LFrameError",
]


class LFrameError(MocapError, ValueError):
    """The L-frame capture cannot be used (message names the problem)."""


def _pd(X: np.ndarray) -> np.ndarray:
    return np.linalg.norm(X[:, None] - X[None], axis=-1)


def _mismatch(dp: np.ndarray, idx: np.ndarray, iu, dkn: np.ndarray) -> np.ndarray:
    """Relative RMS distance mismatch (M,) of assignments idx (M, n): pairwise point
    distances over their mean against the known ones over theirs."""
    d = dp[idx[:, iu[0]], idx[:, iu[1]]]
    return np.sqrt(np.mean((d / d.mean(1, keepdims=True) - dkn) ** 2, axis=1))


_CHUNK = 2_000_000  # (partial assignments x points) per vectorised block: bounded memory


def _extend(A, Sdk, Sdd, Skk, dp, assigned, j, ratio, bound, kn, lsq_max):
    """Extend partial assignments A (M, k) of known markers ``assigned`` by every point
    that can be known marker j (the bounds of _candidates); returns the extended
    rows and their pair sums."""
    M, P = len(A), len(dp)
    ref = dp[A[:, 0], A[:, 1]][:, None]  # anchor distance of each partial assignment
    ok = np.ones((M, P), bool)
    sdk, sdd, skk = np.repeat(Sdk[:, None], P, 1), np.repeat(Sdd[:, None], P, 1), Skk.copy()
    for k, kk in enumerate(assigned):
        d = dp[A[:, k]]  # (M, P): each candidate's distance to marker kk's point
        ok &= np.abs(d / ref - ratio[kk, j]) <= bound[kk, j]
        ok[np.arange(M), A[:, k]] = False  # one point per marker
        sdk += d * kn[kk, j]
        sdd += d**2
        skk += kn[kk, j] ** 2
    with np.errstate(invalid="ignore", divide="ignore"):
        ok &= skk[:, None] - sdk**2 / sdd <= lsq_max
    r, c = np.nonzero(ok)
    return np.concatenate([A[r], c[:, None]], 1), sdk[r, c], sdd[r, c], skk[r]


def _candidates(dp: np.ndarray, dk: np.ndarray, tol: float) -> tuple[np.ndarray, np.ndarray]:
    """Every assignment (M, n) of points to known markers whose mismatch can be <= tol.

    Built marker by marker from anchor pairs (P^2 ordered pairs of points for the
    known pair (a, b) of the longest distance), each step one P-wide vectorised
    extension, pruned by two bounds that no assignment of mismatch <= tol can
    break:

    - ratios: mismatch e <= tol puts every normalised distance within
      delta = tol sqrt(m) (m = n(n-1)/2 pairs) of the known one, so every ratio
      d_kj / d_ab lies within delta (ky + kx) / (ky (ky - delta)) of the known
      ratio (ky >= 1: the anchor's normalised length, kx the other's);
    - least squares: over the pairs assigned so far, sum (s d - k)^2 minimised
      over the scale s (Skk - Sdk^2 / Sdd) is at most m e^2, since the full
      mismatch is that sum at s = 1 / mean(d) plus the pairs still to come.

    Cost O(n P^3) at most per step, and far fewer survive each step than the
    P! / (P - n)! permutations.  Returns (assignments, column order: the known
    marker of each column)."""
    n, P = len(dk), len(dp)
    iu = np.triu_indices(n, 1)
    m = len(iu[0])
    mean_k = dk[iu].mean()
    kn = dk / mean_k
    delta = tol * np.sqrt(m)
    a, b = np.unravel_index(np.argmax(np.where(np.eye(n, dtype=bool), -1, dk)), dk.shape)
    ky = kn[a, b]
    ratio = dk / dk[a, b]
    bound = (
        np.full_like(dk, np.inf) if ky <= delta else delta * (ky + kn) / (ky * (ky - delta)) + 1e-12
    )
    lsq_max = m * tol**2 * (1 + 1e-9)
    order = [int(a), int(b)] + [j for j in range(n) if j not in (a, b)]
    p, q = np.nonzero(~np.eye(P, dtype=bool) & (dp > 0))
    A = np.stack([p, q], 1)
    d0 = dp[p, q]
    Sdk, Sdd, Skk = d0 * ky, d0**2, np.full(len(A), ky**2)  # sums over the assigned pairs
    for col, j in enumerate(order[2:], start=2):
        parts = [
            _extend(
                A[i : i + chunk],
                Sdk[i : i + chunk],
                Sdd[i : i + chunk],
                Skk[i : i + chunk],
                dp,
                order[:col],
                j,
                ratio,
                bound,
                kn,
                lsq_max,
            )
            for chunk in [max(1, _CHUNK // P)]
            for i in range(0, len(A), chunk)
        ]
        if not parts:
            break
        A, Sdk, Sdd, Skk = (np.concatenate(x) for x in zip(*parts))
    return (A if A.shape[1] == n else np.zeros((0, n), int)), np.array(order)


def identify_markers(
    points: np.ndarray, known: np.ndarray, tol: float = 0.02
) -> tuple[np.ndarray, float]:
    """Indices idx (len(known),) with points[idx[j]] = known marker j, by the
    scale-free distance pattern; returns (idx, relative RMS distance mismatch).
    Raises LFrameError when no assignment fits to ``tol`` (relative) or two do.

    Stray points (glints, other reflective objects) are allowed: the search
    (_candidates) is polynomial in their number and finds every assignment that
    can fit to ``tol``, so the result is that of trying every permutation."""
    points, known = np.asarray(points, float).reshape(-1, 3), np.asarray(known, float)
    P, n = len(points), len(known)
    if P < n:
        raise LFrameError(f"L-frame: {P} markers reconstructed, {n} expected")
    dk, dp = _pd(known), _pd(points)
    iu = np.triu_indices(n, 1)
    dkn = dk[iu] / dk[iu].mean()
    cols, order = _candidates(dp, dk, tol)
    cand = np.empty_like(cols)
    cand[:, order] = cols  # back to the known markers' order
    if not len(cand):
        raise LFrameError(
            f"L-frame: no subset of the {P} reconstructed markers matches the L-frame's distance "
            f"pattern (every relative mismatch > {tol:g})"
        )
    e = _mismatch(dp, cand, iu, dkn)
    k = np.argsort(e, kind="stable")
    best = float(e[k[0]])
    second = float(e[k[1]]) if len(k) > 1 else np.inf
    if best > tol:
        raise LFrameError(
            f"L-frame: no subset of the {P} reconstructed markers matches the L-frame's distance "
            f"pattern (best relative mismatch {best:.3g} > {tol:g})"
        )
    if second < 2 * best + 1e-3 and second < tol:
        raise LFrameError(
            "L-frame: marker identification is ambiguous (two assignments fit the distance pattern)"
        )
    return cand[k[0]], best


def identify_by_permutations(points: np.ndarray, known: np.ndarray, tol: float = 0.02):
    """The reference of identify_markers: every permutation of len(known) of the points
    scored (factorial in their number: a few strays only).  Returns the indices (tuple)
    of the points that are known's markers, "no match" or "ambiguous", by the same
    mismatch and the same rules as identify_markers."""
    n = len(known)
    dk = _pd(known)
    iu = np.triu_indices(n, 1)
    dkn = dk[iu] / dk[iu].mean()
    dp = _pd(points)
    best, second, arg = np.inf, np.inf, None
    for perm in permutations(range(len(points)), n):
        d = dp[np.ix_(perm, perm)][iu]
        e = float(np.sqrt(np.mean((d / d.mean() - dkn) ** 2)))
        if e < best:
            best, second, arg = e, best, perm
        elif e < second:
            second = e
    if best > tol:
        return "no match"
    if second < 2 * best + 1e-3 and second < tol:
        return "ambiguous"
    return tuple(arg)


def triangulate_lframe(cameras: list[Camera], pts: list[np.ndarray], sigma_px: float = 0.02):
    """Triangulate unlabelled L-frame blobs (per camera (n_c, 2) distorted px) -> (P, 3) mm,
    n_views (P,)."""
    ideal = [
        c.undistort_points(np.asarray(p, float).reshape(-1, 2)) if len(p) else np.zeros((0, 2))
        for c, p in zip(cameras, pts)
    ]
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
    scale: float  # similarity scale calibration frame -> world (1 when the wand length is right)
    R: np.ndarray  # rigid rotation calibration frame -> world
    t: np.ndarray  # rigid translation (mm)
    rms_mm: float  # L-frame marker residual after the rigid fit
    measured: np.ndarray  # (n, 3) triangulated markers (calibration frame), in the known order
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
        raise LFrameError(
            f"wand length or L-frame inconsistent: scale off by {100 * (1 / s - 1):+.2f} % "
            f"(L-frame reconstructed {1 / s:.4f} x its known size; tolerance {100 * scale_tol:g} %)"
        )
    _, R, t = umeyama(X, known_world, with_scale=False)
    res = known_world - (X @ R.T + t)
    return LFrameFit(s, R, t, float(np.sqrt((res**2).sum(1).mean())), X, mism)
