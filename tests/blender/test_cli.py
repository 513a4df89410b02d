"""Headless ``blender -c prt_bake`` handler (called as a function) and ``scripts/prt-bake``."""
import importlib
import json
import os
import pathlib
import subprocess
import sys

import bpy
import pytest

import scenes as S

ROOT = pathlib.Path(__file__).resolve().parents[2]


@pytest.fixture
def cli(addon):
    return importlib.import_module(addon.__name__ + ".addon.cli")


@pytest.fixture
def scene_file(clean_scene, tmp_path):
    plane, sphere = S.sphere_over_plane()
    S.select(sphere)
    clean_scene.prt.samples = 8
    path = tmp_path / "scene.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    return path


def test_cli_command_registered(cli):
    assert cli._handles, "register_cli_command was not called"


def test_cli_bake_success(cli, scene_file, tmp_path):
    out = tmp_path / "out.blend"
    code = cli.cli_bake([str(scene_file), "--objects", "Plane,Sphere", "--order", "2",
                         "--samples", "8", "--seed", "3", "--output", str(out)])
    assert code == 0
    assert out.is_file()
    bpy.ops.wm.open_mainfile(filepath=str(out))
    for name in ("Plane", "Sphere"):
        meta = json.loads(bpy.data.objects[name]["prt_bake"])["sh_transfer"]
        assert meta["order"] == 2 and meta["samples"] == 8 and meta["seed"] == 3


def test_cli_default_receivers_are_selected(cli, scene_file):
    assert cli.cli_bake([str(scene_file), "--samples", "4", "--order", "1", "--in-place"]) == 0
    bpy.ops.wm.open_mainfile(filepath=str(scene_file))
    assert "prt_bake" in bpy.data.objects["Sphere"]
    assert "prt_bake" not in bpy.data.objects["Plane"]


@pytest.mark.parametrize("argv, code", [
    (["/nonexistent/scene.blend"], 2),
    (["--order"], 2),
    (["SCENE", "--frobnicate"], 2),
    (["SCENE", "--mode", "glossy"], 2),
    (["SCENE", "--order", "three"], 2),
    (["SCENE", "--bounces", "2", "--mode", "shadowed"], 2),
    (["SCENE", "--order", "12", "--in-place"], 1),
    (["SCENE", "--samples", "0", "--in-place"], 1),
    (["SCENE", "--objects", "NoSuchObject", "--in-place"], 1),
])
def test_cli_exit_codes(cli, scene_file, argv, code, capsys):
    argv = [str(scene_file) if a == "SCENE" else a for a in argv]
    assert cli.cli_bake(argv) == code
    err = capsys.readouterr().err
    assert "error" in err.lower()


@pytest.mark.parametrize("args, needle", [
    (["--samples", "0"], "sample count must be at least 1"),
    (["--order", "9"], "SH order 9 is out of range"),
    (["--bounces", "65"], "bounces must be in 0..64"),
    (["--seed", "-1"], "seed"),
])
def test_cli_bad_settings_fail_before_the_file_opens(cli, scene_file, monkeypatch, capsys, args, needle):
    """The core's own settings check runs on the command line's values before the (possibly
    large) scene is opened; exit code 1 as for every core ValueError (docs/blender.md)."""
    opened = []
    monkeypatch.setattr(cli.bpy.ops.wm, "open_mainfile", lambda **kw: opened.append(kw) or {"FINISHED"})
    assert cli.cli_bake([str(scene_file), *args, "--in-place"]) == 1
    assert needle in capsys.readouterr().err and opened == []


def test_cli_help(cli, capsys):
    assert cli.cli_bake(["--help"]) == 0
    assert "blender -c prt_bake" in capsys.readouterr().out


