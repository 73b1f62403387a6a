"""Pieces of the probe render (blender/render.py) and of the EXR writer
(blender/exrmeta.py) that need no Cycles: the writer against OpenEXR's reader,
the rectangle cover of a mask, the probe plan's pixel selection."""

import numpy as np
import OpenEXR

from blender import exrmeta
from tests.helpers import blender_module


def test_write_rgb_reads_back_exactly(tmp_path):
    rng = np.random.default_rng(3)
    img = np.zeros((493, 659, 3), np.float32)
    img[100:140, 200:260] = rng.random((40, 60, 3), np.float32)     # one lit area, empty bands elsewhere
    img[492, :] = 0.002
    for k, path in enumerate((tmp_path / "a.exr", tmp_path / "b.exr")):
        exrmeta.write_rgb(str(path), img)
        with OpenEXR.File(str(path), separate_channels=True) as f:
            ch = f.channels()
            assert f.header()["compression"] == OpenEXR.ZIP_COMPRESSION
            back = np.stack([np.asarray(ch[c].pixels) for c in "RGB"], axis=-1)
        assert back.dtype == np.float32 and np.array_equal(back, img)
    assert (tmp_path / "a.exr").read_bytes() == (tmp_path / "b.exr").read_bytes()   # deterministic


def test_cover_rects_and_probe_plan():
    render = blender_module("render")               # needs bpy (the venv's module)
    rng = np.random.default_rng(5)
    mask = np.zeros((120, 200), bool)
    for _ in range(12):
        y, x = rng.integers(5, 110), rng.integers(5, 190)
        mask[y:y + rng.integers(1, 8), x:x + rng.integers(1, 8)] = True
    rects = render.cover_rects(mask)
    cov = np.zeros_like(mask)
    for x0, x1, y0, y1 in rects:
        cov[y0:y1, x0:x1] = True
    assert np.all(cov[mask])                        # every pixel covered
    assert cov.sum() < 0.2 * mask.size              # tight: not one bounding box of everything
    low = np.zeros((120, 200), np.float32)
    low[50, 60] = 0.5                               # one hot pixel in a 4-sample part region
    low[20, 150] = 0.003                            # below PROBE_LEVEL: keeps its 1-sample value
    need = np.zeros((120, 200), np.int32)
    need[10:110, 10:190] = 4
    need[45:56, 55:66] = 32                          # a marker region
    plan = render.probe_plan(low, need)
    got = {}
    for (x0, x1, y0, y1), n, m in plan:
        ys, xs = np.nonzero(m)
        for y, x in zip(ys + y0, xs + x0):
            got[(y, x)] = n
    pad = render.PROBE_PAD_PX
    want = {(y, x): need[y, x] for y in range(50 - pad, 51 + pad) for x in range(60 - pad, 61 + pad)}
    assert got == want                              # the hot pixel's neighbourhood, each at its region's samples
