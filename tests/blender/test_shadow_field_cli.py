"""The headless contract, as written: ``scripts/prt-bake SCENE.blend --objects Ground
--shadow-caster Ball --order 3 --samples 256 --preview --output OUT.blend`` bakes the ground
without the ball, bakes the ball's field and sets up the preview so that rendering any frame
shows the ball's shadow where the ball is at that frame; bad input exits 1 with one line."""
import importlib
import os
import pathlib
import subprocess
import sys

import bpy
import numpy as np

import preview_scenes as PS
from tests.blender import scenes

ROOT = pathlib.Path(__file__).resolve().parents[2]
RES = 32


def _prt_bake(*args, tmp_path):
    env = {**os.environ, "HOME": os.environ.get("HOME", str(tmp_path))}
    return subprocess.run([sys.executable, str(ROOT / "scripts" / "prt-bake"), *map(str, args)],
                          capture_output=True, text=True, timeout=600, env=env)


def test_prt_bake_shadow_caster_contract(addon, clean_scene, tmp_path):
    scene = clean_scene
    scenes.add_grid("Ground", size=4.0, subdivisions=24)
    ball = scenes.add_sphere("Ball", radius=0.5, location=(0.4, -0.3, 0.9), subdivisions=3)
    ball.visible_camera = False
    ball.keyframe_insert("location", frame=1)
    ball.location = (-0.6, 0.5, 1.4)
    ball.keyframe_insert("location", frame=2)
    PS.color_world(scene, (1.0, 1.0, 1.0), 1.0)  # uniform sky: the AO field is then exact for a sphere
    PS.ortho_camera(scene, scale=4.0)
    PS.setup_render(scene, importlib.import_module(addon.__name__ + ".addon.preview.objects").eevee_engine_id(), res=RES)
    src = tmp_path / "scene.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(src))
    out = tmp_path / "out.blend"
    p = _prt_bake(src, "--objects", "Ground", "--shadow-caster", "Ball", "--order", "3", "--samples", "256",
                  "--preview", "--output", out, tmp_path=tmp_path)
    assert p.returncode == 0, p.stderr[-3000:]
    assert "baked the shadow field of Ball" in p.stderr
    bpy.ops.wm.open_mainfile(filepath=str(out))
    products = importlib.import_module(addon.__name__ + ".addon.products")
    ground, ball = bpy.data.objects["Ground"], bpy.data.objects["Ball"]
    assert products.is_baked(ground, "sh_transfer") and not products.is_baked(ball, "sh_transfer")
    assert ball.prt_shadow_caster
    # the ball is not in the ground's static bake: the DC transfer under it is the open ground's
    w = products.get("sh_transfer").writer
    T = w.read(ground)
    assert np.allclose(T[:, 0, 0], T[:, 0, 0].mean(), rtol=0.02)
    scene = bpy.context.scene
    dark = []
    for frame, centre in ((1, (0.4, -0.3, 0.9)), (2, (-0.6, 0.5, 1.4))):
        scene.frame_set(frame)
        img = PS.render_still(scene, tmp_path / f"f{frame}.exr")[..., 0]
        xy = PS.pixel_world_xy(RES, 4.0)
        d2 = (xy[..., 0] - centre[0]) ** 2 + (xy[..., 1] - centre[1]) ** 2 + centre[2] ** 2
        cosb = centre[2] / np.sqrt(d2)
        want = 1.0 - 0.25 / d2 * cosb  # (r/d)² cos β: the sphere's AO on the ground
        ratio = img / np.median(img / want)  # the open ground is uniform under a uniform sky
        err = np.abs(ratio - want)
        print(frame, float(err.max()), float(ratio.min()))
        assert err.max() < 0.05
        dark.append(np.unravel_index(np.argmin(ratio), ratio.shape))
    assert dark[0] != dark[1]  # the shadow moved with the ball


def test_prt_bake_refuses_a_bad_caster_with_one_line(addon, clean_scene, tmp_path):
    scenes.add_grid("Ground", size=2.0, subdivisions=2)
    src = tmp_path / "scene.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(src))
    out = tmp_path / "out.blend"
    for caster, msg in (("Nope", "no object named 'Nope'"), ("Ground", "also in --objects")):
        p = _prt_bake(src, "--objects", "Ground", "--shadow-caster", caster, "--samples", "8", "--output", out,
                      tmp_path=tmp_path)
        errors = [ln for ln in p.stderr.splitlines() if "error" in ln.lower()]
        assert p.returncode == 1 and msg in p.stderr and len(errors) == 1 and "Traceback" not in p.stderr, p.stderr
        assert not out.exists()
