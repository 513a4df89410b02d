"""Grid-domain storage of a probe volume (product ``volume_sh``): one EXR atlas + a JSON sidecar.

The volume's arrays (``core.volume``: ``matrix (NX, NY, NZ, n_out², n_in², 3)``, ``validity``,
``valid``, ``offset``) are written as **one float32 RGB OpenEXR image**, a 3D atlas whose
z-slices are laid out in 2D:

- a *layer* is one scalar per probe and colour channel: layers ``0 .. n_out²·n_in² − 1`` are
  the matrix elements ``(a, b)`` at layer ``a·n_in² + b`` (RGB = the colour channels c), then
  layer ``offset`` (RGB = the virtual offset x, y, z in world units) and layer ``validity``
  (R = validity, G = valid as 0/1, B = 0);
- a *tile* is one z-slice of one layer, ``NX`` pixels wide and ``NY`` tall: tile
  ``t = layer·NZ + k``, probe ``(i, j, k)`` at pixel ``x = col·NX + i``, ``y = row·NY + j``
  with ``col = t mod C``, ``row = t div C`` (``C`` columns, chosen to keep the image near
  square) and ``y`` counted **from the bottom** (Blender's pixel order and UV ``v``; the EXR file
  stores the top row first, so file row = ``H − 1 − y``).

The **sidecar** (:func:`sidecar`: grid origin, size, spacing, resolution, orders, SH convention,
channel and atlas layout, the core's metadata) is the EXR header attribute ``prt_volume``, the
image's custom property ``prt_volume`` and — when written next to the .blend — a ``.json`` file
beside the ``.exr``.

Where it lives (``storage`` in the object's metadata entry, the user's choice):

``"packed"``
    The EXR bytes are packed into the .blend (lossless: the file itself is packed).
``"file"``
    ``//prt_volumes/<object>.exr`` (+ ``.json``) next to the saved .blend, written atomically.

The image is the data's *holder*: the volume object points at it with the ID property
:data:`IMAGE_PROP` (so a copy of the object shares it and :mod:`.owner` tells the owner from
the copy), it carries the owner tag, and only its owner replaces or removes it. Clearing a bake
removes the image datablock, never files on disk.
"""
from __future__ import annotations

import datetime
import json
import math
import os
import shutil
import tempfile

import bpy
import numpy as np

from ....core import fileio, imageio
from ...storage import metadata, owner
from ...storage.images import ImageWriter, abspath, safe_name
from . import object as volume_object

KIND = "volume_sh"
IMAGE_PROP = "prt_volume_image"     # object ID property -> the atlas image (holder)
SIDECAR_PROP = "prt_volume"         # image custom property / EXR header attribute: the sidecar JSON
FORMAT_NAME = "prt-baker-volume"
FORMAT_VERSION = 1
LAYER_PREFIX = "_prt_v_"            # names of this layout's layers (registry: owns_name)
FOLDER = "prt_volumes"
MAX_IMAGE_SIDE = 16384


# ---------------------------------------------------------------- the atlas (bpy-free)
def layer_names(order: int, order_in: int) -> list[str]:
    """The atlas layers of a bake of ``order`` × ``order_in``, in layer order."""
    return ([f"{LAYER_PREFIX}m{a}_{b}" for a in range(order * order) for b in range(order_in * order_in)]
            + [f"{LAYER_PREFIX}offset", f"{LAYER_PREFIX}validity"])


