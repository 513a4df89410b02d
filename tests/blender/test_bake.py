"""Operator bake: shadowing in the data, object space, save/reload, undo, re-bake, cancel."""
import json
import os
import signal

import bpy
import numpy as np
import pytest

import scenes as S


@pytest.fixture
def mods(addon):
    import importlib

    base = addon.__name__
    m = {n: importlib.import_module(f"{base}.addon.{n}") for n in ("products", "runner", "extract")}
    m["runner"] = importlib.import_module(f"{base}.addon.products.ldprt.runner")  # transfer (+ LDPRT)
    m["writer"] = m["products"].get("sh_transfer").writer
    m.update({n: importlib.import_module(f"{base}.core.{n}") for n in ("frames", "transfer")})
    return m


def test_bake_two_objects_shadow(clean_scene, mods):
    W = mods["writer"]
    plane, sphere = S.sphere_over_plane()
    S.settings(clean_scene, order=3, samples=48)
    assert bpy.ops.prt.bake_transfer() == {"FINISHED"}
    for obj in (plane, sphere):
        assert S.prt_names(obj.data) == sorted(W.names(3))
        attr = obj.data.attributes["_prt_tr_0"]
        assert (attr.data_type, attr.domain) == ("FLOAT_COLOR", "POINT")
        meta = json.loads(obj["prt_bake"])["sh_transfer"]
        assert obj["prt_bake_order"] == 3
        for key in ("order", "mode", "samples", "bounces", "seed", "convention", "date",
                    "vertex_count", "topology_hash", "object_space"):
            assert key in meta, key
        assert meta["object_space"] is True and meta["storage"] == "mesh"
        assert meta["vertex_count"] == len(obj.data.vertices)
        assert meta["convention"]["condon_shortley_phase"] is True
        assert obj.prt.baked and not obj.prt.stale
    t = W.read_mesh(plane.data)
    assert t.shape == (len(plane.data.vertices), 9, 3) and t.dtype == np.float32
    r = np.linalg.norm(S.positions(plane.data)[:, :2], axis=1)
    under, far = t[r < 0.35, 0, :].mean(), t[r > 1.5, 0, :].mean()
    assert under < 0.8 * far, (under, far)
    # packing: coefficient 4 of red lives in _prt_tr_1.x
    buf = np.empty(len(plane.data.vertices) * 4, np.float32)
    plane.data.attributes["_prt_tr_1"].data.foreach_get("color", buf)
    assert np.allclose(buf.reshape(-1, 4)[:, 0], t[:, 4, 0])
    # the user's colour attributes are not hijacked by the new FLOAT_COLOR attributes
    assert plane.data.color_attributes.default_color_name == ""


def test_object_space_storage(clean_scene, mods):
    """Unshadowed transfer of a rotated+scaled object equals the unrotated one in object space."""
    W = mods["writer"]
    S.settings(clean_scene, order=3, samples=16, mode="UNSHADOWED")
    a = S.add_sphere("A", location=(0, 0, 0), subdivisions=1)
    b = S.add_sphere("B", location=(5, 0, 0), subdivisions=1)
    b.rotation_euler = (0.4, 1.1, -0.7)
    b.scale = (2.0, 2.0, 2.0)
    c = S.add_sphere("C", location=(-5, 0, 0), subdivisions=1)
    c.rotation_euler = (-0.9, 0.2, 2.0)
    c.scale = (-1.5, 1.5, 1.5)                 # mirrored: improper rotation, parity handled
    S.select(a, b, c)
    assert bpy.ops.prt.bake_transfer() == {"FINISHED"}
    ta, tb, tc = W.read_mesh(a.data), W.read_mesh(b.data), W.read_mesh(c.data)
    assert np.abs(ta - tb).max() < 2e-3
    assert np.abs(ta - tc).max() < 2e-3
    # and a world-lit evaluation matches after rotating the light into object space
    rng = np.random.default_rng(1)
    light = rng.normal(size=(9, 3))
    frames = mods["frames"]
    lo = frames.sh_to_frame(light, frames.world_rotation(np.array(b.matrix_world)))
    R_back = frames.world_rotation(np.linalg.inv(np.array(b.matrix_world)))   # object → world frame
    tb_world = mods["transfer"].to_object_space({"transfer": tb}, R_back)["transfer"]
    assert np.allclose(np.einsum("vic,ic->vc", tb, lo), np.einsum("vic,ic->vc", tb_world, light), atol=1e-4)


