"""Unlabelled multi-view correspondence: epipolar gating, candidate
triangulation, support gathering and greedy track selection with ghost rejection.

Input: per camera ideal (undistorted) blob centroids (n_c, 2) px.
Output: tracks (T, C) int array of blob indices (-1 = not seen), best first.

Vectorised: the symmetric epipolar distances of all blob pairs of all camera
pairs are computed at once on padded (C, n_max) arrays, the surviving pairs are
triangulated together (2-view linear least squares), their support in the other
views is gathered in one (C, M, n_max) distance pass, and candidates with the
same support set (the up to C(C-1)/2 pairs of one marker) are refined and
ranked once.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from prs_mocap.cameras.model import Camera, CameraGroup
from prs_mocap.reconstruction.triangulation import _geom, _solve3, _to_cam, refine_points

__all__ = ["MatchConfig", "match_points", "match_views"]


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


_PAIR_CACHE: dict = {}


def _pairs(cl: list[Camera]):
    """(pi, pj, F (npairs,3,3)) for all camera pairs i < j, cached by camera parameters."""
    key = b"".join(c.K.tobytes() + c.R.tobytes() + c.t.tobytes() for c in cl)
    v = _PAIR_CACHE.get(key)
    if v is None:
        group = CameraGroup(cl)
        C = len(cl)
        pi, pj = np.triu_indices(C, 1)
        F = (
            np.stack([group.F(int(i), int(j)) for i, j in zip(pi, pj)])
            if pi.size
            else np.zeros((0, 3, 3))
        )
        if len(_PAIR_CACHE) > 64:
            _PAIR_CACHE.clear()
        v = _PAIR_CACHE[key] = (pi, pj, F)
    return v


def _epipolar_candidates(cl: list[Camera], pts: list[np.ndarray], gate: float):
    """All blob pairs (ca, ia, cb, ib), ca < cb, with symmetric epipolar
    distance < gate (px), ordered by camera pair, then ia, then ib."""
    C = len(pts)
    n = np.array([len(p) for p in pts])
    nmax = int(n.max()) if C else 0
    z = np.zeros(0, int)
    if nmax == 0 or C < 2:
        return z, z, z, z
    hom = np.zeros((C, nmax, 3))
    valid = np.zeros((C, nmax), bool)
    for c, p in enumerate(pts):
        hom[c, : len(p), :2] = p
        valid[c, : len(p)] = True
    hom[..., 2] = 1.0
    pi, pj, F = _pairs(cl)
    hi, hj = hom[pi], hom[pj]  # (P,n,3)
    lj = np.matmul(hi, F.transpose(0, 2, 1))  # lines in j of the blobs of i (P,n,3)
    li = np.matmul(hj, F)  # lines in i of the blobs of j (P,n,3)
    num = np.abs(np.matmul(lj, hj.transpose(0, 2, 1)))  # (P,n_i,n_j) |x_j^T F x_i|
    with np.errstate(invalid="ignore", divide="ignore"):
        nj = np.sqrt(lj[..., 0] ** 2 + lj[..., 1] ** 2)  # (P,n_i)
        ni = np.sqrt(li[..., 0] ** 2 + li[..., 1] ** 2)  # (P,n_j)
        d = num / np.minimum(nj[:, :, None], ni[:, None, :])  # max of the two distances
    keep = (d < gate) & valid[pi][:, :, None] & valid[pj][:, None, :]
    p, a, b = np.nonzero(keep)
    return pi[p], a, pj[p], b


def _dlt2(g, pad, ca, ia, cb, ib):
    """2-view linear triangulation (inhomogeneous least squares in normalised
    coordinates) of M pairs: blob ia of camera ca with blob ib of camera cb
    (ideal px in pad (C, nmax, 2)). The two DLT rows of every blob are formed
    once per blob, not once per pair (the same operations per element)."""
    Kinv, P = g.Kinv, g.P
    u = (
        Kinv[:, 0, 0, None] * pad[..., 0] + Kinv[:, 0, 1, None] * pad[..., 1] + Kinv[:, 0, 2, None]
    )  # (C,nmax)
    v = Kinv[:, 1, 1, None] * pad[..., 1] + Kinv[:, 1, 2, None]
    ru = u[..., None] * P[:, None, 2] - P[:, None, 0]  # (C,nmax,4)
    rv = v[..., None] * P[:, None, 2] - P[:, None, 1]
    A = np.stack([ru[ca, ia], rv[ca, ia], ru[cb, ib], rv[cb, ib]], axis=1)  # (M,4,4)
    B = A[:, :, :3]
    At = B.transpose(0, 2, 1)
    X, det = _solve3(np.matmul(At, B), -np.matmul(At, A[:, :, 3:])[:, :, 0])
    X[~(np.abs(det) > 0)] = np.nan
    return X


def _triangulate_pairs(g, pad, ca, ia, cb, ib, cfg: MatchConfig):
    """2-view points of all candidate pairs: (X (M,3) mm, camera-frame points
    (C,M,3), indices of the usable ones: finite, in front of both cameras and
    inside the optional volume)."""
    X = _dlt2(g, pad, ca, ia, cb, ib)
    ok = np.all(np.isfinite(X), axis=1)
    Xc = _to_cam(g, np.where(ok[:, None], X, 0.0))  # (C,M,3)
    ar = np.arange(ca.size)
    ok &= (Xc[ca, ar, 2] > 0) & (Xc[cb, ar, 2] > 0)
    if cfg.volume_min is not None:
        ok &= np.all(X >= np.asarray(cfg.volume_min), axis=1)
    if cfg.volume_max is not None:
        ok &= np.all(X <= np.asarray(cfg.volume_max), axis=1)
    return X, Xc, np.flatnonzero(ok)


def _support(g, Xg, pad, support_px: float) -> np.ndarray:
    """Nearest blob (index, -1 if none within support_px) to each candidate's
    projection in every camera: (G, C). |p - q|^2 = |p|^2 + |q|^2 - 2 p.q as one
    batched matmul over the (C, nmax, G) pairs."""
    zc = Xg[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        x = Xg[..., 0] / zc
        y = Xg[..., 1] / zc
    proj = np.stack([g.fx * x + g.sk * y + g.cx, g.fy * y + g.cy], axis=-1)  # (C,G,2)
    proj[(zc <= 0) | ~np.isfinite(proj).all(-1)] = 1e9  # behind / degenerate: never near
    q = np.where(np.isfinite(pad), pad, -1e9)  # padding: never near
    qq = (q * q).sum(-1)
    # blob-major (C,nmax,G), so that the minimum over the blobs runs along long
    # rows; * -2 is exact: the same -2 p.q as in candidate-major order
    d2 = np.matmul(q, (proj * -2.0).transpose(0, 2, 1))
    d2 += qq[:, :, None]
    dmin = d2.min(axis=1)  # (C,G)
    nb = d2.shape[1]
    # the first blob at the minimum (np.argmin's choice): largest of nb - j over the blobs j at it
    rank = np.arange(nb, 0, -1, dtype=np.int16 if nb < 32767 else np.int64)[None, :, None]
    k = nb - ((d2 == dmin[:, None, :]) * rank).max(axis=1)
    near = np.sqrt(np.maximum(dmin + (proj * proj).sum(-1), 0.0)) < support_px
    return np.where(near, k, -1).T


def _support_sets(sup: np.ndarray, nmax: int):
    """Distinct rows of sup (G, C): (rows (U, C), index of each row's first candidate (U,))."""
    C = sup.shape[1]
    base = nmax + 1
    if C * np.log2(base) < 62:  # rows as integer keys (one 1-D unique)
        key = (sup + 1) @ (base ** np.arange(C, dtype=np.int64))
        _, first = np.unique(key, return_index=True)
        return sup[first], first
    uniq, first = np.unique(sup, axis=0, return_index=True)
    return uniq, first


class _Scores:
    """Refined 3D point and reprojection RMS (px) of each support set, computed
    on demand: only the sets that can still be selected are refined.

    refine_points treats the points of a batch independently, except that it
    stops early when every point of the batch has converged (step < 1e-7 mm) at
    its first step. A batch whose points all moved less than 2e-7 mm may have
    stopped early where the batch of all sets would not have: the scores then
    come from one refinement of all sets, as before."""

    def __init__(self, cl, uvs, X0):
        self.cl, self.uvs, self.X0 = cl, uvs, X0
        U = uvs.shape[1]
        self.rms = np.full(U, np.inf)
        self.X = np.full((U, 3), np.nan)
        self.done = np.zeros(U, bool)

    def _refine(self, idx):
        tri = refine_points(self.cl, self.uvs[:, idx], X0=self.X0[idx], sigma=1.0, iterations=2)
        self.rms[idx] = np.where(np.isfinite(tri.rms_px), tri.rms_px, np.inf)
        self.X[idx] = tri.X
        self.done[idx] = True
        return tri

    def need(self, idx: np.ndarray) -> None:
        idx = idx[~self.done[idx]]
        if idx.size == 0:
            return
        tri = self._refine(idx)
        moved = np.abs(tri.X - self.X0[idx])
        if not np.nanmax(moved, initial=0.0) >= 2e-7:
            self._refine(np.arange(self.rms.size))


def _select(uniq, first, nv, scores: _Scores, n, ca, ia, cb, ib, cfg: MatchConfig):
    """Greedy track selection: support sets in order of (views desc, rms asc,
    first candidate), each blob used once. A 2-view set is kept only if both
    blobs are free and each has exactly one epipolar partner among the free
    blobs of that camera pair (else it is a potential ghost and dropped).

    The sets of the most-viewed level are scored first; the others only if they
    still have min_views free blobs after that level (used blobs stay used, so a
    set without them would be skipped in any order). Returns (tracks, the set
    each track came from)."""
    C = uniq.shape[1]
    used = [[False] * (int(nc) + 1) for nc in n]  # index -1 -> the always-used sentinel
    for u_ in used:
        u_[-1] = True
    rows = uniq.tolist()
    nvl = nv.tolist()
    by_pair: dict[
        int, list[tuple[int, int]]
    ] = {}  # (ia, ib) of the candidates of each camera pair, built when needed
    tracks: list[list[int]] = []
    starts: list[int] = []
    two_view = cfg.two_view
    min_members = max(cfg.min_views, 2)
    crange = range(C)

    def take(ms):
        for m in ms:
            row = rows[m]
            members = [c for c in crange if row[c] >= 0 and not used[c][row[c]]]
            if len(members) < min_members:
                continue
            if len(members) == 2:
                if not two_view or nvl[m] > 2:
                    # originally supported by more views, now explained by other tracks: ghost
                    continue
                c1, c2 = members
                b1, b2 = row[c1], row[c2]
                # free epipolar partners of each blob in this camera pair
                if not by_pair:
                    for c1_, i1, c2_, i2 in zip(ca.tolist(), ia.tolist(), cb.tolist(), ib.tolist()):
                        by_pair.setdefault(c1_ * C + c2_, []).append((i1, i2))
                u1, u2 = used[c1], used[c2]
                f1 = f2 = 0
                for i1, i2 in by_pair.get(c1 * C + c2, ()):
                    if not u1[i1] and not u2[i2]:
                        f1 += i1 == b1
                        f2 += i2 == b2
                if f1 != 1 or f2 != 1:
                    continue
            out = [-1] * C
            for c in members:
                out[c] = row[c]
                used[c][row[c]] = True
            tracks.append(out)
            starts.append(m)

    def ranked(ms):
        return ms[np.lexsort((first[ms], scores.rms[ms], -nv[ms]))]

    top = np.flatnonzero(nv == nv.max())
    scores.need(top)
    take(ranked(top).tolist())
    rest = np.flatnonzero(nv < nv.max())
    if rest.size:
        # free blobs per remaining set
        usedarr = np.ones((C, max(len(u_) for u_ in used)), bool)
        for c, u_ in enumerate(used):
            usedarr[c, : len(u_) - 1] = u_[:-1]
        sub = uniq[rest]
        free = ((sub >= 0) & ~usedarr[np.arange(C), sub]).sum(1)
        rest = rest[free >= min_members]
        if rest.size:
            scores.need(rest)
            take(ranked(rest).tolist())
    return tracks, starts


def _refine_tracks(cl, pts, T, Xs, max_rms_px: float):
    """Final refinement with the rms gate: drop the worst view of a track while
    its rms exceeds max_rms_px (tracks left with < 2 views are dropped).
    Returns (tracks, their refined points (T, 3) mm)."""
    C = len(cl)
    X = np.zeros((0, 3))
    for _ in range(C):
        uvt = _gather(pts, T)
        tri = refine_points(cl, uvt, X0=Xs, sigma=1.0, iterations=4)
        X = tri.X
        bad = ~(tri.rms_px <= max_rms_px)
        if not np.any(bad):
            break
        for ti in np.flatnonzero(bad):
            if (T[ti] >= 0).sum() > 2:
                r = np.linalg.norm(tri.residuals[:, ti], axis=1)
                r = np.where(np.isfinite(r), r, -1)
                T[ti, int(np.argmax(r))] = -1
            else:
                T[ti] = -1
        keep = (T >= 0).sum(1) >= 2
        T, Xs = T[keep], tri.X[keep]
        X = Xs
        if len(T) == 0:
            break
    return T, X


def match_views(
    cams: list[Camera],
    pts: list[np.ndarray],
    cfg: MatchConfig | None = None,
    sigma_px: float = 0.05,
) -> tuple[np.ndarray, list[str]]:
    """Find multi-view tracks among unlabelled ideal-pixel blobs: match_points
    without the points. Returns (tracks (T, C) int, warnings)."""
    tracks, _X, warnings = match_points(cams, pts, cfg, sigma_px)
    return tracks, warnings


def match_points(
    cams: list[Camera],
    pts: list[np.ndarray],
    cfg: MatchConfig | None = None,
    sigma_px: float = 0.05,
) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """Find multi-view tracks among unlabelled ideal-pixel blobs.

    Returns (tracks (T, C) int, their points (T, 3) world mm, warnings). The
    points are the final refinement's (Gauss-Newton on the track's views, equal
    weights): a start that a weighted refinement of the same views converges
    from at once. Steps: epipolar candidate pairs
    (_epipolar_candidates), their 2-view points (_triangulate_pairs), the nearest
    blob within support_px in every other view (_support), one entry per
    distinct support set (_support_sets), greedy selection by (views desc, rms
    asc) with the ghost test (_select), final refinement with the rms gate
    (_refine_tracks).
    """
    cfg = cfg or MatchConfig()
    cl = cams.cameras if isinstance(cams, CameraGroup) else list(cams)
    C = len(cl)
    if len({c.name for c in cl}) != C:
        CameraGroup(cl)  # raises: duplicate camera names
    warnings: list[str] = []
    pts = [np.asarray(p, float).reshape(-1, 2) for p in pts]
    for c, p in zip(cl, pts):
        if len(p) == 0:
            warnings.append(f"camera {c.name!r}: no blobs")
    none, nopts = np.zeros((0, C), int), np.zeros((0, 3))
    ca, ia, cb, ib = _epipolar_candidates(cl, pts, cfg.epipolar_px)
    if ca.size == 0:
        return none, nopts, warnings
    n = np.array([len(p) for p in pts])
    nmax = int(n.max())
    pad = np.full((C, nmax, 2), np.nan)
    for c, p in enumerate(pts):
        pad[c, : len(p)] = p
    g = _geom(cl)
    X, Xc, good = _triangulate_pairs(g, pad, ca, ia, cb, ib, cfg)
    if good.size == 0:
        return none, nopts, warnings
    sup = _support(g, Xc[:, good], pad, cfg.support_px)
    gr = np.arange(good.size)
    sup[gr, ca[good]] = ia[good]
    sup[gr, cb[good]] = ib[good]
    # candidates with the same support set (one marker seen by many pairs) are one
    uniq, first = _support_sets(sup, nmax)
    nv = (uniq >= 0).sum(1)
    uvs = np.full((C, len(uniq), 2), np.nan)
    cc, mm = np.nonzero(uniq.T >= 0)
    uvs[cc, mm] = pad[cc, uniq[mm, cc]]
    # each set is scored from its first candidate's 2-view point
    scores = _Scores(cl, uvs, X[good[first]])
    tracks, starts = _select(uniq, first, nv, scores, n, ca, ia, cb, ib, cfg)
    if not tracks:
        return none, nopts, warnings
    T, X = _refine_tracks(cl, pts, np.array(tracks), scores.X[starts], cfg.max_rms_px)
    return T, X, warnings


def _gather(pts: list[np.ndarray], T: np.ndarray) -> np.ndarray:
    """(T, C) blob indices -> (C, T, 2) ideal px with NaN."""
    nT, C = T.shape
    uv = np.full((C, nT, 2), np.nan)
    for c in range(C):
        s = T[:, c] >= 0
        if np.any(s):
            uv[c, s] = pts[c][T[s, c]]
    return uv
