"""Rendered marker centroids against the exact projection of the true marker centres:
how well Blender draws what rig/ asks for (tests and benchmarks check renders with it).

The blob finder here is independent of reconstruction/blobs.py on purpose: what is
measured is the renderer, so its check shares no code with the detector the pipeline
uses.  Units: mm for 3D points (world frame of RUN/truth), px for image points.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import OpenEXR

from prs_mocap.common.errors import RunFileError

__all__ = ["blobs", "grid_job", "load_truth_cameras", "match_markers", "project", "read_exr"]


def grid_job(run_dir: str | Path) -> dict:
    """Markers-only job: cam1 2 m from a grid of 98 markers that fills its image (depths
    1.7, 2.0, 2.4 m, up to the corners); cam2 faces cam1.  Capture "grid", cam1 only."""
    markers = []
    k = 0
    for i, x in enumerate(np.linspace(-500.0, 500.0, 11)):
        for j, z in enumerate(np.linspace(-360.0, 360.0, 9)):
            if i == 5 and j == 4:
                continue  # leave the centre free: cam2's ring shows there
            y = (-300.0, 0.0, 400.0)[(i + j) % 3]  # depth 1.7, 2.0, 2.4 m
            s = (2000.0 + y) / 2000.0  # keep the grid filling the view at every depth
            k += 1
            markers.append(
                {
                    "label": "grid.%d" % k,
                    "body": "grid",
                    "position_mm": [x * s, y, z * s],
                    "normal": [0.0, -1.0, 0.0],
                }
            )
    eye = [[1.0, 0, 0, 0], [0, 1.0, 0, 0], [0, 0, 1.0, 0], [0, 0, 0, 1.0]]
    cams = [
        _grid_camera("cam1", [0.0, -2000.0, 0.0], [[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]]),
        _grid_camera("cam2", [0.0, 3000.0, 0.0], [[-1.0, 0, 0], [0, 0, 1.0], [0, 1.0, 0]]),
    ]
    # no "samples": the job default (blender/job.py DEFAULT_SAMPLES) unless the caller sets it
    return {
        "version": 1,
        "run_dir": str(run_dir),
        "seed": 7,
        "resolution": [659, 493],
        "blend_file": None,
        "write_truth": True,
        "markers_only": True,
        "glints": True,
        "marker": {"diameter_mm": 14.0, "stem_length_mm": 8.0, "stem_diameter_mm": 3.0},
        "bodies": [{"name": "grid", "parent": None, "shapes": []}],
        "markers": markers,
        "cameras": cams,
        "captures": [{"id": "grid", "frame": 1, "cameras": ["cam1"], "bodies": {"grid": eye}}],
    }


def _grid_camera(name: str, position_mm: list, rotation: list) -> dict:
    return {
        "name": name,
        "lens_mm": 12.0,
        "sensor_width_mm": 6.5241,
        "shift_x": 0.0,
        "shift_y": 0.0,
        "position_mm": position_mm,
        "rotation": rotation,
        "strobe": {"radius_mm": 40.0, "strength": 1.0},
    }


def read_exr(path: str | Path) -> np.ndarray:
    """Float64 (H, W) image: mean of R, G, B (or the Y channel)."""
    with OpenEXR.File(str(path)) as f:
        ch = f.channels()
        if "RGB" in ch:
            return np.asarray(ch["RGB"].pixels, dtype=np.float64).mean(axis=2)
        if all(k in ch for k in "RGB"):
            return np.mean([np.asarray(ch[k].pixels, dtype=np.float64) for k in "RGB"], axis=0)
        if "Y" in ch:
            return np.asarray(ch["Y"].pixels, dtype=np.float64)
        raise RunFileError("%s: no RGB or Y channels (%s)" % (path, list(ch)))


def blobs(img: np.ndarray, threshold: float = 0.02) -> np.ndarray:
    """Intensity-weighted centroids of 8-connected components above threshold: rows
    (x px, y px, area px, peak, equivalent diameter px)."""
    mask = (img > threshold).astype(np.uint8)
    n, lab, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    out = []
    for k in range(1, n):
        x0, y0, w, h, area = stats[k]
        sub = lab[y0 : y0 + h, x0 : x0 + w] == k
        wgt = np.where(sub, img[y0 : y0 + h, x0 : x0 + w] - threshold, 0.0)
        s = wgt.sum()
        ys, xs = np.mgrid[y0 : y0 + h, x0 : x0 + w]
        peak = img[y0 : y0 + h, x0 : x0 + w][sub].max()
        out.append(
            ((wgt * xs).sum() / s, (wgt * ys).sum() / s, area, peak, 2.0 * np.sqrt(area / np.pi))
        )
    return np.array(out).reshape(-1, 5)


def load_truth_cameras(path: str | Path) -> dict[str, dict]:
    """{name: camera dict} of a RUN/truth/cameras.json."""
    with open(path) as f:
        return {c["name"]: c for c in json.load(f)}


def project(cam: dict, X) -> tuple[np.ndarray, np.ndarray]:
    """The exact rendered projection of a truth camera dict: its "lens" polynomial
    (cameras/lens.py) when it has one, else the OpenCV pinhole pixel = K (R X + t) (no
    distortion).  X: (n, 3) mm.  Returns (pixels (n, 2), depths (n,) mm)."""
    X = np.atleast_2d(np.asarray(X, dtype=np.float64))
    Xc = X @ np.asarray(cam["R"]).T + np.asarray(cam["t"])
    lens = cam.get("lens") or {}
    if lens.get("model") == "fisheye_lens_polynomial":
        from prs_mocap.cameras.lens import PolynomialLens

        cx, cy = lens["principal_point_px"]
        poly = np.asarray(lens["polynomial"], float)
        return PolynomialLens(poly, lens["pixel_mm"], cx, cy).project_camera(Xc), Xc[:, 2]
    uvw = Xc @ np.asarray(cam["K"]).T
    return uvw[:, :2] / uvw[:, 2:3], Xc[:, 2]


def match_markers(
    img: np.ndarray,
    cam: dict,
    markers: dict,
    threshold: float = 0.02,
    isolation: float = 3.0,
    max_dist: float = 2.0,
    marker_diameter_mm: float | None = None,
    min_area_frac: float = 0.0,
) -> tuple[dict, np.ndarray]:
    """Match truth markers {label: xyz mm} to blobs; keep the isolated ones.

    Returns ({label: (dx, dy) px, blob - projection}, blob table).  A marker counts when
    its nearest blob is within max_dist px and no other blob or projection is within
    ``isolation`` blob diameters of it.  With marker_diameter_mm and min_area_frac > 0,
    blobs smaller than min_area_frac of the expected disc (partly occluded markers) are
    left out too."""
    b = blobs(img, threshold)
    labels = sorted(markers)
    uv, z = project(cam, [markers[k] for k in labels])
    W, H = cam["width"], cam["height"]
    f = cam["K"][0][0] if marker_diameter_mm else 0.0  # only for the disc's expected size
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
        size = max(b[i, 4], f * marker_diameter_mm / depth if marker_diameter_mm else 0.0)
        if near.min() < isolation * size or _crowded(b, i, isolation):
            continue
        if min_area_frac > 0 and marker_diameter_mm:
            expected = np.pi * (0.5 * f * marker_diameter_mm / depth) ** 2
            if b[i, 2] < min_area_frac * expected:
                continue
        errs[lab] = (b[i, 0] - p[0], b[i, 1] - p[1])
    return errs, b


def _crowded(b: np.ndarray, i: int, isolation: float) -> bool:
    """Another blob within ``isolation`` diameters of blob i (plus its own radius)."""
    others = np.delete(b, i, axis=0)
    if not len(others):
        return False
    sep = np.hypot(others[:, 0] - b[i, 0], others[:, 1] - b[i, 1])
    return bool(sep.min() < isolation * b[i, 4] + others[np.argmin(sep), 4] / 2)
