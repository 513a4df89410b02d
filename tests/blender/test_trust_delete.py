"""Issue 16 items 3 and 4: deleting a baked object with X (``object.delete``: the object is
unlinked, not removed, and lives on while anything points at it) leaves nothing of ours behind.

3. A deleted probe volume: its probe-lit previews go (materials restored), ``prt_probe.volume``
   lets go, and after save + reload neither the volume, its packed bake atlas, nor the per-pixel
   atlas and group are in the file.
4. A deleted object whose bake lives on a helper (``.prt_<name>``): after save + reload +
   recursive orphan purge neither the helper object nor its mesh is in the file.
"""
import importlib

import bpy
import pytest

import scenes as S
import volume_scenes as V


def _m(addon, name):
    return importlib.import_module(f"{addon.__name__}.{name}")


def _reload(tmp_path, name):
    path = str(tmp_path / name)
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)
    bpy.ops.outliner.orphans_purge(do_recursive=True)
    bpy.ops.wm.save_as_mainfile(filepath=path)
    bpy.ops.wm.open_mainfile(filepath=path)


def test_deleting_a_baked_volume_drops_its_probe_lit_previews_and_data(addon, clean_scene, tmp_path):
    scene = clean_scene
    probe_lit = _m(addon, "addon.products.volume_sh.probe_lit")
    runner = _m(addon, "addon.products.volume_sh.runner")
    ground, wall, vol, spheres = V.wall_scene(addon, scene)
    V.volume_settings(vol, samples=32, surface_samples=8)
    r = runner.VolumeRunner(bpy.context, vol)
    assert r.run_blocking()
    r.finish()
    a, b = spheres["Open"], spheres["Near"]
    mats = {o.name: [s.material for s in o.material_slots] for o in (a, b)}
    probe_lit.setup(a, scene, vol, "PIXEL")
    probe_lit.setup(b, scene, vol, "OBJECT")
    vl = bpy.context.view_layer
    vl.update()
    atlas = probe_lit.atlas_image(vol)
    bake_image = _m(addon, "addon.products").get("volume_sh").writer.image(vol)
    assert atlas is not None and bake_image is not None
    names = {"vol": vol.name, "atlas": atlas.name, "bake": bake_image.name}
    S.select(vol)
    assert bpy.ops.object.delete() == {"FINISHED"}
    vl.update()
    for o in (a, b):
        assert not o.prt_probe.active, o.prt_probe.note
        assert o.prt_probe.volume is None, "the deleted volume must not be kept alive"
        assert [s.material for s in o.material_slots] == mats[o.name]
        assert "deleted" in o.prt_probe.note
    _reload(tmp_path, "vol.blend")
    assert names["vol"] not in bpy.data.objects
    assert names["atlas"] not in bpy.data.images and names["bake"] not in bpy.data.images, \
        [i.name for i in bpy.data.images]
    assert not [g.name for g in bpy.data.node_groups if g.name.startswith("PRT Probe Lit Pixel")]


def test_deleting_an_object_baked_on_a_helper_leaves_no_helper(addon, clean_scene, tmp_path):
    S.settings(clean_scene, order=2, samples=8, mode="SHADOWED")
    plane, sphere = S.sphere_over_plane()
    sub = sphere.modifiers.new("Subdivision", "SUBSURF")
    sub.levels = sub.render_levels = 1
    assert bpy.ops.prt.bake_transfer() == {"FINISHED"}
    W = _m(addon, "addon.products").get("sh_transfer").writer
    helper = W.helper_object(sphere)
    assert helper is not None
    names = (helper.name, helper.data.name)
    S.select(sphere)
    assert bpy.ops.object.delete() == {"FINISHED"}
    bpy.context.view_layer.update()
    _reload(tmp_path, "helper.blend")
    assert names[0] not in bpy.data.objects, [o.name for o in bpy.data.objects]
    assert names[1] not in bpy.data.meshes, [m.name for m in bpy.data.meshes]


def test_deleting_a_volume_with_shown_probes_removes_the_display(addon, clean_scene):
    scene = clean_scene
    runner = _m(addon, "addon.products.volume_sh.runner")
    viz = _m(addon, "addon.products.volume_sh.display")
    _ground, _wall, vol, _spheres = V.wall_scene(addon, scene)
    V.volume_settings(vol, samples=16, surface_samples=4)
    r = runner.VolumeRunner(bpy.context, vol)
    assert r.run_blocking()
    r.finish()
    vl = bpy.context.view_layer
    vol.prt_volume.show_probes = True
    vl.update()
    disp = viz.display_object(vol)
    assert disp is not None
    name = disp.name
    S.select(vol)
    assert bpy.ops.object.delete() == {"FINISHED"}
    vl.update()
    assert name not in bpy.data.objects, "the probes of a deleted volume are not drawn on"
