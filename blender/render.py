"""Cycles settings for the IR look and the per-image render loop.

Deterministic: Cycles CPU, fixed samples, no adaptive sampling, no denoising,
seed = (job seed + crc32("<capture>/<camera>")) mod 2**31, no metadata stamps and
Cycles' render-time header fields stripped (exrmeta.py), so re-rendering an image
gives the same bytes. EXR: float32, RGB (R = G = B), ZIP, full 659 x 493 even
when only some regions are rendered (cropped renders composited; the rest is
exactly 0). A composited image is written through a Blender image
(``save_render``), so its header lacks Cycles' sample-count attribute.
"""

import os
import sys
import time
import zlib

import bpy
import numpy as np

import cameras
import exrmeta


def image_seed(job_seed, capture_id, camera):
    return (int(job_seed) + zlib.crc32(("%s/%s" % (capture_id, camera)).encode("utf-8"))) % (2 ** 31)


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


def render_regions(scene, regions, out_path, W, H):
    """Render the regions of cameras.render_regions (None: full frame, []: nothing
    in view) into one full-size EXR at out_path, atomically.

    Each region is rendered on its own, with its samples, and copied into the
    image in order (marker regions last, over the parts they overlap). A region
    render is exactly 0 outside its border and every pixel's value depends only
    on its own samples, so with equal samples the result equals one render of
    the whole frame, bit for bit (tests/test_blender_render.py).
    """
    cy = scene.cycles
    full = cy.samples
    if regions is None:
        regions = [(None, full)]
    elif not regions:
        regions = [((0, 1, 0, 1), full)]     # nothing in view: one black pixel keeps the file whole
    if len(regions) == 1:
        (rect, n), = regions
        cy.samples = n
        cameras.set_border(scene, rect, W, H)
        try:
            render_one(scene, out_path)
        finally:
            cy.samples = full
        return
    parts = []
    acc = np.zeros((H, W, 4), dtype=np.float32)
    try:
        for k, (rect, n) in enumerate(regions):
            part = _tmp_path(out_path, ".r%d" % k)
            parts.append(part)
            cy.samples = n
            cameras.set_border(scene, rect, W, H, crop=True)
            render_one(scene, part)
            x0, x1, y0, y1 = rect
            img = bpy.data.images.load(part, check_existing=False)
            try:
                if tuple(img.size) != (x1 - x0, y1 - y0):
                    raise RuntimeError("region %r of %s rendered as %r pixels" % (rect, out_path, tuple(img.size)))
                buf = np.empty((y1 - y0) * (x1 - x0) * 4, dtype=np.float32)
                img.pixels.foreach_get(buf)
            finally:
                bpy.data.images.remove(img)
            acc[y0:y1, x0:x1] = buf.reshape(y1 - y0, x1 - x0, 4)
        img = bpy.data.images.new("composite", W, H, alpha=True, float_buffer=True)
        try:
            img.pixels.foreach_set(acc.ravel())
            tmp = _tmp_path(out_path)
            parts.append(tmp)
            img.save_render(tmp, scene=scene)
        finally:
            bpy.data.images.remove(img)
        exrmeta.strip_volatile(tmp)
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
