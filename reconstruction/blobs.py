"""Blob detection: threshold, connected components, subpixel centroids, gates.

Image in: (H, W) float32, fraction of full scale (sensor output).
Centroids in distorted pixels, pixel centres on integer coordinates.

Per blob: x, y (px), area (px), circularity (min/max eigenvalue ratio of the
binary second moments: 1 = round, 0 = a line), peak (fraction of full scale),
flags (bit set: SATURATED, SPLIT). Weights are background subtracted:
w = I - threshold over the component's pixels.
Merged blobs (elongated: circularity < min_circularity) are split in two by
2-means on their pixels when both halves are round enough, else rejected;
they are never averaged into one point. Blobs touching the image border are
rejected (clipped). Saturated blobs are centroided and flagged; with
saturation_reject they are marked invalid (kept in the output, valid=False).
"""
from __future__ import annotations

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
    counts as saturated.
    """

    threshold: float = 0.15
    min_area_px: int = 4
    max_area_px: int = 400
    min_circularity: float = 0.6
    saturation_reject: bool = True
    saturation_level: float = 0.999

    def __post_init__(self) -> None:
        if not 0.0 < self.threshold < 1.0:
            raise ValueError(f"[blobs] threshold must be in (0, 1), got {self.threshold}")
        if not 1 <= self.min_area_px <= self.max_area_px:
            raise ValueError("[blobs] need 1 <= min_area_px <= max_area_px")
        if not 0.0 <= self.min_circularity <= 1.0:
            raise ValueError("[blobs] min_circularity must be in [0, 1]")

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
            self.peak[keep], self.flags[keep], self.valid[keep], dict(self.rejected),
        )

    @staticmethod
    def empty() -> "Blobs":
        z = np.zeros(0)
        return Blobs(z, z, z.astype(np.int32), z, z, z.astype(np.uint8), z.astype(bool), {})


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


def _split_two(xs, ys, w, cfg: BlobConfig):
    """2-means split of one elongated blob's pixels. Returns list of
    (x, y, area, circ) for the two halves, or None when the halves are not round."""
    pts = np.stack([xs, ys], 1)
    c = np.average(pts, axis=0, weights=w)
    cov = np.cov((pts - c).T, aweights=w)
    ev, evec = np.linalg.eigh(cov)
    e1 = evec[:, 1]
    s = np.sqrt(max(ev[1] - ev[0], 1e-9))
    cent = np.stack([c - s * e1, c + s * e1])
    for _ in range(10):
        d = ((pts[:, None, :] - cent[None]) ** 2).sum(-1)
        a = np.argmin(d, axis=1)
        new = np.stack([np.average(pts[a == k], axis=0, weights=w[a == k]) if np.any(a == k) else cent[k] for k in (0, 1)])
        if np.allclose(new, cent, atol=1e-6):
            break
        cent = new
    out = []
    for k in (0, 1):
        m = a == k
        area = int(m.sum())
        if area < cfg.min_area_px:
            return None
        px, py, pw = xs[m], ys[m], np.ones(area)
        mx, my = px.mean(), py.mean()
        r, _, _ = _eig_ratio(np.array([((px - mx) ** 2).mean()]), np.array([((py - my) ** 2).mean()]),
                             np.array([((px - mx) * (py - my)).mean()]))
        # a half of a merged pair is a disc cut by a chord: accept a looser gate
        if r[0] < 0.5 * cfg.min_circularity:
            return None
        ww = w[m]
        out.append((float(np.average(px, weights=ww)), float(np.average(py, weights=ww)), area, float(r[0])))
    return out


def detect_blobs(image: np.ndarray, cfg: BlobConfig | None = None) -> Blobs:
    """Detect marker blobs in a (H, W) float32 image (fraction of full scale)."""
    cfg = cfg or BlobConfig()
    img = np.asarray(image)
    if img.ndim != 2:
        raise ValueError(f"detect_blobs: expected a (H, W) image, got shape {img.shape}")
    if img.dtype != np.float32:
        img = img.astype(np.float32)
    H, W = img.shape
    thr = np.float32(cfg.threshold)
    mask = cv2.compare(img, float(thr), cv2.CMP_GE)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8, ltype=cv2.CV_32S)
    rejected = {"small": 0, "large": 0, "border": 0, "merged": 0}
    if n <= 1:
        b = Blobs.empty()
        b.rejected = rejected
        return b
    nz = cv2.findNonZero(mask)[:, 0, :]
    xs = nz[:, 0].astype(np.float64)
    ys = nz[:, 1].astype(np.float64)
    lab = labels[nz[:, 1], nz[:, 0]]
    val = img[nz[:, 1], nz[:, 0]].astype(np.float64)
    w = val - float(thr) + 1e-6  # background-subtracted weight (> 0 for all pixels)
    sw, mx, my, _, _, _ = _moments(lab, xs, ys, w, n)
    _, _, _, bxx, byy, bxy = _moments(lab, xs, ys, np.ones_like(w), n)
    circ, _, _ = _eig_ratio(bxx, byy, bxy)
    peak = np.zeros(n)
    np.maximum.at(peak, lab, val)
    area = stats[:, cv2.CC_STAT_AREA]
    x0, y0 = stats[:, cv2.CC_STAT_LEFT], stats[:, cv2.CC_STAT_TOP]
    x1, y1 = x0 + stats[:, cv2.CC_STAT_WIDTH], y0 + stats[:, cv2.CC_STAT_HEIGHT]
    border = (x0 == 0) | (y0 == 0) | (x1 == W) | (y1 == H)
    small = area < cfg.min_area_px
    large = area > cfg.max_area_px
    ids = np.arange(1, n)
    rejected["small"] = int(small[1:].sum())
    rejected["large"] = int((large[1:] & ~small[1:]).sum())
    rejected["border"] = int((border[1:] & ~small[1:] & ~large[1:]).sum())
    ok = ~small & ~large & ~border
    ok[0] = False
    sat = peak >= cfg.saturation_level
    round_ = circ >= cfg.min_circularity
    good = ids[ok[1:] & round_[1:]]
    out_x = [mx[good]]
    out_y = [my[good]]
    out_a = [area[good]]
    out_c = [circ[good]]
    out_p = [peak[good]]
    out_f = [np.where(sat[good], SATURATED, 0).astype(np.uint8)]
    merged = ids[ok[1:] & ~round_[1:]]
    if merged.size:
        order = np.argsort(lab, kind="stable")
        starts = np.searchsorted(lab[order], merged)
        for k, s0 in zip(merged, starts):
            sel = order[s0 : s0 + area[k]]
            halves = _split_two(xs[sel], ys[sel], w[sel], cfg) if area[k] >= 2 * cfg.min_area_px else None
            if halves is None:
                rejected["merged"] += 1
                continue
            for hx, hy, ha, hc in halves:
                out_x.append(np.array([hx]))
                out_y.append(np.array([hy]))
                out_a.append(np.array([ha]))
                out_c.append(np.array([hc]))
                out_p.append(np.array([peak[k]]))
                out_f.append(np.array([SPLIT | (SATURATED if sat[k] else 0)], np.uint8))
    flags = np.concatenate(out_f)
    valid = np.ones(flags.size, bool)
    if cfg.saturation_reject:
        valid &= (flags & SATURATED) == 0
    return Blobs(
        np.concatenate(out_x), np.concatenate(out_y), np.concatenate(out_a).astype(np.int32),
        np.concatenate(out_c), np.concatenate(out_p), flags, valid, rejected,
    )
