"""Probe volumes in Blender: ``prt.bake_volume`` on a Light Probe Volume, the EXR atlas +
sidecar storage (packed or next to the .blend), metadata, staleness, copies, clearing, export,
and bad input (clear errors, nothing half-written)."""
import importlib
import json
import types

import bpy
import numpy as np
import pytest

import volume_scenes as V


@pytest.fixture
def m(addon):
    base = addon.__name__
    names = {"products": "addon.products", "volume_runner": "addon.products.volume_sh.runner",
             "volume_object": "addon.products.volume_sh.object", "volume_images": "addon.products.volume_sh.writer",
             "probe_lit": "addon.products.volume_sh.probe_lit", "volume": "core.volume", "volume_ops": "core.volume_ops"}
    return type("M", (), {k: importlib.import_module(f"{base}.{v}") for k, v in names.items()})


def _small(addon, scene, **kw):
    ground, wall, vol, spheres = V.wall_scene(addon, scene)
    V.volume_settings(vol, samples=64, surface_samples=16, **kw)
    return ground, wall, vol, spheres


def _baked_small(m, addon, scene, **kw):
    """The small wall scene with its volume baked (blocking runner): ``(ground, wall, vol,
    spheres, runner)``."""
    ground, wall, vol, spheres = _small(addon, scene, **kw)
    r = m.volume_runner.VolumeRunner(bpy.context, vol)
    assert r.run_blocking()
    r.finish()
    return ground, wall, vol, spheres, r


def test_bake_volume_operator_writes_atlas_sidecar_and_metadata(m, clean_scene, addon):
    scene = clean_scene
    ground, wall, vol, spheres = _small(addon, scene)
    V.S.select(vol)
    assert bpy.ops.prt.bake_volume() == {"FINISHED"}
    w = m.products.get("volume_sh").writer
    assert m.products.is_baked(vol, "volume_sh") and m.products.is_baked(vol)
    meta = w.metadata(vol)
    assert meta["resolution"] == list(V.RES) and meta["order"] == 3 and meta["order_in"] == 5
    assert np.allclose(meta["bounds"], [-2.2, -1.0, 0.2, 2.3, 1.0, 1.4], atol=1e-5)
    assert meta["storage"] == "packed" and meta["probes"] == 63
    # probe-lit objects are no part of the scene the probes see
    assert sorted(meta["excluded"]) == [] or set(meta["excluded"]) <= set(spheres)
    img = w.image(vol)
    assert img.packed_file is not None and img.colorspace_settings.name == "Non-Color"
    side = json.loads(img["prt_volume"])
    assert side["grid"]["resolution"] == [7, 3, 3] and side["order"] == 3 and side["order_in"] == 5
    assert side["convention"]["name"] == "real-orthonormal-condon-shortley-zup"
    assert side["channels"]["layer_count"] == 9 * 25 + 2
    assert (img.size[0], img.size[1]) == (side["atlas"]["width"], side["atlas"]["height"])
    arrays, _ = w.read_arrays(vol)
    assert arrays["matrix"].shape == (7, 3, 3, 9, 25, 3)
    assert w.stale_reason(vol) is None
    st = m.products.status(vol, "volume_sh")
    assert st.baked and st.text.startswith("Baked: 7×3×3 probes")
    assert "packed" in " ".join(st.details)
    # the transfer product knows nothing of it; the preview machinery does not preview the volume
    assert not m.products.is_baked(vol, "sh_transfer")
    assert importlib.import_module(addon.__name__ + ".addon.preview.objects").product_of(vol) is None


