"""``prt.bake_texels`` through the modal (UI) driver with synthetic TIMER / ESC events (as in
``test_bake_modal.py``: the operator's ``modal()`` on a stand-in carrying its state), and the
texel exporter."""
import importlib
import json
import types

import bpy
import numpy as np
import pytest

import scenes as S

KIND = "sh_transfer_texel"


@pytest.fixture
def mods(addon):
    base = addon.__name__
    return types.SimpleNamespace(
        op=importlib.import_module(base + ".operators.bake_texels").PRT_OT_bake_texels,
        runner=importlib.import_module(base + ".addon.products.sh_transfer_texel.runner"),
        modal=importlib.import_module(base + ".addon.modal"),
        products=importlib.import_module(base + ".addon.products"),
        export=importlib.import_module(base + ".addon.products"),
        texel_exr=importlib.import_module(base + ".core.texel_exr"))


def _scene():
    bpy.ops.mesh.primitive_plane_add(size=4)
    plane = bpy.context.object
    bpy.ops.mesh.primitive_cube_add(size=1, location=(0.0, 0.0, 0.8))
    S.select(plane)
    S.settings(bpy.context.scene, order=3, samples=64)
    return plane


def _fake_op(m, context):
    fake = types.SimpleNamespace(reports=[])
    for name in m.modal.BakeModalMixin.DRIVER_METHODS:
        setattr(fake, name, types.MethodType(getattr(m.op, name), fake))
    fake.report = lambda level, msg: fake.reports.append((set(level), msg))
    settings = m.runner.runner.settings_from_scene(context.scene, m.products.get("sh_transfer"))
    settings["chunk_rays"] = 1024
    fake._runner = m.runner.TexelRunner(context, settings=settings, texel={"resolution": 32, "margin": 2})
    m.modal._active = fake._runner
    fake._timer = context.window_manager.event_timer_add(0.1, window=context.window)
    return fake


def _timer(fake):
    return types.SimpleNamespace(type="TIMER", value="NOTHING", timer=fake._timer)


def test_modal_drives_the_texel_bake_and_esc_cancels(clean_scene, mods):
    plane = _scene()
    ctx = bpy.context
    budget = mods.modal.BUDGET
    try:
        mods.modal.BUDGET = 0.0                        # one chunk per event
        fake = _fake_op(mods, ctx)
        assert mods.op.poll(ctx) is False             # one bake at a time
        for _ in range(3):
            assert fake.modal(ctx, _timer(fake)) == {"RUNNING_MODAL"}
        assert 0.0 < ctx.window_manager.prt_progress.fraction < 1.0
        esc = types.SimpleNamespace(type="ESC", value="PRESS", timer=None)
        assert fake.modal(ctx, esc) == {"CANCELLED"}
        assert mods.products.baked_kinds(plane) == [] and mods.modal.active_runner() is None
        assert not [i for i in bpy.data.images if i.name.startswith("PRT Texel")]
        fake = _fake_op(mods, ctx)
        fractions = []
        for _ in range(10000):
            st = fake.modal(ctx, _timer(fake))
            if st != {"RUNNING_MODAL"}:
                break
            fractions.append(ctx.window_manager.prt_progress.fraction)
        assert st == {"FINISHED"}, fake.reports
        assert fractions == sorted(fractions) and len(fractions) > 3
        assert mods.products.baked_kinds(plane) == [KIND]
        assert any("Baked PRT texels (32×32" in msg for _l, msg in fake.reports)
    finally:
        mods.modal.BUDGET = budget
        mods.modal._active = None


def test_export_writes_the_exr_set_and_index(clean_scene, mods, tmp_path):
    plane = _scene()
    assert bpy.ops.prt.bake_texels(resolution=16, margin=2) == {"FINISHED"}
    exp = mods.export.EXPORTERS[KIND]
    index = exp.export(bpy.context, [plane], str(tmp_path / "out"))
    data = json.loads((tmp_path / "out.texels.json").read_text())
    assert data["frame"] == "object" and data["objects"][0]["name"] == plane.name
    arrays, side = mods.texel_exr.read_images(tmp_path / data["objects"][0]["sidecar"])
    assert side["frame"] == "object" and side["resolution"] == [16, 16]
    np.testing.assert_allclose(arrays["transfer"], exp.arrays(plane)["transfer"], atol=1e-6)
    assert index["paths"]["json"].endswith("out.texels.json")
