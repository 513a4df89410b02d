"""Issue 16 item 7: ``object.prt.status`` / ``baked`` / ``stale`` agree with the product that
speaks for the object (the one its preview shows). Before the fix they always described the
vertex transfer: a posed LDPRT character read "Stale: vertex positions changed" while its LDPRT
status was fine, and a freshly baked probe volume read "Not baked"."""
import importlib

import bpy
from mathutils import Matrix

import ldprt_scenes as L
import preview_scenes as P
import volume_scenes as V


def _m(addon, name):
    return importlib.import_module(f"{addon.__name__}.{name}")


def test_posed_ldprt_character_is_baked_not_stale(addon, clean_scene):
    products = _m(addon, "addon.products")
    grid = P.add_grid("Skin", size=2.2, subdivisions=8)
    L.write_transfer(addon, grid, L.field_transfer(P.positions(grid.data)[:, :2], 3, 1))
    _arm, bone = L.add_armature(grid)
    assert bpy.ops.prt.fit_ldprt(lobes=1, scope="ALL") == {"FINISHED"}
    bone.rotation_mode = "QUATERNION"
    bone.rotation_quaternion = Matrix(L.rot_x(60.0).tolist()).to_quaternion()
    bpy.context.view_layer.update()
    assert products.status(grid, "sh_transfer").stale     # the transfer is frozen in the rest pose
    ld = products.status(grid, "ldprt")
    assert ld.baked and ld.stale == ""
    assert grid.prt.baked and not grid.prt.stale
    assert grid.prt.status == ld.text and grid.prt.status.startswith("Baked")
    assert any("PRT transfer" in line for line in products.object_status(grid).details)


def test_baked_volume_reads_baked(addon, clean_scene):
    products = _m(addon, "addon.products")
    runner = _m(addon, "addon.products.volume_sh.runner")
    scene = clean_scene
    _ground, _wall, vol, _spheres = V.wall_scene(addon, scene)
    assert not vol.prt.baked and vol.prt.status == "Not baked"
    V.volume_settings(vol, samples=16, surface_samples=4)
    r = runner.VolumeRunner(bpy.context, vol)
    assert r.run_blocking()
    r.finish()
    st = products.status(vol, "volume_sh")
    assert st.baked
    assert vol.prt.baked and not vol.prt.stale and vol.prt.status == st.text
