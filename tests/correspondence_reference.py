"""Reference for the tests: match_views in its first, unoptimised form (main d6550b7),
kept verbatim so that the restructured one can be checked bit for bit against it.

Unlabelled multi-view correspondence: epipolar gating, candidate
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
from prs_mocap.reconstruction.triangulation import refine_points


# the private helpers of reconstruction/triangulation.py it used, as they were
class _Geom:
    def __init__(self, cams):
        self.R = np.stack([c.R for c in cams])
        self.t = np.stack([c.t for c in cams])
        self.K = np.stack([c.K for c in cams])
        self.RT = np.ascontiguousarray(self.R.transpose(0, 2, 1))
        self.Kinv = np.linalg.inv(self.K)
        self.P = np.concatenate([self.R, self.t[:, :, None]], axis=2)
        K = self.K
        self.fx, self.fy, self.sk = K[:, 0, 0, None], K[:, 1, 1, None], K[:, 0, 1, None]
        self.cx, self.cy = K[:, 0, 2, None], K[:, 1, 2, None]


def _geom(cams):
    return _Geom(getattr(cams, "cameras", cams))


def _to_cam(g, X):
    return np.matmul(X[None], g.RT) + g.t[:, None, :]


def _solve3(H, g):
    a, b, c = H[:, 0, 0], H[:, 0, 1], H[:, 0, 2]
    d, e, f = H[:, 1, 0], H[:, 1, 1], H[:, 1, 2]
    p, q, r = H[:, 2, 0], H[:, 2, 1], H[:, 2, 2]
    A00, A01, A02 = e * r - f * q, c * q - b * r, b * f - c * e
    A10, A11, A12 = f * p - d * r, a * r - c * p, c * d - a * f
    A20, A21, A22 = d * q - e * p, b * p - a * q, a * e - b * d
    det = a * A00 + b * A10 + c * A20
    adj = np.stack([A00, A01, A02, A10, A11, A12, A20, A21, A22], axis=1).reshape(-1, 3, 3)
    with np.errstate(invalid="ignore", divide="ignore"):
        x = np.matmul(adj, g[:, :, None])[:, :, 0] / det[:, None]
    return x, det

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


_PAIR_CACHE: dict = {}


def _pairs(group: CameraGroup):
    """(pi, pj, F (npairs,3,3)) for all camera pairs i < j, cached by camera parameters."""
    cl = group.cameras
    key = b"".join(c.K.tobytes() + c.R.tobytes() + c.t.tobytes() for c in cl)
    v = _PAIR_CACHE.get(key)
    if v is None:
        C = len(cl)
        pi, pj = np.triu_indices(C, 1)
        F = np.stack([group.F(int(i), int(j)) for i, j in zip(pi, pj)]) if pi.size else np.zeros((0, 3, 3))
        if len(_PAIR_CACHE) > 64:
            _PAIR_CACHE.clear()
        v = _PAIR_CACHE[key] = (pi, pj, F)
    return v


def _epipolar_candidates(group: CameraGroup, pts: list[np.ndarray], gate: float):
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
    pi, pj, F = _pairs(group)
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


def _dlt2(g, ca, xa, cb, xb):
    """2-view linear triangulation (inhomogeneous least squares in normalised
    coordinates) of M pairs: cameras ca, cb (M,), ideal px xa, xb (M,2)."""
    Kinv, P = g.Kinv, g.P
    rows = []
    for c, x in ((ca, xa), (cb, xb)):
        Ki = Kinv[c]
        u = Ki[:, 0, 0] * x[:, 0] + Ki[:, 0, 1] * x[:, 1] + Ki[:, 0, 2]
        v = Ki[:, 1, 1] * x[:, 1] + Ki[:, 1, 2]
        Pc = P[c]
        rows.append(u[:, None] * Pc[:, 2] - Pc[:, 0])
        rows.append(v[:, None] * Pc[:, 2] - Pc[:, 1])
    A = np.stack(rows, axis=1)  # (M,4,4)
    B = A[:, :, :3]
    At = B.transpose(0, 2, 1)
    X, det = _solve3(np.matmul(At, B), -np.matmul(At, A[:, :, 3:])[:, :, 0])
    X[~(np.abs(det) > 0)] = np.nan
    return X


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
    n = np.array([len(p) for p in pts])
    nmax = int(n.max())
    pad = np.full((C, nmax, 2), np.nan)
    for c, p in enumerate(pts):
        pad[c, : len(p)] = p
    g = _geom(cl)
    # 2-view triangulation of all candidates
    X = _dlt2(g, ca, pad[ca, ia], cb, pad[cb, ib])
    ok = np.all(np.isfinite(X), axis=1)
    Xc = _to_cam(g, np.where(ok[:, None], X, 0.0))  # (C,M,3)
    ar = np.arange(M)
    ok &= (Xc[ca, ar, 2] > 0) & (Xc[cb, ar, 2] > 0)
    if cfg.volume_min is not None:
        ok &= np.all(X >= np.asarray(cfg.volume_min), axis=1)
    if cfg.volume_max is not None:
        ok &= np.all(X <= np.asarray(cfg.volume_max), axis=1)
    good = np.flatnonzero(ok)
    if good.size == 0:
        return np.zeros((0, C), int), warnings
    # support in every camera, for the candidates that can be used: nearest
    # blob to the projection, |p - q|^2 = |p|^2 + |q|^2 - 2 p.q as one batched matmul
    Xg = Xc[:, good]
    zc = Xg[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        x = Xg[..., 0] / zc
        y = Xg[..., 1] / zc
    proj = np.stack([g.fx * x + g.sk * y + g.cx, g.fy * y + g.cy], axis=-1)  # (C,G,2)
    proj[(zc <= 0) | ~np.isfinite(proj).all(-1)] = 1e9  # behind / degenerate: never near
    q = np.where(np.isfinite(pad), pad, -1e9)  # padding: never near
    qq = (q * q).sum(-1)
    d2 = np.matmul(proj, q.transpose(0, 2, 1))  # (C,G,nmax)
    d2 *= -2.0
    d2 += qq[:, None, :]
    k = np.argmin(d2, axis=2)  # (C,G)
    dmin = np.take_along_axis(d2, k[..., None], 2)[..., 0] + (proj * proj).sum(-1)
    near = np.sqrt(np.maximum(dmin, 0.0)) < cfg.support_px
    G = good.size
    sup = np.where(near, k, -1).T  # (G,C)
    gr = np.arange(G)
    sup[gr, ca[good]] = ia[good]
    sup[gr, cb[good]] = ib[good]
    # candidates with the same support set (one marker seen by many pairs) are one
    base = nmax + 1
    if C * np.log2(base) < 62:  # rows as integer keys (one 1-D unique)
        key = (sup + 1) @ (base ** np.arange(C, dtype=np.int64))
        _, first = np.unique(key, return_index=True)
        uniq = sup[first]
    else:
        uniq, first = np.unique(sup, axis=0, return_index=True)
    U = len(uniq)
    nv = (uniq >= 0).sum(1)
    # refine each distinct support set once (from the first of its candidates) for a score
    uvs = np.full((C, U, 2), np.nan)
    cc, mm = np.nonzero(uniq.T >= 0)
    uvs[cc, mm] = pad[cc, uniq[mm, cc]]
    tri = refine_points(cl, uvs, X0=X[good[first]], sigma=1.0, iterations=2)
    rms = np.where(np.isfinite(tri.rms_px), tri.rms_px, np.inf)
    # rank like the candidates: (views desc, rms asc), ties by first candidate
    order = np.lexsort((first, rms, -nv))
    # greedy selection (plain Python on small rows: cheaper than numpy calls)
    used = [[False] * (int(nc) + 1) for nc in n]  # index -1 -> the always-used sentinel
    for u_ in used:
        u_[-1] = True
    rows = uniq.tolist()
    nvl = nv.tolist()
    cal, ial, cbl, ibl = ca.tolist(), ia.tolist(), cb.tolist(), ib.tolist()
    by_pair: dict[int, list[int]] = {}
    for q, (c1, c2) in enumerate(zip(cal, cbl)):
        by_pair.setdefault(c1 * C + c2, []).append(q)
    tracks = []
    starts = []  # the refined candidate each track came from (start of its final refinement)
    two_view = cfg.two_view
    min_members = max(cfg.min_views, 2)
    crange = range(C)
    for m in order.tolist():
        row = rows[m]
        members = [c for c in crange if row[c] >= 0 and not used[c][row[c]]]
        if len(members) < min_members:
            continue
        if len(members) == 2:
            if not two_view or nvl[m] > 2:
                continue  # originally supported by more views, now explained by other tracks: ghost
            c1, c2 = members
            b1, b2 = row[c1], row[c2]
            # free epipolar partners of each blob in this camera pair
            u1, u2 = used[c1], used[c2]
            f1 = f2 = 0
            for q in by_pair.get(c1 * C + c2, ()):
                if not u1[ial[q]] and not u2[ibl[q]]:
                    f1 += ial[q] == b1
                    f2 += ibl[q] == b2
            if f1 != 1 or f2 != 1:
                continue
        out = [-1] * C
        for c in members:
            out[c] = row[c]
            used[c][row[c]] = True
        tracks.append(out)
        starts.append(m)
    if not tracks:
        return np.zeros((0, C), int), warnings
    T = np.array(tracks)
    Xs = tri.X[starts]
    # final refinement with rms gate: drop the worst view while rms too high
    for _ in range(C):
        uvt = _gather(pts, T)
        tri = refine_points(cl, uvt, X0=Xs, sigma=1.0, iterations=4)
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
        keep = (T >= 0).sum(1) >= 2
        T, Xs = T[keep], tri.X[keep]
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
