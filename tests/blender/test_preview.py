"""``prt.setup_preview`` / ``prt.remove_preview`` and the update handler (no rendering here).

The shader-node preview reads the world-frame lighting from a shared image and rotates it in
the shader with the drawn object's matrix; what a preview group shows at a vertex is computed
here with a numpy interpreter of its nodes (``shader_eval``) and compared with the CPU relight
of the stored transfer in that frame (the renders are in ``test_preview_render.py``).
"""
import json
import math

import bpy
import numpy as np
import pytest

import preview_scenes as S
import shader_eval as SE


def _expected(addon, scene, obj, order):
    """The lighting in the frame of ``obj`` (an object or a 4×4 matrix), ``(n², 3)``."""
    lighting = S.mod(addon, "lighting")
    frames = S.mod(addon, "core.frames")
    mw = np.array(getattr(obj, "matrix_world", obj), dtype=np.float64)
    return frames.sh_to_frame(lighting.stored(scene, order), frames.world_rotation(mw))


def _vertex_attributes(addon, obj, v):
    W = S.writer(addon)
    out = {}
    for name in W.names(obj.prt_preview.order):
        a = obj.data.attributes[name]
        buf = np.empty(len(obj.data.vertices) * 4, np.float32)
        a.data.foreach_get("color", buf)
        out[name] = buf.reshape(-1, 4)[v]
    return out


