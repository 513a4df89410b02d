"""The ``sh_transfer`` preview node group, :class:`TransferGroup` (the registry's
``GROUPS["sh_transfer"]``), and the interface every product's preview entry follows.

An entry relights a product's stored attributes in the shader (EEVEE and Cycles):

- ``attribute_count(order)``: the vec4 attributes its group reads (for the shared
  14-attribute budget check, :mod:`.cpu`);
- ``build(writer, order)``: the shared node group (built once, rebuilt when outdated); its
  output socket ``Radiance`` (Color) is the relit colour;
- ``write_inputs(mat, L_obj, order)``: write per-material lighting into the group node
  :data:`GROUP_NODE` of a preview material (a no-op for groups that read world-frame lighting);
- optional ``world_frame = True`` with ``apply_world(L_world)``: the group reads the world-frame
  lighting from shared data and rotates it per object in the shader, so a lighting change is
  one ``apply_world`` call and an object's rotation needs no update (:mod:`addon.handlers`).

``sh_transfer`` (:class:`TransferGroup`): the group ``"PRT Preview (order N)"`` (N ≤ 4) reads
the transfer attributes ``_prt_t{c}_{k}`` with Attribute nodes (type Geometry), the world-frame
lighting from the shared image :mod:`.sh_image` (Image Texture nodes, Closest, one per value),
the object's axes from Vector Transform nodes (Object → World, normalised: the matrix of the
object *being drawn*, so a collection instance, a Geometry Nodes instance or a linked duplicate
gets its own frame), rotates the lighting into the object frame (:mod:`.rotation`) and outputs
``Radiance = Σ_i T_i ⊙ L_obj,i`` (per channel). No per-material inputs.
"""
from __future__ import annotations

import bpy

from ....core import packing
from ...preview import cpu, materials, rotation, sh_image
from ...preview.materials import GROUP_NODE  # noqa: F401  (the group node in a preview material)

GROUP_VERSION = 2              # 1: lighting as per-material group inputs (rotated on the CPU)
CHANNELS = packing.CHANNELS
_AXES = ((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0))


class _Net:
    """A little builder of shader-node arithmetic (sockets or constants in, sockets out),
    laying nodes out in columns so the group stays readable when opened."""

    def __init__(self, tree):
        self.nodes, self.links = tree.nodes, tree.links
        self._rows: dict = {}
        self._sep: dict = {}

    def node(self, idname, column, **props):
        n = self.nodes.new(idname)
        for k, v in props.items():
            setattr(n, k, v)
        row = self._rows.get(column, 0)
        self._rows[column] = row + 1
        n.location = (260 * column, -170 * row)
        n.hide = True
        return n

    def _set(self, sock, value):
        if hasattr(value, "node"):          # a socket
            self.links.new(value, sock)
        elif sock.type == "VECTOR" or sock.type == "RGBA":
            v = (value,) * 3 if isinstance(value, (int, float)) else tuple(value)
            sock.default_value = v[: len(sock.default_value)] if sock.type == "VECTOR" else (*v[:3], 1.0)
        else:
            sock.default_value = float(value)

    def vmath(self, op, column, a, b=None, c=None, scale=None):
        n = self.node("ShaderNodeVectorMath", column, operation=op)
        for i, v in ((0, a), (1, b), (2, c)):
            if v is not None:
                self._set(n.inputs[i], v)
        if scale is not None:
            self._set(n.inputs[3], scale)
        return n.outputs[0]

    def math(self, op, column, a, b=None):
        n = self.node("ShaderNodeMath", column, operation=op)
        self._set(n.inputs[0], a)
        if b is not None:
            self._set(n.inputs[1], b)
        return n.outputs[0]

    def separate(self, vec, column):
        key = vec.as_pointer()
        if key not in self._sep:
            n = self.node("ShaderNodeSeparateXYZ", column)
            self.links.new(vec, n.inputs[0])
            self._sep[key] = n.outputs
        return self._sep[key]

    def combine(self, column, x, y, z):
        n = self.node("ShaderNodeCombineXYZ", column)
        for i, v in enumerate((x, y, z)):
            self._set(n.inputs[i], v)
        return n.outputs[0]

    def mac(self, column, acc, a, b):
        """``acc + a ⊙ b`` (``acc`` None: just the product); scalars broadcast to vectors."""
        if acc is None:
            if isinstance(b, (int, float)):
                return self.vmath("SCALE", column, a, scale=b)
            return self.vmath("MULTIPLY", column, a, b)
        return self.vmath("MULTIPLY_ADD", column, a, b, acc)


