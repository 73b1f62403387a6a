"""IR materials: retroreflective markers, IR-dark (optionally glinting) parts, strobe rings.

Marker radiance (white emission, no light sampling):

    L = gain * |dot(I, N)| / d^2        d = camera distance in metres (Camera Data 'View Distance')

with I the direction to the viewer and N the smooth shading normal, so the
limb darkening is radially symmetric about the line of sight to the sphere
centre and the intensity-weighted centroid sits on the centre's projection.
``gain = 4 * strobe.strength`` of the rendering camera: a marker facing the
camera at 2 m peaks at radiance ``strength``.
"""

import warnings

import bpy

MARKER_GAIN_NODE = "strobe_gain"
RING_RADIANCE = 2.0          # radiance of a strobe ring seen from the front, per unit strength
PART_ALBEDO = 0.02           # IR-dark anodised / painted parts
METAL_COLOR = 0.9            # machined aluminium reflectance for the glint lobe
METAL_ROUGHNESS = 0.12
METAL_WEIGHT = 0.5


def _new_material(name):
    mat = bpy.data.materials.new(name)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            mat.use_nodes = True
        except (AttributeError, TypeError):
            pass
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
    if hasattr(cy, "emission_sampling"):        # Blender >= 3.5
        cy.emission_sampling = "NONE"
    elif hasattr(cy, "sample_as_light"):        # Blender <= 3.4
        cy.sample_as_light = False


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


def marker_material():
    mat, nt, out = _new_material("IR_marker")
    geo = nt.nodes.new("ShaderNodeNewGeometry")
    cam = nt.nodes.new("ShaderNodeCameraData")
    dot = nt.nodes.new("ShaderNodeVectorMath")
    dot.operation = "DOT_PRODUCT"
    nt.links.new(geo.outputs["Incoming"], dot.inputs[0])
    nt.links.new(geo.outputs["Normal"], dot.inputs[1])
    facing = _math(nt, "ABSOLUTE", dot.outputs["Value"])
    gain = nt.nodes.new("ShaderNodeValue")
    gain.name = MARKER_GAIN_NODE
    gain.outputs[0].default_value = 4.0
    d2 = _math(nt, "MULTIPLY", cam.outputs["View Distance"], cam.outputs["View Distance"])
    num = _math(nt, "MULTIPLY", facing, gain.outputs[0])
    strength = _math(nt, "DIVIDE", num, d2)
    em = nt.nodes.new("ShaderNodeEmission")
    em.inputs["Color"].default_value = (1.0, 1.0, 1.0, 1.0)
    nt.links.new(strength, em.inputs["Strength"])
    nt.links.new(em.outputs[0], out.inputs["Surface"])
    _no_light_sampling(mat)
    return mat


def set_marker_gain(mat, strength):
    mat.node_tree.nodes[MARKER_GAIN_NODE].outputs[0].default_value = 4.0 * float(strength)


def part_material(glints):
    mat, nt, out = _new_material("IR_dark_metal" if glints else "IR_dark")
    dif = nt.nodes.new("ShaderNodeBsdfDiffuse")
    dif.inputs["Color"].default_value = (PART_ALBEDO, PART_ALBEDO, PART_ALBEDO, 1.0)
    if glints:
        try:
            glo = nt.nodes.new("ShaderNodeBsdfGlossy")
        except RuntimeError:
            glo = nt.nodes.new("ShaderNodeBsdfAnisotropic")
        glo.inputs["Color"].default_value = (METAL_COLOR, METAL_COLOR, METAL_COLOR, 1.0)
        glo.inputs["Roughness"].default_value = METAL_ROUGHNESS
        mix = nt.nodes.new("ShaderNodeMixShader")
        mix.inputs[0].default_value = METAL_WEIGHT
        nt.links.new(dif.outputs[0], mix.inputs[1])
        nt.links.new(glo.outputs[0], mix.inputs[2])
        nt.links.new(mix.outputs[0], out.inputs["Surface"])
    else:
        nt.links.new(dif.outputs[0], out.inputs["Surface"])
    return mat


def ring_material(name, strength):
    """Emissive front face (-z of the ring mesh), black from behind."""
    mat, nt, out = _new_material(name)
    geo = nt.nodes.new("ShaderNodeNewGeometry")
    front = _math(nt, "SUBTRACT", 1.0, geo.outputs["Backfacing"])
    s = _math(nt, "MULTIPLY", front, RING_RADIANCE * float(strength))
    em = nt.nodes.new("ShaderNodeEmission")
    em.inputs["Color"].default_value = (1.0, 1.0, 1.0, 1.0)
    nt.links.new(s, em.inputs["Strength"])
    nt.links.new(em.outputs[0], out.inputs["Surface"])
    _no_light_sampling(mat)
    return mat


def black_world(scene):
    world = bpy.data.worlds.new("IR_black")
    world.color = (0.0, 0.0, 0.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            world.use_nodes = True
        except (AttributeError, TypeError):
            pass
    if world.node_tree is not None:
        for n in world.node_tree.nodes:
            if n.bl_idname == "ShaderNodeBackground":
                n.inputs["Color"].default_value = (0.0, 0.0, 0.0, 1.0)
                n.inputs["Strength"].default_value = 0.0
    scene.world = world
    return world
