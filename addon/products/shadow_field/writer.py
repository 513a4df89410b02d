"""The shadow field's writer (``WRITER``): where a caster's field lives in Blender: the EXR set of :mod:`core.shadow_field_exr`
loaded as 32-bit float Non-Color images (packed into the .blend, or files in
``//prt_shadow/<caster>/`` next to it) and its sidecar, metadata entry
``obj["prt_bake"]["shadow_field"]`` (settings, the core metadata, the sidecar, the image names).

A re-bake replaces the caster's images (same names) instead of piling up copies; nothing is
written before the whole bake succeeded (the runner calls :func:`write` from ``finish``).
"""
from __future__ import annotations

import os
import re
import shutil
import tempfile
import types

import bpy
import numpy as np

from ....core import fileio, shadow_field, shadow_field_exr
from ...storage import metadata

KIND = "shadow_field"
FOLDER = "//prt_shadow"
IMAGE_PREFIX = "PRT Shadow"


def safe_name(name: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name) or "caster"


def file_problem(obj_name: str) -> str | None:
    """Why file storage cannot be written for ``obj_name`` now (None when it can)."""
    if not bpy.data.filepath:
        return "Save the .blend first: file storage of a shadow field lives next to it (or use packed storage)"
    return fileio.folder_problem(bpy.path.abspath(f"{FOLDER}/{safe_name(obj_name)}"))


def _image_name(obj_name: str, file_name: str) -> str:
    tail = file_name.split(".shadow", 1)[1].rsplit(".", 1)[0].lstrip("_") or "field"
    return f"{IMAGE_PREFIX} {obj_name} {tail}"


def write(obj, result, settings: dict, storage: str = "packed") -> dict:
    """Store ``result`` (a :class:`core.shadow_field.ShadowFieldResult`) on ``obj``; returns the entry."""
    if storage not in ("packed", "file"):
        raise ValueError(f"shadow-field storage must be 'packed' or 'file', got {storage!r}")
    field = shadow_field.ShadowField.from_result(result)
    safe = safe_name(obj.name)
    tmp = None
    if storage == "file":
        folder = bpy.path.abspath(f"{FOLDER}/{safe}")
    else:
        folder = tmp = tempfile.mkdtemp(prefix="prt_shadow_")
    try:
        files = shadow_field_exr.write_images(folder, safe, field)
        new = []  # every new image loaded (and packed) before an old one goes: a failure keeps the old set
        try:
            for f in files:
                if not f.endswith(".exr"):
                    continue
                img = bpy.data.images.load(os.path.join(folder, f), check_existing=False)
                new.append((f, img))
                img.colorspace_settings.is_data = True
                if storage == "file":
                    img.filepath = bpy.path.relpath(os.path.join(folder, f)) if bpy.data.filepath else img.filepath
                else:
                    img.pack()
        except BaseException:
            for _f, img in new:
                bpy.data.images.remove(img)
            raise
        names = {}
        for f, img in new:
            name = _image_name(obj.name, f)
            old = bpy.data.images.get(name)
            if old is not None and old != img:
                bpy.data.images.remove(old)
            img.name = name
            names[f] = img.name
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
    entry = {"storage": storage, "folder": f"{FOLDER}/{safe}" if storage == "file" else None, "images": names,
             "vertex_count": len(obj.data.vertices) if getattr(obj, "type", None) == "MESH" else None,
             "settings": settings, "sidecar": shadow_field_exr.sidecar(field, safe),
             "core": {k: v for k, v in result.metadata.items() if k not in ("convention",)}}
    metadata.write(obj, KIND, entry)
    return entry


def _pixels(img) -> np.ndarray:
    """(H, W, 4) float32, row 0 = top (Blender stores row 0 = bottom)."""
    w, h = img.size
    px = np.empty(w * h * 4, dtype=np.float32)
    img.pixels.foreach_get(px)
    return px.reshape(h, w, 4)[::-1]


