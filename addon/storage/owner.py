"""Which object a piece of stored bake data belongs to.

A product's data lives on a *holder*: the object's own mesh, or a hidden helper object
(:mod:`.helpers`). Blender copies custom properties and modifiers with their object, so a
copy (Shift+D, ``obj.copy()``) carries the original's bake metadata and its modifier points at
the original's helper, and a linked duplicate (Alt+D) shares the original's mesh. The holder's
**owner tag** tells the owner from such copies:

``holder["prt_owner"][kind] = {"name": owner name, "session": "<token>:<session_uid>"}``

:func:`owns` decides, in this order:

1. A holder used by one object only belongs to that object (a Shift+D copy of a mesh-stored
   bake owns its own copy of the mesh; a rename changes nothing).
2. A shared holder whose tag was stamped in this Blender session (the session ``token`` is
   current) belongs to the object with the stamped ``session_uid``: stable across renames
   and undo, and a copy or duplicate always has another one.
3. Otherwise (the file was reloaded or appended): to the object whose name the tag holds.
   The names are refreshed from the session ids before every save (:func:`refresh_names`)
   and the tags re-stamped after every load (:func:`restamp`), so renames survive saving.

Holders without a tag (files of PRT Baker 0.1): rule 1, else the legacy helper tag
``prt_helper_of`` (the owner's name); a shared legacy mesh belongs to nobody (re-bake).
"""
from __future__ import annotations

import uuid

TAG = "prt_owner"
LEGACY_HELPER_TAG = "prt_helper_of"

_token = uuid.uuid4().hex[:12]  # this session's stamps; renewed on every file load


def new_session():
    """Forget this session's stamps (call on file load: session ids are reassigned)."""
    global _token
    _token = uuid.uuid4().hex[:12]


def _stamp(obj) -> str:
    return f"{_token}:{obj.session_uid}"


def users(holder) -> int:
    """Real users of a holder (objects using the mesh, modifiers pointing at the helper)."""
    return holder.users - (1 if holder.use_fake_user else 0)


def shared(holder) -> bool:
    return users(holder) > 1


def tag(holder, kind: str) -> dict | None:
    group = holder.get(TAG) if hasattr(holder, "get") else None
    if group is None or kind not in group:
        return None
    entry = group[kind]
    return {"name": str(entry.get("name", "")), "session": str(entry.get("session", ""))}


def stamp(holder, kind: str, obj):
    """Mark ``holder``'s ``kind`` data as ``obj``'s."""
    group = holder.get(TAG)
    if group is None:
        holder[TAG] = {}
        group = holder[TAG]
    group[kind] = {"name": obj.name, "session": _stamp(obj)}


def unstamp(holder, kind: str):
    group = holder.get(TAG)
    if group is not None and kind in group:
        del group[kind]
        if not group.keys():
            del holder[TAG]


def owner_name(holder, kind: str) -> str | None:
    """The name the tag gives for the owner (for messages), or None."""
    t = tag(holder, kind)
    if t is not None:
        return t["name"]
    legacy = holder.get(LEGACY_HELPER_TAG) if hasattr(holder, "get") else None
    return str(legacy) if legacy else None


def whose(holder, kind: str, obj) -> str:
    """The owner of ``holder``'s ``kind`` data, for a copy's messages: ``'A'``, or "another
    object" when the tag names none (or names ``obj`` itself, renamed)."""
    name = owner_name(holder, kind)
    return f"'{name}'" if name and name != obj.name else "another object"


def owns(obj, holder, kind: str) -> bool:
    """Whether the ``kind`` data on ``holder`` (a mesh or helper ``obj`` uses) is ``obj``'s."""
    if not shared(holder):
        return True
    t = tag(holder, kind)
    if t is None:
        legacy = holder.get(LEGACY_HELPER_TAG)
        return bool(legacy) and legacy == obj.name
    token, _, sid = t["session"].partition(":")
    if token == _token:
        return sid == str(obj.session_uid)
    return t["name"] == obj.name


# ---------------------------------------------------------------- keeping tags current
def _holders(data):
    for coll in (data.meshes, data.objects):
        for holder in coll:
            if holder.library is None and holder.get(TAG) is not None:
                yield holder


def refresh_names(data):
    """Before saving: give every tag stamped this session its owner's current name."""
    by_session = None
    for holder in _holders(data):
        for kind in list(holder[TAG].keys()):
            t = tag(holder, kind)
            token, _, sid = t["session"].partition(":")
            if token != _token:
                continue
            if by_session is None:
                by_session = {str(o.session_uid): o for o in data.objects}
            obj = by_session.get(sid)
            if obj is not None and obj.name != t["name"]:
                holder[TAG][kind]["name"] = obj.name


def restamp(objects_and_holders):
    """After loading: stamp ``(obj, holder, kind)`` triples whose holder ``obj`` owns."""
    for obj, holder, kind in objects_and_holders:
        if holder.library is None and owns(obj, holder, kind):
            stamp(holder, kind, obj)
