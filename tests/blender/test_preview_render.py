"""EEVEE renders of the PRT preview match the CPU relight (core.relight) pixel by pixel.

Scene: a 3×3 grid (normal +Z) rotated about Z, seen by an orthographic camera from above
(64×64, 1 sample, Standard view, tiny film filter, transparent film), lit by a bundled HDRI
with a rotated Mapping node plus a sun. The synthetic transfer is linear in object-space
position, so the relit colour is linear over every triangle and each pixel centre has an
exact CPU reference (rotating the world lighting into the object frame included).
"""
import math

import bpy
import numpy as np
import pytest

import preview_scenes as S

RES = 64


def _scene(addon, clean_scene, order, rotation_z=30.0):
    scene = clean_scene
    obj, T = S.baked_grid(addon, order, rotation=(0.0, 0.0, math.radians(rotation_z)))
    S.hdri_world(scene, "studio.exr", rotation=(0.2, -0.3, 1.1), strength=0.8)
    S.add_sun(rotation=(math.radians(35), 0.0, math.radians(60)), energy=2.0, angle_deg=8.0)
    S.ortho_camera(scene)
    preview = S.mod(addon, "preview.objects")
    S.setup_render(scene, preview.eevee_engine_id(), RES)
    return scene, obj, T


def _check(addon, scene, obj, T, tmp_path, name):
    lighting = S.mod(addon, "lighting")
    img = S.render_still(scene, tmp_path / f"{name}.exr")
    assert img[..., 3].min() > 0.99, "the grid must cover the whole frame"
    want = S.expected_image(addon, obj, T, lighting.stored(scene), RES)
    got = img[..., :3]
    err = np.abs(got - want)
    scale = float(want.max())
    assert want.min() > 0.02, "test scene must stay positive (emission is not negative)"
    # Film is half float (~1e-3 relative); 1 sample at the pixel centre.
    assert err.max() < 0.02 * scale, f"max error {err.max():.4g} vs scale {scale:.4g}"
    assert err.mean() < 0.004 * scale
    # Not trivially constant: the image really varies across the frame.
    assert float(want.std()) > 0.02 * scale


@pytest.mark.parametrize("order", [3, 4])
def test_nodes_preview_matches_cpu_relight(addon, clean_scene, tmp_path, order):
    scene, obj, T = _scene(addon, clean_scene, order)
    assert bpy.ops.prt.setup_preview(scope="ALL") == {"FINISHED"}
    assert obj.prt_preview.method == "NODES"
    _check(addon, scene, obj, T, tmp_path, f"nodes{order}")


def test_cpu_fallback_matches_cpu_relight_order5(addon, clean_scene, tmp_path):
    scene, obj, T = _scene(addon, clean_scene, 5, rotation_z=-20.0)
    assert bpy.ops.prt.setup_preview(scope="ALL") == {"FINISHED"}
    assert obj.prt_preview.method == "CPU"
    assert obj.data.attributes.get("_prt_radiance") is not None
    _check(addon, scene, obj, T, tmp_path, "cpu5")


def test_animated_world_rotation_renders_per_frame(addon, clean_scene, tmp_path):
    """frame_change_post updates the inputs before each frame of an animation render."""
    lighting = S.mod(addon, "lighting")
    scene, obj, T = _scene(addon, clean_scene, 3)
    res = 16
    scene.render.resolution_x = scene.render.resolution_y = res
    mapping = scene.world.node_tree.nodes["Mapping"]
    sock = mapping.inputs["Rotation"]
    for frame, z in ((1, 0.0), (2, math.radians(120.0))):
        sock.default_value = (0.0, 0.0, z)
        sock.keyframe_insert("default_value", frame=frame)
    scene.frame_start, scene.frame_end = 1, 2
    scene.frame_set(1)
    assert bpy.ops.prt.setup_preview(scope="ALL") == {"FINISHED"}
    expected = {}
    for f in (1, 2):
        scene.frame_set(f)
        expected[f] = S.expected_image(addon, obj, T, lighting.stored(scene), res)
    assert np.abs(expected[1] - expected[2]).max() > 0.02, "the rotation must change the shading"
    scene.frame_set(1)
    scene.render.filepath = str(tmp_path / "anim_")
    bpy.ops.render.render(animation=True)
    for f in (1, 2):
        got = S.read_exr(str(tmp_path / f"anim_{f:04d}.exr"))[..., :3]
        err = np.abs(got - expected[f]).max()
        assert err < 0.02 * expected[f].max(), f"frame {f}: error {err:.4g}"


@pytest.mark.parametrize("rotation_z", [120.0, 180.0])
def test_rotated_collection_instance_is_lit_in_its_own_frame(addon, clean_scene, tmp_path, rotation_z):
    """Issue 7 item 7: only a rotated collection instance of the previewed grid is in view; it
    must show the lighting in *its* frame (its instancer's rotation), not the source's."""
    import types

    lighting = S.mod(addon, "lighting")
    scene, obj, T = _scene(addon, clean_scene, 3, rotation_z=0.0)
    assert bpy.ops.prt.setup_preview(scope="ALL") == {"FINISHED"}
    coll = bpy.data.collections.new("Source")
    coll.objects.link(obj)
    scene.collection.objects.unlink(obj)         # only the instance renders
    empty = bpy.data.objects.new("Instancer", None)
    empty.instance_type = "COLLECTION"
    empty.instance_collection = coll
    empty.rotation_euler = (0.0, 0.0, math.radians(rotation_z))
    scene.collection.objects.link(empty)
    bpy.context.view_layer.update()
    M = np.array(empty.matrix_world) @ np.array(obj.matrix_world)
    want_own = S.expected_image(addon, obj, T, lighting.stored(scene), RES)
    inst = types.SimpleNamespace(matrix_world=M)
    want = S.expected_image(addon, inst, T, lighting.stored(scene), RES)
    assert np.abs(want - want_own).max() > 0.05 * want.max(), "the test needs frame-dependent lighting"
    img = S.render_still(scene, tmp_path / "instance.exr")
    assert img[..., 3].min() > 0.99, "the instance must cover the whole frame"
    err = np.abs(img[..., :3] - want)
    scale = float(want.max())
    assert err.max() < 0.02 * scale, f"max error {err.max():.4g} vs scale {scale:.4g}"
    assert err.mean() < 0.004 * scale
