"""Per-object EEVEE previews of baked products, relit with the scene's SH lighting
(``docs/preview.md``): :func:`setup` / :func:`remove` a preview, :func:`apply` the lighting
(called by :mod:`addon.handlers` when the lighting or the object's rotation change).

Each product's node group is its registry entry's ``preview`` (:data:`addon.products.GROUPS`);
the shared pieces are :mod:`.cpu` (the 14-attribute budget check and the CPU fallback),
:mod:`.materials` (slot swap, mix with the original, restore), :mod:`.props` and :mod:`.ui`.
This module sits above the registry (it asks it which product an object previews), so the
product folders never import it.
"""
from __future__ import annotations

import bpy
import numpy as np

from ...core import frames
from .. import engines, extract, lighting, products
from ..products import GROUPS
from . import cpu, materials, props, sh_image
from .cpu import ATTRIBUTE_BUDGET, RADIANCE_ATTR, choose_method, material_attribute_estimate  # noqa: F401
from .materials import EMISSION_NODE, GROUP_NODE, MIX_NODE, is_preview_material, preview_materials  # noqa: F401
from .props import METHOD_ITEMS  # noqa: F401
from .ui import draw_ui  # noqa: F401

EEVEE_ENGINES = engines.EEVEE_ENGINES
eevee_engine_id = engines.eevee_engine_id
LEGACY_RADIANCE_MODIFIER = "PRT Radiance"  # 0.1 copied _prt_radiance with its own modifier


def product_of(obj, kind: str | None = None):
    """The product ``obj``'s preview shows: ``kind``, else the first baked one with a group."""
    if kind is not None:
        return products.get(kind)
    # a product whose group says so is preferred (an object with LDPRT previews LDPRT)
    for k in sorted(products.baked_kinds(obj), key=lambda k: -getattr(GROUPS.get(k), "preview_priority", 0)):
        # a group that lights other objects (probe volumes) does not preview the baked object
        if k in GROUPS and getattr(GROUPS[k], "previews_baked_object", True):
            return products.get(k)
    return None


def is_baked(obj) -> bool:
    """``obj`` has a bake of its own that can be previewed."""
    return product_of(obj) is not None


def needs_rebuild(obj) -> bool:
    """The preview no longer fits: re-baked at another order, or some slot shows a preview
    material made for another object (a copy or linked duplicate)."""
    pv = obj.prt_preview
    p = product_of(obj, pv.product or None)
    if p is None or p.writer.order(obj) != pv.order or materials.borrowed(obj):
        return True
    check = getattr(GROUPS.get(p.kind), "needs_rebuild", None)   # e.g. LDPRT: the lobe count
    return bool(check is not None and check(obj, p.writer))


def setup(obj, scene, log=None, kind: str | None = None) -> str:
    """Give ``obj`` a preview (replacing an existing one). Returns the method used."""
    p = product_of(obj, kind)
    if p is None or not p.writer.is_baked(obj):
        raise ValueError(f"object {obj.name!r} has no PRT bake")
    remove(obj)
    settings = scene.prt_preview
    group = GROUPS[p.kind]
    order = p.writer.order(obj)
    variant = group.variant(p.writer, obj) if hasattr(group, "variant") else {}  # e.g. {"lobes": 3}
    label = group.label(order, **variant) if hasattr(group, "label") else None
    method, reason = choose_method(obj, group.attribute_count(order, **variant), order, settings, label)
    if getattr(group, "nodes_only", False) and method != "NODES":   # texel images: no CPU fallback
        method, reason = "NODES", f"shader nodes ({label or f'order {order}'}: the data is in images)"
    st = p.writer.storage(obj)
    if st.where == "helper" and log is not None:
        why = extract.render_mismatch(obj, skip=(LEGACY_RADIANCE_MODIFIER,))
        if why:
            log.warning(f"{obj.name}: {why}: final renders evaluate a different mesh than the bake "
                        "and will show garbage; make viewport and render settings equal")

    def add_source(tree):
        if method == "CPU":
            return cpu.add_source(tree)
        node = tree.nodes.new("ShaderNodeGroup")
        node.node_tree = group.build(p.writer, order, **variant)
        node.name = node.label = GROUP_NODE
        return node, node.outputs["Radiance"]

    materials.assign(obj, lambda i, n, original: materials.build(
        obj, i, n, original, method, add_source, settings.keep_original, settings.mix))
    pv = obj.prt_preview
    if method == "NODES" and getattr(group, "world_frame", False):
        L = lighting.stored(scene)
        if L is not None:
            group.apply_world(L)
    elif method != "NODES":
        who = instanced_by(obj)
        if who:
            why = f"instanced by {who}: {INSTANCES_UNSUPPORTED}"
            reason = f"{reason}; {why}"
            if log is not None:
                log.warning(f"{obj.name}: {why}")
    pv.active, pv.product, pv.method, pv.order, pv.note = True, p.kind, method, order, reason
    settings.enabled = True
    if log is not None:
        log.info(f"{obj.name}: {reason}")
    return method


