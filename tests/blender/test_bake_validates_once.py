"""A bake's settings are validated once on the way down (operator → runner → core job): the
runner's cheap check before the extraction is the one ``validate()`` call, and the core job takes
the validated object as it is (``core.settings.validated``). Counted per settings class by
wrapping ``validate`` of the add-on's own core modules; before issue 15's fix a transfer bake
validated its settings three times."""
import importlib

import bpy
import pytest

import scenes as S
import volume_scenes as V


def _count(monkeypatch, cls) -> list:
    calls = []
    original = cls.validate

    def validate(self):
        calls.append(cls.__name__)
        return original(self)

    monkeypatch.setattr(cls, "validate", validate)
    return calls


def _core(addon, name):
    return importlib.import_module(f"{addon.__name__}.core.{name}")


def test_a_transfer_bake_validates_its_settings_once(addon, clean_scene, monkeypatch):
    S.sphere_over_plane()
    S.settings(clean_scene, order=2, samples=8)
    calls = _count(monkeypatch, _core(addon, "transfer").BakeSettings)
    assert bpy.ops.prt.bake_transfer() == {"FINISHED"}
    assert calls == ["BakeSettings"]


def test_a_texel_bake_validates_each_settings_object_once(addon, clean_scene, monkeypatch):
    bpy.ops.mesh.primitive_plane_add(size=4)
    S.settings(clean_scene, order=2, samples=8)
    bake = _count(monkeypatch, _core(addon, "transfer").BakeSettings)
    tex = _count(monkeypatch, _core(addon, "texel").TexelSettings)
    assert bpy.ops.prt.bake_texels(resolution=8, margin=0) == {"FINISHED"}
    assert (bake, tex) == (["BakeSettings"], ["TexelSettings"])


def test_a_volume_bake_validates_its_settings_once(addon, clean_scene, monkeypatch):
    ground, wall, vol, spheres = V.wall_scene(addon, clean_scene)
    V.volume_settings(vol, samples=16, surface_samples=8, bounces=1)
    calls = _count(monkeypatch, _core(addon, "volume").VolumeSettings)
    V.S.select(vol)
    assert bpy.ops.prt.bake_volume() == {"FINISHED"}
    assert calls == ["VolumeSettings"]


def test_a_bad_setting_is_still_refused_before_any_work(addon, clean_scene, monkeypatch):
    """The one check stays the early one: a bad value fails at the runner, before extraction."""
    S.sphere_over_plane()
    S.settings(clean_scene, order=2, samples=8)
    runner = importlib.import_module(f"{addon.__name__}.addon.runner")
    extracted = []
    monkeypatch.setattr(runner, "extract_steps", lambda *a, **k: extracted.append(1))
    product = importlib.import_module(f"{addon.__name__}.addon.products").get("sh_transfer")
    with pytest.raises(ValueError, match="bounces"):
        runner.BakeRunner(bpy.context, product, settings={"mode": "shadowed", "bounces": 2})
    assert extracted == []
