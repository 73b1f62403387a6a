"""Mesh primitives built from plain vertex/face lists (same result in Blender 3.4..5.0).

All sizes in metres. Each function returns (verts, faces, smooth) where smooth
says whether the mesh should be smooth shaded; camera_rays_only sets what an
object built from them is visible to.
"""

import math

import bpy

# the ray visibilities camera_rays_only turns off (Cycles object settings)
_NON_CAMERA_RAYS = (
    "visible_diffuse",
    "visible_glossy",
    "visible_transmission",
    "visible_volume_scatter",
    "visible_shadow",
)


def camera_rays_only(ob):
    """Make object ob visible to camera rays only: an emitter (retroreflective marker,
    strobe ring) that shows no mirror images in the metal and casts no shadows."""
    for attr in _NON_CAMERA_RAYS:
        if hasattr(ob, attr):
            setattr(ob, attr, False)


def uv_sphere(radius, segments=48, rings=24, z_offset=0.0):
    verts = [(0.0, 0.0, radius + z_offset)]
    for i in range(1, rings):
        th = math.pi * i / rings
        z, rr = radius * math.cos(th), radius * math.sin(th)
        for j in range(segments):
            ph = 2.0 * math.pi * j / segments
            verts.append((rr * math.cos(ph), rr * math.sin(ph), z + z_offset))
    verts.append((0.0, 0.0, -radius + z_offset))
    bottom = len(verts) - 1

    def v(i, j):  # ring i in 1..rings-1
        return 1 + (i - 1) * segments + (j % segments)

    faces = []
    for j in range(segments):
        faces.append((0, v(1, j), v(1, j + 1)))
    for i in range(1, rings - 1):
        for j in range(segments):
            faces.append((v(i, j), v(i + 1, j), v(i + 1, j + 1), v(i, j + 1)))
    for j in range(segments):
        faces.append((v(rings - 1, j), bottom, v(rings - 1, j + 1)))
    return verts, faces


def cylinder(radius, z0, z1, segments=32):
    """Closed cylinder along z from z0 to z1 (outward normals)."""
    verts = []
    for z in (z0, z1):
        for j in range(segments):
            ph = 2.0 * math.pi * j / segments
            verts.append((radius * math.cos(ph), radius * math.sin(ph), z))
    faces = []
    for j in range(segments):
        a, b = j, (j + 1) % segments
        faces.append((a, b, b + segments, a + segments))
    faces.append(tuple(reversed(range(segments))))  # bottom, normal -z
    faces.append(tuple(range(segments, 2 * segments)))  # top, normal +z
    return verts, faces


def box(sx, sy, sz):
    hx, hy, hz = sx / 2.0, sy / 2.0, sz / 2.0
    verts = [(x, y, z) for x in (-hx, hx) for y in (-hy, hy) for z in (-hz, hz)]
    # index = 4*ix + 2*iy + iz
    faces = [
        (0, 1, 3, 2),
        (4, 6, 7, 5),  # -x, +x
        (0, 4, 5, 1),
        (2, 3, 7, 6),  # -y, +y
        (0, 2, 6, 4),
        (1, 5, 7, 3),
    ]  # -z, +z
    return verts, faces


def annulus(r_in, r_out, segments=48):
    """Flat ring in the z = 0 plane with its front face toward -z."""
    verts = []
    for r in (r_in, r_out):
        for j in range(segments):
            ph = 2.0 * math.pi * j / segments
            verts.append((r * math.cos(ph), r * math.sin(ph), 0.0))
    faces = []
    for j in range(segments):
        a, b = j, (j + 1) % segments
        # CCW seen from +z would be (a, a+n, b+n, b); reverse it for a -z normal
        faces.append((b, b + segments, a + segments, a))
    return verts, faces


def make_mesh(name, parts):
    """parts: list of (verts, faces, smooth, material_index). Returns a bpy Mesh."""
    verts, faces, smooth, mat = [], [], [], []
    for pv, pf, sm, mi in parts:
        base = len(verts)
        verts.extend(pv)
        for f in pf:
            faces.append(tuple(base + k for k in f))
            smooth.append(sm)
            mat.append(mi)
    me = bpy.data.meshes.new(name)
    me.from_pydata(verts, [], faces)
    me.polygons.foreach_set("use_smooth", smooth)
    me.polygons.foreach_set("material_index", mat)
    me.validate(verbose=False)
    me.update()
    return me
