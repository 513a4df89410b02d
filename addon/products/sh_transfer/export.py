"""The ``sh_transfer`` export: per-object ``.npz`` + a JSON sidecar ``<stem>.json`` and the glTF
(files and options: :mod:`addon.export`, ``docs/blender.md`` "Export"). Products carried as a
section of this sidecar (LDPRT) come in as ``sections`` (:func:`addon.export.export_products`)."""
from __future__ import annotations

import json
import os

import bpy
import numpy as np

from ....core import fileio, sh
from ...export import (DOCUMENTATION, FORMAT_NAME, FORMAT_VERSION, FRAME_NOTE, GLTF_FRAME_NOTE, GLTF_OPTIONS,
                       Exporter, _stem, export_gltf, lighting_section, safe_name)
from ...storage.writer import stores_baked
from . import writer as transfer_writer


def object_arrays(obj, depsgraph, writer=None) -> dict:
    """Evaluated geometry + the product's array of a baked object (object space)."""
    if writer is None:
        writer = transfer_writer.WRITER
    meta = writer.metadata(obj) or {}
    order = meta.get("order") or obj.get(writer.order_key)
    ev = obj.evaluated_get(depsgraph)
    mesh = ev.to_mesh()
    try:
        try:
            transfer = writer.read_mesh(mesh, int(order) if order else None)
            src = mesh
        except ValueError:
            src, transfer = None, None
        if transfer is None:                          # modifiers dropped them: use the storage mesh
            src = writer.storage_mesh(obj)
            if src is None:
                raise ValueError(f"object {obj.name!r} has no PRT bake")
            transfer = writer.read(obj)
        v = len(src.vertices)
        pos = np.empty(v * 3, dtype=np.float32)
        src.attributes["position"].data.foreach_get("vector", pos)
        nrm = np.empty(v * 3, dtype=np.float32)
        src.vertex_normals.foreach_get("vector", nrm)
        tris = np.empty(len(src.loop_triangles) * 3, dtype=np.int32)
        src.loop_triangles.foreach_get("vertices", tris)
    finally:
        ev.to_mesh_clear()
    return {
        "positions": pos.reshape(v, 3),
        "normals": nrm.reshape(v, 3),
        "faces": tris.reshape(-1, 3),
        "transfer": np.ascontiguousarray(transfer, dtype=np.float32),
        "order": int(sh.order_from_num_coeffs(transfer.shape[1])),
        "matrix_world": np.array(obj.matrix_world, dtype=np.float64),
        "meta": meta,
    }


def gltf_attribute_names(order: int, writer=None) -> list[str]:
    return [n.upper() for n in (writer or transfer_writer.WRITER).names(order)]


def export(context, objects, filepath: str, *, npz: bool = True, gltf: bool = True,
           gltf_format: str = "GLTF_SEPARATE", include_lighting: bool = True, log=None,
           vertex_colors: bool = True, sections=(), **_ignored) -> dict:
    """Write the transfer export for ``objects`` (baked meshes; ``sections``: the exporters of
    products carried inside it, e.g. their LDPRT lobes). Returns the sidecar dict (with paths).
    Options of other products' exports are ignored."""
    writer = transfer_writer.WRITER
    objects = [o for o in objects if stores_baked(writer, o)]
    if not objects:
        raise ValueError("none of the objects has a PRT bake")
    stem = _stem(bpy.path.abspath(filepath))
    os.makedirs(os.path.dirname(stem) or ".", exist_ok=True)
    depsgraph = context.evaluated_depsgraph_get()
    entries, orders, used = [], set(), set()
    for obj in objects:
        data = object_arrays(obj, depsgraph, writer)
        orders.add(data["order"])
        entry = {
            "name": obj.name,
            "order": data["order"],
            "vertex_count": int(data["positions"].shape[0]),
            "triangle_count": int(data["faces"].shape[0]),
            "matrix_world": data["matrix_world"].tolist(),
            "attributes": writer.names(data["order"]),
            "gltf_attributes": gltf_attribute_names(data["order"], writer),
            "bake": data["meta"],
        }
        if npz:
            base = safe_name(obj.name)
            name, i = base, 1
            while name in used:
                i += 1
                name = f"{base}_{i}"
            used.add(name)
            path = f"{stem}.{name}.npz"
            with fileio.atomic_path(path) as tmp:
                np.savez_compressed(tmp, positions=data["positions"], normals=data["normals"],
                                    faces=data["faces"], transfer=data["transfer"],
                                    order=np.int32(data["order"]), matrix_world=data["matrix_world"])
            entry["npz"] = os.path.basename(path)
        entries.append(entry)
    sidecar = {
        "format": FORMAT_NAME,
        "format_version": FORMAT_VERSION,
        "generator": f"PRT Baker (Blender {bpy.app.version_string})",
        "documentation": DOCUMENTATION,
        "convention": sh.convention(),
        "order": orders.pop() if len(orders) == 1 else sorted(orders),
        "frame": "object",
        "frame_note": FRAME_NOTE,
        "shading": "exit_radiance[v, c] = sum_i light[i, c] * transfer[v, i, c] (albedo/pi folded in)",
        "packing": {
            "npz": "transfer (V, n^2, 3) float32: [vertex, coefficient l*l+l+m, channel rgb]",
            "attributes": "POINT FLOAT_COLOR _prt_t{c}_{k}: coefficients 4k..4k+3 of channel c "
                          "(x,y,z,w = r,g,b,a), zero padded",
            "gltf": "VEC4 FLOAT vertex attributes _PRT_T{C}_{K} (same layout; names upper-cased)",
        },
        "objects": entries,
    }
    tangents = False
    for extra in sections:
        section = extra.add_section(context, objects, entries, stem, npz, log)
        if section is not None:
            sidecar[extra.kind] = section
            tangents = tangents or extra.gltf_tangents
    section = lighting_section(context.scene) if include_lighting else None
    if section is not None:
        sidecar["lighting"] = section
    if gltf:
        ext = ".glb" if gltf_format == "GLB" else ".gltf"
        path = export_gltf(context, objects, stem + ext, gltf_format, tangents=tangents,
                           vertex_colors=vertex_colors)
        opts = dict(GLTF_OPTIONS, export_tangents=tangents)
        if not vertex_colors:
            opts.update(export_vertex_color="NONE", export_active_vertex_color_when_no_material=False)
        sidecar["gltf"] = {"file": os.path.basename(path), "format": gltf_format,
                           "frame_note": GLTF_FRAME_NOTE,
                           "options": opts,
                           "vertex_colors": ("COLOR_0 is the mesh's own render colour attribute (when it has "
                                             "one); the _PRT_* attributes are never COLOR_n") if vertex_colors
                           else "no COLOR_n (vertex colours were not exported)",
                           "note": "_PRT_RADIANCE, when present, is the CPU preview's relit colour"}
    with fileio.atomic_write(stem + ".json", "w", encoding="utf-8") as fh:
        json.dump(sidecar, fh, indent=1)
    sidecar["paths"] = {"json": stem + ".json",
                        "npz": [os.path.join(os.path.dirname(stem), e["npz"]) for e in entries if "npz" in e],
                        "gltf": (os.path.join(os.path.dirname(stem), sidecar["gltf"]["file"])
                                 if gltf else None)}
    if log is not None:
        log.info(f"Exported {len(entries)} object(s) to {stem}.json")
    return sidecar


EXPORTER = Exporter("sh_transfer", object_arrays, export)
