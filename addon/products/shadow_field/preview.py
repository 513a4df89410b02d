"""The EEVEE preview of shadow fields: every previewed receiver darkens under each caster.

Per caster a node group ``PRT Shadow · <caster>`` computes, at the shading point, the AO field's
attenuation ``1 − min(1, slope(ω)·u) · max(cos β, 0)`` (``docs/shadows.md``, ``normal_mode="cosine"``
under uniform light: Kontkanen & Laine's AO field):

- the point in the caster's object space from a Texture Coordinate node whose *Object* is the
  caster (so the caster's whole transform is read by the shader: it may move, turn and scale,
  animated or not, with no per-frame Python);
- ``ω``, ``u = min(1, (R/d)²)`` from it, ``slope(ω)`` from an equirectangular resampling of the
  ``ao_slope`` cube map (image ``PRT Shadow <caster> ao preview``, Linear, Repeat);
- ``cos β`` between the receiver's world normal and the direction to the caster's centre, whose
  world position comes from drivers on ``matrix_world`` (simple expressions: no Python runs).

The preview materials' radiance (any product: vertex, LDPRT, texel) is scaled by the product of
the casters' groups before its Emission (node ``PRT Shadows``). The lighting-dependent PRV part
is not in the preview yet: the preview is the AO field, the core's :func:`attenuation` the full
method.
"""
from __future__ import annotations

import math

import bpy
import numpy as np

from ....core import envmap, shadow_field
from ...preview import materials
from . import writer as storage

GROUP_PREFIX = "PRT Shadow · "
SCALE_NODE = "PRT Shadows"
CENTRE_NODE = "PRT Caster Centre"
PREVIEW_SIZE = (32, 64)  # equirect rows, columns of the AO preview image


def _ao_image(obj, field) -> "bpy.types.Image":
    h, w = PREVIEW_SIZE
    dirs = envmap.equirect_directions(h, w).reshape(-1, 3)
    slope = shadow_field.cube_lookup(field.ao_slope[..., None], dirs)[:, 0].reshape(h, w)
    name = f"{storage.IMAGE_PREFIX} {obj.name} ao preview"
    img = bpy.data.images.get(name)
    if img is not None and tuple(img.size) != (w, h):
        bpy.data.images.remove(img)
        img = None
    if img is None:
        img = bpy.data.images.new(name, w, h, alpha=False, float_buffer=True, is_data=True)
    px = np.ones((h, w, 4), dtype=np.float32)
    px[..., :3] = slope[::-1, :, None]  # Blender's row 0 is the bottom
    img.pixels.foreach_set(px.ravel())
    img.pack()
    return img


def _drive_centre(ng, node, obj, centre):
    for i in range(3):
        fc = node.inputs[i].driver_add("default_value")
        drv = fc.driver
        drv.type = "SCRIPTED"
        for v in list(drv.variables):
            drv.variables.remove(v)
        for j in range(4):
            var = drv.variables.new()
            var.name = f"m{j}"
            var.type = "SINGLE_PROP"
            var.targets[0].id_type = "OBJECT"
            var.targets[0].id = obj
            var.targets[0].data_path = f"matrix_world[{j}][{i}]"  # matrix_world[col][row] in RNA
        cx, cy, cz = (float(c) for c in centre)
        drv.expression = f"m0*{cx!r} + m1*{cy!r} + m2*{cz!r} + m3"


def caster_group(obj):
    """The node group of caster ``obj`` (rebuilt from its stored field); None when it has none."""
    field = storage.read(obj)
    if field is None:
        return None
    name = GROUP_PREFIX + obj.name
    ng = bpy.data.node_groups.get(name)
    if ng is not None:
        bpy.data.node_groups.remove(ng)
    ng = bpy.data.node_groups.new(name, "ShaderNodeTree")
    ng.interface.new_socket("Attenuation", in_out="OUTPUT", socket_type="NodeSocketFloat")
    N, L = ng.nodes, ng.links

    def math(op, a=None, b=None, clamp=False):
        n = N.new("ShaderNodeMath")
        n.operation = op
        n.use_clamp = clamp
        for k, x in enumerate((a, b)):
            if x is None:
                continue
            if isinstance(x, (int, float)):
                n.inputs[k].default_value = float(x)
            else:
                L.new(x, n.inputs[k])
        return n.outputs[0]

    def vmath(op, a, b=None):
        n = N.new("ShaderNodeVectorMath")
        n.operation = op
        L.new(a, n.inputs[0])
        if b is not None:
            if isinstance(b, (tuple, list)):
                n.inputs[1].default_value = b
            else:
                L.new(b, n.inputs[1])
        return n.outputs["Value" if op in ("LENGTH", "DOT_PRODUCT") else "Vector"]

    tc = N.new("ShaderNodeTexCoord")
    tc.object = obj
    v = vmath("SUBTRACT", tc.outputs["Object"], tuple(float(c) for c in field.center))
    d = vmath("LENGTH", v)
    w = vmath("NORMALIZE", v)
    u = math("MINIMUM", math("DIVIDE", field.radius ** 2, math("MULTIPLY", d, d)), 1.0)
    sep = N.new("ShaderNodeSeparateXYZ")
    L.new(w, sep.inputs[0])
    x, y, z = sep.outputs
    hyp = math("SQRT", math("ADD", math("MULTIPLY", x, x), math("MULTIPLY", y, y)))
    img_u = math("MULTIPLY_ADD", math("ARCTAN2", y, x), -0.5 / math_pi())
    img_u.node.inputs[2].default_value = 0.5
    img_v = math("MULTIPLY_ADD", math("ARCTAN2", z, hyp), 1.0 / math_pi())
    img_v.node.inputs[2].default_value = 0.5
    uv = N.new("ShaderNodeCombineXYZ")
    L.new(img_u, uv.inputs[0])
    L.new(img_v, uv.inputs[1])
    tex = N.new("ShaderNodeTexImage")
    tex.image = _ao_image(obj, field)
    tex.interpolation = "Linear"
    tex.extension = "REPEAT"
    L.new(uv.outputs[0], tex.inputs["Vector"])
    col = N.new("ShaderNodeSeparateColor")
    L.new(tex.outputs["Color"], col.inputs[0])
    ao = math("MULTIPLY", col.outputs[0], u, clamp=True)
    geo = N.new("ShaderNodeNewGeometry")
    ctr = N.new("ShaderNodeCombineXYZ")
    ctr.name = ctr.label = CENTRE_NODE
    _drive_centre(ng, ctr, obj, field.center)
    to_c = vmath("NORMALIZE", vmath("SUBTRACT", ctr.outputs[0], geo.outputs["Position"]))
    cosb = math("MAXIMUM", vmath("DOT_PRODUCT", geo.outputs["Normal"], to_c), 0.0)
    att = math("SUBTRACT", 1.0, math("MULTIPLY", ao, cosb))
    out = N.new("NodeGroupOutput")
    L.new(att, out.inputs[0])
    return ng


