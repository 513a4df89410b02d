"""LDPRT in Blender: the fit from a bake or a stored transfer, tangent-space storage, the
generated UV map, the degenerate-frame fallback, bad input (nothing half-written), clear,
helper storage, export, the headless command and the band images."""
import importlib
import json
import math
import types

import bpy
import numpy as np
import pytest

import ldprt_scenes as L
import preview_scenes as P
import scenes as S


def _m(addon, name):
    return P.mod(addon, name)


def _ldprt_names(mesh):
    return sorted(a.name for a in mesh.attributes if a.name.startswith("_prt_ldprt"))


def _frames(addon, obj, uv):
    ldprt = _m(addon, "products.ldprt.fit")
    return ldprt.evaluated_frames(obj, bpy.context.evaluated_depsgraph_get(), uv)


def _grid_with_field(addon, name="Skin", order=4, lobes=3, subdivisions=8, **kw):
    grid = P.add_grid(name, size=2.0, subdivisions=subdivisions, **kw)
    xy = P.positions(grid.data)[:, :2]
    L.write_transfer(addon, grid, L.field_transfer(xy, order, lobes))
    return grid


# ---------------------------------------------------------------- fit and storage
def test_bake_with_ldprt_stores_the_fit_of_the_bake_in_tangent_space(addon, clean_scene):
    core_ldprt, tangents = _m(addon, "core.ldprt"), _m(addon, "core.tangents")
    products = _m(addon, "products")
    S.settings(clean_scene, order=3, samples=16, mode="SHADOWED")
    plane, sphere = S.sphere_over_plane()
    sphere.rotation_euler = (0.3, -0.2, 0.9)          # a rotated object: world → object frame
    assert bpy.ops.prt.bake_transfer(ldprt_lobes=2) == {"FINISHED"}
    W = products.get("ldprt").writer
    checked = 0
    for obj in (plane, sphere):
        meta = W.metadata(obj)
        assert (meta["order"], meta["lobes"], meta["axes_space"]) == (3, 2, "tangent")
        assert _ldprt_names(obj.data) == sorted(W.names(3, 2) + ["_prt_ldprt_error"])
        assert products.status(obj, "ldprt").text.startswith("Baked: 2 lobes, order 3")
        # decode with the frames of the evaluated mesh: the fit of the stored (object-space) transfer
        data = W.read(obj)
        fr = _frames(addon, obj, meta["uv_map"])
        axes = tangents.decode(data["axes_ts"], fr)
        t = products.get("sh_transfer").writer.read(obj)
        a_ref, z_ref, e_ref = core_ldprt.fit(t, 2)
        ok = ~fr.degenerate & ~fr.seam      # seams (here: the flat-shaded sphere) are approximate
        checked += int(ok.sum())
        rel = np.abs(core_ldprt.to_sh(axes, data["zh"]) - core_ldprt.to_sh(a_ref, z_ref))
        scale = np.abs(t).max()
        if ok.any():
            assert rel[ok].max() < 2e-3 * scale, rel[ok].max() / scale
        np.testing.assert_allclose(data["error"][ok], e_ref[ok], atol=2e-3)
        assert meta["error_summary"]["mean"] == pytest.approx(float(data["error"].mean()), abs=1e-6)
        assert meta["fallback_vertices"] == int(fr.degenerate.sum())
    assert checked >= len(plane.data.vertices)


