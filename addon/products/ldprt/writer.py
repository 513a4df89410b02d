"""Storage of LDPRT lobes: POINT ``FLOAT_COLOR`` attributes ``_prt_ldprt_{k}_{j}`` with the
axes in the rest pose's **tangent space** (``core/ldprt_attrs.py`` has the packing,
``core/tangents.py`` the frames, ``docs/ldprt.md`` the whole story).

:class:`LdprtWriter` is an :class:`~.mesh_attributes.AttributeWriter` for the layout of
(order, lobes): it writes, reads, removes and checks the staleness of its own attributes only,
on the object's mesh or on its own helper mesh copied in by the ``PRT LDPRT`` Geometry Nodes
modifier (the same helper mechanism as the transfer, :mod:`.helpers`). Its metadata entry is
``obj["prt_bake"]["ldprt"]``.

Tangent frames need a UV map. The axes are encoded with the mesh's render UV map (the one a
Normal Map node with an empty UV map uses); a mesh without UV maps gets the generated
:data:`UV_NAME` (``_prt_ldprt_uv``, a per-face box projection: ``core.tangents.box_uv``),
which :meth:`LdprtWriter.clear` removes again. The user's UV maps are never changed.

Staleness differs from the transfer's on purpose: deforming the mesh (armature, lattice, shape
keys) is what LDPRT is for, so the *evaluated* positions are not compared; the rest shape is
(the positions of the object's own mesh, ``rest_positions_hash``), with the vertex count, the
topology, the UV map the axes were encoded with and the transfer bake they were fitted to.
"""
from __future__ import annotations

import datetime

import numpy as np

from ....core import ldprt_attrs
from ...storage import helpers, metadata, owner
from ...storage.mesh_attributes import ATTR_DOMAIN, ATTR_TYPE, AttributeWriter, evaluated_vertex_count, forget_geometry, positions_hash, read_positions, remove_attributes, restore_color_names

KIND = "ldprt"
UV_NAME = ldprt_attrs.UV_NAME
ERROR_ATTR = ldprt_attrs.ERROR_ATTR
MODIFIER_NAME = "PRT LDPRT"
ORDER_KEY = "prt_ldprt_order"
LOBES_KEY = "prt_ldprt_lobes"
TANGENT_NOTE = ("axis_ts = (a.T, a.B, a.N) in the rest pose: T the MikkTSpace tangent of the UV map, "
                "N the corner normal, B = sign * cross(N, T); world axis = normalize(x T + y B + z N) "
                "with the deformed frame (Blender's Normal Map node, tangent space; glTF TANGENT)")
PACKING_NOTE = ("_prt_ldprt_{k}_{j}: xyz = RGB coefficient z of lobe k, band j (0 for j >= order); "
                "w = component j of lobe k's tangent-space axis (j < 3, else 0); "
                "_prt_ldprt_error (POINT FLOAT): relative L2 fit error")


def rest_positions_hash(obj) -> str | None:
    """Hash of the positions of ``obj``'s own mesh (the rest shape: before modifiers, shape
    keys and armatures)."""
    mesh = getattr(obj, "data", None)
    if getattr(obj, "type", None) != "MESH" or mesh is None:
        return None
    return positions_hash(read_positions(mesh))


def render_uv_name(mesh) -> str | None:
    """The UV map a Normal Map node with an empty UV map reads (the render-active one)."""
    layers = getattr(mesh, "uv_layers", None)
    if not layers:
        return None
    for uv in layers:
        if uv.active_render:
            return uv.name
    return layers[0].name


