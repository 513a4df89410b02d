"""What the image-backed writers share (texel images :mod:`.texel_images`, probe atlases
:mod:`.volume_images`): the object points at its images through an ID property, the first one
(the *holder*) carries the owner tag (:mod:`.owner`), and the data sits either packed in the
.blend or in files in a folder next to it.

:class:`ImageWriter` holds the parts of the writer interface (the one of
:class:`.mesh_attributes.AttributeWriter` where the registry needs it) that do not depend on
the layout: metadata, ownership, the "a copy" and "missing" reasons, and the up-front check of
file storage. A subclass sets ``kind``, ``object_types``, ``NOUN`` / ``VERB`` (its words in
messages), ``FOLDER`` and implements :meth:`ImageWriter.holder`.
"""
from __future__ import annotations

import abc
import os
import re

import bpy

from ...core import fileio
from . import metadata, owner


class Storage:
    """Where an object's image data is: ``where`` ("packed" | "file"), the ``holder`` image,
    and whether the object ``owned`` it (``mesh`` is None: no mesh holds it)."""

    def __init__(self, where, holder, owned):
        self.where, self.holder, self.owned = where, holder, owned
        self.mesh = None


def safe_name(name: str) -> str:
    """An object name as a file-name part."""
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", name).strip("._") or "object"


def abspath(img) -> str:
    """The absolute path of an image's file (library-relative paths resolved)."""
    return bpy.path.abspath(img.filepath, library=img.library)


class ImageWriter(abc.ABC):
    """Base of the image-backed product writers (see the module docstring)."""

    kind: str = ""
    object_types: tuple = ("MESH",)
    NOUN, VERB = "images", "are"              # "its texel images are the bake of 'A' (a copy)"
    FOLDER = ""                               # file storage: //FOLDER/... next to the .blend

    def __init__(self):
        self._memo = {}

    # ---- no mesh layout, no copy modifier (the shared preview code asks every writer)
    def mesh_names(self, mesh) -> list[str]:
        return []

    def modifier(self, obj):
        return None

    def storage_mesh(self, obj):
        return None

    def sync_modifier(self, obj, extra=None) -> bool:
        return False

    # ---- one object
    def metadata(self, obj) -> dict | None:
        return metadata.read(obj, self.kind)

    @abc.abstractmethod
    def holder(self, obj):
        """The image ``obj`` points at that carries the owner tag (owned or not), or None."""

    def storage(self, obj) -> Storage | None:
        if getattr(obj, "type", None) not in self.object_types:
            return None
        img = self.holder(obj)
        if img is None:
            return None
        where = "packed" if img.packed_file is not None else "file"
        return Storage(where, img, owner.owns(obj, img, self.kind))

    def is_baked(self, obj) -> bool:
        st = self.storage(obj)
        return st is not None and st.owned and self.metadata(obj) is not None

    def order(self, obj) -> int | None:
        meta = self.metadata(obj)
        return int(meta["order"]) if meta and meta.get("order") else None

    def not_owned_reason(self, obj) -> str | None:
        st = self.storage(obj)
        if st is None or st.owned:
            return None
        return (f"its {self.NOUN} {self.VERB} the bake of {owner.whose(st.holder, self.kind, obj)} (a copy): "
                "bake it to give it its own")

    def ownership_problem(self, obj) -> str | None:
        """The first reasons of every staleness check: no images, or another object's."""
        st = self.storage(obj)
        if st is None:
            return f"the baked {self.NOUN} {self.VERB} missing"
        if not st.owned:
            return self.not_owned_reason(obj)
        return None

    def file_problem(self, obj_name: str) -> str | None:
        """Why file storage for ``obj_name`` could not write next to the .blend (or ``None``):
        asked before a bake, so an unsaved file or an unwritable folder never costs the bake."""

        if not bpy.data.filepath:
            return (f"Save the .blend file first: the {self.NOUN} {self.VERB} written next to it "
                    "(or choose Storage ▸ Packed)")
        folder, file = self.file_target(obj_name)
        folder = bpy.path.abspath(folder)
        problem = fileio.folder_problem(folder)
        if problem is None and file is not None and os.path.isdir(folder):
            problem = fileio.writable_dir_problem(bpy.path.abspath(file))
        where = bpy.path.abspath(file) if file is not None else folder
        return f"cannot write the {self.NOUN} {where}: {problem}" if problem else None

    def file_target(self, obj_name: str) -> tuple[str, str | None]:
        """``(folder, file or None)``, blend-relative, that file storage writes for
        ``obj_name``: by default a folder of its own, ``//FOLDER/<name>``."""
        return f"//{self.FOLDER}/{safe_name(obj_name)}", None
