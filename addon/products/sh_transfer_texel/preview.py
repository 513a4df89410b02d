"""The texel-bake preview (product ``sh_transfer_texel``): one node group per baked object.

``"PRT Texel · <object>"`` reads the object's coefficient images (``docs/texels.md`` §8,
packing ``rgb``: image k holds SH coefficient k of r, g, b) through its baked UV map — a UV Map
node into nine Image Texture nodes (Linear, Extend: the margins are already in the images) —
and multiplies each by the object-frame RGB lighting coefficient ``L{k}`` (a Vector input,
written by :meth:`TexelGroup.write_inputs` from :mod:`addon.handlers` like the vertex preview),
``Radiance = Σ_k L_k ⊙ T_k(uv)``. The group is per object (the images are the object's); it
reads no vertex attributes besides the UV map, so it always runs as shader nodes (order 3:
nine samplers, within EEVEE's deferred budget of ten).
"""
from __future__ import annotations

import bpy
import numpy as np

from ....core import ldprt
from ...preview.materials import GROUP_NODE
from . import writer as texel_images

GROUP_VERSION = 1
MONOMIALS = ("xx", "yy", "zz", "xy", "xz", "yz")
LDPRT_INPUTS = ("A0", "Bx", "By", "Bz") + tuple(f"Q{p}" for p in MONOMIALS)


