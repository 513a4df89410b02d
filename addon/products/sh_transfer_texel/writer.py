"""Texel-domain storage of a texel bake (product ``sh_transfer_texel``): float EXR images + sidecar.

A target's arrays (``core.texel``: ``transfer (H, W, n², 3)`` in object space after
``core.texel.to_object_space``, ``coverage (H, W)``, LDPRT maps when baked) are written with
``core.texel_exr.write_images(..., frame="object")`` — one 32-bit float OpenEXR per SH
coefficient (packing ``rgb``: ``STEM.T00.exr …``, R G B = the colour channels of coefficient
k), a coverage image and the JSON sidecar ``STEM.prt.json`` (``docs/texels.md`` §8) — and each
EXR is loaded as a Blender image (Non-Color, 32-bit float). The EXR files put the top row
first; Blender's ``image.pixels`` start at the bottom row, so :meth:`TexelWriter.read` flips
rows back (``a[::-1]``).

Where it lives (``storage`` in the object's metadata entry, the user's choice):

``"packed"``
    The EXR bytes are packed into the .blend (lossless); the sidecar is the images' custom
    property :data:`SIDECAR_PROP`.
``"file"``
    ``//prt_texels/<object>/STEM.*.exr`` + ``STEM.prt.json`` next to the saved .blend, written
    together (``core.fileio.staged_dir``).

The object points at its images with the ID property group :data:`IMAGES_PROP`
(``{"T00": image, …, "coverage": image}``); the first coefficient image is the *holder* that
carries the owner tag (:mod:`.owner`), so copies of the object see, but do not own, the bake.
Clearing removes the image datablocks (never files on disk). Metadata: ``obj["prt_bake"]
["sh_transfer_texel"]`` (:mod:`.metadata`), next to the vertex products' entries.
"""
from __future__ import annotations

import datetime
import json
import os
import shutil
import tempfile

import bpy
import numpy as np

from ....core import texel_exr
from ...storage import metadata, owner
from ...storage.images import ImageWriter, abspath

KIND = "sh_transfer_texel"
IMAGES_PROP = "prt_texel_images"     # object ID property group: part name -> image
SIDECAR_PROP = "prt_texel"           # image custom property: the sidecar JSON
NAME_PREFIX = "_prt_img_"            # this layout's names (the registry's collision check)
FOLDER = "prt_texels"


def group_name(obj_name: str) -> str:
    """The object's preview node group (``addon/preview/texel_group.py``), which holds users of
    its images."""
    return f"PRT Texel · {obj_name}"


def image_name(obj_name: str, part: str) -> str:
    return f"PRT Texel {obj_name} {part}"


def parts(order: int, packing: str = "rgb") -> list[str]:
    """The coefficient image parts of a bake of ``order`` (``T00 …`` or ``TP0 …``)."""
    return [p["part"] for p in texel_exr.transfer_layout(order, packing)]


def load_exr_image(path: str, storage: str, rel: str):
    """Load an EXR written for a bake as a Non-Color float image; packed (its file bytes, lossless)
    or pointing at ``rel``."""
    img = bpy.data.images.load(path, check_existing=False)
    img.colorspace_settings.name = "Non-Color"
    if storage == "packed":
        img.pack()
        img.filepath_raw = rel
    else:
        img.filepath = rel
    return img


