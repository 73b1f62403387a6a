"""IR materials: retroreflective markers, IR-dark (optionally glinting) parts, strobe rings.

Everything is an emission shader (no lights, no light sampling, zero bounces):
the only light in an IR mocap image is the rendering camera's own strobe, which
sits at the camera centre, so the radiance of every surface is a function of
the facing ratio and the camera distance alone (see part_material).

Marker radiance (white emission, no light sampling):

    L = gain * |dot(I, N)| / d^2        d = camera distance in metres (Camera Data 'View Distance')

with I the direction to the viewer and N the smooth shading normal, so the
limb darkening is radially symmetric about the line of sight to the sphere
centre and the intensity-weighted centroid sits on the centre's projection.
``gain = 4 * strobe.strength`` of the rendering camera: a marker facing the
camera at 2 m peaks at radiance ``strength``.
"""

import math
import warnings

import bpy

MARKER_GAIN_NODE = "strobe_gain"
RING_RADIANCE = 2.0  # radiance of a strobe ring seen from the front, per unit strength
PART_DIFFUSE = 0.002  # IR-dark parts: radiance at 2 m, facing, relative to a marker (1.0)
GLINT_PEAK = 0.6  # machined-aluminium glint: radiance of a facet facing the camera at 2 m
GLINT_ALPHA = 0.15  # GGX alpha of the glint lobe (half-width ~5 deg: thin lines on rods)
PEAK_PROPERTY = "strobe_peak"  # material property: radiance at 2 m, facing, per unit strength


def _use_nodes(block):
    """block.use_nodes = True (a material or world), quietly where a Blender warns
    about it or has no such property (node trees always on)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            block.use_nodes = True
        except (AttributeError, TypeError):
            pass


def _new_material(name):
    mat = bpy.data.materials.new(name)
    _use_nodes(mat)
    nt = mat.node_tree
    for n in list(nt.nodes):
        nt.nodes.remove(n)
    out = nt.nodes.new("ShaderNodeOutputMaterial")
    out.target = "ALL"
    return mat, nt, out


def _no_light_sampling(mat):
    cy = getattr(mat, "cycles", None)
    if cy is None:
        return
    if hasattr(cy, "emission_sampling"):  # Blender >= 3.5
        cy.emission_sampling = "NONE"
    elif hasattr(cy, "sample_as_light"):  # Blender <= 3.4
        cy.sample_as_light = False


def _white_emission(mat, nt, out, strength):
    """mat (node tree nt, output node out) emits white of socket ``strength`` and is not
    sampled as a light; returns mat."""
    em = nt.nodes.new("ShaderNodeEmission")
    em.inputs["Color"].default_value = (1.0, 1.0, 1.0, 1.0)
    nt.links.new(strength, em.inputs["Strength"])
    nt.links.new(em.outputs[0], out.inputs["Surface"])
    _no_light_sampling(mat)
    return mat


def _math(nt, op, a=None, b=None):
    n = nt.nodes.new("ShaderNodeMath")
    n.operation = op
    for k, v in ((0, a), (1, b)):
        if v is None:
            continue
        if isinstance(v, (int, float)):
            n.inputs[k].default_value = float(v)
        else:
            nt.links.new(v, n.inputs[k])
    return n.outputs[0]


def _strobe_lit(name, radiance, peak):
    """Emission material lit by the rendering camera's strobe at the camera centre.

    radiance(nt, c) builds the radiance at 2 m-normalised gain from c = |dot(I, N)|;
    the result is scaled by the strobe gain node and falls with 1/d^2. peak: its
    largest value (at c = 1), kept on the material for radiance_bound.
    """
    mat, nt, out = _new_material(name)
    mat[PEAK_PROPERTY] = float(peak)
    geo = nt.nodes.new("ShaderNodeNewGeometry")
    cam = nt.nodes.new("ShaderNodeCameraData")
    dot = nt.nodes.new("ShaderNodeVectorMath")
    dot.operation = "DOT_PRODUCT"
    nt.links.new(geo.outputs["Incoming"], dot.inputs[0])
    nt.links.new(geo.outputs["Normal"], dot.inputs[1])
    rad = radiance(nt, _math(nt, "ABSOLUTE", dot.outputs["Value"]))
    gain = nt.nodes.new("ShaderNodeValue")
    gain.name = MARKER_GAIN_NODE
    gain.outputs[0].default_value = 4.0
    d2 = _math(nt, "MULTIPLY", cam.outputs["View Distance"], cam.outputs["View Distance"])
    strength = _math(nt, "DIVIDE", _math(nt, "MULTIPLY", rad, gain.outputs[0]), d2)
    return _white_emission(mat, nt, out, strength)


def marker_material():
    """Retroreflective marker: radiance proportional to |dot(I, N)| (limb darkening)."""
    return _strobe_lit("IR_marker", lambda nt, c: c, 1.0)


def set_strobe_gain(mats, strength):
    """Per render: the rendering camera's strobe strength on every strobe-lit material."""
    for mat in mats:
        node = mat.node_tree.nodes[MARKER_GAIN_NODE]
        v = 4.0 * float(strength)
        if node.outputs[0].default_value != v:
            node.outputs[0].default_value = v


