"""Keeps the PRT previews in step with the scene lighting and the objects' rotations.

``depsgraph_update_post`` (interactive edits) and ``frame_change_post`` (animation, also
command-line renders: Blender re-evaluates the depsgraph after this handler when it tagged
anything) both call :func:`sync`; ``load_post``/``undo_post``/``redo_post`` forget the cached
signatures. Registered ``@persistent`` so they survive file loads.

Bake bookkeeping rides along: a geometry update forgets the object's memoised positions hash
(staleness after vertex edits), ``load_post`` re-stamps the owner tags of stored bakes and
``save_pre`` writes their owners' current names (``addon/storage/owner.py``).

Problems are reported through :mod:`logging` (logger ``prt_baker.preview``) with the object's
name; a handler never prints and never stops at one object's error.

Cost control (issue 7 item 14: the cost must not grow with the object count):

- groups with ``world_frame`` (the shader-node transfer preview) read the world-frame lighting
  from shared data and rotate it per object in the shader: a lighting change is one
  ``apply_world`` call (a few texels), an object's rotation needs nothing;
- a per-scene index of the previewed objects (:class:`_Index`) is built by a *full check*
  (first call, ``force``, after a reset, a load or undo, or when objects are added, removed or
  relinked); other updates look only at the objects in ``depsgraph.updates``;
- only previews that need per-object writes (the CPU colour, groups without ``world_frame``)
  are relit per object, and only when their signature (lighting, rotation, method, order, bake
  metadata) changed; their SH rotation matrices are cached per rotation (:mod:`.preview`);
- the lighting signature (world node values, image identity, suns) is only computed when the
  update touched a world, node tree, light, image or the scene (or on a frame change).

Writes done here trigger another depsgraph update; a re-entrancy guard and the unchanged
signatures make that second call a no-op.
"""
from __future__ import annotations

import dataclasses
import hashlib
import logging

import bpy
import numpy as np
from bpy.app.handlers import persistent

from . import lighting, products, runner, scene_state
from .preview import materials, sh_image
from .preview import objects as preview
from .products import GROUPS
from .storage import mesh_attributes, metadata, owner

_busy = False
_light_sigs = lighting.DERIVED   # scene key -> lighting signature last derived
_world_sigs: dict = {}     # scene key -> digest of the lighting last pushed to world-frame groups
_object_sigs: dict = {}    # (scene key, object name) -> signature last written (per-object previews)
_checked: dict = {}        # (scene key, object name) -> bookkeeping signature last checked
_index: dict = {}          # scene key -> _Index
stats = {"calls": 0, "lighting_updates": 0, "object_updates": 0, "world_updates": 0, "full_checks": 0}
_log = logging.getLogger("prt_baker.preview")

# depsgraph update types that may change the derived lighting
_LIGHTING_TYPES = ("World", "NodeTree", "Light", "Image", "Scene")


@dataclasses.dataclass
class _Index:
    """A scene's previews as last checked: every previewed object, and those needing
    per-object writes (names)."""

    names: set = dataclasses.field(default_factory=set)
    per_object: set = dataclasses.field(default_factory=set)


def _scene_key(scene):
    return getattr(scene, "session_uid", None) or scene.name


def reset():
    """Forget every signature (next sync recomputes everything)."""
    _light_sigs.clear()
    _world_sigs.clear()
    _object_sigs.clear()
    _checked.clear()
    _index.clear()


def _rotation_sig(matrix_world):
    m = np.array(matrix_world, dtype=np.float64)[:3, :3]
    return tuple(np.round(m, 6).ravel())


def sync(scene, depsgraph=None, force: bool = False, frame: bool = False, updates: bool = False) -> dict:
    """Bring ``scene``'s lighting and previews up to date. Returns what was updated:
    ``lighting`` (re-derived), ``world`` (pushed to the world-frame previews), ``objects``
    (written per object or set up again).

    depsgraph : the depsgraph to evaluate in.
    updates : ``depsgraph.updates`` lists what changed (``depsgraph_update_post``): only those
        objects are checked. Otherwise (a direct call, ``force``) every preview is checked.
    frame : called for a frame change (the lighting and per-object previews are checked, not
        the bookkeeping of which objects have previews).
    """
    global _busy
    result = {"lighting": False, "world": False, "objects": []}
    if _busy or scene is None or not hasattr(scene, "prt_light"):
        return result
    _busy = True
    try:
        _sync(scene, depsgraph, force, frame, updates, result)
    finally:
        _busy = False
    return result