class LdprtWriter(AttributeWriter):
    """LDPRT's :class:`AttributeWriter` (see the module docstring). ``array`` is ``"axes"``;
    :meth:`write` takes the tangent-space axes, the coefficients and the error together."""

    def __init__(self):
        # not AttributeWriter.__init__: this layout is per (order, lobes), not one Layout
        self.kind = KIND
        self.pattern = ldprt_attrs.PATTERN
        self.array = "axes"
        self.modifier_name = MODIFIER_NAME
        self.order_key = ORDER_KEY
        self.lobes_key = LOBES_KEY

    # ---- layout
    def layout(self, order: int):
        raise TypeError("the LDPRT layout is per (order, lobes): use names(order, lobes)")

    def names(self, order: int, lobes: int = ldprt_attrs.MAX_LOBES) -> list[str]:
        """The vec4 attribute names of a fit of ``order`` with ``lobes`` lobes."""
        return ldprt_attrs.names(order, lobes)

    def owns_name(self, name: str) -> bool:
        return ldprt_attrs.owns(name)

    # ---- one mesh
    def write_mesh(self, mesh, axes_ts, zh, error=None) -> list[str]:
        """Write tangent-space axes (V, K, 3), coefficients (V, K, n, 3) and the error (V,)
        onto ``mesh`` (replacing this layout's previous attributes); tags the mesh."""
        zh = np.asarray(zh, dtype=np.float32)
        if zh.ndim != 4 or zh.shape[0] != len(mesh.vertices):
            raise ValueError(f"zh has shape {zh.shape}; mesh {mesh.name!r} has {len(mesh.vertices)} vertices")
        packed = ldprt_attrs.pack(axes_ts, zh)
        if not all(np.isfinite(v).all() for v in packed.values()):
            raise ValueError("LDPRT lobes contain NaN or infinite values")
        self.remove_mesh(mesh)
        cols = mesh.color_attributes
        active, default = cols.active_color_name, cols.default_color_name
        for name, values in packed.items():
            mesh.attributes.new(name, ATTR_TYPE, ATTR_DOMAIN).data.foreach_set("color", values)
        if error is not None:
            e = np.ascontiguousarray(np.asarray(error, dtype=np.float32).reshape(-1))
            mesh.attributes.new(ERROR_ATTR, "FLOAT", ATTR_DOMAIN).data.foreach_set("value", e)
        restore_color_names(mesh, active, default)
        mesh[self.order_key] = int(zh.shape[2])
        mesh[self.lobes_key] = int(zh.shape[1])
        mesh.update()
        return list(packed)

    def mesh_order(self, mesh) -> int | None:
        return int(mesh[self.order_key]) if self.order_key in mesh else None

    def mesh_lobes(self, mesh) -> int | None:
        return int(mesh[self.lobes_key]) if self.lobes_key in mesh else None

    def read_mesh(self, mesh, order: int | None = None, lobes: int | None = None) -> dict:
        """``{"axes_ts" (V, K, 3), "zh" (V, K, n, 3), "error" (V,) or None}`` from ``mesh``
        (original or evaluated: pass ``order`` and ``lobes`` for an evaluated mesh)."""
        order = self.mesh_order(mesh) if order is None else int(order)
        lobes = self.mesh_lobes(mesh) if lobes is None else int(lobes)
        if order is None or lobes is None:
            raise ValueError(f"mesh {mesh.name!r} has no LDPRT attributes")
        v = len(mesh.vertices)
        arrays = {}
        for name in self.names(order, lobes):
            attr = mesh.attributes.get(name)
            if attr is None or attr.data_type != ATTR_TYPE or attr.domain != ATTR_DOMAIN:
                raise ValueError(f"mesh {mesh.name!r} lacks attribute {name!r} (LDPRT order {order}, {lobes} lobes)")
            buf = np.empty(v * 4, dtype=np.float32)
            attr.data.foreach_get("color", buf)
            arrays[name] = buf
        axes_ts, zh = ldprt_attrs.unpack(arrays, v, order, lobes)
        err = None
        attr = mesh.attributes.get(ERROR_ATTR)
        if attr is not None and attr.data_type == "FLOAT" and attr.domain == ATTR_DOMAIN:
            err = np.empty(v, dtype=np.float32)
            attr.data.foreach_get("value", err)
        return {"axes_ts": axes_ts, "zh": zh, "error": err}

    def remove_mesh(self, mesh) -> int:
        n = remove_attributes(mesh, self.mesh_names(mesh))
        for key in (self.order_key, self.lobes_key):
            if key in mesh:
                del mesh[key]
        return n

    # ---- one object
    def lobes(self, obj) -> int | None:
        meta = self.metadata(obj)
        if meta and meta.get("lobes"):
            return int(meta["lobes"])
        mesh = self.storage_mesh(obj)
        return self.mesh_lobes(mesh) if mesh is not None else None

    def read(self, obj) -> dict:
        """``obj``'s own stored lobes (tangent-space axes; see :meth:`read_mesh`)."""
        mesh = self.storage_mesh(obj)
        if mesh is None:
            raise ValueError(f"object {obj.name!r} has no LDPRT fit of its own")
        meta = self.metadata(obj) or {}
        return self.read_mesh(mesh, meta.get("order"), meta.get("lobes"))

    def stale_reason(self, obj, meta=None, depsgraph=None, topology=None, positions=None) -> str | None:
        """Why ``obj``'s LDPRT no longer fits it (None: up to date or not fitted). Deformation
        is not staleness (module docstring); ``positions`` is ignored."""
        meta = self.metadata(obj) if meta is None else meta
        if meta is None:
            return None
        st = self.storage(obj)
        if st is None:
            return "the LDPRT attributes are missing"
        if not st.owned:
            return self.not_owned_reason(obj)
        try:
            names = self.names(int(meta.get("order")), int(meta.get("lobes")))
        except (TypeError, ValueError):
            return "the LDPRT metadata is unreadable"
        if any(st.mesh.attributes.get(n) is None for n in names):
            return "the LDPRT attributes are incomplete"
        baked_v = int(meta.get("vertex_count", -1))
        if len(st.mesh.vertices) != baked_v:
            return f"stored data has {len(st.mesh.vertices)} vertices, the fit had {baked_v}"
        now_v = evaluated_vertex_count(obj, depsgraph)
        if now_v is not None and now_v != baked_v:
            return f"evaluated mesh has {now_v} vertices, the fit had {baked_v} (modifiers or mesh changed)"
        if topology is not None and topology != meta.get("topology_hash"):
            return "the mesh topology changed since the fit"
        rest = meta.get("rest_positions_hash")
        if rest and rest_positions_hash(obj) != rest:
            return "the mesh was edited since the fit (its rest shape changed)"
        uv = meta.get("uv_map")
        if uv and render_uv_name(obj.data) != uv:
            return f"the UV map {uv!r} the axes are encoded with is gone or no longer the render UV map"
        src = (meta.get("source") or {}).get("date")
        tmeta = metadata.read(obj, "sh_transfer")
        if src and tmeta is not None and tmeta.get("date") and tmeta.get("date") != src:
            return "the transfer was baked again after the LDPRT fit (fit it again)"
        return None

    # ---- writing and clearing
    def storage_entry(self, order: int, lobes: int, storage: str, inp, obj) -> dict:
        return {
            "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
            "vertex_count": int(inp.vertex_count),
            "topology_hash": str(inp.topology_hash),
            "rest_positions_hash": rest_positions_hash(obj),
            "object_space": False,
            "axes_space": "tangent",
            "tangent_space": TANGENT_NOTE,
            "storage": storage,
            "packing": {"attributes": self.names(order, lobes), "type": ATTR_TYPE, "domain": ATTR_DOMAIN,
                        "error_attribute": ERROR_ATTR, "layout": PACKING_NOTE},
        }

    def write(self, obj, inp, lobes_data: dict, entry: dict) -> str:
        """Store ``obj``'s lobes: ``lobes_data`` = ``{"axes_ts", "zh", "error"}`` (evaluated
        vertices) and its metadata ``entry`` (the storage block is added here). Keeps the
        generated UV map. Returns the storage kind."""
        zh = np.asarray(lobes_data["zh"])
        order, lobes = int(zh.shape[2]), int(zh.shape[1])
        self._clear_data(obj)
        if inp.store_on_mesh:
            self.write_mesh(obj.data, lobes_data["axes_ts"], zh, lobes_data.get("error"))
            owner.stamp(obj.data, self.kind, obj)
            where = "mesh"
        else:
            helper = helpers.make_helper(obj, self.kind, inp.local_positions, inp.faces)
            self.write_mesh(helper.data, lobes_data["axes_ts"], zh, lobes_data.get("error"))
            helpers.ensure_copy_modifier(obj, self.modifier_name, helper, self.names(order, lobes),
                                         f"ldprt order {order} x{lobes}")
            where = "helper"
        metadata.write(obj, self.kind, {**entry, **self.storage_entry(order, lobes, where, inp, obj)})
        obj[self.order_key] = order
        forget_geometry(obj)
        obj.update_tag()
        return where

    def sync_modifier(self, obj, extra=None) -> bool:
        st = self.storage(obj)
        order, lobes = self.order(obj), self.lobes(obj)
        if st is None or st.where != "helper" or not st.owned or order is None or lobes is None:
            return False
        names = self.names(order, lobes)
        if extra is None:
            extra = [a.name for a in st.mesh.attributes if a.name not in names and not a.name.startswith(".")
                     and a.data_type == ATTR_TYPE and a.domain == ATTR_DOMAIN]
        extra = sorted(set(extra) - set(names))
        label = f"ldprt order {order} x{lobes}" + "".join(f" + {e}" for e in extra)
        helpers.ensure_copy_modifier(obj, self.modifier_name, st.holder, names + extra, label)
        return True

    def _clear_data(self, obj) -> bool:
        return AttributeWriter.clear(self, obj)

    def clear(self, obj) -> bool:
        """Remove ``obj``'s LDPRT (see :meth:`AttributeWriter.clear`) and the generated UV map
        (when no other object uses the mesh)."""
        changed = self._clear_data(obj)
        mesh = getattr(obj, "data", None) if getattr(obj, "type", None) == "MESH" else None
        if mesh is not None and mesh.library is None and not owner.shared(mesh):
            changed = remove_generated_uv(mesh) or changed
        return changed


def remove_generated_uv(mesh) -> bool:
    uv = mesh.uv_layers.get(UV_NAME)
    if uv is None:
        return False
    mesh.uv_layers.remove(uv)
    return True


WRITER = LdprtWriter()
