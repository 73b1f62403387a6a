"""Remove run-dependent header attributes from a single-part scanline/tiled OpenEXR file.

Cycles stamps its render and synchronisation times into the EXR header
(``cycles.<layer>.render_time`` ...); those differ between runs and would make
re-rendered images differ byte-wise. This rewrites the header without them and
shifts the chunk offset table accordingly (stdlib only).
"""

import struct

MAGIC = b"\x76\x2f\x31\x01"
MULTIPART = 0x1000
DEEP = 0x800


def volatile(name):
    return name.endswith("_time") or name in ("Date", "RenderTime", "Time")


def _cstr(buf, p):
    e = buf.index(b"\0", p)
    return buf[p:e].decode("latin-1"), e + 1


def strip_volatile(path, drop=volatile):
    """Rewrite path in place (same file) without the attributes drop(name) selects.
    Returns the list of removed names."""
    with open(path, "rb") as f:
        buf = f.read()
    if buf[:4] != MAGIC:
        raise ValueError("%s: not an OpenEXR file" % path)
    flags = struct.unpack("<I", buf[4:8])[0]
    if flags & (MULTIPART | DEEP):
        raise ValueError("%s: multi-part/deep EXR not supported" % path)
    p = 8
    kept, removed = [buf[:8]], []
    while buf[p] != 0:
        start = p
        name, p = _cstr(buf, p)
        _typ, p = _cstr(buf, p)
        n = struct.unpack("<i", buf[p : p + 4])[0]
        p += 4 + n
        if drop(name):
            removed.append(name)
        else:
            kept.append(buf[start:p])
    p += 1  # header terminator
    if not removed:
        return removed
    table = p
    first = struct.unpack("<Q", buf[table : table + 8])[0]
    count = (first - table) // 8
    if count <= 0 or (first - table) % 8:
        raise ValueError("%s: unexpected chunk offset table" % path)
    offsets = struct.unpack("<%dQ" % count, buf[table : table + 8 * count])
    header = b"".join(kept) + b"\0"
    delta = table - len(header)
    out = (
        header
        + struct.pack("<%dQ" % count, *(o - delta for o in offsets))
        + buf[table + 8 * count :]
    )
    with open(path, "wb") as f:
        f.write(out)
    return removed


def read_uncompressed(path):
    """Pixels of a single-part, uncompressed (NONE), FLOAT scanline OpenEXR file
    as {channel: (h, w) float32}, rows from the top of the image (stdlib + numpy).
    For the cropped region renders of render.py: cheaper than loading them as
    Blender images."""
    import numpy as np

    with open(path, "rb") as f:
        buf = f.read()
    if buf[:4] != MAGIC or struct.unpack("<I", buf[4:8])[0] & (MULTIPART | DEEP | 0x200):
        raise ValueError("%s: not a single-part scanline OpenEXR file" % path)
    p, attrs = 8, {}
    while buf[p] != 0:
        name, p = _cstr(buf, p)
        _typ, p = _cstr(buf, p)
        n = struct.unpack("<i", buf[p : p + 4])[0]
        attrs[name] = buf[p + 4 : p + 4 + n]
        p += 4 + n
    p += 1
    if attrs.get("compression") != b"\0":
        raise ValueError("%s: compressed EXR (expected NONE)" % path)
    x0, y0, x1, y1 = struct.unpack("<4i", attrs["dataWindow"])
    w, h = x1 - x0 + 1, y1 - y0 + 1
    chans, q, cl = [], 0, attrs["channels"]
    while cl[q] != 0:
        cname, q = _cstr(cl, q)
        ptype = struct.unpack("<i", cl[q : q + 4])[0]
        if ptype != 2:
            raise ValueError("%s: channel %s is not FLOAT" % (path, cname))
        q += 16
        chans.append(cname)
    offsets = struct.unpack("<%dQ" % h, buf[p : p + 8 * h])
    out = np.empty((h, len(chans), w), np.float32)
    for k, o in enumerate(offsets):  # one scanline per chunk: y, size, then channel by channel
        y = struct.unpack("<i", buf[o : o + 4])[0] - y0
        out[y] = np.frombuffer(buf, np.float32, len(chans) * w, o + 8).reshape(len(chans), w)
    return {c: out[:, i] for i, c in enumerate(chans)}


