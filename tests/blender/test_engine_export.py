"""``prt-bake … --export DIR --engine E``: the engine export contract (docs/engines.md), checked
as written: a validator-clean .glb whose transfer is in the engine's frame (compared with the
bake's own npz converted by an independent route), the vendor extension, the index map back to
the bake's vertices, a volume npz that ``core.cli probe`` reads and the three.js probe file."""
import importlib
import json
import pathlib
import subprocess
import sys

import bpy
import numpy as np
import pytest

import preview_scenes as PS
import volume_scenes as V
from test_export import NODE_PREFIX, SCRIPT, _ensure_validator

ROOT = pathlib.Path(__file__).resolve().parents[2]


def _bake_arrays(path, name):
    """The arrays of mesh ``name`` in an export npz (a ``core.cli`` bake file: ``NAME/key``)."""
    with np.load(path) as d:
        return {k[len(name) + 1:]: d[k] for k in d.files if k.startswith(name + "/")}


@pytest.fixture
def cli(addon):
    return importlib.import_module(addon.__name__ + ".addon.cli")


@pytest.fixture
def core(addon):
    return lambda name: importlib.import_module(f"{addon.__name__}.core.{name}")


@pytest.fixture
def scene_file(addon, clean_scene, tmp_path):
    V.wall_scene(addon, clean_scene, spheres={})
    bpy.data.objects["Wall"].rotation_euler = (0.0, 0.0, 0.3)     # runtimes turn the light per node
    bpy.data.objects["Ground"].scale = (-1.0, 1.0, 1.0)          # … mirrors included
    V.volume_settings(bpy.data.objects["Volume"], samples=16, surface_samples=8, order_in=3, bounces=0)
    PS.hdri_world(clean_scene, "studio.exr", rotation=(0.0, 0.0, 0.7))
    path = tmp_path / "scene.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(path))
    return path


def _glb(core, path):
    return core("gltf_prt").Glb(path.read_bytes())


