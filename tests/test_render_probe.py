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


def test_row_bands_cover_the_mask_in_fewer_pixel_samples():
    render = blender_module("render")
    yy, xx = np.mgrid[:15, :15]
    disc = (yy - 7) ** 2 + (xx - 7) ** 2 <= 49     # a marker's hot disc: 1.3x its pixels in its box
    n = 32
    bands = render.row_bands(disc, n, overhead=300)
    cov = np.zeros_like(disc)
    for r0, r1, c0, c1 in bands:
        assert not cov[r0:r1, c0:c1].any()         # the bands do not overlap
        cov[r0:r1, c0:c1] = True
    assert np.all(cov[disc])                       # every pixel of the mask rendered
    cost = n * cov.sum() + 300 * len(bands)
    assert 1 < len(bands) and cost < n * disc.size + 300   # cheaper than the one box
    # a cut that cannot save one call's cost leaves the rectangle whole
    assert render.row_bands(disc, n, overhead=n * disc.size) == [(0, 15, 0, 15)]
    # empty rows between two blobs are not rendered
    two = np.zeros((20, 6), bool)
    two[:3] = two[-3:] = True
    assert render.row_bands(two, 4, overhead=10) == [(0, 3, 0, 6), (17, 20, 0, 6)]
