"""Texel bakes from Blender (product ``sh_transfer_texel``): ``prt.bake_texels`` writes 32-bit
float Non-Color images (packed, or OpenEXR + JSON sidecar beside the .blend), metadata under its
own key, coexists with a vertex bake on the same object, is cleared by ``prt.clear`` (its own
data only), refuses bad input, and a cancelled bake writes nothing."""
import importlib
import json
import os

import bpy
import numpy as np
import pytest

import scenes as S

KIND = "sh_transfer_texel"


def _m(addon, name):
    return importlib.import_module(f"{addon.__name__}.{name}")


def _scene(samples=32):
    bpy.ops.mesh.primitive_plane_add(size=4)
    plane = bpy.context.object
    plane.name = "Ground"
    bpy.ops.mesh.primitive_cube_add(size=1, location=(0.0, 0.0, 0.8))
    cube = bpy.context.object
    S.select(plane)
    S.settings(bpy.context.scene, order=3, samples=samples)
    return plane, cube


def test_packed_bake_images_metadata_and_core_agreement(addon, clean_scene):
    products = _m(addon, "addon.products")
    plane, cube = _scene()
    assert bpy.ops.prt.bake_texels(resolution=32, margin=2) == {"FINISHED"}
    w = products.get(KIND).writer
    assert products.baked_kinds(plane) == [KIND] and not products.is_baked(cube)
    imgs = w.images(plane)
    assert sorted(imgs) == sorted([f"T{k:02d}" for k in range(9)] + ["coverage"])
    for img in imgs.values():
        assert img.is_float and img.colorspace_settings.name == "Non-Color"
        assert img.packed_file is not None and tuple(img.size) == (32, 32)
    meta = w.metadata(plane)
    assert meta["uv_map"] == "UVMap" and meta["order"] == 3 and meta["resolution"] == [32, 32]
    assert meta["storage"] == "packed" and meta["frame"] == "object"
    side = w.sidecar(plane)
    assert side["format"] == "prt_baker.texel_images" and side["frame"] == "object"
    a = w.read_arrays(plane)
    assert a["transfer"].shape == (32, 32, 9, 3) and a["coverage"].min() >= 1
    # row 0 = top (v = 1): the cube's shadow is at the centre; the DC term is lowest there
    dc = a["transfer"][..., 0, 1]
    assert dc[16, 16] < 0.7 * dc[1, 1]
    st = products.status(plane, KIND)
    assert st.baked and st.text.startswith("Baked: 32×32 texels"), st.text


def test_file_storage_writes_exr_and_sidecar(addon, clean_scene, tmp_path):
    products = _m(addon, "addon.products")
    texel_exr = _m(addon, "core.texel_exr")
    plane, _cube = _scene()
    blend = tmp_path / "scene.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    assert bpy.ops.prt.bake_texels(resolution=16, margin=2, storage="FILE") == {"FINISHED"}
    w = products.get(KIND).writer
    meta = w.metadata(plane)
    assert meta["storage"] == "file"
    sidecar = bpy.path.abspath(meta["sidecar"])
    assert os.path.isfile(sidecar)
    arrays, side = texel_exr.read_images(sidecar)
    assert side["frame"] == "object" and side["resolution"] == [16, 16]
    np.testing.assert_allclose(arrays["transfer"], w.read_arrays(plane)["transfer"], atol=1e-6)
    for img in w.images(plane).values():
        assert img.packed_file is None and os.path.isfile(bpy.path.abspath(img.filepath))
    assert products.status(plane, KIND).stale == ""


def test_vertex_and_texel_bakes_coexist_and_clear(addon, clean_scene):
    products = _m(addon, "addon.products")
    metadata = _m(addon, "addon.storage.metadata")
    plane, cube = _scene()
    bpy.ops.object.select_all(action="DESELECT")
    S.select(plane)
    assert bpy.ops.prt.bake_transfer() == {"FINISHED"}
    vertex_before = products.get("sh_transfer").writer.read(plane).copy()
    assert bpy.ops.prt.bake_texels(resolution=16, margin=2) == {"FINISHED"}
    assert products.baked_kinds(plane) == ["sh_transfer", KIND]
    assert set(metadata.kinds(plane)) == {"sh_transfer", KIND}
    np.testing.assert_array_equal(products.get("sh_transfer").writer.read(plane), vertex_before)
    # the texel bake again: the vertex bake stays
    assert bpy.ops.prt.bake_texels(resolution=8, margin=0) == {"FINISHED"}
    assert products.is_baked(plane, "sh_transfer") and products.get(KIND).writer.metadata(plane)["resolution"] == [8, 8]
    # the texel writer's clear removes only its own data
    assert products.get(KIND).writer.clear(plane)
    assert products.baked_kinds(plane) == ["sh_transfer"]
    assert not [i for i in bpy.data.images if i.name.startswith("PRT Texel")]
    assert bpy.ops.prt.bake_texels(resolution=8, margin=0) == {"FINISHED"}
    assert bpy.ops.prt.setup_preview() == {"FINISHED"}
    assert plane.prt_preview.product == KIND
    assert bpy.ops.prt.clear() == {"FINISHED"}
    assert products.baked_kinds(plane) == [] and not products.has_any_data(plane)
    assert not [i for i in bpy.data.images if i.name.startswith("PRT Texel")]
    assert not [g for g in bpy.data.node_groups if g.name.startswith("PRT Texel")]


def _preview_images(obj):
    """Images the object's materials read (through node groups too)."""
    out, stack = set(), [s.material.node_tree for s in obj.material_slots if s.material and s.material.node_tree]
    while stack:
        tree = stack.pop()
        for n in tree.nodes:
            if n.type == "TEX_IMAGE" and n.image is not None:
                out.add(n.image)
            elif n.type == "GROUP" and n.node_tree is not None:
                stack.append(n.node_tree)
    return out


