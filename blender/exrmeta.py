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
