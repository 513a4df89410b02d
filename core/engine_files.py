"""Per-engine probe-volume files (bpy-free): what ``--export DIR --engine E`` writes next to
``DIR/<volume>.volume.npz`` (the project's own layout, Blender frame, read by ``core.cli probe``).

Every file holds, per probe (grid order: ``p = (i·ny + j)·nz + k`` over Blender's x, y, z
axes, the order of ``core.volume.Grid.points``), its position in the engine's frame and units,
its SH under the scene's world lighting at export in the layout the engine consumes, and the
transfer matrices converted to the engine's frame and basis so a runtime can relight it:
``R[a, c] = Σ_b M[p, a, b, c] · L_engine[b, c]`` (radiance SH, engine basis).

- three.js ``<volume>.three.json``: ``"sh"`` = ``SphericalHarmonics3.toArray()`` (27 floats).
- Unity ``<volume>.unity.json``: ``"bakedProbes"`` = ``SphericalHarmonicsL2`` values ``[rgb][9]``
  (``LightProbes.bakedProbes``), positions as UnityGLTF places the glTF.
- Godot ``<volume>.godot.json``: ``"point_sh"`` = 9 colours per point (LightmapGI capture data,
  radiance / π) and ``"tetrahedra"`` (6 per grid cell) for
  ``RenderingServer.lightmap_set_probe_capture_data``.
- Unreal ``<volume>.unreal.json``: radiance SH in Unreal's frame, positions in cm.
"""
from __future__ import annotations

import json

import numpy as np

from . import engines, sh

FORMAT = "prt-baker-engine-volume"
FORMAT_VERSION = 1
SUFFIX = {"threejs": ".three.json", "unity": ".unity.json", "godot": ".godot.json", "unreal": ".unreal.json"}


def _r(a, digits=7):
    return np.round(np.asarray(a, dtype=np.float64), digits).tolist()


def grid_tetrahedra(resolution) -> np.ndarray:
    """``(T, 4) int`` tetrahedra of a probe grid: each cell cut into 6 around its main diagonal
    (consistent across neighbouring cells, so the faces match)."""
    nx, ny, nz = (int(r) for r in resolution)
    idx = np.arange(nx * ny * nz).reshape(nx, ny, nz)
    c = [idx[:-1, :-1, :-1], idx[1:, :-1, :-1], idx[:-1, 1:, :-1], idx[1:, 1:, :-1],
         idx[:-1, :-1, 1:], idx[1:, :-1, 1:], idx[:-1, 1:, 1:], idx[1:, 1:, 1:]]
    c = [a.reshape(-1) for a in c]
    paths = [(1, 3), (1, 5), (2, 3), (2, 6), (4, 5), (4, 6)]  # corner 0 → a → b → corner 7
    tets = [np.stack([c[0], c[a], c[b], c[7]], 1) for a, b in paths]
    return np.concatenate(tets).astype(np.int64) if tets[0].size else np.zeros((0, 4), np.int64)


def volume_document(engine: str, name: str, points, resolution, matrix, valid, light=None) -> dict:
    """The JSON document of one volume for ``engine`` (see the module doc).

    points (P, 3) Blender world metres (grid order); matrix (P, no², ni², 3) ours; valid (P,);
    light (n², 3) our world radiance SH or None (no ``sh`` arrays then).
    """
    eng = engines.get(engine)
    P = len(points)
    M = np.asarray(matrix).reshape(P, *np.asarray(matrix).shape[-3:])
    no, ni = M.shape[1], M.shape[2]
    doc = {"format": FORMAT, "format_version": FORMAT_VERSION, "engine": eng.describe(), "name": name,
           "resolution": [int(r) for r in resolution], "order": sh.order_from_num_coeffs(no),
           "order_in": sh.order_from_num_coeffs(ni),
           "index": "p = (i*ny + j)*nz + k over the Blender grid axes x, y, z (resolution = nx, ny, nz)",
           "positions": _r(engines.convert_positions(points, eng), 6),
           "valid": [bool(v) for v in np.asarray(valid).reshape(-1)],
           "relight": "R[a, c] = sum_b matrices[p][a][b][c] * light[b][c]; light = radiance SH of the world in "
                      "this engine's frame and basis (n_in^2 x rgb); R = the probe's radiance SH (n_out^2 x rgb)",
           "matrices": _r(engines.convert_volume_matrix(M, eng)),
           "to_blender": np.linalg.inv(eng.frame).tolist(), "unit_scale": eng.unit_scale}
    if light is not None:
        L = np.asarray(light, dtype=np.float64)
        Lp = np.zeros((ni, 3))
        k = min(ni, len(L))
        Lp[:k] = L[:k]
        R = np.einsum("pabc,bc->pac", M.astype(np.float64), Lp)       # ours, world frame
        doc["light"] = _r(engines.convert_sh(Lp, eng))
        if engine == "threejs":
            doc["sh"] = [_r(engines.threejs_sh3(r)) for r in R]
            doc["sh_layout"] = "SphericalHarmonics3.toArray(): c0.r, c0.g, c0.b, c1.r, ... (radiance, three.js frame)"
        elif engine == "unity":
            doc["bakedProbes"] = [_r(engines.unity_sh_l2(r)) for r in R]
            doc["sh_layout"] = ("SphericalHarmonicsL2 sh[rgb, i] (premultiplied: cosine/pi and CS-signed basis "
                                "constants; LightProbes.bakedProbes)")
        elif engine == "godot":
            doc["point_sh"] = [_r(engines.godot_capture_sh(r)) for r in R]
            doc["sh_layout"] = "9 colours per point (LightmapGI capture data: radiance / pi, no CS sign)"
        else:
            doc["sh"] = [_r(engines.convert_sh(r, eng)) for r in R]
            doc["sh_layout"] = "radiance SH [n_out^2][rgb] in the engine's frame and basis"
    if engine == "godot":
        doc["tetrahedra"] = grid_tetrahedra(resolution).tolist()
    return doc


def write(path, doc: dict) -> None:
    from . import fileio

    with fileio.atomic_write(path, "w", encoding="utf-8") as fh:
        json.dump(doc, fh, separators=(",", ":"))
