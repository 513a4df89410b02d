"""Engine export: ``prt-bake … --export DIR [--engine E]`` and *Export PRT Bake*'s engine choice.

Into ``DIR`` (checked writable before the bake), for the baked objects and volumes:

- ``<stem>.glb``: Blender's glTF exporter (``addon/products/sh_transfer/export.py``), then :func:`core.gltf_prt.rewrite`:
  transfer in the engine's frame and basis, ``_PRT_VERTEX`` index map, the vendor extension
  ``PRTBAKER_radiance_transfer`` (schema in ``docs/schema/``), compact layouts on request;
  ``<stem>.json`` (sidecar, with an ``engine`` section), ``<stem>.<object>.npz`` /
  ``.ldprt.npz`` (the project's own layout, Blender object frame);
- ``<volume>.volume.npz`` per probe volume (``core.volume_ops.Volume``: what ``core.cli probe``
  reads; Blender frame) and, per engine, ``<volume>.three.json`` / ``.unity.json`` /
  ``.godot.json`` / ``.unreal.json`` (``core/engine_files.py``);
- texel bakes: their EXR export (``addon/products/sh_transfer_texel/export.py``), the transfer
  converted to the engine's frame, LDPRT maps included.

The conversions themselves live in ``core/engines.py``; ``docs/engines.md`` describes them.
"""
from __future__ import annotations

import json
import math
import os

import numpy as np

from ..core import engine_files, engines, fileio, gltf_prt, sh, volume, volume_ops
from . import lighting, products   # the registry: this shared module reaches products only through it
from .export import safe_name

LAYOUTS = ("rgb", "mono")


def add_arguments(p):
    g = p.add_argument_group("engine export")
    g.add_argument("--export", metavar="DIR", default=None,
                   help="after the bake, export every baked product into DIR for an engine (docs/engines.md)")
    g.add_argument("--engine", choices=engines.EXPORT_ENGINES, default="gltf",
                   help="the engine whose frame, handedness, units and SH layout the export uses (default gltf)")
    g.add_argument("--transfer-layout", choices=LAYOUTS, default="rgb",
                   help="vertex transfer in the glTF: rgb (3 x n^2 floats) or mono (n^2 floats + albedo; "
                        "packed into _CUSTOM0..3 for Godot, TEXCOORD_n for Unity)")


def check(args, order: int) -> str | None:
    """Why ``--export`` cannot work (before any bake), or None."""
    if args.export is None:
        for opt, val, default in (("--engine", args.engine, "gltf"), ("--transfer-layout", args.transfer_layout, "rgb")):
            if val != default:
                return f"{opt} needs --export DIR"
        return None
    folder = os.path.abspath(args.export)
    if os.path.exists(folder) and not os.path.isdir(folder):
        return f"--export {args.export}: is not a folder"
    problem = fileio.writable_dir_problem(folder if os.path.isdir(folder) else os.path.dirname(folder) or ".",
                                          is_dir=True)
    if problem:
        return f"--export {args.export}: {problem}"
    try:
        engines.check_vertex_capacity(args.engine, order, args.transfer_layout)
    except ValueError as ex:
        return f"--engine {args.engine}: {ex}"
    return None


def _lighting(scene):
    L = lighting.stored(scene)
    if L is None:
        L, _src, _log = lighting.update_scene(scene)
    return np.asarray(L, dtype=np.float64)


def _camera(scene, eng):
    """The scene camera for viewers (``None`` without one)."""
    cam = scene.camera
    if cam is None or cam.type != "CAMERA":
        return None
    r = scene.render
    w, h = r.resolution_x * r.pixel_aspect_x, r.resolution_y * r.pixel_aspect_y
    aspect = w / h
    data = cam.data
    fit = data.sensor_fit if data.sensor_fit != "AUTO" else ("HORIZONTAL" if w >= h else "VERTICAL")
    if data.type == "ORTHO":
        height = data.ortho_scale / aspect if fit == "HORIZONTAL" else data.ortho_scale
        return gltf_prt.camera_section(cam.matrix_world, "orthographic", aspect, ortho_height=height,
                                       clip=(data.clip_start, data.clip_end), engine=eng)
    sensor = data.sensor_width if fit == "HORIZONTAL" or data.sensor_fit == "AUTO" else data.sensor_height
    half = math.atan(sensor / 2.0 / data.lens)
    yfov = 2.0 * math.atan(math.tan(half) / aspect) if fit == "HORIZONTAL" else 2.0 * half
    return gltf_prt.camera_section(cam.matrix_world, "perspective", aspect, yfov=yfov,
                                   clip=(data.clip_start, data.clip_end), engine=eng)


