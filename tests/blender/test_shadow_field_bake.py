"""``prt.bake_shadow_field`` (addon/products/shadow_field/): the stored EXR images and sidecar
give back exactly the core's field of the caster's object-space mesh, a re-bake replaces the
images, the caster leaves the static bakes, bad input is refused with the reason."""
import bpy
import numpy as np
import pytest

from tests.blender import scenes

SETTINGS = dict(order=3, shells=4, pca=8, resolution=4, samples=32)


def _addon_mod(addon, name):
    import importlib

    return importlib.import_module(f"{addon.__name__}.{name}")


def test_bake_stores_the_core_field_and_marks_the_caster_dynamic(clean_scene, addon):
    plane = scenes.add_grid("Ground", size=6.0)
    ball = scenes.add_sphere("Ball", radius=0.5, location=(0.3, 0.0, 1.2))
    ball.rotation_euler = (0.0, 0.0, 0.7)
    ball.scale = (1.5, 1.5, 1.5)  # object space is baked: the transform is the runtime's business
    assert bpy.ops.prt.bake_shadow_field(objects="Ball", **SETTINGS) == {"FINISHED"}
    assert ball.prt_shadow_caster and not plane.prt_shadow_caster
    st = _addon_mod(addon, "addon.products.shadow_field.writer")
    run = _addon_mod(addon, "addon.products.shadow_field.runner")
    core_sf = _addon_mod(addon, "core.shadow_field")
    field = st.read(ball)
    v, f = run.object_mesh(ball, bpy.context.evaluated_depsgraph_get())
    want = core_sf.ShadowField.from_result(core_sf.bake(v, f, core_sf.ShadowFieldSettings(**SETTINGS)))
    for k in ("ao_slope", "prv_mean", "prv_basis", "prv_weights", "mom_basis", "mom_weights"):
        assert np.array_equal(getattr(field, k), getattr(want, k)), k
    images = [i for i in bpy.data.images if i.name.startswith("PRT Shadow Ball")]
    assert len(images) == 1 + 2 + 6 and all(i.packed_file is not None and i.colorspace_settings.is_data
                                            for i in images)
    # a re-bake replaces the images instead of piling up copies
    assert bpy.ops.prt.bake_shadow_field(objects="Ball", **SETTINGS) == {"FINISHED"}
    assert len([i for i in bpy.data.images if i.name.startswith("PRT Shadow Ball")]) == 9
    w = st.WRITER
    assert w.is_baked(ball) and w.stale_reason(ball) is None
    # the caster is dynamic: no part of the ground's static bake
    ext = _addon_mod(addon, "addon.extract")
    assert ext.effective_role(ball, selected=False) is None
    assert ext.effective_role(plane, selected=True) == "receiver"


def test_bad_input_is_refused_with_the_reason(clean_scene, addon):
    scenes.add_grid("Ground")
    bpy.ops.object.empty_add()
    bpy.context.object.name = "Empty"
    with pytest.raises(RuntimeError, match="not a mesh"):
        bpy.ops.prt.bake_shadow_field(objects="Empty", **SETTINGS)
    with pytest.raises(RuntimeError, match="No object named"):
        bpy.ops.prt.bake_shadow_field(objects="Nope", **SETTINGS)
    with pytest.raises(RuntimeError, match="pca 40 exceeds"):
        bpy.ops.prt.bake_shadow_field(objects="Ground", order=4, pca=40)
    with pytest.raises(RuntimeError, match="Save the .blend first"):
        bpy.ops.prt.bake_shadow_field(objects="Ground", storage="FILE", **SETTINGS)
    assert not any(i.name.startswith("PRT Shadow") for i in bpy.data.images)


def test_cancel_between_chunks_writes_nothing(clean_scene, addon):
    """Esc (the modal driver's cancel) between chunks: no image, no metadata, no caster flag."""
    scenes.add_grid("Ground")
    ball = scenes.add_sphere("Ball", radius=0.5, location=(0, 0, 1.2))
    run = _addon_mod(addon, "addon.products.shadow_field.runner")
    r = run.ShadowFieldRunner(bpy.context, ["Ball"], dict(SETTINGS, chunk_rays=256, workers=1))
    for _ in range(3):
        assert r.step() is not None
    assert 0.0 < r.fraction < 1.0 and "trace" in r.status_text()
    r.cancel()
    assert r.step() is None and not r.done
    with pytest.raises(RuntimeError, match="not completed"):
        r.finish()
    assert not ball.prt_shadow_caster and "prt_bake" not in ball
    assert not any(i.name.startswith("PRT Shadow") for i in bpy.data.images)


def test_file_storage_next_to_the_blend(clean_scene, addon, tmp_path):
    scenes.add_grid("Ground")
    ball = scenes.add_sphere("Ball", radius=0.5, location=(0, 0, 1.2))
    bpy.ops.wm.save_as_mainfile(filepath=str(tmp_path / "s.blend"))
    assert bpy.ops.prt.bake_shadow_field(objects="Ball", storage="FILE", **SETTINGS) == {"FINISHED"}
    folder = tmp_path / "prt_shadow" / "Ball"
    assert (folder / "Ball.shadow.json").is_file() and len(list(folder.glob("*.exr"))) == 9
    st = _addon_mod(addon, "addon.products.shadow_field.writer")
    exr = _addon_mod(addon, "core.shadow_field_exr")
    a, b = st.read(ball), exr.read_images(folder, "Ball")
    assert np.array_equal(a.prv_weights, b.prv_weights) and np.array_equal(a.mom_weights, b.mom_weights)
    assert not any(i.packed_file for i in bpy.data.images if i.name.startswith("PRT Shadow Ball"))


def test_export_writes_each_casters_exr_set_and_a_listing(clean_scene, addon, tmp_path):
    scenes.add_grid("Ground")
    ball = scenes.add_sphere("Ball", radius=0.5, location=(0.2, 0, 1.2))
    assert bpy.ops.prt.bake_shadow_field(objects="Ball", **SETTINGS) == {"FINISHED"}
    export = _addon_mod(addon, "addon.export")
    products = _addon_mod(addon, "addon.products")
    done = export.export_products(bpy.context, [ball], str(tmp_path / "scene.gltf"), products.PRODUCTS.values())
    assert set(done) == {"shadow_field"}
    import json

    doc = json.loads((tmp_path / "scene.shadows.json").read_text())
    assert doc["casters"][0]["name"] == "Ball" and abs(doc["casters"][0]["matrix_world"][0][3] - 0.2) < 1e-6
    exr = _addon_mod(addon, "core.shadow_field_exr")
    st = _addon_mod(addon, "addon.products.shadow_field.writer")
    back = exr.read_images(tmp_path, "scene.shadow.Ball")
    assert np.array_equal(back.prv_weights, st.read(ball).prv_weights)


def test_an_edited_caster_is_stale(clean_scene, addon):
    ball = scenes.add_sphere("Ball", radius=0.5, location=(0, 0, 1.2), subdivisions=1)
    assert bpy.ops.prt.bake_shadow_field(objects="Ball", **SETTINGS) == {"FINISHED"}
    w = _addon_mod(addon, "addon.products.shadow_field.writer").WRITER
    assert w.stale_reason(ball) is None
    ball.data.vertices.add(1)
    assert "changed since the bake" in w.stale_reason(ball)
    products = _addon_mod(addon, "addon.products")
    assert products.status(ball, "shadow_field").stale
    assert products.clear(ball) and not w.is_baked(ball)
    assert not any(i.name.startswith("PRT Shadow") for i in bpy.data.images)