def test_fit_ldprt_operator_and_clear(addon, clean_scene):
    products = _m(addon, "products")
    grid = _grid_with_field(addon)
    assert bpy.ops.prt.fit_ldprt(lobes=3, scope="ALL") == {"FINISHED"}
    W = products.get("ldprt").writer
    meta = W.metadata(grid)
    assert meta["error_summary"]["max"] < 1e-3          # the field is three lobes: nearly exact
    assert meta["uv_map"] == "UVMap" and not meta["uv_generated"] and meta["fallback_vertices"] == 0
    assert meta["source"]["order"] == 4 and meta["source"]["mode"] == "shadowed"
    # a grid's UV map gives T = +X, B = +Y, N = +Z: the tangent-space axes are the object-space
    # axes of the core fit of the stored transfer (3 lobes at order 4 are not unique: compare fits)
    t = products.get("sh_transfer").writer.read(grid)
    axes, zh, _err = _m(addon, "core.ldprt").fit(t, 3)
    got = W.read(grid)
    np.testing.assert_allclose(got["axes_ts"], axes, atol=1e-5)
    np.testing.assert_allclose(got["zh"], zh, atol=1e-5)
    # re-fit with fewer lobes replaces the layout
    assert bpy.ops.prt.fit_ldprt(lobes=1, scope="ALL") == {"FINISHED"}
    assert _ldprt_names(grid.data) == sorted(W.names(4, 1) + ["_prt_ldprt_error"])
    S.select(grid)
    assert bpy.ops.prt.clear() == {"FINISHED"}
    assert _ldprt_names(grid.data) == [] and "prt_bake" not in grid
    assert [u.name for u in grid.data.uv_layers] == ["UVMap"]


@pytest.mark.parametrize("lobes", [0, 5, -1])
def test_lobes_outside_1_to_4_are_refused(addon, clean_scene, lobes):
    grid = _grid_with_field(addon)
    before = grid["prt_bake"]
    with pytest.raises(RuntimeError, match=r"LDPRT lobes must be in 1\.\.4"):
        bpy.ops.prt.fit_ldprt(lobes=lobes, scope="ALL")
    assert grid["prt_bake"] == before and _ldprt_names(grid.data) == []
    if lobes:
        S.settings(clean_scene, order=3, samples=4)
        S.select(grid)
        with pytest.raises(RuntimeError, match=r"LDPRT lobes must be in 1\.\.4"):
            bpy.ops.prt.bake_transfer(ldprt_lobes=lobes)
        assert grid["prt_bake"] == before and _ldprt_names(grid.data) == []


def test_order_1_transfer_is_refused(addon, clean_scene):
    grid = P.add_grid("Flat", size=2.0, subdivisions=3)
    L.write_transfer(addon, grid, L.field_transfer(P.positions(grid.data)[:, :2], 2, 1)[:, :1])
    with pytest.raises(RuntimeError, match="order >= 2.*order 1"):
        bpy.ops.prt.fit_ldprt(lobes=1, scope="ALL")
    S.settings(clean_scene, order=1, samples=4)
    S.select(grid)
    with pytest.raises(RuntimeError, match="order >= 2"):
        bpy.ops.prt.bake_transfer(ldprt_lobes=1)
    assert _ldprt_names(grid.data) == [] and "ldprt" not in json.loads(grid["prt_bake"])


def test_a_stale_transfer_is_refused(addon, clean_scene):
    grid = _grid_with_field(addon)
    grid.data.vertices[0].co.z += 0.1           # edited after the bake
    grid.data.update()
    with pytest.raises(RuntimeError, match="transfer bake is stale"):
        bpy.ops.prt.fit_ldprt(lobes=1, scope="ALL")
    assert _ldprt_names(grid.data) == []


