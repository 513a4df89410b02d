"""Panels draw without errors (background mode never calls draw(): use a checking layout)."""
import importlib
import json
import types

import bpy
import pytest

import scenes as S


class CheckingLayout:
    """Stands in for UILayout: checks property names and operator ids, records labels."""

    def __init__(self, log):
        self.log = log

    def __getattr__(self, name):  # use_property_split, active, enabled, scale_y, ...
        return None

    def __setattr__(self, name, value):
        object.__setattr__(self, name, value)

    def _sub(self, *a, **k):
        return CheckingLayout(self.log)

    column = row = box = split = _sub

    def prop(self, data, name, **k):
        assert name in data.bl_rna.properties, f"no property {name!r} on {data}"
        self.log.append(("prop", name))

    def operator(self, idname, **k):
        mod, op = idname.split(".")
        assert op in dir(getattr(bpy.ops, mod)), f"no operator {idname}"
        self.log.append(("operator", idname))

    def label(self, text="", **k):
        self.log.append(("label", text))

    def progress(self, factor=0.0, type="BAR", text=""):
        self.log.append(("progress", factor, text))


def _draw_all(addon, context):
    log = []
    panels = importlib.import_module(addon.__name__ + ".panels")
    for cls in panels.classes:
        if hasattr(cls, "poll") and not cls.poll(context):
            continue
        fake = types.SimpleNamespace(layout=CheckingLayout(log))
        cls.draw(fake, context)
    return log


def test_panels_draw(clean_scene, addon):
    plane = S.add_grid(subdivisions=2)
    S.select(plane)
    log = _draw_all(addon, bpy.context)
    assert ("operator", "prt.bake_transfer") in log and ("label", "Not baked") in log
    clean_scene.prt.samples = 4
    assert bpy.ops.prt.bake_transfer() == {"FINISHED"}
    log = _draw_all(addon, bpy.context)
    assert any(k == "label" and "Baked: order 3" in t for k, t, *_ in log)
    plane.modifiers.new("Sub", "SUBSURF")
    bpy.context.view_layer.update()
    log = _draw_all(addon, bpy.context)
    assert ("label", "Bake is stale: re-bake") in log
    bpy.context.window_manager.prt_progress.running = True
    try:
        log = _draw_all(addon, bpy.context)
        assert any(k == "progress" for k, *_ in log)
    finally:
        bpy.context.window_manager.prt_progress.running = False


def test_object_status_shows_every_product_baked_on_the_object(clean_scene, addon):
    """A texel-baked mesh is not "Not baked" in the panels; a vertex and a texel bake on one
    object both show, each with its own stale warning."""
    bpy.ops.mesh.primitive_plane_add(size=4)
    plane = bpy.context.object
    S.select(plane)
    clean_scene.prt.samples = 4
    assert bpy.ops.prt.bake_texels(resolution=8, margin=0) == {"FINISHED"}
    log = _draw_all(addon, bpy.context)
    labels = [t for k, t, *_ in log if k == "label"]
    assert not any(t == "Not baked" for t in labels), labels
    assert any(t.startswith("Baked: 8×8 texels") for t in labels), labels
    assert bpy.ops.prt.bake_transfer() == {"FINISHED"}
    labels = [t for k, t, *_ in _draw_all(addon, bpy.context) if k == "label"]
    assert any(t.startswith("Baked: order") for t in labels) and any(t.startswith("Baked: 8×8 texels") for t in labels)
    plane.modifiers.new("Sub", "SUBSURF")        # the vertex bake goes stale
    plane.data.uv_layers[0].name = "Renamed"     # and the texel bake (its UV map is gone)
    bpy.context.view_layer.update()
    labels = [t for k, t, *_ in _draw_all(addon, bpy.context) if k == "label"]
    assert "Bake is stale: re-bake" in labels
    assert any(t.endswith("is stale: re-bake") and t != "Bake is stale: re-bake" for t in labels), labels
    assert any("the UV map 'UVMap' the bake used is gone" in t for t in labels), labels


