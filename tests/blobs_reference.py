"""Reference for the tests: detect_blobs in its first, unoptimised form (main d6550b7),
kept verbatim so that the restructured one can be checked bit for bit against it.

Blob detection: threshold, connected components, subpixel centroids, gates.

Image in: (H, W) float32, fraction of full scale (sensor output).
Centroids in distorted pixels, pixel centres on integer coordinates.

Per blob: x, y (px), area (px), circularity (min/max eigenvalue ratio of the
binary second moments: 1 = round, 0 = a line), peak (fraction of full scale),
flags (bit set: SATURATED, SPLIT), flux (sum of the centroid weights, fraction
of full scale x px). Weights are background subtracted: w = I - weight_floor
over the component's pixels dilated by one pixel.
Merged blobs (elongated: circularity < min_circularity) are split in two by
2-means on their pixels when both halves are round enough, else rejected;
they are never averaged into one point. Blobs touching the image border are
rejected (clipped). Saturated blobs are centroided and flagged; with
saturation_reject they are marked invalid (kept in the output, valid=False).
"""
from __future__ import annotations

import math
import threading
from dataclasses import dataclass, field, fields

import cv2
import numpy as np

__all__ = ["BlobConfig", "Blobs", "detect_blobs", "SATURATED", "SPLIT"]

SATURATED = 1
SPLIT = 2


@dataclass
class BlobConfig:
    """The scene's [blobs] section.

    threshold: fraction of full scale; min_area_px / max_area_px: area gates
    (px); min_circularity: roundness gate (eigenvalue ratio); saturation_reject:
    saturated blobs are invalid; saturation_level: fraction of full scale that
    counts as saturated; weight_floor: centroid weights are I - weight_floor
    (fraction of full scale) over the 1-px dilated blob; support_floor: the
    sensor simulates only the pixels that can reach it (frame_floor); neither
    is a scene key.

    weight_floor 0: any floor cuts the faint rim of the disc unevenly with the
    pixel phase. On the rendered default scene 0.05 left a centroid bias of
    0.0124 px RMS on clean views (err < 0.03 px), 0.02 left 0.0097 px and 0 left
    0.0069 px; the rim pixels' read noise costs ~0.01 px per frame (a blob's
    frame-to-frame scatter is ~0.03 px).
    """

    threshold: float = 0.15
    min_area_px: int = 4
    max_area_px: int = 400
    min_circularity: float = 0.6
    saturation_reject: bool = True
    saturation_level: float = 0.999
    weight_floor: float = 0.0
    support_floor: float = 0.05

    def __post_init__(self) -> None:
        if not 0.0 < self.threshold < 1.0:
            raise ValueError(f"[blobs] threshold must be in (0, 1), got {self.threshold}")
        if not 1 <= self.min_area_px <= self.max_area_px:
            raise ValueError("[blobs] need 1 <= min_area_px <= max_area_px")
        if not 0.0 <= self.min_circularity <= 1.0:
            raise ValueError("[blobs] min_circularity must be in [0, 1]")

    def frame_floor(self) -> float | None:
        """The sensor's simulation floor (SensorModel.iter_frames floor), or None: every pixel."""
        return min(self.threshold, self.support_floor) if self.support_floor > 0 else None

    @classmethod
    def from_dict(cls, d: dict | None) -> "BlobConfig":
        d = dict(d or {})
        names = {f.name for f in fields(cls)}
        bad = sorted(set(d) - names)
        if bad:
            raise ValueError(f"[blobs]: unknown key(s) {bad}; expected {sorted(names)}")
        return cls(**d)


@dataclass
class Blobs:
    """Detected blobs of one image (all arrays of length n)."""

    x: np.ndarray
    y: np.ndarray
    area: np.ndarray
    circularity: np.ndarray
    peak: np.ndarray
    flags: np.ndarray
    valid: np.ndarray
    flux: np.ndarray
    rejected: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.x.size)

    @property
    def xy(self) -> np.ndarray:
        """(n, 2) centroids (px)."""
        return np.stack([self.x, self.y], axis=1)

    def select(self, keep: np.ndarray) -> "Blobs":
        return Blobs(
            self.x[keep], self.y[keep], self.area[keep], self.circularity[keep],
            self.peak[keep], self.flags[keep], self.valid[keep], self.flux[keep], dict(self.rejected),
        )

    @staticmethod
    def empty() -> "Blobs":
        z = np.zeros(0)
        return Blobs(z, z, z.astype(np.int32), z, z, z.astype(np.uint8), z.astype(bool), z, {})