def atlas_shape(resolution, layers: int) -> dict:
    """Tile and image sizes of an atlas with ``layers`` layers (``ValueError`` when too large)."""
    nx, ny, nz = (int(v) for v in resolution)
    tiles = layers * nz
    cols = max(1, min(tiles, int(round(math.sqrt(tiles * ny / nx)))))
    rows = -(-tiles // cols)
    w, h = cols * nx, rows * ny
    if max(w, h) > MAX_IMAGE_SIDE:
        raise ValueError(f"probe atlas {w}×{h} exceeds {MAX_IMAGE_SIDE} pixels per side: use a coarser grid "
                         "or lower orders")
    return {"tile_width": nx, "tile_height": ny, "columns": cols, "rows": rows, "tiles": tiles,
            "width": w, "height": h}


def pack(arrays: dict) -> tuple[np.ndarray, dict]:
    """``(H, W, 3) float32`` atlas (row 0 = **bottom**) of a volume's arrays, and its layout."""
    M = np.asarray(arrays["matrix"], dtype=np.float32)
    nx, ny, nz, no, ni, _ = M.shape
    L = no * ni + 2
    lay = atlas_shape((nx, ny, nz), L)
    layers = np.empty((L, nx, ny, nz, 3), dtype=np.float32)
    layers[: no * ni] = M.reshape(nx, ny, nz, no * ni, 3).transpose(3, 0, 1, 2, 4)
    layers[no * ni] = np.asarray(arrays["offset"], dtype=np.float32)
    val = np.zeros((nx, ny, nz, 3), dtype=np.float32)
    val[..., 0] = arrays["validity"]
    val[..., 1] = np.asarray(arrays["valid"], dtype=np.float32)
    layers[no * ni + 1] = val
    # tiles t = layer·NZ + k, each (NY rows, NX columns)
    tiles = layers.transpose(0, 3, 2, 1, 4).reshape(L * nz, ny, nx, 3)
    C, R = lay["columns"], lay["rows"]
    full = np.zeros((R * C, ny, nx, 3), dtype=np.float32)
    full[: len(tiles)] = tiles
    img = full.reshape(R, C, ny, nx, 3).transpose(0, 2, 1, 3, 4).reshape(R * ny, C * nx, 3)
    return img, lay


def unpack(img: np.ndarray, resolution, order: int, order_in: int) -> dict:
    """Inverse of :func:`pack`: ``matrix``, ``offset``, ``validity``, ``valid`` from an atlas
    ``(H, W, ≥3)`` (row 0 = bottom)."""
    nx, ny, nz = (int(v) for v in resolution)
    no, ni = order * order, order_in * order_in
    L = no * ni + 2
    lay = atlas_shape((nx, ny, nz), L)
    C, R = lay["columns"], lay["rows"]
    a = np.asarray(img)[..., :3]
    if a.shape[:2] != (R * ny, C * nx):
        raise ValueError(f"probe atlas is {a.shape[1]}×{a.shape[0]} pixels, expected {C * nx}×{R * ny} for "
                         f"{nx}×{ny}×{nz} probes at orders {order}×{order_in}")
    tiles = a.reshape(R, ny, C, nx, 3).transpose(0, 2, 1, 3, 4).reshape(R * C, ny, nx, 3)[: L * nz]
    layers = tiles.reshape(L, nz, ny, nx, 3).transpose(0, 3, 2, 1, 4)  # (L, nx, ny, nz, 3)
    M = layers[: no * ni].transpose(1, 2, 3, 0, 4).reshape(nx, ny, nz, no, ni, 3)
    val = layers[no * ni + 1]
    return {"matrix": np.ascontiguousarray(M, dtype=np.float32),
            "offset": np.ascontiguousarray(layers[no * ni], dtype=np.float32),
            "validity": np.ascontiguousarray(val[..., 0], dtype=np.float32),
            "valid": val[..., 1] > 0.5}


def sidecar(meta: dict, layout: dict) -> dict:
    """The JSON sidecar of a volume atlas (``meta``: the core's result metadata)."""
    lo = np.array(meta["bounds"][:3], dtype=np.float64)
    hi = np.array(meta["bounds"][3:], dtype=np.float64)
    order, order_in = int(meta["order"]), int(meta["order_in"])
    return {
        "format": FORMAT_NAME,
        "format_version": FORMAT_VERSION,
        "product": KIND,
        "grid": {"origin": lo.tolist(), "size": (hi - lo).tolist(), "bounds": list(meta["bounds"]),
                 "resolution": list(meta["resolution"]), "spacing": list(meta["spacing"]),
                 "points": "probe [i, j, k] at origin + (i, j, k) * spacing, bounds inclusive, world frame, "
                           "axis-aligned (EEVEE's sample positions of the volume object)"},
        "order": order,
        "order_in": order_in,
        "convention": meta.get("convention"),
        "formula": meta.get("matrix"),
        "channels": {"image": "float32 RGB OpenEXR; R, G, B = colour channels r, g, b of each layer",
                     "layers": ["matrix[a, b] for a < order^2, b < order_in^2 at layer a*order_in^2 + b",
                                "offset: RGB = virtual offset x, y, z (world units)",
                                "validity: R = validity, G = valid (0/1), B = 0"],
                     "layer_count": order * order * order_in * order_in + 2},
        "atlas": {**layout,
                  "tile": "tile t = layer * NZ + k holds z-slice k of a layer, NX wide and NY tall",
                  "pixel": "probe (i, j, k) of tile t at x = (t % columns) * NX + i, y = (t // columns) * NY + j",
                  "rows": layout["rows"],
                  "y_axis": "y counts from the bottom of the picture (Blender pixels, UV v); the EXR file "
                            "stores the top row first: file row = height - 1 - y"},
        "bake": {k: v for k, v in meta.items() if k not in ("convention",)},
    }


# ---------------------------------------------------------------- the writer
class VolumeWriter(ImageWriter):
    """Stores a volume bake on a Light Probe Volume object (see the module docstring); the same
    interface as :class:`.mesh_attributes.AttributeWriter` where the registry needs it (the
    shared parts: :class:`.images.ImageWriter`)."""

    kind = KIND
    array = "matrix"
    modifier_name = "PRT Volume"        # a volume has no copy modifier; unique in the registry
    order_key = "prt_volume_order"
    pattern = LAYER_PREFIX + "{layer}"
    object_types = ("LIGHT_PROBE",)
    NOUN, VERB = "probe atlas", "is"
    FOLDER = FOLDER                     # the module's folder name
    # self._memo: image session_uid -> (signature, arrays)

    # ---- layout
    def names(self, order: int, order_in: int | None = None) -> list[str]:
        """Layer names of a bake of ``order`` (× ``order_in``, default the same order)."""
        return layer_names(order, order if order_in is None else order_in)

    def owns_name(self, name: str) -> bool:
        return isinstance(name, str) and name.startswith(LAYER_PREFIX)

    def image(self, obj):
        """The atlas image ``obj`` points at (owned or not), or None."""
        img = obj.get(IMAGE_PROP) if hasattr(obj, "get") else None

        return img if isinstance(img, bpy.types.Image) else None

    holder = image

    def stale_reason(self, obj, meta=None, depsgraph=None, topology=None, positions=None) -> str | None:
        """Why the volume bake no longer fits the object, or None (also when not baked)."""
        meta = self.metadata(obj) if meta is None else meta
        if meta is None:
            return None
        problem = self.ownership_problem(obj)
        if problem:
            return problem
        img = self.holder(obj)
        if img.packed_file is None and not os.path.isfile(abspath(img)):
            return f"the probe atlas file is missing: {img.filepath}"
        try:
            now = volume_object.signature(obj)
        except ValueError as ex:
            return str(ex)
        if now["resolution"] != list(meta.get("resolution", [])):
            return (f"the volume's resolution is now {'×'.join(map(str, now['resolution']))}, the bake has "
                    f"{'×'.join(map(str, meta.get('resolution', [])))}")
        if not np.allclose(now["bounds"], meta.get("bounds", []), atol=1e-5):
            return "the volume object was moved or scaled since the bake"
        return None

    # ---- reading
    def read_arrays(self, obj) -> tuple[dict, dict]:
        """``(arrays, sidecar)`` of ``obj``'s own bake: ``matrix``, ``validity``, ``valid``,
        ``offset`` (memoised per image until it changes)."""
        st = self.storage(obj)
        if st is None or not st.owned:
            raise ValueError(f"object {obj.name!r} has no {self.kind} bake of its own")
        img = st.holder
        side = image_sidecar(img)
        if side is None:
            raise ValueError(f"image {img.name!r} has no PRT volume sidecar")
        key = (img.name, img.size[0], img.size[1], side.get("bake", {}).get("date"),
               json.dumps(side["grid"], sort_keys=True), obj.get(metadata.KEY, ""))
        hit = self._memo.get(img.session_uid)
        if hit is not None and hit[0] == key:
            return hit[1], side
        w, h = img.size[:]
        buf = np.empty(w * h * 4, dtype=np.float32)
        img.pixels.foreach_get(buf)
        arrays = unpack(buf.reshape(h, w, 4), side["grid"]["resolution"], side["order"], side["order_in"])
        self._memo[img.session_uid] = (key, arrays)
        return arrays, side

    def read(self, obj) -> np.ndarray:
        """``matrix (NX, NY, NZ, n_out², n_in², 3)`` of ``obj``'s own bake."""
        return self.read_arrays(obj)[0]["matrix"]

    def forget(self):
        self._memo.clear()

    # ---- writing and clearing
    def file_target(self, obj_name: str) -> tuple[str, str | None]:
        return f"//{FOLDER}", f"//{FOLDER}/{safe_name(obj_name)}.exr"

    def write(self, obj, inp, arrays, entry: dict, storage: str = "packed") -> str:
        """Store a volume result's arrays on volume object ``obj`` with metadata ``entry``.

        ``inp``: unused (the interface of the mesh writers); ``arrays``: the result's arrays of
        the one target (``matrix``, ``validity``, ``valid``, ``offset``); ``entry`` must hold the
        core metadata under ``"core"`` (bounds, resolution, orders, spacing, ...).
        The EXR is encoded and (for ``"file"``) written before anything in Blender changes.
        """

        if storage not in ("packed", "file"):
            raise ValueError(f"volume storage must be 'packed' or 'file', got {storage!r}")
        core_meta = dict(entry["core"])
        img_px, layout = pack(arrays)
        date = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
        core_meta["date"] = date
        side = sidecar(core_meta, layout)
        side_json = json.dumps(side, sort_keys=True)
        file_px = np.ascontiguousarray(img_px[::-1])  # EXR: top row first
        header = {SIDECAR_PROP: side_json}
        name = f"PRT Volume {obj.name}"
        rel = self.file_target(obj.name)[1]
        tmpdir = None
        if storage == "file":
            if not bpy.data.filepath:
                raise ValueError("save the .blend first to write the probe atlas next to it (or choose Packed)")
            path = bpy.path.abspath(rel)
            os.makedirs(os.path.dirname(path), exist_ok=True)
            problem = fileio.writable_dir_problem(path)
            if problem:
                raise ValueError(f"cannot write the probe atlas {path}: {problem}")
            with fileio.atomic_path(path) as tmp:
                imageio.write_exr(tmp, file_px, header_attrs=header)
            with fileio.atomic_write(os.path.splitext(path)[0] + ".json", "w", encoding="utf-8") as fh:
                json.dump(side, fh, indent=1, sort_keys=True)
            load_path = path
        else:
            tmpdir = tempfile.mkdtemp(prefix="prt_volume_")
            load_path = os.path.join(tmpdir, f"{safe_name(obj.name)}.exr")
            imageio.write_exr(load_path, file_px, header_attrs=header)
        try:
            new = bpy.data.images.load(load_path, check_existing=False)
            new.colorspace_settings.name = "Non-Color"
            if storage == "packed":
                new.pack()
                new.filepath_raw = rel  # where Unpack would write it
            else:
                new.filepath = rel
        finally:
            if tmpdir is not None:
                shutil.rmtree(tmpdir, ignore_errors=True)
        new[SIDECAR_PROP] = side_json
        # Blender data changes from here on: replace the previous bake of this object only.
        self.clear(obj, keep_image=False)
        old = bpy.data.images.get(name)
        if old is not None and old != new and old.users == 0:
            bpy.data.images.remove(old)
        new.name = name
        obj[IMAGE_PROP] = new
        owner.stamp(new, self.kind, obj)
        meta = {k: v for k, v in entry.items() if k != "core"}
        meta.update({
            "date": date, "storage": storage, "image": new.name, "path": rel,
            "sidecar": (os.path.splitext(rel)[0] + ".json") if storage == "file" else None,
            "order": int(core_meta["order"]), "order_in": int(core_meta["order_in"]),
            "bounds": list(core_meta["bounds"]), "resolution": list(core_meta["resolution"]),
            "spacing": list(core_meta["spacing"]),
            "probes": int(core_meta.get("probes", 0)), "probes_invalid": int(core_meta.get("probes_invalid", 0)),
            "probes_offset": int(core_meta.get("probes_offset", 0)),
            "atlas": {"width": layout["width"], "height": layout["height"], "layers": side["channels"]["layer_count"]},
            "core": {k: core_meta.get(k) for k in ("prt_baker_version", "ray_backend", "rays", "estimator",
                                                   "samples", "bounces", "seed", "surface_order", "timings")
                     if k in core_meta},
        })
        metadata.write(obj, self.kind, meta)
        obj[self.order_key] = int(core_meta["order"])
        self._memo.pop(new.session_uid, None)
        return storage

    def clear(self, obj, keep_image: bool = False) -> bool:
        """Remove ``obj``'s volume bake: its metadata entry and its pointer to the atlas; the
        image datablock goes once nothing uses it (never another object's; files stay on disk)."""
        changed = False
        st = self.storage(obj)
        if st is not None:
            img = st.holder
            del obj[IMAGE_PROP]
            changed = True
            if st.owned:
                if img.users > 0:  # a copy still points at it: it becomes the copy's (owner rule 1)
                    owner.unstamp(img, self.kind)
                elif not keep_image:
                    self._memo.pop(img.session_uid, None)
                    bpy.data.images.remove(img)
        elif hasattr(obj, "get") and obj.get(IMAGE_PROP, None) is not None:
            del obj[IMAGE_PROP]
            changed = True
        if metadata.remove(obj, self.kind):
            changed = True
        if hasattr(obj, "get") and self.order_key in obj:
            del obj[self.order_key]
            changed = True
        return changed


def image_sidecar(img) -> dict | None:
    raw = img.get(SIDECAR_PROP) if img is not None else None
    if not raw:
        return None
    try:
        return json.loads(raw)
    except (TypeError, ValueError):
        return None


WRITER = VolumeWriter()
