"""Blender-side cost of PRT Baker on big scenes: the live-update handler and the panels.

    .venv/bin/python bench/bench_handlers.py [--objects 400] [--panel-objects 3000]
                                             [--steps 12] [--json OUT]

Runs the add-on from this checkout through the ``bpy`` module (no Blender binary, no GPU:
only Python-side costs are measured, not shader compilation or drawing).

1. **Handler** (issue 7 item 14): ``--objects`` grids with an order-3 bake, each previewed
   with shader nodes, under an environment image with a Mapping node, plus one unrelated
   object. Each step changes one thing and runs the depsgraph update twice (the second
   flushes what the handler itself tagged, as the next event-loop iteration would):

   - *world rotation step*: the Mapping node's Z rotation (every preview must follow);
   - *unrelated edit*: moves an object that has no preview;
   - *one object rotated*: rotates one previewed object.

   The same steps run with the add-on's handlers taken out of ``bpy.app.handlers`` (the
   baseline, interleaved with the measured runs in the same process); the figure that
   counts is the difference (median of ``--steps`` steps). Goals: ≤ 50 ms per world-rotation
   step with 400 objects, ≤ 2 ms overhead on an unrelated edit.
2. **Panels** (item 15): ``--panel-objects`` mesh objects, nothing baked, one selected. A
   "redraw" is what Blender runs for the PRT sidebar tab: every panel's ``poll()`` and the
   ``draw()`` of the open ones (panels closed by default are closed, as in a new file; also
   reported with every panel open) plus the ``poll()`` of every operator button drawn
   (Blender greys buttons out with it). Goal ≤ 1 ms. The Properties editor's PRT panels are
   reported too. Then an unrelated edit in that scene (no previews): the handlers' overhead
   must not grow with the object count either.
"""
from __future__ import annotations

import argparse
import importlib
import json
import math
import os
import pathlib
import statistics
import sys
import tempfile
import time
import types

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
REPO_MODULE = "prt_bench"
ADDON_MODULE = f"bl_ext.{REPO_MODULE}.prt_baker"


def enable_addon():
    """Enable the add-on from this checkout as an extension (like tests/blender/conftest.py)."""
    import addon_utils
    import bpy

    repo_dir = tempfile.mkdtemp(prefix="prt_bench_repo_")
    os.symlink(ROOT, os.path.join(repo_dir, "prt_baker"))
    repos = bpy.context.preferences.extensions.repos
    if REPO_MODULE not in {r.module for r in repos}:
        repos.new(name=REPO_MODULE, module=REPO_MODULE, custom_directory=repo_dir, source="USER")

    def _raise(ex):
        raise ex

    mod = addon_utils.enable(ADDON_MODULE, default_set=True, handle_error=_raise)
    if mod is None:
        raise RuntimeError(f"could not enable {ADDON_MODULE}")
    return mod


def sub(addon, name):
    return importlib.import_module(f"{addon.__name__}.{name}")


# ---------------------------------------------------------------- scenes
def grid_mesh(name, n=5, size=1.0):
    import bpy

    t = np.linspace(-size / 2, size / 2, n)
    xx, yy = np.meshgrid(t, t, indexing="ij")
    verts = np.stack([xx.ravel(), yy.ravel(), np.zeros(n * n)], 1)
    faces = [(i * n + j, (i + 1) * n + j, (i + 1) * n + j + 1, i * n + j + 1)
             for i in range(n - 1) for j in range(n - 1)]
    me = bpy.data.meshes.new(name)
    me.from_pydata(verts.tolist(), [], faces)
    me.update()
    return me


def synthetic_transfer(v, order, rng):
    """A positive, diffuse-looking (V, n², 3) transfer (its values do not matter here)."""
    n2 = order * order
    t = rng.normal(0.0, 0.02, (v, n2, 3)).astype(np.float32)
    t[:, 0, :] = 0.25
    return t