def test_export_threejs_contract(cli, core, scene_file, tmp_path):
    out, folder = tmp_path / "baked.blend", tmp_path / "engine"
    code = cli.cli_bake([str(scene_file), "--objects", "Ground,Wall", "--order", "3", "--samples", "16",
                         "--ldprt", "1", "--volume", "Volume", "--order-in", "3", "--output", str(out),
                         "--export", str(folder), "--engine", "threejs"])
    assert code == 0
    engines = core("engines")
    glb_path = folder / "baked.glb"
    # Khronos validator: no errors, no warnings (infos: unused TANGENT/TEXCOORD, the unknown extension)
    node = _ensure_validator()
    proc = subprocess.run([node, str(SCRIPT), str(NODE_PREFIX), str(glb_path)], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr
    issues = json.loads(proc.stdout)["issues"]
    assert issues["numErrors"] == 0 and issues["numWarnings"] == 0, json.dumps(issues["messages"][:10], indent=1)
    glb = _glb(core, glb_path)
    ext = glb.doc["extensions"]["PRTBAKER_radiance_transfer"]
    assert "PRTBAKER_radiance_transfer" in glb.doc["extensionsUsed"]
    assert ext["engine"]["engine"] == "threejs" and ext["convention"]["condon_shortley_phase"] is False
    assert set(ext["products"]) == {"sh_transfer", "ldprt"}
    side = json.loads((folder / "baked.json").read_text())
    npz = {e["name"]: _bake_arrays(folder / e["npz"], e["name"]) for e in side["objects"]}
    assert all(e["ldprt"]["error_attribute"]["gltf"] == "_PRT_LDPRT_ERROR" for e in side["objects"])
    seen = set()
    for node_ in glb.doc["nodes"]:
        if node_.get("name") not in npz:
            continue
        data = npz[node_["name"]]
        for prim in glb.doc["meshes"][node_["mesh"]]["primitives"]:
            pext = prim["extensions"]["PRTBAKER_radiance_transfer"]
            attrs = prim["attributes"]
            vmap = glb.read(attrs[pext["vertex_map"]])[:, 0].astype(np.int64)
            pos = glb.read(attrs["POSITION"])
            # the map points at the bake vertex at the same place (glTF (x, z, -y) of Blender's)
            back = np.stack([pos[:, 0], -pos[:, 2], pos[:, 1]], 1)
            np.testing.assert_array_equal(back, data["positions"][vmap])
            T = core("gltf_prt").read_transfer(glb, attrs, pext["order"])
            # independent route: rotate each bake vertex's transfer with the SH rotation of the
            # frame change (sh_rotate's general matrix) and flip the odd-|m| signs
            R = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])
            Dm = core("sh_rotate").rotation_matrix(R, 3) * engines.cs_signs(3)[:, None]
            want = np.einsum("ij,vjc->vic", Dm, data["transfer"][vmap].astype(np.float64))
            np.testing.assert_allclose(T, want, atol=1e-6)
            assert pext["ldprt"]["lobes"] == 1
            assert "_PRT_LDPRT_ERROR" in attrs and pext["ldprt"]["error"] == "_PRT_LDPRT_ERROR"
            ld_npz = _bake_arrays(folder / next(e for e in side["objects"] if e["name"] == node_["name"])["ldprt"]["npz"],
                                  node_["name"])
            np.testing.assert_allclose(glb.read(attrs["_PRT_LDPRT_ERROR"])[:, 0], ld_npz["error"][vmap], atol=1e-7)
            seen.add(node_["name"])
    assert seen == {"Ground", "Wall"}
    # volume: the project's npz (core.cli probe reads it) and the three.js file
    vnpz = folder / "Volume.volume.npz"
    probe = subprocess.run([sys.executable, "-m", "core.cli", "probe", str(vnpz), "--env",
                            str(PS.studio_light("studio.exr")), "--at", "0,0,0.8"], cwd=ROOT,
                           capture_output=True, text=True, timeout=120)
    assert probe.returncode == 0, probe.stderr
    assert len(json.loads(probe.stdout)["probes"][0]["coefficients"]) == 9
    three = json.loads((folder / "Volume.three.json").read_text())
    vol = core("volume_ops").Volume.load(vnpz)
    pts = core("volume").Grid.from_bounds(vol.metadata["bounds"], vol.metadata["resolution"]).points().reshape(-1, 3)
    np.testing.assert_allclose(three["positions"], np.stack([pts[:, 0], pts[:, 2], -pts[:, 1]], 1), atol=1e-6)
    bpy.ops.wm.open_mainfile(filepath=str(out))
    L = importlib.import_module(cli.__name__.rsplit(".", 1)[0] + ".lighting").stored(bpy.context.scene, 3)
    R = vol.relight(L).reshape(len(pts), 9, 3)
    for p in (0, len(pts) // 2, len(pts) - 1):
        # three.js's own layout of the same probe: rotate then drop the CS sign, coefficient-major
        R3 = (Dm @ R[p].astype(np.float64)).reshape(27)
        np.testing.assert_allclose(three["sh"][p], R3, atol=2e-6 * max(1.0, np.abs(R3).max()))
    assert len(three["matrices"]) == len(pts) and np.array(three["matrices"][0]).shape == (9, 9, 3)
    _threejs_runtime_relights_like_the_core(core, folder, side, npz, L, vol, pts, three)


def _threejs_runtime_relights_like_the_core(core, folder, side, npz, L, vol, pts, three):
    """runtimes/threejs/prt.js on the file as three.js's GLTFLoader reads it, against core.relight
    on the bake's npz (lighting turned into each object's frame by core.frames)."""
    sys.path.insert(0, str(ROOT))
    from tests.engines.nodeenv import run_node

    engines, frames = core("engines"), core("frames")
    L3 = engines.threejs_sh3(L)                    # the scene light as three.js holds it
    out = run_node(ROOT / "tests" / "engines" / "three_relight.mjs",
                   {"glb": str(folder / "baked.glb"), "light": L3.tolist(), "ldprt": True,
                    "volume": str(folder / "Volume.three.json"), "at": [three["positions"][5]]},
                   extra_files=[(ROOT / "runtimes" / "threejs" / "prt.js", "prt.js")])
    by = {e["name"]: e for e in side["objects"]}
    for name, got in out["meshes"].items():
        R = frames.world_rotation(np.array(by[name]["matrix_world"]))
        L_obj = frames.sh_to_frame(L, R)
        want = core("relight").exit_radiance(npz[name]["transfer"], L_obj)
        vmap = np.array(got["vertex"], dtype=np.int64)
        rad = np.array(got["radiance"]).reshape(-1, 3)
        np.testing.assert_allclose(rad, want[vmap], atol=2e-5 * np.abs(want).max())
        ld = _bake_arrays(folder / by[name]["ldprt"]["npz"], name)
        want_ld = core("ldprt").exit_radiance(ld["axes"], ld["zh"], L_obj)
        # the glTF's own TANGENT frame rebuilds the axis (at UV seams the exporter's split
        # vertices carry their own tangents: compare away from them, as docs/ldprt.md says)
        got_ld = np.array(got["ldprt"]).reshape(-1, 3)
        close = np.abs(got_ld - want_ld[vmap]).max(axis=1) <= 2e-3 * np.abs(want_ld).max()
        assert close.mean() > 0.9, close.mean()
    np.testing.assert_allclose(np.array(out["probes"]), np.array(three["sh"]), atol=1e-5)
    np.testing.assert_allclose(out["lookup"][0], three["sh"][5], atol=1e-5)


def test_engine_that_cannot_hold_the_transfer_is_refused_before_the_bake(cli, scene_file, tmp_path, capsys):
    out, folder = tmp_path / "baked.blend", tmp_path / "engine"
    code = cli.cli_bake([str(scene_file), "--objects", "Ground", "--order", "4", "--samples", "4",
                         "--output", str(out), "--export", str(folder), "--engine", "godot"])
    err = capsys.readouterr().err
    assert code == 2
    assert "--transfer-layout mono" in err and "_CUSTOM0..3" in err
    assert not out.exists() and not folder.exists()


@pytest.mark.parametrize("engine, prefix, width", [("godot", "_CUSTOM", 4), ("unity", "TEXCOORD_", 2)])
def test_compact_mono_layout_for_engines_that_import_few_attributes(cli, core, scene_file, tmp_path, engine,
                                                                    prefix, width):
    out, folder = tmp_path / "baked.blend", tmp_path / "engine"
    assert cli.cli_bake([str(scene_file), "--objects", "Ground,Wall", "--order", "3", "--samples", "8",
                         "--output", str(out), "--export", str(folder), "--engine", engine,
                         "--transfer-layout", "mono"]) == 0
    node = _ensure_validator()
    proc = subprocess.run([node, str(SCRIPT), str(NODE_PREFIX), str(folder / "baked.glb")], capture_output=True,
                          text=True, timeout=120)
    issues = json.loads(proc.stdout)["issues"]
    assert issues["numErrors"] == 0 and issues["numWarnings"] == 0, json.dumps(issues["messages"][:10], indent=1)
    glb = _glb(core, folder / "baked.glb")
    engines = core("engines")
    side = json.loads((folder / "baked.json").read_text())
    assert side["engine"]["engine"] == engine and side["engine"]["layout"] == "mono"
    npz = {e["name"]: _bake_arrays(folder / e["npz"], e["name"]) for e in side["objects"]}
    for node_ in glb.doc["nodes"]:
        if node_.get("name") not in npz:
            continue
        for prim in glb.doc["meshes"][node_["mesh"]]["primitives"]:
            pext = prim["extensions"]["PRTBAKER_radiance_transfer"]
            names = pext["mono"]["attributes"]
            assert all(n.startswith(prefix) for n in names) and len(names) == -(-12 // width)
            packed = np.concatenate([glb.read(prim["attributes"][n]) for n in names], axis=1)[:, :12]
            vmap = glb.read(prim["attributes"]["_PRT_VERTEX"])[:, 0].astype(np.int64)
            T = engines.convert_transfer(npz[node_["name"]]["transfer"][vmap], engine).astype(np.float64)
            mono, albedo = packed[:, :9], packed[:, 9:12]
            # grey bake (no material): mono x albedo is the transfer, albedo the default 0.8 grey
            np.testing.assert_allclose(mono[:, :, None] * albedo[:, None, :], T, atol=1e-6)
            assert pext["mono"]["max_relative_error"] < 1e-5


def test_export_bake_operator_engine_choice(addon, core, clean_scene, tmp_path):
    obj, _T = PS.baked_grid(addon, 3, name="Alpha", rotation=(0.0, 0.0, 0.4))
    PS.hdri_world(clean_scene, "studio.exr")
    path = tmp_path / "ui" / "scene.json"
    assert bpy.ops.prt.export_bake(filepath=str(path), scope="ALL", engine="unreal") == {"FINISHED"}
    glb = _glb(core, tmp_path / "ui" / "scene.glb")
    ext = glb.doc["extensions"]["PRTBAKER_radiance_transfer"]
    assert ext["engine"]["engine"] == "unreal" and ext["engine"]["unit_scale"] == 100.0
    side = json.loads(path.read_text())
    assert side["engine"]["engine"] == "unreal"
    # Godot cannot hold order-3 RGB transfer: the operator says which option fits, writes no glb
    with pytest.raises(RuntimeError, match="--transfer-layout mono"):
        bpy.ops.prt.export_bake(filepath=str(tmp_path / "g" / "scene.json"), scope="ALL", engine="godot")
    assert not (tmp_path / "g" / "scene.glb").exists()


def test_export_bake_as_collection_exporter(addon, core, clean_scene, tmp_path):
    obj, _T = PS.baked_grid(addon, 3, name="Alpha")
    PS.hdri_world(clean_scene, "studio.exr")
    coll = bpy.data.collections.new("Props")
    clean_scene.collection.children.link(coll)
    for c in list(obj.users_collection):
        c.objects.unlink(obj)
    coll.objects.link(obj)
    lc = bpy.context.view_layer.layer_collection.children["Props"]
    bpy.context.view_layer.active_layer_collection = lc
    assert bpy.ops.collection.exporter_add(name="PRT_FH_export_bake") == {"FINISHED"}
    props = coll.exporters[0].export_properties
    props.filepath = str(tmp_path / "coll" / "props.json")
    props.engine = "threejs"
    (tmp_path / "coll").mkdir()
    assert bpy.ops.collection.export_all() == {"FINISHED"}
    ext = _glb(core, tmp_path / "coll" / "props.glb").doc["extensions"]["PRTBAKER_radiance_transfer"]
    assert ext["engine"]["engine"] == "threejs"


def test_blenders_own_gltf_export_carries_the_extension_when_asked(addon, core, clean_scene, tmp_path):
    obj, _T = PS.baked_grid(addon, 3, name="Alpha", rotation=(0.0, 0.0, 0.4))
    PS.hdri_world(clean_scene, "studio.exr")
    W = PS.writer(addon)
    stored = W.read(obj).astype(np.float64)                   # (V, 9, 3) object frame
    path = tmp_path / "own.glb"
    for asked in (False, True):
        clean_scene.prt_gltf_extension = asked
        assert bpy.ops.export_scene.gltf(filepath=str(path), export_format="GLB", export_attributes=True) == {"FINISHED"}
        glb = _glb(core, path)
        has = "PRTBAKER_radiance_transfer" in glb.doc.get("extensionsUsed", [])
        assert has == asked
    assert glb.doc["extensionsUsed"].count("PRTBAKER_radiance_transfer") == 1
    node = _ensure_validator()
    proc = subprocess.run([node, str(SCRIPT), str(NODE_PREFIX), str(path)], capture_output=True, text=True, timeout=120)
    issues = json.loads(proc.stdout)["issues"]
    assert issues["numErrors"] == 0 and issues["numWarnings"] == 0, json.dumps(issues["messages"][:10], indent=1)
    prim = glb.doc["meshes"][0]["primitives"][0]
    assert prim["extensions"]["PRTBAKER_radiance_transfer"]["order"] == 3
    T = core("gltf_prt").read_transfer(glb, prim["attributes"], 3)
    pos = glb.read(prim["attributes"]["POSITION"])
    back = np.stack([pos[:, 0], -pos[:, 2], pos[:, 1]], 1)
    vidx = np.array([np.argmin(np.linalg.norm(PS.positions(obj.data) - p, axis=1)) for p in back])
    R = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])
    want = np.einsum("ij,vjc->vic", core("sh_rotate").rotation_matrix(R, 3), stored[vidx])
    np.testing.assert_allclose(T, want, atol=1e-6)


