"""The writer protocol every product's storage follows, and the one "is it baked?" rule.

A writer stores one product's arrays on an object and answers for its own layout only, so
products coexist on an object (:mod:`.mesh_attributes` for vertex products, :mod:`.images` for
image-backed ones; each product folder's ``writer.py`` holds its instance, ``WRITER``):

- ``kind`` (the registry kind), ``array`` (the result array it stores), ``object_types``
  (object types it stores on; meshes unless it says otherwise);
- ``write(obj, inp, local, entry, **options)``: store ``local`` (the receiver's arrays in
  object space) and the metadata ``entry`` (:mod:`.metadata`, under ``kind``);
- ``read(obj)``, ``metadata(obj)``, ``storage(obj)`` (where it lives, the owner-tag holder),
  ``is_baked(obj)``, ``stale_reason(obj, meta=None)``, ``not_owned_reason(obj)``,
  ``clear(obj)`` (only what ``obj`` owns), ``modifier(obj)``, ``mesh_names(mesh)``, ``order(obj)``.
"""
from __future__ import annotations

from typing import Protocol

from . import metadata


class Writer(Protocol):
    kind: str
    array: str

    def write(self, obj, inp, local, entry: dict, **options): ...

    def read(self, obj): ...

    def metadata(self, obj) -> dict | None: ...

    def storage(self, obj): ...

    def is_baked(self, obj) -> bool: ...

    def stale_reason(self, obj, meta=None, **kw) -> str | None: ...

    def clear(self, obj) -> bool: ...


def stores_on(writer, obj) -> bool:
    """``obj`` is of a type ``writer`` stores on (meshes, unless it says otherwise)."""
    return getattr(obj, "type", None) in getattr(writer, "object_types", ("MESH",))


def stores_baked(writer, obj) -> bool:
    """``obj`` holds a bake of its own in ``writer``'s layout (metadata and data; copies and
    linked duplicates that merely see another object's data are not baked)."""
    return metadata.has_any(obj) and stores_on(writer, obj) and writer.is_baked(obj)