def test_atlas_roundtrip_equals_core_result_packed_and_file(m, clean_scene, addon, tmp_path):
    scene = clean_scene
    ground, wall, vol, spheres = _small(addon, scene)
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "scene.blend"))
    vol = bpy.data.objects["Volume"]
    w = m.products.get("volume_sh").writer
    for storage in ("packed", "file"):
        r = m.volume_runner.VolumeRunner(bpy.context, vol, storage=storage)
        assert r.run_blocking()
        r.finish()
        res = r.bake.result
        arrays, side = w.read_arrays(vol)
        for k in ("matrix", "validity", "offset"):
            assert np.array_equal(arrays[k], res[k]), (storage, k)  # float32 EXR: bit exact
        assert np.array_equal(arrays["valid"], res["valid"])
        assert w.metadata(vol)["storage"] == storage
    exr = tmp_path / "prt_volumes" / "Volume.exr"
    assert exr.is_file() and (tmp_path / "prt_volumes" / "Volume.json").is_file()
    from core import imageio

    _ch, header = imageio.read_exr_channels(str(exr))
    assert json.loads(header["prt_volume"])["grid"]["resolution"] == [7, 3, 3]
    assert w.image(vol).packed_file is None
    # one image per volume: re-baking replaced the packed one
    assert len([i for i in bpy.data.images if i.name.startswith("PRT Volume")]) == 1
    # save and reload: the file storage is found again
    bpy.ops.wm.save_mainfile()
    bpy.ops.wm.open_mainfile(filepath=str(tmp_path / "scene.blend"))
    vol = bpy.data.objects["Volume"]
    assert w.is_baked(vol) and w.stale_reason(vol) is None
    assert np.array_equal(w.read(vol), res["matrix"])


def test_staleness_copies_and_clear(m, clean_scene, addon):
    scene = clean_scene
    ground, wall, vol, spheres, r = _baked_small(m, addon, scene)
    w = m.products.get("volume_sh").writer
    vol.location.x += 0.3
    bpy.context.view_layer.update()
    assert "moved or scaled" in w.stale_reason(vol)
    vol.location.x -= 0.3
    bpy.context.view_layer.update()
    vol.data.resolution_x = 5
    assert "resolution" in w.stale_reason(vol)
    vol.data.resolution_x = 7
    assert w.stale_reason(vol) is None
    copy = vol.copy()
    scene.collection.objects.link(copy)
    assert not w.is_baked(copy) and "copy" in w.not_owned_reason(copy)
    assert w.is_baked(vol)
    img_name = w.image(vol).name
    assert m.products.clear(copy)             # a copy's clear leaves the original alone
    assert w.is_baked(vol) and img_name in bpy.data.images
    assert m.products.clear(vol)
    assert w.metadata(vol) is None and img_name not in bpy.data.images


def test_export_writes_npz_the_core_reads(m, clean_scene, addon, tmp_path):
    scene = clean_scene
    ground, wall, vol, spheres, r = _baked_small(m, addon, scene)
    export = importlib.import_module(addon.__name__ + ".addon.products")
    side = export.EXPORTERS["volume_sh"].export(bpy.context, [vol], str(tmp_path / "out.json"))
    e = side["volumes"][0]
    loaded = m.volume_ops.Volume.load(tmp_path / e["npz"])
    assert np.array_equal(loaded.matrix, r.bake.result["matrix"])
    assert (tmp_path / e["exr"]).is_file() and (tmp_path / "out.volumes.json").is_file()


def test_export_operator_exports_every_product_side_by_side(m, clean_scene, addon, tmp_path):
    """``prt.export_bake`` is the one export of the UI: a scene whose only bake is a probe
    volume exports it (it used to fail with "none of the objects has a PRT bake"), and with a
    transfer-baked mesh beside it both sidecars are written next to each other."""
    import preview_scenes as PS

    scene = clean_scene
    ground, wall, vol, spheres = _small(addon, scene)
    V.S.select(vol)
    assert bpy.ops.prt.bake_volume() == {"FINISHED"}
    path = tmp_path / "out" / "bake.json"
    assert bpy.ops.prt.export_bake(filepath=str(path), scope="ALL", write_gltf=False) == {"FINISHED"}
    side = json.loads((tmp_path / "out" / "bake.volumes.json").read_text())
    assert [e["name"] for e in side["volumes"]] == [vol.name]
    loaded = m.volume_ops.Volume.load(tmp_path / "out" / side["volumes"][0]["npz"])
    assert loaded.matrix.shape[:3] == tuple(V.RES)
    assert not path.exists()                       # no transfer bake: no transfer sidecar
    grid, _ = PS.baked_grid(addon, 3, name="Alpha", location=(0.0, 3.0, 0.0))
    assert bpy.ops.prt.export_bake(filepath=str(path), scope="ALL", write_gltf=False) == {"FINISHED"}
    transfer = json.loads(path.read_text())
    assert [e["name"] for e in transfer["objects"]] == ["Alpha"]
    assert (path.parent / transfer["objects"][0]["npz"]).is_file()
    assert json.loads((tmp_path / "out" / "bake.volumes.json").read_text())["volumes"][0]["name"] == vol.name


