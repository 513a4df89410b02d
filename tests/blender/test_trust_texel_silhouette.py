"""Issue 16 item 9: the texel preview of a sphere seen from above has no dark speckles along
its silhouette. The sphere (an ico sphere after Smart UV Project: many charts with empty texels
between them, 1024² texels, margin 8) is baked unshadowed under a uniform world, so its exit radiance is the same everywhere (albedo 0.8 × the world colour): every pixel
of the sphere in an EEVEE render of the texel preview must show it, up to the
band-limited-transfer error, as the per-vertex preview does. Before the fix the preview read
the images with Linear filtering, which Blender mipmaps: where the sphere is seen edge-on the
footprint's mip level averaged empty texels beyond the margins (7 pixels at 60 %)."""
import importlib

import bpy
import numpy as np

import preview_scenes as P
import scenes as S

RES = 128


def _render(addon, scene, tmp_path, name):
    img = P.render_still(scene, tmp_path / f"{name}.exr")
    return img[..., :3].astype(np.float64), img[..., 3]


def test_texel_preview_has_no_silhouette_speckles(addon, clean_scene, tmp_path):
    scene = clean_scene
    bpy.ops.mesh.primitive_ico_sphere_add(subdivisions=3, radius=1.0)
    sphere = bpy.context.object
    bpy.ops.object.shade_smooth()
    bpy.ops.object.mode_set(mode="EDIT")
    bpy.ops.mesh.select_all(action="SELECT")
    bpy.ops.uv.smart_project(island_margin=0.02)      # many charts, empty texels between them
    bpy.ops.object.mode_set(mode="OBJECT")
    P.color_world(scene, (1.0, 1.0, 1.0))
    P.ortho_camera(scene, scale=2.2)
    S.settings(scene, order=3, samples=8, mode="UNSHADOWED")
    S.select(sphere)
    preview = importlib.import_module(addon.__name__ + ".addon.preview.objects")
    P.setup_render(scene, preview.eevee_engine_id(), RES)
    scene.prt_preview.keep_original = False
    assert bpy.ops.prt.bake_transfer() == {"FINISHED"}
    assert bpy.ops.prt.setup_preview(scope="ALL") == {"FINISHED"}
    vert, alpha = _render(addon, scene, tmp_path, "vertex")
    assert bpy.ops.prt.bake_texels(resolution=1024, margin=8) == {"FINISHED"}
    assert bpy.ops.prt.setup_preview(scope="ALL") == {"FINISHED"}
    assert sphere.prt_preview.product == "sh_transfer_texel"
    tex, alpha_t = _render(addon, scene, tmp_path, "texel")
    inside = (alpha > 0.999) & (alpha_t > 0.999)
    lum_v, lum_t = vert.mean(axis=2)[inside], tex.mean(axis=2)[inside]
    ref = float(np.median(lum_v))
    dark_v = int((lum_v < 0.8 * ref).sum())
    dark_t = int((lum_t < 0.8 * ref).sum())
    print(f"\npixels darker than 80 % of the median: vertex preview {dark_v}, texel preview {dark_t} "
          f"of {int(inside.sum())}; texel min {lum_t.min() / ref:.3f}")
    assert dark_v == 0
    assert dark_t == 0, f"{dark_t} dark speckles in the texel preview"