def _shading(addon, scene, obj, matrix=None, vertices=None):
    """``(shown, wanted)`` (len(vertices), 3): the preview group's output at those vertices
    when drawn with ``matrix`` (default: the object's own), and the CPU relight of the stored
    transfer with the scene lighting rotated into that frame."""
    relight = S.mod(addon, "core.relight")
    order = obj.prt_preview.order
    ng = _material(obj).node_tree.nodes["PRT Preview"].node_tree
    M = np.array(obj.matrix_world if matrix is None else matrix, dtype=np.float64)
    T = S.writer(addon).read_mesh(obj.data)
    vertices = vertices or (0, len(T) // 2, len(T) - 1)
    L = _expected(addon, scene, M, order)
    shown = np.array([SE.evaluate_group(ng, SE.Point(_vertex_attributes(addon, obj, v), M)) for v in vertices])
    wanted = relight.exit_radiance(T[list(vertices)], L)
    return shown, wanted


def _assert_shading(addon, scene, obj, matrix=None):
    shown, wanted = _shading(addon, scene, obj, matrix)
    assert np.abs(wanted).max() > 1e-2
    np.testing.assert_allclose(shown, wanted, atol=1e-5)
    return shown


def _image_values(addon):
    return S.mod(addon, "preview.sh_image").read()


_M = {}


@pytest.fixture(autouse=True)
def _mods(addon):
    _M["preview"] = S.mod(addon, "preview.objects")
    _M["handlers"] = S.mod(addon, "handlers")


def _material(obj):
    mats = _M["preview"].preview_materials(obj)
    assert len(mats) == 1
    return mats[0]


def _lit_scene(addon, scene, order=3, rotation_z=25.0):
    obj, T = S.baked_grid(addon, order, rotation=(0.0, 0.0, math.radians(rotation_z)))
    _world, mapping, bg = S.hdri_world(scene, "city.exr", rotation=(0.1, 0.2, 0.3))
    sun = S.add_sun(rotation=(0.5, 0.2, 0.0))
    return obj, mapping, bg, sun


def test_setup_builds_shared_group_and_per_object_materials(addon, clean_scene):
    preview = _M["preview"]
    a, _ = S.baked_grid(addon, 3, name="A")
    b, _ = S.baked_grid(addon, 3, name="B", location=(4, 0, 0), rotation=(0.3, 0, 0))
    S.color_world(clean_scene, (0.3, 0.3, 0.3))
    assert bpy.ops.prt.setup_preview(scope="ALL") == {"FINISHED"}
    groups = [g for g in bpy.data.node_groups if g.name.startswith("PRT Preview (order")]
    assert [g.name for g in groups] == ["PRT Preview (order 3)"]
    ma, mb = _material(a), _material(b)
    assert ma is not mb and ma.node_tree.nodes["PRT Preview"].node_tree is groups[0]
    # The group reads the transfer with Geometry Attribute nodes.
    names = sorted(n.attribute_name for n in groups[0].nodes if n.bl_idname == "ShaderNodeAttribute")
    assert names == sorted(S.writer(addon).names(3))
    assert all(n.attribute_type == "GEOMETRY" for n in groups[0].nodes if n.bl_idname == "ShaderNodeAttribute")
    # No per-material lighting: the group reads the shared world-frame image ...
    assert not ma.node_tree.nodes["PRT Preview"].inputs
    rotation = S.mod(addon, "preview.rotation")
    lighting = S.mod(addon, "lighting")
    np.testing.assert_allclose(_image_values(addon)[:, :3],
                               rotation.shader_values(lighting.stored(clean_scene), 4), atol=1e-6)
    # ... and each object is shaded with the lighting in its own frame.
    _assert_shading(addon, clean_scene, a)
    _assert_shading(addon, clean_scene, b)
    # Set up again: the group is reused, not duplicated.
    assert bpy.ops.prt.setup_preview(scope="ALL") == {"FINISHED"}
    assert len([g for g in bpy.data.node_groups if g.name.startswith("PRT Preview (order")]) == 1
    assert a.prt_preview.active and a.prt_preview.method == "NODES" and "9 attributes" in a.prt_preview.note
    assert preview.EEVEE_ENGINES == ("BLENDER_EEVEE", "BLENDER_EEVEE_NEXT")
    assert preview.eevee_engine_id() in preview.EEVEE_ENGINES


def test_world_rotation_updates_the_shared_lighting_without_rebake(addon, clean_scene):
    W = S.writer(addon)
    obj, mapping, bg, _sun = _lit_scene(addon, clean_scene)
    assert bpy.ops.prt.setup_preview(scope="ALL") == {"FINISHED"}
    before = _assert_shading(addon, clean_scene, obj)
    values = _image_values(addon)
    bake_meta = obj["prt_bake"]
    transfer = W.read_mesh(obj.data)
    mapping.inputs["Rotation"].default_value = (0.1, 0.2, 1.7)
    bpy.context.view_layer.update()                      # → depsgraph_update_post
    after = _assert_shading(addon, clean_scene, obj)
    assert np.abs(after - before).max() > 1e-2
    assert np.abs(_image_values(addon) - values).max() > 1e-3
    assert obj["prt_bake"] == bake_meta                   # nothing re-baked
    assert np.array_equal(W.read_mesh(obj.data), transfer)
    # Background strength scales the image part.
    bg.inputs["Strength"].default_value = 2.0
    bpy.context.view_layer.update()
    _assert_shading(addon, clean_scene, obj)


def test_object_and_sun_rotation(addon, clean_scene):
    obj, _mapping, _bg, sun = _lit_scene(addon, clean_scene)
    bpy.ops.prt.setup_preview(scope="ALL")
    before = _assert_shading(addon, clean_scene, obj)
    values = _image_values(addon)
    obj.rotation_euler = (0.4, 0.0, 1.0)
    bpy.context.view_layer.update()
    # The object's rotation needs no write: the shader takes it from the object's matrix.
    np.testing.assert_array_equal(_image_values(addon), values)
    mid = _assert_shading(addon, clean_scene, obj)
    assert np.abs(mid - before).max() > 1e-2
    sun.rotation_euler = (1.2, 0.0, 0.3)
    bpy.context.view_layer.update()
    after = _assert_shading(addon, clean_scene, obj)
    assert np.abs(after - mid).max() > 1e-3


def test_handler_does_no_work_when_nothing_changed(addon, clean_scene, monkeypatch):
    handlers = _M["handlers"]
    lighting = S.mod(addon, "lighting")
    _lit_scene(addon, clean_scene)
    bpy.ops.prt.setup_preview(scope="ALL")
    bpy.context.view_layer.update()
    n_obj, n_light, n_world = (handlers.stats[k] for k in ("object_updates", "lighting_updates", "world_updates"))
    projected = []
    real = lighting.project_pixels
    monkeypatch.setattr(lighting, "project_pixels", lambda *a, **k: projected.append(1) or real(*a, **k))
    for _ in range(3):
        clean_scene.frame_set(clean_scene.frame_current)
        bpy.context.view_layer.update()
    assert handlers.stats["object_updates"] == n_obj
    assert handlers.stats["lighting_updates"] == n_light
    assert handlers.stats["world_updates"] == n_world
    # A rotation recomputes the lighting once, writes the shared image once, writes nothing
    # per object and never re-projects the image.
    clean_scene.world.node_tree.nodes["Mapping"].inputs["Rotation"].default_value[2] += 0.5
    bpy.context.view_layer.update()
    bpy.context.view_layer.update()
    assert handlers.stats["lighting_updates"] == n_light + 1
    assert handlers.stats["world_updates"] == n_world + 1
    assert handlers.stats["object_updates"] == n_obj
    assert projected == []


def test_removing_many_previews_evaluates_the_scene_once_not_per_object(addon, clean_scene):
    """Clear / Remove Preview on N objects whose slot the preview added: the slot goes through
    the mesh's material list, not one ``material_slot_remove`` operator per object (each of
    those evaluated the depsgraph and ran every handler: 300 objects took 10.7 s)."""
    handlers = S.mod(addon, "handlers")
    objs = [S.baked_grid(addon, 2, name=f"G{i:02d}", location=(3.2 * i, 0.0, 0.0), subdivisions=1)[0]
            for i in range(12)]
    assert all(len(o.material_slots) == 0 for o in objs)
    assert bpy.ops.prt.setup_preview(scope="ALL") == {"FINISHED"}
    assert all(len(o.material_slots) == 1 for o in objs)
    bpy.context.view_layer.update()
    for op, kw in ((bpy.ops.prt.remove_preview, {"scope": "ALL"}), (bpy.ops.prt.clear, {"all_objects": True})):
        calls = handlers.stats["calls"]
        assert op(**kw) == {"FINISHED"}
        assert handlers.stats["calls"] - calls <= 2, "the handlers ran once per object"
        assert all(len(o.material_slots) == 0 for o in objs)   # the added slots are gone
        assert not [m for m in bpy.data.materials if m.name.startswith("PRT Preview")]
        if op == bpy.ops.prt.remove_preview:
            assert bpy.ops.prt.setup_preview(scope="ALL") == {"FINISHED"}
            bpy.context.view_layer.update()


def test_frame_change_updates_animated_lighting(addon, clean_scene):
    obj, mapping, _bg, _sun = _lit_scene(addon, clean_scene)
    sock = mapping.inputs["Rotation"]
    for frame, z in ((1, 0.0), (20, 2.0)):
        sock.default_value = (0.0, 0.0, z)
        sock.keyframe_insert("default_value", frame=frame)
    clean_scene.frame_set(1)
    bpy.ops.prt.setup_preview(scope="ALL")
    first = _assert_shading(addon, clean_scene, obj)
    clean_scene.frame_set(20)
    assert abs(sock.default_value[2] - 2.0) < 1e-6
    last = _assert_shading(addon, clean_scene, obj)
    assert np.abs(last - first).max() > 1e-2


def test_cpu_fallback_for_order_5(addon, clean_scene):
    W = S.writer(addon)
    relight = S.mod(addon, "core.relight")
    obj, mapping, _bg, _sun = _lit_scene(addon, clean_scene, order=5)
    assert bpy.ops.prt.setup_preview(scope="ALL") == {"FINISHED"}
    assert obj.prt_preview.method == "CPU"
    assert "over EEVEE's 14-attribute limit" in obj.prt_preview.note
    mat = _material(obj)
    attr_nodes = [n for n in mat.node_tree.nodes if n.bl_idname == "ShaderNodeAttribute"]
    assert [n.attribute_name for n in attr_nodes] == ["_prt_radiance"]

    def radiance():
        a = obj.data.attributes["_prt_radiance"]
        assert (a.data_type, a.domain) == ("FLOAT_COLOR", "POINT")
        buf = np.empty(len(obj.data.vertices) * 4, np.float32)
        a.data.foreach_get("color", buf)
        return buf.reshape(-1, 4)[:, :3]

    want = relight.exit_radiance(W.read_mesh(obj.data), _expected(addon, clean_scene, obj, 5))
    np.testing.assert_allclose(radiance(), want, atol=1e-5)
    before = radiance().copy()
    mapping.inputs["Rotation"].default_value = (0.0, 0.0, 2.5)
    bpy.context.view_layer.update()
    want = relight.exit_radiance(W.read_mesh(obj.data), _expected(addon, clean_scene, obj, 5))
    np.testing.assert_allclose(radiance(), want, atol=1e-5)
    assert np.abs(radiance() - before).max() > 1e-3
    # Shader Nodes requested for order 5: still CPU, and the note says why.
    assert bpy.ops.prt.setup_preview(scope="ALL", method="NODES") == {"FINISHED"}
    assert obj.prt_preview.method == "CPU" and "requested" in obj.prt_preview.note


def test_original_material_attributes_count_against_budget(addon, clean_scene):
    obj, _T = S.baked_grid(addon, 4)
    mat = bpy.data.materials.new("Textured")
    nt = mat.node_tree
    for i in range(3):
        at = nt.nodes.new("ShaderNodeAttribute")
        at.attribute_name = f"user_attr_{i}"
    obj.data.materials.append(mat)
    S.color_world(clean_scene)
    clean_scene.prt_preview.keep_original = True
    bpy.ops.prt.setup_preview(scope="ALL")
    assert obj.prt_preview.method == "CPU" and "+ 3 of the material" in obj.prt_preview.note
    clean_scene.prt_preview.keep_original = False
    bpy.ops.prt.setup_preview(scope="ALL")
    assert obj.prt_preview.method == "NODES"


def test_mix_with_original_and_remove_restores(addon, clean_scene):
    obj, _T = S.baked_grid(addon, 3)
    orig = bpy.data.materials.new("Original")
    obj.data.materials.append(orig)
    S.color_world(clean_scene)
    clean_scene.prt_preview.mix = 0.25
    bpy.ops.prt.setup_preview(scope="ALL")
    slot = obj.material_slots[0]
    assert slot.link == "OBJECT" and slot.material.name.startswith("PRT Preview")
    assert obj.data.materials[0] is orig                       # mesh data untouched
    tree = slot.material.node_tree
    mix = tree.nodes["PRT Mix"]
    assert abs(mix.inputs["Fac"].default_value - 0.25) < 1e-6
    assert mix.inputs[1].links[0].from_node.bl_idname == "ShaderNodeBsdfPrincipled"
    assert mix.inputs[2].links[0].from_node.name == "PRT Emission"
    clean_scene.prt_preview.mix = 0.75
    bpy.context.view_layer.update()
    assert abs(mix.inputs["Fac"].default_value - 0.75) < 1e-6
    assert bpy.ops.prt.remove_preview(scope="ALL") == {"FINISHED"}
    assert slot.link == "DATA" and slot.material is orig
    assert not obj.prt_preview.active
    assert not any(m.name.startswith("PRT Preview") for m in bpy.data.materials)


def test_object_without_material_gets_and_loses_a_slot(addon, clean_scene):
    obj, _T = S.baked_grid(addon, 2)
    S.color_world(clean_scene)
    bpy.ops.prt.setup_preview(scope="ALL")
    assert len(obj.material_slots) == 1 and obj.material_slots[0].material is not None
    bpy.ops.prt.remove_preview(scope="ALL")
    assert len(obj.material_slots) == 0


def test_previews_survive_save_and_reload(addon, clean_scene, tmp_path):
    obj, mapping, _bg, _sun = _lit_scene(addon, clean_scene)
    bpy.ops.prt.setup_preview(scope="ALL")
    path = str(tmp_path / "preview.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)
    scene = bpy.context.scene
    obj = bpy.data.objects["Plane"]
    assert json.loads(scene.prt_light.coefficients)["order"] == 8
    img = S.mod(addon, "preview.sh_image").image(create=False)
    assert img is not None and img.packed_file is not None     # renders without the add-on too
    _assert_shading(addon, scene, obj)
    scene.world.node_tree.nodes["Mapping"].inputs["Rotation"].default_value = (0.0, 0.0, 1.0)
    bpy.context.view_layer.update()
    _assert_shading(addon, scene, obj)


def test_preview_of_helper_stored_bake(addon, clean_scene):
    """A bake stored via the helper + Geometry Nodes modifier (generative modifier)."""
    W = S.writer(addon)
    relight = S.mod(addon, "core.relight")
    bpy.ops.mesh.primitive_cube_add(size=1.0)
    cube = bpy.context.object
    cube.modifiers.new("Subdivision", "SUBSURF").levels = 1
    clean_scene.prt.order, clean_scene.prt.samples, clean_scene.prt.mode = 5, 8, "UNSHADOWED"
    assert bpy.ops.prt.bake_transfer() == {"FINISHED"}
    assert W.metadata(cube)["storage"] == "helper"
    S.color_world(clean_scene, (0.2, 0.3, 0.4))
    S.add_sun(rotation=(0.3, 0.4, 0.0))
    assert bpy.ops.prt.setup_preview(scope="ALL") == {"FINISHED"}
    assert cube.prt_preview.method == "CPU"
    dg = bpy.context.evaluated_depsgraph_get()
    ev = cube.evaluated_get(dg).data
    a = ev.attributes.get("_prt_radiance")
    assert a is not None, "the evaluated mesh must carry the CPU colour"
    got = np.empty(len(ev.vertices) * 4, np.float32)
    a.data.foreach_get("color", got)
    want = relight.exit_radiance(W.read(cube), _expected(addon, clean_scene, cube, 5))
    np.testing.assert_allclose(got.reshape(-1, 4)[:, :3], want, atol=1e-5)
    bpy.ops.prt.remove_preview(scope="ALL")
    assert cube.modifiers.get("PRT Radiance") is None


def test_rebake_at_other_order_rebuilds_and_clear_removes(addon, clean_scene):
    W = S.writer(addon)
    obj, _T = S.baked_grid(addon, 3)
    S.color_world(clean_scene)
    bpy.ops.prt.setup_preview(scope="ALL")
    assert obj.prt_preview.order == 3
    T = S.linear_transfer(5)
    S.write_bake(addon, obj, S.eval_linear(T, S.positions(obj.data)[:, :2]))     # "re-bake"
    bpy.context.view_layer.update()
    assert obj.prt_preview.active and obj.prt_preview.order == 5 and obj.prt_preview.method == "CPU"
    assert obj.data.attributes.get("_prt_radiance") is not None
    W.clear(obj)                                                                  # "clear"
    bpy.context.view_layer.update()
    assert not obj.prt_preview.active
    assert not any(m.name.startswith("PRT Preview") for m in bpy.data.materials)


class _Layout:
    """Stands in for bpy.types.UILayout: records operator ids and property names."""

    def __init__(self, log):
        self.log = log

    def __getattr__(self, name):
        def call(*args, **kw):
            self.log.append((name, args[1] if name == "prop" and len(args) > 1 else (args[0] if args else kw.get("text"))))
            return self
        return call


def test_draw_ui_lists_the_controls(addon, clean_scene):
    preview = _M["preview"]
    obj, _T = S.baked_grid(addon, 3)
    S.color_world(clean_scene)
    bpy.ops.prt.setup_preview(scope="ALL")
    log = []
    ctx = type("Ctx", (), {"scene": clean_scene, "object": obj})()
    preview.draw_ui(_Layout(log), ctx)
    ops = [a for k, a in log if k == "operator"]
    assert ops == ["prt.project_lighting", "prt.setup_preview", "prt.remove_preview", "prt.export_bake"]
    props = [a for k, a in log if k == "prop"]
    assert {"auto_update", "method", "mix", "keep_original"} <= set(props)
    assert any(k == "label" and "shader nodes" in str(a) for k, a in log)


def test_handlers_are_persistent_and_unique(addon):
    handlers = _M["handlers"]
    for lst, fn in handlers._HANDLERS:
        mine = [h for h in lst if getattr(h, "__module__", "") == fn.__module__ and h.__name__ == fn.__name__]
        assert mine == [fn]
        assert hasattr(fn, "_bpy_persistent")
    handlers.register()                     # re-registering does not duplicate
    for lst, fn in handlers._HANDLERS:
        assert sum(1 for h in lst if getattr(h, "__module__", "") == fn.__module__ and h.__name__ == fn.__name__) == 1


# ---------------------------------------------------------------- instances (issue 7 item 7)
def _instance_of(obj, rotation=(0.3, -0.5, 2.1), scale=(1.0, 1.0, 1.0)):
    """A collection holding ``obj``, instanced by a rotated empty; returns the empty."""
    coll = bpy.data.collections.new("Instanced")
    coll.objects.link(obj)
    empty = bpy.data.objects.new("Instancer", None)
    empty.instance_type = "COLLECTION"
    empty.instance_collection = coll
    empty.rotation_euler = rotation
    empty.scale = scale
    empty.location = (5.0, 0.0, 0.0)
    bpy.context.scene.collection.objects.link(empty)
    bpy.context.view_layer.update()
    return empty


def _instance_matrices(obj):
    dg = bpy.context.evaluated_depsgraph_get()
    return [np.array(i.matrix_world) for i in dg.object_instances
            if i.is_instance and i.object.original == obj]


@pytest.mark.parametrize("scale", [(1.0, 1.0, 1.0), (-1.0, 1.0, 1.0)], ids=["rotated", "mirrored"])
def test_collection_instance_is_lit_in_its_own_frame(addon, clean_scene, scale):
    obj, _mapping, _bg, _sun = _lit_scene(addon, clean_scene)
    _instance_of(obj, scale=scale)
    assert bpy.ops.prt.setup_preview(scope="ALL") == {"FINISHED"}
    (M,) = _instance_matrices(obj)
    assert np.abs(M[:3, :3] - np.array(obj.matrix_world)[:3, :3]).max() > 0.5
    own = _assert_shading(addon, clean_scene, obj)
    inst = _assert_shading(addon, clean_scene, obj, matrix=M)      # the instance's own frame
    assert np.abs(inst - own).max() > 1e-2, "the instance must not show the source's lighting"
    assert "instanced" not in obj.prt_preview.note


def test_cpu_colour_preview_of_an_instanced_object_says_instances_are_not_relit(addon, clean_scene):
    obj, _mapping, _bg, _sun = _lit_scene(addon, clean_scene, order=5)
    empty = _instance_of(obj)
    assert bpy.ops.prt.setup_preview(scope="ALL") == {"FINISHED"}
    assert obj.prt_preview.method == "CPU"
    note = obj.prt_preview.note
    assert f"instanced by '{empty.name}'" in note and "instances show this object's lighting" in note


def test_a_preview_from_an_older_version_is_rebuilt(addon, clean_scene):
    obj, _mapping, _bg, _sun = _lit_scene(addon, clean_scene)
    bpy.ops.prt.setup_preview(scope="ALL")
    ng = _material(obj).node_tree.nodes["PRT Preview"].node_tree
    ng["prt_version"] = 1                  # as a file saved by 0.1 (lighting as group inputs)
    _M["handlers"].reset()                 # as after loading that file
    bpy.context.view_layer.update()
    _M["handlers"].sync(clean_scene, bpy.context.evaluated_depsgraph_get())
    assert _material(obj).node_tree.nodes["PRT Preview"].node_tree["prt_version"] == 2
    _assert_shading(addon, clean_scene, obj)


# ---------------------------------------------------------------- handler cost (issue 7 item 14)
def test_handler_work_does_not_grow_with_the_object_count(addon, clean_scene, monkeypatch):
    """A world rotation writes the shared lighting once, and an unrelated edit looks at no
    preview, however many objects are previewed (timings: bench/bench_handlers.py)."""
    handlers, preview = _M["handlers"], _M["preview"]
    objs = [S.baked_grid(addon, 3, name=f"G{i}", subdivisions=1, location=(2.0 * i, 0, 0),
                         rotation=(0.1 * i, 0.0, 0.2 * i))[0] for i in range(12)]
    _world, mapping, _bg = S.hdri_world(clean_scene, "city.exr")
    empty = bpy.data.objects.new("Unrelated", None)
    clean_scene.collection.objects.link(empty)
    assert bpy.ops.prt.setup_preview(scope="ALL") == {"FINISHED"}
    bpy.context.view_layer.update()
    calls = {"apply": 0, "is_baked": 0}
    real_apply, real_is_baked = preview.apply, preview.is_baked

    def counting(name, fn):
        def wrapper(*a, **k):
            calls[name] += 1
            return fn(*a, **k)
        return wrapper

    monkeypatch.setattr(preview, "apply", counting("apply", real_apply))
    monkeypatch.setattr(preview, "is_baked", counting("is_baked", real_is_baked))
    stats = handlers.stats
    full, world = stats.get("full_checks"), stats.get("world_updates", 0)
    for step in range(3):
        mapping.inputs["Rotation"].default_value[2] += 0.3
        bpy.context.view_layer.update()
        empty.location.x += 0.5
        bpy.context.view_layer.update()
    assert calls == {"apply": 0, "is_baked": 0}      # no per-object work at all
    assert stats.get("full_checks") == full
    assert stats.get("world_updates", 0) == world + 3  # one write of the shared lighting per step
    for o in objs[::5]:
        _assert_shading(addon, clean_scene, o)
    # Rotating one previewed object looks at that object only, and writes nothing.
    objs[3].rotation_euler.z += 1.0
    bpy.context.view_layer.update()
    assert calls == {"apply": 0, "is_baked": 0}
    _assert_shading(addon, clean_scene, objs[3])
