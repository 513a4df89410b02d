"""The three.js conversion against three.js itself (npm ``three``, pinned in
tests/engines/package-lock.json): SphericalHarmonics3.getAt / getIrradianceAt / LightProbe of
what core.engines writes, at the same physical directions."""
import math
import pathlib

import numpy as np

from core import engines, sh

from .nodeenv import run_node

HERE = pathlib.Path(__file__).resolve().parent
RNG = np.random.default_rng(11)


def _dirs(n=200):
    d = RNG.normal(size=(n, 3))
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def test_threejs_evaluates_our_export_as_the_same_lighting():
    lights = [RNG.normal(size=(9, 3)), RNG.normal(size=(16, 3)), RNG.normal(size=(4, 3))]
    d = _dirs()
    d_three = engines.convert_directions(d, "threejs")
    arrs = [engines.threejs_sh3(L) for L in lights]
    out = run_node(HERE / "three_sh.mjs", {"sh": [a.tolist() for a in arrs], "dirs": d_three.tolist()})
    A = np.repeat([math.pi, 2 * math.pi / 3, math.pi / 4], [1, 3, 5])
    for k, L in enumerate(lights):
        L9 = np.zeros((9, 3))
        L9[: min(9, len(L))] = L[:9]
        rad = np.array(out["radiance"][k])
        want = sh.eval_function(L9, d)
        np.testing.assert_allclose(rad, want, atol=2e-5 * np.abs(want).max())   # three's 6-digit constants
        irr = np.array(out["irradiance"][k])
        want_e = sh.eval_basis(d, 3) @ (A[:, None] * L9)
        np.testing.assert_allclose(irr, want_e, atol=2e-5 * np.abs(want_e).max())
        np.testing.assert_allclose(np.array(out["probe"][k]), want_e, atol=2e-5 * np.abs(want_e).max())
        np.testing.assert_allclose(out["roundtrip"][k], arrs[k], rtol=0, atol=0)


def test_vertex_transfer_relit_with_a_threejs_light_matches_its_light_probe_shading():
    """Unshadowed transfer (ρ/π Â_l Y(n), Blender frame) converted to three.js and dotted with
    the SphericalHarmonics3 coefficients = ρ/π · LightProbe irradiance at the three.js normal
    (three's MeshStandardMaterial diffuse: BRDF_Lambert · getIrradianceAt)."""
    n = _dirs(64)
    rho = np.array([0.8, 0.5, 0.3])
    A = np.repeat([math.pi, 2 * math.pi / 3, math.pi / 4], [1, 3, 5])
    T = (sh.eval_basis(n, 3) * A)[:, :, None] * (rho / math.pi)       # (V, 9, 3)
    L = RNG.normal(size=(9, 3))
    L[0] += 4.0
    arr = engines.threejs_sh3(L)
    T3 = engines.convert_transfer(T, "threejs")
    ours = np.einsum("vic,ic->vc", T3.astype(np.float64), arr.reshape(9, 3))
    out = run_node(HERE / "three_sh.mjs", {"sh": [arr.tolist()], "dirs": engines.convert_directions(n, "threejs").tolist()})
    three = np.array(out["probe"][0]) * rho / math.pi
    np.testing.assert_allclose(ours, three, atol=2e-5 * np.abs(three).max())
    # without the conversion: the 87 % trap
    naive = np.einsum("vic,ic->vc", T, arr.reshape(9, 3))
    assert np.linalg.norm(naive - three) / np.linalg.norm(three) > 0.1
