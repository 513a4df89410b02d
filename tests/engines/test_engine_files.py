"""core/engine_files.py: per-engine probe files carry the probes each engine consumes."""
import numpy as np
import pytest

from core import engine_files, engines, volume

RNG = np.random.default_rng(3)
G = (3, 2, 4)
BOUNDS = [-1.0, -2.0, 0.0, 1.0, 2.0, 3.0]


def _volume():
    pts = volume.Grid.from_bounds(BOUNDS, G).points().reshape(-1, 3)
    M = RNG.normal(size=(len(pts), 9, 16, 3)).astype(np.float32)
    return pts, M, RNG.normal(size=(16, 3))


@pytest.mark.parametrize("engine", ["threejs", "unity", "godot", "unreal"])
def test_probe_file_relights_to_its_sh(engine):
    pts, M, L = _volume()
    doc = engine_files.volume_document(engine, "V", pts, G, M, np.ones(len(pts), bool), L)
    Me, Le = np.array(doc["matrices"]), np.array(doc["light"])
    R = np.einsum("pabc,bc->pac", Me, Le)                 # the runtime's relight, engine frame
    ours = np.einsum("pabc,bc->pac", M.astype(np.float64), L)
    np.testing.assert_allclose(R, np.moveaxis(engines.convert_sh(np.moveaxis(ours, 1, 0), engine), 0, 1), atol=1e-4)
    key = {"threejs": "sh", "unity": "bakedProbes", "godot": "point_sh", "unreal": "sh"}[engine]
    stored = np.array(doc[key])
    conv = {"threejs": engines.threejs_sh3, "unity": engines.unity_sh_l2, "godot": engines.godot_capture_sh,
            "unreal": engines.unreal_sh}[engine]
    np.testing.assert_allclose(stored, np.array([conv(r) for r in ours]), atol=2e-6 * np.abs(stored).max())
    np.testing.assert_allclose(doc["positions"], engines.convert_positions(pts, engine), atol=1e-6)
    back = np.array(doc["positions"]) @ np.array(doc["to_blender"]).T / doc["unit_scale"]
    np.testing.assert_allclose(back, pts, atol=1e-6)


def test_godot_tetrahedra_fill_the_grid_box():
    pts = volume.Grid.from_bounds(BOUNDS, G).points().reshape(-1, 3)
    tets = engine_files.grid_tetrahedra(G)
    assert len(tets) == 6 * np.prod(np.array(G) - 1)
    a, b, c, d = (pts[tets[:, i]] for i in range(4))
    vol = np.einsum("ij,ij->i", np.cross(b - a, c - a), d - a) / 6.0
    assert np.all(np.abs(vol) > 1e-9)                     # none degenerate
    box = np.prod(np.array(BOUNDS[3:]) - np.array(BOUNDS[:3]))
    np.testing.assert_allclose(np.abs(vol).sum(), box, rtol=1e-9)   # they tile the box


def _check(schema, value, path="$"):
    """The subset of JSON Schema the extension's schema uses (required, properties, type, enum, const)."""
    types = {"object": dict, "array": list, "string": str, "boolean": bool, "integer": int, "number": (int, float)}
    if "type" in schema:
        assert isinstance(value, types[schema["type"]]), f"{path}: expected {schema['type']}"
    if "enum" in schema:
        assert value in schema["enum"], f"{path}: {value!r} not in {schema['enum']}"
    if "const" in schema:
        assert value == schema["const"], path
    for key in schema.get("required", []):
        assert key in value, f"{path}: missing {key}"
    for key, sub in schema.get("properties", {}).items():
        if isinstance(value, dict) and key in value:
            _check(sub, value[key], f"{path}.{key}")
    if "items" in schema and isinstance(value, list):
        for i, v in enumerate(value):
            _check(schema["items"], v, f"{path}[{i}]")


def test_extension_follows_its_schema():
    import json
    import pathlib

    from core import gltf_prt

    schema = json.loads((pathlib.Path(__file__).resolve().parents[2] / gltf_prt.SCHEMA).read_text())
    for eng in engines.EXPORT_ENGINES:
        cam = gltf_prt.camera_section(np.eye(4), "perspective", 1.5, yfov=0.7, engine=eng)
        ext = gltf_prt.root_extension(eng, "rgb", lighting=np.zeros((9, 3)), products={"sh_transfer"}, camera=cam)
        _check(schema, json.loads(json.dumps(ext)))
