"""Preview materials: per-object slot swap, mix with the original, restore (product-agnostic).

Each previewed object gets its own preview material per slot (the lighting is rotated into
*that* object's frame), assigned through an OBJECT-linked slot so a shared mesh and its other
users are untouched. The material is a copy of the slot's original (or a new one), with the
radiance source (:mod:`.groups` node group or the CPU colour attribute) driving an Emission
shader mixed over the original surface by a factor.

Custom properties on a preview material:
``prt_preview`` (the method), ``prt_object`` (the object it was made for), ``prt_original``
(the slot's material before), ``prt_slot_link`` (the slot's link before), ``prt_added_slot``
(setup added the slot). :func:`restore` only deletes a preview material once no slot uses it,
and only the object it was made for drops a slot it added, so removing one linked duplicate's
preview never breaks another's or orphans its material.
"""
from __future__ import annotations

import contextlib

import bpy

from .. import nodes

GROUP_NODE = "PRT Preview"     # the group node in a preview material (every product's group)

MIX_NODE = "PRT Mix"
EMISSION_NODE = "PRT Emission"
KEY = "prt_preview"


def is_preview_material(mat) -> bool:
    """The one test for "this is a PRT preview material"."""
    return mat is not None and bool(mat.get(KEY))


def made_for(mat, obj) -> bool:
    """Whether preview material ``mat`` was made for ``obj`` (not borrowed by a duplicate)."""
    owner = mat.get("prt_object")
    return owner is not None and owner == obj


def preview_slots(obj) -> list:
    """``[(slot, material)]`` of ``obj``'s OBJECT-linked slots holding a preview material."""
    return [(s, s.material) for s in getattr(obj, "material_slots", ())
            if s.link == "OBJECT" and is_preview_material(s.material)]


def preview_materials(obj, own: bool = False) -> list:
    """The preview materials in ``obj``'s slots (only those made for ``obj`` when ``own``)."""
    return [m for _s, m in preview_slots(obj) if not own or made_for(m, obj)]


def borrowed(obj) -> bool:
    """Some slot of ``obj`` shows a preview material made for another object (a copy)."""
    return any(not made_for(m, obj) for _s, m in preview_slots(obj))


def material_name(obj, slot_index: int, nslots: int) -> str:
    base = f"PRT Preview · {obj.name}"
    return base if nslots <= 1 else f"{base} [{slot_index}]"


def build(obj, slot_index: int, nslots: int, original, method: str, add_source, keep_original: bool,
          mix: float):
    """A preview material for slot ``slot_index`` of ``obj``.

    add_source : ``(tree) -> (node, Color output socket)`` adds the radiance source.
    """
    if keep_original and original is not None and original.node_tree is not None:
        mat = original.copy()
        mat.name = material_name(obj, slot_index, nslots)
    else:
        mat = bpy.data.materials.new(material_name(obj, slot_index, nslots))
        if mat.node_tree is None:             # Blender < 5: materials start without nodes
            mat.use_nodes = True
        mat.node_tree.nodes.clear()
    tree = mat.node_tree
    out = nodes.active_output(tree, "ShaderNodeOutputMaterial")
    if out is None:
        out = tree.nodes.new("ShaderNodeOutputMaterial")
    prev_link = out.inputs["Surface"].links[0] if out.inputs["Surface"].is_linked else None
    prev_socket = prev_link.from_socket if prev_link is not None else None
    x, y = out.location
    src, radiance = add_source(tree)
    src.location = (x - 500, y - 300)
    em = tree.nodes.new("ShaderNodeEmission")
    em.name = em.label = EMISSION_NODE
    em.inputs["Strength"].default_value = 1.0
    em.location = (x - 250, y - 300)
    tree.links.new(radiance, em.inputs["Color"])
    if prev_socket is not None:
        mixer = tree.nodes.new("ShaderNodeMixShader")
        mixer.name = mixer.label = MIX_NODE
        mixer.location = (x - 120, y)
        mixer.inputs["Fac"].default_value = mix
        tree.links.new(prev_socket, mixer.inputs[1])
        tree.links.new(em.outputs[0], mixer.inputs[2])
        tree.links.new(mixer.outputs[0], out.inputs["Surface"])
    else:
        tree.links.new(em.outputs[0], out.inputs["Surface"])
    out.is_active_output = True
    mat[KEY] = method
    mat["prt_object"] = obj
    mat["prt_slot_link"] = obj.material_slots[slot_index].link
    if original is not None:
        mat["prt_original"] = original
    return mat


def assign(obj, make) -> None:
    """Put a preview material in every slot of ``obj`` (adding one slot when it has none).

    make : ``(slot_index, nslots, original) -> material``.
    """
    added = False
    if len(obj.material_slots) == 0:
        obj.data.materials.append(None)
        added = True
    nslots = len(obj.material_slots)
    for i, slot in enumerate(obj.material_slots):
        mat = make(i, nslots, slot.material)
        mat["prt_added_slot"] = added
        slot.link = "OBJECT"
        slot.material = mat


def restore(obj) -> bool:
    """Give ``obj``'s slots their original materials back. A preview material is deleted once
    no slot uses it; a slot setup() added is dropped by the object it was made for, and only
    while no other object shares the mesh. Returns True if ``obj`` had a preview material."""
    had, drop_slot = False, False
    for slot, mat in preview_slots(obj):
        had = True
        mine = made_for(mat, obj)
        if mine and mat.get("prt_added_slot"):
            drop_slot = True
        if mat.get("prt_slot_link", "DATA") == "OBJECT":
            slot.material = mat.get("prt_original")
        else:
            slot.material = None
            slot.link = "DATA"
        if mat.users == 0:
            bpy.data.materials.remove(mat)     # ours; its ID-pointer properties hold users
    if (drop_slot and obj.type == "MESH" and obj.data.users == 1 and len(obj.data.materials)
            and obj.data.materials[-1] is None):
        _remove_last_slot(obj)
    return had


def _remove_last_slot(obj):
    """Drop the (empty, last) slot setup() added. Through the mesh's material list, which
    resizes the slots of every object using the mesh: ``clear()`` when it is the only one
    (``pop()`` of a mesh's last material leaves the object's slot, in 4.5 and 5.2), ``pop()``
    otherwise; ``object.material_slot_remove`` only where the object kept the slot all the
    same. The operator is not the first choice: each call evaluates the depsgraph and runs
    every handler, so clearing N previews cost O(N²) (10.7 s for 300 objects)."""
    n = len(obj.material_slots)
    if len(obj.data.materials) == 1:
        obj.data.materials.clear()
    else:
        obj.data.materials.pop()
    if len(obj.material_slots) < n:
        return
    obj.active_material_index = len(obj.material_slots) - 1
    try:
        with bpy.context.temp_override(object=obj, active_object=obj):
            bpy.ops.object.material_slot_remove()
    except (RuntimeError, AttributeError, TypeError):
        pass


def set_mix(mats, mix: float):
    """Write the Factor of the preview/original mix into ``mats`` (where it changed)."""
    for mat in mats:
        node = mat.node_tree.nodes.get(MIX_NODE) if mat.node_tree else None
        if node is not None and abs(node.inputs["Fac"].default_value - mix) > 1e-7:
            node.inputs["Fac"].default_value = mix


@contextlib.contextmanager
def original_materials(objects):
    """Temporarily put the original materials back in place of preview materials (exports)."""
    swapped = []
    for obj in objects:
        for slot, mat in preview_slots(obj):
            swapped.append((slot, mat))
            slot.material = mat.get("prt_original")
    try:
        yield
    finally:
        for slot, mat in swapped:
            slot.material = mat