def write_bake(addon, obj, transfer):
    writer = sub(addon, "addon.products").get("sh_transfer").writer
    v = transfer.shape[0]
    pos = np.empty(v * 3, np.float32)
    obj.data.attributes["position"].data.foreach_get("vector", pos)
    inp = types.SimpleNamespace(vertex_count=v, topology_hash="bench", local_positions=pos.reshape(v, 3),
                                faces=None, store_on_mesh=True)
    order = int(round(math.sqrt(transfer.shape[1])))
    writer.write(obj, inp, transfer, {"order": order, "mode": "shadowed", "samples": 1, "bounces": 0,
                                      "seed": 0})


def hdri_world(scene):
    import bpy

    world = bpy.data.worlds.new("Bench World")
    scene.world = world
    nt = world.node_tree
    nt.nodes.clear()
    out = nt.nodes.new("ShaderNodeOutputWorld")
    bg = nt.nodes.new("ShaderNodeBackground")
    env = nt.nodes.new("ShaderNodeTexEnvironment")
    path = os.path.join(bpy.utils.system_resource("DATAFILES", path="studiolights/world"), "forest.exr")
    env.image = bpy.data.images.load(path, check_existing=True)
    mapping = nt.nodes.new("ShaderNodeMapping")
    tc = nt.nodes.new("ShaderNodeTexCoord")
    nt.links.new(tc.outputs["Generated"], mapping.inputs["Vector"])
    nt.links.new(mapping.outputs["Vector"], env.inputs["Vector"])
    nt.links.new(env.outputs["Color"], bg.inputs["Color"])
    nt.links.new(bg.outputs["Background"], out.inputs["Surface"])
    return mapping


