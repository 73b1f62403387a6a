"""IR cameras and their strobe rings; truth camera export and render regions.

Each camera gets a flat emissive annulus (outer radius strobe.radius_mm, inner
0.45 x that) around the lens, 2 mm behind the camera centre and facing forward
(-Z of the camera): other cameras see it as a bright blob, its own camera cannot
(it lies behind the image plane). The strobe's lighting of markers and parts is
in the materials (materials.py): radiance from the rendering camera's strobe,
with that camera's strength, set per render.
"""

import bpy
import numpy as np
from mathutils import Matrix

from job import MM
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
        me.materials.append(materials.ring_material("IR_ring:" + c["name"], c["strobe"]["strength"]))
        ring = bpy.data.objects.new("ring:" + c["name"], me)
        scene.collection.objects.link(ring)
        ring.parent = ob
        ring.matrix_parent_inverse = Matrix.Identity(4)
        ring.matrix_basis = Matrix.Translation((0.0, 0.0, RING_BEHIND_M))
        for attr in ("visible_diffuse", "visible_glossy", "visible_transmission",
                     "visible_volume_scatter", "visible_shadow"):
            if hasattr(ring, attr):
                setattr(ring, attr, False)
    scene.camera = objs[job["cameras"][0]["name"]]
    return objs


def truth_camera(name, cam_obj, W, H):
    """OpenCV camera dict from the evaluated Blender camera (DESIGN.md conventions)."""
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
    cy = (H - 1) / 2.0 + d.shift_y * W
    K = [[f, 0.0, cx], [0.0, f, cy], [0.0, 0.0, 1.0]]
    return {"name": name, "width": W, "height": H, "K": K,
            "dist": [0.0, 0.0, 0.0, 0.0, 0.0], "R": R.tolist(), "t": t.tolist()}


BORDER_PAD_PX = 4


def render_border(scene, cam_name, cam_obj, W, H):
    """Pixel region that can be non-black for this camera, as Blender border fractions.

    The world is black, so only pixels covered by some renderable mesh (plus the
    pixel filter's reach) can be non-zero. Returns (min_x, max_x, min_y, max_y)
    in Blender's border convention (y from the bottom), None for the full frame,
    or () when nothing is in view. Pixels outside the region are exactly 0,
    as in a full-frame render.
    """
    cam = truth_camera(cam_name, cam_obj, W, H)
    K, R, t = (np.array(cam[k]) for k in ("K", "R", "t"))
    dg = bpy.context.evaluated_depsgraph_get()
    u0 = v0 = np.inf
    u1 = v1 = -np.inf
    near = cam_obj.data.clip_start / MM
    for ob in scene.objects:
        if ob.type != "MESH" or ob.hide_render or not getattr(ob, "visible_camera", True):
            continue
        ev = ob.evaluated_get(dg)
        mw = np.array(ev.matrix_world, dtype=np.float64)
        bb = np.array([list(c) for c in ev.bound_box], dtype=np.float64)
        pw = (bb @ mw[:3, :3].T + mw[:3, 3]) / MM
        pc = pw @ R.T + t
        z = pc[:, 2]
        if np.all(z <= near):
            continue                      # entirely behind the camera (e.g. its own ring)
        if np.any(z <= near):
            return None                   # straddles the camera plane: be conservative
        uv = (pc @ K.T)[:, :2] / z[:, None]
        u0, v0 = min(u0, uv[:, 0].min()), min(v0, uv[:, 1].min())
        u1, v1 = max(u1, uv[:, 0].max()), max(v1, uv[:, 1].max())
    if not np.isfinite(u0):
        return ()
    # OpenCV pixel centres are integers: pixel i spans [i-0.5, i+0.5] -> Blender raster i..i+1
    x0 = max(0, int(np.floor(u0 + 0.5)) - BORDER_PAD_PX)
    x1 = min(W, int(np.ceil(u1 + 0.5)) + BORDER_PAD_PX)
    yb0 = max(0, int(np.floor(H - (v1 + 0.5))) - BORDER_PAD_PX)
    yb1 = min(H, int(np.ceil(H - (v0 + 0.5))) + BORDER_PAD_PX)
    if x0 >= x1 or yb0 >= yb1:
        return ()
    if x0 == 0 and yb0 == 0 and x1 == W and yb1 == H:
        return None
    return (x0 / W, x1 / W, yb0 / H, yb1 / H)


def set_border(scene, border, W, H):
    r = scene.render
    r.use_crop_to_border = False
    if border is None:
        r.use_border = False
        return
    if border == ():
        # nothing in view: render a 1-pixel corner region (the image stays black)
        border = (0.0, 1.0 / W, 0.0, 1.0 / H)
    r.use_border = True
    r.border_min_x, r.border_max_x, r.border_min_y, r.border_max_y = border
