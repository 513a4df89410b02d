"""The LDPRT preview follows deformation: EEVEE renders of an armature-posed mesh match the CPU
evaluation (core.ldprt.exit_radiance with the lobes' axes rotated by the bone, which is the
same as the lighting rotated into the rest frame), and the plain PRT preview of the same posed
mesh does not (the test discriminates).

Scene: a 2.2 × 2.2 grid (24 subdivisions, its own UV map, smooth) deformed by one bone; an
orthographic camera facing the posed grid sees exactly [−1, 1]² of it (48×48 pixels, 1
sample, Standard view, tiny filter). Lighting: a bundled HDRI through a rotated Mapping node
plus a sun. The transfer is a smooth synthetic field of three clamped-cosine lobes
(ldprt_scenes.lobe_field), stored as a bake stores it; ``prt.fit_ldprt`` fits 3 lobes at order 4
(13 attributes with the tangent: the budget case). Every pixel centre has an exact reference:
the field at the pixel's rest position, axes rotated with the bone. Poses (ldprt_scenes.POSES):
the whole mesh turned 90° about X; turned to face −X, so the lobe axes straddle the equirect
mapping's u seam; and the rest pose seen from above, the axes around its pole (where the PRT
preview is right too).
"""
import math

import bpy
import numpy as np
import pytest

import ldprt_scenes as L
import preview_scenes as P

RES = 48
ORDER, LOBES = 4, 3


def _posed(addon, scene, pose, order=ORDER, lobes=LOBES):
    grid = P.add_grid("Skin", size=2.2, subdivisions=24)
    bpy.ops.object.shade_smooth()
    xy = P.positions(grid.data)[:, :2]
    L.write_transfer(addon, grid, L.field_transfer(xy, order, lobes))
    arm, bone = L.add_armature(grid)
    P.hdri_world(scene, "studio.exr", rotation=(0.2, -0.3, 1.1), strength=0.8)
    P.add_sun(rotation=(math.radians(60), 0.0, math.radians(-30)), energy=2.0, angle_deg=8.0)
    L.pose_camera(scene, pose)
    P.setup_render(scene, P.mod(addon, "preview.objects").eevee_engine_id(), RES)
    scene.prt_preview.keep_original = False
    assert bpy.ops.prt.fit_ldprt(lobes=lobes, scope="ALL") == {"FINISHED"}
    bone.rotation_mode = "QUATERNION"           # the bone's axes are the world's: pose = R
    from mathutils import Matrix

    bone.rotation_quaternion = Matrix(L.POSES[pose][0].tolist()).to_quaternion()
    bpy.context.view_layer.update()
    return grid


def _expected(addon, scene, pose, order=ORDER, lobes=LOBES):
    """Exit radiance at every pixel centre: the field at the pixel's rest position, axes rotated
    by the bone into the world, world lighting (core.ldprt.exit_radiance)."""
    ldprt = P.mod(addon, "core.ldprt")
    lighting = P.mod(addon, "lighting")
    R = L.POSES[pose][0]
    axes, zh = L.lobe_field(L.pixel_rest_xy(pose, RES), order, lobes)
    L_world = lighting.stored(scene, order)
    want = ldprt.exit_radiance(axes @ R.T, zh, L_world).reshape(RES, RES, 3)
    # the same thing, said the other way: lighting rotated into the rest frame, rest axes
    sh_rotate = P.mod(addon, "core.sh_rotate")
    other = ldprt.exit_radiance(axes, zh, sh_rotate.rotate(L_world, R.T)).reshape(RES, RES, 3)
    np.testing.assert_allclose(want, other, atol=1e-4 * float(np.abs(want).max()))
    return want


def _render(scene, tmp_path, name):
    img = P.render_still(scene, tmp_path / f"{name}.exr")
    assert img[..., 3].min() > 0.99, "the posed grid must cover the whole frame"
    return img[..., :3]