class TransferGroup:
    kind = "sh_transfer"
    world_frame = True        # the lighting is rotated per object in the shader (no per-object writes)
    max_order = rotation.MAX_ORDER

    @staticmethod
    def attribute_count(order: int) -> int:
        return packing.attributes_count(order)

    @staticmethod
    def group_name(order: int) -> str:
        return f"PRT Preview (order {order})"

    @classmethod
    def is_current(cls, ng) -> bool:
        return ng is not None and ng.bl_idname == "ShaderNodeTree" and ng.get("prt_version") == GROUP_VERSION \
            and all(n.image is not None and n.image.name == sh_image.NAME
                    for n in ng.nodes if n.bl_idname == "ShaderNodeTexImage")

    @classmethod
    def needs_rebuild(cls, obj, writer) -> bool:
        """Some preview material of ``obj`` shows an outdated group (a file saved by an
        earlier version, whose lighting was per-material inputs)."""
        for mat in materials.preview_materials(obj, own=True):
            node = mat.node_tree.nodes.get(GROUP_NODE) if mat.node_tree else None
            if node is not None and node.bl_idname == "ShaderNodeGroup" and not cls.is_current(node.node_tree):
                return True
        return False

    @classmethod
    def build(cls, writer, order: int):
        """The shared node group for ``order`` (built once, rebuilt if outdated)."""
        if order > rotation.MAX_ORDER:
            raise ValueError(f"the shader-node preview supports orders up to {rotation.MAX_ORDER}, not {order}")
        name = cls.group_name(order)
        img = sh_image.image()
        ng = bpy.data.node_groups.get(name)
        if cls.is_current(ng):
            return ng
        if ng is None or ng.bl_idname != "ShaderNodeTree":
            ng = bpy.data.node_groups.new(name, "ShaderNodeTree")
        ng.nodes.clear()
        ng.interface.clear()
        ng.interface.new_socket("Radiance", in_out="OUTPUT", socket_type="NodeSocketColor")
        net = _Net(ng)
        # The transfer, one RGB vector per coefficient: T_i = (t_r,i, t_g,i, t_b,i).
        layout = writer.layout(order)
        comps = {}
        for c in CHANNELS:
            for k in range(layout.per_channel):
                at = net.node("ShaderNodeAttribute", 0, attribute_type="GEOMETRY",
                              attribute_name=layout.name(c, k), label=layout.name(c, k))
                xyz = net.separate(at.outputs["Vector"], 1)
                for j in range(4):
                    comps[c, 4 * k + j] = xyz[j] if j < 3 else at.outputs["Alpha"]
        T = [net.combine(2, *(comps[c, i] for c in CHANNELS)) for i in range(order * order)]
        # The world-frame lighting values (rotation.shader_values), one texel each.
        values = []
        for i in range(rotation.value_count(order)):
            tex = net.node("ShaderNodeTexImage", 0, image=img, interpolation="Closest", extension="EXTEND",
                           label=f"value {i}")
            u, v = sh_image.texel_uv(i)
            ng.links.new(net.combine(-1, u, v, 0.0), tex.inputs["Vector"])
            values.append(tex.outputs["Color"])
        # The object's axes in world space (the drawn object's or instance's matrix).
        q = []
        for axis in _AXES:
            vt = net.node("ShaderNodeVectorTransform", 3, vector_type="VECTOR", convert_from="OBJECT",
                          convert_to="WORLD")
            vt.inputs["Vector"].default_value = axis
            q.append(net.vmath("NORMALIZE", 4, vt.outputs["Vector"]))
        radiance = net.mac(20, None, T[0], values[0])
        vi = 1
        for band in rotation.plan(order):
            lam = values[vi:vi + len(band.monomials)]
            vi += len(band.monomials)
            g = [cls._band_lighting_at(net, band, lam, q, n) for n in band.dirs]
            for m in range(2 * band.l + 1):
                L_m = None
                for k, w in enumerate(band.W[m]):
                    if w != 0.0:
                        L_m = net.mac(18, L_m, g[k], float(w)) if L_m is not None else \
                            net.vmath("SCALE", 18, g[k], scale=float(w))
                if L_m is not None:
                    radiance = net.mac(20, radiance, T[band.first + m], L_m)
        gout = ng.nodes.new("NodeGroupOutput")
        gout.location = (260 * 21, 0)
        ng.links.new(radiance, gout.inputs["Radiance"])
        ng["prt_version"] = GROUP_VERSION
        ng["prt_order"] = order
        return ng

    @staticmethod
    def _band_lighting_at(net, band, lam, q, n):
        """``g_l(w')`` (RGB) at ``w' = Σ_a n_a q_a``: Horner over the leading variable,
        ``Σ_a w_a · Σ_μ Λ_μ w^μ / w_a``."""
        w = None
        for a, s in enumerate(n):
            if s == 0:
                continue
            if w is None:
                w = q[a] if s > 0 else net.vmath("SCALE", 5, q[a], scale=-1.0)
            else:
                w = net.vmath("ADD" if s > 0 else "SUBTRACT", 5, w, q[a])
        xyz = net.separate(w, 6)
        memo = {}

        def mono(e):
            """Socket of ``w^e`` (None for the constant 1)."""
            if sum(e) == 0:
                return None
            if sum(e) == 1:
                return xyz[e.index(1)]
            if e not in memo:
                lead = next(i for i in range(3) if e[i])
                rest = tuple(v - (i == lead) for i, v in enumerate(e))
                memo[e] = net.math("MULTIPLY", 7 + sum(e), mono(rest), xyz[lead])
            return memo[e]

        out = None
        for a in range(3):
            S = None
            for mu, L in zip(band.monomials, lam):
                if next(i for i in range(3) if mu[i]) != a:
                    continue
                rest = tuple(v - (i == a) for i, v in enumerate(mu))
                f = mono(rest)
                S = (L if S is None else net.vmath("ADD", 12, S, L)) if f is None else net.mac(12, S, f, L)
            if S is not None:
                out = net.mac(14, out, xyz[a], S)
        return out

    @staticmethod
    def write_inputs(mat, L_obj, order: int):
        """Nothing per material: the lighting is the shared world-frame image (:meth:`apply_world`)."""

    @staticmethod
    def apply_world(L_world) -> bool:
        """A new world lighting for every shader-node transfer preview: refill the image."""
        return sh_image.fill(L_world)

    @classmethod
    def apply_lighting(cls, obj, writer, method: str, L_world, L_obj):
        """``obj``'s preview update: the shared image (NODES), or the CPU colour (CPU)."""
        if method == "NODES":
            sh_image.fill(L_world)
        else:
            cpu.relight(obj, writer, L_obj)

