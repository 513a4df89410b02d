"""Export of texel bakes (product ``sh_transfer_texel``): per object the OpenEXR set and JSON
sidecar of ``core.texel_exr.write_images`` (object frame: what the preview relights with the
lighting rotated into the object's frame), read back from the object's images, plus one JSON
index listing the objects and optionally the scene's SH lighting; with ``npz`` also per object
``<stem>.<object>.texels.npz`` (:func:`texel_bake_file`, read by ``core.cli relight``). The LDPRT
maps travel with the images when the bake has them. Files appear complete (:mod:`core.fileio`)."""
from __future__ import annotations

import json
import os

import bpy
import numpy as np

from ....core import engines, fileio, sh, texel_exr
from ...export import Exporter, _stem, bake_file, lighting_section, safe_name
from . import writer as texel_writer

FORMAT_NAME = "prt-baker-texel-export"
FORMAT_VERSION = 1


def texel_arrays(obj, depsgraph=None, writer=None) -> dict:
    """``transfer (H, W, n², 3)`` (object space, row 0 = top), ``coverage`` and the metadata."""
    w = writer or texel_writer.WRITER
    return {**w.read_arrays(obj), "meta": w.metadata(obj), "sidecar": w.sidecar(obj)}


def texel_bake_file(name: str, images: dict, side: dict) -> dict:
    """A texel bake as a ``core.cli`` bake file of one "mesh" whose points are the texels
    (:func:`addon.export.bake_file`), so ``core.cli relight`` relights the image as it is:
    ``NAME/transfer (H·W, n², 3)``, row-major from the top image row (texel (x, y) is point
    ``y·W + x``), ``NAME/coverage (H·W,)``, with LDPRT maps ``NAME/axes_tangent (H·W, K, 3)``,
    ``NAME/zh (H·W, K, n, 3)``, ``NAME/error (H·W,)``; metadata: product, order, resolution,
    lobes, frame (object), image convention."""
    W, H = side["resolution"]
    arrays = {k: np.asarray(v).reshape((H * W,) + np.asarray(v).shape[2:]) for k, v in images.items()}
    meta = {"product": "sh_transfer_texel", "order": side["order"], "resolution": [W, H], "lobes": side["lobes"],
            "frame": "object", "convention": side["convention"], "image_convention": side.get("image_convention"),
            "points": "texels, row-major from the top image row: texel (x, y) is point y*W + x",
            "metadata": side.get("metadata")}
    return bake_file(name, meta, arrays)


def export(context, objects, filepath: str, *, include_lighting=True, npz=True, log=None, engine=None,
           **_ignored) -> dict:
    """Write the images of the texel-baked objects among ``objects`` next to ``filepath``;
    ``engine`` (a ``core.engines`` name): the transfer in that engine's frame and SH basis, in the
    object's local frame (``--export DIR --engine E``); the LDPRT axes are tangent-space as ever."""

    w = texel_writer.WRITER
    objs = [o for o in objects if w.is_baked(o)]
    if not objs:
        raise ValueError("none of the objects has a PRT texel bake")
    stem = _stem(bpy.path.abspath(filepath))
    os.makedirs(os.path.dirname(stem) or ".", exist_ok=True)
    entries = []
    for obj in objs:
        data = texel_arrays(obj, writer=w)
        folder = f"{stem}.{safe_name(obj.name)}.texels"
        meta = data["meta"] or {}
        keep = ("transfer", "coverage", "axes_tangent", "zh", "error")  # LDPRT maps travel too
        images = {k: data[k] for k in keep if data.get(k) is not None}
        if engine is not None:
            images["transfer"] = engines.convert_transfer(images["transfer"], engine)
        if "axes_tangent" in images and "error" not in images:  # a bake stored before the fit error was kept:
            images["error"] = np.full(images["coverage"].shape, -1.0, np.float32)   # -1 = not known
        side = texel_exr.write_images(folder, obj.name, images, (data["sidecar"] or {}).get("metadata", {}),
                                      packing="rgb",
                                      frame="object" if engine is None else f"object ({engine} frame and SH basis)")
        entry = {"name": obj.name, "folder": os.path.basename(folder),
                 "sidecar": f"{os.path.basename(folder)}/{texel_exr.stem(obj.name)}.prt.json",
                 "uv_map": meta.get("uv_map"), "order": side["order"], "resolution": side["resolution"],
                 "lobes": side["lobes"], "matrix_world": [list(r) for r in obj.matrix_world]}
        if npz:
            path = f"{stem}.{safe_name(obj.name)}.texels.npz"
            with fileio.atomic_path(path) as tmp:
                np.savez_compressed(tmp, **texel_bake_file(obj.name, images, side))
            entry["npz"] = os.path.basename(path)
        entries.append(entry)
    index = {"format": FORMAT_NAME, "format_version": FORMAT_VERSION,
             "generator": f"PRT Baker (Blender {bpy.app.version_string})", "convention": sh.convention(),
             "frame": "object", "objects": entries}
    if engine is not None:
        index["engine"] = engines.get(engine).describe()
        index["frame"] = f"object ({engine} frame and SH basis; each object's own sidecar lists the arrays)"
    section = lighting_section(context.scene) if include_lighting else None
    if section is not None:
        index["lighting"] = section
    with fileio.atomic_write(stem + ".texels.json", "w", encoding="utf-8") as fh:
        json.dump(index, fh, indent=1)
    index["paths"] = {"json": stem + ".texels.json"}
    if log is not None:
        log.info(f"Exported {len(entries)} texel bake(s) to {stem}.texels.json")
    return index


EXPORTER = Exporter("sh_transfer_texel", texel_arrays, export)
