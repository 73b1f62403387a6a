"""Camera masks: discs (x, y, r in px) per camera around stray light, like Vicon's
auto-mask.  Blobs whose centroid falls inside a disc are dropped.

What a mask means: a mask belongs to a session, the light sources in
the volume while it is made, and is applied to the captures of that session only.

- Manipulator session: the masking capture (``mask``: the manipulator in the
  volume, markers hidden) shows other cameras' strobes and the glints of the
  manipulator's parts; its masks (``build_masks``, RUN/reconstruction/masks.json)
  apply to the manipulator's captures.
- Camera-calibration session: the wand wave and the L-frame are captured
  without the manipulator (a Vicon user calibrates an emptied volume, masking it
  just before the wave).  Its masks come from the wave itself
  (``static_masks``): a blob at the same pixel in most wand frames does not
  move with the wand, so it is stray light (another camera's strobe), which is
  what an auto-mask of the empty volume would hold.  They apply to the wand
  frames and the L-frame capture.  So the camera calibration depends only on the
  calibration renders, never on whether ``reconstruct`` ran first.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from typing import Iterable, Mapping, Sequence

import numpy as np
from scipy.spatial import cKDTree

from prs_mocap.common.io import write_json
from prs_mocap.common.errors import RunFileError

from prs_mocap.reconstruction.blobs import Blobs

__all__ = [
    "CameraMask",
    "build_mask",
    "build_masks",
    "static_mask",
    "static_masks",
    "apply_masks",
    "save_masks",
    "load_masks",
]


@dataclass
class CameraMask:
    """Disc mask of one camera: centres (n, 2) px and radii (n,) px."""

    centers: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    radii: np.ndarray = field(default_factory=lambda: np.zeros(0))

    def contains(self, xy: np.ndarray) -> np.ndarray:
        """Boolean (N,): point inside any disc."""
        xy = np.asarray(xy, float).reshape(-1, 2)
        if self.radii.size == 0 or xy.shape[0] == 0:
            return np.zeros(xy.shape[0], bool)
        d2 = ((xy[:, None, :] - self.centers[None]) ** 2).sum(-1)
        return np.any(d2 <= self.radii[None] ** 2, axis=1)

    def apply(self, blobs: Blobs) -> Blobs:
        """Blobs with centroids outside the mask (count added to rejected['masked'])."""
        inside = self.contains(blobs.xy)
        out = blobs.select(~inside)
        out.rejected["masked"] = out.rejected.get("masked", 0) + int(inside.sum())
        return out

    def raster(self, width: int, height: int) -> np.ndarray:
        """(H, W) bool image of the mask (for display)."""
        yy, xx = np.mgrid[0:height, 0:width]
        return self.contains(np.stack([xx.ravel(), yy.ravel()], 1)).reshape(height, width)


def build_mask(frames_blobs: Iterable[Blobs], dilate_px: float = 3.0) -> CameraMask:
    """Mask of one camera from the blobs of all frames of the masking capture.

    Disc radius = equivalent blob radius sqrt(area / pi) + dilate_px. Every blob,
    valid or not (saturated glints too), is masked.
    """
    c, r = [], []
    for b in frames_blobs:
        if len(b):
            c.append(b.xy)
            r.append(np.sqrt(b.area / np.pi) + dilate_px)
    if not c:
        return CameraMask()
    centers = np.concatenate(c)
    radii = np.concatenate(r)
    # merge near-duplicates from the many frames: keep the largest disc per 0.5 px cell
    key = np.round(centers * 2).astype(np.int64)
    _, first = np.unique(key[:, 0] * 100000 + key[:, 1], return_index=True)
    return CameraMask(centers[first], radii[first])


def build_masks(
    blobs_by_camera: Mapping[str, Iterable[Blobs]], dilate_px: float = 3.0
) -> dict[str, CameraMask]:
    """{camera: [Blobs per frame]} -> {camera: CameraMask}."""
    return {name: build_mask(bl, dilate_px) for name, bl in blobs_by_camera.items()}


def static_mask(
    frames_blobs: Sequence[Blobs | None],
    min_fraction: float = 0.5,
    radius_px: float = 1.0,
    dilate_px: float = 3.0,
) -> CameraMask:
    """Mask of the blobs that stay put through a moving-object capture (one camera).

    frames_blobs: every blob (valid or not) of each frame, None where the camera
    has no image.  A blob is static when blobs within ``radius_px`` of it occur in
    at least ``min_fraction`` of the frames with an image (a moving wand marker
    crosses a given pixel in a few frames at most).  Discs as in build_mask, at
    the mean centroid of each static cluster, radius of its largest blob."""
    frames = [b for b in frames_blobs if b is not None]
    if not frames or not any(len(b) for b in frames):
        return CameraMask()
    xy = np.concatenate([b.xy for b in frames])
    area = np.concatenate([np.asarray(b.area, float) for b in frames])
    frame = np.repeat(np.arange(len(frames)), [len(b) for b in frames])
    near = cKDTree(xy).query_ball_point(xy, radius_px)
    n_frames = np.array([len(np.unique(frame[k])) for k in near])
    static = np.flatnonzero(n_frames >= min_fraction * len(frames))
    centers, radii, taken = [], [], np.zeros(len(xy), bool)
    for i in static[np.argsort(-n_frames[static], kind="stable")]:
        if taken[i]:
            continue
        members = np.asarray(near[i])
        members = members[~taken[members]]
        taken[members] = True
        centers.append(xy[members].mean(0))
        radii.append(np.sqrt(area[members].max() / np.pi) + dilate_px)
    return CameraMask(np.array(centers).reshape(-1, 2), np.array(radii))


def static_masks(
    blobs_by_camera: Mapping[str, Sequence[Blobs | None]], **kw
) -> dict[str, CameraMask]:
    """{camera: [Blobs or None per frame]} -> {camera: static_mask}."""
    return {name: static_mask(bl, **kw) for name, bl in blobs_by_camera.items()}


def apply_masks(blobs: Blobs, camera: str, masks: Mapping[str, CameraMask] | None) -> Blobs:
    """Apply the mask of `camera` if there is one."""
    if not masks or camera not in masks:
        return blobs
    return masks[camera].apply(blobs)


def save_masks(path: str | os.PathLike, masks: Mapping[str, CameraMask]) -> None:
    """JSON {camera: {"centers": [[x, y], ...], "radii": [...]}} (px), atomic write."""
    data = {k: {"centers": m.centers.tolist(), "radii": m.radii.tolist()} for k, m in masks.items()}
    write_json(path, data, indent=None, newline=False)


def load_masks(path: str | os.PathLike) -> dict[str, CameraMask]:
    path = os.fspath(path)
    try:
        with open(path) as fh:
            data = json.load(fh)
        return {
            k: CameraMask(
                np.asarray(v["centers"], float).reshape(-1, 2),
                np.asarray(v["radii"], float).ravel(),
            )
            for k, v in data.items()
        }
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
        raise RunFileError(f"{path}: bad mask file ({exc})") from None