def math_pi() -> float:
    return math.pi


def casters(scene) -> list:
    return [o for o in scene.objects if getattr(o, "prt_shadow_caster", False) and storage.is_baked(o)]


def attach(mat, groups) -> bool:
    """Scale ``mat``'s preview radiance by the attenuation of ``groups`` (replacing an earlier
    set). Returns True when the material is a preview material."""
    tree = mat.node_tree
    em = tree.nodes.get(materials.EMISSION_NODE) if tree else None
    if em is None:
        return False
    detach(mat)
    if not groups:
        return True
    link = em.inputs["Color"].links[0] if em.inputs["Color"].is_linked else None
    if link is None:
        return True
    src = link.from_socket
    factor = None
    for k, g in enumerate(groups):
        node = tree.nodes.new("ShaderNodeGroup")
        node.node_tree = g
        node.name = node.label = f"{SCALE_NODE} {k}"
        node.location = (em.location.x - 450, em.location.y - 200 - 150 * k)
        if factor is None:
            factor = node.outputs[0]
        else:
            m = tree.nodes.new("ShaderNodeMath")
            m.operation = "MULTIPLY"
            m.name = m.label = f"{SCALE_NODE} × {k}"
            tree.links.new(factor, m.inputs[0])
            tree.links.new(node.outputs[0], m.inputs[1])
            factor = m.outputs[0]
    scale = tree.nodes.new("ShaderNodeVectorMath")
    scale.operation = "SCALE"
    scale.name = scale.label = SCALE_NODE
    scale.location = (em.location.x - 200, em.location.y - 150)
    tree.links.new(src, scale.inputs[0])
    tree.links.new(factor, scale.inputs["Scale"])
    tree.links.new(scale.outputs["Vector"], em.inputs["Color"])
    return True


def detach(mat) -> None:
    """Remove the shadow nodes from ``mat``, reconnecting the radiance to the Emission."""
    tree = mat.node_tree
    if tree is None:
        return
    scale = tree.nodes.get(SCALE_NODE)
    em = tree.nodes.get(materials.EMISSION_NODE)
    if scale is not None and em is not None and scale.inputs[0].is_linked:
        tree.links.new(scale.inputs[0].links[0].from_socket, em.inputs["Color"])
    for n in [n for n in tree.nodes if n.name.startswith(SCALE_NODE)]:
        tree.nodes.remove(n)


def attach_all(scene) -> int:
    """Rebuild every caster's group and attach the set to every preview material of the
    scene's other objects. Returns the number of materials changed."""
    cs = casters(scene)
    names = {o.name for o in cs}
    mats = [m for obj in scene.objects if obj.name not in names for m in materials.preview_materials(obj)]
    if not mats:  # nothing previewed yet: the groups are built when a preview is set up
        return 0
    groups = [g for g in (caster_group(o) for o in cs) if g is not None]
    return sum(attach(m, groups) for m in mats)


def _group_for(obj):
    ng = bpy.data.node_groups.get(GROUP_PREFIX + obj.name)
    return ng if ng is not None else caster_group(obj)


def attach_to(obj, scene) -> None:
    """Give ``obj``'s (new) preview materials the shadows of the scene's casters (the preview's
    set-up calls this; a caster itself is not darkened by its own field)."""
    if getattr(obj, "prt_shadow_caster", False):
        return
    cs = casters(scene)
    if not cs:
        return
    groups = [g for g in (_group_for(o) for o in cs) if g is not None]
    for mat in materials.preview_materials(obj):
        attach(mat, groups)


class ShadowFieldGroup:
    """The registry's preview entry: a shadow field never previews its own object (the caster);
    it decorates the other objects' previews (:func:`decorate`, called by every preview set-up)."""

    previews_baked_object = False
    world_frame = False

    @staticmethod
    def attribute_count(order, **_kw) -> int:
        return 0

    @staticmethod
    def build(writer, order, **_kw):
        raise ValueError("a shadow field has no preview of its own: it darkens the previews of other objects")

    @staticmethod
    def write_inputs(mat, L_obj, order) -> None:
        pass

    @staticmethod
    def decorate(obj, scene) -> None:
        attach_to(obj, scene)
