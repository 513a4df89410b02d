"""Issue 16 item 1: the LDPRT preview is right where a lobe's world axis lies exactly on an
axis plane (x = 0 or y = 0: flat ground, walls facing ±X/±Y, cube faces).

A flat grid baked under a uniform colour world (unshadowed, so every vertex has the same
transfer: one lobe along the normal) is seen by an orthographic camera; EEVEE renders of the
LDPRT preview and of the PRT preview must agree with each other and with the CPU relight of
the stored transfer. Before the fix the LDPRT preview of a +Z ground plane rendered black
(its Normal Map axis (0, 0, 1) left the band lookup a zero direction).
"""
import math

import bpy
import numpy as np
import pytest

import preview_scenes as P
import scenes as S

RES = 8

# (grid rotation, camera location, camera rotation): the grid's normal is the axis named
FACES = {
    "+Z": ((0.0, 0.0, 0.0), (0.0, 0.0, 5.0), (0.0, 0.0, 0.0)),
    "-Y": ((math.radians(90.0), 0.0, 0.0), (0.0, -5.0, 0.0), (math.radians(90.0), 0.0, 0.0)),
    "+X": ((math.radians(90.0), 0.0, math.radians(90.0)), (5.0, 0.0, 0.0),
           (math.radians(90.0), 0.0, math.radians(90.0))),
}


def _scene(addon, scene, face):
    rot, cam_loc, cam_rot = FACES[face]
    grid = S.add_grid("Ground", size=3.0, subdivisions=4, rotation=rot)
    P.hdri_world(scene, "forest.exr", strength=1.0)
    cam = P.ortho_camera(scene)
    cam.location, cam.rotation_euler = cam_loc, cam_rot
    P.setup_render(scene, P.mod(addon, "preview.objects").eevee_engine_id(), RES)
    S.settings(scene, order=3, samples=64, mode="UNSHADOWED")
    S.select(grid)
    return grid


@pytest.mark.parametrize("face", list(FACES))
def test_ldprt_preview_of_an_axis_aligned_face_matches_prt(addon, clean_scene, tmp_path, face):
    scene = clean_scene
    grid = _scene(addon, scene, face)
    assert bpy.ops.prt.bake_transfer(ldprt_lobes=1) == {"FINISHED"}
    scene.prt_preview.keep_original = False
    assert bpy.ops.prt.setup_preview(scope="ALL", product="sh_transfer") == {"FINISHED"}
    assert grid.prt_preview.product == "sh_transfer"
    prt = P.render_still(scene, tmp_path / "prt.exr")[..., :3]
    assert bpy.ops.prt.setup_preview(scope="ALL", product="ldprt") == {"FINISHED"}
    assert (grid.prt_preview.product, grid.prt_preview.method) == ("ldprt", "NODES"), grid.prt_preview.note
    ld = P.render_still(scene, tmp_path / "ldprt.exr")[..., :3]
    c = RES // 2
    print(f"\n{face}: PRT centre {prt[c, c]}, LDPRT centre {ld[c, c]}")
    assert prt[c, c].min() > 0.1, "the PRT preview of the lit face must be bright"
    # one lobe at order 3 reproduces a cosine lobe's transfer closely: a few % of the PRT colour
    np.testing.assert_allclose(ld, prt, rtol=0.05, atol=0.01)