def read(obj) -> shadow_field.ShadowField | None:
    """The caster's field from its stored images (None when it has none; ``ValueError`` when an
    image is missing)."""
    entry = metadata.read(obj, KIND)
    if not entry:
        return None
    images = {}
    for f, name in entry["images"].items():
        img = bpy.data.images.get(name)
        if img is None:
            raise ValueError(f"{obj.name}: shadow-field image {name!r} is missing (bake the field again)")
        images[f] = _pixels(img)
    return shadow_field_exr.field_from_sidecar(entry["sidecar"], images)


def is_baked(obj) -> bool:
    entry = metadata.read(obj, KIND)
    return bool(entry) and all(bpy.data.images.get(n) is not None for n in entry.get("images", {}).values())


def clear(obj) -> bool:
    """Remove the caster's field (images and metadata); True when there was one."""
    entry = metadata.read(obj, KIND)
    if not entry:
        return False
    for name in entry.get("images", {}).values():
        img = bpy.data.images.get(name)
        if img is not None:
            bpy.data.images.remove(img)
    metadata.remove(obj, KIND)
    return True


def image_names(obj) -> list[str]:
    entry = metadata.read(obj, KIND)
    return list((entry or {}).get("images", {}).values())


class ShadowFieldWriter:
    """The registry's writer for ``shadow_field`` (the protocol of :mod:`addon.storage.writer`):
    images + sidecar per caster, on mesh objects."""

    kind = KIND
    array = "prv_weights"
    object_types = ("MESH",)
    modifier_name = "PRT Shadow Field"  # no modifier: the name only keeps the layouts distinct

    def write(self, obj, inp, local, entry: dict, storage: str = "packed", **_options):
        """``local``: the result's arrays of ``obj`` (object frame already); ``entry`` holds
        ``settings`` and ``core`` (the core metadata)."""
        res = shadow_field.ShadowFieldResult(obj.name, local, dict(entry.get("core", {})))
        return write(obj, res, dict(entry.get("settings", {})), storage)

    def read(self, obj):
        return read(obj)

    def metadata(self, obj) -> dict | None:
        return metadata.read(obj, KIND)

    def storage(self, obj):
        names = image_names(obj)
        return types.SimpleNamespace(where="images", holder=bpy.data.images.get(names[0]) if names else None)

    def is_baked(self, obj) -> bool:
        return is_baked(obj)

    def stale_reason(self, obj, meta=None, **_kw) -> str | None:
        meta = meta if meta is not None else self.metadata(obj)
        if not meta:
            return None
        missing = [n for n in meta.get("images", {}).values() if bpy.data.images.get(n) is None]
        if missing:
            return f"{len(missing)} shadow-field image(s) missing"
        count = meta.get("vertex_count")
        if count is not None and getattr(obj, "type", None) == "MESH" and len(obj.data.vertices) != count:
            return f"the caster's mesh changed since the bake ({len(obj.data.vertices)} vertices, baked with {count})"
        return None

    def not_owned_reason(self, obj) -> str:
        return ""

    def clear(self, obj) -> bool:
        return clear(obj)

    def modifier(self, obj):
        return None

    def storage_mesh(self, obj):
        return None  # nothing on the mesh (the CPU preview's colour never goes here)

    def sync_modifier(self, obj, extra=None) -> bool:
        return False

    def mesh_names(self, mesh) -> list:
        return []

    order_key = "prt_shadow_order"  # unused on meshes: distinct from the attribute products' keys

    def names(self, order=None) -> list:
        """Mesh attribute names of this layout: none (the field lives in images)."""
        return []

    def owns_name(self, name: str) -> bool:
        return False

    def order(self, obj) -> int | None:
        meta = self.metadata(obj)
        return int(meta["settings"]["order"]) if meta and "settings" in meta else None


WRITER = ShadowFieldWriter()
