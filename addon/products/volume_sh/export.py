"""Export of baked probe volumes (product ``volume_sh``): per volume the core's npz (what
``python -m core.cli probe`` reads: ``core.volume_ops.Volume.save``) and a copy of its EXR
atlas, plus one JSON sidecar listing the volumes (grid, orders, convention, atlas layout) and
optionally the scene's SH lighting. Every file is written beside its target and renamed when
complete (:mod:`core.fileio`)."""
from __future__ import annotations

import json
import os

import bpy
import numpy as np

from ....core import fileio, imageio, sh, volume_ops
from ...export import Exporter, _stem, lighting_section, safe_name
from . import writer as volume_images

FORMAT_NAME = "prt-baker-volume-export"
FORMAT_VERSION = 1


def volume_arrays(obj, depsgraph=None, writer=None) -> dict:
    """``matrix``, ``validity``, ``valid``, ``offset`` and the bake's metadata of a baked volume."""
    w = writer or volume_images.WRITER
    arrays, side = w.read_arrays(obj)
    return {**arrays, "meta": w.metadata(obj), "sidecar": side}


def export(context, objects, filepath: str, *, npz: bool = True, atlas: bool = True, include_lighting=True,
           log=None, **_ignored) -> dict:
    """Write the export for the baked volume objects among ``objects``. Returns the sidecar."""

    w = volume_images.WRITER
    vols = [o for o in objects if w.is_baked(o)]
    if not vols:
        raise ValueError("none of the objects has a PRT probe-volume bake")
    stem = _stem(bpy.path.abspath(filepath))
    os.makedirs(os.path.dirname(stem) or ".", exist_ok=True)
    entries = []
    for obj in vols:
        data = volume_arrays(obj, writer=w)
        meta, side = data["meta"], data["sidecar"]
        base = safe_name(obj.name)
        entry = {"name": obj.name, "grid": side["grid"], "order": meta["order"], "order_in": meta["order_in"],
                 "atlas_layout": side["atlas"], "channels": side["channels"], "bake": meta}
        if npz:
            vmeta = {**side.get("bake", {}), "product": "volume_sh", "bounds": meta["bounds"],
                     "resolution": meta["resolution"], "order": meta["order"], "order_in": meta["order_in"],
                     "convention": side.get("convention") or sh.convention()}
            vol = volume_ops.Volume(vmeta, data["matrix"], data["validity"], data["valid"], data["offset"])
            path = f"{stem}.{base}.npz"
            with fileio.atomic_path(path) as tmp:
                vol.save(tmp)  # the temporary name keeps .npz: numpy writes exactly there
            entry["npz"] = os.path.basename(path)
        if atlas:
            px, _lay = volume_images.pack({k: data[k] for k in ("matrix", "validity", "valid", "offset")})
            path = f"{stem}.{base}.exr"
            with fileio.atomic_path(path) as tmp:
                imageio.write_exr(tmp, np.ascontiguousarray(px[::-1]),
                                  header_attrs={volume_images.SIDECAR_PROP: json.dumps(side, sort_keys=True)})
            entry["exr"] = os.path.basename(path)
        entries.append(entry)
    sidecar = {"format": FORMAT_NAME, "format_version": FORMAT_VERSION,
               "generator": f"PRT Baker (Blender {bpy.app.version_string})", "convention": sh.convention(),
               "frame": "world", "formula": "R[a,c] = sum_b matrix[i,j,k,a,b,c] * light[b,c] (radiance SH)",
               "volumes": entries}
    section = lighting_section(context.scene) if include_lighting else None
    if section is not None:
        sidecar["lighting"] = section
    with fileio.atomic_write(stem + ".volumes.json", "w", encoding="utf-8") as fh:
        json.dump(sidecar, fh, indent=1)
    sidecar["paths"] = {"json": stem + ".volumes.json"}
    if log is not None:
        log.info(f"Exported {len(entries)} probe volume(s) to {stem}.volumes.json")
    return sidecar


EXPORTER = Exporter("volume_sh", volume_arrays, export)
