"""Progress and cancel from the first moment (issue 7, item 16): the extraction and the scene
preparation + BVH build are steps of the runner's generator, so the modal driver shows them and
Esc (or Ctrl-C in the blocking driver) works there too."""
import importlib
import os
import signal
import types

import bpy
import numpy as np
import pytest

import scenes as S


@pytest.fixture
def mods(addon):
    base = addon.__name__
    m = {n: importlib.import_module(f"{base}.addon.{n}") for n in ("products", "runner", "extract", "modal")}
    m["runner"] = importlib.import_module(f"{base}.addon.products.ldprt.runner")  # transfer (+ LDPRT)
    m["writer"] = m["products"].get("sh_transfer").writer
    m["op"] = importlib.import_module(f"{base}.operators.bake_transfer")
    m["transfer"] = importlib.import_module(f"{base}.core.transfer")
    return m


@pytest.fixture
def counts(mods, monkeypatch):
    """How often a mesh was read and a core job (scene preparation + BVH build) was made."""
    c = {"extract": 0, "core": 0}
    extract_object, core_job = mods["extract"].extract_object, mods["transfer"].TransferBake

    def counted_extract(*a, **kw):
        c["extract"] += 1
        return extract_object(*a, **kw)

    def counted_core(*a, **kw):
        c["core"] += 1
        return core_job(*a, **kw)

    monkeypatch.setattr(mods["extract"], "extract_object", counted_extract)
    monkeypatch.setattr(mods["transfer"], "TransferBake", counted_core)
    return c


def _three_objects():
    plane, sphere = S.sphere_over_plane()
    S.add_sphere("Other", location=(2, 0, 0.8), subdivisions=1)
    S.select(plane, sphere)
    return plane, sphere


def test_set_up_runs_in_steps(clean_scene, mods, counts):
    runner = mods["runner"]
    _three_objects()
    job = runner.TransferRunner(bpy.context, settings=runner.settings_from_scene(clean_scene, samples=8))
    assert counts == {"extract": 0, "core": 0}  # construction reads no mesh
    assert job.receivers == ["Plane", "Sphere"] and job.bake.result is None
    stages, fractions = [], []
    while not job.done:
        p = job.step()
        stages.append(p.stage)
        fractions.append(p.fraction)
        if p.stage.startswith("extract"):
            assert counts["core"] == 0 and p.fraction <= runner.runner.EXTRACT_SHARE
    assert stages[0] == "extract 1/4" and counts["extract"] == 3
    assert stages.index("prepare") < stages.index("trace")
    assert stages[-1] == "done" and fractions == sorted(fractions) and fractions[-1] == 1.0
    assert counts["core"] == 1
    assert sorted(job.finish()) == ["Plane", "Sphere"]


def test_cancel_during_extraction_changes_nothing(clean_scene, mods, counts):
    runner, W = mods["runner"], mods["writer"]
    plane, _ = _three_objects()
    assert bpy.ops.prt.bake_transfer() == {"FINISHED"}
    before, meta = W.read_mesh(plane.data), plane["prt_bake"]
    counts["core"] = 0
    job = runner.TransferRunner(bpy.context, settings=runner.settings_from_scene(clean_scene, order=2))
    assert job.step().stage == "extract 1/4"
    job.cancel()
    assert job.cancelled and job.step() is None and job.bake.result is None
    with pytest.raises(RuntimeError):
        job.finish()
    assert counts["core"] == 0
    assert plane["prt_bake"] == meta and np.array_equal(W.read_mesh(plane.data), before)


def _fake_op(mods, context, settings):
    """The operator's modal code on a stand-in (``modal_handler_add`` needs a real window)."""
    op_cls, runner, modal = mods["op"].PRT_OT_bake_transfer, mods["runner"], mods["modal"]
    fake = types.SimpleNamespace(reports=[])
    for name in modal.BakeModalMixin.DRIVER_METHODS:
        setattr(fake, name, types.MethodType(getattr(op_cls, name), fake))
    fake.report = lambda level, msg: fake.reports.append((set(level), msg))
    fake._runner = runner.TransferRunner(context, settings=settings)
    modal._active = fake._runner
    fake._timer = context.window_manager.event_timer_add(0.1, window=context.window)
    return fake


def test_modal_shows_extraction_and_esc_cancels_it(clean_scene, mods, counts, monkeypatch):
    runner = mods["runner"]
    plane, sphere = _three_objects()
    ctx = bpy.context
    fake = _fake_op(mods, ctx, runner.settings_from_scene(clean_scene, samples=8))
    monkeypatch.setattr(mods["modal"], "BUDGET", 0.0)  # one step per timer event
    timer = types.SimpleNamespace(type="TIMER", value="NOTHING", timer=fake._timer)
    assert fake.modal(ctx, timer) == {"RUNNING_MODAL"}
    prog = ctx.window_manager.prt_progress
    assert prog.running and "extract 1/4" in prog.text and "Esc" in prog.text
    assert counts["core"] == 0
    esc = types.SimpleNamespace(type="ESC", value="PRESS", timer=None)
    assert fake.modal(ctx, esc) == {"CANCELLED"}
    assert fake._runner.cancelled and counts["core"] == 0
    assert mods["modal"].active_runner() is None and not prog.running
    assert "prt_bake" not in plane and "prt_bake" not in sphere and S.prt_names(plane.data) == []


def test_modal_reports_extraction_errors(clean_scene, mods, monkeypatch):
    """A receiver problem found while extracting (now inside the modal steps) is an error
    report, the timer and the bake guard are released."""
    runner = mods["runner"]
    plane = S.add_grid(subdivisions=2)
    plane.data.vertices.foreach_set("co", np.full(len(plane.data.vertices) * 3, np.nan, np.float32))
    plane.data.update()
    S.select(plane)
    ctx = bpy.context
    fake = _fake_op(mods, ctx, runner.settings_from_scene(clean_scene, samples=8))
    timer = types.SimpleNamespace(type="TIMER", value="NOTHING", timer=fake._timer)
    assert fake.modal(ctx, timer) == {"CANCELLED"}
    assert any("NaN" in m for lv, m in fake.reports if "ERROR" in lv), fake.reports
    assert mods["modal"].active_runner() is None and not ctx.window_manager.prt_progress.running
    with pytest.raises(RuntimeError, match="NaN"):  # the blocking path: a report, no traceback
        bpy.ops.prt.bake_transfer()


def test_ctrl_c_during_extraction(clean_scene, mods, counts, monkeypatch):
    runner, extract = mods["runner"], mods["extract"]
    plane, _ = _three_objects()
    read = extract.extract_object

    def read_then_interrupt(*a, **kw):
        out = read(*a, **kw)
        os.kill(os.getpid(), signal.SIGINT)
        return out

    monkeypatch.setattr(extract, "extract_object", read_then_interrupt)
    job = runner.TransferRunner(bpy.context, settings=runner.settings_from_scene(clean_scene, samples=8))
    assert job.run_blocking() is False
    assert job.cancelled and counts["core"] == 0 and len(job.inputs) < 3
    assert "prt_bake" not in plane
