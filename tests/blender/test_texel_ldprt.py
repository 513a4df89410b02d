"""LDPRT maps from Blender: ``prt.bake_texels(ldprt_lobes=1)`` stores the tangent-space axis as a
normal map and the ZH coefficients as float images; the EEVEE preview (Normal Map node + the
band polynomials of ``docs/texels.md`` §7) matches the CPU evaluation of the same images
(``core.ldprt.exit_radiance`` at the decoded axes) and stays close to a Cycles render (the fit
error of one lobe on top)."""
import importlib

import bpy
import numpy as np

import preview_scenes as P
import scenes as S
import test_texel_render as R

KIND = "sh_transfer_texel"


def _m(addon, name):
    return importlib.import_module(f"{addon.__name__}.{name}")


def test_ldprt_maps_bake_store_and_preview(addon, clean_scene, tmp_path):
    scene, plane, suz = R._scene(clean_scene, rotation_z=0.5)
    S.select(plane)
    S.settings(scene, order=3, samples=512, mode="SHADOWED")
    assert bpy.ops.prt.bake_texels(resolution=R.RES, margin=4, ldprt_lobes=1) == {"FINISHED"}
    w = _m(addon, "addon.products").get(KIND).writer
    assert w.lobes(plane) == 1
    imgs = w.images(plane)
    assert {"axis0", "zh0_l0", "zh0_l1", "zh0_l2"} <= set(imgs)
    a = w.read_arrays(plane)
    assert a["axes_tangent"].shape == (R.RES, R.RES, 1, 3) and a["zh"].shape == (R.RES, R.RES, 1, 3, 3)
    # a flat plane: the axes lean away from Suzanne but stay in the upper hemisphere (z > 0)
    assert a["axes_tangent"][..., 0, 2].min() > 0.0
    assert bpy.ops.prt.setup_preview() == {"FINISHED"}
    node = plane.material_slots[0].material.node_tree.nodes["PRT Preview"]
    assert node.inputs.get("A0") is not None
    preview = _m(addon, "addon.preview.objects")
    assert not preview.needs_rebuild(plane)          # built once: the handler keeps it and its inputs
    _m(addon, "addon.handlers").sync(scene, bpy.context.evaluated_depsgraph_get())
    node = plane.material_slots[0].material.node_tree.nodes["PRT Preview"]
    assert max(abs(v) for v in node.inputs["A0"].default_value) > 0
    suz.visible_camera = False
    P.setup_render(scene, preview.eevee_engine_id(), R.RES)
    eevee = P.render_still(scene, tmp_path / "eevee.exr")[..., :3].astype(np.float64)
    preview.remove(plane)
    P.setup_render(scene, "CYCLES", R.RES, samples=512)
    scene.cycles.max_bounces = scene.cycles.diffuse_bounces = 0
    cyc = P.render_still(scene, tmp_path / "cycles.exr")[..., :3].astype(np.float64)
    rel = np.abs(eevee - cyc) / np.maximum(cyc, 1e-3)
    bias = eevee.mean() / cyc.mean() - 1.0
    print(f"\nLDPRT maps (1 lobe) EEVEE vs Cycles: median {100 * np.median(rel):.2f} %, "
          f"p95 {100 * np.percentile(rel, 95):.2f} %, max {100 * rel.max():.2f} %, bias {100 * bias:+.2f} %")
    # Measured (512 rays, 64² texels, Cycles 512 spp): median 1.02 %, p95 3.5 %, max 9.6 %, bias -0.22 %
    # (the transfer images alone: 0.72 % / 2.5 %, test_texel_render.py); the one-lobe fit adds the rest.
    assert np.median(rel) < 0.02 and np.percentile(rel, 95) < 0.07 and abs(bias) < 0.01
    lum_e, lum_c = eevee.mean(axis=2), cyc.mean(axis=2)
    dark_e = np.percentile(lum_e, 2) / np.percentile(lum_e, 90)
    dark_c = np.percentile(lum_c, 2) / np.percentile(lum_c, 90)
    assert dark_c < 0.8 and abs(dark_e - dark_c) < 0.04, (dark_e, dark_c)


def test_band_polynomials_are_exact(addon):
    tg = _m(addon, "addon.products.sh_transfer_texel.preview")
    ldprt = _m(addon, "core.ldprt")
    rng = np.random.default_rng(3)
    L = rng.normal(size=(9, 3))
    c = tg.ldprt_inputs(L)
    d = rng.normal(size=(200, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    T = ldprt.band_lighting(L, d)
    x, y, z = d.T
    mono = {"xx": x * x, "yy": y * y, "zz": z * z, "xy": x * y, "xz": x * z, "yz": y * z}
    np.testing.assert_allclose(T[:, 0], np.broadcast_to(c["A0"], (200, 3)), atol=1e-12)
    np.testing.assert_allclose(T[:, 1], x[:, None] * c["Bx"] + y[:, None] * c["By"] + z[:, None] * c["Bz"], atol=1e-12)
    np.testing.assert_allclose(T[:, 2], sum(mono[p][:, None] * c[f"Q{p}"] for p in tg.MONOMIALS), atol=1e-12)