def test_prt_bake_script_subprocess(scene_file, tmp_path):
    out = tmp_path / "script_out.blend"
    env = dict(os.environ, HOME=str(tmp_path / "home"))
    os.makedirs(env["HOME"], exist_ok=True)
    proc = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "prt-bake"), str(scene_file), "--samples", "4",
         "--order", "2", "--output", str(out)],
        capture_output=True, text=True, timeout=120, env=env)
    assert proc.returncode == 0, proc.stderr
    assert out.is_file()
    assert "PRT bake" in proc.stderr and "saved" in proc.stderr
    proc = subprocess.run([sys.executable, str(ROOT / "scripts" / "prt-bake"), str(tmp_path / "missing.blend")],
                          capture_output=True, text=True, timeout=120, env=env)
    assert proc.returncode == 2 and "no such file" in proc.stderr


def test_cli_preview_missing_fails_cleanly(cli, scene_file, monkeypatch, capsys):
    # the preview set-up breaks (imports are at module top now: break the function itself)
    objects = sys.modules[cli.__name__.rsplit(".", 1)[0] + ".preview.objects"]

    def broken(*a, **k):
        raise RuntimeError("preview module broken")

    monkeypatch.setattr(objects, "setup", broken)
    mtime = scene_file.stat().st_mtime_ns
    assert cli.cli_bake([str(scene_file), "--samples", "4", "--preview", "--in-place"]) == 1
    assert "preview" in capsys.readouterr().err
    assert scene_file.stat().st_mtime_ns == mtime  # nothing saved


def test_cli_preview_and_render(cli, clean_scene, tmp_path):
    assert "setup_preview" in dir(bpy.ops.prt)
    plane, sphere = S.sphere_over_plane()
    cam = bpy.data.objects.new("Camera", bpy.data.cameras.new("Camera"))
    clean_scene.collection.objects.link(cam)
    cam.location = (0, -6, 3)
    cam.rotation_euler = (1.1, 0, 0)
    clean_scene.camera = cam
    clean_scene.render.resolution_x = clean_scene.render.resolution_y = 32
    clean_scene.eevee.taa_render_samples = 1
    src = tmp_path / "render_src.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(src))
    png, out = tmp_path / "preview.png", tmp_path / "render_out.blend"
    assert cli.cli_bake([str(src), "--samples", "4", "--order", "2", "--render", str(png),
                         "--output", str(out)]) == 0
    assert png.is_file() and out.is_file()


def test_cli_file_saved_in_edit_mode(cli, clean_scene, tmp_path):
    plane = S.add_grid(subdivisions=3)
    S.select(plane)
    bpy.ops.object.mode_set(mode="EDIT")
    src = tmp_path / "edit.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(src))
    bpy.ops.object.mode_set(mode="OBJECT")
    assert cli.cli_bake([str(src), "--samples", "4", "--in-place"]) == 0
    bpy.ops.wm.open_mainfile(filepath=str(src))
    plane = bpy.data.objects["Plane"]
    assert "prt_bake" in plane and S.prt_names(plane.data)


def test_cli_options_are_the_published_ones(cli):
    """The command line is generated from the products' stages and FIELDS: its option names (a
    public interface: scripts and pipelines use them) stay exactly these."""
    published = {"--bounces", "--cage", "--in-place", "--ldprt", "--margin", "--mode", "--objects", "--order",
                 "--order-in", "--output", "--preview", "--probe-lit", "--probe-lit-mode", "--render",
                 "--resolution", "--samples", "--sampling", "--seed", "--selected-to-active", "--supersample",
                 "--surface-samples", "--target", "--texel-storage", "--uv", "--volume", "--volume-storage",
                 "--overlap",                                       # texel UV overlap policy (issue 16)
                 "--export", "--engine", "--transfer-layout",       # engine exports (issue 18)
                 "--shadow-caster"}                                 # shadow fields (issue 19)
    parser = cli.build_parser()
    options = {o for a in parser._actions for o in a.option_strings if o.startswith("--") and o != "--help"}
    assert options == published
    by_dest = {a.dest: a for a in parser._actions}
    assert tuple(by_dest["mode"].choices) == ("unshadowed", "shadowed", "interreflected")
    assert tuple(by_dest["sampling"].choices) == ("cosine", "uniform")
    assert tuple(by_dest["target"].choices) == ("vertices", "image") and by_dest["target"].default == "vertices"
    assert all(by_dest[n].default is None for n in ("order", "samples", "bounces", "mode", "seed", "resolution"))
