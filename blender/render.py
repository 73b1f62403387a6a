"""Cycles settings for the IR look and the per-image render loop.

Deterministic: Cycles CPU, fixed samples, no adaptive sampling, no denoising,
seed = (job seed + crc32("<capture>/<camera>")) mod 2**31, no metadata stamps and
Cycles' render-time header fields stripped (exrmeta.py), so re-rendering an image
gives the same bytes. EXR: float32, RGB (R = G = B), ZIP, full 659 x 493 even
when only some regions are rendered (cropped renders composited; the rest is
exactly 0). A composited image is written by exrmeta.write_rgb, so its header
lacks Blender's and Cycles' attributes (software, sample count).
"""

import os
import sys
import time
import zlib

import bpy
import numpy as np

import ir_cameras
import exrmeta
from job import DEFAULT_DARK_RADIANCE


def image_seed(job_seed, capture_id, camera):
    return (int(job_seed) + zlib.crc32(("%s/%s" % (capture_id, camera)).encode("utf-8"))) % (2**31)


def _set(obj, attr, value):
    if hasattr(obj, attr):
        try:
            setattr(obj, attr, value)
        except (TypeError, ValueError, AttributeError):
            pass


def configure(scene, job):
    r = scene.render
    r.engine = "CYCLES"
    W, H = job["resolution"]
    r.resolution_x, r.resolution_y = W, H
    r.resolution_percentage = 100
    r.pixel_aspect_x = r.pixel_aspect_y = 1.0
    r.use_border = False
    r.use_motion_blur = False
    r.film_transparent = False
    _set(r, "use_persistent_data", True)
    _set(r, "threads_mode", "AUTO")
    r.use_file_extension = False
    _set(r, "use_stamp", False)
    _set(r, "use_stamp_note", False)
    for attr in dir(r):
        if attr.startswith("use_stamp"):
            _set(r, attr, False)
    _set(r, "use_compositing", False)
    _set(r, "use_sequencer", False)
    _set(r, "dither_intensity", 0.0)

    cy = scene.cycles
    _set(cy, "device", "CPU")
    _set(cy, "feature_set", "SUPPORTED")
    cy.samples = job["samples"]
    _set(cy, "use_adaptive_sampling", False)
    _set(cy, "use_denoising", False)
    _set(cy, "use_animated_seed", False)
    _set(cy, "time_limit", 0.0)
    _set(cy, "pixel_filter_type", "GAUSSIAN")
    _set(cy, "filter_width", 1.5)
    cy.max_bounces = 0
    _set(cy, "diffuse_bounces", 0)
    _set(cy, "glossy_bounces", 0)
    _set(cy, "transmission_bounces", 0)
    _set(cy, "volume_bounces", 0)
    _set(cy, "transparent_max_bounces", 0)
    _set(cy, "caustics_reflective", False)
    _set(cy, "caustics_refractive", False)
    _set(cy, "sample_clamp_direct", 0.0)
    _set(cy, "sample_clamp_indirect", 0.0)
    _set(cy, "use_light_tree", False)
    _set(cy, "use_auto_tile", False)
    vl = bpy.context.view_layer
    if hasattr(vl, "cycles"):
        _set(vl.cycles, "denoising_store_passes", False)
        _set(vl.cycles, "use_denoising", False)

    vs = scene.view_settings
    _set(scene.display_settings, "display_device", "sRGB")
    vs.view_transform = "Standard"
    vs.look = "None"
    vs.exposure = 0.0
    vs.gamma = 1.0
    _set(vs, "use_curve_mapping", False)

    im = r.image_settings
    _set(im, "media_type", "IMAGE")
    im.file_format = "OPEN_EXR"
    im.color_mode = "RGB"
    im.color_depth = "32"
    _set(im, "exr_codec", "ZIP")
    _set(im, "use_preview", False)
    _set(im, "color_management", "FOLLOW_SCENE")


