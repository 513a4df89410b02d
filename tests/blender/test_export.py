"""``prt.export_bake``: JSON sidecar + per-object .npz + glTF (checked with Khronos' validator)."""
import base64
import json
import pathlib
import shutil
import subprocess

import bpy
import numpy as np
import pytest

import preview_scenes as S

ROOT = pathlib.Path(__file__).resolve().parents[2]
NODE_PREFIX = ROOT / "build" / "node"          # gitignored
VALIDATOR = "gltf-validator@2.0.0-dev.3.10"
SCRIPT = pathlib.Path(__file__).with_name("gltf_validate.mjs")
COMPONENTS = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4}


@pytest.fixture
def baked_pair(addon, clean_scene):
    a, _ = S.baked_grid(addon, 3, name="Alpha", rotation=(0.0, 0.0, 0.4))
    b, _ = S.baked_grid(addon, 3, name="Beta", seed=1, location=(4.0, 0.0, 0.0), subdivisions=3)
    mat = bpy.data.materials.new("Original")
    a.data.materials.append(mat)
    S.hdri_world(clean_scene, "studio.exr")
    assert bpy.ops.prt.setup_preview(scope="ALL") == {"FINISHED"}   # exported with originals
    return a, b


def _export(tmp_path, **kw):
    path = tmp_path / "out" / "bake.json"
    assert bpy.ops.prt.export_bake(filepath=str(path), scope="ALL", **kw) == {"FINISHED"}
    return path


def test_npz_and_sidecar(addon, baked_pair, tmp_path):
    W = S.writer(addon)
    sh = S.mod(addon, "core.sh")
    path = _export(tmp_path, write_gltf=False)
    side = json.loads(path.read_text())
    assert side["format"] == "prt-baker-export" and side["order"] == 3
    assert side["convention"] == sh.convention()
    assert side["frame"] == "object" and "OBJECT space" in side["frame_note"]
    assert "4k..4k+3" in side["packing"]["attributes"]
    assert side["lighting"]["order"] == 8 and len(side["lighting"]["coefficients"]) == 64
    assert "gltf" not in side
    by_name = {e["name"]: e for e in side["objects"]}
    assert set(by_name) == {"Alpha", "Beta"}
    for obj in baked_pair:
        e = by_name[obj.name]
        assert e["attributes"] == W.names(3)
        assert e["gltf_attributes"] == [n.upper() for n in W.names(3)]
        z = np.load(path.parent / e["npz"])     # a core.cli bake file of one mesh (issue 16 item 11)
        assert list(z["meshes"]) == [obj.name] and json.loads(str(z["metadata"]))["order"] == 3
        data = {k.split("/", 1)[1]: z[k] for k in z.files if k.startswith(obj.name + "/")}
        data["order"] = json.loads(str(z["metadata"]))["order"]
        v = len(obj.data.vertices)
        assert data["positions"].shape == (v, 3) and data["positions"].dtype == np.float32
        np.testing.assert_array_equal(data["positions"], S.positions(obj.data))
        np.testing.assert_allclose(np.linalg.norm(data["normals"], axis=1), 1.0, atol=1e-5)
        assert data["faces"].dtype == np.int32 and data["faces"].shape == (len(obj.data.loop_triangles), 3)
        assert data["faces"].min() == 0 and data["faces"].max() == v - 1
        assert data["transfer"].shape == (v, 9, 3) and data["transfer"].dtype == np.float32
        np.testing.assert_array_equal(data["transfer"], W.read_mesh(obj.data))
        assert int(data["order"]) == 3
        np.testing.assert_allclose(data["matrix_world"], np.array(obj.matrix_world), atol=1e-6)


def _accessor(gltf, bin_data, index):
    acc = gltf["accessors"][index]
    view = gltf["bufferViews"][acc["bufferView"]]
    assert acc["componentType"] == 5126                     # FLOAT
    n = COMPONENTS[acc["type"]]
    start = view.get("byteOffset", 0) + acc.get("byteOffset", 0)
    stride = view.get("byteStride", 4 * n)
    raw = np.frombuffer(bin_data, dtype=np.uint8, count=acc["count"] * stride, offset=start)
    return raw.reshape(acc["count"], stride)[:, : 4 * n].copy().view(np.float32).reshape(acc["count"], n)


def _load_bin(gltf, folder):
    uri = gltf["buffers"][0]["uri"]
    if uri.startswith("data:"):
        return base64.b64decode(uri.split(",", 1)[1])
    return (folder / uri).read_bytes()