def _moments(lab, xs, ys, w, n):
    """Per-label sums (weights w) -> (sw, mx, my, cxx, cyy, cxy)."""
    sw = np.bincount(lab, w, n)
    with np.errstate(invalid="ignore", divide="ignore"):
        mx = np.bincount(lab, w * xs, n) / sw
        my = np.bincount(lab, w * ys, n) / sw
        dx = xs - mx[lab]
        dy = ys - my[lab]
        cxx = np.bincount(lab, w * dx * dx, n) / sw
        cyy = np.bincount(lab, w * dy * dy, n) / sw
        cxy = np.bincount(lab, w * dx * dy, n) / sw
    return sw, mx, my, cxx, cyy, cxy


def _eig_ratio(cxx, cyy, cxy):
    tr = cxx + cyy
    disc = np.sqrt(np.maximum((cxx - cyy) ** 2 / 4 + cxy**2, 0.0))
    l1 = tr / 2 + disc
    l2 = tr / 2 - disc
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(l1 > 0, np.maximum(l2, 0) / l1, 0.0), l1, l2


def _circ(cxx: float, cyy: float, cxy: float) -> float:
    """Scalar _eig_ratio: min/max eigenvalue ratio of a 2x2 second-moment matrix."""
    tr = cxx + cyy
    disc = math.sqrt(max((cxx - cyy) ** 2 / 4 + cxy * cxy, 0.0))
    l1 = tr / 2 + disc
    l2 = tr / 2 - disc
    return max(l2, 0.0) / l1 if l1 > 0 else 0.0


def _wmean(v: np.ndarray, w: np.ndarray) -> float:
    return float(np.dot(v, w) / w.sum())


def _split_two(xs, ys, w, core, cfg: BlobConfig):
    """2-means split of one elongated group (pixel coords xs, ys, weights w,
    core = pixel >= threshold). Returns [(x, y, core_area, circularity, flux)] * 2,
    or None when a half is too small or not round (then the group is rejected)."""
    cxs, cys = xs[core], ys[core]
    c = np.array([cxs.sum() / cxs.size, cys.sum() / cys.size])
    cov = np.cov(np.stack([cxs - c[0], cys - c[1]]))
    ev, evec = np.linalg.eigh(cov)
    e1 = evec[:, 1]
    s = np.sqrt(max(ev[1] - ev[0], 1e-9))
    cent = np.stack([c - s * e1, c + s * e1])
    a = np.zeros(len(xs), bool)
    for _ in range(20):
        d0 = (xs - cent[0, 0]) ** 2 + (ys - cent[0, 1]) ** 2
        d1 = (xs - cent[1, 0]) ** 2 + (ys - cent[1, 1]) ** 2
        a = d1 < d0  # argmin: ties to the first centre
        new = cent.copy()
        for k, m in ((0, ~a & core), (1, a & core)):
            nm = np.count_nonzero(m)
            if nm:
                new[k, 0] = xs[m].sum() / nm
                new[k, 1] = ys[m].sum() / nm
        if np.all(np.abs(new - cent) <= 1e-9 + 1e-5 * np.abs(cent)):  # np.allclose(new, cent, atol=1e-9)
            break
        cent = new
    out = []
    for k in (0, 1):
        mw = a if k else ~a
        m = mw & core
        area = int(np.count_nonzero(m))
        if area < cfg.min_area_px:
            return None
        r = _round_stats(xs[m], ys[m])
        # half of an overlapping pair is a disc cut by a chord: looser gate
        if r < 0.5 * cfg.min_circularity:
            return None
        ww = w[mw]
        if ww.sum() <= 0:
            return None
        out.append((_wmean(xs[mw], ww), _wmean(ys[mw], ww), area, r, float(ww.sum())))
    return out


def _round_stats(px, py):
    n = px.size
    dx, dy = px - px.sum() / n, py - py.sum() / n
    return _circ(float(np.dot(dx, dx)) / n, float(np.dot(dy, dy)) / n, float(np.dot(dx, dy)) / n)


