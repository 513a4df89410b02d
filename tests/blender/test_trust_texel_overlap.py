"""Issue 16 item 6: the texel bake's overlapping-UV policy ('first': keep the lowest face index
per overlapped texel) is offered where the error sends the user: the operator's ``overlap``
option (and the menu beside the panel's button), and ``prt-bake --overlap first``. Before, the
error said "allow overlap='first'" and nothing in Blender or prt-bake could."""
import importlib

import bpy
import pytest

import scenes as S


def _mirrored_plane():
    """A 2-face plane whose two triangles share one UV triangle: every texel is overlapped."""
    bpy.ops.mesh.primitive_plane_add(size=2)
    plane = bpy.context.object
    uv = plane.data.uv_layers.active.uv
    for i, co in enumerate([(0.1, 0.1), (0.9, 0.1), (0.9, 0.9), (0.1, 0.9)]):
        uv[i].vector = co
    # fold the second half onto the first: both triangles of the quad map onto (0,0)-(1,1)-ish
    uv[2].vector = (0.1, 0.9)
    uv[3].vector = (0.9, 0.1)
    S.select(plane)
    return plane


def test_operator_offers_overlap_first(addon, clean_scene):
    clean_scene.prt.samples = 4
    plane = _mirrored_plane()
    with pytest.raises(RuntimeError, match="overlapping UVs") as err:
        bpy.ops.prt.bake_texels(resolution=16, margin=0)
    assert "--overlap first" in str(err.value) and "First Face" in str(err.value)
    assert bpy.ops.prt.bake_texels(resolution=16, margin=0, overlap="FIRST") == {"FINISHED"}
    w = importlib.import_module(addon.__name__ + ".addon.products").get("sh_transfer_texel").writer
    assert w.is_baked(plane) and w.metadata(plane)["texel"]["overlap"] == "first"


def test_cli_offers_overlap_first(addon, clean_scene, tmp_path):
    cli = importlib.import_module(addon.__name__ + ".addon.cli")
    clean_scene.prt.samples = 4
    _mirrored_plane()
    bpy.context.object.name = "Folded"
    path = tmp_path / "scene.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    base = [str(path), "--objects", "Folded", "--target", "image", "--resolution", "16", "--margin", "0",
            "--samples", "4"]
    assert cli.cli_bake(base + ["--output", str(tmp_path / "a.blend")]) != 0
    assert cli.cli_bake(base + ["--overlap", "first", "--output", str(tmp_path / "b.blend")]) == 0
    assert cli.cli_bake([str(path), "--objects", "Folded", "--overlap", "first",
                         "--output", str(tmp_path / "c.blend")]) == 2      # needs --target image
