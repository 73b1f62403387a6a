"""Scene building: rigid bodies (empties with shape meshes), markers, posing per capture.

Each body is an empty named ``body:<name>`` parented to its parent body's empty
(rail -> carriage -> leg). Shapes and markers are children of the body empty
with their body-frame placement as local matrix. Per capture the body's local
matrix is parent_world^-1 * world (computed in float64 from the job).
"""

import math

import bpy
import numpy as np
from mathutils import Matrix

from job import MM
import meshes


def mm_to_m(m):
    """4x4 (mm) -> numpy 4x4 (m)."""
    a = np.array(m, dtype=np.float64)
    a[:3, 3] *= MM
    return a


def to_blender(a):
    return Matrix([list(map(float, r)) for r in a])


def rotation_z_to(n):
    """3x3 rotation taking +z to unit vector n (float64, deterministic)."""
    n = np.asarray(n, dtype=np.float64)
    n = n / np.linalg.norm(n)
    helper = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, n)
    x /= np.linalg.norm(x)
    y = np.cross(n, x)
    return np.column_stack([x, y, n])


def _link(scene, obj):
    scene.collection.objects.link(obj)
    return obj


def build_bodies(scene, job, part_mat):
    """Create body empties (+ shape meshes unless markers_only). Returns {name: empty}."""
    objs = {}
    for b in job["bodies"]:  # parents first (job.py orders them)
        emp = _link(scene, bpy.data.objects.new("body:" + b["name"], None))
        emp.empty_display_size = 0.05
        emp.rotation_mode = "QUATERNION"
        if b["parent"] is not None:
            emp.parent = objs[b["parent"]]
            emp.matrix_parent_inverse = Matrix.Identity(4)
        objs[b["name"]] = emp
        if job["markers_only"]:
            continue
        for j, s in enumerate(b["shapes"]):
            name = "%s.shape%d" % (b["name"], j + 1)
            if s["kind"] == "box":
                sx, sy, sz = (v * MM for v in s["size_mm"])
                v, f = meshes.box(sx, sy, sz)
                me = meshes.make_mesh(name, [(v, f, False, 0)])
            else:
                r, L = s["radius_mm"] * MM, s["length_mm"] * MM
                seg = 48 if r > 0.01 else 32
                me = _cylinder_mesh(name, r, L, seg)
            me.materials.append(part_mat)
            ob = _link(scene, bpy.data.objects.new(name, me))
            ob.parent = emp
            ob.matrix_parent_inverse = Matrix.Identity(4)
            ob.matrix_basis = to_blender(mm_to_m(s["matrix"]))
    return objs


def _cylinder_mesh(name, r, L, seg):
    v, f = meshes.cylinder(r, -L / 2.0, L / 2.0, seg)
    verts, faces, smooth = v, f, [True] * seg + [False, False]
    me = bpy.data.meshes.new(name)
    me.from_pydata(verts, [], faces)
    me.polygons.foreach_set("use_smooth", smooth)
    me.update()
    return me


def marker_mesh(job, marker_mat, stem_mat):
    mk = job["marker"]
    r = mk["diameter_mm"] * MM / 2.0
    parts = [(lambda vf: (vf[0], vf[1], True, 0))(meshes.uv_sphere(r, 48, 24))]
    L, rs = mk["stem_length_mm"] * MM, mk["stem_diameter_mm"] * MM / 2.0
    if L > 0 and 0 < rs < r:
        # from centre - n*(L + r) to just inside the sphere (hidden by it)
        z_in = -math.sqrt(max(r * r - rs * rs, 0.0)) + 0.1 * r
        v, f = meshes.cylinder(rs, -(L + r), z_in, 16)
        parts.append((v, f, True, 1))
    me = meshes.make_mesh("marker", parts)
    me.materials.append(marker_mat)
    me.materials.append(stem_mat)
    return me


def build_markers(scene, job, bodies, me):
    objs = {}
    for m in job["markers"]:
        ob = _link(scene, bpy.data.objects.new("marker:" + m["label"], me))
        ob.parent = bodies[m["body"]]
        ob.matrix_parent_inverse = Matrix.Identity(4)
        a = np.eye(4)
        a[:3, :3] = rotation_z_to(m["normal"])
        a[:3, 3] = np.array(m["position_mm"]) * MM
        ob.matrix_basis = to_blender(a)
        meshes.camera_rays_only(ob)  # retroreflective emission: no mirror images, no shadows
        objs[m["label"]] = ob
    return objs


def local_matrices(job, capture):
    """{body: numpy 4x4 local matrix in metres} for one capture."""
    world = {n: mm_to_m(m) for n, m in capture["bodies"].items()}
    out = {}
    for b in job["bodies"]:
        w = world[b["name"]]
        if b["parent"] is not None:
            w = np.linalg.solve(world[b["parent"]], w)
        out[b["name"]] = w
    return out


def pose(scene, job, bodies, capture, keyframe=False, markers=None):
    """Put every body at its capture pose; optionally keyframe at capture['frame'].

    markers: {label: object}; hidden from the render when the capture says
    hide_markers (the masking capture of the empty volume).
    """
    scene.frame_set(capture["frame"])
    for ob in (markers or {}).values():
        ob.hide_render = bool(capture.get("hide_markers", False))
    loc = local_matrices(job, capture)
    for b in job["bodies"]:
        ob = bodies[b["name"]]
        ob.matrix_basis = to_blender(loc[b["name"]])
        ob.scale = (1.0, 1.0, 1.0)
        if keyframe:
            f = capture["frame"]
            ob.keyframe_insert("location", frame=f)
            ob.keyframe_insert("rotation_quaternion", frame=f)
    bpy.context.view_layer.update()


def constant_interpolation(bodies):
    """Step between captures in the saved .blend so each frame shows exactly one capture."""
    for ob in bodies.values():
        ad = ob.animation_data
        if ad is None or ad.action is None:
            continue
        fcurves = getattr(ad.action, "fcurves", None)
        if fcurves is None:  # Blender >= 5.0 layered actions
            fcurves = []
            for layer in getattr(ad.action, "layers", []):
                for strip in layer.strips:
                    for bag in getattr(strip, "channelbags", []):
                        fcurves.extend(bag.fcurves)
        for fc in fcurves:
            for kp in fc.keyframe_points:
                kp.interpolation = "CONSTANT"
