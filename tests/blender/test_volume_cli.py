"""Headless probe volumes: ``scripts/prt-bake SCENE --objects Ground,Wall --volume Volume --probe-lit
Open,Shadow ... --preview --output OUT`` bakes the surfaces and the volume, gives the probe-lit
spheres their preview, and an animation of the saved file renders each frame correctly
(frame-change handler) after the file is opened again; bad input exits 1, nothing written."""
import importlib
import json
import os
import pathlib
import subprocess
import sys

import bpy
import numpy as np
import pytest

import preview_scenes as PS
import volume_scenes as V

ROOT = pathlib.Path(__file__).resolve().parents[2]


@pytest.fixture
def cli(addon):
    return importlib.import_module(addon.__name__ + ".addon.cli")


@pytest.fixture
def scene_file(addon, clean_scene, tmp_path):
    scene = clean_scene
    V.wall_scene(addon, scene, spheres={"Open": V.SPHERES["Open"], "Shadow": V.SPHERES["Shadow"]})
    V.volume_settings(bpy.data.objects["Volume"], samples=32, surface_samples=16)
    V.front_camera(scene)
    PS.setup_render(scene, importlib.import_module(addon.__name__ + ".addon.preview.objects").eevee_engine_id(), res=64)
    scene.render.resolution_x, scene.render.resolution_y = 92, 32
    path = tmp_path / "scene.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    return path


def test_prt_bake_volume_and_probe_lit_then_animation_renders(addon, scene_file, tmp_path):
    out = tmp_path / "out.blend"
    env = {**os.environ, "HOME": os.environ.get("HOME", str(tmp_path))}
    p = subprocess.run([sys.executable, str(ROOT / "scripts" / "prt-bake"), str(scene_file), "--objects", "Ground,Wall",
                        "--volume", "Volume", "--probe-lit", "Open,Shadow", "--order", "3", "--samples", "48",
                        "--bounces", "0", "--seed", "2", "--preview", "--output", str(out)],
                       capture_output=True, text=True, timeout=600, env=env)
    assert p.returncode == 0, p.stderr[-3000:]
    assert "baked volume Volume" in p.stderr
    bpy.ops.wm.open_mainfile(filepath=str(out))
    products = importlib.import_module(addon.__name__ + ".addon.products")
    vol = bpy.data.objects["Volume"]
    w = products.get("volume_sh").writer
    meta = w.metadata(vol)
    assert w.is_baked(vol) and meta["storage"] == "packed"
    assert meta["settings"]["samples"] == 48 and meta["settings"]["seed"] == 2 and meta["order"] == 3
    assert meta["settings"]["bounces"] == 1               # shadowed surfaces: one reflection
    assert sorted(meta["excluded"]) == ["Open", "Shadow"]  # dynamic objects are not in the bake
    for name in ("Ground", "Wall"):
        assert products.is_baked(bpy.data.objects[name], "sh_transfer")
    for name in ("Open", "Shadow"):
        o = bpy.data.objects[name]
        assert o.prt_probe.active and o.prt_probe.mode == "OBJECT" and o.prt_probe.volume == vol
        assert not products.is_baked(o)
        assert o.material_slots[0].material.node_tree.nodes.get("PRT Probe Lit") is not None
    tmeta = json.loads(bpy.data.objects["Ground"]["prt_bake"])["sh_transfer"]
    assert tmeta["samples"] == 48 and tmeta["order"] == 3
    # The saved file: roll "Open" from the sky into the wall's shadow, render both frames headless.
    scene = bpy.context.scene
    bpy.data.objects["Shadow"].hide_render = True
    o = bpy.data.objects["Open"]
    for frame, loc in ((1, V.SPHERES["Open"]), (2, V.SPHERES["Shadow"])):
        o.location = loc
        o.keyframe_insert("location", frame=frame)
    scene.frame_start, scene.frame_end = 1, 2
    scene.frame_set(1)
    scene.render.filepath = str(tmp_path / "anim_")
    bpy.ops.render.render(animation=True)
    means = []
    for f, loc in ((1, V.SPHERES["Open"]), (2, V.SPHERES["Shadow"])):
        img = PS.read_exr(str(tmp_path / f"anim_{f:04d}.exr"))[..., :3]
        mask, _P, _N = V.sphere_hits(scene, loc, V.RADIUS)
        assert mask.sum() > 8
        means.append(float(img[mask].mean()))
    assert means[0] > 0.05 and means[1] < 0.6 * means[0], means


@pytest.mark.parametrize("extra, message", [
    (["--volume", "Ground"], "not a Light Probe Volume"),
    (["--volume", "Nope"], "no such object"),
    (["--volume", "Volume", "--probe-lit", "Sun"], "only mesh objects can be probe-lit"),
    (["--volume", "Volume", "--probe-lit", "Open,Ghost"], "no such object: Ghost"),
    (["--probe-lit", "Open"], "needs --volume"),
])
def test_bad_volume_options_exit_1_and_write_nothing(cli, scene_file, tmp_path, capsys, extra, message):
    out = tmp_path / "bad.blend"
    code = cli.cli_bake([str(scene_file), "--objects", "Ground", "--samples", "4", "--output", str(out), *extra])
    err = capsys.readouterr().err
    assert code == 1 and message in err, err
    assert not out.exists()
    assert not [f for f in os.listdir(tmp_path) if ".prt-tmp-" in f]
