"""Unlabelled multi-view correspondence: epipolar gating, candidate
triangulation, support gathering and greedy track selection with ghost rejection.

Input: per camera ideal (undistorted) blob centroids (n_c, 2) px.
Output: tracks (T, C) int array of blob indices (-1 = not seen), best first.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .camera import Camera, CameraGroup
from .triangulation import project_ideal, refine_points, triangulate_dlt

__all__ = ["MatchConfig", "match_views"]


@dataclass
class MatchConfig:
    """epipolar_px: pair gate (symmetric epipolar distance, px);
    support_px: radius to gather supporting blobs in other views (px);
    max_rms_px: final reprojection RMS gate (px); min_views: >= 2;
    two_view: accept 2-view points when unambiguous (ghost test);
    volume_min/max: optional world box (mm) candidates must lie in."""

    epipolar_px: float = 1.5
    support_px: float = 2.0
    max_rms_px: float = 0.8
    min_views: int = 2
    two_view: bool = True
    volume_min: tuple[float, float, float] | None = None
    volume_max: tuple[float, float, float] | None = None


def _epipolar_candidates(group: CameraGroup, pts: list[np.ndarray], gate: float):
    ca, ia, cb, ib = [], [], [], []
    C = len(pts)
    for i in range(C):
        if len(pts[i]) == 0:
            continue
        hi = np.hstack([pts[i], np.ones((len(pts[i]), 1))])
        for j in range(i + 1, C):
            if len(pts[j]) == 0:
                continue
            hj = np.hstack([pts[j], np.ones((len(pts[j]), 1))])
            F = group.F(i, j)
            lj = hi @ F.T  # lines in j (n_i,3)
            li = hj @ F  # lines in i (n_j,3)
            dj = np.abs(lj @ hj.T) / np.linalg.norm(lj[:, :2], axis=1)[:, None]
            di = np.abs(hi @ li.T) / np.linalg.norm(li[:, :2], axis=1)[None, :]
            a, b = np.nonzero(np.maximum(di, dj) < gate)
            ca.append(np.full(a.size, i))
            ia.append(a)
            cb.append(np.full(a.size, j))
            ib.append(b)
    if not ca:
        z = np.zeros(0, int)
        return z, z, z, z
    return tuple(np.concatenate(v) for v in (ca, ia, cb, ib))


def match_views(cams: list[Camera], pts: list[np.ndarray], cfg: MatchConfig | None = None,
                sigma_px: float = 0.05) -> tuple[np.ndarray, list[str]]:
    """Find multi-view tracks among unlabelled ideal-pixel blobs.

    Returns (tracks (T, C) int, warnings). Greedy: candidates from epipolar pairs
    are triangulated, projected into the other views and collect the nearest blob
    within support_px; candidates are taken in order of (views desc, rms asc),
    each blob used once. A 2-view point is kept only if both blobs are free and
    each has exactly one epipolar partner among the free blobs of that camera
    pair (else it is a potential ghost and dropped).
    """
    cfg = cfg or MatchConfig()
    group = cams if isinstance(cams, CameraGroup) else CameraGroup(cams)
    cl = group.cameras
    C = len(cl)
    warnings: list[str] = []
    pts = [np.asarray(p, float).reshape(-1, 2) for p in pts]
    for c, p in zip(cl, pts):
        if len(p) == 0:
            warnings.append(f"camera {c.name!r}: no blobs")
    ca, ia, cb, ib = _epipolar_candidates(group, pts, cfg.epipolar_px)
    M = ca.size
    if M == 0:
        return np.zeros((0, C), int), warnings
    # 2-view DLT of all candidates
    uv2 = np.full((C, M, 2), np.nan)
    uv2[ca, np.arange(M)] = np.stack([pts[c][i] for c, i in zip(ca, ia)]) if M else 0
    uv2[cb, np.arange(M)] = np.stack([pts[c][i] for c, i in zip(cb, ib)])
    X = triangulate_dlt(cl, uv2)
    proj = project_ideal(cl, X)  # (C,M,2)
    ok = np.all(np.isfinite(X), axis=1)
    ok &= np.isfinite(proj[ca, np.arange(M), 0]) & np.isfinite(proj[cb, np.arange(M), 0])
    if cfg.volume_min is not None:
        ok &= np.all(X >= np.asarray(cfg.volume_min), axis=1)
    if cfg.volume_max is not None:
        ok &= np.all(X <= np.asarray(cfg.volume_max), axis=1)
    # support in every camera
    sup = np.full((M, C), -1, int)
    sup[np.arange(M), ca] = ia
    sup[np.arange(M), cb] = ib
    for c in range(C):
        if len(pts[c]) == 0:
            continue
        d = np.linalg.norm(proj[c][:, None, :] - pts[c][None], axis=2)  # (M,n_c)
        d = np.where(np.isfinite(d), d, np.inf)
        k = np.argmin(d, axis=1)
        near = d[np.arange(M), k] < cfg.support_px
        other = (ca != c) & (cb != c)
        sel = near & other
        sup[sel, c] = k[sel]
    nv = (sup >= 0).sum(1)
    # refine candidates with all support for a score
    uvs = np.full((C, M, 2), np.nan)
    cc, mm = np.nonzero(sup.T >= 0)
    uvs[cc, mm] = np.stack([pts[c][sup[m, c]] for c, m in zip(cc, mm)])
    tri = refine_points(cl, uvs, X0=np.where(np.isfinite(X), X, 0.0), sigma=1.0, iterations=2)
    rms = np.where(np.isfinite(tri.rms_px), tri.rms_px, np.inf)
    order = np.lexsort((rms, -nv))
    order = order[ok[order]]
    used = [np.zeros(len(p), bool) for p in pts]
    # epipolar partner counts, for the 2-view ghost test
    tracks = []
    pair_key = ca * C + cb
    for m in order:
        members = [(c, sup[m, c]) for c in range(C) if sup[m, c] >= 0 and not used[c][sup[m, c]]]
        if len(members) < max(cfg.min_views, 2):
            continue
        if len(members) == 2:
            if not cfg.two_view or nv[m] > 2:
                continue  # originally supported by more views, now explained by other tracks: ghost
            (c1, b1), (c2, b2) = members
            same = pair_key == (min(c1, c2) * C + max(c1, c2))
            p1 = same & (((ca == c1) & (ia == b1)) | ((cb == c1) & (ib == b1)))
            p2 = same & (((ca == c2) & (ia == b2)) | ((cb == c2) & (ib == b2)))
            # free partners only
            def free(mask):
                idx = np.flatnonzero(mask)
                return sum(1 for q in idx if not used[ca[q]][ia[q]] and not used[cb[q]][ib[q]])
            if free(p1) != 1 or free(p2) != 1:
                continue
        row = np.full(C, -1, int)
        for c, b in members:
            row[c] = b
            used[c][b] = True
        tracks.append(row)
    if not tracks:
        return np.zeros((0, C), int), warnings
    T = np.array(tracks)
    # final refinement with rms gate: drop the worst view while rms too high
    for _ in range(C):
        uvt = _gather(pts, T)
        tri = refine_points(cl, uvt, sigma=1.0, iterations=4)
        bad = ~(tri.rms_px <= cfg.max_rms_px)
        if not np.any(bad):
            break
        for ti in np.flatnonzero(bad):
            if (T[ti] >= 0).sum() > 2:
                r = np.linalg.norm(tri.residuals[:, ti], axis=1)
                r = np.where(np.isfinite(r), r, -1)
                T[ti, int(np.argmax(r))] = -1
            else:
                T[ti] = -1
        T = T[(T >= 0).sum(1) >= 2]
        if len(T) == 0:
            break
    return T, warnings


def _gather(pts: list[np.ndarray], T: np.ndarray) -> np.ndarray:
    """(T, C) blob indices -> (C, T, 2) ideal px with NaN."""
    nT, C = T.shape
    uv = np.full((C, nT, 2), np.nan)
    for c in range(C):
        s = T[:, c] >= 0
        if np.any(s):
            uv[c, s] = pts[c][T[s, c]]
    return uv