def preview_scene(addon, count, order=3, seed=0):
    """``count`` previewed grids + one unrelated empty. Returns (mapping node, empty, objects)."""
    import bpy

    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    mapping = hdri_world(scene)
    rng = np.random.default_rng(seed)
    side = int(math.ceil(math.sqrt(count)))
    objs = []
    for i in range(count):
        me = grid_mesh(f"G{i:04d}")
        obj = bpy.data.objects.new(f"G{i:04d}", me)
        obj.location = (1.5 * (i % side), 1.5 * (i // side), 0.0)
        obj.rotation_euler = tuple(rng.uniform(-math.pi, math.pi, 3))
        scene.collection.objects.link(obj)
        write_bake(addon, obj, synthetic_transfer(len(me.vertices), order, rng))
        objs.append(obj)
    empty = bpy.data.objects.new("Unrelated", None)
    scene.collection.objects.link(empty)
    bpy.context.view_layer.update()
    res = bpy.ops.prt.setup_preview(scope="ALL")
    if "FINISHED" not in res:
        raise RuntimeError(f"setup_preview: {res}")
    methods = {o.prt_preview.method for o in objs}
    if methods != {"NODES"}:
        raise RuntimeError(f"expected shader-node previews, got {methods}")
    bpy.context.view_layer.update()
    return mapping, empty, objs


# ---------------------------------------------------------------- handler steps
def _handler_functions(addon):
    """Every function of the add-on in ``bpy.app.handlers`` (the surface previews' handlers and
    any other module's, e.g. the probe-lit previews'), as ``(list, function)``."""
    import bpy

    out = []
    for name in dir(bpy.app.handlers):
        lst = getattr(bpy.app.handlers, name)
        if not isinstance(lst, list):
            continue
        for fn in lst:
            if getattr(fn, "__module__", "").startswith(addon.__name__):
                out.append((lst, fn))
    return out


class HandlersOff:
    """Take the add-on's handlers out of ``bpy.app.handlers`` for a while (the baseline)."""

    def __init__(self, addon):
        self.pairs = _handler_functions(addon)

    def __enter__(self):
        for lst, fn in self.pairs:
            while fn in lst:
                lst.remove(fn)

    def __exit__(self, *exc):
        for lst, fn in self.pairs:
            if fn not in lst:
                lst.append(fn)


def time_step(change):
    import bpy

    vl = bpy.context.view_layer
    change()
    t = time.perf_counter()
    vl.update()
    vl.update()  # what the handler tagged (the next event-loop iteration in the UI)
    return time.perf_counter() - t


def handler_bench(addon, count, steps):
    import bpy

    mapping, empty, objs = preview_scene(addon, count)
    rot = mapping.inputs["Rotation"]
    state = {"z": 0.0, "x": 0.0, "r": 0.0}

    def world_step():
        state["z"] += 0.013
        rot.default_value = (0.0, 0.0, state["z"])

    def unrelated_step():
        state["x"] += 0.01
        empty.location = (state["x"], 0.0, 0.0)

    def object_step():
        state["r"] += 0.02
        objs[len(objs) // 2].rotation_euler[2] = state["r"]

    handlers = sub(addon, "addon.handlers")
    out = {}
    for name, fn in (("world_rotation_step", world_step), ("unrelated_edit", unrelated_step),
                     ("one_object_rotated", object_step)):
        on, off = [], []
        time_step(fn)                       # warm-up (memo fill, first projection)
        for _ in range(steps):
            on.append(time_step(fn))
            with HandlersOff(addon):
                off.append(time_step(fn))
        med_on, med_off = statistics.median(on), statistics.median(off)
        out[name] = {"with_addon_ms": round(1e3 * med_on, 3), "without_handlers_ms": round(1e3 * med_off, 3),
                     "overhead_ms": round(1e3 * (med_on - med_off), 3),
                     "with_addon_best_ms": round(1e3 * min(on), 3), "without_best_ms": round(1e3 * min(off), 3)}
    # The world step really reaches the previews (not a no-op measured fast).
    lighting = sub(addon, "addon.lighting")
    world_step()
    bpy.context.view_layer.update()
    out["check"] = {"lighting_source": bpy.context.scene.prt_light.source,
                    "previews": sum(1 for o in objs if o.prt_preview.active),
                    "stats": dict(handlers.stats),
                    "handler_functions": sorted(f"{fn.__module__.rsplit('.', 1)[-1]}.{fn.__name__}"
                                                for _l, fn in _handler_functions(addon)),
                    "lighting_order": lighting.MAX_ORDER}
    return out


# ---------------------------------------------------------------- panels
class TimingLayout:
    """Stands in for UILayout; ``operator()`` runs the operator's poll like Blender does."""

    def __init__(self, ops, context, counter):
        self._ops, self._context, self._counter = ops, context, counter

    def __getattr__(self, name):
        return None

    def __setattr__(self, name, value):
        object.__setattr__(self, name, value)

    def _sub(self, *a, **k):
        return TimingLayout(self._ops, self._context, self._counter)

    column = row = box = split = grid_flow = column_flow = _sub

    def prop(self, *a, **k):
        pass

    def label(self, *a, **k):
        pass

    def separator(self, *a, **k):
        pass

    def progress(self, *a, **k):
        pass

    def template_list(self, *a, **k):
        pass

    def operator(self, idname, **k):
        cls = self._ops.get(idname)
        if cls is not None and hasattr(cls, "poll"):
            cls.poll(self._context)
        self._counter["operators"] += 1
        return types.SimpleNamespace()

    def operator_menu_enum(self, idname, prop, **k):
        self.operator(idname)

    def menu(self, *a, **k):
        pass


def _operator_classes(addon):
    ops = sub(addon, "operators")
    return {c.bl_idname: c for c in ops.classes}


def _panel_classes(addon):
    return list(sub(addon, "panels").classes)


def redraw(addon, context, space, ops, counter, open_all=False):
    """One redraw of the add-on's panels in ``space``: polls, then draws of the open panels
    (``DEFAULT_CLOSED`` ones are closed unless ``open_all``: Blender draws only their header)."""
    for cls in _panel_classes(addon):
        if cls.bl_space_type != space:
            continue
        if hasattr(cls, "poll") and not cls.poll(context):
            continue
        if "DEFAULT_CLOSED" in getattr(cls, "bl_options", set()) and not open_all:
            continue
        fake = types.SimpleNamespace(layout=TimingLayout(ops, context, counter))
        cls.draw(fake, context)


def panel_bench(addon, count, repeats=30):
    import bpy

    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    me = grid_mesh("Shared", n=3)
    objs = []
    for i in range(count):
        obj = bpy.data.objects.new(f"O{i:05d}", me if i % 2 else me.copy())
        obj.location = (i % 60, i // 60, 0.0)
        scene.collection.objects.link(obj)
        objs.append(obj)
    vl = bpy.context.view_layer
    vl.update()
    for o in vl.objects:
        o.select_set(False)
    objs[count // 2].select_set(True)
    vl.objects.active = objs[count // 2]
    ops = _operator_classes(addon)
    out = {}
    for space, open_all in (("VIEW_3D", False), ("VIEW_3D", True), ("PROPERTIES", True)):
        counter = {"operators": 0}
        redraw(addon, bpy.context, space, ops, counter, open_all)       # warm-up
        times = []
        for _ in range(repeats):
            counter["operators"] = 0
            t = time.perf_counter()
            redraw(addon, bpy.context, space, ops, counter, open_all)
            times.append(time.perf_counter() - t)
        name = space if space == "PROPERTIES" or not open_all else space + "_all_open"
        out[name] = {"redraw_ms": round(1e3 * statistics.median(times), 3),
                     "best_ms": round(1e3 * min(times), 3), "operator_buttons": counter["operators"]}
    out["objects"] = count
    state = {"x": 0.0}

    def move():
        state["x"] += 0.01
        objs[0].location = (state["x"], 0.0, 0.0)

    on, off = [], []
    time_step(move)
    for _ in range(12):
        on.append(time_step(move))
        with HandlersOff(addon):
            off.append(time_step(move))
    out["unrelated_edit_no_previews"] = {
        "with_addon_ms": round(1e3 * statistics.median(on), 3),
        "without_handlers_ms": round(1e3 * statistics.median(off), 3),
        "overhead_ms": round(1e3 * (statistics.median(on) - statistics.median(off)), 3)}
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--objects", type=int, default=400)
    ap.add_argument("--panel-objects", type=int, default=3000)
    ap.add_argument("--steps", type=int, default=12)
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    import bpy

    addon = enable_addon()
    report = {"blender": bpy.app.version_string, "objects": a.objects, "steps": a.steps}
    t = time.perf_counter()
    report["handler"] = handler_bench(addon, a.objects, a.steps)
    report["panels"] = panel_bench(addon, a.panel_objects)
    report["wall_s"] = round(time.perf_counter() - t, 1)
    h, p = report["handler"], report["panels"]
    print(f"PRT Baker handler/panel bench (bpy {report['blender']}, {a.objects} previewed objects, "
          f"median of {a.steps} steps; overhead = with the add-on's handlers − without, same run)")
    for name, goal in (("world_rotation_step", 50.0), ("unrelated_edit", 2.0), ("one_object_rotated", None)):
        r = h[name]
        g = f"  goal ≤ {goal:g} ms" if goal else ""
        print(f"  {name:22s} with {r['with_addon_ms']:9.3f} ms  without {r['without_handlers_ms']:8.3f} ms  "
              f"overhead {r['overhead_ms']:9.3f} ms{g}")
    for space in ("VIEW_3D", "VIEW_3D_all_open", "PROPERTIES"):
        r = p[space]
        print(f"  panels {space:16s} redraw {r['redraw_ms']:8.3f} ms ({a.panel_objects} objects, nothing baked, "
              f"{r['operator_buttons']} operator buttons polled)" + ("  goal ≤ 1 ms" if space == "VIEW_3D" else ""))
    r = p["unrelated_edit_no_previews"]
    print(f"  unrelated edit, {a.panel_objects} objects, no previews: with {r['with_addon_ms']:.3f} ms  "
          f"without {r['without_handlers_ms']:.3f} ms  overhead {r['overhead_ms']:.3f} ms")
    print(f"  check: {h['check']}")
    if a.json:
        pathlib.Path(a.json).write_text(json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
