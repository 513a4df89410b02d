"""File storage next to the .blend (texel images, probe atlases): a folder that cannot be
created or written is refused before the bake starts, with the path, and nothing changes."""
import importlib

import bpy
import pytest

import scenes as S
import volume_scenes as V


def _m(addon, name):
    return importlib.import_module(f"{addon.__name__}.{name}")


def _blocked(tmp_path, folder):
    """A saved .blend whose storage folder name is taken by a plain file (cannot be created)."""
    blend = tmp_path / "scene.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    (tmp_path / folder).write_text("not a folder")
    return blend


def test_texel_file_storage_checks_its_folder_up_front(addon, clean_scene, tmp_path):
    texel_runner = _m(addon, "addon.products.sh_transfer_texel.runner")
    products = _m(addon, "addon.products")
    bpy.ops.mesh.primitive_plane_add(size=4)
    plane = bpy.context.object
    S.select(plane)
    S.settings(bpy.context.scene, order=2, samples=8)
    _blocked(tmp_path, "prt_texels")
    images = len(bpy.data.images)
    with pytest.raises(ValueError, match="prt_texels"):
        texel_runner.TexelRunner(bpy.context, texel={"resolution": 8}, storage="file")
    with pytest.raises(RuntimeError, match="prt_texels"):
        bpy.ops.prt.bake_texels(resolution=8, margin=0, storage="FILE")
    assert products.baked_kinds(plane) == [] and len(bpy.data.images) == images
    (tmp_path / "prt_texels").unlink()                     # the control: a free name bakes
    assert bpy.ops.prt.bake_texels(resolution=8, margin=0, storage="FILE") == {"FINISHED"}
    assert (tmp_path / "prt_texels").is_dir()


def test_volume_file_storage_checks_its_folder_up_front(addon, clean_scene, tmp_path):
    volume_runner = _m(addon, "addon.products.volume_sh.runner")
    ground, wall, vol, spheres = V.wall_scene(addon, clean_scene)
    V.volume_settings(vol, samples=16, surface_samples=8)
    _blocked(tmp_path, "prt_volumes")
    with pytest.raises(ValueError, match="prt_volumes"):
        volume_runner.VolumeRunner(bpy.context, vol, storage="file")
    (tmp_path / "prt_volumes").unlink()
    r = volume_runner.VolumeRunner(bpy.context, vol, storage="file")
    assert r.run_blocking()
    r.finish()
    assert (tmp_path / "prt_volumes").is_dir()
