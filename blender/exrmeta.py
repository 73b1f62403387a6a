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
        n = struct.unpack("<i", buf[p:p + 4])[0]
        p += 4 + n
        if drop(name):
            removed.append(name)
        else:
            kept.append(buf[start:p])
    p += 1                                   # header terminator
    if not removed:
        return removed
    table = p
    first = struct.unpack("<Q", buf[table:table + 8])[0]
    count = (first - table) // 8
    if count <= 0 or (first - table) % 8:
        raise ValueError("%s: unexpected chunk offset table" % path)
    offsets = struct.unpack("<%dQ" % count, buf[table:table + 8 * count])
    header = b"".join(kept) + b"\0"
    delta = table - len(header)
    out = header + struct.pack("<%dQ" % count, *(o - delta for o in offsets)) + buf[table + 8 * count:]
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
        n = struct.unpack("<i", buf[p:p + 4])[0]
        attrs[name] = buf[p + 4:p + 4 + n]
        p += 4 + n
    p += 1
    if attrs.get("compression") != b"\0":
        raise ValueError("%s: compressed EXR (expected NONE)" % path)
    x0, y0, x1, y1 = struct.unpack("<4i", attrs["dataWindow"])
    w, h = x1 - x0 + 1, y1 - y0 + 1
    chans, q, cl = [], 0, attrs["channels"]
    while cl[q] != 0:
        cname, q = _cstr(cl, q)
        ptype = struct.unpack("<i", cl[q:q + 4])[0]
        if ptype != 2:
            raise ValueError("%s: channel %s is not FLOAT" % (path, cname))
        q += 16
        chans.append(cname)
    offsets = struct.unpack("<%dQ" % h, buf[p:p + 8 * h])
    out = np.empty((h, len(chans), w), np.float32)
    for k, o in enumerate(offsets):       # one scanline per chunk: y, size, then channel by channel
        y = struct.unpack("<i", buf[o:o + 4])[0] - y0
        out[y] = np.frombuffer(buf, np.float32, len(chans) * w, o + 8).reshape(len(chans), w)
    return {c: out[:, i] for i, c in enumerate(chans)}