def test_a_mesh_without_uvs_gets_the_generated_uv_map(addon, clean_scene):
    products, storage = _m(addon, "products"), _m(addon, "products.ldprt.writer")
    # a closed mesh without any UV map, and a grid whose own UV map must stay untouched
    ball = S.add_sphere("Ball", radius=1.0, location=(0, 0, 0), subdivisions=3)
    bpy.ops.object.shade_smooth()
    while ball.data.uv_layers:
        ball.data.uv_layers.remove(ball.data.uv_layers[0])
    rng = np.random.default_rng(0)
    n = P.positions(ball.data).astype(np.float64)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    tilt = n + 0.3 * rng.normal(size=n.shape)
    axes = (tilt / np.linalg.norm(tilt, axis=1, keepdims=True))[:, None, :]
    zh = np.abs(rng.normal(size=(len(n), 1, 3, 3))) + 0.1
    L.write_transfer(addon, ball, _m(addon, "core.ldprt").to_sh(axes, zh))
    grid = _grid_with_field(addon, location=(3, 0, 0))
    uv_before = np.empty(len(grid.data.loops) * 2, np.float32)
    grid.data.uv_layers["UVMap"].data.foreach_get("uv", uv_before)
    assert bpy.ops.prt.fit_ldprt(lobes=1, scope="ALL") == {"FINISHED"}
    W = products.get("ldprt").writer
    meta = W.metadata(ball)
    assert meta["uv_map"] == storage.UV_NAME and meta["uv_generated"]
    assert [u.name for u in ball.data.uv_layers] == [storage.UV_NAME]
    assert ball.data.uv_layers[storage.UV_NAME].active_render
    fr = _frames(addon, ball, storage.UV_NAME)
    assert not fr.degenerate.any(), "the box projection gives every vertex a tangent frame"
    # seams only where the projection side changes
    assert meta["fallback_vertices"] == 0 and meta["seam_vertices"] == int(fr.seam.sum()) < 0.5 * len(n)
    assert meta["error_summary"]["max"] < 1e-3          # a single lobe per vertex: recovered
    # the grid kept its UV map, unchanged, and got no generated one
    uv_after = np.empty_like(uv_before)
    grid.data.uv_layers["UVMap"].data.foreach_get("uv", uv_after)
    assert [u.name for u in grid.data.uv_layers] == ["UVMap"]
    np.testing.assert_array_equal(uv_after, uv_before)
    # clear removes the generated UV map with the rest
    S.select(ball)
    assert bpy.ops.prt.clear() == {"FINISHED"}
    assert len(ball.data.uv_layers) == 0 and _ldprt_names(ball.data) == []


def _fins_mesh(name="Fins"):
    """Non-manifold: three quads sharing one edge (a book), UV map collapsed to a point."""
    verts = [(0, 0, 0), (0, 1, 0)]
    faces = []
    for i, ang in enumerate((0.0, 2.1, 4.2)):
        d = (math.cos(ang), 0.0, math.sin(ang))
        verts += [(d[0], 1, d[2]), (d[0], 0, d[2])]
        faces.append((0, 1, 2 + 2 * i, 3 + 2 * i))
    me = bpy.data.meshes.new(name)
    me.from_pydata(verts, [], faces)
    uv = me.uv_layers.new(name="UVMap")
    uv.data.foreach_set("uv", np.zeros(len(me.loops) * 2, np.float32))
    obj = bpy.data.objects.new(name, me)
    bpy.context.scene.collection.objects.link(obj)
    return obj


def test_degenerate_tangents_fall_back_to_a_lobe_on_the_normal(addon, clean_scene):
    products, tangents = _m(addon, "products"), _m(addon, "core.tangents")
    obj = _fins_mesh()
    V = len(obj.data.vertices)
    rng = np.random.default_rng(2)
    t = rng.normal(size=(V, 9, 3)).astype(np.float32)
    t[:, 0] = np.abs(t[:, 0]) + 1
    L.write_transfer(addon, obj, t)
    assert bpy.ops.prt.fit_ldprt(lobes=2, scope="ALL") == {"FINISHED"}
    W = products.get("ldprt").writer
    meta = W.metadata(obj)
    assert meta["fallback_vertices"] == V, "a collapsed UV map has no tangent anywhere"
    data = W.read(obj)
    assert np.isfinite(data["axes_ts"]).all() and np.isfinite(data["zh"]).all()
    # stored as (0, 0, ±1): the shader reconstructs ±N whatever the (missing) tangent
    np.testing.assert_allclose(np.abs(data["axes_ts"][..., 2]), 1.0, atol=1e-6)
    np.testing.assert_allclose(data["axes_ts"][..., :2], 0.0, atol=1e-6)
    assert np.all(data["zh"][:, 1:] == 0)
    fr = _frames(addon, obj, "UVMap")
    z_ref = tangents.normal_lobe(t, fr.normal)
    sign = np.sign(data["axes_ts"][:, 0, 2])
    parity = np.where(np.arange(3) % 2 == 1, -1.0, 1.0)
    want = np.where((sign < 0)[:, None, None], z_ref * parity[None, :, None], z_ref)
    np.testing.assert_allclose(data["zh"][:, 0], want, atol=1e-5)
    assert bpy.ops.prt.setup_preview(scope="ALL") == {"FINISHED"}
    assert obj.prt_preview.product == "ldprt"


