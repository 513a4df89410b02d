"""Scene-level facts that panels and operator polls ask on every redraw, kept up to date
incrementally (issue 7 item 15: no per-object scan on redraw).

- :func:`has_bake` / :func:`baked_kinds`: does some object of the scene hold a bake of its own
  (of a kind)? Per scene, the objects with a bake are found by **one** scan when the scene is
  first asked (or after a reset), then kept up to date from the depsgraph updates
  (:func:`note_updates`, called by :mod:`addon.handlers`): an object whose geometry was
  updated is looked at again (a bake write or clear tags its object; moves do not), an update
  of a collection (objects added, removed, linked) drops the scene's entry (one scan at the
  next question). Bake writes and clears also call :func:`forget`, and so do file loads,
  undo and redo.
- :func:`has_preview`: the scene flag ``scene.prt_preview.enabled`` (set by the preview
  set-up, cleared by the handler when the last preview goes).

Memory only (never saved); keys are the scenes' and objects' session ids.
"""
from __future__ import annotations

import bpy

from . import products
from .storage import metadata

_bakes: dict = {}   # scene key -> {object session_uid: frozenset(kinds)} of the objects with a bake
stats = {"scans": 0}


def _key(scene):
    return getattr(scene, "session_uid", None) or scene.name


def _kinds(obj) -> frozenset:
    if not metadata.has_any(obj):
        return frozenset()
    return frozenset(products.baked_kinds(obj))


_seen = [metadata.generation()]   # the metadata generation the memo was built at


def _entry(scene) -> dict:
    if _seen[0] != metadata.generation():     # bakes were written or cleared since
        forget()
    key = _key(scene)
    entry = _bakes.get(key)
    if entry is None:
        stats["scans"] += 1
        entry = {}
        for obj in scene.objects:
            if metadata.has_any(obj):        # cheap: one custom-property lookup
                kinds = _kinds(obj)
                if kinds:
                    entry[obj.session_uid] = kinds
        _bakes[key] = entry
    return entry


def baked_kinds(scene) -> set:
    """Kinds some object of ``scene`` holds a bake of its own of."""
    if scene is None:
        return set()
    out = set()
    for kinds in _entry(scene).values():
        out |= kinds
    return out


def has_bake(scene, kind: str | None = None) -> bool:
    """Some object of ``scene`` has a bake of its own (of ``kind``; any when None)."""
    if scene is None:
        return False
    entry = _entry(scene)
    if kind is None:
        return bool(entry)
    return any(kind in kinds for kinds in entry.values())


def has_preview(scene) -> bool:
    """Some object of ``scene`` has a preview (the scene flag; no object is looked at)."""
    pv = getattr(scene, "prt_preview", None) if scene is not None else None
    return bool(pv is not None and pv.enabled)


def note_updates(scene, depsgraph):
    """Keep ``scene``'s entry up to date from ``depsgraph.updates`` (O(updates))."""
    key = _key(scene)
    entry = _bakes.get(key)
    for other in [k for k in _bakes if k != key]:
        del _bakes[other]        # other scenes: asked again from scratch when needed
    if entry is None:
        return
    for u in depsgraph.updates:
        idb = u.id
        if isinstance(idb, bpy.types.Collection):
            _bakes.pop(key, None)
            return
        if isinstance(idb, bpy.types.Object) and u.is_updated_geometry:   # bake writes and clears tag it
            obj = idb.original
            kinds = _kinds(obj)
            if kinds:
                entry[obj.session_uid] = kinds
            else:
                entry.pop(obj.session_uid, None)


def forget():
    """Drop every entry (after bake writes and clears, loads, undo and redo)."""
    _bakes.clear()
    _seen[0] = metadata.generation()
