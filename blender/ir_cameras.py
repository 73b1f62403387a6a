"""IR cameras and their strobe rings; truth camera export and render regions.

A camera with a "lens" in the job is Cycles' panoramic FISHEYE_LENS_POLYNOMIAL
(the distortion comes from the ray generation, as a real lens bends rays); its
projection (regions, visibility) goes through the same polynomial.

Each camera gets a flat emissive annulus (outer radius strobe.radius_mm, inner
0.45 x that) around the lens, 2 mm behind the camera centre and facing forward
(-Z of the camera): other cameras see it as a bright blob, its own camera cannot
(it lies behind the image plane). The strobe's lighting of markers and parts is
in the materials (materials.py): radiance from the rendering camera's strobe,
with that camera's strength, set per render.
"""

import functools
import math

import bpy
import numpy as np
from mathutils import Matrix

from job import DEFAULT_REGION_OVERHEAD, MM
import materials
import meshes

RING_BEHIND_M = 0.002
RING_INNER_FRACTION = 0.45
CLIP_START_M = 0.01
CLIP_END_M = 100.0


def camera_matrix(cam):
    a = np.eye(4)
    a[:3, :3] = np.array(cam["rotation"], dtype=np.float64)
    a[:3, 3] = np.array(cam["position_mm"], dtype=np.float64) * MM
    return a


def build_cameras(scene, job):
    """Returns {name: camera object}."""
    W, H = job["resolution"]
    objs = {}
    for c in job["cameras"]:
        data = bpy.data.cameras.new(c["name"])
        data.type = "PERSP"
        data.lens_unit = "MILLIMETERS"
        data.sensor_fit = "HORIZONTAL"
        data.sensor_width = c["sensor_width_mm"]
        data.lens = c["lens_mm"]
        data.shift_x = c["shift_x"]
        data.shift_y = c["shift_y"]
        if c.get("lens"):
            set_lens_polynomial(data, c["lens"]["polynomial"], W, H)
        data.clip_start = CLIP_START_M
        data.clip_end = CLIP_END_M
        if hasattr(data, "dof"):
            data.dof.use_dof = False
        ob = bpy.data.objects.new(c["name"], data)
        scene.collection.objects.link(ob)
        ob.matrix_world = Matrix([list(map(float, r)) for r in camera_matrix(c)])
        objs[c["name"]] = ob

        R = c["strobe"]["radius_mm"] * MM
        v, f = meshes.annulus(RING_INNER_FRACTION * R, R, 48)
        me = meshes.make_mesh("ring:" + c["name"], [(v, f, False, 0)])
        me.materials.append(
            materials.ring_material("IR_ring:" + c["name"], c["strobe"]["strength"])
        )
        ring = bpy.data.objects.new("ring:" + c["name"], me)
        scene.collection.objects.link(ring)
        ring.parent = ob
        ring.matrix_parent_inverse = Matrix.Identity(4)
        ring.matrix_basis = Matrix.Translation((0.0, 0.0, RING_BEHIND_M))
        meshes.camera_rays_only(ring)
    scene.camera = objs[job["cameras"][0]["name"]]
    return objs


def _lens_owner(data):
    """Where the panorama settings live: the camera data (Blender >= 4), data.cycles (3.x)."""
    return data if hasattr(data, "panorama_type") else data.cycles


def set_lens_polynomial(data, poly, W, H):
    """A lens rendered by Cycles' ray generation: panoramic FISHEYE_LENS_POLYNOMIAL, ray
    angle theta = -(k0 + k1 r + .. + k4 r^4) at sensor radius r (mm).  Horizontal
    sensor fit with sensor_height = width H / W: square pixels, as the perspective camera."""
    data.type = "PANO"
    data.sensor_height = data.sensor_width * H / W
    # a panoramic camera's shift_y is in image heights (the perspective one's in widths,
    # measured: tests/test_lens_render.py): keep the job's meaning, shift_y * W pixels
    data.shift_y = data.shift_y * W / H
    own = _lens_owner(data)
    own.panorama_type = "FISHEYE_LENS_POLYNOMIAL"
    own.fisheye_fov = math.pi  # no field-of-view cut inside the image
    for i, k in enumerate(poly):
        setattr(own, "fisheye_polynomial_k%d" % i, float(k))


def lens_polynomial(data):
    """[k0..k4] of a FISHEYE_LENS_POLYNOMIAL camera (as Blender stores them), else None."""
    if data.type != "PANO":
        return None
    own = _lens_owner(data)
    if own.panorama_type != "FISHEYE_LENS_POLYNOMIAL":
        raise ValueError(
            "camera %s: panorama type %s is not supported" % (data.name, own.panorama_type)
        )
    return [float(getattr(own, "fisheye_polynomial_k%d" % i)) for i in range(5)]


