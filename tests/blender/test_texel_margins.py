"""Margins in a filtered render: a cube (six UV islands) under a uniform world shades the same
everywhere, so its EEVEE texel preview, seen small (24 px for 32² texels: bilinear and mip-mapped
lookups reach across the chart borders), must be flat with a margin and shows black seams without
one (``docs/texels.md`` §5)."""
import importlib

import bpy
import numpy as np

import preview_scenes as P
import scenes as S


def _render(scene, cube, margin, tmp_path):
    S.select(cube)
    assert bpy.ops.prt.bake_texels(resolution=32, margin=margin) == {"FINISHED"}
    assert bpy.ops.prt.setup_preview() == {"FINISHED"}
    return P.render_still(scene, tmp_path / f"margin{margin}.exr")


def test_margin_removes_black_seams(addon, clean_scene, tmp_path):
    scene = clean_scene
    bpy.ops.mesh.primitive_cube_add(size=1.0, rotation=(0.6, 0.0, 0.8))
    cube = bpy.context.object
    P.color_world(scene, (0.8, 0.8, 0.8))
    S.settings(scene, order=3, samples=64)
    P.ortho_camera(scene, scale=2.0)
    preview = importlib.import_module(addon.__name__ + ".addon.preview.objects")
    P.setup_render(scene, preview.eevee_engine_id(), 24)
    a = _render(scene, cube, 4, tmp_path)
    b = _render(scene, cube, 0, tmp_path)
    cov = (a[..., 3] > 0.99) & (b[..., 3] > 0.99)
    la, lb = a[..., :3].mean(-1)[cov], b[..., :3].mean(-1)[cov]
    print(f"\ncube seams, min / median luminance: margin 4: {la.min() / np.median(la):.3f}, "
          f"margin 0: {lb.min() / np.median(lb):.3f}")
    # Measured: margin 4 flat (min = median, 0.640); margin 0 down to 0.318 at the seams.
    assert cov.sum() > 100
    assert la.min() > 0.98 * np.median(la)
    assert lb.min() < 0.8 * np.median(lb)
