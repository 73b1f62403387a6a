"""Blob detection: threshold, connected components, subpixel centroids, gates.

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
from dataclasses import dataclass, field

import cv2
import numpy as np

from prs_mocap.rig.scene import from_table

__all__ = ["BlobConfig", "Blobs", "detect_blobs", "detect_blobs_many", "SATURATED", "SPLIT"]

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
    def from_dict(cls, d: dict | None, file: str = "<scene>") -> "BlobConfig":
        """From the [blobs] table of scene ``file``; an unknown key raises SceneError
        naming the file and the key (the scene loader's own check)."""
        return from_table(cls, d, "blobs", file)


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
            self.x[keep],
            self.y[keep],
            self.area[keep],
            self.circularity[keep],
            self.peak[keep],
            self.flags[keep],
            self.valid[keep],
            self.flux[keep],
            dict(self.rejected),
        )

    @staticmethod
    def empty() -> "Blobs":
        z = np.zeros(0)
        return Blobs(z, z, z.astype(np.int32), z, z, z.astype(np.uint8), z.astype(bool), z, {})


def _eig_ratio(cxx, cyy, cxy):
    tr = cxx + cyy
    disc = np.sqrt(np.maximum((cxx - cyy) ** 2 / 4 + cxy**2, 0.0))
    l1 = tr / 2 + disc
    l2 = tr / 2 - disc
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(l1 > 0, np.maximum(l2, 0) / l1, 0.0)


def _circ(cxx: float, cyy: float, cxy: float) -> float:
    """Scalar _eig_ratio: min/max eigenvalue ratio of a 2x2 second-moment matrix."""
    tr = cxx + cyy
    disc = math.sqrt(max((cxx - cyy) ** 2 / 4 + cxy * cxy, 0.0))
    l1 = tr / 2 + disc
    l2 = tr / 2 - disc
    return max(l2, 0.0) / l1 if l1 > 0 else 0.0


def _round_stats(dx: np.ndarray, dy: np.ndarray) -> float:
    """Circularity of a pixel set from its coordinates minus their mean (px).

    Kept as per-set np.dot calls: the sums must be the ones the detector always
    used (BLAS order), so that the circularity is bit-identical."""
    n = dx.size
    return _circ(float(np.dot(dx, dx)) / n, float(np.dot(dy, dy)) / n, float(np.dot(dx, dy)) / n)


