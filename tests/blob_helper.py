"""Tiny test-only helpers: read a render, find blobs, project truth markers.

(The real blob detector lives in reconstruction/; this one only checks renders.)
"""

import json
import os
import sys

import cv2
import numpy as np
import OpenEXR

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if ROOT not in sys.path:
    sys.path.insert(0, ROOT)      # rig.lens (numpy only) for lensed truth cameras


def read_exr(path):
    """Float64 HxW image: mean of R, G, B (or the Y channel)."""
    with OpenEXR.File(str(path)) as f:
        ch = f.channels()
        if "RGB" in ch:
            px = np.asarray(ch["RGB"].pixels, dtype=np.float64)
            return px.mean(axis=2)
        if all(k in ch for k in "RGB"):
            return np.mean([np.asarray(ch[k].pixels, dtype=np.float64) for k in "RGB"], axis=0)
        if "Y" in ch:
            return np.asarray(ch["Y"].pixels, dtype=np.float64)
        raise ValueError("%s: no RGB or Y channels (%s)" % (path, list(ch)))


def blobs(img, threshold=0.02):
    """Intensity-weighted centroids of 8-connected components above threshold.

    Returns an array of rows (x, y, area_px, peak, equivalent_diameter_px)."""
    mask = (img > threshold).astype(np.uint8)
    n, lab, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    out = []
    for k in range(1, n):
        x0, y0, w, h, area = stats[k]
        sub = lab[y0:y0 + h, x0:x0 + w] == k
        wgt = np.where(sub, img[y0:y0 + h, x0:x0 + w] - threshold, 0.0)
        s = wgt.sum()
        ys, xs = np.mgrid[y0:y0 + h, x0:x0 + w]
        out.append(((wgt * xs).sum() / s, (wgt * ys).sum() / s, area,
                    img[y0:y0 + h, x0:x0 + w][sub].max(), 2.0 * np.sqrt(area / np.pi)))
    return np.array(out).reshape(-1, 5)


def load_cameras(path):
    with open(path) as f:
        return {c["name"]: c for c in json.load(f)}


def project(cam, X):
    """The exact rendered projection of a truth camera dict: its "lens" polynomial
    (rig/lens.py) when it has one, else the OpenCV pinhole pixel = K (R X + t)
    (no distortion). X: (n, 3) mm. Returns (pixels (n, 2), depths (n,))."""
    X = np.atleast_2d(np.asarray(X, dtype=np.float64))
    Xc = X @ np.asarray(cam["R"]).T + np.asarray(cam["t"])
    lens = cam.get("lens") or {}
    if lens.get("model") == "fisheye_lens_polynomial":
        from rig.lens import PolynomialLens
        cx, cy = lens["principal_point_px"]
        uv = PolynomialLens(np.asarray(lens["polynomial"], float), lens["pixel_mm"], cx, cy).project_camera(Xc)
        return uv, Xc[:, 2]
    uvw = Xc @ np.asarray(cam["K"]).T
    return uvw[:, :2] / uvw[:, 2:3], Xc[:, 2]


def match_markers(img, cam, markers, threshold=0.02, isolation=3.0, max_dist=2.0,
                  marker_diameter_mm=None, min_area_frac=0.0):
    """Match truth markers {label: xyz} to blobs; keep isolated ones.

    Returns (errors: {label: (dx, dy)}, blob table). A marker counts when its
    nearest blob is within max_dist px and no other blob is within `isolation`
    blob diameters of it. With marker_diameter_mm and min_area_frac > 0, blobs
    smaller than min_area_frac of the expected disc (partly occluded markers)
    are left out too."""
    b = blobs(img, threshold)
    labels = sorted(markers)
    uv, z = project(cam, [markers[k] for k in labels])
    W, H = cam["width"], cam["height"]
    errs = {}
    for k, (lab, p, depth) in enumerate(zip(labels, uv, z)):
        if depth <= 0 or not (5 <= p[0] <= W - 6 and 5 <= p[1] <= H - 6) or len(b) == 0:
            continue
        d = np.hypot(b[:, 0] - p[0], b[:, 1] - p[1])
        i = int(np.argmin(d))
        if d[i] > max_dist:
            continue
        near = np.hypot(uv[:, 0] - p[0], uv[:, 1] - p[1])
        near[k] = np.inf
        # another marker projects close by (overlap): within `isolation` diameters of
        # this marker's blob or disc (not the median blob, which small glints pull down)
        size = max(b[i, 4], cam["K"][0][0] * marker_diameter_mm / depth if marker_diameter_mm else 0.0)
        if near.min() < isolation * size:
            continue
        others = np.delete(b, i, axis=0)
        if len(others):
            sep = np.hypot(others[:, 0] - b[i, 0], others[:, 1] - b[i, 1])
            if sep.min() < isolation * b[i, 4] + others[np.argmin(sep), 4] / 2:
                continue
        if min_area_frac > 0 and marker_diameter_mm:
            f = cam["K"][0][0]
            expected = np.pi * (0.5 * f * marker_diameter_mm / depth) ** 2
            if b[i, 2] < min_area_frac * expected:
                continue
        errs[lab] = (b[i, 0] - p[0], b[i, 1] - p[1])
    return errs, b
