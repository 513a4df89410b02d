"""Issue 16 item 12: the poll of ``prt.bake_volume`` and the Probe Volume panel cost no scan of
the scene's objects, and the "prepare" step (scene preparation, ray-tracer build, contact
grid) keeps the driver live: it says what it is doing and a cancel returns at once.

Before the fix the poll scanned every object (0.9 ms at 3000 objects, 300× the cost at 10
objects) and the preparation was one blocking call (3.3 s at 640 k vertices) that Esc could
not interrupt; here the core's ray-tracer build is slowed to 1.5 s to stand for a big scene.
"""
import importlib
import statistics
import time
import types

import bpy

import scenes as S
import volume_scenes as V


def _m(addon, name):
    return importlib.import_module(f"{addon.__name__}.{name}")


def _median_ms(fn, n=40):
    fn()
    ts = []
    for _ in range(n):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return 1e3 * statistics.median(ts)


def _objects(count):
    me = bpy.data.meshes.new("Shared")
    me.from_pydata([(0, 0, 0), (1, 0, 0), (0, 1, 0)], [], [(0, 1, 2)])
    coll = bpy.context.scene.collection
    for i in range(count):
        coll.objects.link(bpy.data.objects.new(f"O{i:05d}", me))
    bpy.context.view_layer.update()


def _volume_costs(addon, count):
    """``(poll with no volume, poll with a mesh active, panel draw with the volume active)`` in
    ms, in a fresh scene of ``count`` objects and then a volume (last in ``scene.objects``)."""
    bpy.ops.wm.read_homefile(use_empty=True)
    ops = _m(addon, "operators.bake_volume").PRT_OT_bake_volume
    panels = _m(addon, "panels.volume")
    ctx = bpy.context
    _objects(count)
    S.select(bpy.data.objects["O00000"])
    none = _median_ms(lambda: ops.poll(ctx))
    assert not ops.poll(ctx)
    vol = _m(addon, "addon.products.volume_sh.object").add(bpy.context)
    bpy.context.view_layer.update()
    S.select(bpy.data.objects["O00000"])
    on_mesh = _median_ms(lambda: ops.poll(ctx))
    assert ops.poll(ctx)
    S.select(vol)
    draw = _median_ms(lambda: panels.PRT_PT_view3d_volume.draw(types.SimpleNamespace(layout=_Layout()), ctx))
    return none, on_mesh, draw


def test_volume_poll_and_panel_do_not_scan_the_objects(addon, clean_scene):
    small = _volume_costs(addon, 10)
    big = _volume_costs(addon, 3000)
    print(f"\npoll (no volume, mesh active), panel draw (volume active): 10 objects "
          f"{[round(v, 4) for v in small]}, 3000 objects {[round(v, 4) for v in big]} ms")
    for a, b in zip(small, big):
        assert b < 0.5 and b < 3 * a + 0.05, (small, big)


class _Layout:
    def __getattr__(self, name):
        return None

    def __setattr__(self, name, value):
        object.__setattr__(self, name, value)

    def _sub(self, *a, **k):
        return _Layout()

    column = row = box = split = _sub

    def prop(self, *a, **k):
        pass

    def label(self, *a, **k):
        pass

    def progress(self, *a, **k):
        pass

    def operator(self, idname, **k):
        mod, op = idname.split(".")
        getattr(getattr(bpy.ops, mod), op).poll()
        return types.SimpleNamespace()


def test_prepare_says_what_it_does_and_cancels_at_once(addon, clean_scene, monkeypatch):
    scene_mod = _m(addon, "core.scene")
    runner = _m(addon, "addon.products.ldprt.runner")
    real = scene_mod.RayEngine

    def slow_engine(*a, **k):
        time.sleep(1.5)
        return real(*a, **k)

    monkeypatch.setattr(scene_mod, "RayEngine", slow_engine)
    S.sphere_over_plane()
    job = runner.TransferRunner(bpy.context, settings=runner.settings_from_scene(clean_scene, samples=8))
    stages, t0 = [], time.perf_counter()
    while True:
        p = job.step()
        stages.append(p.stage)
        if "ray tracer" in p.stage:
            break
        assert time.perf_counter() - t0 < 10, stages
    longest = 0.0
    for _ in range(3):                          # the driver stays live while the build runs
        t = time.perf_counter()
        p = job.step()
        longest = max(longest, time.perf_counter() - t)
        assert p.stage.startswith("prepare: "), p.stage
    assert "ray tracer" in job.status_text(), job.status_text()
    t = time.perf_counter()
    job.cancel()
    dt = time.perf_counter() - t
    print(f"\nstages {stages[-3:]}; longest step while preparing {1e3 * longest:.0f} ms, cancel {1e3 * dt:.0f} ms")
    assert longest < 0.3 and dt < 0.3
    assert job.cancelled and job.bake.result is None
    assert job.step() is None


def test_prepare_then_bake_completes(addon, clean_scene):
    runner = _m(addon, "addon.products.ldprt.runner")
    plane, sphere = S.sphere_over_plane()
    job = runner.TransferRunner(bpy.context, settings=runner.settings_from_scene(clean_scene, samples=8))
    assert job.run_blocking()
    assert sorted(job.finish()) == ["Plane", "Sphere"]
