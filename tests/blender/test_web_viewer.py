"""``scripts/prt-web DIR --screenshot``: the three.js viewer (web/, runtimes/threejs/prt.js) in
headless Chromium renders the exported scene's camera view like EEVEE renders the PRT preview of
the same scene, camera and lighting (object pixels, sRGB 8-bit; tolerance measured, docs/engines.md)."""
import importlib
import math
import pathlib
import shutil
import subprocess
import sys

import bpy
import numpy as np
import pytest

import preview_scenes as S

ROOT = pathlib.Path(__file__).resolve().parents[2]
RES = 64
# Measured (bpy 5.2, Mesa EEVEE vs Chromium SwiftShader WebGL, 64×64): see docs/engines.md
TOL_MEAN, TOL_P99 = 1.0 / 255, 2.0 / 255   # measured: mean 0.25/255, p99 0.53/255, max 0.57/255


def _srgb(x):
    x = np.clip(x, 0.0, 1.0)
    return np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1 / 2.4) - 0.055)


def _png(path):
    img = bpy.data.images.load(str(path), check_existing=False)
    try:
        w, h = img.size[:]
        px = np.empty(w * h * 4, np.float32)
        img.pixels.foreach_get(px)
        img.colorspace_settings.name = "Non-Color"
        img.pixels.foreach_get(px)          # raw file values, row 0 = bottom
        return px.reshape(h, w, 4)
    finally:
        bpy.data.images.remove(img)


def test_web_screenshot_matches_eevee_preview(addon, clean_scene, tmp_path):
    if shutil.which("chromium") is None and shutil.which("chromium-browser") is None:
        pytest.skip("Chromium is not installed (bash scripts/setup_engines.sh)")
    scene = clean_scene
    obj, _T = S.baked_grid(addon, 3, rotation=(0.0, 0.0, math.radians(30.0)))
    S.hdri_world(scene, "studio.exr", rotation=(0.2, -0.3, 1.1), strength=0.8)
    S.add_sun(rotation=(math.radians(35), 0.0, math.radians(60)), energy=2.0, angle_deg=8.0)
    S.ortho_camera(scene, scale=2.6)
    S.setup_render(scene, S.mod(addon, "preview.objects").eevee_engine_id(), RES)
    assert bpy.ops.prt.setup_preview(scope="ALL") == {"FINISHED"}
    eevee = S.render_still(scene, tmp_path / "eevee.exr")
    ee = importlib.import_module(addon.__name__ + ".addon.engine_export")
    folder = tmp_path / "web"
    ee.export(bpy.context, [obj], str(folder), "scene", "threejs")
    shot = tmp_path / "shot.png"
    p = subprocess.run([sys.executable, str(ROOT / "scripts" / "prt-web"), str(folder), "--screenshot", str(shot),
                        "--width", str(RES), "--height", str(RES)], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    web = _png(shot)
    assert web.shape == (RES, RES, 4)
    both = (eevee[..., 3] > 0.99) & (web[..., 3] > 0.99)
    only = (eevee[..., 3] > 0.5) != (web[..., 3] > 0.5)
    assert both.sum() > 0.3 * RES * RES, "the object must fill much of the frame"
    assert only.sum() <= 2 * 4 * RES, f"{only.sum()} pixels covered in one picture only (outline)"
    empty = eevee[..., 3] < 0.01
    assert empty.sum() > 20 and (web[..., 3][empty] < 0.01).mean() > 0.8, "background must stay transparent"
    diff = np.abs(_srgb(eevee[..., :3]) - web[..., :3])[both]
    mean, p99 = float(diff.mean()), float(np.percentile(diff, 99))
    print(f"web vs EEVEE: mean {mean * 255:.2f}/255, p99 {p99 * 255:.2f}/255, max {diff.max() * 255:.2f}/255")
    assert mean < TOL_MEAN and p99 < TOL_P99, (mean * 255, p99 * 255)
    # and not a trivially flat picture
    assert float(web[..., :3][both].std()) > 0.02
    # turning the environment changes the picture (the viewer relights live)
    shot2 = tmp_path / "shot2.png"
    p = subprocess.run([sys.executable, str(ROOT / "scripts" / "prt-web"), str(folder), "--screenshot", str(shot2),
                        "--width", str(RES), "--height", str(RES), "--rotate-z", "90"], capture_output=True,
                       text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    assert np.abs(_png(shot2)[..., :3] - web[..., :3])[both].mean() > 2.0 / 255
    # the GLSL snippet (runtimes/shaders/prt.glsl) relighting in the vertex shader draws the same
    shot3 = tmp_path / "shot3.png"
    p = subprocess.run([sys.executable, str(ROOT / "scripts" / "prt-web"), str(folder), "--screenshot", str(shot3),
                        "--width", str(RES), "--height", str(RES), "--gpu"], capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-2000:]
    g = _png(shot3)
    assert (g[..., 3] > 0.5).sum() == (web[..., 3] > 0.5).sum()
    d = np.abs(g[..., :3] - web[..., :3])[both]
    print(f"GLSL snippet vs JS runtime: mean {d.mean() * 255:.2f}/255, max {d.max() * 255:.2f}/255")
    assert d.max() <= 1.5 / 255
