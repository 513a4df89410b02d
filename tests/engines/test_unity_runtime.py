"""runtimes/unity/PrtBaker.cs compiled with Mono's C# compiler (Debian ``mono-mcs``; installed by
scripts/setup_engines.sh) against stubs of the Unity types, run on a volume exported for Unity,
and its LightProbes.bakedProbes evaluated with Unity's published SampleSH9 (re-typed here) against
``python -m core.cli probe`` on the project's own volume file."""
import json
import math
import pathlib
import shutil
import subprocess
import sys

import numpy as np
import pytest

from core import engine_files, engines, sh, volume, volume_ops

HERE = pathlib.Path(__file__).resolve().parent
ROOT = HERE.parents[1]
ENV = ROOT / "tests" / "data" / "probes" / "grace.hdr"


def _sample_sh9(u, n):
    """SRP SphericalHarmonics.hlsl: PackCoefficients then SHEvalLinearL0L1 + SHEvalLinearL2."""
    out = np.zeros((len(n), 3))
    x, y, z = n[:, 0], n[:, 1], n[:, 2]
    for c in range(3):
        shA = [u[c, 3], u[c, 1], u[c, 2], u[c, 0] - u[c, 6]]
        shB = [u[c, 4], u[c, 5], u[c, 6] * 3.0, u[c, 7]]
        out[:, c] = shA[0] * x + shA[1] * y + shA[2] * z + shA[3] \
            + shB[0] * x * y + shB[1] * y * z + shB[2] * z * z + shB[3] * z * x + u[c, 8] * (x * x - y * y)
    return out


@pytest.fixture(scope="module")
def unity_exe(tmp_path_factory):
    mcs, mono = shutil.which("mcs"), shutil.which("mono")
    if mcs is None or mono is None:
        pytest.skip("Mono is not installed (bash scripts/setup_engines.sh installs mono-mcs)")
    exe = tmp_path_factory.mktemp("unity") / "prt_unity.exe"
    srcs = [ROOT / "runtimes" / "unity" / "PrtBaker.cs", *sorted((HERE / "unity_stubs").glob("*.cs"))]
    proc = subprocess.run([mcs, "-nologo", f"-out:{exe}", *map(str, srcs)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return mono, exe


def test_unity_script_relights_vertex_transfer_like_core_cli(tmp_path, unity_exe):
    mono, exe = unity_exe
    bake, relit = tmp_path / "T.npz", tmp_path / "R.npz"
    for cmd in (["bake", str(ROOT / "tests" / "data" / "spot.obj"), "--order", "3", "--samples", "16", "--out", str(bake)],
                ["relight", str(bake), "--env", str(ENV), "--out", str(relit)]):
        p = subprocess.run([sys.executable, "-m", "core.cli", *cmd], cwd=ROOT, capture_output=True, text=True, timeout=300)
        assert p.returncode == 0, p.stderr
    b, r = np.load(bake), np.load(relit)
    name = [k for k in b.files if k.endswith("/transfer")][0]
    T = b[name]
    want = r[name.replace("/transfer", "/radiance")]
    proj = subprocess.run([sys.executable, "-m", "core.cli", "project", str(ENV), "--order", "3"], cwd=ROOT,
                          capture_output=True, text=True, timeout=300)
    L = np.array(json.loads(proj.stdout)["coefficients"])
    Tu = engines.convert_transfer(T, "unity")             # what the export writes for Unity
    inp = tmp_path / "in.txt"
    inp.write_text(" ".join(map(repr, [len(T), 9, *Tu.ravel().tolist(), *engines.unity_sh_l2(L).ravel().tolist()])))
    run = subprocess.run([mono, str(exe), str(inp), "vertices"], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    got = np.array(run.stdout.split(), dtype=np.float64).reshape(-1, 3)
    np.testing.assert_allclose(got, want, atol=1e-5 * np.abs(want).max())


def test_unity_script_relights_probes_like_core_cli(tmp_path, unity_exe):
    mono, exe = unity_exe
    # a volume with arbitrary (non-symmetric) transfer matrices, in the project's convention
    rng = np.random.default_rng(5)
    G = (3, 2, 2)
    M = rng.normal(scale=0.05, size=G + (9, 9, 3)).astype(np.float32)
    M[..., np.arange(9), np.arange(9), :] += 1.0
    bounds = [-1.0, -0.5, 0.0, 1.0, 0.5, 1.0]
    meta = {"product": "volume_sh", "bounds": bounds, "resolution": list(G), "order": 3, "order_in": 3,
            "convention": sh.convention()}
    vpath = tmp_path / "V.volume.npz"
    volume_ops.Volume(meta, M, np.ones(G, np.float32), np.ones(G, bool), np.zeros(G + (3,), np.float32)).save(vpath)
    pts = volume.Grid.from_bounds(bounds, G).points().reshape(-1, 3)
    cli = subprocess.run([sys.executable, "-m", "core.cli", "probe", str(vpath), "--env", str(ENV), "--no-visibility",
                          *sum((["--at", ",".join(map(repr, p.tolist()))] for p in pts), [])],
                         cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert cli.returncode == 0, cli.stderr
    want = np.array([p["coefficients"] for p in json.loads(cli.stdout)["probes"]])      # (P, 9, 3) Blender
    proj = subprocess.run([sys.executable, "-m", "core.cli", "project", str(ENV), "--order", "3"], cwd=ROOT,
                          capture_output=True, text=True, timeout=300)
    assert proj.returncode == 0, proj.stderr
    L = np.array(json.loads(proj.stdout)["coefficients"])
    # what the export writes for Unity, and the scene's ambient probe as Unity would hold it
    doc = engine_files.volume_document("unity", "V", pts, G, M, np.ones(G, bool), L)
    ambient = engines.unity_sh_l2(L)
    inp = tmp_path / "in.txt"
    inp.write_text(" ".join(map(repr, [len(pts), 9, 9, *np.array(doc["matrices"]).ravel().tolist(),
                                       *ambient.ravel().tolist()])))
    run = subprocess.run([mono, str(exe), str(inp)], capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr
    baked = np.array(run.stdout.split(), dtype=np.float64).reshape(len(pts), 3, 9)
    np.testing.assert_allclose(baked, np.array(doc["bakedProbes"]), rtol=1e-5, atol=1e-6)
    # Unity's shader on the C# result at Unity-frame normals = irradiance / π of core.cli's probe
    d = rng.normal(size=(64, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    n_unity = np.stack([-d[:, 0], d[:, 2], -d[:, 1]], 1)        # UnityGLTF: glTF (x, z, -y) with X mirrored
    A = np.repeat([math.pi, 2 * math.pi / 3, math.pi / 4], [1, 3, 5])
    for p in range(len(pts)):
        e_over_pi = sh.eval_basis(d, 3) @ (A[:, None] * want[p]) / math.pi
        np.testing.assert_allclose(_sample_sh9(baked[p], n_unity), e_over_pi, atol=1e-4 * np.abs(e_over_pi).max())
