"""The LDPRT preview: node group ``"PRT LDPRT (order N, K lobes)"`` (``docs/ldprt.md``).

Per lobe k the group reads the attributes ``_prt_ldprt_{k}_{j}`` (``core/ldprt_attrs.py``):

1. the tangent-space axis ``(w of j = 0, 1, 2)`` → ``0.5·a + 0.5`` → a **Normal Map** node
   (tangent space, empty UV map = the render UV map): the world-space axis of the *deformed*
   surface, ``normalize(x T + y B + z N)``;
2. per band l an **Environment Texture** (equirect, Linear: Blender samples it without
   mipmaps, so the u seam of the mapping shows no artefact) of band image l
   (:mod:`.band_images`) at that axis with its latitude scaled by 32/34, which puts the
   lookup inside the band image's rows across the poles: ``T_l(s_k)`` RGB, times the band's
   RGB coefficient ``z_kl`` (xyz of ``_prt_ldprt_{k}_{l}``);

and outputs ``Radiance = Σ_k Σ_l z_kl T_l(s_k)``. The lighting lives in the shared band images
(world frame), so there are no per-material inputs and the object's rotation needs no update.

Attribute budget: ``K · max(n, 3)`` attributes plus EEVEE's tangent (measured: a tangent-space
Normal Map counts as one of the 14): order 4 with 3 lobes reads 13. Over the budget the preview
falls back to the CPU colour (:func:`relight_cpu`), which relights once per lighting change from
the pose the mesh is in then (it does not follow later deformation).
"""
from __future__ import annotations

import bpy
import numpy as np

from ....core import ldprt as core_ldprt
from ....core import ldprt_attrs, tangents
from ...preview import cpu, materials
from . import band_images
from . import fit as ldprt

GROUP_VERSION = 2
TANGENT_ATTRIBUTES = 1     # what EEVEE counts for the Normal Map's tangent (measured)