class TexelWriter(ImageWriter):
    """Stores texel bakes as images on mesh objects (see the module docstring); the interface
    of :class:`.mesh_attributes.AttributeWriter` where the registry needs it (the shared
    parts: :class:`.images.ImageWriter`)."""

    kind = KIND
    array = "transfer"
    modifier_name = "PRT Texel"      # no copy modifier; unique in the registry
    order_key = "prt_texel_order"
    pattern = NAME_PREFIX + "{part}"
    object_types = ("MESH",)
    NOUN, VERB = "texel images", "are"
    FOLDER = FOLDER

    # ---- layout
    def names(self, order: int) -> list[str]:
        return [NAME_PREFIX + p for p in parts(order)] + [NAME_PREFIX + "coverage"]

    def owns_name(self, name: str) -> bool:
        return isinstance(name, str) and name.startswith(NAME_PREFIX)

    # ---- one object
    def images(self, obj) -> dict:
        """``{part: image}`` ``obj`` points at (owned or not)."""
        group = obj.get(IMAGES_PROP) if hasattr(obj, "get") else None
        if group is None or not hasattr(group, "keys"):
            return {}
        return {k: group[k] for k in group.keys() if isinstance(group[k], bpy.types.Image)}

    def holder(self, obj):
        imgs = self.images(obj)
        meta = self.metadata(obj) or {}
        first = (meta.get("parts") or ["T00"])[0]
        return imgs.get(first) or (imgs[sorted(imgs)[0]] if imgs else None)

    def uv_map(self, obj) -> str:
        return str((self.metadata(obj) or {}).get("uv_map") or "")

    def stale_reason(self, obj, meta=None, depsgraph=None, topology=None, positions=None) -> str | None:
        meta = self.metadata(obj) if meta is None else meta
        if meta is None:
            return None
        problem = self.ownership_problem(obj)
        if problem:
            return problem
        imgs = self.images(obj)
        missing = [p for p in meta.get("parts", []) if p not in imgs]
        if missing:
            return f"texel image(s) {', '.join(missing)} are missing"
        for img in imgs.values():
            if img.packed_file is None and not os.path.isfile(abspath(img)):
                return f"the texel image file is missing: {img.filepath}"
        uv = meta.get("uv_map")
        mesh = getattr(obj, "data", None)
        if uv and mesh is not None and mesh.uv_layers.get(uv) is None:
            return f"the UV map {uv!r} the bake used is gone"
        if topology is not None and meta.get("topology_hash") and topology != meta["topology_hash"]:
            return "the mesh topology changed since the bake"
        return None

    # ---- reading
    def sidecar(self, obj) -> dict | None:
        img = self.holder(obj)
        raw = img.get(SIDECAR_PROP) if img is not None else None
        try:
            return json.loads(raw) if raw else None
        except (TypeError, ValueError):
            return None

    def read_arrays(self, obj) -> dict:
        """``transfer (H, W, n², 3)`` (object space, row 0 = top) and ``coverage (H, W)`` of
        ``obj``'s own bake, from the images' pixels."""
        st = self.storage(obj)
        if st is None or not st.owned:
            raise ValueError(f"object {obj.name!r} has no {self.kind} bake of its own")
        side = self.sidecar(obj)
        if side is None:
            raise ValueError(f"the texel images of {obj.name!r} have no PRT sidecar")
        W, H = side["resolution"]
        imgs = self.images(obj)
        shapes = {"transfer": (H, W, side["coefficients"], 3), "coverage": (H, W)}
        out = {}
        entries = [("transfer", e) for e in side["files"]["transfer"]] + [("coverage", side["files"]["coverage"])]
        K = int(side.get("lobes") or 0)
        if K:
            shapes.update({"axes_tangent": (H, W, K, 3), "zh": (H, W, K, side["order"], 3)})
            entries += [(a, e) for a in ("axes_tangent", "zh") for e in side["files"].get(a, [])]
        for array, e in entries:
            part = _part_of(e["file"])
            img = imgs.get(part)
            if img is None:
                raise ValueError(f"{obj.name!r}: texel image {part} is missing")
            if tuple(img.size) != (W, H):
                raise ValueError(f"{obj.name!r}: texel image {img.name!r} is {tuple(img.size)}, expected {(W, H)}")
            buf = np.empty(W * H * 4, dtype=np.float32)
            img.pixels.foreach_get(buf)
            px = buf.reshape(H, W, 4)[::-1]           # image.pixels start at the bottom row
            a = out.setdefault(array, np.zeros(shapes[array], np.float32))
            for ch, where in e["channels"].items():
                c = "RGBA".index(ch) if ch in "RGBA" else 0
                a[(slice(None), slice(None)) + tuple(where["index"])] = px[..., c]
        out["coverage"] = np.rint(out["coverage"]).astype(np.uint8)
        if "axes_tangent" in out:   # stored as a normal map: rgb = 0.5 x + 0.5
            x = 2.0 * out["axes_tangent"].astype(np.float64) - 1.0
            n = np.linalg.norm(x, axis=-1, keepdims=True)
            out["axes_tangent"] = np.where(n > 1e-12, x / np.maximum(n, 1e-12), 0.0).astype(np.float32)
        return out

    def lobes(self, obj) -> int:
        return int((self.metadata(obj) or {}).get("lobes") or 0)

    def read(self, obj) -> np.ndarray:
        return self.read_arrays(obj)["transfer"]

    def forget(self):
        self._memo.clear()

    # ---- writing and clearing
    def write(self, obj, inp, arrays, entry: dict, storage: str = "packed", packing: str = "rgb") -> str:
        """Store one target's arrays (object space) on ``obj`` with metadata ``entry``. Every
        file is written (and every image loaded) before the previous bake is replaced."""

        if storage not in ("packed", "file"):
            raise ValueError(f"texel storage must be 'packed' or 'file', got {storage!r}")
        date = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
        core_meta = dict(entry.get("core") or {})
        core_meta["date"] = date
        rel_dir = self.file_target(obj.name)[0]
        tmpdir = None
        if storage == "file":
            if not bpy.data.filepath:
                raise ValueError("save the .blend first to write the texel images next to it (or choose Packed)")
            folder = bpy.path.abspath(rel_dir)
        else:
            tmpdir = tempfile.mkdtemp(prefix="prt_texel_")
            folder = tmpdir
        new = {}
        try:
            side = texel_exr.write_images(folder, obj.name, arrays, core_meta, packing=packing, frame="object",
                                          durable=storage == "file")  # packed: a private temp folder
            side_json = json.dumps(side, sort_keys=True, default=str)
            files = [e["file"] for e in side["files"]["transfer"]] + [side["files"]["coverage"]["file"]]
            for key in ("axes_tangent", "zh"):                 # LDPRT maps, when baked
                files += [e["file"] for e in side["files"].get(key, [])]
            for fname in files:
                img = load_exr_image(os.path.join(folder, fname), storage, f"{rel_dir}/{fname}")
                img[SIDECAR_PROP] = side_json
                new[_part_of(fname)] = img
        except BaseException:
            for img in new.values():
                bpy.data.images.remove(img)
            raise
        finally:
            if tmpdir is not None:
                shutil.rmtree(tmpdir, ignore_errors=True)
        # Blender data changes from here on: replace this object's previous bake only.
        st = self.storage(obj)
        previous = {p: i.name for p, i in self.images(obj).items()} if st is not None and st.owned else {}
        self.clear(obj)  # removes the previous images nothing reads any more
        for part, img in new.items():
            old = bpy.data.images.get(previous[part]) if part in previous else None
            if old is not None and old != img:
                # Still read by a preview (its image nodes, a copy's shared material): those
                # users now read the new bake, and the old image goes instead of lingering
                # beside a "<name>.001" new one.
                old.user_remap(img)
                bpy.data.images.remove(old)
            same = bpy.data.images.get(image_name(obj.name, part))
            if same is not None and same != img and same.users == 0:
                bpy.data.images.remove(same)
            img.name = image_name(obj.name, part)
        obj[IMAGES_PROP] = dict(new)
        pnames = [_part_of(e["file"]) for e in side["files"]["transfer"]]
        owner.stamp(new[pnames[0]], self.kind, obj)
        meta = {k: v for k, v in entry.items() if k != "core"}
        meta.update({
            "date": date, "storage": storage, "parts": pnames, "packing": packing,
            "images": {p: img.name for p, img in new.items()},
            "folder": rel_dir if storage == "file" else None,
            "sidecar": f"{rel_dir}/{texel_exr.stem(obj.name)}.prt.json" if storage == "file" else None,
            "resolution": list(side["resolution"]), "order": int(side["order"]), "lobes": int(side["lobes"]),
            "frame": "object",
            "core": {k: core_meta.get(k) for k in ("prt_baker_version", "margin", "supersample", "conservative",
                                                    "targets", "timings") if k in core_meta},
        })
        metadata.write(obj, self.kind, meta)
        obj[self.order_key] = int(side["order"])
        return storage

    def clear(self, obj, keep_image: bool = False) -> bool:
        """Remove ``obj``'s texel bake: metadata and its pointers to the images; its own images go
        once nothing else uses them (never another object's; files stay on disk)."""
        changed = False
        st = self.storage(obj)
        imgs = self.images(obj)
        if hasattr(obj, "get") and obj.get(IMAGES_PROP, None) is not None:
            del obj[IMAGES_PROP]
            changed = True
        if st is not None and st.owned:
            ng = bpy.data.node_groups.get(group_name(obj.name))
            if ng is not None and ng.users == 0:
                bpy.data.node_groups.remove(ng)   # the preview's group: it only reads these images
            for img in imgs.values():
                if img.users > 0:
                    if img == st.holder:
                        owner.unstamp(img, self.kind)   # a copy still points at it: the copy's now
                elif not keep_image:
                    bpy.data.images.remove(img)
        if metadata.remove(obj, self.kind):
            changed = True
        if hasattr(obj, "get") and self.order_key in obj:
            del obj[self.order_key]
            changed = True
        return changed


def _part_of(fname: str) -> str:
    """``"Cube.T03.exr"`` → ``"T03"``; ``"Cube.coverage.exr"`` → ``"coverage"``."""
    return fname[:-len(".exr")].rsplit(".", 1)[-1]


WRITER = TexelWriter()