def test_texel_export_writes_the_ldprt_maps(addon, clean_scene, tmp_path):
    import scenes as S
    import test_texel_render as R

    scene, plane, _suz = R._scene(clean_scene, rotation_z=0.5)
    S.select(plane)
    S.settings(scene, order=3, samples=16, mode="SHADOWED")
    assert bpy.ops.prt.bake_texels(resolution=16, margin=2, ldprt_lobes=1) == {"FINISHED"}
    ee = importlib.import_module(addon.__name__ + ".addon.engine_export")
    done = ee.export(bpy.context, [plane], str(tmp_path / "tex"), "scene", "threejs")
    index = json.loads((tmp_path / "tex" / "scene.texels.json").read_text())
    side = json.loads((tmp_path / "tex" / index["objects"][0]["sidecar"]).read_text())
    assert side["files"]["axes_tangent"] and len(side["files"]["zh"]) == 3     # one lobe, bands 0..2
    for entry in side["files"]["zh"] + side["files"]["axes_tangent"]:
        assert (tmp_path / "tex" / index["objects"][0]["folder"] / entry["file"]).is_file()
    assert any(f.endswith("scene.texels.json") for f in done["files"])
    assert index["engine"]["engine"] == "threejs" and "threejs" in side["frame"]
    # the transfer images hold the three.js-converted transfer of the stored images
    W = importlib.import_module(addon.__name__ + ".addon.products").get("sh_transfer_texel").writer
    stored = W.read_arrays(plane)["transfer"]
    imageio = importlib.import_module(addon.__name__ + ".core.imageio")
    entry = side["files"]["transfer"][0]
    px = imageio.read_exr_channels(str(tmp_path / "tex" / index["objects"][0]["folder"] / entry["file"]))[0]
    engines = importlib.import_module(addon.__name__ + ".core.engines")
    conv = engines.convert_transfer(stored, "threejs")
    for ch, where in entry["channels"].items():
        k, c = where["index"]
        np.testing.assert_allclose(px[ch], conv[:, :, k, c], atol=1e-6)


