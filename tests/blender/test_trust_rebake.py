"""Issue 16 item 2: bake → preview → bake again reads the albedo from the artist's material,
never from the preview material (an Emission mixed over a copy, or a bare Emission when *Keep
Original Material* is off). Before the fix the second bake warned "cannot read a base colour
because its surface shader is 'Mix Shader'" and baked the 0.8 grey fallback."""
import bpy
import numpy as np
import pytest

import preview_scenes as P
import scenes as S

RED = (0.8, 0.1, 0.1)


def _red_sphere():
    sphere = S.add_sphere("Ball", location=(0, 0, 0), subdivisions=2)
    mat = bpy.data.materials.new("Red")
    if mat.node_tree is None:
        mat.use_nodes = True
    mat.node_tree.nodes["Principled BSDF"].inputs["Base Color"].default_value = (*RED, 1.0)
    sphere.data.materials.append(mat)
    S.select(sphere)
    return sphere, mat


def _band0(addon, obj, kind):
    w = P.mod(addon, "products").get(kind).writer
    data = w.read(obj)
    if kind == "ldprt":
        return np.asarray(data["zh"])[:, 0, 0].mean(axis=0)
    return np.asarray(data).reshape(-1, np.asarray(data).shape[-2], 3)[:, 0].mean(axis=0)


CASES = [("sh_transfer", True), ("sh_transfer", False), ("ldprt", False), ("sh_transfer_texel", False)]


@pytest.mark.parametrize("kind,keep", CASES)
def test_rebake_under_a_preview_reads_the_artists_albedo(addon, clean_scene, kind, keep):
    scene = clean_scene
    P.color_world(scene, (1.0, 1.0, 1.0))
    S.settings(scene, order=2, samples=16, mode="SHADOWED")
    sphere, mat = _red_sphere()
    scene.prt_preview.keep_original = keep

    def bake():
        if kind == "sh_transfer_texel":
            bpy.ops.object.mode_set(mode="EDIT")
            bpy.ops.mesh.select_all(action="SELECT")
            bpy.ops.uv.smart_project(island_margin=0.05)
            bpy.ops.object.mode_set(mode="OBJECT")
            assert bpy.ops.prt.bake_texels(resolution=32, margin=2) == {"FINISHED"}
        elif kind == "ldprt":
            assert bpy.ops.prt.bake_transfer(ldprt_lobes=1) == {"FINISHED"}
        else:
            assert bpy.ops.prt.bake_transfer() == {"FINISHED"}
        return _band0(addon, sphere, kind)

    first = bake()
    assert first[0] > 4 * first[1], f"the red albedo must show in band 0: {first}"
    assert bpy.ops.prt.setup_preview(scope="ALL") == {"FINISHED"}
    assert sphere.material_slots[0].material is not mat, "the preview material is in the slot"
    second = bake()
    np.testing.assert_allclose(second, first, rtol=1e-5, atol=1e-7)