# ---------------------------------------------------------------- bad input
def test_bad_volume_objects_are_refused_before_anything_changes(m, clean_scene, addon):
    scene = clean_scene
    ground, wall, vol, spheres = _small(addon, scene)
    images = len(bpy.data.images)
    with pytest.raises(ValueError, match="not a Light Probe Volume"):
        m.volume_runner.VolumeRunner(bpy.context, ground)
    sphere_probe = bpy.data.objects.new("SphereProbe", bpy.data.lightprobes.new("SP", "SPHERE"))
    scene.collection.objects.link(sphere_probe)
    with pytest.raises(ValueError, match="Light Probe Sphere, not a Light Probe Volume"):
        m.volume_runner.VolumeRunner(bpy.context, sphere_probe)
    with pytest.raises(ValueError, match="No such object"):
        m.volume_runner.VolumeRunner(bpy.context, "Nope")
    vol.rotation_euler.z = 0.3
    with pytest.raises(ValueError, match="axis-aligned"):
        m.volume_runner.VolumeRunner(bpy.context, vol)
    vol.rotation_euler.z = 0.0
    with pytest.raises(ValueError, match="unknown volume_sh setting"):
        m.volume_runner.VolumeRunner(bpy.context, vol, settings={"mode": "shadowed"})
    with pytest.raises(ValueError, match="Save the .blend"):
        m.volume_runner.VolumeRunner(bpy.context, vol, storage="file")
    # the operator reports the same and changes nothing
    V.S.select(ground)
    with pytest.raises(RuntimeError, match="not a Light Probe Volume"):
        bpy.ops.prt.bake_volume()
    with pytest.raises(RuntimeError, match="not a Light Probe Volume"):
        bpy.ops.prt.bake_volume(volume="Ground")
    assert len(bpy.data.images) == images and "prt_bake" not in vol and "prt_bake" not in ground


def test_probe_lit_bad_input(m, clean_scene, addon):
    scene = clean_scene
    ground, wall, vol, spheres = _small(addon, scene)
    lit = spheres["Open"]
    with pytest.raises(ValueError, match="is not baked"):
        m.probe_lit.check(lit, vol)
    r = m.volume_runner.VolumeRunner(bpy.context, vol)
    assert r.run_blocking()
    r.finish()
    bpy.ops.object.empty_add(location=(0, 0, 1))
    empty = bpy.context.object
    mats = [s.material for s in lit.material_slots]
    with pytest.raises(RuntimeError, match="only mesh objects can be probe-lit"):
        bpy.ops.prt.setup_probe_lit(objects=f"{lit.name},{empty.name}", volume=vol.name)
    with pytest.raises(RuntimeError, match="not a Light Probe Volume"):
        bpy.ops.prt.setup_probe_lit(objects=lit.name, volume=ground.name)
    # nothing half-written: the good object of the failed call was not touched
    assert [s.material for s in lit.material_slots] == mats and not lit.prt_probe.active
    assert bpy.ops.prt.setup_probe_lit(objects=lit.name, volume=vol.name) == {"FINISHED"}
    assert lit.prt_probe.active and lit.prt_probe.mode == "OBJECT"
    assert bpy.ops.prt.remove_probe_lit(scope="ALL") == {"FINISHED"}
    assert [s.material for s in lit.material_slots] == mats and lit.prt_probe.mode == "NONE"