def _separate(xs, ys, w, core, cfg: BlobConfig):
    """Resolve one non-round tile group. First exact 8-connected components of
    its cores (markers that are merely close); each must pass the gates on its
    own. A single elongated component (overlapping markers) goes to the 2-means
    split (flag SPLIT). Returns [(x, y, area, circularity, flux, flags)] or None."""
    cx, cy = xs[core].astype(np.int64), ys[core].astype(np.int64)
    x0, y0 = cx.min(), cy.min()
    crop = np.zeros((cy.max() - y0 + 3, cx.max() - x0 + 3), np.uint8)
    crop[cy - y0 + 1, cx - x0 + 1] = 1
    n, lab = cv2.connectedComponents(crop, connectivity=8, ltype=cv2.CV_32S)
    if n - 1 >= 2:
        # assign every (dilated) pixel to the nearest core component
        cl = lab[cy - y0 + 1, cx - x0 + 1]
        # dilated pixels belong to the (max-label) component among their neighbours
        big = cv2.dilate(lab.astype(np.float32), np.ones((3, 3), np.uint8))
        iy = np.clip(ys.astype(np.int64) - y0 + 1, 0, crop.shape[0] - 1)
        ix = np.clip(xs.astype(np.int64) - x0 + 1, 0, crop.shape[1] - 1)
        owner = big[iy, ix].astype(np.int64)
        out = []
        for k in range(1, n):
            m = cl == k
            area = int(m.sum())
            if area < cfg.min_area_px:
                continue  # a stray noise pixel next to a blob: ignore it
            if area > cfg.max_area_px:
                return None
            circ = _round_stats(cx[m].astype(float), cy[m].astype(float))
            if circ < cfg.min_circularity:
                sub = owner == k
                halves = _split_two(xs[sub], ys[sub], w[sub], core[sub], cfg) if area >= 2 * cfg.min_area_px else None
                if halves is None:
                    return None
                out += [(*h, SPLIT) for h in halves]
                continue
            sub = owner == k
            ww = w[sub]
            out.append((_wmean(xs[sub], ww), _wmean(ys[sub], ww), area, circ, float(ww.sum()), 0))
        return out or None
    if core.sum() < 2 * cfg.min_area_px:
        return None
    halves = _split_two(xs, ys, w, core, cfg)
    return None if halves is None else [(*h, SPLIT) for h in halves]


_TILE = 4
_LOCAL = threading.local()


def _scratch(size: int) -> np.ndarray:
    """A reusable per-thread int32 index image (contents are never read before
    being written: see the deduplication in detect_blobs)."""
    buf = getattr(_LOCAL, "buf", None)
    if buf is None or buf.size < size:
        buf = _LOCAL.buf = np.empty(size, np.int32)
    return buf[:size]

_NB = np.array([(dy, dx) for dy in (-1, 0, 1) for dx in (-1, 0, 1)])