@functools.lru_cache(maxsize=64)
def _turning_point(k):
    """(r, theta) where theta(r) of the polynomial k (a tuple) stops growing (inf, inf: never)."""
    d = np.polynomial.polynomial.polyroots([-k[1], -2 * k[2], -3 * k[3], -4 * k[4]])
    d = np.real(d[(np.abs(np.imag(d)) < 1e-12) & (np.real(d) > 0)])
    r_turn = float(d.min()) if d.size else np.inf
    th_max = (
        -(k[0] + r_turn * (k[1] + r_turn * (k[2] + r_turn * (k[3] + r_turn * k[4]))))
        if np.isfinite(r_turn)
        else np.inf
    )
    return r_turn, th_max


def _r_of_theta(poly, theta):
    """Sensor radius (mm) of ray angle theta: Newton on theta(r) = -(k0 + k1 r + ..).
    Rays beyond the largest angle the polynomial reaches (where it stops growing)
    get a radius far outside any sensor, not another root."""
    k = np.asarray(poly, dtype=np.float64)
    theta = np.asarray(theta, dtype=np.float64)
    r_turn, th_max = _turning_point(tuple(float(v) for v in k))
    r = np.minimum(theta / -k[1], 0.999 * r_turn)
    for _ in range(30):
        f = -(k[0] + r * (k[1] + r * (k[2] + r * (k[3] + r * k[4])))) - theta
        df = -(k[1] + r * (2 * k[2] + r * (3 * k[3] + r * 4 * k[4])))
        step = f / df
        r = np.clip(r - step, 0.0, r_turn)
        if np.max(np.abs(step), initial=0.0) < 1e-13:
            break
    return np.where(theta < th_max, r, 1e6)


def project_camera_points(cam, pc):
    """Camera-frame points pc (n, 3) mm with z > 0 (OpenCV axes) -> pixels (n, 2),
    through the lens of a truth_camera dict (pinhole, or its "lens" polynomial)."""
    K = np.array(cam["K"], dtype=np.float64)
    lens = cam.get("lens")
    if not lens:
        return (pc @ K.T)[:, :2] / pc[:, 2:3]
    rho = np.hypot(pc[:, 0], pc[:, 1])
    r_px = _r_of_theta(lens["polynomial"], np.arctan2(rho, pc[:, 2])) / lens["pixel_mm"]
    s = np.where(rho > 0, r_px / np.where(rho > 0, rho, 1.0), 0.0)
    return np.stack([K[0, 2] + s * pc[:, 0], K[1, 2] + s * pc[:, 1]], axis=1)


def truth_camera(name, cam_obj, W, H):
    """OpenCV camera dict from the evaluated Blender camera (docs/architecture.md)."""
    d = cam_obj.data
    mw = np.array(cam_obj.matrix_world, dtype=np.float64)
    Rbw = mw[:3, :3]
    # remove any float32 rounding in the stored rotation (orthonormalise via SVD)
    u, _, vt = np.linalg.svd(Rbw)
    Rbw = u @ vt
    C = mw[:3, 3] / MM
    R = np.diag([1.0, -1.0, -1.0]) @ Rbw.T
    t = -R @ C
    f = d.lens * W / d.sensor_width
    cx = (W - 1) / 2.0 - d.shift_x * W
    cy = (H - 1) / 2.0 + d.shift_y * (H if d.type == "PANO" else W)  # see set_lens_polynomial
    K = [[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]]
    out = {
        "name": name,
        "width": W,
        "height": H,
        "K": K,
        "dist": [0.0, 0.0, 0.0, 0.0, 0.0],
        "R": R.tolist(),
        "t": t.tolist(),
    }
    poly = lens_polynomial(d)
    if poly is not None:  # K is then the lens' paraxial pinhole, the projection the polynomial's
        out["lens"] = {
            "model": "fisheye_lens_polynomial",
            "polynomial": poly,
            "pixel_mm": d.sensor_width / W,
            "principal_point_px": [cx, cy],
        }
    return out


BORDER_PAD_PX = 4
# the 12 edges of a Blender bound_box (corner indices) and the points sampled on each
# under a lens polynomial: a 5 px bend over a 100 px edge deviates < 0.01 px from its chords
EDGES = np.array(
    [(0, 1), (1, 2), (2, 3), (3, 0), (4, 5), (5, 6), (6, 7), (7, 4), (0, 4), (1, 5), (2, 6), (3, 7)]
)
EDGE_T = np.linspace(0.0, 1.0, 9)
# Cost of one extra region render (Cycles call, EXR write and read-back, ~10 ms in the
# manipulator scene) in pixel-samples of black background (~0.12 us each): below this
# saving, two regions are rendered as their bounding rectangle (job key
# region_overhead_pixel_samples, default job.DEFAULT_REGION_OVERHEAD).
REGION_OVERHEAD_PIXEL_SAMPLES = DEFAULT_REGION_OVERHEAD
MARKER_PREFIX = "marker:"


