"""Vertex-domain storage of a bake product: POINT ``FLOAT_COLOR`` (vec4) attributes.

An :class:`AttributeWriter` stores one product array ``(V, n, 3)`` in the object frame with a
:class:`core.packing.Layout` (e.g. ``_prt_t{c}_{k}`` for transfer), and it writes, reads,
removes and checks the staleness of **its own layout only**: other products' attributes (e.g.
a future ``_prt_ldprt_*``) and the user's own attributes survive re-baking or clearing it.

Where the data lives (``storage`` in the product's metadata entry):

``"mesh"``
    On the object's own mesh (``obj.data``): the evaluated topology equals the original mesh
    and no other object uses that mesh at bake time. The mesh gets an owner tag
    (:mod:`.owner`) and the product's order key.
``"helper"``
    On a hidden helper mesh with the evaluated topology (generative modifiers, or a mesh
    shared by several objects: each object gets its own helper), copied onto the evaluated
    mesh by the product's copy modifier (:mod:`.helpers`).

Either way the *evaluated* mesh carries the attributes, so an EEVEE Attribute node (type
Geometry) reads them by name. A holder shared with another object (a linked duplicate's mesh,
a copied object's helper) is only ever read by the object that owns it, and only its owner
removes data from it.

Staleness (:meth:`AttributeWriter.stale_reason`): the stored data must be complete and match
the vertex count, the topology hash (bake time) and the positions hash of the evaluated mesh
(vertex edits that keep the topology, issue 7 item 9). The positions hash of an object's
evaluated mesh is memoised per object and forgotten on its geometry updates
(:func:`forget_geometry`, called by the depsgraph handler).
"""
from __future__ import annotations

import dataclasses
import datetime
import hashlib

import numpy as np

from ...core import packing, sh
from . import helpers, metadata, owner
import bpy

ATTR_TYPE = helpers.ATTR_TYPE
ATTR_DOMAIN = helpers.ATTR_DOMAIN


# ---------------------------------------------------------------- hashes
def topology_hash(faces, vertex_count: int) -> str:
    """Short stable hash of the triangle index list (loop_triangles) and the vertex count."""
    f = np.ascontiguousarray(np.asarray(faces, dtype=np.int32))
    h = hashlib.blake2b(digest_size=8)
    h.update(np.int64(vertex_count).tobytes())
    h.update(f.tobytes())
    return h.hexdigest()


def positions_hash(positions) -> str:
    """Short stable hash of ``(V, 3)`` float32 object-space vertex positions."""
    p = np.ascontiguousarray(np.asarray(positions, dtype=np.float32))
    return hashlib.blake2b(p.tobytes(), digest_size=8).hexdigest()


def read_positions(mesh) -> np.ndarray:
    v = len(mesh.vertices)
    buf = np.empty(v * 3, dtype=np.float32)
    if v:
        mesh.attributes["position"].data.foreach_get("vector", buf)
    return buf.reshape(v, 3)


def _view_layer_depsgraph():
    return bpy.context.view_layer.depsgraph


def evaluated_mesh(obj, depsgraph=None):
    """``obj``'s evaluated mesh in ``depsgraph`` (default: the view layer's, which does not
    force an evaluation, so it is safe in ``draw()``), or None."""
    if getattr(obj, "type", None) != "MESH":
        return None
    try:
        return obj.evaluated_get(depsgraph or _view_layer_depsgraph()).data
    except (AttributeError, ReferenceError, RuntimeError):
        return None


def evaluated_vertex_count(obj, depsgraph=None) -> int | None:
    mesh = evaluated_mesh(obj, depsgraph)
    return None if mesh is None else len(mesh.vertices)


_positions_memo: dict = {}  # object session_uid -> (vertex count, positions hash)


def evaluated_positions_hash(obj, depsgraph=None) -> str | None:
    mesh = evaluated_mesh(obj, depsgraph)
    if mesh is None:
        return None
    key, v = obj.session_uid, len(mesh.vertices)
    hit = _positions_memo.get(key)
    if hit is not None and hit[0] == v:
        return hit[1]
    h = positions_hash(read_positions(mesh))
    _positions_memo[key] = (v, h)
    return h


def forget_geometry(obj=None):
    """Forget the memoised positions hash of ``obj`` (of every object when None)."""
    if obj is None:
        _positions_memo.clear()
    else:
        _positions_memo.pop(obj.session_uid, None)