def _classify(depsgraph):
    """``(lighting may have changed, touched objects, structure changed)`` from the updates."""
    lighting_maybe, structural, touched = False, False, []
    for u in depsgraph.updates:
        idb = u.id
        if isinstance(idb, bpy.types.Object):
            if u.is_updated_transform or u.is_updated_geometry:
                obj = idb.original
                if obj.type == "LIGHT":
                    lighting_maybe = True
                touched.append(obj)
        elif isinstance(idb, bpy.types.Collection):
            structural = True
        elif any(isinstance(idb, getattr(bpy.types, n)) for n in _LIGHTING_TYPES):
            lighting_maybe = True
    return lighting_maybe, touched, structural


def _sync(scene, depsgraph, force, frame, updates, result):
    stats["calls"] += 1
    if not scene.prt_preview.enabled and not force:
        return
    key = _scene_key(scene)
    full = force or key not in _index or depsgraph is None or not (updates or frame)
    lighting_maybe, touched = True, ()
    if not full and not frame:
        lighting_maybe, touched, structural = _classify(depsgraph)
        full = structural
    settings = scene.prt_light
    if (settings.auto_update or not settings.coefficients) and (lighting_maybe or full or frame):
        sig = lighting.lighting_signature(scene, depsgraph)
        if force or not settings.coefficients or _light_sigs.get(key) != sig:
            lighting.update_scene(scene, depsgraph)
            _light_sigs[key] = sig
            result["lighting"] = True
            stats["lighting_updates"] += 1
    if full:
        _full_check(scene, key, result)
    elif touched:
        _check_touched(scene, key, touched, result)
    idx = _index.get(key)
    if idx is None or not idx.names:
        return
    L_world = lighting.stored(scene)
    if L_world is None:
        return
    lsig = hashlib.blake2b(settings.coefficients.encode(), digest_size=8).hexdigest() \
        if (result["lighting"] or full or frame or key not in _world_sigs) else _world_sigs[key]
    lighting_new = _world_sigs.get(key) != lsig
    if lighting_new or force:
        _apply_world(L_world, force, result)
        _world_sigs[key] = lsig
    if lighting_new or full or frame:
        todo = idx.per_object
    else:
        todo = {o.name for o in touched} & idx.per_object
    for name in sorted(todo):
        obj = bpy.data.objects.get(name)
        if obj is None:
            idx.per_object.discard(name)
            continue
        _update_object(scene, key, obj, L_world, lsig, depsgraph, force, result)


def _apply_world(L_world, force, result):
    for group in GROUPS.values():
        fn = getattr(group, "apply_world", None) if getattr(group, "world_frame", False) else None
        if fn is None:
            continue
        try:
            if fn(L_world):
                result["world"] = True
                stats["world_updates"] += 1
        except (ValueError, RuntimeError, ReferenceError) as ex:
            _log.warning("PRT preview: the shared lighting was not updated: %s", ex)


def _bookkeeping_sig(obj):
    pv = obj.prt_preview
    data = obj.data
    return (metadata.signature(obj), pv.product, pv.order, pv.method,
            data.as_pointer() if data is not None else 0, len(data.attributes) if data is not None else 0,
            tuple(s.material.as_pointer() if s.material is not None else 0 for s in obj.material_slots))


def _per_object(obj) -> bool:
    """Whether ``obj``'s preview needs writes of its own (rotation, lighting)."""
    pv = obj.prt_preview
    group = GROUPS.get(pv.product)
    return pv.method != "NODES" or not getattr(group, "world_frame", False)


def _check(scene, key, obj, result) -> bool:
    """Bookkeeping of one previewed object (bake cleared, re-baked at another order, a copy's
    borrowed materials, an outdated group). Returns True when it still has a preview."""
    ck = (key, obj.name)
    sig = _bookkeeping_sig(obj)
    if _checked.get(ck) == sig:
        return True
    if not preview.is_baked(obj):       # bake cleared, or a copy of another's: restore
        preview.remove(obj)
        _checked.pop(ck, None)
        _log.info("PRT preview: %s has no bake of its own any more; preview removed", obj.name)
        return False
    if preview.needs_rebuild(obj):      # re-baked at another order, a copy's materials, old group
        try:
            preview.setup(obj, scene)
        except ValueError as ex:
            _log.warning("PRT preview: %s: %s", obj.name, ex)
            return False
        _object_sigs.pop(ck, None)
        result["objects"].append(obj.name)
    _checked[ck] = _bookkeeping_sig(obj)
    return True