def _segments(sorted_keys: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Start and end positions of keys 0..n-1 in an ascending key array."""
    ar = np.arange(n)
    return np.searchsorted(sorted_keys, ar), np.searchsorted(sorted_keys, ar, side="right")


_TILE = 4
_K3 = np.ones((3, 3), np.uint8)
_LOCAL = threading.local()
# the 3x3 neighbourhood in the order (dy, dx) = (-1,-1), (-1,0), ... (1,1)
_NB = np.array([(dy, dx) for dy in (-1, 0, 1) for dx in (-1, 0, 1)])


def _scratch(name: str, size: int, dtype) -> np.ndarray:
    """A reusable per-thread buffer (zero-filled when created)."""
    buf = getattr(_LOCAL, name, None)
    if buf is None or buf.size < size:
        buf = np.zeros(size, dtype)
        setattr(_LOCAL, name, buf)
    return buf[:size]


# ----------------------------------------------------------------- the steps
def _core_pixels(flat: np.ndarray, threshold: float, candidates: np.ndarray | None) -> np.ndarray:
    """Ascending flat indices of the pixels >= threshold (the blob cores)."""
    thr = np.float32(threshold)
    if candidates is not None:
        return candidates[flat[candidates] >= thr]
    return np.nonzero(flat >= thr)[
        0
    ]  # flatnonzero's result, without its ravel: 0.56 against 0.76 ms per 8 images


def _tile_groups(
    hy: np.ndarray, hx: np.ndarray, im: np.ndarray, B: int, H: int, W: int
) -> tuple[int, np.ndarray]:
    """Group the cores by 8-connected 4x4-tile occupancy: (labels incl. 0, label
    per core). The B images' tile images are stacked at even row offsets with a
    blank row between them, so labels run image by image and, within an image,
    in the order its own tile image gives (the component-order contract of
    _components)."""
    T = _TILE
    nty = (H + T - 1) // T
    rows = nty + 1 + ((nty + 1) & 1)
    ty, tx = im * rows + hy // T, hx // T
    occ = np.zeros((B * rows, (W + T - 1) // T), np.uint8)
    occ[ty, tx] = 1
    n, lab = cv2.connectedComponents(occ, connectivity=8, ltype=cv2.CV_32S)
    return n, lab[ty, tx]


def _dilate(
    hit: np.ndarray, hy: np.ndarray, hx: np.ndarray, clab: np.ndarray, H: int, W: int, size: int
):
    """The cores (flat indices hit into the images laid end to end, local
    coordinates hy, hx) dilated by one pixel within their image: (flat index,
    group label) per pixel, each pixel once, in order of first occurrence (core
    by core in index order, then its 3x3 neighbours in _NB order). That order
    fixes the summation order of the centroid sums."""
    off = _NB[:, 0] * W + _NB[:, 1]
    nidx = (hit[:, None] + off[None, :]).ravel()
    nl = np.repeat(clab, 9)
    if hy.min() < 1 or hy.max() > H - 2 or hx.min() < 1 or hx.max() > W - 2:
        ny = (hy[:, None] + _NB[None, :, 0]).ravel()
        nx = (hx[:, None] + _NB[None, :, 1]).ravel()
        inb = (ny >= 0) & (ny < H) & (nx >= 0) & (nx < W)
        nidx, nl = nidx[inb], nl[inb]
    # keep each pixel's first occurrence: write positions backwards, read forwards,
    # image by image (entries run image by image) into a one-image index buffer
    # that stays in cache
    HW = H * W
    scratch = _scratch("index", HW, np.int32)
    order = np.arange(nidx.size, dtype=np.int32)
    first = np.empty(nidx.size, bool)
    ends = np.searchsorted(nidx, np.arange(1, size // HW + 1) * HW)  # ascending per image block
    a = 0
    for e in ends:
        if e > a:
            loc = nidx[a:e] - (nidx[a] // HW) * HW
            scratch[loc[::-1]] = order[a:e][::-1]
            first[a:e] = scratch[loc] == order[a:e]
        a = e
    return nidx[first], nl[first]


@dataclass
class _Groups:
    """Per tile group (index = label, 0 = background): weighted centroid (px),
    flux, core area (px), binary circularity, border contact, peak, image."""

    mx: np.ndarray
    my: np.ndarray
    flux: np.ndarray
    area: np.ndarray
    circ: np.ndarray
    border: np.ndarray
    peak: np.ndarray
    image: np.ndarray


def _group_stats(hv, hy, hx, im, clab, xs, ys, w, nl, n, H, W) -> _Groups:
    """Statistics of every tile group: centroid from the weights over the dilated
    pixels, area, binary second moments, border and peak from the cores."""
    sw = np.bincount(nl, w, n)
    with np.errstate(invalid="ignore", divide="ignore"):
        mx = np.bincount(nl, w * xs, n) / sw
        my = np.bincount(nl, w * ys, n) / sw
        cxs, cys = hx.astype(np.float64), hy.astype(np.float64)
        cnt = np.bincount(clab, minlength=n).astype(np.float64)
        bx = np.bincount(clab, cxs, n) / cnt
        by = np.bincount(clab, cys, n) / cnt
        dx = cxs - bx[clab]
        dy = cys - by[clab]
        bxx = np.bincount(clab, dx * dx, n) / cnt
        byy = np.bincount(clab, dy * dy, n) / cnt
        bxy = np.bincount(clab, dx * dy, n) / cnt
    onb = (hx == 0) | (hy == 0) | (hx == W - 1) | (hy == H - 1)
    border = np.zeros(n, bool)
    border[clab[onb]] = True
    peak = np.zeros(n, hv.dtype)
    np.maximum.at(peak, clab, hv)
    image = np.zeros(n, np.int64)
    image[clab] = im
    return _Groups(
        mx,
        my,
        sw,
        cnt.astype(np.int64),
        _eig_ratio(bxx, byy, bxy),
        border,
        peak.astype(np.float64),
        image,
    )


_REJECTS = ("small", "large", "border", "merged")


def _gate(g: _Groups, cfg: BlobConfig, B: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Area and border gates; returns (round groups, merged groups, rejections
    (B, 3): small, large, border per image): ascending labels of the groups that
    pass, split by roundness."""
    nonempty = g.area > 0
    nonempty[0] = False
    small = g.area < cfg.min_area_px
    large = g.area > cfg.max_area_px
    rej = np.stack(
        [
            np.bincount(g.image, m, B)
            for m in (
                nonempty & small,
                nonempty & large & ~small,
                nonempty & g.border & ~small & ~large,
            )
        ],
        1,
    )
    ok = nonempty & ~small & ~large & ~g.border
    round_ = g.circ >= cfg.min_circularity
    return np.flatnonzero(ok & round_), np.flatnonzero(ok & ~round_), rej.astype(np.int64)


def detect_blobs(
    image: np.ndarray, cfg: BlobConfig | None = None, candidates: np.ndarray | None = None
) -> Blobs:
    """Detect marker blobs in a (H, W) float32 image (fraction of full scale).

    Sparse and vectorised: one full-image pass finds the pixels >= threshold
    (the blob cores); connected groups come from a 4x4-tile occupancy image
    (cv2.connectedComponents on 1/16 of the pixels), so markers closer than a few
    px form one group, which the roundness gate then sends to the merged-blob
    path (_resolve_merged: exact components, 2-means split). Centroid weights are
    I - weight_floor over the cores dilated by one pixel (the anti-aliased edge
    below the threshold is included, which removes most of the threshold bias of
    the centroid).

    candidates: ascending flat pixel indices outside which the image is known to
    be below the threshold (the sensor's simulated pixels of a sparse frame,
    SensorModel.simulated_pixels); the full-image threshold pass is then skipped
    and the result is identical.
    """
    return detect_blobs_many([image], cfg, None if candidates is None else [candidates])[0]


def _flat_images(images) -> tuple[list[np.ndarray], tuple[int, int] | None]:
    """The images as flat float32 arrays, and their common shape (None: no images)."""
    flats, shape = [], None
    for img in images:
        img = np.asarray(img)
        if img.ndim != 2:
            raise ValueError(f"detect_blobs: expected a (H, W) image, got shape {img.shape}")
        if shape is not None and img.shape != shape:
            raise ValueError(
                f"detect_blobs_many: images of different shapes {shape} and {img.shape}"
            )
        shape = img.shape
        flats.append((img if img.dtype == np.float32 else img.astype(np.float32)).reshape(-1))
    return flats, shape


@dataclass
class _Pixels:
    """The B images' dilated core pixels (flat index into the images laid end to end,
    its tile group nl, local x, y px, value, centroid weight) and its groups' stats."""

    nl: np.ndarray
    xs: np.ndarray
    ys: np.ndarray
    val: np.ndarray
    w: np.ndarray
    n: int
    groups: _Groups


def _pixels(flats: list[np.ndarray], hits: list[np.ndarray], H: int, W: int, cfg) -> _Pixels:
    """Tile groups of the cores ``hits`` (per image), their dilated pixels with their
    values and weights, and the groups' statistics."""
    B, HW = len(flats), H * W
    nh = np.array([h.size for h in hits])
    im = np.repeat(np.arange(B), nh)
    hit = np.concatenate(hits)
    hy = hit // W
    hx = hit - hy * W
    ghit = hit + im * HW
    n, clab = _tile_groups(hy, hx, im, B, H, W)
    nidx, nl = _dilate(ghit, hy, hx, clab, H, W, B * HW)
    pim = nidx // HW
    local = nidx - pim * HW
    seg = np.searchsorted(pim, np.arange(B + 1))
    val = np.empty(nidx.size, np.float32)
    for i in np.flatnonzero(nh):
        val[seg[i] : seg[i + 1]] = flats[i][local[seg[i] : seg[i + 1]]]
    val = val.astype(np.float64)
    w = np.maximum(val - cfg.weight_floor, 0.0)
    ys = local // W
    xs = (local - ys * W).astype(np.float64)
    ys = ys.astype(np.float64)
    hv = np.concatenate([f[h] for f, h in zip(flats, hits)])
    g = _group_stats(hv, hy, hx, im, clab, xs, ys, w, nl, n, H, W)
    return _Pixels(nl, xs, ys, val, w, n, g)


def _fill_blobs(out: list[Blobs], g: _Groups, good: np.ndarray, parts: list, cfg) -> None:
    """Every image's blobs into ``out``, in output order: image by image, its round
    groups (label order), then its merged parts (_resolve_merged's tuples)."""
    B = len(out)
    sat = g.peak >= cfg.saturation_level
    if parts:
        k, px, py, pa, pc, pw, pf = (np.array(v) for v in zip(*parts))
    else:
        k = np.zeros(0, np.int64)
        px = py = pc = pw = np.zeros(0)
        pa, pf = np.zeros(0, np.int64), np.zeros(0, np.int64)
    src = np.concatenate((good, k))
    img = g.image[src]
    o = np.argsort(2 * img + (np.arange(src.size) >= good.size), kind="stable")
    cat = np.concatenate
    x, y = cat((g.mx[good], px))[o], cat((g.my[good], py))[o]
    area, circ = cat((g.area[good], pa))[o].astype(np.int32), cat((g.circ[good], pc))[o]
    flux = cat((g.flux[good], pw))[o]
    peak = g.peak[src[o]]
    flags = (
        cat((np.zeros(good.size, np.int64), pf))[o] | np.where(sat[src[o]], SATURATED, 0)
    ).astype(np.uint8)
    valid = np.ones(flags.size, bool)
    if cfg.saturation_reject:
        valid &= (flags & SATURATED) == 0
    st = np.searchsorted(img[o], np.arange(B + 1)).tolist()
    for i in range(B):
        b = out[i]
        s0, s1 = st[i], st[i + 1]
        b.x, b.y, b.area, b.circularity = x[s0:s1], y[s0:s1], area[s0:s1], circ[s0:s1]
        b.peak, b.flags, b.valid, b.flux = peak[s0:s1], flags[s0:s1], valid[s0:s1], flux[s0:s1]


def detect_blobs_many(images, cfg: BlobConfig | None = None, candidates=None) -> list[Blobs]:
    """detect_blobs on several (H, W) images of one shape (e.g. the cameras of
    one frame) at once: the same result per image, bit for bit, with the
    per-call costs paid once. candidates: None or one entry (array or None) per
    image."""
    cfg = cfg or BlobConfig()
    flats, shape = _flat_images(images)
    B = len(flats)
    if B == 0:
        return []
    H, W = shape
    cand = candidates if candidates is not None else [None] * B
    hits = [_core_pixels(f, cfg.threshold, c) for f, c in zip(flats, cand)]
    out = [Blobs.empty() for _ in range(B)]
    for b in out:
        b.rejected = dict.fromkeys(_REJECTS, 0)
    if sum(h.size for h in hits) == 0:
        return out
    px = _pixels(flats, hits, H, W, cfg)
    g = px.groups
    good, merged, rej = _gate(g, cfg, B)
    parts, mrej = (
        _resolve_merged(merged, px.xs, px.ys, px.w, px.val >= cfg.threshold, px.nl, px.n, cfg)
        if merged.size
        else ([], [])
    )
    nrej = np.bincount(g.image[np.array(mrej, np.int64)], minlength=B)
    for i, b in enumerate(out):
        b.rejected = {
            "small": int(rej[i, 0]),
            "large": int(rej[i, 1]),
            "border": int(rej[i, 2]),
            "merged": int(nrej[i]),
        }
    _fill_blobs(out, g, good, parts, cfg)
    return out


# ---------------------------------------------------------- merged-blob path
@dataclass
class _Merged:
    """The pixels of the merged groups, grouped (group gi by pixel; x, y px, weight,
    core flag), and their exact components: label per core pixel (cl), owner per
    pixel, core area per component, components per group (nc) and the first of each
    (base); core pixels by component (segments cs..ce of the offsets cdx, cdy from
    the component's mean) and all pixels by owner (oo, segments os_..oe)."""

    mx: np.ndarray
    my: np.ndarray
    mw: np.ndarray
    mc: np.ndarray
    carea: np.ndarray
    nc: np.ndarray
    base: np.ndarray
    cdx: np.ndarray
    cdy: np.ndarray
    cs: np.ndarray
    ce: np.ndarray
    oo: np.ndarray
    os_: np.ndarray
    oe: np.ndarray

    def pixels(self, k: int) -> np.ndarray:
        """Indices (into mx, my, mw, mc) of the pixels component k owns."""
        return self.oo[self.os_[k] : self.oe[k]]


def _merged_pixels(merged, xs, ys, w, core, nl, n) -> _Merged:
    """The merged groups' pixels and their exact components (see _Merged)."""
    G = merged.size
    gidx = np.full(n, -1)
    gidx[merged] = np.arange(G)
    sel = np.flatnonzero(gidx[nl] >= 0)
    sel = sel[np.argsort(nl[sel], kind="stable")]  # by group, first-occurrence order within
    gi = gidx[nl[sel]]
    mx_, my_, mw, mc = xs[sel], ys[sel], w[sel], core[sel]
    lab, owner, ncomp = _components(gi, mx_, my_, mc, G)
    cl = lab  # component label per core pixel (in mc order)
    cg = np.zeros(ncomp, np.int64)
    cg[cl] = gi[mc]
    if (cg[2:] < cg[1:-1]).any():  # the canvas numbering contract (see _components)
        raise RuntimeError(
            "detect_blobs: cv2.connectedComponents numbered the stacked crops out of order"
        )
    carea = np.bincount(cl, minlength=ncomp)
    nc = np.bincount(cg[1:], minlength=G)
    base = np.cumsum(nc) - nc + 1
    # core pixels by component (circularity), all pixels by owner (centroid, split)
    ccx, ccy = mx_[mc], my_[mc]
    oc = np.argsort(cl, kind="stable")
    cs, ce = _segments(cl[oc], ncomp)
    mean_x = np.bincount(cl, ccx, ncomp) / np.maximum(carea, 1)
    mean_y = np.bincount(cl, ccy, ncomp) / np.maximum(carea, 1)
    cdx, cdy = ccx[oc] - mean_x[cl[oc]], ccy[oc] - mean_y[cl[oc]]
    oo = np.argsort(owner, kind="stable")
    os_, oe = _segments(owner[oo], ncomp)
    return _Merged(mx_, my_, mw, mc, carea, nc, base, cdx, cdy, cs, ce, oo, os_, oe)


def _group_plan(m: _Merged, g: int, cfg: BlobConfig, jobs: list) -> list | None:
    """What to do with group g: None (rejected) or [("split", job) | ("round", k, area,
    circ)] per component; the components to split are appended to ``jobs``."""
    ks = range(m.base[g], m.base[g] + m.nc[g])
    plan: list = []
    if m.nc[g] == 1:  # overlapping markers: always split
        k = ks[0]
        if m.carea[k] < 2 * cfg.min_area_px:
            return None
        plan.append(("split", len(jobs)))
        jobs.append(m.pixels(k))
        return plan
    for k in ks:
        a = int(m.carea[k])
        if a < cfg.min_area_px:
            continue  # a stray noise pixel next to a blob: ignore it
        if a > cfg.max_area_px:
            return None
        c = _round_stats(m.cdx[m.cs[k] : m.ce[k]], m.cdy[m.cs[k] : m.ce[k]])
        if c < cfg.min_circularity:
            if a < 2 * cfg.min_area_px:
                return None
            plan.append(("split", len(jobs)))
            jobs.append(m.pixels(k))
        else:
            plan.append(("round", k, a, c))
    return plan


def _group_parts(m: _Merged, label: int, plan: list | None, halves: list) -> list | None:
    """The blobs of one group (tile label ``label``) by its plan: [(label, x, y, area,
    circularity, flux, flags)], None or empty when it is rejected."""
    res: list | None = []
    for p in plan or ():
        if p[0] == "split":
            h = halves[p[1]]
            if h is None:
                return None
            res += [(label, *hh, SPLIT) for hh in h]
        else:
            _, k, a, c = p
            pix = m.pixels(k)
            ww = m.mw[pix]
            s = ww.sum()
            x = float(np.dot(m.mx[pix], ww) / s)
            y = float(np.dot(m.my[pix], ww) / s)
            res.append((label, x, y, a, c, float(s), 0))
    return res


def _resolve_merged(merged, xs, ys, w, core, nl, n, cfg: BlobConfig):
    """Resolve the non-round tile groups `merged` (ascending labels), all at once.

    Per group: exact 8-connected components of its cores (markers that are merely
    close); each must pass the gates on its own, and a non-round one goes to the
    2-means split (flag SPLIT); a single component (overlapping markers) is
    always split. A group with a component that fails is rejected whole.
    Returns ([(group, x, y, area, circularity, flux, flags)], rejected groups),
    in group order, then component order, then half order.

    Equal, bit for bit, to resolving each group on its own crop (the former
    per-group path, kept in tests/blobs_reference.py): components come from one
    cv2.connectedComponents on the groups' crops stacked at even row offsets
    (OpenCV numbers components by their first 2x2 block in raster order, so each
    crop's numbering is kept), sums of integer coordinates are exact in any
    order, and the float sums that are not (circularity, weighted centroid,
    covariance) stay per-set numpy calls on the same arrays in the same order.
    """
    m = _merged_pixels(merged, xs, ys, w, core, nl, n)
    jobs: list[np.ndarray] = []
    plans = [_group_plan(m, g, cfg, jobs) for g in range(merged.size)]
    halves = _split_many([(m.mx[j], m.my[j], m.mw[j], m.mc[j]) for j in jobs], cfg) if jobs else []
    out, rejected = [], []
    for g, plan in enumerate(plans):
        res = _group_parts(m, merged[g], plan, halves)
        if not res:
            rejected.append(merged[g])
            continue
        out += res
    return out, rejected


def _components(gi, xs, ys, core, G):
    """Exact 8-connected components of each group's cores, on one canvas of the
    groups' crops (core bounding box + 1 px) stacked at even row offsets.

    Returns (label per core pixel, owner per pixel: the largest label in its 3x3
    neighbourhood, the number of labels incl. 0); labels run group by group and,
    within a group, in the order cv2.connectedComponents gives on the group's
    own crop."""
    cgi = gi[core]
    cx, cy = xs[core].astype(np.int64), ys[core].astype(np.int64)
    st, _ = _segments(cgi, G)
    x0, x1 = np.minimum.reduceat(cx, st), np.maximum.reduceat(cx, st)
    y0, y1 = np.minimum.reduceat(cy, st), np.maximum.reduceat(cy, st)
    h = y1 - y0 + 3
    h += h & 1
    row0 = np.cumsum(h) - h - y0 + 1  # canvas row = y + row0[group]
    col0 = 1 - x0
    canvas = np.zeros((int(h.sum()), int((x1 - x0).max()) + 3), np.uint8)
    canvas[cy + row0[cgi], cx + col0[cgi]] = 1
    ncomp, lab = cv2.connectedComponents(canvas, connectivity=8, ltype=cv2.CV_32S)
    big = cv2.dilate(lab.astype(np.float32), _K3)
    owner = big[ys.astype(np.int64) + row0[gi], xs.astype(np.int64) + col0[gi]].astype(np.int64)
    return lab[cy + row0[cgi], cx + col0[cgi]].astype(np.int64), owner, ncomp


def _cov2(dx: np.ndarray, dy: np.ndarray) -> np.ndarray:
    """np.cov(np.stack([dx, dy])), the same operations without np.cov's overhead."""
    X = np.stack([dx, dy])
    X -= (X.sum(axis=1) / X.shape[1])[:, None]
    c = np.dot(X, X.T.conj())
    c *= np.true_divide(1, X.shape[1] - 1)
    return c


def _split_many(jobs, cfg: BlobConfig) -> list:
    """2-means split of elongated pixel sets: per (x, y px, weights w, core =
    pixel >= threshold) job, [(x, y, core_area, circularity, flux)] * 2, or None
    when a half is too small or not round (then the group is rejected). The
    principal axes of all jobs come from one batched eigh (numpy runs the same
    LAPACK call per matrix).

    Seeds: the core's centre -/+ sqrt(l1 - l2) along its principal axis; then
    each pixel goes to the nearer centre (ties to the first) and each centre to
    its core pixels' mean, until the centres move by <= 1e-9 + 1e-5 |c| px
    (np.allclose) or 20 rounds. Only the core pixels move the centres, so the
    rounds run on them; sums of integer coordinates are exact in any order."""
    seeds, covs = [], []
    for x, y, w, core in jobs:
        cx, cy = x[core], y[core]
        nc = cx.size
        sx, sy = float(cx.sum()), float(cy.sum())
        mx, my = sx / nc, sy / nc
        seeds.append((cx, cy, nc, sx, sy, mx, my))
        covs.append(_cov2(cx - mx, cy - my))
    ev, evec = np.linalg.eigh(np.stack(covs))
    cent = np.empty((len(jobs), 4))
    for i, ((cx, cy, nc, sx, sy, mx, my), e, v) in enumerate(
        zip(seeds, ev.tolist(), evec.tolist())
    ):
        s = float(np.sqrt(max(e[1] - e[0], 1e-9)))
        e0, e1 = v[0][1], v[1][1]
        cent[i] = (mx - s * e0, my - s * e1, mx + s * e0, my + s * e1)
    cent = _two_means(seeds, cent)
    return [_halves(x, y, w, core, c, cfg) for (x, y, w, core), c in zip(jobs, cent.tolist())]


def _two_means(seeds, cent: np.ndarray) -> np.ndarray:
    """The 2-means rounds of all jobs at once: (J, 4) centres (x0, y0, x1, y1)
    from the seeds. A job stops at its first round whose centres move by
    <= 1e-9 + 1e-5 |c| (keeping the centres it had), or after 20 rounds.

    Element for element the operations of one job's own loop: the nearer-centre
    test per pixel, and sums of integer pixel coordinates (exact in any order),
    so the centres are the same bit for bit."""
    J = len(seeds)
    cx = np.concatenate([sd[0] for sd in seeds])
    cy = np.concatenate([sd[1] for sd in seeds])
    nc = np.array([sd[2] for sd in seeds], np.int64)
    sx = np.array([sd[3] for sd in seeds])
    sy = np.array([sd[4] for sd in seeds])
    job = np.repeat(np.arange(J), nc)
    active = np.arange(J)
    pix = np.arange(cx.size)
    for _ in range(20):
        c = cent[active]
        jb = np.repeat(np.arange(active.size), nc[active])
        px, py = cx[pix], cy[pix]
        a = (px - c[jb, 2]) ** 2 + (py - c[jb, 3]) ** 2 < (px - c[jb, 0]) ** 2 + (
            py - c[jb, 1]
        ) ** 2
        n1 = np.bincount(jb, a, active.size).astype(np.int64)
        s1x = np.bincount(jb, np.where(a, px, 0.0), active.size)
        s1y = np.bincount(jb, np.where(a, py, 0.0), active.size)
        n0 = nc[active] - n1
        new = c.copy()
        with np.errstate(invalid="ignore", divide="ignore"):
            new[:, 0] = np.where(n0 > 0, (sx[active] - s1x) / n0, c[:, 0])
            new[:, 1] = np.where(n0 > 0, (sy[active] - s1y) / n0, c[:, 1])
            new[:, 2] = np.where(n1 > 0, s1x / n1, c[:, 2])
            new[:, 3] = np.where(n1 > 0, s1y / n1, c[:, 3])
        done = np.all(np.abs(new - c) <= 1e-9 + 1e-5 * np.abs(c), axis=1)
        cent[active[~done]] = new[~done]
        active = active[~done]
        if active.size == 0:
            break
        pix = np.flatnonzero(np.isin(job, active))
    return cent


def _halves(x, y, w, core, cent, cfg: BlobConfig):
    """The two halves of a split at centres cent (x0, y0, x1, y1): [(x, y,
    core_area, circularity, flux)] * 2, or None when a half fails its gates.
    (np.add.reduce is ndarray.sum without its Python wrapper: the same sums.)"""
    a0x, a0y, a1x, a1y = cent
    a = (x - a1x) ** 2 + (y - a1y) ** 2 < (x - a0x) ** 2 + (y - a0y) ** 2
    add = np.add.reduce
    out = []
    for mw in (~a, a):
        m = mw & core
        hx, hy = x[m], y[m]
        area = hx.size
        if area < cfg.min_area_px:
            return None
        r = _round_stats(hx - float(add(hx)) / area, hy - float(add(hy)) / area)
        # half of an overlapping pair is a disc cut by a chord: looser gate
        if r < 0.5 * cfg.min_circularity:
            return None
        ww = w[mw]
        sw = add(ww)
        if sw <= 0:
            return None
        out.append(
            (float(np.dot(x[mw], ww) / sw), float(np.dot(y[mw], ww) / sw), area, r, float(sw))
        )
    return out