def _pixel_rects(scene, cam_name, cam_obj, W, H, strength=None, dark=0.0):
    """[(rect, is_marker)] for every renderable mesh in view: rect = (x0, x1, y0, y1),
    the pixels (Blender raster, y up, x1 and y1 exclusive) of its projected bounding
    box padded for the pixel filter; None if a mesh straddles the camera plane.

    strength: the camera's strobe strength. With it, a mesh other than a marker
    whose radiance cannot reach `dark` in this camera (the job's dark_radiance; an
    IR-dark part without glints, far enough: materials.radiance_bound) gets no rectangle:
    none of its pixels can reach the sensor, so rendering them would change no
    sensor frame. It still hides what is behind it inside the rectangles rendered."""
    cam = _truth_camera_cached(cam_name, cam_obj, W, H)
    R, t = (np.array(cam[k]) for k in ("R", "t"))
    centre = -R.T @ t
    lensed = "lens" in cam
    dg = bpy.context.evaluated_depsgraph_get()
    near = cam_obj.data.clip_start / MM
    rects = []
    for ob in scene.objects:
        if ob.type != "MESH" or ob.hide_render or not getattr(ob, "visible_camera", True):
            continue
        ev = ob.evaluated_get(dg)
        mw = np.array(ev.matrix_world, dtype=np.float64)
        # a body that has not moved since this camera last saw it keeps its rectangle
        # (the camera ring, the base, the rails: most meshes of a wand or a Phase II pose)
        key = (cam_name, ob.name, ob.data.name)  # cameras do not move within a job
        hit = _RECTS.get(key)
        if hit is not None and np.array_equal(hit[0], mw):
            if hit[1] == "straddles":
                return None
            if hit[1] is not None:
                rects.append(hit[1])
            continue
        r = _object_rect(ev, ob.name, mw, R, t, cam, lensed, near, W, H)
        if (
            strength is not None
            and r not in (None, "straddles")
            and not r[1]
            and materials.radiance_bound(ob, strength, _distance_lower_bound_m(ev, mw, centre))
            < dark
        ):
            r = None  # dark in this camera: nothing of it reaches the sensor
        _RECTS[key] = (mw, r)
        if r == "straddles":
            return None
        if r is not None:
            rects.append(r)
    return rects


_RECTS: dict = {}
_CAMS: dict = {}


def clear_rect_cache():
    """Forget the rectangles and cameras of _pixel_rects (a new job builds a new scene)."""
    _RECTS.clear()
    _CAMS.clear()


def _truth_camera_cached(name, cam_obj, W, H):
    """truth_camera, computed once per camera pose (cameras do not move within a job)."""
    mw = np.array(cam_obj.matrix_world, dtype=np.float64)
    hit = _CAMS.get(name)
    if hit is None or not np.array_equal(hit[0], mw) or hit[1] != (W, H):
        hit = (mw, (W, H), truth_camera(name, cam_obj, W, H))
        _CAMS[name] = hit
    return hit[2]


def _distance_lower_bound_m(ev, mw, centre_mm):
    """A lower bound (m) of the distance from the point centre_mm (world, mm) to the
    evaluated mesh ev: to the sphere around its world bounding-box corners."""
    bb = np.array([list(c) for c in ev.bound_box], dtype=np.float64) @ mw[:3, :3].T + mw[:3, 3]
    mid = bb.mean(axis=0)
    return max(
        0.0, float(np.linalg.norm(centre_mm * MM - mid) - np.linalg.norm(bb - mid, axis=1).max())
    )


def _object_rect(ev, name, mw, R, t, cam, lensed, near, W, H):
    """(rect, is_marker) of one evaluated mesh, None when it is behind the camera or
    out of the image, "straddles" when it crosses the camera plane."""
    bb = np.array([list(c) for c in ev.bound_box], dtype=np.float64)
    if lensed:  # a bent image of a box is bounded by the images of its edges: sample them
        bb = (
            bb[EDGES[:, 0], None] * (1 - EDGE_T[None, :, None])
            + bb[EDGES[:, 1], None] * EDGE_T[None, :, None]
        ).reshape(-1, 3)
    pc = ((bb @ mw[:3, :3].T + mw[:3, 3]) / MM) @ R.T + t
    z = pc[:, 2]
    if np.all(z <= near):
        return None  # entirely behind the camera (e.g. its own ring)
    if np.any(z <= near):
        return "straddles"  # straddles the camera plane: be conservative
    uv = project_camera_points(cam, pc)
    # OpenCV pixel centres are integers: pixel i spans [i-0.5, i+0.5] -> Blender raster i..i+1
    x0 = max(0, int(np.floor(uv[:, 0].min() + 0.5)) - BORDER_PAD_PX)
    x1 = min(W, int(np.ceil(uv[:, 0].max() + 0.5)) + BORDER_PAD_PX)
    y0 = max(0, int(np.floor(H - (uv[:, 1].max() + 0.5))) - BORDER_PAD_PX)
    y1 = min(H, int(np.ceil(H - (uv[:, 1].min() + 0.5))) + BORDER_PAD_PX)
    if x0 < x1 and y0 < y1:
        return ((x0, x1, y0, y1), name.startswith(MARKER_PREFIX))
    return None


