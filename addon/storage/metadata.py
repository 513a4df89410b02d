"""Per-object bake metadata: the object custom property :data:`KEY` (``"prt_bake"``).

``obj["prt_bake"]`` is a JSON string with one entry per bake product, keyed by the product's
registry kind (:mod:`core.products`)::

    {"sh_transfer": {"order": 3, "mode": "shadowed", ..., "storage": "mesh", ...},
     "ldprt": {...}}

An entry holds the product's settings and core metadata plus a storage block written by the
product's writer (``storage``, ``vertex_count``, ``topology_hash``, ``positions_hash``, ...;
see :mod:`.mesh_attributes`). Each product reads, writes and removes only its own entry, so
products coexist on one object.

Files saved by PRT Baker 0.1 hold the transfer entry *flat* (``{"order": 3, "mode": ...}``);
:func:`read` returns it as the ``sh_transfer`` entry and the next :func:`write` stores the
namespaced form. This module is the only place that spells the key.
"""
from __future__ import annotations

import json

KEY = "prt_bake"
LEGACY_KIND = "sh_transfer"  # the one product of files saved before products were namespaced

_parsed: dict = {}  # raw JSON string -> parsed {kind: entry} (the panels read it on every redraw)


def _entries(obj) -> dict:
    raw = obj.get(KEY) if hasattr(obj, "get") else None
    if not raw or not isinstance(raw, str):
        return {}
    hit = _parsed.get(raw)
    if hit is None:
        try:
            data = json.loads(raw)
        except ValueError:
            data = None
        if not isinstance(data, dict):
            hit = {}
        elif "order" in data and not any(isinstance(v, dict) and "order" in v for v in data.values()):
            hit = {LEGACY_KIND: data}  # the flat 0.1 format
        else:
            hit = {k: v for k, v in data.items() if isinstance(v, dict)}
        if len(_parsed) > 4096:
            _parsed.clear()
        _parsed[raw] = hit
    return hit


def has_any(obj) -> bool:
    """Cheap: the object carries bake metadata of some product (not parsed, not checked)."""
    return hasattr(obj, "get") and bool(obj.get(KEY))


def kinds(obj) -> list[str]:
    """The product kinds with an entry on ``obj``."""
    return list(_entries(obj))


def read(obj, kind: str) -> dict | None:
    """A copy of ``obj``'s entry for product ``kind``, or None (never baked, or unreadable)."""
    entry = _entries(obj).get(kind)
    return dict(entry) if entry is not None else None


def write(obj, kind: str, entry: dict):
    """Store ``entry`` as ``obj``'s entry for ``kind`` (other products' entries are kept)."""
    data = {k: v for k, v in _entries(obj).items() if k != kind}
    data[kind] = entry
    obj[KEY] = json.dumps(data, sort_keys=True)


def remove(obj, kind: str) -> bool:
    """Drop ``obj``'s entry for ``kind``; the property goes when no entry is left."""
    data = _entries(obj)
    if kind not in data and not (KEY in obj and not data):
        return False
    rest = {k: v for k, v in data.items() if k != kind}
    if rest:
        obj[KEY] = json.dumps(rest, sort_keys=True)
    elif KEY in obj:
        del obj[KEY]
    return True


def signature(obj) -> str:
    """The raw metadata text: changes whenever any product's entry changes."""
    raw = obj.get(KEY, "") if hasattr(obj, "get") else ""
    return raw if isinstance(raw, str) else ""


# Bumped by whoever writes or clears bakes (:func:`addon.runner.write_result`, the registry's
# ``clear``): memos of "which objects are baked" (:mod:`addon.scene_state`) compare it and start
# over when it moved, without this layer knowing them.
_generation = [0]


def changed():
    """Some object's bakes were written or removed."""
    _generation[0] += 1


def generation() -> int:
    return _generation[0]
