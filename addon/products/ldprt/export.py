"""LDPRT's part of ``prt.export_bake``: a section of the transfer's export
(:func:`addon.export.export_products` hands :data:`EXPORTER` to it; it calls :func:`add_to_export`).

For every exported object with an LDPRT fit of its own:

- ``<stem>.<object>.ldprt.npz``, a ``core.cli ldprt`` file of one mesh (``meshes``, ``metadata``,
  ``NAME/<key>``: :func:`addon.export.bake_file`): ``axes_ts (V,K,3) float32`` (tangent space, as stored),
  ``axes (V,K,3) float32`` (object space of the exported, evaluated mesh: the tangent-space axes
  decoded with its frames), ``zh (V,K,n,3) float32``, ``error (V,) float32``, ``tangents (V,4)
  float32`` (the vertex frames' T and bitangent sign), ``normals (V,3)``, ``order``, ``lobes``;
- the sidecar's object entry gets ``"ldprt"`` (order, lobes, UV map, attribute names, npz) and
  the sidecar a top-level ``"ldprt"`` section with the formulas and the layout for engines;
- the glTF is written with ``export_tangents=True``: engines rebuild the axis per vertex as
  ``normalize(x·T + y·B + z·N)``, ``B = TANGENT.w · cross(NORMAL, TANGENT.xyz)`` (glTF's own
  bitangent rule), from the VEC4 attributes ``_PRT_LDPRT_{K}_{J}``; tangent-space components do
  not change with glTF's Y-up conversion.
"""
from __future__ import annotations

import os

import numpy as np

from ....core import fileio, ldprt_attrs, sh, tangents
from ....core import ldprt as core_ldprt
from ...export import Exporter, bake_file
from ...storage.writer import stores_baked
from . import fit as ldprt
from . import writer as ldprt_writer

KIND = "ldprt"


def _writer():
    return ldprt_writer.WRITER


def object_arrays(obj, depsgraph, writer=None) -> dict:
    """The stored lobes of ``obj`` plus their object-space axes in the evaluated mesh's frames."""
    writer = writer or _writer()
    data = writer.read(obj)
    meta = writer.metadata(obj) or {}
    frames = ldprt.evaluated_frames(obj, depsgraph, meta.get("uv_map") or "")
    if len(frames) != len(data["zh"]):
        raise ValueError(f"{obj.name!r}: the evaluated mesh has {len(frames)} vertices, the LDPRT fit "
                         f"{len(data['zh'])} (re-fit it)")
    axes = tangents.decode(data["axes_ts"], frames).astype(np.float32)
    tan = np.concatenate([frames.tangent, frames.sign[:, None]], axis=1).astype(np.float32)
    zh = data["zh"]
    err = data["error"] if data["error"] is not None else np.zeros(len(zh), np.float32)
    return {"axes_ts": data["axes_ts"], "axes": axes, "zh": zh, "error": err, "tangents": tan,
            "normals": frames.normal.astype(np.float32), "order": int(zh.shape[2]),
            "lobes": int(zh.shape[1]), "meta": meta}


def section() -> dict:
    """The sidecar's top-level ``ldprt`` block: how engines read the attributes."""
    return {
        "formula": core_ldprt.FORMULA,
        "sign_rule": core_ldprt.SIGN_RULE,
        "shading": "exit_radiance[v, c] = sum_k sum_l zh[v, k, l, c] * T_l,c(axis[v, k]), "
                   "T_l,c(s) = sqrt(4 pi/(2l+1)) * sum_m light[l*l+l+m, c] * Y_lm(s)",
        "tangent_space": "axis = normalize(x * T + y * B + z * N), B = sign * cross(N, T): Blender's Normal "
                         "Map node (MikkTSpace tangents of the object's 'uv_map'); glTF: NORMAL, TANGENT "
                         "(xyz, w = sign), exported with export_tangents",
        "packing": {
            "attributes": f"POINT FLOAT_COLOR {ldprt_attrs.PATTERN}: xyz = RGB coefficient of lobe k, band j "
                          "(0 for j >= order), w = component j of lobe k's tangent-space axis (j < 3, else 0); "
                          "max(order, 3) attributes per lobe",
            "gltf": "VEC4 FLOAT vertex attributes _PRT_LDPRT_{K}_{J} (same layout; names upper-cased)",
            "npz": "a core.cli ldprt file of one mesh: meshes [NAME], metadata (JSON, product 'ldprt'), "
                   "NAME/axes (V,K,3) object space of the exported mesh; NAME/zh (V,K,n,3) [vertex, lobe, band, "
                   "channel]; NAME/error (V,); NAME/axes_ts (V,K,3) tangent space; NAME/tangents (V,4); "
                   "NAME/normals (V,3) (core.cli relight reads it as it is)",
        },
    }


def add_to_export(context, objects, entries, stem: str, npz: bool, log=None) -> dict | None:
    """Write the LDPRT npz files and extend the sidecar ``entries`` (in ``objects`` order).
    Returns the top-level section, or None when no object has LDPRT."""
    depsgraph = context.evaluated_depsgraph_get()
    any_ldprt = False
    for obj, entry in zip(objects, entries):
        if not stores_baked(_writer(), obj):
            continue
        data = object_arrays(obj, depsgraph)
        order, lobes = data["order"], data["lobes"]
        block = {
            "order": order, "lobes": lobes, "uv_map": data["meta"].get("uv_map"),
            "attributes": ldprt_attrs.names(order, lobes),
            "gltf_attributes": [n.upper() for n in ldprt_attrs.names(order, lobes)],
            "error_attribute": {"blender": ldprt_attrs.ERROR_ATTR, "gltf": ldprt_attrs.ERROR_ATTR.upper(),
                                "meaning": "POINT FLOAT / SCALAR FLOAT: relative L2 fit error per vertex"},
            "error_summary": data["meta"].get("error_summary"),
            "stale": _writer().stale_reason(obj) or "",
            "fit": {k: v for k, v in data["meta"].items() if k not in ("packing",)},
        }
        if npz:
            base = entry.get("npz")
            base = base[: -len(".npz")] if base else f"{os.path.basename(stem)}.{obj.name}"
            path = os.path.join(os.path.dirname(stem), base + ".ldprt.npz")
            meta = {**block["fit"], "product": KIND, "order": order, "lobes": lobes, "frame": "object",
                    "convention": sh.convention()}
            arrays = bake_file(obj.name, meta, {k: data[k] for k in ("axes", "zh", "error", "axes_ts", "tangents",
                                                                     "normals")})
            with fileio.atomic_path(path) as tmp:
                np.savez_compressed(tmp, **arrays)
            block["npz"] = os.path.basename(path)
        entry["ldprt"] = block
        any_ldprt = True
    if not any_ldprt:
        return None
    if log is not None:
        log.info("Exported LDPRT lobes of " + ", ".join(e["name"] for e in entries if "ldprt" in e))
    return section()


# LDPRT lobes travel inside the transfer export (a sidecar section and glTF tangents).
EXPORTER = Exporter(KIND, object_arrays, section_of="sh_transfer", add_section=add_to_export, gltf_tangents=True)