def test_gltf_has_prt_attributes_with_the_transfer(addon, baked_pair, tmp_path):
    W = S.writer(addon)
    path = _export(tmp_path, write_npz=False)
    side = json.loads(path.read_text())
    gpath = path.parent / side["gltf"]["file"]
    assert gpath.suffix == ".gltf" and "(X, -Z, Y)" in side["gltf"]["frame_note"]
    gltf = json.loads(gpath.read_text())
    bin_data = _load_bin(gltf, gpath.parent)
    names = {n["name"]: n for n in gltf["nodes"]}
    assert set(names) >= {"Alpha", "Beta"}
    assert [m["name"] for m in gltf.get("materials", [])] == ["Original"]   # not the preview copy
    want_attrs = [n.upper() for n in W.names(3)]
    for obj in baked_pair:
        mesh = gltf["meshes"][names[obj.name]["mesh"]]
        transfer = W.read_mesh(obj.data)
        local = S.positions(obj.data).astype(np.float64)
        for prim in mesh["primitives"]:
            attrs = prim["attributes"]
            for a in want_attrs:
                assert a in attrs, f"{a} missing from {sorted(attrs)}"
                assert gltf["accessors"][attrs[a]]["type"] == "VEC4"
            assert not any(k.startswith("COLOR_") for k in attrs), "FLOAT_COLOR must not become COLOR_n"
            pos = _accessor(gltf, bin_data, attrs["POSITION"]).astype(np.float64)
            blender = np.stack([pos[:, 0], -pos[:, 2], pos[:, 1]], axis=1)   # Y up → Blender Z up
            d = np.linalg.norm(blender[:, None, :] - local[None, :, :], axis=2)
            idx = d.argmin(axis=1)
            assert d.min(axis=1).max() < 1e-5
            for ci, c in enumerate("rgb"):
                for k in range(3):
                    got = _accessor(gltf, bin_data, attrs[f"_PRT_T{c.upper()}_{k}"])
                    want = np.zeros((len(idx), 4), np.float32)
                    part = transfer[idx, 4 * k: 4 * k + 4, ci]
                    want[:, : part.shape[1]] = part
                    np.testing.assert_allclose(got, want, atol=1e-7)