def _full_check(scene, key, result):
    """Check every previewed object of ``scene`` and rebuild its index."""
    stats["full_checks"] += 1
    idx = _Index()
    mix = float(scene.prt_preview.mix)
    for obj in scene.objects:
        pv = getattr(obj, "prt_preview", None)
        if pv is None or not pv.active or obj.type != "MESH":
            continue
        if not _check(scene, key, obj, result):
            continue
        idx.names.add(obj.name)
        if _per_object(obj):
            idx.per_object.add(obj.name)
        materials.set_mix(materials.preview_materials(obj, own=True), mix)
    _index[key] = idx
    if not idx.names and scene.prt_preview.enabled:
        scene.prt_preview.enabled = False


def _check_touched(scene, key, touched, result):
    """Bookkeeping of the objects an update touched (O(updates), not O(objects))."""
    idx = _index[key]
    for obj in touched:
        if obj.type != "MESH":
            continue
        pv = getattr(obj, "prt_preview", None)
        name = obj.name
        if pv is None or not pv.active or not _check(scene, key, obj, result):
            idx.names.discard(name)
            idx.per_object.discard(name)
            continue
        idx.names.add(name)
        if _per_object(obj):
            idx.per_object.add(name)
        else:
            idx.per_object.discard(name)
    if not idx.names and scene.prt_preview.enabled:
        scene.prt_preview.enabled = False


def _update_object(scene, key, obj, L_world, lsig, depsgraph, force, result):
    """Write one per-object preview (CPU colour, or a group without ``world_frame``)."""
    pv = obj.prt_preview
    if not pv.active:
        return
    ev = obj
    if depsgraph is not None:
        try:
            ev = obj.evaluated_get(depsgraph)
        except (RuntimeError, ReferenceError):
            ev = obj
    mw = ev.matrix_world
    osig = (lsig, _rotation_sig(mw), pv.method, pv.order, metadata.signature(obj))
    okey = (key, obj.name)
    if not force and _object_sigs.get(okey) == osig:
        return
    try:
        preview.apply(obj, L_world, mw, float(scene.prt_preview.mix))
    except (ValueError, KeyError, ReferenceError) as ex:   # stale/removed bake: skip, keep going
        _log.warning("PRT preview: %s: not updated: %s", obj.name, ex)
        return
    _object_sigs[okey] = osig
    result["objects"].append(obj.name)
    stats["object_updates"] += 1


def _forget_geometry(depsgraph):
    if depsgraph is None:
        mesh_attributes.forget_geometry()
        return
    for u in depsgraph.updates:
        if u.is_updated_geometry and isinstance(u.id, bpy.types.Object):
            mesh_attributes.forget_geometry(u.id.original)


@persistent
def on_depsgraph_update(scene, depsgraph=None):
    _forget_geometry(depsgraph)
    if depsgraph is not None and scene is not None:
        scene_state.note_updates(scene, depsgraph)
    if _busy:
        return
    sync(scene, depsgraph, updates=depsgraph is not None)


@persistent
def on_frame_change(scene, depsgraph=None):
    if _busy:
        return
    sync(scene, depsgraph, frame=True)


@persistent
def on_load(*_args):
    reset()
    runner.forget_finished()
    scene_state.forget()
    lighting.clear_memo()
    preview.clear_memo()
    mesh_attributes.forget_geometry()
    products.after_load(bpy.data)


@persistent
def on_load_pre(*_args):
    """Session ids are reassigned by a load: stamps of this session stop deciding ownership."""
    owner.new_session()


@persistent
def on_save(*_args):
    products.before_save(bpy.data)


@persistent
def on_undo_redo(*_args):
    """Undo/redo restores older socket values and attributes: forget what was written."""
    reset()
    sh_image.forget()
    scene_state.forget()
    mesh_attributes.forget_geometry()


_HANDLERS = (
    (bpy.app.handlers.depsgraph_update_post, on_depsgraph_update),
    (bpy.app.handlers.frame_change_post, on_frame_change),
    (bpy.app.handlers.load_pre, on_load_pre),
    (bpy.app.handlers.load_post, on_load),
    (bpy.app.handlers.save_pre, on_save),
    (bpy.app.handlers.undo_post, on_undo_redo),
    (bpy.app.handlers.redo_post, on_undo_redo),
)


def register():
    for lst, fn in _HANDLERS:
        # Drop stale copies (add-on reloads create new function objects with the same name).
        for h in [h for h in lst if getattr(h, "__name__", "") == fn.__name__
                  and getattr(h, "__module__", "") == fn.__module__]:
            lst.remove(h)
        lst.append(fn)


def unregister():
    for lst, fn in _HANDLERS:
        for h in [h for h in lst if getattr(h, "__name__", "") == fn.__name__
                  and getattr(h, "__module__", "") == fn.__module__]:
            lst.remove(h)
    reset()
