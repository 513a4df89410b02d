"""Headless texel bakes: ``prt-bake SCENE.blend --objects A --target image --uv UVMap
--resolution N --margin M --preview --output OUT.blend`` (``addon/products/sh_transfer_texel/cli.py``)."""
import importlib
import json
import pathlib
import subprocess
import sys

import bpy
import numpy as np
import pytest

import preview_scenes as P

ROOT = pathlib.Path(__file__).resolve().parents[2]
KIND = "sh_transfer_texel"


@pytest.fixture
def cli(addon):
    return importlib.import_module(addon.__name__ + ".addon.cli")


@pytest.fixture
def scene_file(clean_scene, tmp_path):
    bpy.ops.mesh.primitive_plane_add(size=4)
    bpy.context.object.name = "Ground"
    bpy.ops.mesh.primitive_monkey_add(size=1.2, location=(0.0, 0.0, 0.9))
    clean_scene.prt.samples = 16
    P.color_world(clean_scene, (0.5, 0.6, 0.7))
    path = tmp_path / "scene.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    return path


def test_cli_texel_bake_with_preview(cli, addon, scene_file, tmp_path):
    out = tmp_path / "out.blend"
    code = cli.cli_bake([str(scene_file), "--objects", "Ground", "--target", "image", "--uv", "UVMap",
                         "--resolution", "32", "--margin", "4", "--samples", "16", "--preview",
                         "--output", str(out)])
    assert code == 0
    bpy.ops.wm.open_mainfile(filepath=str(out))
    products = importlib.import_module(addon.__name__ + ".addon.products")
    ground = bpy.data.objects["Ground"]
    meta = json.loads(ground["prt_bake"])[KIND]
    assert meta["resolution"] == [32, 32] and meta["uv_map"] == "UVMap" and meta["texel"]["margin"] == 4
    assert meta["samples"] == 16 and meta["storage"] == "packed"
    assert products.is_baked(ground, KIND) and not products.is_baked(ground, "sh_transfer")
    w = products.get(KIND).writer
    t = w.read_arrays(ground)["transfer"]
    assert t.shape == (32, 32, 9, 3) and np.isfinite(t).all()
    assert ground.prt_preview.active and ground.prt_preview.product == KIND
    node = ground.material_slots[0].material.node_tree.nodes["PRT Preview"]
    assert node.node_tree.name == f"PRT Texel · Ground"
    assert any(abs(v) > 0 for v in node.inputs["L0"].default_value)  # the world's lighting is in


@pytest.mark.parametrize("argv,code,needle", [
    (["--target", "image", "--resolution", "0"], 2, "resolution must be in 1..8192"),
    (["--target", "image", "--resolution", "9000"], 2, "resolution must be in 1..8192"),
    (["--resolution", "64"], 2, "need(s) --target image"),
    (["--target", "image", "--resolution", "8", "--cage", "0.1"], 2, "--cage needs --selected-to-active"),
    (["--target", "image", "--resolution", "8", "--uv", "Nope"], 1, "no UV map 'Nope'"),
])
def test_cli_texel_bad_input(cli, scene_file, tmp_path, capsys, argv, code, needle):
    out = tmp_path / "out.blend"
    assert cli.cli_bake([str(scene_file), "--objects", "Ground", *argv, "--output", str(out)]) == code
    assert needle in capsys.readouterr().err
    assert not out.exists()


def test_cli_texel_ldprt_maps(cli, addon, scene_file, tmp_path):
    out = tmp_path / "ld.blend"
    assert cli.cli_bake([str(scene_file), "--objects", "Ground", "--target", "image", "--resolution", "16",
                         "--margin", "2", "--ldprt", "1", "--preview", "--output", str(out)]) == 0
    bpy.ops.wm.open_mainfile(filepath=str(out))
    ground = bpy.data.objects["Ground"]
    w = importlib.import_module(addon.__name__ + ".addon.products").get(KIND).writer
    assert w.lobes(ground) == 1 and "axis0" in w.images(ground)
    node = ground.material_slots[0].material.node_tree.nodes["PRT Preview"]
    assert node.inputs.get("A0") is not None


def test_prt_bake_script_target_image(scene_file, tmp_path):
    out = tmp_path / "sub.blend"
    proc = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "prt-bake"), str(scene_file), "--objects", "Ground",
         "--target", "image", "--resolution", "16", "--margin", "2", "--samples", "8", "--output", str(out)],
        capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert out.is_file()


def test_cli_texel_file_storage_saved_elsewhere(cli, addon, scene_file, tmp_path):
    """``--texel-storage file`` writes beside SCENE.blend; the saved OUT.blend (another folder)
    still finds the images (Blender remaps relative paths on save)."""
    out_dir = tmp_path / "elsewhere"
    out_dir.mkdir()
    out = out_dir / "out.blend"
    assert cli.cli_bake([str(scene_file), "--objects", "Ground", "--target", "image", "--resolution", "8",
                         "--margin", "0", "--texel-storage", "file", "--output", str(out)]) == 0
    assert (tmp_path / "prt_texels" / "Ground" / "Ground.prt.json").is_file()
    bpy.ops.wm.open_mainfile(filepath=str(out))
    products = importlib.import_module(addon.__name__ + ".addon.products")
    ground = bpy.data.objects["Ground"]
    st = products.status(ground, KIND)
    assert st.baked and st.stale == "", st
    assert products.get(KIND).writer.read_arrays(ground)["transfer"].shape == (8, 8, 9, 3)