def _ensure_validator():
    npm = shutil.which("npm")
    node = shutil.which("node")
    if npm is None or node is None:
        pytest.skip("npm/node are not installed: cannot run Khronos' gltf-validator")
    if not (NODE_PREFIX / "node_modules" / "gltf-validator" / "package.json").is_file():
        NODE_PREFIX.mkdir(parents=True, exist_ok=True)
        proc = subprocess.run([npm, "install", "--no-audit", "--no-fund", "--no-save",
                               "--prefix", str(NODE_PREFIX), VALIDATOR],
                              capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, f"npm install {VALIDATOR} failed:\n{proc.stdout}\n{proc.stderr}"
    return node


@pytest.mark.parametrize("fmt", ["GLTF_SEPARATE", "GLB"])
def test_gltf_passes_khronos_validator(addon, baked_pair, tmp_path, fmt):
    node = _ensure_validator()
    path = _export(tmp_path, gltf_format=fmt, write_npz=False)
    side = json.loads(path.read_text())
    asset = path.parent / side["gltf"]["file"]
    assert asset.suffix == (".glb" if fmt == "GLB" else ".gltf")
    proc = subprocess.run([node, str(SCRIPT), str(NODE_PREFIX), str(asset)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    report = json.loads(proc.stdout)
    issues = report["issues"]
    errors = [m for m in issues["messages"] if m["severity"] == 0]
    assert issues["numErrors"] == 0, json.dumps(errors, indent=1)


def test_export_without_bake_is_refused(addon, clean_scene, tmp_path):
    S.add_grid()
    with pytest.raises(RuntimeError, match="no PRT bake|poll"):
        bpy.ops.prt.export_bake(filepath=str(tmp_path / "x.json"))


# ---------------------------------------------------------------- vertex colours (issue 7 item 12)
def _accessor_any(gltf, bin_data, index):
    """An accessor as float (FLOAT, or normalised UNSIGNED_BYTE/SHORT)."""
    acc = gltf["accessors"][index]
    view = gltf["bufferViews"][acc["bufferView"]]
    n = COMPONENTS[acc["type"]]
    dtype, scale = {5126: (np.float32, 1.0), 5123: (np.uint16, 65535.0), 5121: (np.uint8, 255.0)}[acc["componentType"]]
    size = np.dtype(dtype).itemsize
    start = view.get("byteOffset", 0) + acc.get("byteOffset", 0)
    stride = view.get("byteStride", size * n)
    raw = np.frombuffer(bin_data, dtype=np.uint8, count=acc["count"] * stride, offset=start)
    vals = raw.reshape(acc["count"], stride)[:, : size * n].copy().view(dtype).reshape(acc["count"], n)
    return vals.astype(np.float64) / scale


def _painted(addon, name="Painted", seed=3):
    """A baked grid whose mesh also has the artist's own colour attribute (render colour)."""
    obj = S.add_grid(name, size=3.0, subdivisions=4)
    mesh = obj.data
    rng = np.random.default_rng(seed)
    paint = np.ones((len(mesh.vertices), 4), np.float32)
    paint[:, :3] = rng.uniform(0.1, 0.9, (len(mesh.vertices), 3))
    attr = mesh.color_attributes.new("Paint", "FLOAT_COLOR", "POINT")
    attr.data.foreach_set("color", paint.ravel())
    mesh.color_attributes.active_color_name = mesh.color_attributes.default_color_name = "Paint"
    T = S.linear_transfer(3, seed)
    S.write_bake(addon, obj, S.eval_linear(T, S.positions(mesh)[:, :2]))
    assert mesh.color_attributes.default_color_name == "Paint"      # the bake kept the choice
    return obj, paint


def _colour_sets(gpath):
    gltf = json.loads(gpath.read_text())
    return gltf, [sorted(k for k in p["attributes"]) for m in gltf["meshes"] for p in m["primitives"]]


def _colour_by_vertex(gltf, gpath, obj, attr_name):
    bin_data = _load_bin(gltf, gpath.parent)
    mesh = next(m for m in gltf["meshes"] if m["name"] == obj.data.name)
    prim = mesh["primitives"][0]
    pos = _accessor(gltf, bin_data, prim["attributes"]["POSITION"]).astype(np.float64)
    blender = np.stack([pos[:, 0], -pos[:, 2], pos[:, 1]], axis=1)
    local = S.positions(obj.data).astype(np.float64)
    idx = np.linalg.norm(blender[:, None, :] - local[None, :, :], axis=2).argmin(axis=1)
    return idx, _accessor_any(gltf, bin_data, prim["attributes"][attr_name])


def test_addon_gltf_keeps_the_artists_vertex_colours(addon, clean_scene, tmp_path):
    obj, paint = _painted(addon)
    path = _export(tmp_path, write_npz=False)
    side = json.loads(path.read_text())
    gpath = path.parent / side["gltf"]["file"]
    gltf, sets = _colour_sets(gpath)
    (attrs,) = sets
    assert "COLOR_0" in attrs and not any(a.startswith("COLOR_") and a != "COLOR_0" for a in attrs), attrs
    assert {a.upper() for a in S.writer(addon).names(3)} <= set(attrs)
    idx, col = _colour_by_vertex(gltf, gpath, obj, "COLOR_0")
    np.testing.assert_allclose(col[:, :3], paint[idx, :3], atol=2e-3)
    assert "render colour" in side["gltf"]["vertex_colors"]
    assert side["gltf"]["options"]["export_all_vertex_colors"] is False
    assert "README.md" in side["documentation"] and "Export format" in side["documentation"]
    # The choice: no vertex colours at all.
    path2 = _export(tmp_path / "novc", write_npz=False, vertex_colors=False)
    _gltf, (attrs2,) = _colour_sets(path2.parent / json.loads(path2.read_text())["gltf"]["file"])
    assert not any(a.startswith("COLOR_") for a in attrs2)


def test_blender_exporters_without_prt_layers(addon, clean_scene, tmp_path):
    obj, paint = _painted(addon)
    W = S.writer(addon)
    before = {a.name: (a.data_type, a.domain) for a in obj.data.attributes}
    transfer = W.read_mesh(obj.data)
    # What an ordinary export does: every _prt_* layer travels as another COLOR_n.
    plain = tmp_path / "plain.gltf"
    assert bpy.ops.export_scene.gltf(filepath=str(plain), export_format="GLTF_SEPARATE") == {"FINISHED"}
    _gltf, (attrs,) = _colour_sets(plain)
    assert len([a for a in attrs if a.startswith("COLOR_")]) == 1 + len(W.names(3))
    # The add-on's entry leaves them out and keeps the artist's colour.
    clean = tmp_path / "clean.gltf"
    assert bpy.ops.prt.export_without_prt(filepath=str(clean), file_format="GLTF_SEPARATE") == {"FINISHED"}
    gltf, (attrs,) = _colour_sets(clean)
    assert [a for a in attrs if a.startswith("COLOR_")] == ["COLOR_0"] and not any("PRT" in a for a in attrs)
    idx, col = _colour_by_vertex(gltf, clean, obj, "COLOR_0")
    np.testing.assert_allclose(col[:, :3], paint[idx, :3], atol=2e-3)
    fbx = tmp_path / "clean.fbx"
    assert bpy.ops.prt.export_without_prt(filepath=str(fbx), file_format="FBX") == {"FINISHED"}
    assert fbx.stat().st_size > 0 and b"_prt_" not in fbx.read_bytes()
    # Nothing of the bake was lost.
    assert {a.name: (a.data_type, a.domain) for a in obj.data.attributes} == before
    np.testing.assert_array_equal(W.read_mesh(obj.data), transfer)
    assert obj.data.color_attributes.default_color_name == "Paint"
    assert S.mod(addon, "products").status(obj).text.startswith("Baked")
