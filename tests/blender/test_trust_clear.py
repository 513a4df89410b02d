"""Issue 16 item 8: once no object previews LDPRT (or a transfer) any more, the shared preview
data goes with the last preview: the ``PRT LDPRT (order N, K lobes)`` groups, the ``.PRT LDPRT
T*`` band images and the ``.PRT SH Lighting`` image are not in the saved file, and re-fits at
other lobe counts do not pile up groups. Before the fix they survived ``prt.clear`` of every
LDPRT object through save and reload."""
import bpy
import pytest

import ldprt_scenes as L
import preview_scenes as P
import scenes as S


def _ours():
    groups = sorted(g.name for g in bpy.data.node_groups if g.name.startswith(("PRT LDPRT", "PRT Transfer")))
    images = sorted(i.name for i in bpy.data.images if i.name.startswith((".PRT LDPRT T", ".PRT SH Lighting")))
    return groups, images


def _ldprt_grid(addon, name, x):
    grid = P.add_grid(name, size=1.0, subdivisions=4)
    grid.location.x = x
    L.write_transfer(addon, grid, L.field_transfer(P.positions(grid.data)[:, :2], 3, 3))
    return grid


def test_refits_and_clear_leave_no_preview_data(addon, clean_scene, tmp_path):
    scene = clean_scene
    P.color_world(scene, (0.5, 0.6, 0.7))
    a = _ldprt_grid(addon, "A", 0.0)
    b = _ldprt_grid(addon, "B", 2.0)
    for lobes in (1, 2, 3):
        assert bpy.ops.prt.fit_ldprt(lobes=lobes, scope="ALL") == {"FINISHED"}
        assert bpy.ops.prt.setup_preview(scope="ALL") == {"FINISHED"}
        assert a.prt_preview.product == "ldprt"
        groups, _images = _ours()
        assert [g for g in groups if g.startswith("PRT LDPRT")] == [f"PRT LDPRT (order 3, {lobes} lobe{'s' if lobes > 1 else ''})"], groups
    # the transfer preview of one of them uses the SH lighting image
    assert bpy.ops.prt.setup_preview(scope="ALL", product="sh_transfer") == {"FINISHED"}
    assert bpy.ops.prt.setup_preview(scope="ALL") == {"FINISHED"}
    groups, images = _ours()
    assert groups and images
    S.select(a, b)
    assert bpy.ops.prt.clear() == {"FINISHED"}
    path = str(tmp_path / "cleared.blend")
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)
    assert _ours() == ([], []), _ours()