def render_one(scene, out_path):
    """Render the current scene state to out_path atomically (tmp in same folder + os.replace)."""
    tmp = _tmp_path(out_path)
    scene.render.filepath = tmp
    try:
        bpy.ops.render.render(write_still=True)
        if not os.path.exists(tmp):
            raise RuntimeError("Blender did not write %s" % tmp)
        exrmeta.strip_volatile(tmp)
        os.replace(tmp, out_path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def _tmp_path(out_path, tag=""):
    d = os.path.dirname(out_path)
    return os.path.join(d, ".%s%s.tmp%d.exr" % (os.path.basename(out_path), tag, os.getpid()))


# The probe (render_regions, probe=True). The world is black and a pixel
# matters only where its radiance can reach the sensor's simulation floor:
# 0.0083 (1 e- mean at 120 e-/unit, 4 read-noise sigmas under the 10 e- floor of
# reconstruction/sensor.py support); IR-dark parts are ~0.002, marker discs,
# glints and strobe rings 0.1-2. So the regions are first rendered at 1 sample;
# the pixels above half that floor, grown by PROBE_PAD_PX, are rendered again at
# their region's samples, in tight rectangles (bit for bit the pixels of the
# plain region render: Cycles seeds each pixel from its coordinates and sample
# index), and every other pixel keeps its 1-sample value (< PROBE_LEVEL).
PROBE_LEVEL = DEFAULT_DARK_RADIANCE  # the job's dark_radiance
PROBE_PAD_PX = 3  # 1-sample pixels can miss the rim that the filter (1.5 px) and more samples reach
# Cost of one extra Cycles call (render and crop read-back, ~6 ms CPU) in
# pixel-samples of the manipulator scene (~0.37 us CPU each: its parts region
# at 1 and 4 samples, small regions at 1 and 32 samples, in one process).
PROBE_OVERHEAD_PIXEL_SAMPLES = 16000
# The same cost for cutting one rectangle of the probe's second pass into row
# bands (row_bands): a one-thread crop around the markers costs 2-3 ms CPU per call
# and 0.9-1.1 us per pixel-sample at 32 samples (2000-3000 pixel-samples a call),
# 4-5 ms and 0.6-0.8 us at 4 (6000-7000), in as_built_mini's manipulator captures
# (benchmarks/bench_render_cpu.py fit STUDY/draw-0/jobs/study_manipulator_000.json).
BAND_OVERHEAD_PIXEL_SAMPLES = 4000


def _render_crop(scene, rect, n, out_path, tag, parts):
    """Render rect = (x0, x1, y0, y1) cropped at n samples; returns (h, w, 4)
    float32 RGBA, rows from the bottom (Blender's raster). The crop goes through
    an uncompressed EXR read with numpy (no ZIP, no header rewrite, no Blender
    image: ~6 ms less per region)."""
    part = _tmp_path(out_path, tag)
    parts.append(part)
    scene.cycles.samples = n
    ir_cameras.set_border(
        scene, rect, scene.render.resolution_x, scene.render.resolution_y, crop=True
    )
    im = scene.render.image_settings
    codec = im.exr_codec
    im.exr_codec = "NONE"
    try:
        scene.render.filepath = part
        bpy.ops.render.render(write_still=True)
    finally:
        im.exr_codec = codec
    ch = exrmeta.read_uncompressed(part)
    os.remove(part)
    x0, x1, y0, y1 = rect
    if ch["R"].shape != (y1 - y0, x1 - x0):
        raise RuntimeError(
            "region %r of %s rendered as %r pixels" % (rect, out_path, ch["R"].shape[::-1])
        )
    rgba = np.stack(
        [ch["R"], ch["G"], ch["B"], ch["A"] if "A" in ch else np.ones_like(ch["R"])], axis=-1
    )
    return rgba[::-1]


def grow(mask, pad):
    """Binary dilation of a (h, w) bool mask by a (2 pad + 1)^2 square."""
    out = mask.copy()
    for d in range(1, pad + 1):
        out[d:] |= mask[:-d]
        out[:-d] |= mask[d:]
    m = out.copy()
    for d in range(1, pad + 1):
        out[:, d:] |= m[:, :-d]
        out[:, :-d] |= m[:, d:]
    return out


def cover_rects(mask):
    """Rectangles (x0, x1, y0, y1) (exclusive ends) covering every True pixel of
    a (h, w) mask: recursive cuts along empty rows and columns (an XY cut), each
    leaf shrunk to the bounding box of its pixels."""
    out = []
    stack = [(0, mask.shape[1], 0, mask.shape[0])]
    while stack:
        x0, x1, y0, y1 = stack.pop()
        sub = mask[y0:y1, x0:x1]
        cols = np.flatnonzero(sub.any(0))
        if cols.size == 0:
            continue
        rows = np.flatnonzero(sub.any(1))
        x0, x1, y0, y1 = x0 + cols[0], x0 + cols[-1] + 1, y0 + rows[0], y0 + rows[-1] + 1
        gc = np.flatnonzero(np.diff(cols) > 1)
        gr = np.flatnonzero(np.diff(rows) > 1)
        if gc.size:
            edges = [x0] + [x0 - cols[0] + cols[g] + 1 for g in gc] + [x1]
            stack += [(a, b, y0, y1) for a, b in zip(edges[:-1], edges[1:])]
        elif gr.size:
            edges = [y0] + [y0 - rows[0] + rows[g] + 1 for g in gr] + [y1]
            stack += [(x0, x1, a, b) for a, b in zip(edges[:-1], edges[1:])]
        else:
            out.append((int(x0), int(x1), int(y0), int(y1)))
    return out


def _edge_rects(m):
    """cover_rects of a mask that is True only on the frame's edge, strip by strip."""
    H, W = m.shape
    return (
        [(x0, x1, 0, 1) for x0, x1, _a, _b in cover_rects(m[:1])]
        + [(x0, x1, H - 1, H) for x0, x1, _a, _b in cover_rects(m[-1:])]
        + [(0, 1, y0, y1) for _a, _b, y0, y1 in cover_rects(m[:, :1])]
        + [(W - 1, W, y0, y1) for _a, _b, y0, y1 in cover_rects(m[:, -1:])]
    )


def row_bands(mask, n, overhead=BAND_OVERHEAD_PIXEL_SAMPLES):
    """The rectangle of a (h, w) bool mask cut into bands of whole rows, each shrunk to
    its pixels' bounding box, so that n * (rendered pixels) + overhead * (bands) is
    least (dynamic programming over the cut rows): [(r0, r1, c0, c1)] in mask
    coordinates (exclusive ends), top to bottom.  A round blob's bounding box
    renders ~1.3 its pixels; a few bands come closer."""
    h = mask.shape[0]
    if n * (mask.size - np.count_nonzero(mask)) <= overhead:
        return [(0, h, 0, mask.shape[1])]  # no cut can save more than one call costs
    rows = mask.any(1)
    big = mask.shape[1] + 1
    lo = np.where(rows, mask.argmax(1), big)
    hi = np.where(rows, mask.shape[1] - mask[:, ::-1].argmax(1), -1)
    best = np.zeros(h + 1)
    back = np.zeros(h + 1, np.int64)
    for j in range(1, h + 1):
        # a last band of rows i..j-1, for every i < j: its columns span min lo .. max hi
        a = np.minimum.accumulate(lo[j - 1 :: -1])
        b = np.maximum.accumulate(hi[j - 1 :: -1])
        span = np.maximum(b - a, 0)
        band = np.where(b >= 0, overhead + n * span * np.arange(1, j + 1), 0.0)
        total = best[j - 1 :: -1] + band
        k = int(np.argmin(total))  # the first minimum: the longest such band
        best[j], back[j] = total[k], j - 1 - k
    out = []
    j = h
    while j > 0:
        i = int(back[j])
        ys = np.flatnonzero(rows[i:j])
        if ys.size:
            r0, r1 = i + int(ys[0]), i + int(ys[-1]) + 1
            out.append((r0, r1, int(lo[i:j].min()), int(hi[i:j].max())))
        j = i
    return out[::-1]


def probe_plan(
    low, need, level=PROBE_LEVEL, pad=PROBE_PAD_PX, overhead=PROBE_OVERHEAD_PIXEL_SAMPLES
):
    """[(rect, n, mask)] to render after the 1-sample probe: for each sample
    count n > 1 of `need` ((H, W) int, the samples each pixel's region asks for),
    rectangles covering the pixels of that count within `pad` of a probe pixel
    above `level` (`low`: (H, W) 1-sample radiance) or on the frame's edge; mask (h, w)
    bool marks the rectangle's pixels that take its value (the others keep theirs).
    Each merged rectangle is cut into row bands (row_bands) where that renders fewer
    pixel-samples than the extra calls cost."""
    hot = grow(low > level, pad)
    # the frame's edge pixels: Cycles' filter gives them stray bright samples
    # (0.009 among 0.002 on the bottom row of the default scene at 4 samples)
    # that a 1-sample probe does not show; covered on their own (as part of the
    # mask they would join every row and column and defeat the cuts)
    edge = np.ones_like(hot)
    edge[1:-1, 1:-1] = False
    out = []
    for n in (
        int(v) for v in np.flatnonzero(np.bincount(need.ravel())) if v > 1
    ):  # the counts present, ascending
        sel = hot & (need == n) & ~edge
        rects = cover_rects(sel) + _edge_rects(edge & (need == n))
        sel |= edge & (need == n)
        rects = ir_cameras.merge_rects(rects, overhead / n) if rects else []
        for x0, x1, y0, y1 in rects:
            for r0, r1, c0, c1 in row_bands(sel[y0:y1, x0:x1], n):
                rect = (x0 + c0, x0 + c1, y0 + r0, y0 + r1)
                out.append((rect, n, sel[rect[2] : rect[3], rect[0] : rect[1]]))
    return out


def _area(rect):
    return (rect[1] - rect[0]) * (rect[3] - rect[2])


def render_regions(scene, regions, out_path, W, H, probe=False, level=PROBE_LEVEL):
    """Render the regions of ir_cameras.render_regions (None: full frame, []: nothing
    in view: a black image) into one full-size EXR at out_path, atomically.

    Each region is rendered on its own, with its samples, and copied into the
    image in order (marker regions last, over the parts they overlap). A region
    render is exactly 0 outside its border and every pixel's value depends only
    on its own samples, so with equal samples the result equals one render of
    the whole frame, bit for bit (tests/test_blender_render.py).

    probe: every region is rendered at 1 sample first (a region inside an earlier
    one is not rendered again), then only the pixels near the ones above
    level (the job's dark_radiance) at their region's samples (probe_plan); those pixels equal the
    plain region render bit for bit, the others keep their 1-sample value. Only
    where that saves more than the extra Cycles calls cost (not a small wand).
    """
    cy = scene.cycles
    full = cy.samples
    if regions is None:  # one full-frame render, written by Cycles
        ir_cameras.set_border(scene, None, W, H)
        render_one(scene, out_path)
        return
    # probing pays when it saves more pixel-samples than the few extra Cycles calls cost
    probe = bool(
        probe and sum(_area(r) * (n - 1) for r, n in regions) > 3 * PROBE_OVERHEAD_PIXEL_SAMPLES
    )
    parts = []
    acc = np.zeros((H, W, 4), dtype=np.float32)
    try:
        if probe:
            need = np.zeros((H, W), np.int32)
            done = []
            for k, (rect, n) in enumerate(regions):
                x0, x1, y0, y1 = rect
                need[y0:y1, x0:x1] = n  # later regions win, as in the plain composite
                if any(a0 <= x0 and x1 <= a1 and b0 <= y0 and y1 <= b1 for a0, a1, b0, b1 in done):
                    continue
                acc[y0:y1, x0:x1] = _render_crop(scene, rect, 1, out_path, ".p%d" % k, parts)
                done.append(rect)
            for k, (rect, n, m) in enumerate(probe_plan(acc[..., 0], need, level=level)):
                x0, x1, y0, y1 = rect
                acc[y0:y1, x0:x1][m] = _render_crop(scene, rect, n, out_path, ".r%d" % k, parts)[m]
        else:
            for k, (rect, n) in enumerate(regions):
                x0, x1, y0, y1 = rect
                acc[y0:y1, x0:x1] = _render_crop(scene, rect, n, out_path, ".r%d" % k, parts)
        # written here rather than through a Blender image (~16 ms less per image)
        tmp = _tmp_path(out_path)
        parts.append(tmp)
        rows = np.zeros(H, bool)  # raster rows a region rendered; all others are 0
        for (x0, x1, y0, y1), *_ in regions:
            rows[y0:y1] = True
        exrmeta.write_rgb(tmp, acc[::-1, :, :3], rows=rows[::-1])
        os.replace(tmp, out_path)
    finally:
        cy.samples = full
        for p in parts:
            if os.path.exists(p):
                os.remove(p)


def log(msg):
    sys.stdout.write(msg + "\n")
    sys.stdout.flush()


def timed(fn, *a):
    t0 = time.perf_counter()
    fn(*a)
    return time.perf_counter() - t0