def _attr(name, typ, value):
    return name.encode() + b"\0" + typ.encode() + b"\0" + struct.pack("<i", len(value)) + value


_ZERO_CHUNKS = {}


def _zip_chunk(raw, zero=None):
    """OpenEXR ZIP compression of one chunk's bytes (uint8 array; ImfZip: even/odd
    byte split, delta predictor, zlib), stored raw when that is not smaller. An
    all-zero chunk (most of an IR image) is compressed once per size; ``zero``:
    whether raw is all zero, when the caller knows (None: look)."""
    import zlib
    import numpy as np

    zero = (not raw.any()) if zero is None else zero
    if zero and raw.size in _ZERO_CHUNKS:
        return _ZERO_CHUNKS[raw.size]
    t = np.concatenate([raw[0::2], raw[1::2]])
    d = t.copy()
    d[1:] = t[1:] - t[:-1] + np.uint8(128)  # uint8 arithmetic wraps mod 256, as ImfZip's & 0xff
    # level 1: ~3.5x faster than 4 on a lit band (0.24 against 0.83 ms), ~2x the bytes of
    # a mostly black chunk (1 kB); the pixels are the same, the analysis reads pixels
    z = zlib.compress(d.tobytes(), 1)
    out = z if len(z) < raw.size else raw.tobytes()
    if zero:
        _ZERO_CHUNKS[raw.size] = out
    return out


def write_rgb(path, rgb, rows=None):
    """Write (H, W, 3) float32 R, G, B (rows from the top) as a single-part ZIP
    scanline OpenEXR file (channels B, G, R, FLOAT; the layout Blender writes),
    stdlib + numpy. Deterministic bytes for equal pixels. ``rows``: optional (H,)
    bools, False on lines known to be all zero (saves looking at every pixel)."""
    import numpy as np

    rgb = np.asarray(rgb)
    if rgb.dtype != np.dtype("<f4"):
        rgb = rgb.astype("<f4")
    H, W, _ = rgb.shape
    ch = (
        b"".join(c + b"\0" + struct.pack("<iB3xii", 2, 0, 1, 1) for c in (b"B", b"G", b"R")) + b"\0"
    )
    win = struct.pack("<4i", 0, 0, W - 1, H - 1)
    header = (
        MAGIC
        + struct.pack("<I", 2)
        + _attr("channels", "chlist", ch)
        + _attr("compression", "compression", b"\x03")
        + _attr("dataWindow", "box2i", win)
        + _attr("displayWindow", "box2i", win)
        + _attr("lineOrder", "lineOrder", b"\0")
        + _attr("pixelAspectRatio", "float", struct.pack("<f", 1.0))
        + _attr("screenWindowCenter", "v2f", struct.pack("<2f", 0.0, 0.0))
        + _attr("screenWindowWidth", "float", struct.pack("<f", 1.0))
        + b"\0"
    )
    # lines with a non-zero bit (-0.0 included): an IR image is black but for a few
    # bands, so only their chunks are laid out per line as B, G, R and compressed
    if rows is None:
        bits = (
            rgb.view(np.uint32)
            if rgb.strides[-1] == 4
            else np.ascontiguousarray(rgb).view(np.uint32)
        )
        lit = (bits != 0).any(axis=(1, 2))
    else:
        lit = np.asarray(rows, bool)
    chunks = []
    for y in range(0, H, 16):
        if lit[y : y + 16].any():
            raw = (
                np.ascontiguousarray(rgb[y : y + 16, :, ::-1].transpose(0, 2, 1))
                .view(np.uint8)
                .reshape(-1)
            )
            data = _zip_chunk(raw, zero=False)
        else:
            n = min(16, H - y) * 3 * W * 4
            data = _ZERO_CHUNKS.get(n) or _zip_chunk(np.zeros(n, np.uint8), zero=True)
        chunks.append(struct.pack("<ii", y, len(data)) + data)
    pos = len(header) + 8 * len(chunks)
    offsets = []
    for c in chunks:
        offsets.append(pos)
        pos += len(c)
    with open(path, "wb") as f:
        f.write(header + struct.pack("<%dQ" % len(chunks), *offsets) + b"".join(chunks))