def merge_rects(rects, overhead_px):
    """Greedy merge: join the pair whose bounding rectangle saves most
    (area(a) + area(b) + overhead_px - area(a u b)) while some pair saves >= 0.
    Overlapping rectangles may remain (they render the same pixels twice)."""
    r = np.array(rects, dtype=np.int64).reshape(-1, 4)
    while len(r) > 1:
        x0 = np.minimum(r[:, None, 0], r[None, :, 0])
        x1 = np.maximum(r[:, None, 1], r[None, :, 1])
        y0 = np.minimum(r[:, None, 2], r[None, :, 2])
        y1 = np.maximum(r[:, None, 3], r[None, :, 3])
        area = (r[:, 1] - r[:, 0]) * (r[:, 3] - r[:, 2])
        saving = area[:, None] + area[None, :] + overhead_px - (x1 - x0) * (y1 - y0)
        np.fill_diagonal(saving, -1)
        i, j = np.unravel_index(np.argmax(saving), saving.shape)
        if saving[i, j] < 0:
            break
        union = (x0[i, j], x1[i, j], y0[i, j], y1[i, j])
        r = np.vstack([np.delete(r, [i, j], axis=0), union])
    return [tuple(int(v) for v in row) for row in r]


def render_regions(
    scene,
    cam_name,
    cam_obj,
    W,
    H,
    samples,
    part_samples,
    strength=None,
    dark=0.0,
    overhead=REGION_OVERHEAD_PIXEL_SAMPLES,
):
    """Pixel regions that can be non-black for this camera, with their Cycles samples.

    The world is black, so only pixels covered by some renderable mesh (plus the
    pixel filter's reach) can be non-zero. Markers' regions get ``samples`` (their
    centroids are the measurement), the rest (IR-dark parts, strobe rings)
    ``part_samples``. Returns [(rect, samples)] with rect = (x0, x1, y0, y1) pixel
    indices in Blender's raster (y from the bottom, x1 and y1 exclusive), ordered
    so that marker regions come last (they are composited over the parts);
    None for one full-frame render at ``samples``; [] when nothing is in view.
    strength, dark: the camera's strobe strength and the job's dark_radiance; a mesh
    that stays below dark in this camera gets no region (_pixel_rects).
    overhead: the cost of one more region in pixel-samples (the job's
    region_overhead_pixel_samples): two regions that save less are rendered as one.
    A pixel's value depends only on its own samples (Cycles seeds each pixel from
    its image coordinates), not on the region it is rendered in.
    """
    rects = _pixel_rects(scene, cam_name, cam_obj, W, H, strength, dark)
    if rects is None:
        return None

    def plan(groups):
        out = []
        for group, n in groups:
            if group:
                out += [(r, n) for r in merge_rects(group, overhead / n)]
        return out

    def cost(p):
        return sum((r[1] - r[0]) * (r[3] - r[2]) * n + overhead for r, n in p)

    out = plan([([r for r, _ in rects], samples)])
    if part_samples != samples:  # parts at fewer samples, unless one render is cheaper (a wand)
        split = plan(
            [([r for r, m in rects if not m], part_samples), ([r for r, m in rects if m], samples)]
        )
        if cost(split) < cost(out):
            out = split
    if out == [((0, W, 0, H), samples)]:
        return None
    return out


def set_border(scene, rect, W, H, crop=False):
    """Render only the pixels rect = (x0, x1, y0, y1) (None: the full frame), into
    a full-size image (zeros elsewhere) or, with crop, an image of the rect alone.

    Blender truncates border * size to whole pixels; the half-pixel offset makes
    that exact despite the float32 border fractions.
    """
    r = scene.render
    r.use_crop_to_border = bool(crop and rect is not None)
    if rect is None:
        r.use_border = False
        return
    x0, x1, y0, y1 = rect
    r.use_border = True
    r.border_min_x, r.border_max_x = min(1.0, (x0 + 0.5) / W), min(1.0, (x1 + 0.5) / W)
    r.border_min_y, r.border_max_y = min(1.0, (y0 + 0.5) / H), min(1.0, (y1 + 0.5) / H)
