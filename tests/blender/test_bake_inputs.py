"""Bad input gives a clear report and leaves the data untouched."""
import bpy
import numpy as np
import pytest

import scenes as S


def _mesh_object(name, verts, faces, edges=()):
    me = bpy.data.meshes.new(name)
    me.from_pydata(verts, list(edges), faces)
    obj = bpy.data.objects.new(name, me)
    bpy.context.scene.collection.objects.link(obj)
    S.select(obj)
    return obj


def test_no_mesh_selected_reports_nothing_to_bake(clean_scene):
    # The poll does not look at the selection (a script may name its objects, issue 7 item
    # 10); with nothing selected and nothing named the bake says why and writes nothing.
    obj = S.add_grid(subdivisions=2)
    S.select()
    assert bpy.ops.prt.bake_transfer.poll()
    with pytest.raises(RuntimeError, match="Nothing to bake: select a mesh object"):
        bpy.ops.prt.bake_transfer()
    assert "prt_bake" not in obj and not S.prt_names(obj.data)


def test_empty_scene_reports_nothing_to_bake(clean_scene):
    with pytest.raises(RuntimeError, match="Nothing to bake: select a mesh object"):
        bpy.ops.prt.bake_transfer()


def test_object_without_faces(clean_scene):
    obj = _mesh_object("Wire", [(0, 0, 0), (1, 0, 0), (1, 1, 0)], [], edges=[(0, 1), (1, 2)])
    with pytest.raises(RuntimeError, match="'Wire' has no faces"):
        bpy.ops.prt.bake_transfer()
    assert "prt_bake" not in obj and not S.prt_names(obj.data)


def test_ngon_mesh_bakes(clean_scene, addon):
    obj = _mesh_object("Ngon", [(np.cos(a), np.sin(a), 0) for a in np.linspace(0, 2 * np.pi, 7)[:-1]],
                       [tuple(range(6))])
    clean_scene.prt.samples = 8
    assert bpy.ops.prt.bake_transfer() == {"FINISHED"}
    assert len(S.prt_names(obj.data)) == 9 and obj["prt_bake_order"] == 3


def test_zero_area_mesh(clean_scene):
    obj = _mesh_object("Flat", [(0, 0, 0), (1, 0, 0), (2, 0, 0)], [(0, 1, 2)])
    with pytest.raises(RuntimeError, match="zero surface area"):
        bpy.ops.prt.bake_transfer()
    assert "prt_bake" not in obj


def test_nan_coordinates(clean_scene):
    obj = _mesh_object("Bad", [(0, 0, 0), (1, 0, 0), (0, 1, 0)], [(0, 1, 2)])
    obj.data.vertices[1].co = (float("nan"), 0, 0)
    with pytest.raises(RuntimeError, match="NaN"):
        bpy.ops.prt.bake_transfer()
    assert "prt_bake" not in obj


def test_bad_input_keeps_previous_bake(clean_scene, addon):
    """A failing re-bake leaves the previous bake exactly as it was."""
    plane = S.add_grid(subdivisions=3)
    S.select(plane)
    clean_scene.prt.samples = 8
    assert bpy.ops.prt.bake_transfer() == {"FINISHED"}
    meta = plane["prt_bake"]
    clean_scene.prt.mode = "INTERREFLECTED"
    clean_scene.prt.bounces = 0                 # core: interreflected needs >= 1 bounce
    with pytest.raises(RuntimeError, match="bounces"):
        bpy.ops.prt.bake_transfer()
    assert plane["prt_bake"] == meta and len(S.prt_names(plane.data)) == 9


def test_absurd_sample_count(clean_scene, addon):
    import importlib

    runner = importlib.import_module(addon.__name__ + ".addon.products.ldprt.runner")
    plane = S.add_grid(subdivisions=2)
    S.select(plane)
    with pytest.raises(ValueError, match="absurd"):
        runner.TransferRunner(bpy.context, settings=runner.settings_from_scene(clean_scene, samples=10 ** 9))
    with pytest.raises(ValueError, match="order"):
        runner.TransferRunner(bpy.context, settings=runner.settings_from_scene(clean_scene, order=12))
    assert "prt_bake" not in plane


def test_edit_mode_poll(clean_scene):
    plane = S.add_grid(subdivisions=2)
    S.select(plane)
    bpy.ops.object.mode_set(mode="EDIT")
    try:
        with pytest.raises(RuntimeError, match="Object Mode"):
            bpy.ops.prt.bake_transfer()
    finally:
        bpy.ops.object.mode_set(mode="OBJECT")
