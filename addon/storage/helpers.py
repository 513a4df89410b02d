"""Helper meshes and the Geometry Nodes copy: one mechanism for every product.

When a product's data cannot live on the object's own mesh (the evaluated topology differs
from it, e.g. a live Subdivision Surface, or the mesh is shared with other objects), it is
written on a hidden **helper mesh** with the evaluated topology, held by a hidden **helper
object** (fake user, in no collection, tagged with its owner: :mod:`.owner`). A Geometry
Nodes **copy modifier** at the end of the object's stack copies the named POINT attributes
by index from the helper onto the evaluated mesh, so shaders (Attribute nodes), exporters and
the preview read them on the evaluated mesh whatever the storage.

- :func:`make_helper` builds the helper from the evaluated positions and triangles;
- :func:`copy_group` builds (once per list of names) the node group
  ``Object Info (Original) → Sample Index → Store Named Attribute`` per name;
- :func:`ensure_copy_modifier` adds or updates one named copy modifier on an object;
- :func:`object_socket`, :func:`get_input`, :func:`set_input` are the GN modifier input
  accessors (5.x ``mod.properties.inputs``, else 4.x ``mod[identifier]``).
"""
from __future__ import annotations

import hashlib

import bpy
import numpy as np

from . import owner

HELPER_PREFIX = ".prt_"        # leading "." hides the helper datablocks from ID menus
HELPER_TAG = owner.LEGACY_HELPER_TAG  # "prt_helper_of" on helper object and mesh: owner's name
HELPER_KIND = "prt_helper_kind"       # the product kind a helper holds
GROUP_PREFIX = ".PRT Copy"
GROUP_TAG = "prt_copy"           # on copy groups: the names they copy, "\n"-joined
GROUP_VERSION = 2
ATTR_TYPE = "FLOAT_COLOR"
ATTR_DOMAIN = "POINT"


# ---------------------------------------------------------------- modifier inputs
def object_socket(node_group) -> str | None:
    """Identifier of the first Object input of a Geometry Nodes group (None without one)."""
    if node_group is None:
        return None
    for item in node_group.interface.items_tree:
        if getattr(item, "in_out", None) == "INPUT" and getattr(item, "socket_type", "") == "NodeSocketObject":
            return item.identifier
    return None


def get_input(mod, identifier):
    """Value of a Geometry Nodes modifier input, or None."""
    inputs = getattr(getattr(mod, "properties", None), "inputs", None)
    if inputs is not None and hasattr(inputs, identifier):
        return getattr(inputs, identifier).value
    try:
        return mod[identifier]
    except (KeyError, TypeError):
        return None


def set_input(mod, identifier, value):
    inputs = getattr(getattr(mod, "properties", None), "inputs", None)
    if inputs is not None and hasattr(inputs, identifier):
        getattr(inputs, identifier).value = value
    else:
        mod[identifier] = value


def copy_modifier(obj, name: str):
    """``obj``'s Geometry Nodes modifier called ``name``, or None."""
    mod = obj.modifiers.get(name) if getattr(obj, "type", None) == "MESH" else None
    return mod if mod is not None and mod.type == "NODES" else None


def source_of(mod):
    """The helper object a copy modifier reads from, or None."""
    if mod is None:
        return None
    key = object_socket(mod.node_group)
    val = get_input(mod, key) if key is not None else None
    return val if val is not None and getattr(val, "type", None) == "MESH" else None


def is_copy_modifier(mod) -> bool:
    """Whether ``mod`` is one of the add-on's copy modifiers (any product)."""
    ng = getattr(mod, "node_group", None) if mod.type == "NODES" else None
    return ng is not None and (ng.get(GROUP_TAG) is not None or ng.name.startswith(".PRT Transfer Copy"))


# ---------------------------------------------------------------- helper objects
def make_helper(obj, kind: str, local_positions, faces):
    """A hidden helper object + mesh with the given topology, owned by ``obj``."""
    name = HELPER_PREFIX + obj.name
    mesh = bpy.data.meshes.new(name)
    v, f = len(local_positions), len(faces)
    mesh.vertices.add(v)
    mesh.attributes["position"].data.foreach_set(
        "vector", np.ascontiguousarray(local_positions, np.float32).ravel())
    mesh.loops.add(3 * f)
    mesh.polygons.add(f)
    mesh.loops.foreach_set("vertex_index", np.ascontiguousarray(faces, np.int32).ravel())
    mesh.polygons.foreach_set("loop_start", np.arange(0, 3 * f, 3, dtype=np.int32))
    mesh.update()
    helper = bpy.data.objects.new(name, mesh)
    helper.use_fake_user = True
    helper.hide_viewport = True
    helper.hide_render = True
    for idb in (helper, mesh):
        idb[HELPER_TAG] = obj.name
        idb[HELPER_KIND] = kind
    owner.stamp(helper, kind, obj)
    return helper


def is_helper(idb) -> bool:
    return idb is not None and idb.get(HELPER_TAG) is not None


def remove_helper(helper) -> bool:
    """Delete a helper object and its mesh once nothing uses it any more."""
    if not is_helper(helper) or owner.users(helper) > 0:
        return False
    mesh = helper.data
    bpy.data.objects.remove(helper)
    if mesh is not None and mesh.users == 0:
        bpy.data.meshes.remove(mesh)
    return True


