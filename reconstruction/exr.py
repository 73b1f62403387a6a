"""Read float32 OpenEXR renders (RUN/renders/<capture>/<camera>.exr)."""
from __future__ import annotations

import os

import numpy as np
import OpenEXR

from common.atomic import atomic_path
from common.rundir import RunDir
from common.errors import MocapError

__all__ = ["ExrError", "read_exr", "read_render", "write_exr"]


class ExrError(MocapError, IOError):
    """A render is missing, corrupt or has no usable channel."""


def read_exr(path: str | os.PathLike, what: str | None = None) -> np.ndarray:
    """Read an EXR into a (H, W) float32 radiance image.

    Takes channel Y if present, else the mean of R, G, B (else the single channel).
    `what` (e.g. "capture 'phase1.1' camera 'cam3'") is put into error messages.
    """
    path = os.fspath(path)
    label = f"{what} ({path})" if what else path
    if not os.path.isfile(path):
        raise ExrError(f"{label}: render file not found")
    try:
        with OpenEXR.File(path, separate_channels=True) as f:
            ch = {k: np.asarray(v.pixels) for k, v in f.channels().items()}
    except Exception as exc:  # OpenEXR raises RuntimeError on bad data
        raise ExrError(f"{label}: cannot read EXR ({exc})") from None
    if "Y" in ch:
        img = ch["Y"].astype(np.float32)
    elif all(k in ch for k in ("R", "G", "B")):
        img = (ch["R"].astype(np.float32) + ch["G"] + ch["B"]) / np.float32(3.0)
    elif len(ch) == 1:
        img = next(iter(ch.values())).astype(np.float32)
    else:
        raise ExrError(f"{label}: no Y or R,G,B channel (found {sorted(ch)})")
    if img.ndim != 2:
        raise ExrError(f"{label}: expected a 2D channel, got shape {img.shape}")
    if not np.all(np.isfinite(img)):
        raise ExrError(f"{label}: contains non-finite pixels")
    return np.ascontiguousarray(img, dtype=np.float32)


def read_render(run_dir: str | os.PathLike, capture: str, camera: str) -> np.ndarray:
    """Read RUN/renders/<capture>/<camera>.exr as (H, W) float32."""
    path = os.fspath(RunDir(run_dir).render(capture, camera))
    return read_exr(path, what=f"capture {capture!r} camera {camera!r}")


def write_exr(path: str | os.PathLike, image: np.ndarray, channel: str = "Y") -> None:
    """Write a (H, W) float32 image as a single-channel EXR (tests, tools). Atomic."""
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    with atomic_path(path, suffix=".exr") as tmp, \
            OpenEXR.File(header, {channel: np.ascontiguousarray(image, dtype=np.float32)}) as f:
        f.write(str(tmp))