def test_a_failure_while_preparing_writes_nothing(addon, clean_scene, monkeypatch):
    ldprt = _m(addon, "products.ldprt.fit")
    a = _grid_with_field(addon, "A")
    b = _grid_with_field(addon, "B", location=(3, 0, 0))
    for g in (a, b):
        g.data.uv_layers.remove(g.data.uv_layers[0])
    real = ldprt.evaluated_frames

    def failing(obj, depsgraph, uv):
        if obj.name == "B":
            raise ValueError("simulated: the evaluated mesh has no UV map")
        return real(obj, depsgraph, uv)

    monkeypatch.setattr(ldprt, "evaluated_frames", failing)
    with pytest.raises(RuntimeError, match="simulated"):
        bpy.ops.prt.fit_ldprt(lobes=1, scope="ALL")
    for g in (a, b):
        assert len(g.data.uv_layers) == 0, "the generated UV maps are removed again"
        assert _ldprt_names(g.data) == [] and "ldprt" not in json.loads(g["prt_bake"])


def test_helper_storage_follows_the_transfer_path(addon, clean_scene):
    products = _m(addon, "products")
    S.settings(clean_scene, order=3, samples=8, mode="SHADOWED")
    plane, sphere = S.sphere_over_plane()
    sub = sphere.modifiers.new("Subdivision", "SUBSURF")
    sub.levels = sub.render_levels = 1
    assert bpy.ops.prt.bake_transfer(ldprt_lobes=1) == {"FINISHED"}
    W = products.get("ldprt").writer
    assert W.metadata(sphere)["storage"] == "helper"
    names = [m.name for m in sphere.modifiers]
    assert names[0] == "Subdivision" and set(names[1:]) == {"PRT Transfer", "PRT LDPRT"}  # both copies last
    ev = S.evaluated_mesh(sphere)
    assert set(W.names(3, 1)) <= {a.name for a in ev.attributes}
    assert len(ev.vertices) == W.metadata(sphere)["vertex_count"] > len(sphere.data.vertices)
    assert products.status(sphere, "ldprt").stale == ""
    helper_name = W.helper_object(sphere).name
    S.select(sphere)
    assert bpy.ops.prt.clear() == {"FINISHED"}
    assert sphere.modifiers.get("PRT LDPRT") is None and helper_name not in bpy.data.objects


def test_deformation_is_not_staleness_but_edits_are(addon, clean_scene):
    products = _m(addon, "products")
    grid = _grid_with_field(addon)
    assert bpy.ops.prt.fit_ldprt(lobes=1, scope="ALL") == {"FINISHED"}
    _arm, bone = L.add_armature(grid)
    bone.rotation_euler = (0.8, 0.0, 0.0)
    bpy.context.view_layer.update()
    assert products.status(grid, "ldprt").stale == ""
    assert products.status(grid, "sh_transfer").stale
    key = grid.shape_key_add(name="Basis")
    k1 = grid.shape_key_add(name="Bend")
    k1.data[0].co.z += 0.3
    k1.value = 1.0
    bpy.context.view_layer.update()
    assert products.status(grid, "ldprt").stale == "" and key is not None
    grid.data.vertices[1].co.z += 0.2
    grid.data.update()
    assert "edited" in products.status(grid, "ldprt").stale