def ldprt_inputs(L_obj) -> dict:
    """The LDPRT-map group's RGB inputs for order-3 lighting ``L_obj`` (9, 3) in the object frame:
    ``T_0 = A0``, ``T_1(s) = Σ_i s_i B_i``, ``T_2(s) = Σ_p m_p(s) Q_p`` on the unit sphere, where
    ``T_l(s) = c_l Σ_m L_lm Y_lm(s)`` (``core.ldprt.band_lighting``); exact (the band-l functions
    are homogeneous polynomials of degree l on the sphere), solved by least squares."""
    L = np.zeros((9, 3))
    L[: min(9, len(L_obj))] = np.asarray(L_obj, dtype=np.float64)[:9]
    rng = np.random.default_rng(0)
    d = rng.normal(size=(64, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    T = ldprt.band_lighting(L, d)                              # (N, 3 bands, 3 channels)
    out = {"A0": T[0, 0]}
    B = np.linalg.lstsq(d, T[:, 1], rcond=None)[0]             # (3 axes, 3 channels)
    for i, a in enumerate("xyz"):
        out[f"B{a}"] = B[i]
    M = np.stack([d[:, 0] ** 2, d[:, 1] ** 2, d[:, 2] ** 2, d[:, 0] * d[:, 1], d[:, 0] * d[:, 2],
                  d[:, 1] * d[:, 2]], axis=1)
    Q = np.linalg.lstsq(M, T[:, 2], rcond=None)[0]             # (6, 3)
    for j, p in enumerate(MONOMIALS):
        out[f"Q{p}"] = Q[j]
    return out


class TexelGroup:
    kind = "sh_transfer_texel"
    preview_priority = 2      # an object with a texel bake previews it (over vertex transfer / LDPRT)
    nodes_only = True         # no CPU fallback: the data is in images, not vertex attributes

    @staticmethod
    def attribute_count(order: int, obj_name: str = "", lobes: int = 0) -> int:
        return 2 if lobes else 1   # the UV map (+ its tangent for the Normal Map node)

    @staticmethod
    def group_name(obj_name: str) -> str:
        return texel_images.group_name(obj_name)

    @staticmethod
    def variant(writer, obj) -> dict:
        return {"obj_name": obj.name, "lobes": writer.lobes(obj)}

    @staticmethod
    def label(order: int, obj_name: str = "", lobes: int = 0) -> str:
        if lobes:
            return f"LDPRT maps, order {order}, {lobes} lobe{'s' if lobes != 1 else ''}"
        return f"texel images, order {order}"

    @staticmethod
    def _signature(writer, obj) -> str:
        """What the object's group was built from (UV map, bake date, images, LDPRT lobes)."""
        imgs = writer.images(obj)
        meta = writer.metadata(obj) or {}
        return "|".join([writer.uv_map(obj), str(meta.get("date")), f"ldprt{writer.lobes(obj)}"]
                        + [f"{k}={imgs[k].name}" for k in sorted(imgs)])

    @classmethod
    def needs_rebuild(cls, obj, writer) -> bool:
        ng = bpy.data.node_groups.get(cls.group_name(obj.name))
        return ng is None or ng.get("prt_signature") != cls._signature(writer, obj)

    @classmethod
    def build(cls, writer, order: int, obj_name: str = "", lobes: int = 0):
        obj = bpy.data.objects[obj_name]
        if lobes:
            return cls._build_ldprt(writer, order, obj, lobes)
        name = cls.group_name(obj_name)
        sig = cls._signature(writer, obj)
        ng = bpy.data.node_groups.get(name)
        if ng is not None and ng.bl_idname == "ShaderNodeTree" and ng.get("prt_version") == GROUP_VERSION \
                and ng.get("prt_signature") == sig:
            return ng
        if ng is None or ng.bl_idname != "ShaderNodeTree":
            ng = bpy.data.node_groups.new(name, "ShaderNodeTree")
        ng.nodes.clear()
        ng.interface.clear()
        ng.interface.new_socket("Radiance", in_out="OUTPUT", socket_type="NodeSocketColor")
        meta = writer.metadata(obj) or {}
        parts = list(meta.get("parts") or [])
        if meta.get("packing", "rgb") != "rgb":
            raise ValueError(f"{obj_name}: the texel preview reads 'rgb' packing (one image per coefficient), "
                             f"the bake has {meta.get('packing')!r}")
        imgs = writer.images(obj)
        n2 = order * order
        for k in range(n2):
            ng.interface.new_socket(f"L{k}", in_out="INPUT", socket_type="NodeSocketVector")
        nodes, links = ng.nodes, ng.links
        gin = nodes.new("NodeGroupInput")
        gin.location = (-900, 0)
        gout = nodes.new("NodeGroupOutput")
        gout.location = (700, 0)
        uvn = nodes.new("ShaderNodeUVMap")
        uvn.uv_map = writer.uv_map(obj)
        uvn.location = (-900, 300)
        acc = None
        for k in range(n2):
            y = -k * 260
            tex = nodes.new("ShaderNodeTexImage")
            tex.image = imgs.get(parts[k]) if k < len(parts) else None
            tex.interpolation = "Linear"
            tex.extension = "EXTEND"
            tex.location = (-600, y)
            tex.label = parts[k] if k < len(parts) else f"T{k:02d}"
            links.new(uvn.outputs["UV"], tex.inputs["Vector"])
            mul = nodes.new("ShaderNodeVectorMath")
            mul.operation = "MULTIPLY"
            mul.location = (-300, y)
            links.new(tex.outputs["Color"], mul.inputs[0])
            links.new(gin.outputs[f"L{k}"], mul.inputs[1])
            if acc is None:
                acc = mul.outputs["Vector"]
            else:
                add = nodes.new("ShaderNodeVectorMath")
                add.operation = "ADD"
                add.location = (0, y)
                links.new(acc, add.inputs[0])
                links.new(mul.outputs["Vector"], add.inputs[1])
                acc = add.outputs["Vector"]
        links.new(acc, gout.inputs["Radiance"])
        ng["prt_version"] = GROUP_VERSION
        ng["prt_order"] = order
        ng["prt_signature"] = sig
        return ng

    @classmethod
    def _build_ldprt(cls, writer, order: int, obj, lobes: int):
        """The LDPRT-map variant (``docs/texels.md`` §7): per lobe k the axis image through a
        Normal Map node (tangent space, the baked UV map) gives the world axis, turned into the
        object frame (Vector Transform); the band functions ``T_l(s) = c_l Σ_m L_lm Y_lm(s)`` are
        polynomials in s (band 0 a constant ``A0``, band 1 ``Σ_i s_i B_i``, band 2 ``Σ_p m_p(s) Q_p``
        over the monomials xx, yy, zz, xy, xz, yz), with RGB coefficient inputs written by
        :meth:`write_inputs`; ``Radiance = Σ_k Σ_l zh_kl(uv) ⊙ T_l(s_k)``."""
        if order != 3:
            raise ValueError(f"{obj.name}: the LDPRT-map preview evaluates bands 0-2 (order 3); the bake has order {order}")
        name = cls.group_name(obj.name)
        sig = cls._signature(writer, obj)
        ng = bpy.data.node_groups.get(name)
        if ng is not None and ng.bl_idname == "ShaderNodeTree" and ng.get("prt_version") == GROUP_VERSION \
                and ng.get("prt_signature") == sig:
            return ng
        if ng is None or ng.bl_idname != "ShaderNodeTree":
            ng = bpy.data.node_groups.new(name, "ShaderNodeTree")
        ng.nodes.clear()
        ng.interface.clear()
        ng.interface.new_socket("Radiance", in_out="OUTPUT", socket_type="NodeSocketColor")
        for sock in LDPRT_INPUTS:
            ng.interface.new_socket(sock, in_out="INPUT", socket_type="NodeSocketVector")
        imgs = writer.images(obj)
        uv_name = writer.uv_map(obj)
        nodes, links = ng.nodes, ng.links
        gin = nodes.new("NodeGroupInput")
        gin.location = (-1400, 0)
        gout = nodes.new("NodeGroupOutput")
        gout.location = (900, 0)
        uvn = nodes.new("ShaderNodeUVMap")
        uvn.uv_map = uv_name
        uvn.location = (-1400, 400)

        def image(part, y):
            tex = nodes.new("ShaderNodeTexImage")
            tex.image = imgs.get(part)
            tex.interpolation = "Linear"
            tex.extension = "EXTEND"
            tex.label = part
            tex.location = (-1100, y)
            links.new(uvn.outputs["UV"], tex.inputs["Vector"])
            return tex.outputs["Color"]

        def vmath(op, a, b=None, y=0, x=0):
            n = nodes.new("ShaderNodeVectorMath")
            n.operation = op
            n.location = (x, y)
            links.new(a, n.inputs[0])
            if b is not None:
                if op == "SCALE":
                    links.new(b, n.inputs["Scale"])
                else:
                    links.new(b, n.inputs[1])
            return n.outputs["Vector"]

        def mul(a, b, y=0, x=0):
            n = nodes.new("ShaderNodeMath")
            n.operation = "MULTIPLY"
            n.location = (x, y)
            links.new(a, n.inputs[0])
            links.new(b, n.inputs[1])
            return n.outputs[0]

        total = None
        for k in range(lobes):
            y0 = -k * 1600
            nm = nodes.new("ShaderNodeNormalMap")
            nm.space = "TANGENT"
            nm.uv_map = uv_name
            nm.location = (-800, y0)
            links.new(image(f"axis{k}", y0), nm.inputs["Color"])
            vt = nodes.new("ShaderNodeVectorTransform")
            vt.vector_type = "NORMAL"
            vt.convert_from, vt.convert_to = "WORLD", "OBJECT"
            vt.location = (-600, y0)
            links.new(nm.outputs["Normal"], vt.inputs["Vector"])
            s_vec = vmath("NORMALIZE", vt.outputs["Vector"], y=y0, x=-400)
            sep = nodes.new("ShaderNodeSeparateXYZ")
            sep.location = (-250, y0)
            links.new(s_vec, sep.inputs[0])
            x_, y_, z_ = sep.outputs[0], sep.outputs[1], sep.outputs[2]
            band1 = None
            for i, comp in enumerate((x_, y_, z_)):
                term = vmath("SCALE", gin.outputs[f"B{'xyz'[i]}"], comp, y=y0 - 200 * i, x=0)
                band1 = term if band1 is None else vmath("ADD", band1, term, y=y0 - 200 * i, x=150)
            band2 = None
            monos = {"xx": (x_, x_), "yy": (y_, y_), "zz": (z_, z_), "xy": (x_, y_), "xz": (x_, z_), "yz": (y_, z_)}
            for j, (p, (a, b)) in enumerate(monos.items()):
                m = mul(a, b, y=y0 - 600 - 150 * j, x=-100)
                term = vmath("SCALE", gin.outputs[f"Q{p}"], m, y=y0 - 600 - 150 * j, x=0)
                band2 = term if band2 is None else vmath("ADD", band2, term, y=y0 - 600 - 150 * j, x=150)
            lobe = None
            for l, band in enumerate((gin.outputs["A0"], band1, band2)):
                term = vmath("MULTIPLY", image(f"zh{k}_l{l}", y0 - 500 * l), band, y=y0 - 300 * l, x=400)
                lobe = term if lobe is None else vmath("ADD", lobe, term, y=y0 - 300 * l, x=550)
            total = lobe if total is None else vmath("ADD", total, lobe, y=y0, x=700)
        links.new(total, gout.inputs["Radiance"])
        ng["prt_version"] = GROUP_VERSION
        ng["prt_order"] = order
        ng["prt_signature"] = sig
        return ng

    @classmethod
    def write_inputs(cls, mat, L_obj: np.ndarray, order: int):
        node = mat.node_tree.nodes.get(GROUP_NODE) if mat.node_tree else None
        if node is None:
            return
        if node.inputs.get("A0") is not None:      # the LDPRT-map variant
            for name, v in ldprt_inputs(L_obj).items():
                node.inputs[name].default_value = tuple(float(x) for x in v)
            return
        for k in range(order * order):
            sock = node.inputs.get(f"L{k}")
            if sock is not None:
                v = L_obj[k] if k < len(L_obj) else (0.0, 0.0, 0.0)
                sock.default_value = tuple(float(x) for x in v)