def restore_color_names(mesh, active, default, removed=()):
    """Put the mesh's active/render colour attribute back after adding or removing ours:
    Blender makes a new colour attribute active/default when there is none, and the user's
    Color Attribute nodes (empty name = default) must keep reading the user's data."""
    cols = mesh.color_attributes
    active = "" if active in removed else active
    default = "" if default in removed else default
    if cols.active_color_name != active:
        cols.active_color_name = active
    if cols.default_color_name != default:
        cols.default_color_name = default


def remove_attributes(mesh, names) -> int:
    """Remove the attributes ``names`` (those present) keeping the colour-name choices."""
    names = [n for n in names if mesh.attributes.get(n) is not None]
    if not names:
        return 0
    cols = mesh.color_attributes
    active, default = cols.active_color_name, cols.default_color_name
    for n in names:
        mesh.attributes.remove(mesh.attributes[n])
    restore_color_names(mesh, active, default, removed=set(names))
    return len(names)


def write_color_attribute(mesh, name, rgba):
    """Write ``(V*4,)`` float32 into the POINT ``FLOAT_COLOR`` attribute ``name`` (created or
    re-created with that type), keeping the colour-name choices."""
    attr = mesh.attributes.get(name)
    if attr is not None and (attr.data_type != ATTR_TYPE or attr.domain != ATTR_DOMAIN):
        remove_attributes(mesh, [name])
        attr = None
    if attr is None:
        cols = mesh.color_attributes
        active, default = cols.active_color_name, cols.default_color_name
        attr = mesh.attributes.new(name, ATTR_TYPE, ATTR_DOMAIN)
        restore_color_names(mesh, active, default)
    attr.data.foreach_set("color", np.ascontiguousarray(rgba, dtype=np.float32).reshape(-1))
    return attr


# ---------------------------------------------------------------- the writer
@dataclasses.dataclass
class Storage:
    """Where an object's data of one product is: ``where`` ("mesh" | "helper"), the ``holder``
    (the object's mesh or the helper object), the ``mesh`` with the attributes, and whether
    the object ``owned`` it (else it is a copy's view of another object's data)."""

    where: str
    holder: object
    mesh: object
    owned: bool


