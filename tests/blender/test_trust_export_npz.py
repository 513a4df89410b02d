"""Issue 16 item 11: one npz layout per product for the exporter and the core CLI, and the
texel export keeps the LDPRT maps.

- ``prt.export_bake`` of a vertex transfer writes a ``core.cli bake`` file (``meshes``,
  ``metadata``, ``NAME/transfer`` ...): ``python -m core.cli relight`` relights it as it is and
  gives the CPU relight of the stored transfer (before: ``KeyError: 'metadata'``);
- the LDPRT npz is a ``core.cli ldprt`` file, relit from its lobes;
- a texel bake with LDPRT maps exports its ``axis``/``zh`` images (the sidecar said
  ``"lobes": 0``) and a texel npz that relight reads (texels as points).
"""
import importlib
import json
import subprocess
import sys

import bpy
import numpy as np

import ldprt_scenes as L
import preview_scenes as P
import scenes as S
import test_texel_render as R

ROOT = P.__file__.rsplit("/tests/", 1)[0]


def _relight(tmp_path, npz, env):
    out = tmp_path / (npz.stem + ".relit.npz")
    r = subprocess.run([sys.executable, "-m", "core.cli", "relight", str(npz), "--env", env, "--out", str(out)],
                       cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    return np.load(out)


def test_vertex_and_ldprt_export_npz_are_core_bake_files(addon, clean_scene, tmp_path):
    relight = P.mod(addon, "core.relight")
    ldprt = P.mod(addon, "core.ldprt")
    grid = P.add_grid("Skin", size=2.0, subdivisions=4)
    L.write_transfer(addon, grid, L.field_transfer(P.positions(grid.data)[:, :2], 3, 1))
    assert bpy.ops.prt.fit_ldprt(lobes=1, scope="ALL") == {"FINISHED"}
    path = tmp_path / "out" / "bake.json"
    assert bpy.ops.prt.export_bake(filepath=str(path), scope="ALL", write_gltf=False) == {"FINISHED"}
    side = json.loads(path.read_text())
    entry = side["objects"][0]
    env = S.studio_light("forest.exr")
    # the transfer npz: relit by the core CLI, equal to relighting the stored transfer
    t_npz = path.parent / entry["npz"]
    with np.load(t_npz) as z:
        assert list(z["meshes"]) == ["Skin"] and json.loads(str(z["metadata"]))["order"] == 3
        transfer = z["Skin/transfer"]
    np.testing.assert_array_equal(transfer, P.writer(addon).read(grid))
    got = _relight(tmp_path, t_npz, env)
    np.testing.assert_allclose(got["Skin/radiance"], relight.exit_radiance(transfer, got["light"]), rtol=1e-5, atol=1e-6)
    # the LDPRT npz: a core.cli ldprt file (product 'ldprt'), relit from the lobes
    l_npz = path.parent / entry["ldprt"]["npz"]
    with np.load(l_npz) as z:
        assert json.loads(str(z["metadata"]))["product"] == "ldprt"
        axes, zh = z["Skin/axes"], z["Skin/zh"]
    got = _relight(tmp_path, l_npz, env)
    np.testing.assert_allclose(got["Skin/radiance"], ldprt.exit_radiance(axes, zh, got["light"]), rtol=1e-4, atol=1e-5)


def test_texel_export_keeps_the_ldprt_maps_and_its_npz_relights(addon, clean_scene, tmp_path):
    texel_exr = P.mod(addon, "core.texel_exr")
    relight = P.mod(addon, "core.relight")
    scene, plane, _suz = R._scene(clean_scene, rotation_z=0.5)
    S.select(plane)
    S.settings(scene, order=3, samples=16, mode="SHADOWED")
    assert bpy.ops.prt.bake_texels(resolution=16, margin=2, ldprt_lobes=1) == {"FINISHED"}
    path = tmp_path / "out" / "bake.json"
    assert bpy.ops.prt.export_bake(filepath=str(path), scope="ALL", write_gltf=False) == {"FINISHED"}
    index = json.loads((tmp_path / "out" / "bake.texels.json").read_text())
    entry = next(e for e in index["objects"] if e["name"] == plane.name)
    assert entry["lobes"] == 1
    arrays, side = texel_exr.read_images(path.parent / entry["sidecar"])
    assert side["lobes"] == 1 and {"axes_tangent", "zh", "error"} <= set(arrays)
    w = P.mod(addon, "products").get("sh_transfer_texel").writer
    stored = w.read_arrays(plane)
    np.testing.assert_allclose(arrays["zh"], stored["zh"], atol=1e-6)
    np.testing.assert_allclose(arrays["axes_tangent"], stored["axes_tangent"], atol=2e-3)
    npz = path.parent / entry["npz"]
    got = _relight(tmp_path, npz, S.studio_light("forest.exr"))
    W, H = side["resolution"]
    t = stored["transfer"].reshape(H * W, -1, 3)
    np.testing.assert_allclose(got[f"{plane.name}/radiance"], relight.exit_radiance(t, got["light"]),
                               rtol=1e-5, atol=1e-6)
    S.select(plane)
    assert bpy.ops.prt.clear() == {"FINISHED"}
    assert not [i.name for i in bpy.data.images if "error" in i.name], "the error image goes with the bake"