def part_material(glints):
    """IR-dark parts lit by the rendering camera's strobe, as emission (no light sampling).

    The strobe sits at the camera centre, so light and view directions coincide:
    every visible point is lit (no visible shadows) and the half vector is the
    view direction. Lambertian + GGX radiance then depend only on
    c = |dot(I, N)| and the distance d:
        L = gain * (PART_DIFFUSE * c + GLINT_PEAK * Dn(c)) / d^2,
        Dn(c) = (a^2 / (c^2 (a^2 - 1) + 1))^2   (GGX NDF normalised to 1 at c = 1)
    which is what Cycles would compute for a point light at the camera (up to the
    Fresnel and shadowing-masking factors, ~constant near the highlight), at the
    cost of an emission shader. gain = 4 * strobe strength as for the markers.
    """

    def radiance(nt, c):
        rad = _math(nt, "MULTIPLY", c, PART_DIFFUSE)
        if glints:
            a2 = GLINT_ALPHA**2
            c2 = _math(nt, "MULTIPLY", c, c)
            t = _math(nt, "ADD", _math(nt, "MULTIPLY", c2, a2 - 1.0), 1.0)
            q = _math(nt, "DIVIDE", a2, t)
            dn = _math(nt, "MULTIPLY", q, q)
            rad = _math(nt, "ADD", rad, _math(nt, "MULTIPLY", dn, GLINT_PEAK))
        return rad

    return _strobe_lit(
        "IR_dark_metal" if glints else "IR_dark",
        radiance,
        PART_DIFFUSE + (GLINT_PEAK if glints else 0.0),
    )


def radiance_bound(obj, strength, distance_m):
    """Largest radiance any surface of mesh object obj can have in a camera of strobe
    strength `strength` whose centre is at least distance_m (m) from it: the
    strobe-lit materials fall as 4 strength peak / d^2; inf when some material has
    no such bound (a strobe ring is emissive, a material not made here is unknown)."""
    peaks = [m.get(PEAK_PROPERTY) if m is not None else None for m in obj.data.materials]
    if not peaks or any(p is None for p in peaks):
        return math.inf
    if distance_m <= 0.0:
        return math.inf
    return 4.0 * float(strength) * max(peaks) / distance_m**2


def ring_material(name, strength):
    """Emissive front face (-z of the ring mesh), black from behind."""
    mat, nt, out = _new_material(name)
    geo = nt.nodes.new("ShaderNodeNewGeometry")
    front = _math(nt, "SUBTRACT", 1.0, geo.outputs["Backfacing"])
    s = _math(nt, "MULTIPLY", front, RING_RADIANCE * float(strength))
    return _white_emission(mat, nt, out, s)


def black_world(scene):
    world = bpy.data.worlds.new("IR_black")
    world.color = (0.0, 0.0, 0.0)
    _use_nodes(world)
    if world.node_tree is not None:
        for n in world.node_tree.nodes:
            if n.bl_idname == "ShaderNodeBackground":
                n.inputs["Color"].default_value = (0.0, 0.0, 0.0, 1.0)
                n.inputs["Strength"].default_value = 0.0
    scene.world = world
    return world
