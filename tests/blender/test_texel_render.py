"""EEVEE render of a texel bake vs Cycles: a 4-vertex ground plane under Suzanne.

A 4-vertex plane cannot hold a shadow per vertex; its texel bake (``prt.bake_texels``, 64²
texels) can. The plane and Suzanne (Lambert, albedo 0.8) are lit by a smooth world that is
band-limited to order 3 (``preview_scenes.smooth_function``), so the PRT preview is exact up to
Monte-Carlo noise. The EEVEE render of the preview (emission, the texel images read through the
UV map and dotted with the object-frame lighting) is compared pixel by pixel with a Cycles
render (direct light only) of the same scene from an orthographic camera above; Suzanne is
hidden from the camera in both renders (``visible_camera = False``) but still casts its shadow
in Cycles, so every pixel shows the plane.
"""
import importlib
import math

import bpy
import numpy as np

import cycles_reference as C
import preview_scenes as P
import scenes as S

RES = 64
SIZE = 4.0
CAMERA = 2.8      # inside the plane also when it is turned by 0.5 rad about Z


def _scene(clean_scene, rotation_z=0.0):
    scene = clean_scene
    bpy.ops.mesh.primitive_plane_add(size=SIZE, rotation=(0.0, 0.0, rotation_z))
    plane = bpy.context.object
    plane.name = "Ground"
    bpy.ops.mesh.primitive_monkey_add(size=1.4, location=(0.3, -0.2, 0.9), rotation=(math.radians(-30), 0, 0.4))
    suz = bpy.context.object
    suz.name = "Suzanne"
    mat = C.diffuse_material(0.8)
    for obj in (plane, suz):
        obj.data.materials.append(mat)
    suz.data.shade_smooth()
    P.world_with_image(scene, P.smooth_image(w=256, h=128))
    P.ortho_camera(scene, scale=CAMERA)
    return scene, plane, suz


def test_texel_preview_matches_cycles(addon, clean_scene, tmp_path):
    scene, plane, suz = _scene(clean_scene, rotation_z=0.5)
    S.select(plane)
    S.settings(scene, order=3, samples=1024, mode="SHADOWED")
    assert plane.data.vertices.__len__() == 4
    assert bpy.ops.prt.bake_texels(resolution=RES, margin=4) == {"FINISHED"}
    assert bpy.ops.prt.setup_preview() == {"FINISHED"}
    assert plane.prt_preview.product == "sh_transfer_texel" and plane.prt_preview.method == "NODES"
    suz.visible_camera = False
    preview = importlib.import_module(addon.__name__ + ".addon.preview.objects")
    P.setup_render(scene, preview.eevee_engine_id(), RES)
    eevee = P.render_still(scene, tmp_path / "eevee.exr")
    # Cycles: the same scene with the plane's original material, direct light only
    preview.remove(plane)
    P.setup_render(scene, "CYCLES", RES, samples=512)
    scene.cycles.max_bounces = scene.cycles.diffuse_bounces = 0
    cyc = P.render_still(scene, tmp_path / "cycles.exr")
    assert eevee[..., 3].min() > 0.99 and cyc[..., 3].min() > 0.99, "the plane must fill the frame"
    a, b = eevee[..., :3].astype(np.float64), cyc[..., :3].astype(np.float64)
    rel = np.abs(a - b) / np.maximum(b, 1e-3)
    bias = a.mean() / b.mean() - 1.0
    # the shadow is there in both: the darkest pixels are well below the open ground
    lum_a, lum_b = a.mean(axis=2), b.mean(axis=2)
    dark_a = np.percentile(lum_a, 2) / np.percentile(lum_a, 90)
    dark_b = np.percentile(lum_b, 2) / np.percentile(lum_b, 90)
    print(f"\ntexel preview vs Cycles ({RES}² px, {RES}² texels): median {100 * np.median(rel):.2f} %, "
          f"p95 {100 * np.percentile(rel, 95):.2f} %, max {100 * rel.max():.2f} %, bias {100 * bias:+.2f} %; "
          f"shadow depth (p2 / p90 luminance) EEVEE {dark_a:.3f}, Cycles {dark_b:.3f}")
    assert dark_b < 0.8 and dark_a < 0.8, "Suzanne's shadow must show on the plane"
    # Measured (1024 rays per texel, Cycles 512 spp): median 0.72 %, p95 2.5 %, max 6.8 %, bias
    # -0.14 %, shadow depth 0.681 vs 0.680. Tolerances: about twice the measured noise.
    assert abs(dark_a - dark_b) < 0.03
    assert np.median(rel) < 0.015
    assert np.percentile(rel, 95) < 0.05
    assert abs(bias) < 0.01
