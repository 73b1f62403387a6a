"""Read float32 OpenEXR renders (RUN/renders/<capture>/<camera>.exr)."""

from __future__ import annotations

import os
import struct
import zlib

import cv2
import numpy as np
import OpenEXR

from prs_mocap.common.atomic import atomic_path
from prs_mocap.common.rundir import RunDir
from prs_mocap.common.errors import MocapError

__all__ = ["ExrError", "read_exr", "read_render", "write_exr"]


class ExrError(MocapError, IOError):
    """A render is missing, corrupt or has no usable channel."""


_MAGIC = b"\x76\x2f\x31\x01"
_LINES = {0: 1, 2: 1, 3: 16}  # NONE, ZIPS, ZIP: scanlines per chunk


def _read_scanline_float(buf: bytes) -> tuple[dict[str, np.ndarray], np.ndarray] | None:
    """({channel: (H, W) float32}, lit (H,) bool) of a single-part scanline OpenEXR file with FLOAT
    channels, NONE/ZIPS/ZIP compression and increasing line order (what every
    render of this project is: render.py's composites and Cycles' full frames),
    decoded with zlib + numpy; None for any other layout and for a file cut short
    or corrupt, so that the caller falls back to the OpenEXR library (and its error
    messages).  Only the byte parsing may fail on a bad file (_header, _unzip);
    an error of the decoding itself is a bug and propagates.
    lit: False on lines known to be all zero (chunks that decode to zero bytes).
    ~10x faster than OpenEXR's Python binding on a mostly black IR image."""
    head = _header(buf)
    if head is None:
        return None
    chans, comp, (x0, y0, x1, y1), offsets = head
    W, H, C = x1 - x0 + 1, y1 - y0 + 1, len(chans)
    lines = _LINES[comp]
    out = np.zeros((C, H, W), np.float32)  # channel planes, so that each is contiguous
    lit = np.zeros(H, bool)  # lines of chunks with a non-zero byte
    for o in offsets:
        if not 0 <= o <= len(buf) - 8:
            return None  # an offset past the end: a truncated file
        y, size = struct.unpack_from("<ii", buf, o)
        y -= y0
        k = min(lines, H - y)
        if not 0 <= y < H or y % lines:
            return None
        want = k * C * W * 4
        data = buf[o + 8 : o + 8 + size]
        if len(data) != size:
            return None  # truncated
        if comp and size < want:
            raw = _unzip(data, want)
            if raw is None:
                return None
        elif size == want:
            raw = np.frombuffer(data, np.uint8)
        else:
            return None
        if raw is _ZERO.get(want) or (len(data) < 2048 and _is_zero(raw, want)):
            continue  # an all-black band: the zeros are there already
        out[:, y : y + k] = raw.view("<f4").reshape(k, C, W).transpose(1, 0, 2)
        lit[y : y + k] = True
    return dict(zip(chans, out)), lit