@pytest.mark.parametrize("pose", ["front", "seam", "pole"])
def test_ldprt_preview_of_the_posed_mesh_matches_the_cpu_and_prt_does_not(addon, clean_scene, tmp_path, pose):
    scene = clean_scene
    grid = _posed(addon, scene, pose)
    products = P.mod(addon, "products")
    # posing is not staleness for LDPRT (it is for the transfer: frozen in the rest pose)
    assert products.status(grid, "ldprt").stale == ""
    assert bool(products.status(grid, "sh_transfer").stale) == (pose != "pole")
    assert bpy.ops.prt.setup_preview(scope="ALL") == {"FINISHED"}
    pv = grid.prt_preview
    assert (pv.product, pv.method) == ("ldprt", "NODES"), pv.note
    assert "13 attributes" in pv.note
    want = _expected(addon, scene, pose)
    scale = float(want.max())
    assert want.min() > 0.05 * scale, "the scene must stay positive (emission is never negative)"
    assert float(want.std()) > 0.05 * scale, "the expected image must vary across the frame"
    got = _render(scene, tmp_path, f"ldprt_{pose}")
    err = np.abs(got - want)
    # the plain PRT preview of the same posed mesh: its transfer is frozen in the rest frame
    assert bpy.ops.prt.setup_preview(scope="ALL", product="sh_transfer") == {"FINISHED"}
    assert grid.prt_preview.product == "sh_transfer"
    prt = _render(scene, tmp_path, f"prt_{pose}")
    prt_err = np.abs(prt - want)
    print(f"\n{pose}: LDPRT vs CPU mean {err.mean() / scale:.4f} max {err.max() / scale:.4f}; "
          f"PRT vs CPU mean {prt_err.mean() / scale:.4f} max {prt_err.max() / scale:.4f} (of the peak {scale:.3f})")
    e = err.max(axis=-1) / scale
    print(f"{pose}: LDPRT p99 {np.percentile(e, 99):.4f}")
    # Measured (of the peak): front 0.10 % mean / 1.2 % max, seam 0.11 % / 1.3 %, pole 0.2 % /
    # 6 % (p99 4 %). At the pole the lighting brings out the fit's secondary lobes: 3 lobes at
    # order 4 are not unique, so the per-vertex fit gives small band-2 lobes whose axes differ
    # between neighbouring vertices, and a triangle interpolates between them (docs/ldprt.md).
    assert err.mean() < 0.01 * scale
    assert e.max() < (0.08 if pose == "pole" else 0.03) and np.percentile(e, 99) < 0.05
    if pose == "pole":        # rest pose: both previews are right
        assert prt_err.mean() < 0.01 * scale
    else:
        assert prt_err.mean() > 0.1 * scale, "the PRT preview should be visibly wrong on the posed mesh"
        assert prt_err.mean() > 10 * err.mean()


def test_over_the_budget_the_cpu_colour_relights_the_posed_mesh(addon, clean_scene, tmp_path):
    """Order 5 with 3 lobes reads 15 attributes + the tangent: over EEVEE's 14, so the preview
    falls back to the CPU colour, relit from the lobes decoded in the pose of that moment."""
    scene = clean_scene
    grid = _posed(addon, scene, "front", order=5, lobes=3)
    assert bpy.ops.prt.setup_preview(scope="ALL") == {"FINISHED"}
    pv = grid.prt_preview
    assert (pv.product, pv.method) == ("ldprt", "CPU"), pv.note
    assert "16 attributes" in pv.note and "over EEVEE's 14-attribute limit" in pv.note
    assert grid.data.attributes.get("_prt_radiance") is not None
    want = _expected(addon, scene, "front", order=5, lobes=3)
    scale = float(want.max())
    got = _render(scene, tmp_path, "cpu5")
    err = np.abs(got - want)
    print(f"\nfront, CPU colour (order 5, 3 lobes): mean {err.mean() / scale:.4f} max {err.max() / scale:.4f}")
    assert err.mean() < 0.01 * scale and err.max() < 0.05 * scale