def _mod(addon, name):
    return importlib.import_module(f"{addon.__name__}.{name}")


def _labels(log):
    return [t for k, t, *_ in log if k == "label"]


# ---------------------------------------------------------------- issue 7 item 10
def test_bake_by_name_from_a_script_with_nothing_selected(clean_scene, addon):
    plane = S.add_grid(subdivisions=2)
    S.select()                                      # nothing selected, no active object
    clean_scene.prt.samples = 4
    assert bpy.ops.prt.bake_transfer.poll()
    assert bpy.ops.prt.bake_transfer(objects=plane.name) == {"FINISHED"}
    assert _mod(addon, "addon.products").is_baked(plane)
    # Nothing selected and nothing named: a clear error from the operator (not a grey button).
    with pytest.raises(RuntimeError, match="Nothing to bake"):
        bpy.ops.prt.bake_transfer()
    assert any("Nothing selected" in t for t in _labels(_draw_all(addon, bpy.context)))


# ---------------------------------------------------------------- issue 7 item 15
def test_polls_ask_scene_level_facts(clean_scene, addon):
    """The polls drawn on every redraw read cached scene-level facts: no object is looked at
    on a redraw once the scene was scanned (timings: bench/bench_handlers.py)."""
    state = _mod(addon, "addon.scene_state")
    products = _mod(addon, "addon.products")
    objs = [S.add_grid(f"G{i}", subdivisions=1, location=(2.0 * i, 0, 0)) for i in range(6)]
    S.select(objs[0])
    bpy.context.view_layer.update()
    assert not bpy.ops.prt.setup_preview.poll() and not bpy.ops.prt.export_bake.poll()
    assert not bpy.ops.prt.remove_preview.poll() and not bpy.ops.prt.fit_ldprt.poll()
    scans = state.stats["scans"]
    for _ in range(5):
        _draw_all(addon, bpy.context)
        bpy.ops.prt.setup_preview.poll()
    assert state.stats["scans"] == scans                  # no rescans on redraw
    # A bake (here written the way the bake writes, then one depsgraph update) is seen at once ...
    P = importlib.import_module("preview_scenes")
    T = P.linear_transfer(3)
    P.write_bake(addon, objs[3], P.eval_linear(T, P.positions(objs[3].data)[:, :2]))
    bpy.context.view_layer.update()
    assert bpy.ops.prt.setup_preview.poll() and bpy.ops.prt.export_bake.poll() and bpy.ops.prt.fit_ldprt.poll()
    assert state.stats["scans"] == scans                  # ... from the update, without a scan
    assert bpy.ops.prt.setup_preview(scope="ALL") == {"FINISHED"}
    assert bpy.ops.prt.remove_preview.poll()
    # ... and so is a clear.
    S.select(objs[3])
    assert bpy.ops.prt.clear() == {"FINISHED"}
    assert not products.is_baked(objs[3])
    assert not bpy.ops.prt.export_bake.poll()
    # Objects added or removed: one scan at the next question.
    bpy.data.objects.remove(objs[5])
    bpy.context.view_layer.update()
    assert not bpy.ops.prt.setup_preview.poll()


# ---------------------------------------------------------------- small things
def test_bake_report_in_the_panel_and_summarised_names(clean_scene, addon):
    objs = [S.add_grid(f"Tile{i}", size=1.0, subdivisions=1, location=(1.5 * i, 0, 0)) for i in range(8)]
    S.select(*objs)
    clean_scene.prt.samples = 4
    assert bpy.ops.prt.bake_transfer() == {"FINISHED"}
    rep = json.loads(bpy.context.window_manager.prt_progress.report)
    assert rep["objects"] == 8 and rep["vertices"] == 8 * 4 and rep["rays"] > 0 and rep["seconds"] > 0
    assert rep["backend"] in ("Embree", "NumPy") and rep["names"].endswith("and 4 more")
    labels = _labels(_draw_all(addon, bpy.context))
    assert any(t.startswith("Last bake: 8 object(s), 32 vertices") for t in labels)
    assert any("M rays/s" in t for t in labels)
    bt = _mod(addon, "operators.bake_transfer")
    assert "slow NumPy ray tracer" in bt.SLOW_BACKEND