def test_save_reload_keeps_bake(clean_scene, mods, tmp_path):
    W = mods["writer"]
    plane, sphere = S.sphere_over_plane()
    S.settings(clean_scene, order=4, samples=16)
    assert bpy.ops.prt.bake_transfer() == {"FINISHED"}
    before = W.read_mesh(plane.data)
    meta = plane["prt_bake"]
    path = str(tmp_path / "baked.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)
    plane = bpy.data.objects["Plane"]
    assert plane["prt_bake"] == meta and plane["prt_bake_order"] == 4
    assert len(S.prt_names(plane.data)) == 12
    assert np.array_equal(W.read_mesh(plane.data), before)
    assert plane.prt.baked and not plane.prt.stale


def test_undo_removes_bake(clean_scene, mods):
    plane = S.add_grid(subdivisions=4)
    S.select(plane)
    S.settings(clean_scene, samples=16)
    bpy.ops.ed.undo_push(message="before bake")
    # bpy.ops only pushes undo steps when called with undo=True (3rd positional argument)
    assert bpy.ops.prt.bake_transfer("EXEC_DEFAULT", True) == {"FINISHED"}
    plane = bpy.data.objects["Plane"]
    assert "prt_bake" in plane and S.prt_names(plane.data)
    assert bpy.ops.ed.undo() == {"FINISHED"}          # ONE step removes the whole bake
    plane = bpy.data.objects["Plane"]
    assert "prt_bake" not in plane and S.prt_names(plane.data) == []
    assert bpy.ops.ed.redo() == {"FINISHED"}
    assert "prt_bake" in bpy.data.objects["Plane"]


def test_rebake_replaces_cleanly(clean_scene, mods):
    W = mods["writer"]
    plane = S.add_grid(subdivisions=4)
    S.select(plane)
    S.settings(clean_scene, order=5, samples=8)
    assert bpy.ops.prt.bake_transfer() == {"FINISHED"}
    assert len(S.prt_names(plane.data)) == 3 * 7
    S.settings(clean_scene, order=2, samples=8)
    assert bpy.ops.prt.bake_transfer() == {"FINISHED"}
    assert S.prt_names(plane.data) == sorted(W.names(2))
    assert plane["prt_bake_order"] == 2
    assert bpy.ops.prt.clear() == {"FINISHED"}
    assert S.prt_names(plane.data) == [] and "prt_bake" not in plane and "prt_bake_order" not in plane


def test_cancelled_bake_changes_nothing(clean_scene, mods, addon):
    W, runner = mods["writer"], mods["runner"]
    plane, sphere = S.sphere_over_plane()
    S.settings(clean_scene, order=3, samples=16)
    assert bpy.ops.prt.bake_transfer() == {"FINISHED"}
    old = W.read_mesh(plane.data)
    old_meta = plane["prt_bake"]
    settings = runner.settings_from_scene(clean_scene, order=4, samples=32)
    settings["chunk_rays"] = 512  # many chunks
    job = runner.TransferRunner(bpy.context, settings=settings)
    assert job.step() is not None and not job.done
    job.cancel()
    assert job.step() is None and job.bake.result is None
    with pytest.raises(RuntimeError):
        job.finish()
    assert plane["prt_bake"] == old_meta
    assert np.array_equal(W.read_mesh(plane.data), old)
    assert len(S.prt_names(plane.data)) == 9


def test_blocking_driver_sigint_cancels(clean_scene, mods):
    runner = mods["runner"]
    plane = S.add_grid(subdivisions=6)
    S.select(plane)
    settings = runner.settings_from_scene(clean_scene, samples=16)
    settings["chunk_rays"] = 256
    job = runner.TransferRunner(bpy.context, settings=settings)
    step = job.step

    def step_then_interrupt():
        p = step()
        os.kill(os.getpid(), signal.SIGINT)
        return p

    job.step = step_then_interrupt
    assert job.run_blocking() is False
    assert job.cancelled and job.bake.result is None
    assert "prt_bake" not in plane and S.prt_names(plane.data) == []
    assert signal.getsignal(signal.SIGINT) is not None  # handler restored


def test_roles(clean_scene, mods):
    W, extract = mods["writer"], mods["extract"]
    plane, sphere = S.sphere_over_plane()
    S.select(plane)
    S.settings(clean_scene, samples=32)
    roles = dict((o.name, r) for o, r in extract.resolve_roles(bpy.context.view_layer))
    assert roles == {"Plane": "receiver", "Sphere": "reflector"}
    assert bpy.ops.prt.bake_transfer() == {"FINISHED"}
    assert "prt_bake" not in sphere and S.prt_names(sphere.data) == []
    shadowed = W.read_mesh(plane.data)[:, 0, 0]
    sphere.prt.role = "IGNORE"
    assert bpy.ops.prt.bake_transfer() == {"FINISHED"}
    ignored = W.read_mesh(plane.data)[:, 0, 0]
    sphere.prt.role = "AUTO"
    sphere.hide_render = True                   # objects that do not render are ignored
    assert bpy.ops.prt.bake_transfer() == {"FINISHED"}
    hidden = W.read_mesh(plane.data)[:, 0, 0]
    assert ignored.min() > shadowed.min() + 0.02
    assert np.allclose(hidden, ignored)
    sphere.hide_render = False
    sphere.prt.role = "RECEIVER"                # explicit receiver, not selected
    assert bpy.ops.prt.bake_transfer() == {"FINISHED"}
    assert "prt_bake" in sphere


def test_albedo_from_material(clean_scene, mods):
    extract = mods["extract"]
    plane = S.add_grid(subdivisions=2)
    dg = bpy.context.evaluated_depsgraph_get
    from importlib import import_module

    log = import_module(mods["runner"].__name__.split(".addon.")[0] + ".core.log").Log()

    def albedo():
        ev = plane.evaluated_get(dg())
        return extract.vertex_albedo(ev, ev.data, log)

    # no material: Blender's default grey
    assert np.allclose(albedo(), 0.8)
    mat = bpy.data.materials.new("Red")
    if bpy.app.version < (5, 0):
        mat.use_nodes = True
    plane.data.materials.append(mat)
    bsdf = mat.node_tree.nodes["Principled BSDF"]
    bsdf.inputs["Base Color"].default_value = (0.5, 0.1, 0.0, 1.0)
    assert np.allclose(albedo(), [0.5, 0.1, 0.0], atol=1e-6)
    # colour attribute feeding base colour
    col = plane.data.color_attributes.new("Paint", "FLOAT_COLOR", "POINT")
    col.data.foreach_set("color", np.tile([0.2, 0.4, 0.6, 1.0], len(plane.data.vertices)).astype(np.float32))
    node = mat.node_tree.nodes.new("ShaderNodeVertexColor")
    node.layer_name = "Paint"
    mat.node_tree.links.new(node.outputs["Color"], bsdf.inputs["Base Color"])
    assert np.allclose(albedo(), [0.2, 0.4, 0.6], atol=1e-6)
    # image texture (sRGB byte image → linear)
    img = bpy.data.images.new("Tex", 4, 4, alpha=False)
    img.pixels.foreach_set(np.tile([0.5, 0.5, 0.5, 1.0], 16).astype(np.float32))
    tex = mat.node_tree.nodes.new("ShaderNodeTexImage")
    tex.image = img
    mat.node_tree.links.new(tex.outputs["Color"], bsdf.inputs["Base Color"])
    assert np.allclose(albedo(), extract.srgb_to_linear(0.5), atol=2e-3)
    # unsupported source: constant + a clear warning
    mat.node_tree.nodes.new("ShaderNodeTexNoise")
    noise = mat.node_tree.nodes["Noise Texture"]
    mat.node_tree.links.new(noise.outputs["Color"], bsdf.inputs["Base Color"])
    n_warn = len(log.warnings())
    assert np.allclose(albedo(), 0.8)
    assert len(log.warnings()) == n_warn + 1 and "Noise Texture" in log.warnings()[-1]


def test_albedo_tints_transfer(clean_scene, mods):
    W = mods["writer"]
    plane = S.add_grid(subdivisions=3)
    mat = bpy.data.materials.new("Green")
    if bpy.app.version < (5, 0):
        mat.use_nodes = True
    mat.node_tree.nodes["Principled BSDF"].inputs["Base Color"].default_value = (0.1, 0.9, 0.3, 1.0)
    plane.data.materials.append(mat)
    S.select(plane)
    S.settings(clean_scene, samples=8)
    assert bpy.ops.prt.bake_transfer() == {"FINISHED"}
    dc = W.read_mesh(plane.data)[:, 0, :].mean(axis=0)
    assert np.allclose(dc / dc[1], [0.1 / 0.9, 1.0, 0.3 / 0.9], atol=1e-4)