def export(context, objects, folder: str, stem: str, engine: str = "gltf", layout: str = "rgb", log=None) -> dict:
    """Write the engine export of ``objects`` (meshes and volume objects) into ``folder``.
    Every check runs before the first file is written, and the files are written into a stage
    inside ``folder`` and moved in only when all are complete (a failed export leaves ``folder``
    as it was). Returns ``{"files": [...], "engine": ...}``; ``ValueError`` for what cannot be exported."""
    transfer = products.get("sh_transfer")

    eng = engines.get(engine)
    meshes = [o for o in objects if products.is_baked(o, "sh_transfer")]
    vols = [o for o in objects if products.is_baked(o, "volume_sh")]
    texels = [o for o in objects if products.is_baked(o, "sh_transfer_texel")]
    if not (meshes or vols or texels):
        raise ValueError("none of the objects has a PRT bake to export")
    info, kinds = {}, {"sh_transfer"}
    depsgraph = context.evaluated_depsgraph_get()
    for obj in meshes:
        data = transfer.exporter.arrays(obj, depsgraph)
        engines.check_vertex_capacity(engine, data["order"], layout)
        ld = None
        if products.is_baked(obj, "ldprt"):
            m = products.get("ldprt").writer.read(obj)["zh"]
            ld = {"order": int(m.shape[2]), "lobes": int(m.shape[1])}
            kinds.add("ldprt")
        info[obj.name] = {"order": data["order"], "positions": data["positions"], "transfer": data["transfer"],
                          "ldprt": ld}
    light = _lighting(context.scene)
    os.makedirs(folder, exist_ok=True)
    names = []
    with fileio.staged_dir(folder) as stage:
        if meshes:
            sections = [p.exporter for p in products.PRODUCTS.values() if p.exporter.section_of == "sh_transfer"]
            side = transfer.exporter.export(context, meshes, os.path.join(stage, stem + ".json"), npz=True, gltf=True,
                                            gltf_format="GLB", log=log, sections=sections)
            glb = side["paths"]["gltf"]
            with open(glb, "rb") as fh:
                raw = fh.read()
            out = gltf_prt.rewrite(raw, eng, info, layout=layout, lighting=engines.convert_sh(light[:64], eng),
                                   products=kinds, camera=_camera(context.scene, eng))
            with fileio.atomic_write(glb, "wb") as fh:
                fh.write(out)
            side["engine"] = {**eng.describe(), "gltf_extension": gltf_prt.EXTENSION, "layout": layout,
                              "note": "the .glb holds the transfer in this engine's frame and basis; the .npz "
                                      "files keep the project's own layout (Blender object frame, CS phase)"}
            side.pop("paths", None)
            with fileio.atomic_write(os.path.join(stage, stem + ".json"), "w", encoding="utf-8") as fh:
                json.dump(side, fh, indent=1)
            names += [os.path.basename(glb), stem + ".json"]
        for obj in vols:
            names += _export_volume(obj, stage, eng, light, products.get("volume_sh").exporter)
        if texels:
            products.get("sh_transfer_texel").exporter.export(context, texels, os.path.join(stage, stem), log=log,
                                                              engine=None if engine == "blender" else engine)
            names.append(stem + ".texels.json")
    files = [os.path.join(folder, n) for n in names]
    if log is not None:
        log.info(f"Exported for {engine}: " + ", ".join(names))
    return {"files": files, "engine": engine}


def _export_volume(obj, folder, eng, light, exporter) -> list[str]:
    data = exporter.arrays(obj)
    meta, side = data["meta"], data["sidecar"]
    vmeta = {**side.get("bake", {}), "product": "volume_sh", "bounds": meta["bounds"],
             "resolution": meta["resolution"], "order": meta["order"], "order_in": meta["order_in"],
             "convention": side.get("convention") or sh.convention()}
    vol = volume_ops.Volume(vmeta, data["matrix"], data["validity"], data["valid"], data["offset"])
    name = safe_name(obj.name)
    path = os.path.join(folder, f"{name}.volume.npz")
    with fileio.atomic_path(path) as tmp:
        vol.save(tmp)
    out = [os.path.basename(path)]
    if eng.name in engine_files.SUFFIX:
        pts = volume.Grid.from_bounds(meta["bounds"], meta["resolution"]).points().reshape(-1, 3)
        doc = engine_files.volume_document(eng.name, obj.name, pts, meta["resolution"], vol.matrices(),
                                           vol.valid, light)
        jpath = os.path.join(folder, name + engine_files.SUFFIX[eng.name])
        engine_files.write(jpath, doc)
        out.append(os.path.basename(jpath))
    return out