def test_probe_display_toggle_draws_spheres_marks_invalid_and_never_renders(m, clean_scene, addon):
    scene = clean_scene
    ground, wall, vol, spheres = _small(addon, scene)
    # a closed box around one probe row makes probes invalid (inside geometry)
    bpy.ops.mesh.primitive_cube_add(size=0.4, location=(-1.45, 0.0, 0.8))
    vol.prt_volume.virtual_offset = False  # keep it inside
    r = m.volume_runner.VolumeRunner(bpy.context, vol)
    assert r.run_blocking()
    r.finish()
    valid = r.bake.result["valid"]
    assert not valid.all()
    viz = importlib.import_module(addon.__name__ + ".addon.products.volume_sh.display")
    vol.prt_volume.show_probes = True   # the update callback draws it
    disp = viz.display_object(vol)
    assert disp is not None and disp.hide_render and disp.hide_select
    nv = len(disp.data.vertices) // 63
    col = np.empty(len(disp.data.vertices) * 4, np.float32)
    disp.data.attributes[viz.COLOR_ATTR].data.foreach_get("color", col)
    col = col.reshape(63, nv, 4)[..., :3]
    flat_valid = valid.reshape(-1)
    assert np.allclose(col[~flat_valid], viz.INVALID_COLOR)
    assert (col[flat_valid].max(axis=2) > 0.01).all()          # shaded by the probe's light
    # the display is no part of a bake
    r2 = m.volume_runner.VolumeRunner(bpy.context, vol)
    assert disp.name not in {o.name for o, _ in r2._pairs}
    vol.prt_volume.show_probes = False
    assert viz.display_object(vol) is None


def test_probe_lit_handler_keeps_an_index_of_its_objects(m, clean_scene, addon):
    """The probe-lit handler looks at its own objects only: an unrelated edit scans nothing,
    the lit object still follows its moves, and duplicates, set-up, removal and the Show
    Probes toggle are all seen (the objects are found again after each of them)."""
    scene = clean_scene
    ground, wall, vol, spheres, r = _baked_small(m, addon, scene)
    lit = spheres["Open"]
    m.probe_lit.setup(lit, scene, vol, "OBJECT")
    vl = bpy.context.view_layer
    vl.update()
    st = m.probe_lit.stats
    assert m.probe_lit._probe_users(scene)[0] == [lit]
    scans, updates = st["scans"], st["object_updates"]
    for _ in range(3):                                   # unrelated edits: no scan, no write
        ground.location.x += 0.01
        vl.update()
    assert st["scans"] == scans and st["object_updates"] == updates
    lit.location.x += 0.3                                # the lit object follows its moves
    vl.update()
    assert st["object_updates"] > updates and st["scans"] == scans
    dup = lit.copy()                                     # Shift+D: a collection update
    scene.collection.objects.link(dup)
    vl.update()
    assert st["scans"] > scans and set(m.probe_lit._probe_users(scene)[0]) == {lit, dup}
    vol.prt_volume.show_probes = True                    # the toggle is seen at once
    assert m.probe_lit._probe_users(scene)[1] == [vol]
    assert bpy.ops.prt.remove_probe_lit.poll()
    m.probe_lit.remove(lit)
    m.probe_lit.remove(dup)
    assert m.probe_lit._probe_users(scene)[0] == []
    bpy.context.view_layer.objects.active = ground
    assert not bpy.ops.prt.remove_probe_lit.poll()      # nothing probe-lit: the button is off


def test_clearing_the_volume_removes_its_probe_lit_previews(m, clean_scene, addon):
    """A probe-lit preview whose volume bake is cleared (or whose volume is deleted) goes, its
    materials restored and its mode kept; one whose volume is only stale stays, with a note."""
    scene = clean_scene
    ground, wall, vol, spheres, r = _baked_small(m, addon, scene)
    a, b = spheres["Open"], spheres["Near"]
    mats = {o.name: [s.material for s in o.material_slots] for o in (a, b)}
    for o in (a, b):
        m.probe_lit.setup(o, scene, vol, "OBJECT")
    vl = bpy.context.view_layer
    vl.update()
    vol.location.x += 0.2                                 # stale, still baked: kept
    vl.update()
    assert a.prt_probe.active and b.prt_probe.active
    vol.location.x -= 0.2
    vl.update()
    assert m.products.clear(vol)                          # the bake goes: the previews go
    vl.update()
    for o in (a, b):
        assert not o.prt_probe.active and o.prt_probe.mode == "OBJECT"
        assert [s.material for s in o.material_slots] == mats[o.name]
        assert "has no bake" in o.prt_probe.note
    assert m.probe_lit._probe_users(scene)[0] == []


