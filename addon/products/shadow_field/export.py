"""The shadow field's export: per caster the EXR set + JSON sidecar of
:mod:`core.shadow_field_exr` next to the export path (``STEM.shadow.<caster>.*``), and
``STEM.shadows.json`` listing them with each caster's world transform at export time and the
runtime formula (``docs/shadows.md``)."""
from __future__ import annotations

import json
import os

import bpy

from ....core import fileio, sh, shadow_field_exr
from ...export import Exporter
from . import writer as storage

FORMAT = "prt-shadow-fields"


def arrays(obj, depsgraph=None) -> dict:
    f = storage.read(obj)
    return {} if f is None else {"prv_weights": f.prv_weights, "ao_slope": f.ao_slope}


def export(context, objects, filepath: str, *, log=None, **_ignored) -> dict:
    casters = [o for o in objects if storage.is_baked(o)]
    if not casters:
        raise ValueError("none of the objects has a shadow field")
    stem = os.path.splitext(bpy.path.abspath(filepath))[0]
    folder = os.path.dirname(stem) or "."
    entries = []
    for obj in casters:
        name = f"{os.path.basename(stem)}.shadow.{storage.safe_name(obj.name)}"
        files = shadow_field_exr.write_images(folder, name, storage.read(obj))
        entries.append({"name": obj.name, "sidecar": f"{name}.shadow.json", "files": files,
                        "matrix_world": [list(r) for r in obj.matrix_world]})
    doc = {"format": FORMAT, "generator": f"PRT Baker (Blender {bpy.app.version_string})",
           "convention": sh.convention(), "casters": entries,
           "runtime": "per caster: attenuation = 1 - lost/unshadowed irradiance, lost = occlusion(w, u) . L in the "
                      "caster's frame; casters multiply (docs/shadows.md)"}
    with fileio.atomic_write(stem + ".shadows.json", "w", encoding="utf-8") as fh:
        json.dump(doc, fh, indent=1)
    doc["paths"] = {"json": stem + ".shadows.json"}
    if log is not None:
        log.info(f"Exported {len(entries)} shadow field(s) to {stem}.shadows.json")
    return doc


EXPORTER = Exporter("shadow_field", arrays, export)