@pytest.mark.parametrize("extra, needle", [
    (["--engine", "threejs"], "--engine needs --export DIR"),
    (["--transfer-layout", "mono"], "--transfer-layout needs --export DIR"),
    (["--export", "FILE"], "is not a folder"),
    (["--export", "MISSING/deeper/dir"], "--export"),
])
def test_export_usage_errors(cli, scene_file, tmp_path, capsys, extra, needle):
    (tmp_path / "FILE").write_text("x")
    extra = [str(tmp_path / a) if a in ("FILE", "MISSING/deeper/dir") else a for a in extra]
    out = tmp_path / "baked.blend"
    assert cli.cli_bake([str(scene_file), "--objects", "Ground", "--samples", "4", "--output", str(out), *extra]) == 2
    assert needle in capsys.readouterr().err
    assert not out.exists()


def test_order2_rgb_is_packed_for_godot(cli, core, scene_file, tmp_path):
    out, folder = tmp_path / "baked.blend", tmp_path / "engine"
    assert cli.cli_bake([str(scene_file), "--objects", "Ground", "--order", "2", "--samples", "8",
                         "--output", str(out), "--export", str(folder), "--engine", "godot"]) == 0
    glb = _glb(core, folder / "baked.glb")
    prim = glb.doc["meshes"][0]["primitives"][0]
    pk = prim["extensions"]["PRTBAKER_radiance_transfer"]["packed"]
    assert pk["attributes"] == ["_CUSTOM0", "_CUSTOM1", "_CUSTOM2"] and pk["floats"] == 12
    flat = np.concatenate([glb.read(prim["attributes"][n]) for n in pk["attributes"]], axis=1)
    T = core("gltf_prt").read_transfer(glb, prim["attributes"], 2)
    np.testing.assert_array_equal(flat, np.concatenate([T[:, :, c] for c in range(3)], axis=1).astype(np.float32))