def _header(buf: bytes) -> tuple[list[str], int, tuple[int, ...], tuple[int, ...]] | None:
    """(channel names, compression, data window, chunk offsets) of a file _read_scanline_float
    takes; None for another layout, and where the bytes end or a field is missing before the
    header does (a file cut short or not an EXR: reading past the end raises IndexError,
    struct.error or ValueError, bytes.index's "not found")."""
    if len(buf) < 8 or buf[:4] != _MAGIC or struct.unpack_from("<I", buf, 4)[0] != 2:
        return None  # flags: tiled, long names, deep or multi-part
    try:
        p, attrs = 8, {}
        while buf[p] != 0:
            e = buf.index(b"\0", p)
            name = buf[p:e].decode("latin-1")
            t = buf.index(b"\0", e + 1)
            n = struct.unpack_from("<i", buf, t + 1)[0]
            attrs[name] = buf[t + 5 : t + 5 + n]
            p = t + 5 + n
        p += 1
        comp = attrs.get("compression", b"")[:1]
        if len(comp) != 1 or comp[0] not in _LINES or attrs.get("lineOrder", b"\0")[:1] != b"\0":
            return None
        chans, q, cl = [], 0, attrs.get("channels", b"\0")
        while cl[q] != 0:
            e = cl.index(b"\0", q)
            ptype, _lin, xs, ys = struct.unpack_from("<iB3xii", cl, e + 1)
            if ptype != 2 or xs != 1 or ys != 1:
                return None
            chans.append(cl[q:e].decode("latin-1"))
            q = e + 17
        window = x0, y0, x1, y1 = struct.unpack("<4i", attrs.get("dataWindow", b""))
        # no more pixels than the file's bytes can hold (zlib inflates at most 1032-fold)
        if not 0 < (x1 - x0 + 1) * (y1 - y0 + 1) * 4 * len(chans) <= 1032 * len(buf):
            return None
        n_chunks = -(-(y1 - y0 + 1) // _LINES[comp[0]])
        offsets = struct.unpack_from("<%dQ" % n_chunks, buf, p)
    except (IndexError, ValueError, struct.error):
        return None
    return chans, comp[0], window, offsets


_ZERO: dict[int, np.ndarray] = {}  # the decoded all-zero band of each size, once seen


def _is_zero(raw: np.ndarray, want: int) -> bool:
    """Whether a small chunk's decoded bytes are all zero (remembered by identity)."""
    if raw.any():
        return False
    if not raw.flags.writeable:  # a cached chunk (_SMALL_CHUNKS): the same object next time
        _ZERO[want] = raw
    return True


_SMALL_CHUNKS: dict[bytes, np.ndarray] = {}  # decoded chunks of a few hundred bytes: black bands


def _unzip(data: bytes, want: int) -> np.ndarray | None:
    """OpenEXR ZIP chunk -> raw bytes (ImfZip: zlib, then the delta predictor
    d[i] = t[i] - t[i-1] + 128 (mod 256) undone, then the even/odd byte halves
    interleaved back); None if it is not zlib data or does not decode to ``want``
    bytes.  An all-black band compresses to the same few hundred bytes every time:
    decoded once."""
    small = len(data) < 2048
    if small and data in _SMALL_CHUNKS:
        return _SMALL_CHUNKS[data]
    try:
        d = np.frombuffer(zlib.decompress(data), np.uint8)
    except zlib.error:  # a corrupt chunk
        return None
    if d.size != want:
        return None
    # t[i] = sum_{j <= i} d[j] - 128 i (mod 256); OpenCV's integral image is ~3x
    # faster than numpy's uint8 cumsum, and exact (int32 sums < 2^31 for any chunk)
    t = cv2.integral(d.reshape(1, -1))[1, 1:].astype(np.uint8)
    t[1::2] -= np.uint8(128)  # the sum of i 128s is 128 (i odd) or 0 (i even), mod 256
    raw = np.empty(want, np.uint8)
    h = (want + 1) // 2
    raw[0::2], raw[1::2] = t[:h], t[h:]
    if small:
        raw.setflags(write=False)
        if len(_SMALL_CHUNKS) < 64:
            _SMALL_CHUNKS[data] = raw
    return raw


def _channels(path: str, label: str) -> tuple[dict[str, np.ndarray], np.ndarray | None]:
    """The channels and the lines known to hold a non-zero pixel (None: not known); a file
    that cannot be read or decoded is an ExrError naming it (``label``)."""
    try:
        with open(path, "rb") as f:
            fast = _read_scanline_float(f.read())
    except OSError as exc:
        raise ExrError(f"{label}: cannot read EXR ({exc.strerror})") from None
    if fast is not None:
        return fast
    try:
        with OpenEXR.File(path, separate_channels=True) as f:
            return {k: np.asarray(v.pixels) for k, v in f.channels().items()}, None
    except (RuntimeError, ValueError, OSError) as exc:  # the library's errors on a bad file
        raise ExrError(f"{label}: cannot read EXR ({exc})") from None


def read_exr(path: str | os.PathLike, what: str | None = None) -> np.ndarray:
    """Read an EXR into a (H, W) float32 radiance image.

    Takes channel Y if present, else the mean of R, G, B (else the single channel).
    `what` (e.g. "capture 'phase1.1' camera 'cam3'") is put into error messages.
    """
    path = os.fspath(path)
    label = f"{what} ({path})" if what else path
    if not os.path.isfile(path):
        raise ExrError(f"{label}: render file not found")
    ch, lit = _channels(path, label)
    if "Y" in ch:
        img = ch["Y"].astype(np.float32)
    elif all(k in ch for k in ("R", "G", "B")) and lit is not None and ch["R"].ndim == 2:
        # elementwise, so only the lit lines (the others are 0 + 0 + 0 = 0): the same image
        img = np.zeros(ch["R"].shape, np.float32)
        img[lit] = (ch["R"][lit] + ch["G"][lit] + ch["B"][lit]) / np.float32(3.0)
        if not np.all(np.isfinite(img[lit])):
            raise ExrError(f"{label}: contains non-finite pixels")
        return img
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
    with (
        atomic_path(path, suffix=".exr") as tmp,
        OpenEXR.File(header, {channel: np.ascontiguousarray(image, dtype=np.float32)}) as f,
    ):
        f.write(str(tmp))