def detect_blobs(image: np.ndarray, cfg: BlobConfig | None = None, candidates: np.ndarray | None = None) -> Blobs:
    """Detect marker blobs in a (H, W) float32 image (fraction of full scale).

    Sparse and vectorised: one full-image pass finds the pixels >= threshold
    (the blob cores); connected groups come from a 4x4-tile occupancy image
    (cv2.connectedComponents on 1/16 of the pixels), so markers closer than a few
    px form one group, which the roundness gate then sends to the 2-means split.
    Centroid weights are I - weight_floor over the cores dilated by one pixel
    (the anti-aliased edge below the threshold is included, which removes most of
    the threshold bias of the centroid).

    candidates: ascending flat pixel indices outside which the image is known to
    be below the threshold (the sensor's simulated pixels of a sparse frame,
    SensorModel.simulated_pixels); the full-image threshold pass is then skipped
    and the result is identical.
    """
    cfg = cfg or BlobConfig()
    img = np.asarray(image)
    if img.ndim != 2:
        raise ValueError(f"detect_blobs: expected a (H, W) image, got shape {img.shape}")
    if img.dtype != np.float32:
        img = img.astype(np.float32)
    H, W = img.shape
    flat = img.reshape(-1)
    rejected = {"small": 0, "large": 0, "border": 0, "merged": 0}
    if candidates is None:
        hit = np.flatnonzero(flat >= np.float32(cfg.threshold))
    else:
        hit = candidates[flat[candidates] >= np.float32(cfg.threshold)]
    if hit.size == 0:
        b = Blobs.empty()
        b.rejected = rejected
        return b
    hy = hit // W
    hx = hit - hy * W
    T = _TILE
    nty, ntx = (H + T - 1) // T, (W + T - 1) // T
    occ = np.zeros((nty, ntx), np.uint8)
    occ[hy // T, hx // T] = 1
    n, lab = cv2.connectedComponents(occ, connectivity=8, ltype=cv2.CV_32S)
    clab = lab[hy // T, hx // T]
    # 1-px dilation of the cores (deduplicated through a scratch index image)
    ny = (hy[:, None] + _NB[None, :, 0]).ravel()
    nx = (hx[:, None] + _NB[None, :, 1]).ravel()
    nl = np.repeat(clab, 9)
    inb = (ny >= 0) & (ny < H) & (nx >= 0) & (nx < W)
    ny, nx, nl = ny[inb], nx[inb], nl[inb]
    nidx = ny * W + nx
    scratch = _scratch(H * W)
    order = np.arange(nidx.size, dtype=np.int32)
    scratch[nidx[::-1]] = order[::-1]
    first = scratch[nidx] == order
    nidx, ny, nx, nl = nidx[first], ny[first], nx[first], nl[first]
    val = flat[nidx].astype(np.float64)
    w = np.maximum(val - cfg.weight_floor, 0.0)
    xs = nx.astype(np.float64)
    ys = ny.astype(np.float64)
    sw, mx, my, _, _, _ = _moments(nl, xs, ys, w, n)
    # binary moments, area, border and peak from the cores
    cxs, cys = hx.astype(np.float64), hy.astype(np.float64)
    area, _, _, bxx, byy, bxy = _moments(clab, cxs, cys, np.ones(hit.size), n)
    area = np.rint(area).astype(np.int64)
    circ, _, _ = _eig_ratio(bxx, byy, bxy)
    onb = ((hx == 0) | (hy == 0) | (hx == W - 1) | (hy == H - 1)).astype(np.float64)
    border = np.bincount(clab, onb, n) > 0
    hv = flat[hit]
    peak = np.zeros(n)
    o = np.argsort(clab, kind="stable")
    starts = np.searchsorted(clab[o], np.arange(n))
    nonempty = area > 0
    peak[nonempty] = np.maximum.reduceat(hv[o], starts[nonempty])
    small = area < cfg.min_area_px
    large = area > cfg.max_area_px
    ok = nonempty & ~small & ~large & ~border
    ok[0] = False
    rejected["small"] = int((nonempty & small)[1:].sum())
    rejected["large"] = int((nonempty & large & ~small)[1:].sum())
    rejected["border"] = int((nonempty & border & ~small & ~large)[1:].sum())
    sat = peak >= cfg.saturation_level
    round_ = circ >= cfg.min_circularity
    ids = np.arange(n)
    good = ids[ok & round_]
    out_x, out_y, out_a, out_c, out_p = [mx[good]], [my[good]], [area[good]], [circ[good]], [peak[good]]
    out_f = [np.where(sat[good], SATURATED, 0).astype(np.uint8)]
    out_w = [sw[good]]
    merged = ids[ok & ~round_]
    if merged.size:
        core_of = val >= cfg.threshold
        order_nl = np.argsort(nl, kind="stable")
        st = np.searchsorted(nl[order_nl], merged)
        en = np.searchsorted(nl[order_nl], merged, side="right")
        for k, a0, a1 in zip(merged, st, en):
            sel = order_nl[a0:a1]
            parts = _separate(xs[sel], ys[sel], w[sel], core_of[sel], cfg)
            if parts is None:
                rejected["merged"] += 1
                continue
            for hx_, hy_, ha, hc, hw, fl in parts:
                out_x.append(np.array([hx_]))
                out_y.append(np.array([hy_]))
                out_a.append(np.array([ha]))
                out_c.append(np.array([hc]))
                out_p.append(np.array([peak[k]]))
                out_w.append(np.array([hw]))
                out_f.append(np.array([fl | (SATURATED if sat[k] else 0)], np.uint8))
    flags = np.concatenate(out_f)
    valid = np.ones(flags.size, bool)
    if cfg.saturation_reject:
        valid &= (flags & SATURATED) == 0
    return Blobs(
        np.concatenate(out_x), np.concatenate(out_y), np.concatenate(out_a).astype(np.int32),
        np.concatenate(out_c), np.concatenate(out_p), flags, valid, np.concatenate(out_w), rejected,
    )
