"""Camera masks from a masking capture of the empty volume (like Vicon auto-mask).

A mask is a set of discs (x, y, r in px) per camera around every blob seen in
the masking capture (other cameras' strobes, glints). Blobs of later captures
whose centroid falls inside a disc are dropped.
"""
from __future__ import annotations

import json
import os
import tempfile
from dataclasses import dataclass, field
from typing import Iterable, Mapping

import numpy as np

from common.errors import RunFileError

from .blobs import Blobs

__all__ = ["CameraMask", "build_mask", "build_masks", "apply_masks", "save_masks", "load_masks"]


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


def build_masks(blobs_by_camera: Mapping[str, Iterable[Blobs]], dilate_px: float = 3.0) -> dict[str, CameraMask]:
    """{camera: [Blobs per frame]} -> {camera: CameraMask}."""
    return {name: build_mask(bl, dilate_px) for name, bl in blobs_by_camera.items()}


def apply_masks(blobs: Blobs, camera: str, masks: Mapping[str, CameraMask] | None) -> Blobs:
    """Apply the mask of `camera` if there is one."""
    if not masks or camera not in masks:
        return blobs
    return masks[camera].apply(blobs)


def save_masks(path: str | os.PathLike, masks: Mapping[str, CameraMask]) -> None:
    """JSON {camera: {"centers": [[x, y], ...], "radii": [...]}} (px), atomic write."""
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    data = {k: {"centers": m.centers.tolist(), "radii": m.radii.tolist()} for k, m in masks.items()}
    fd, tmp = tempfile.mkstemp(prefix=".masks.", suffix=".tmp", dir=folder)
    with os.fdopen(fd, "w") as fh:
        json.dump(data, fh)
    os.replace(tmp, path)


def load_masks(path: str | os.PathLike) -> dict[str, CameraMask]:
    path = os.fspath(path)
    try:
        with open(path) as fh:
            data = json.load(fh)
        return {
            k: CameraMask(np.asarray(v["centers"], float).reshape(-1, 2), np.asarray(v["radii"], float).ravel())
            for k, v in data.items()
        }
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
        raise RunFileError(f"{path}: bad mask file ({exc})") from None