INSTANCES_UNSUPPORTED = ("its instances show this object's lighting, not their own (the CPU colour is "
                         "computed in this object's frame; shader-node previews, order ≤ 4, follow each "
                         "instance)")


def instanced_by(obj, depsgraph=None, limit: int = 3) -> str:
    """Who draws ``obj`` as an instance besides itself (collection instances, Geometry Nodes
    instances), as ``"'Empty', 'Scatter' and 2 more"``; '' when nothing does."""
    dg = depsgraph or bpy.context.view_layer.depsgraph
    names = []
    try:
        for inst in dg.object_instances:
            if inst.is_instance and inst.object.original == obj:
                parent = inst.parent.original if inst.parent is not None else None
                name = parent.name if parent is not None else "an instancer"
                if name not in names:
                    names.append(name)
    except (RuntimeError, ReferenceError, AttributeError):
        return ""
    if not names:
        return ""
    shown = ", ".join(f"'{n}'" for n in names[:limit])
    return shown + (f" and {len(names) - limit} more" if len(names) > limit else "")


def remove(obj) -> bool:
    """Restore ``obj``'s materials and drop its own preview data. Returns True if it had one.
    Other objects' previews (a linked duplicate's) are left as they are."""
    had = materials.restore(obj)
    if obj.type == "MESH":
        mod = obj.modifiers.get(LEGACY_RADIANCE_MODIFIER)
        if mod is not None:
            obj.modifiers.remove(mod)
        for p in products.PRODUCTS.values():
            cpu.remove_radiance(obj, p.writer)
    if hasattr(obj, "prt_preview"):
        obj.prt_preview.active = False
    return had


def clear_memo():
    cpu.clear_memo()
    products.forget()
    sh_image.forget()
    _rotations.clear()


_rotations: dict = {}   # (rounded rotation, order) -> (n², n²) SH matrix into that frame
_ROTATIONS_MAX = 4096


def frame_matrix(matrix_world, order: int) -> np.ndarray:
    """``M`` with ``M @ L_world = L`` in the frame of an object with ``matrix_world``
    (``frames.sh_to_frame``), cached per rotation: objects sharing a rotation, and repeated
    lighting changes, do not recompute it."""
    R = frames.world_rotation(matrix_world)
    key = (tuple(np.round(R, 9).ravel()), int(order))
    M = _rotations.get(key)
    if M is None:
        if len(_rotations) >= _ROTATIONS_MAX:
            _rotations.clear()
        M = frames.sh_rotation_matrix(R.T, order)
        _rotations[key] = M
    return M


def object_lighting(L_world, matrix_world, order: int) -> np.ndarray:
    """World lighting (any order) truncated or zero-padded to ``order`` and rotated into the
    frame of an object with ``matrix_world``: ``(n², 3)``."""
    n2 = order * order
    L = np.zeros((n2, 3))
    k = min(n2, L_world.shape[0])
    L[:k] = L_world[:k]
    return frame_matrix(matrix_world, order) @ L


def apply(obj, L_world: np.ndarray, matrix_world, mix: float):
    """Write the lighting into ``obj``'s preview: the shared world-frame data for groups
    that rotate it in the shader (``world_frame``), else rotated into ``obj``'s frame.
    Returns the object-frame lighting (None when it was not needed)."""
    pv = obj.prt_preview
    p = product_of(obj, pv.product or None)
    if p is None:
        raise ValueError(f"object {obj.name!r} has no PRT bake")
    order = pv.order or p.writer.order(obj)
    world = pv.method == "NODES" and getattr(GROUPS[p.kind], "world_frame", False)
    L_obj = None if world else object_lighting(L_world, matrix_world, order)
    mats = preview_materials(obj, own=True)
    own_apply = getattr(GROUPS[p.kind], "apply_lighting", None)   # LDPRT: world-frame band images
    if own_apply is not None:
        own_apply(obj, p.writer, pv.method, L_world, L_obj)
    elif pv.method == "NODES":
        for mat in mats:
            GROUPS[p.kind].write_inputs(mat, L_obj, order)
    else:
        cpu.relight(obj, p.writer, L_obj)
    materials.set_mix(mats, mix)
    return L_obj


def register():
    props.register()


def unregister():
    props.unregister()