def drop_dead_helpers(data) -> list[str]:
    """Remove the helpers no living object reads any more; returns their names.

    A helper has a fake user (it is in no collection), so it would outlive its owner: an owner
    deleted with X (``object.delete``) is only unlinked, its copy modifier still points at the
    helper, and the file would keep ``.prt_<name>`` through every save, reload and recursive
    orphan purge. An object with no users is not saved by Blender; a helper read only by such
    objects (or by none) goes with them (called before every save and after every load)."""
    readers: dict = {}
    for ob in data.objects:
        if ob.type != "MESH" or ob.library is not None:
            continue
        for mod in ob.modifiers:
            if mod.type == "NODES" and is_copy_modifier(mod):
                src = source_of(mod)
                if src is not None and is_helper(src):
                    readers.setdefault(src.name, []).append((ob, mod))
    gone = []
    for helper in [o for o in data.objects if is_helper(o) and o.library is None and o.use_fake_user]:
        users = readers.get(helper.name, [])
        if any(ob.users > 0 or ob.use_fake_user for ob, _mod in users):
            continue
        for _ob, mod in users:               # deleted readers: give the helper's users back
            key = object_socket(mod.node_group)
            if key is not None:
                set_input(mod, key, None)
        name, mesh = helper.name, helper.data
        data.objects.remove(helper)
        if mesh is not None and mesh.users == 0:
            data.meshes.remove(mesh)
        gone.append(name)
    return gone


# ---------------------------------------------------------------- the copy group
def copy_group(names, label: str):
    """The shared Geometry Nodes group copying the POINT ``FLOAT_COLOR`` attributes ``names``
    by index from the mesh of its ``Source`` object (built once per list of names)."""
    names = list(names)
    key = "\n".join(names)
    digest = hashlib.blake2b(key.encode(), digest_size=3).hexdigest()
    name = f"{GROUP_PREFIX} {label} [{digest}]"
    ng = bpy.data.node_groups.get(name)
    if ng is not None and ng.get(GROUP_TAG) == key and ng.get("prt_version") == GROUP_VERSION:
        return ng
    if ng is not None:
        ng.name = name + " (old)"
    ng = bpy.data.node_groups.new(name, "GeometryNodeTree")
    ng[GROUP_TAG] = key
    ng["prt_version"] = GROUP_VERSION
    iface = ng.interface
    iface.new_socket("Geometry", in_out="INPUT", socket_type="NodeSocketGeometry")
    iface.new_socket("Source", in_out="INPUT", socket_type="NodeSocketObject")
    iface.new_socket("Geometry", in_out="OUTPUT", socket_type="NodeSocketGeometry")
    nodes, links = ng.nodes, ng.links
    gin = nodes.new("NodeGroupInput")
    gin.location = (-600, 0)
    gout = nodes.new("NodeGroupOutput")
    info = nodes.new("GeometryNodeObjectInfo")
    info.transform_space = "ORIGINAL"
    info.location = (-400, -200)
    links.new(gin.outputs["Source"], info.inputs["Object"])
    index = nodes.new("GeometryNodeInputIndex")
    index.location = (-400, -400)
    geo = gin.outputs["Geometry"]
    x = -200
    for aname in names:
        read = nodes.new("GeometryNodeInputNamedAttribute")
        read.data_type = ATTR_TYPE
        read.inputs["Name"].default_value = aname
        read.location = (x, -400)
        sample = nodes.new("GeometryNodeSampleIndex")
        sample.data_type = ATTR_TYPE
        sample.domain = ATTR_DOMAIN
        sample.location = (x, -200)
        links.new(info.outputs["Geometry"], sample.inputs["Geometry"])
        links.new(read.outputs["Attribute"], sample.inputs["Value"])
        links.new(index.outputs["Index"], sample.inputs["Index"])
        store = nodes.new("GeometryNodeStoreNamedAttribute")
        store.data_type = ATTR_TYPE
        store.domain = ATTR_DOMAIN
        store.inputs["Name"].default_value = aname
        store.location = (x, 0)
        links.new(geo, store.inputs["Geometry"])
        links.new(sample.outputs["Value"], store.inputs["Value"])
        geo = store.outputs["Geometry"]
        x += 200
    gout.location = (x, 0)
    links.new(geo, gout.inputs["Geometry"])
    return ng


def _drop_group(ng):
    if ng is not None and ng.users == 0 and (ng.get(GROUP_TAG) is not None or ng.get("prt_order") is not None):
        bpy.data.node_groups.remove(ng)


def ensure_copy_modifier(obj, name: str, helper, names, label: str):
    """Give ``obj`` a copy modifier ``name`` (last in the stack) reading ``names`` from ``helper``."""
    mod = copy_modifier(obj, name)
    if mod is None:
        mod = obj.modifiers.new(name, "NODES")
        mod.show_expanded = False
    old = mod.node_group
    ng = copy_group(names, label)
    if ng != old:  # RNA wrappers: compare, not `is`
        old_key = object_socket(old)
        if old_key is not None:
            set_input(mod, old_key, None)  # give the user back (see remove_copy_modifier)
        mod.node_group = ng
        _drop_group(old)
    set_input(mod, object_socket(ng), helper)
    if hasattr(mod, "use_pin_to_last"):
        mod.use_pin_to_last = True
    obj.update_tag()
    return mod


def remove_copy_modifier(obj, name: str):
    """Remove ``obj``'s copy modifier ``name``; returns the helper it read from (or None)."""
    mod = copy_modifier(obj, name)
    if mod is None:
        return None
    helper, ng = source_of(mod), mod.node_group
    key = object_socket(ng)
    if key is not None:
        # Blender 5.2 does not give back the input's user when the modifier is removed: clear
        # it first, so the helper's user count says who still uses it.
        set_input(mod, key, None)
    obj.modifiers.remove(mod)
    _drop_group(ng)
    obj.update_tag()
    return helper