def test_probe_display_recolours_in_place_on_a_lighting_change(m, clean_scene, addon):
    """Shown probes follow the lighting by recolouring the same mesh (it used to be rebuilt,
    and each probe shaded in a Python loop: 1.5 s per lighting change at 32³), with the colours
    a full rebuild gives."""
    scene = clean_scene
    ground, wall, vol, spheres, r = _baked_small(m, addon, scene)
    viz = importlib.import_module(addon.__name__ + ".addon.products.volume_sh.display")
    vol.prt_volume.show_probes = True
    vl = bpy.context.view_layer
    vl.update()
    disp = viz.display_object(vol)
    mesh = disp.data.as_pointer()

    def colours():
        c = np.empty(len(disp.data.vertices) * 4, np.float32)
        disp.data.attributes[viz.COLOR_ATTR].data.foreach_get("color", c)
        return c

    before = colours()
    scene.prt_light.auto_update = True
    next(o for o in scene.objects if o.type == "LIGHT").rotation_euler.x += 0.6
    vl.update()
    after = colours()
    assert disp.data.as_pointer() == mesh                 # recoloured, not rebuilt
    assert np.abs(after - before).max() > 1e-3            # the new lighting shows
    viz.remove(vol)                                       # a full rebuild under the same lighting
    L = m.probe_lit._scene_lighting(scene, None)
    viz.refresh(vol, m.probe_lit.volume_state(vol), L, m.probe_lit._lighting_key(scene), force=True)
    disp = viz.display_object(vol)
    np.testing.assert_allclose(colours(), after, atol=1e-6)


def test_volume_panels_draw(m, clean_scene, addon):
    import test_bake_panels as TP

    scene = clean_scene
    ground, wall, vol, spheres = _small(addon, scene)
    V.S.select(vol)
    log = TP._draw_all(addon, bpy.context)
    assert any(k == "label" and "Not baked" in t for k, t, *_ in log)
    r = m.volume_runner.VolumeRunner(bpy.context, vol)
    assert r.run_blocking()
    r.finish()
    log = TP._draw_all(addon, bpy.context)
    assert any(k == "label" and t.startswith("Baked: 7×3×3 probes") for k, t, *_ in log)
    V.S.select(spheres["Open"])
    log = TP._draw_all(addon, bpy.context)
    assert any(k == "operator" and "prt.setup_probe_lit" in str(t) for k, t, *_ in log)


def test_modal_esc_cancels_volume_bake_and_writes_nothing(m, clean_scene, addon):
    modal = importlib.import_module(addon.__name__ + ".addon.modal")
    op_mod = importlib.import_module(addon.__name__ + ".operators.bake_volume")
    import test_bake_modal as TM

    scene = clean_scene
    ground, wall, vol, spheres = _small(addon, scene)
    ctx = bpy.context
    fake = types.SimpleNamespace(reports=[])
    for name in modal.BakeModalMixin.DRIVER_METHODS:
        setattr(fake, name, types.MethodType(getattr(op_mod.PRT_OT_bake_volume, name), fake))
    fake.report = lambda level, msg: fake.reports.append((set(level), msg))
    fake._runner = m.volume_runner.VolumeRunner(ctx, vol, settings={"samples": 64, "chunk_rays": 256})
    modal._active = fake._runner
    fake._timer = ctx.window_manager.event_timer_add(0.1, window=ctx.window)
    modal.BUDGET = 0.0
    try:
        for _ in range(4):
            assert fake.modal(ctx, TM._timer_event(fake)) == {"RUNNING_MODAL"}
            assert "prt_bake" not in vol
        assert fake.modal(ctx, types.SimpleNamespace(type="ESC", value="PRESS", timer=None)) == {"CANCELLED"}
    finally:
        modal.BUDGET = 0.1
    assert fake._runner.cancelled and "prt_bake" not in vol and modal.active_runner() is None
    assert not [i for i in bpy.data.images if i.name.startswith("PRT Volume")]
    # and driven to the end it writes the volume in one go
    fake._runner = m.volume_runner.VolumeRunner(ctx, vol, settings={"samples": 64, "chunk_rays": 256})
    modal._active = fake._runner
    fake._timer = ctx.window_manager.event_timer_add(0.1, window=ctx.window)
    for _ in range(10000):
        st = fake.modal(ctx, TM._timer_event(fake))
        if st != {"RUNNING_MODAL"}:
            break
    assert st == {"FINISHED"} and m.products.is_baked(vol, "volume_sh")
    assert any("Baked probe volume Volume" in msg for _, msg in fake.reports)