class AttributeWriter:
    """Stores one product array as vec4 attributes; see the module docstring.

    kind : the product's registry kind (metadata entry, owner tags).
    pattern : the layout's name pattern (``"{c}"``, ``"{k}"``), e.g. ``"_prt_t{c}_{k}"``.
    array : the product array it stores (``ProductResult.arrays[target][array]``).
    modifier_name : the object's copy modifier for helper storage.
    order_key : custom property with the order on the object and the storage mesh (quick checks).
    """

    def __init__(self, kind: str, pattern: str, array: str, modifier_name: str, order_key: str):
        self.kind = kind
        self.pattern = pattern
        self.array = array
        self.modifier_name = modifier_name
        self.order_key = order_key
        self._any = packing.Layout(pattern, 1)

    # ---- layout
    def layout(self, order: int) -> packing.Layout:
        return packing.Layout.for_order(self.pattern, order)

    def names(self, order: int) -> list[str]:
        """Attribute names of a bake of ``order``: r first (k ascending), then g, then b."""
        return self.layout(order).names()

    def owns_name(self, name: str) -> bool:
        return self._any.owns(name)

    def mesh_names(self, mesh) -> list[str]:
        """This layout's attributes present on ``mesh`` (any order, any leftover)."""
        return [a.name for a in mesh.attributes if self.owns_name(a.name)]

    # ---- one mesh
    def write_mesh(self, mesh, array) -> list[str]:
        """Write ``(V, n², 3)`` onto ``mesh`` (V must equal its vertex count), replacing this
        layout's previous attributes (other orders too); tags the mesh with the order."""
        a = np.asarray(array, dtype=np.float32)
        if a.ndim != 3:
            raise ValueError(f"{self.array} must have shape (V, n², 3), got {a.shape}")
        if a.shape[0] != len(mesh.vertices):
            raise ValueError(f"{self.array} has {a.shape[0]} vertices but mesh {mesh.name!r} has "
                             f"{len(mesh.vertices)}")
        order = sh.order_from_num_coeffs(a.shape[1])
        packed = self.layout(order).pack(a)
        self.remove_mesh(mesh)
        cols = mesh.color_attributes
        active, default = cols.active_color_name, cols.default_color_name
        for name, values in packed.items():
            mesh.attributes.new(name, ATTR_TYPE, ATTR_DOMAIN).data.foreach_set("color", values)
        restore_color_names(mesh, active, default)
        mesh[self.order_key] = order
        mesh.update()
        return list(packed)

    def mesh_order(self, mesh) -> int | None:
        """Order stored on ``mesh`` (its order tag, else inferred from the attribute count)."""
        if self.order_key in mesh:
            return int(mesh[self.order_key])
        present = set(self.mesh_names(mesh))
        k = 0
        while self._any.name("r", k) in present:
            k += 1
        return packing.order_for_vec4_count(k) if k else None

    def read_mesh(self, mesh, order: int | None = None) -> np.ndarray:
        """``(V, n², 3) float32`` from ``mesh`` (original or evaluated: pass ``order`` for an
        evaluated mesh, e.g. from the metadata). ``ValueError`` when incomplete."""
        if order is None:
            order = self.mesh_order(mesh)
            if order is None:
                raise ValueError(f"mesh {mesh.name!r} has no {self.kind} attributes")
        lay = self.layout(order)
        v = len(mesh.vertices)
        arrays = {}
        for name in lay.names():
            attr = mesh.attributes.get(name)
            if attr is None or attr.data_type != ATTR_TYPE or attr.domain != ATTR_DOMAIN:
                raise ValueError(f"mesh {mesh.name!r} lacks attribute {name!r} (order {order})")
            buf = np.empty(v * 4, dtype=np.float32)
            attr.data.foreach_get("color", buf)
            arrays[name] = buf
        return lay.unpack(arrays, v)

    def remove_mesh(self, mesh) -> int:
        """Remove this layout's attributes (every order) and the order tag. Returns the count."""
        n = remove_attributes(mesh, self.mesh_names(mesh))
        if self.order_key in mesh:
            del mesh[self.order_key]
        return n

    # ---- one object
    def metadata(self, obj) -> dict | None:
        return metadata.read(obj, self.kind)

    def modifier(self, obj):
        """The object's copy modifier for this product (helper storage), or None."""
        return helpers.copy_modifier(obj, self.modifier_name)

    def helper_object(self, obj):
        """The helper object the copy modifier reads from (owned or not), or None."""
        h = helpers.source_of(self.modifier(obj))
        return h if helpers.is_helper(h) else None

    def storage(self, obj) -> Storage | None:
        """Where ``obj``'s data of this product is, or None when there is none."""
        if getattr(obj, "type", None) != "MESH":
            return None
        helper = self.helper_object(obj)
        if helper is not None and helper.data is not None:
            return Storage("helper", helper, helper.data, owner.owns(obj, helper, self.kind))
        mesh = obj.data
        if mesh is not None and self.mesh_names(mesh):
            return Storage("mesh", mesh, mesh, owner.owns(obj, mesh, self.kind))
        return None

    def storage_mesh(self, obj):
        """The mesh holding ``obj``'s own data of this product, or None."""
        st = self.storage(obj)
        return st.mesh if st is not None and st.owned else None

    def is_baked(self, obj) -> bool:
        """``obj`` has metadata and its own stored data of this product (stale or not)."""
        return metadata.has_any(obj) and self.metadata(obj) is not None and self.storage_mesh(obj) is not None

    def order(self, obj) -> int | None:
        meta = self.metadata(obj)
        if meta and meta.get("order"):
            return int(meta["order"])
        mesh = self.storage_mesh(obj)
        return self.mesh_order(mesh) if mesh is not None else None

    def read(self, obj) -> np.ndarray:
        """Object-space ``(V_eval, n², 3)`` of ``obj``'s own stored data."""
        mesh = self.storage_mesh(obj)
        if mesh is None:
            raise ValueError(f"object {obj.name!r} has no {self.kind} bake of its own")
        return self.read_mesh(mesh, (self.metadata(obj) or {}).get("order"))

    def not_owned_reason(self, obj) -> str | None:
        """Why ``obj``'s metadata has no data of its own (a copy or linked duplicate), or None."""
        st = self.storage(obj)
        if st is None or st.owned:
            return None
        what = "mesh" if st.where == "mesh" else "helper mesh"
        return (f"its {what} holds the bake of {owner.whose(st.holder, self.kind, obj)} (a copy or linked duplicate): "
                f"bake it to give it its own")

    def stale_reason(self, obj, meta=None, depsgraph=None, topology=None, positions=None) -> str | None:
        """Why ``obj``'s bake no longer fits it, or None when it is up to date (or not baked).

        Checks the stored data (its own, complete, the baked vertex count), the evaluated
        vertex count, the topology hash when ``topology`` (current hash) is given, and the
        evaluated positions hash (``positions``: a current hash, else computed, memoised).
        """
        meta = self.metadata(obj) if meta is None else meta
        if meta is None:
            return None
        st = self.storage(obj)
        if st is None:
            return "the baked attributes are missing"
        if not st.owned:
            return self.not_owned_reason(obj)
        try:
            names = self.names(int(meta.get("order")))
        except (TypeError, ValueError):
            return "the bake metadata is unreadable"
        if any(st.mesh.attributes.get(n) is None for n in names):
            return "the baked attributes are incomplete"
        baked_v = int(meta.get("vertex_count", -1))
        if len(st.mesh.vertices) != baked_v:
            return f"stored data has {len(st.mesh.vertices)} vertices, bake had {baked_v}"
        now_v = evaluated_vertex_count(obj, depsgraph)
        if now_v is not None and now_v != baked_v:
            return f"evaluated mesh has {now_v} vertices, bake had {baked_v} (modifiers or mesh changed)"
        if topology is not None and topology != meta.get("topology_hash"):
            return "the mesh topology changed since the bake"
        baked_p = meta.get("positions_hash")
        if baked_p:
            now_p = positions if positions is not None else evaluated_positions_hash(obj, depsgraph)
            if now_p is not None and now_p != baked_p:
                return "vertex positions changed since the bake (edited or deformed)"
        return None

    # ---- writing and clearing
    def storage_entry(self, order: int, storage: str, inp) -> dict:
        """The storage block of a metadata entry."""
        return {
            "date": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
            "vertex_count": int(inp.vertex_count),
            "topology_hash": str(inp.topology_hash),
            "positions_hash": positions_hash(inp.local_positions),
            "object_space": True,
            "storage": storage,
            "packing": {"attributes": self.names(order), "type": ATTR_TYPE, "domain": ATTR_DOMAIN,
                        "layout": f"{self.pattern} holds coefficients 4k..4k+3 of channel c"},
        }

    def write(self, obj, inp, array, entry: dict) -> str:
        """Store ``obj``'s object-space ``array`` (V, n², 3) and its metadata ``entry``
        (the product's keys; the storage block is added here). Returns the storage kind."""
        order = sh.order_from_num_coeffs(np.asarray(array).shape[1])
        self.clear(obj)
        if inp.store_on_mesh:
            self.write_mesh(obj.data, array)
            owner.stamp(obj.data, self.kind, obj)
            where = "mesh"
        else:
            helper = helpers.make_helper(obj, self.kind, inp.local_positions, inp.faces)
            self.write_mesh(helper.data, array)
            helpers.ensure_copy_modifier(obj, self.modifier_name, helper, self.names(order),
                                         f"{self.kind} order {order}")
            where = "helper"
        metadata.write(obj, self.kind, {**entry, **self.storage_entry(order, where, inp)})
        obj[self.order_key] = order
        forget_geometry(obj)
        obj.update_tag()
        return where

    def sync_modifier(self, obj, extra=None) -> bool:
        """Make ``obj``'s copy modifier copy this layout plus ``extra`` attribute names (None:
        every other POINT ``FLOAT_COLOR`` attribute on the helper, e.g. the preview's
        ``_prt_radiance``). False when ``obj`` has no helper storage of its own."""
        st = self.storage(obj)
        order = self.order(obj)
        if st is None or st.where != "helper" or not st.owned or order is None:
            return False
        names = self.names(order)
        if extra is None:
            extra = [a.name for a in st.mesh.attributes if a.name not in names and not a.name.startswith(".")
                     and a.data_type == ATTR_TYPE and a.domain == ATTR_DOMAIN]
        extra = sorted(set(extra) - set(names))
        label = f"{self.kind} order {order}" + "".join(f" + {e}" for e in extra)
        helpers.ensure_copy_modifier(obj, self.modifier_name, st.holder, names + extra, label)
        return True

    def clear(self, obj) -> bool:
        """Remove ``obj``'s bake of this product: its metadata entry and copy modifier, and the
        stored data it owns (a helper nothing else uses; this layout on its own mesh).
        Other products' data and other objects' data are left alone."""
        changed = False
        helper = helpers.remove_copy_modifier(obj, self.modifier_name)
        if helper is not None:
            changed = True
            helpers.remove_helper(helper)  # only once no other object's modifier uses it
        mesh = getattr(obj, "data", None) if getattr(obj, "type", None) == "MESH" else None
        if mesh is not None and mesh.library is None:
            if owner.owns(obj, mesh, self.kind) and (self.mesh_names(mesh) or self.order_key in mesh):
                self.remove_mesh(mesh)
                owner.unstamp(mesh, self.kind)
                changed = True
        if metadata.remove(obj, self.kind):
            changed = True
        if self.order_key in obj:
            del obj[self.order_key]
            changed = True
        if changed:
            forget_geometry(obj)
            obj.update_tag()
        return changed