def test_settings_say_what_is_stored(clean_scene, addon):
    common = _mod(addon, "panels.common")
    assert common.storage_text(3) == ("9 SH coefficients × 3 colours = 27 values per vertex",
                                      "stored in 9 colour attributes of 4 values each")
    assert common.storage_text(4)[1] == "stored in 12 colour attributes of 4 values each"
    labels = _labels(_draw_all(addon, bpy.context))
    assert common.storage_text(clean_scene.prt.order)[0] in labels
    # Interreflected takes one bounce by default (the one rule: core.transfer's validate()).
    clean_scene.prt.mode = "INTERREFLECTED"
    assert clean_scene.prt.bounces == 1
    assert _mod(addon, "addon.runner").settings_problem(clean_scene, _mod(addon, "addon.products").get("sh_transfer")) == ""
    props = clean_scene.prt.bl_rna.properties
    assert "shadows" in props["mode"].description.lower() and "hemisphere" in props["sampling"].description
    assert "command line" not in props["mode"].description
    mix = clean_scene.prt_preview.bl_rna.properties["mix"]
    assert mix.name == "Preview Blend" and "original material" in mix.description


def test_lighting_warnings_are_a_list_of_wrapped_lines(clean_scene, addon):
    ui = _mod(addon, "addon.preview.ui")
    clean_scene.prt_light.notes = "\n".join(["first warning " * 8, "second", "third"])
    log = []
    ctx = types.SimpleNamespace(scene=clean_scene, object=None)
    ui.draw_ui(CheckingLayout(log), ctx)
    labels = _labels(log)
    assert "3 lighting warnings:" in labels
    first = [t for t in labels if t.startswith("first warning")]
    assert first and all(len(t) <= ui.WRAP for t in labels if "warning" in t)
    assert "second" in labels and "third" in labels


def test_export_is_in_file_export(addon):
    ops = _mod(addon, "operators")
    assert ops.menu_export in bpy.types.TOPBAR_MT_file_export._dyn_ui_initialize()
    log = []
    ops.menu_export(types.SimpleNamespace(layout=CheckingLayout(log)), bpy.context)
    assert ("operator", "prt.export_bake") in log and ("operator", "prt.export_without_prt") in log


def test_adjust_last_operation_does_not_retrace_for_ldprt_lobes(clean_scene, addon):
    """A redo whose inputs did not change reuses the previous run's rays (only the LDPRT fit
    runs again); a change that matters (another object) traces again."""
    runner = _mod(addon, "addon.runner")
    bt = _mod(addon, "operators.bake_transfer")
    plane = S.add_grid(subdivisions=3)
    S.select(plane)
    clean_scene.prt.samples = 4
    assert bpy.ops.prt.bake_transfer() == {"FINISHED"}
    first = runner.last_finished(_mod(addon, "addon.products.ldprt.runner").TransferRunner(bpy.context).trace_key())
    assert first is not None
    redo = types.SimpleNamespace(options=types.SimpleNamespace(is_repeat=True), objects="", ldprt_lobes=1,
                                 _receivers=lambda: None)
    r = bt.PRT_OT_bake_transfer.make_runner(redo, bpy.context)
    assert r.reused and r.bake is first.bake
    assert r.run_blocking() and r.done and r.fit_job is not None and r.fit_job.result is not None
    # Not a redo (or other inputs): a new trace.
    fresh = types.SimpleNamespace(options=types.SimpleNamespace(is_repeat=False), objects="", ldprt_lobes=0,
                                  _receivers=lambda: None)
    assert not bt.PRT_OT_bake_transfer.make_runner(fresh, bpy.context).reused
    plane.location.x += 1.0
    bpy.context.view_layer.update()
    assert not bt.PRT_OT_bake_transfer.make_runner(redo, bpy.context).reused