# ---------------------------------------------------------------- band images
def test_band_images_follow_the_world_and_survive_a_save(addon, clean_scene, tmp_path):
    band_images, handlers = _m(addon, "products.ldprt.band_images"), _m(addon, "handlers")
    lighting, core_attrs = _m(addon, "lighting"), _m(addon, "core.ldprt_attrs")
    grid = _grid_with_field(addon, order=3, lobes=1)
    _world, bg = P.color_world(clean_scene, color=(0.2, 0.3, 0.4), strength=1.0)
    assert bpy.ops.prt.fit_ldprt(lobes=1, scope="ALL") == {"FINISHED"}
    assert bpy.ops.prt.setup_preview(scope="ALL") == {"FINISHED"}
    imgs = band_images.existing()
    assert [i.name for i in imgs] == [".PRT LDPRT T0", ".PRT LDPRT T1", ".PRT LDPRT T2"]
    assert tuple(imgs[0].size) == (64, 34) and imgs[0].is_float

    def t0():
        px = np.empty(64 * 34 * 4, np.float32)
        imgs[0].pixels.foreach_get(px)
        return px.reshape(-1, 4)[:, :3]

    # T_0(s) = c_0 L_00 Y_00 = L_00 = √(4π) · radiance for a constant world
    c0 = math.sqrt(4 * math.pi)
    np.testing.assert_allclose(t0(), np.broadcast_to(c0 * np.array([0.2, 0.3, 0.4]), (64 * 34, 3)), rtol=1e-4)
    bg.inputs["Strength"].default_value = 2.5
    res = handlers.sync(clean_scene)             # what depsgraph_update_post runs
    assert res["lighting"] and grid.name in res["objects"]
    np.testing.assert_allclose(t0(), np.broadcast_to(c0 * np.array([0.5, 0.75, 1.0]), (64 * 34, 3)), rtol=1e-4)
    L_world = lighting.stored(clean_scene, 3)
    want = core_attrs.band_texels(L_world, 3)
    print(f"\nband refill: {band_images.stats['last_ms']:.2f} ms for 3 bands")
    assert band_images.stats["last_ms"] < 5.0
    path = tmp_path / "bands.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    bpy.ops.wm.open_mainfile(filepath=str(path))
    imgs = band_images.existing()
    assert len(imgs) == 3 and all(i.packed_file is not None for i in imgs)
    for l, img in enumerate(imgs):
        px = np.empty(64 * 34 * 4, np.float32)
        img.pixels.foreach_get(px)
        np.testing.assert_allclose(px, want[l], atol=1e-5)


# ---------------------------------------------------------------- export and the command line
def test_export_describes_the_layout_for_engines(addon, clean_scene, tmp_path):
    grid = _grid_with_field(addon, order=4, lobes=3, subdivisions=4, rotation=(0, 0, 0.3))
    assert bpy.ops.prt.fit_ldprt(lobes=3, scope="ALL") == {"FINISHED"}
    path = tmp_path / "out" / "bake.json"
    assert bpy.ops.prt.export_bake(filepath=str(path), scope="ALL") == {"FINISHED"}
    side = json.loads(path.read_text())
    assert "tangent_space" in side["ldprt"] and "_prt_ldprt_{k}_{j}" in side["ldprt"]["packing"]["attributes"]
    entry = side["objects"][0]["ldprt"]
    assert (entry["order"], entry["lobes"], entry["uv_map"]) == (4, 3, "UVMap")
    assert entry["gltf_attributes"][0] == "_PRT_LDPRT_0_0" and len(entry["gltf_attributes"]) == 12
    npz = np.load(path.parent / entry["npz"])
    V = len(grid.data.vertices)
    assert npz["axes_ts"].shape == (V, 3, 3) and npz["zh"].shape == (V, 3, 4, 3) and npz["error"].shape == (V,)
    # object-space axes = the stored tangent-space ones turned by the grid's frame (T = +X, B = +Y)
    np.testing.assert_allclose(npz["axes"], npz["axes_ts"], atol=1e-5)
    # an engine's reconstruction from the glTF: NORMAL, TANGENT (w = sign) and _PRT_LDPRT_*
    assert side["gltf"]["options"]["export_tangents"] is True
    gpath = path.parent / side["gltf"]["file"]
    gltf = json.loads(gpath.read_text())
    test_export = importlib.import_module("test_export")
    bin_data = test_export._load_bin(gltf, gpath.parent)
    prim = gltf["meshes"][0]["primitives"][0]["attributes"]
    assert "TANGENT" in prim and "_PRT_LDPRT_2_3" in prim
    acc = lambda name: test_export._accessor(gltf, bin_data, prim[name]).astype(np.float64)  # noqa: E731
    pos, nrm, tan = acc("POSITION"), acc("NORMAL"), acc("TANGENT")
    blender = np.stack([pos[:, 0], -pos[:, 2], pos[:, 1]], axis=1)
    local = P.positions(grid.data).astype(np.float64)
    idx = np.linalg.norm(blender[:, None] - local[None], axis=2).argmin(axis=1)
    bit = tan[:, 3:] * np.cross(nrm, tan[:, :3])
    for k in range(3):
        ts = np.stack([acc(f"_PRT_LDPRT_{k}_{j}")[:, 3] for j in range(3)], axis=1)
        a = ts[:, :1] * tan[:, :3] + ts[:, 1:2] * bit + ts[:, 2:] * nrm
        a /= np.linalg.norm(a, axis=1, keepdims=True)
        a_blender = np.stack([a[:, 0], -a[:, 2], a[:, 1]], axis=1)
        np.testing.assert_allclose(a_blender, npz["axes"][idx, k], atol=2e-3)
        z = acc(f"_PRT_LDPRT_{k}_1")[:, :3]
        np.testing.assert_allclose(z, npz["zh"][idx, k, 1], atol=1e-6)


