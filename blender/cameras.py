"""IR cameras, their strobe rings, and the strobe light.

Each camera gets a flat emissive annulus (outer radius strobe.radius_mm, inner
0.45 x that) around the lens, 2 mm behind the camera centre and facing forward
(-Z of the camera): other cameras see it as a bright blob, its own camera cannot
(it lies behind the image plane). One point light (the strobe) is moved to the
rendering camera for each render and given that camera's strobe strength, so
only the rendering camera's strobe lights the scene.
"""

import bpy
import numpy as np
from mathutils import Matrix

from job import MM
import materials
import meshes

RING_BEHIND_M = 0.002
RING_INNER_FRACTION = 0.45
STROBE_POWER_W = 1.0          # point-light power per unit strobe strength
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


def build_strobe(scene):
    light = bpy.data.lights.new("strobe", "POINT")
    light.energy = STROBE_POWER_W
    if hasattr(light, "shadow_soft_size"):
        light.shadow_soft_size = 0.02
    if hasattr(light, "use_soft_falloff"):
        light.use_soft_falloff = False
    ob = bpy.data.objects.new("strobe", light)
    scene.collection.objects.link(ob)
    return ob


def aim_strobe(strobe, cam_obj, cam):
    strobe.matrix_world = cam_obj.matrix_world.copy()
    strobe.data.energy = STROBE_POWER_W * cam["strobe"]["strength"]
    if hasattr(strobe.data, "shadow_soft_size"):
        strobe.data.shadow_soft_size = 0.5 * cam["strobe"]["radius_mm"] * MM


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