def test_rebake_under_a_preview_replaces_the_images(addon, clean_scene):
    """Re-baking while the preview reads the images (and after a rename) leaves one set of
    images, named for the object, which the preview reads; the old ones used to stay beside
    "<name>.001" new ones, one more set per bake."""
    products = _m(addon, "addon.products")
    plane, _cube = _scene(samples=8)
    w = products.get(KIND).writer
    assert bpy.ops.prt.bake_texels(resolution=8, margin=0) == {"FINISHED"}
    assert bpy.ops.prt.setup_preview() == {"FINISHED"}
    for res, name in ((16, "Ground"), (8, "Floor")):
        plane.name = name
        S.select(plane)
        assert bpy.ops.prt.bake_texels(resolution=res, margin=0) == {"FINISHED"}
        imgs = w.images(plane)
        assert sorted(i.name for i in imgs.values()) == sorted(f"PRT Texel {name} {p}" for p in imgs)
        assert sorted(i.name for i in bpy.data.images if i.name.startswith("PRT Texel")) == \
            sorted(i.name for i in imgs.values())
        read = _preview_images(plane)
        assert read and read <= set(imgs.values()) and all(tuple(i.size) == (res, res) for i in read)


def test_copy_does_not_own_the_bake(addon, clean_scene):
    products = _m(addon, "addon.products")
    plane, _cube = _scene()
    assert bpy.ops.prt.bake_texels(resolution=8, margin=0) == {"FINISHED"}
    copy = plane.copy()
    bpy.context.scene.collection.objects.link(copy)
    assert products.is_baked(plane, KIND) and not products.is_baked(copy, KIND)
    assert "a copy" in products.status(copy, KIND).details[0]


@pytest.mark.parametrize("kw,needle", [
    ({"resolution": 0}, "resolution must be in 1..8192, got 0"),
    ({"resolution": 100000}, "over the limit of 8192"),
    ({"resolution": 8, "supersample": 2, "margin": 0}, None),   # fine: the control case
    ({"uv_map": "Nope"}, "no UV map 'Nope'"),
])
def test_bad_input(addon, clean_scene, kw, needle):
    products = _m(addon, "addon.products")
    plane, _cube = _scene()
    if needle is None:
        assert bpy.ops.prt.bake_texels(**kw) == {"FINISHED"}
        return
    with pytest.raises(RuntimeError, match=needle):   # bpy.ops turns the operator's error report into this
        bpy.ops.prt.bake_texels(**kw)
    assert products.baked_kinds(plane) == []


def test_no_uv_map(addon, clean_scene):
    products = _m(addon, "addon.products")
    plane, _cube = _scene()
    plane.data.uv_layers.remove(plane.data.uv_layers[0])
    texel_runner = _m(addon, "addon.products.sh_transfer_texel.runner")
    with pytest.raises(ValueError, match="has no UV map"):
        texel_runner.TexelRunner(bpy.context, texel={"resolution": 8})
    with pytest.raises(RuntimeError, match="has no UV map"):
        bpy.ops.prt.bake_texels(resolution=8)
    assert products.baked_kinds(plane) == []


def test_cancel_writes_nothing(addon, clean_scene):
    products = _m(addon, "addon.products")
    texel_runner = _m(addon, "addon.products.sh_transfer_texel.runner")
    plane, _cube = _scene(samples=64)
    r = texel_runner.TexelRunner(bpy.context, texel={"resolution": 64, "margin": 0})
    r.step()
    r.step()
    r.cancel()
    assert r.cancelled and not r.done
    assert products.baked_kinds(plane) == []
    assert not [i for i in bpy.data.images if i.name.startswith("PRT Texel")]


def test_handler_updates_the_preview_when_the_object_turns(addon, clean_scene):
    import preview_scenes as P

    preview = _m(addon, "addon.preview.objects")
    handlers = _m(addon, "addon.handlers")
    lighting = _m(addon, "addon.lighting")
    plane, _cube = _scene()
    P.world_with_image(clean_scene, P.smooth_image(w=64, h=32))
    assert bpy.ops.prt.bake_texels(resolution=8, margin=0) == {"FINISHED"}
    assert bpy.ops.prt.setup_preview() == {"FINISHED"}
    node = plane.material_slots[0].material.node_tree.nodes["PRT Preview"]

    def inputs():
        return np.array([node.inputs[f"L{k}"].default_value[:] for k in range(9)])

    want = preview.object_lighting(lighting.stored(clean_scene), plane.matrix_world, 3)
    np.testing.assert_allclose(inputs(), want, atol=1e-6)
    before = inputs()
    plane.rotation_euler = (0.0, 0.0, 1.0)
    bpy.context.view_layer.update()
    handlers.sync(clean_scene, bpy.context.evaluated_depsgraph_get())
    want = preview.object_lighting(lighting.stored(clean_scene), plane.matrix_world, 3)
    np.testing.assert_allclose(inputs(), want, atol=1e-6)
    assert np.abs(inputs() - before).max() > 1e-3


def test_overlapping_uvs_are_refused(addon, clean_scene):
    products = _m(addon, "addon.products")
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=3, y_subdivisions=2, size=2)
    grid = bpy.context.object
    uv = grid.data.uv_layers[0].data
    square = [(0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0)]
    for poly in grid.data.polygons:               # every face over the whole tile: stacked islands
        for j, li in enumerate(poly.loop_indices):
            uv[li].uv = square[j % 4]
    S.select(grid)
    S.settings(bpy.context.scene, order=2, samples=8)
    with pytest.raises(RuntimeError, match="overlapping UVs"):
        bpy.ops.prt.bake_texels(resolution=8, margin=0)
    assert products.baked_kinds(grid) == []