class LdprtGroup:
    kind = "ldprt"
    preview_priority = 1     # an object with LDPRT and transfer previews LDPRT

    @staticmethod
    def attribute_count(order: int, lobes: int = 1) -> int:
        return ldprt_attrs.attribute_count(order, lobes) + TANGENT_ATTRIBUTES

    @staticmethod
    def group_name(order: int, lobes: int) -> str:
        return f"PRT LDPRT (order {int(order)}, {int(lobes)} lobe{'s' if int(lobes) != 1 else ''})"

    @staticmethod
    def variant(writer, obj) -> dict:
        """The group's parameters besides the order for ``obj``'s fit."""
        return {"lobes": int(writer.lobes(obj) or 1)}

    @staticmethod
    def label(order: int, lobes: int = 1) -> str:
        return f"order {order}, {lobes} lobe{'s' if lobes != 1 else ''}"

    @classmethod
    def needs_rebuild(cls, obj, writer) -> bool:
        """Some preview material of ``obj`` shows a group of another (order, lobes)."""
        want = cls.group_name(writer.order(obj) or 0, writer.lobes(obj) or 0)
        for mat in materials.preview_materials(obj, own=True):
            node = mat.node_tree.nodes.get("PRT Preview") if mat.node_tree else None
            if node is not None and node.bl_idname == "ShaderNodeGroup" and node.node_tree is not None \
                    and node.node_tree.name != want:
                return True
        return False

    @classmethod
    def build(cls, writer, order: int, lobes: int = 1):
        """The shared node group for (order, lobes), built once (rebuilt when outdated)."""
        name = cls.group_name(order, lobes)
        images = band_images.ensure(order)
        ng = bpy.data.node_groups.get(name)
        if ng is not None and ng.bl_idname == "ShaderNodeTree" and ng.get("prt_version") == GROUP_VERSION \
                and all(n.image is not None and n.image.name == images[n["prt_band"]].name
                        for n in ng.nodes if n.bl_idname == "ShaderNodeTexEnvironment"):
            return ng
        if ng is None or ng.bl_idname != "ShaderNodeTree":
            ng = bpy.data.node_groups.new(name, "ShaderNodeTree")
        ng.nodes.clear()
        ng.interface.clear()
        ng.interface.new_socket("Radiance", in_out="OUTPUT", socket_type="NodeSocketColor")
        nodes, links = ng.nodes, ng.links
        gout = nodes.new("NodeGroupOutput")

        def math_node(op, a, b=None, loc=(0, 0)):
            n = nodes.new("ShaderNodeMath")
            n.operation = op
            n.location = loc
            for i, x in enumerate((a, b)):
                if x is None:
                    continue
                if isinstance(x, (int, float)):
                    n.inputs[i].default_value = float(x)
                else:
                    links.new(x, n.inputs[i])
            return n.outputs[0]

        acc = None
        per = ldprt_attrs.per_lobe(order)
        for k in range(lobes):
            y0 = -k * 1400
            attrs = []
            for j in range(per):
                at = nodes.new("ShaderNodeAttribute")
                at.attribute_type = "GEOMETRY"
                at.attribute_name = ldprt_attrs.name(k, j)
                at.label = at.attribute_name
                at.location = (-1800, y0 - 200 * j)
                attrs.append(at)
            comb = nodes.new("ShaderNodeCombineXYZ")
            comb.location = (-1550, y0)
            for i in range(3):
                links.new(attrs[i].outputs["Alpha"], comb.inputs[i])
            enc = nodes.new("ShaderNodeVectorMath")
            enc.operation = "MULTIPLY_ADD"
            enc.inputs[1].default_value = (0.5, 0.5, 0.5)
            enc.inputs[2].default_value = (0.5, 0.5, 0.5)
            enc.location = (-1350, y0)
            links.new(comb.outputs[0], enc.inputs[0])
            nm = nodes.new("ShaderNodeNormalMap")
            nm.space = "TANGENT"
            nm.uv_map = ""
            nm.inputs["Strength"].default_value = 1.0
            nm.location = (-1150, y0)
            links.new(enc.outputs[0], nm.inputs["Color"])
            sep = nodes.new("ShaderNodeSeparateXYZ")
            sep.location = (-950, y0)
            links.new(nm.outputs["Normal"], sep.inputs[0])
            x, yy, z = sep.outputs[0], sep.outputs[1], sep.outputs[2]
            # latitude λ' = λ · 32/34, same azimuth: the Environment Texture's own equirect
            # mapping then lands on v' = (32 v + 1)/34, inside the rows across the poles
            rho = math_node("SQRT", math_node("ADD", math_node("MULTIPLY", x, x, (-750, y0 - 150)),
                                              math_node("MULTIPLY", yy, yy, (-750, y0 - 300)), (-600, y0 - 200)),
                            None, (-450, y0 - 200))
            lat = math_node("MULTIPLY", math_node("ARCTAN2", z, rho, (-300, y0 - 200)),
                            ldprt_attrs.LAT_SCALE, (-150, y0 - 200))
            c = math_node("COSINE", lat, None, (0, y0 - 100))
            dirn = nodes.new("ShaderNodeCombineXYZ")
            dirn.location = (300, y0)
            # Math Divide is safe (0 for a zero divisor): at a pole the azimuth does not matter
            links.new(math_node("MULTIPLY", c, math_node("DIVIDE", x, rho, (0, y0 + 100)), (150, y0 + 100)),
                      dirn.inputs[0])
            links.new(math_node("MULTIPLY", c, math_node("DIVIDE", yy, rho, (0, y0)), (150, y0)), dirn.inputs[1])
            links.new(math_node("SINE", lat, None, (150, y0 - 200)), dirn.inputs[2])
            for l in range(order):
                tex = nodes.new("ShaderNodeTexEnvironment")
                tex.image = images[l]
                tex.interpolation = "Linear"
                tex.projection = "EQUIRECTANGULAR"
                tex["prt_band"] = l
                tex.label = f"T{l} (lobe {k})"
                tex.location = (500, y0 - 260 * l)
                links.new(dirn.outputs[0], tex.inputs["Vector"])
                mul = nodes.new("ShaderNodeVectorMath")
                mul.operation = "MULTIPLY"
                mul.location = (650, y0 - 260 * l)
                links.new(attrs[l].outputs["Vector"], mul.inputs[0])
                links.new(tex.outputs["Color"], mul.inputs[1])
                if acc is None:
                    acc = mul.outputs[0]
                else:
                    add = nodes.new("ShaderNodeVectorMath")
                    add.operation = "ADD"
                    add.location = (850, y0 - 260 * l)
                    links.new(acc, add.inputs[0])
                    links.new(mul.outputs[0], add.inputs[1])
                    acc = add.outputs[0]
        gout.location = (1100, 0)
        links.new(acc, gout.inputs["Radiance"])
        ng["prt_version"] = GROUP_VERSION
        ng["prt_order"] = int(order)
        ng["prt_lobes"] = int(lobes)
        return ng

    @staticmethod
    def write_inputs(mat, L_obj, order: int):
        """Nothing per material: the lighting is in the shared band images (:meth:`apply_lighting`)."""

    @classmethod
    def apply_lighting(cls, obj, writer, method: str, L_world, L_obj):
        """The preview's lighting update for ``obj``: refill the band images (NODES), or relight
        on the CPU (CPU)."""
        if method == "NODES":
            band_images.fill(L_world)
        else:
            relight_cpu(obj, writer, L_obj)


def object_axes(obj, writer, depsgraph=None):
    """``(axes (V, K, 3) object space of the evaluated mesh *now*, zh (V, K, n, 3))`` of
    ``obj``'s fit: the stored tangent-space axes decoded with the current evaluated frames."""
    data = writer.read(obj)
    meta = writer.metadata(obj) or {}
    dg = depsgraph or bpy.context.evaluated_depsgraph_get()
    frames = ldprt.evaluated_frames(obj, dg, meta.get("uv_map") or "")
    if len(frames) != len(data["zh"]):
        raise ValueError(f"{obj.name!r}: the evaluated mesh has {len(frames)} vertices, the fit {len(data['zh'])}")
    return tangents.decode(data["axes_ts"], frames), data["zh"]


def relight_cpu(obj, writer, L_obj):
    """CPU fallback: exit radiance of the lobes (decoded in the current pose) into
    ``_prt_radiance``."""
    axes, zh = object_axes(obj, writer)
    order = zh.shape[2]
    L = np.zeros((order * order, 3))
    k = min(order * order, np.asarray(L_obj).shape[0])
    L[:k] = np.asarray(L_obj)[:k]
    cpu.write_radiance(obj, writer, core_ldprt.exit_radiance(axes, zh, L))
