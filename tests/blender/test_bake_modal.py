"""The modal (UI) driver's code path, driven with synthetic TIMER/ESC events.

The bpy module runs in background mode, where ``INVOKE_DEFAULT`` calls ``execute()`` with
``options.is_invoke`` False (blocking driver), and ``modal_handler_add`` needs a real operator
instance. So the operator's ``modal()`` is called here on a stand-in object that carries the
same state (runner + a real window-manager timer) — the exact code the UI runs per event.
"""
import importlib
import types

import bpy
import numpy as np
import pytest

import scenes as S


@pytest.fixture
def mods(addon):
    base = addon.__name__
    modal = importlib.import_module(base + ".addon.modal")
    return (importlib.import_module(base + ".operators.bake_transfer"),
            importlib.import_module(base + ".addon.products.ldprt.runner"),
            importlib.import_module(base + ".addon.products").get("sh_transfer").writer,
            modal)


def _fake_op(op_cls, runner_mod, modal, context, settings):
    fake = types.SimpleNamespace(reports=[])
    for name in modal.BakeModalMixin.DRIVER_METHODS:
        setattr(fake, name, types.MethodType(getattr(op_cls, name), fake))
    fake.report = lambda level, msg: fake.reports.append((set(level), msg))
    fake._runner = runner_mod.TransferRunner(context, settings=settings)
    modal._active = fake._runner
    wm = context.window_manager
    fake._timer = wm.event_timer_add(0.1, window=context.window)
    return fake


def _timer_event(fake):
    return types.SimpleNamespace(type="TIMER", value="NOTHING", timer=fake._timer)


def test_modal_timer_drives_bake_to_completion(clean_scene, mods):
    bt, runner, W, modal = mods
    plane, sphere = S.sphere_over_plane()
    settings = runner.settings_from_scene(clean_scene, samples=16)
    settings["chunk_rays"] = 1024
    ctx = bpy.context
    fake = _fake_op(bt.PRT_OT_bake_transfer, runner, modal, ctx, settings)
    assert bt.PRT_OT_bake_transfer.poll(ctx) is False      # one bake at a time
    assert fake.modal(ctx, types.SimpleNamespace(type="MOUSEMOVE", value="NOTHING", timer=None)) == {"PASS_THROUGH"}
    states, fractions = [], []
    for _ in range(10000):
        modal.BUDGET = 0.0                                    # one chunk per event
        st = fake.modal(ctx, _timer_event(fake))
        states.append(next(iter(st)))
        if st != {"RUNNING_MODAL"}:
            break
        fractions.append(ctx.window_manager.prt_progress.fraction)
        assert ctx.window_manager.prt_progress.running
        assert "prt_bake" not in plane                        # nothing written mid-bake
    modal.BUDGET = 0.1
    assert states[-1] == "FINISHED" and states.count("RUNNING_MODAL") >= 2
    assert fractions == sorted(fractions) and fractions[-1] <= 1.0
    assert not ctx.window_manager.prt_progress.running and modal.active_runner() is None
    assert "prt_bake" in plane and "prt_bake" in sphere
    assert any("Baked PRT transfer" in m for _, m in fake.reports)


def test_modal_esc_cancels_and_leaves_data(clean_scene, mods):
    bt, runner, W, modal = mods
    plane = S.add_grid(subdivisions=6)
    S.select(plane)
    ctx = bpy.context
    assert bpy.ops.prt.bake_transfer() == {"FINISHED"}
    before, meta = W.read_mesh(plane.data), plane["prt_bake"]
    settings = runner.settings_from_scene(clean_scene, order=4, samples=32)
    settings["chunk_rays"] = 512
    fake = _fake_op(bt.PRT_OT_bake_transfer, runner, modal, ctx, settings)
    modal.BUDGET = 0.0
    assert fake.modal(ctx, _timer_event(fake)) == {"RUNNING_MODAL"}
    modal.BUDGET = 0.1
    assert fake.modal(ctx, types.SimpleNamespace(type="ESC", value="PRESS", timer=None)) == {"CANCELLED"}
    assert fake._runner.cancelled and fake._runner.bake.result is None
    assert modal.active_runner() is None and not ctx.window_manager.prt_progress.running
    assert plane["prt_bake"] == meta and np.array_equal(W.read_mesh(plane.data), before)
    assert any("cancelled" in m for _, m in fake.reports)
    assert bt.PRT_OT_bake_transfer.poll(ctx)