def test_headless_command_bakes_fits_and_previews(addon, clean_scene, tmp_path, capsys):
    cli = importlib.import_module(addon.__name__ + ".addon.cli")
    plane, sphere = S.sphere_over_plane()
    P.color_world(clean_scene)
    src = tmp_path / "scene.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(src))
    out = tmp_path / "out.blend"
    code = cli.cli_bake([str(src), "--objects", "Plane,Sphere", "--order", "4", "--samples", "8",
                         "--bounces", "1", "--seed", "2", "--ldprt", "3", "--preview", "--output", str(out)])
    assert code == 0, capsys.readouterr().err
    bpy.ops.wm.open_mainfile(filepath=str(out))
    for name in ("Plane", "Sphere"):
        obj = bpy.data.objects[name]
        meta = json.loads(obj["prt_bake"])
        assert meta["sh_transfer"]["bounces"] == 1 and meta["sh_transfer"]["seed"] == 2
        assert (meta["ldprt"]["order"], meta["ldprt"]["lobes"]) == (4, 3)
        assert obj.prt_preview.product == "ldprt" and obj.prt_preview.method == "NODES"
        groups = {m.node_tree.nodes["PRT Preview"].node_tree.name for m in
                  (s.material for s in obj.material_slots)}
        assert groups == {"PRT LDPRT (order 4, 3 lobes)"}
    mtime = out.stat().st_mtime_ns
    assert cli.cli_bake([str(src), "--ldprt", "5", "--output", str(out)]) == 2
    assert "--ldprt" in capsys.readouterr().err and out.stat().st_mtime_ns == mtime


def test_baking_the_transfer_again_without_lobes_removes_the_old_lobes(addon, clean_scene):
    products = _m(addon, "products")
    S.settings(clean_scene, order=3, samples=8, mode="SHADOWED")
    plane, sphere = S.sphere_over_plane()
    assert bpy.ops.prt.bake_transfer(ldprt_lobes=2) == {"FINISHED"}
    P.color_world(clean_scene)
    assert bpy.ops.prt.setup_preview(scope="ALL") == {"FINISHED"}
    assert plane.prt_preview.product == "ldprt"
    S.select(plane)
    assert bpy.ops.prt.bake_transfer() == {"FINISHED"}
    assert not products.is_baked(plane, "ldprt") and _ldprt_names(plane.data) == []
    assert products.is_baked(sphere, "ldprt")            # not re-baked: keeps its lobes
    _m(addon, "handlers").sync(clean_scene)               # the preview falls back to the transfer
    assert plane.prt_preview.active and plane.prt_preview.product == "sh_transfer"
