"""Very small and far-away meshes: the bake is scale- and offset-free, and when it cannot be,
it says why (not "loose or on degenerate faces"), and no stored position collapses."""
import numpy as np
import pytest

from core import cli, meshprep, transfer
from core.log import Log
from core.transfer import BakeSettings, MeshInput
from tests.core import meshes


def _bake(ms, log=None):
    return transfer.bake(ms, BakeSettings(order=3, samples=32), log=log).transfers


@pytest.mark.parametrize("scale", [1e-12, 1e-30, 1e12])
def test_a_scaled_sphere_bakes_like_the_unit_sphere(scale):
    v, f = meshes.sphere(2)
    ref = _bake([MeshInput("s", v, f)])["s"]
    log = Log()
    got = _bake([MeshInput("s", v * scale, f)], log)["s"]
    assert np.abs(got - ref).max() < 1e-6 and np.abs(ref).max() > 0.1
    assert not log.warnings(), log.warnings()


def test_a_mesh_too_small_for_double_precision_says_so():
    v, f = meshes.sphere(1)
    with pytest.raises(ValueError, match="too small to bake.*scale it up"):
        _bake([MeshInput("s", v * 1e-150, f)])


def test_a_mesh_too_small_for_the_scene_offsets_is_named():
    v, f = meshes.sphere(2)
    sv, sf = meshes.sphere(1, radius=1e-6)
    log = Log()
    _bake([MeshInput("big", v * 10, f), MeshInput("tiny", sv, sf)], log)
    w = [m for m in log.warnings() if "tiny" in m]
    assert len(w) == 1 and "too small for the ray offsets" in w[0] and "degenerate" not in w[0]


def test_a_mesh_far_from_the_origin_keeps_its_positions(tmp_path, capsys):
    v, f = meshes.sphere(2)
    off = np.array([1e8, -3e7, 2.5e8])
    path = tmp_path / "far.obj"
    with open(path, "w") as fh:
        fh.writelines(f"v {x:.17g} {y:.17g} {z:.17g}\n" for x, y, z in v + off)
        fh.writelines(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in f)
    out = tmp_path / "t.npz"
    assert cli.main(["bake", str(path), "--order", "3", "--samples", "32", "--out", str(out)]) == 0, capsys.readouterr().err
    d = np.load(out)
    p = d["far/positions"]
    assert np.abs(p - (v + off)).max() < 1e-6  # float32 would be off by up to 8 units here
    assert len(np.unique(p.round(9), axis=0)) == len(v)  # no two vertices collapsed
    ref = _bake([MeshInput("s", v, f)])["s"]
    assert np.abs(d["far/transfer"] - ref).max() < 1e-4  # and the bake itself is offset-free
    assert meshprep.storage_positions(v).dtype == np.float32  # near the origin: the usual float32
