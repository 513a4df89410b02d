"""core/engines.py against each engine's own published formulas (re-typed here from the engines'
sources, not from core/): the basis each engine evaluates, its storage scaling and its shader's
irradiance formula, at engine-frame directions of the same physical directions."""
import math

import numpy as np
import pytest

from core import engines, sh

RNG = np.random.default_rng(7)


def _dirs(n=400):
    d = RNG.normal(size=(n, 3))
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def _light(order=3):
    return RNG.normal(size=(order * order, 3))


# Blender (x, y, z) of a direction in each engine's frame, from the engines' documentation:
# glTF / three.js / Godot: Y up, +Z toward the viewer = Blender -Y; Unity (UnityGLTF): glTF with
# X mirrored; Unreal: Blender with Y mirrored.
def _to_engine(name, d):
    x, y, z = d[:, 0], d[:, 1], d[:, 2]
    return {"gltf": np.stack([x, z, -y], 1), "threejs": np.stack([x, z, -y], 1), "godot": np.stack([x, z, -y], 1),
            "unity": np.stack([-x, z, -y], 1), "unreal": np.stack([x, -y, z], 1)}[name]


def _poly_nocs(d):
    """The basis of three.js SphericalHarmonics3.getAt and Godot lm_compute.glsl's c[9]."""
    x, y, z = d[:, 0], d[:, 1], d[:, 2]
    return np.stack([np.full_like(x, 0.282095), 0.488603 * y, 0.488603 * z, 0.488603 * x, 1.092548 * x * y,
                     1.092548 * y * z, 0.315392 * (3 * z * z - 1), 1.092548 * x * z, 0.546274 * (x * x - y * y)], 1)


def _poly_cs(d):
    """Unreal SHCommon.ush SHBasisFunction3 / Unity SRP (ks with signs) basis."""
    return _poly_nocs(d) * np.array([1, -1, 1, -1, 1, -1, 1, -1, 1.0])


def _irradiance(L, d):
    """E(n) of radiance SH L (ours, Blender frame): Ramamoorthi–Hanrahan Â_l = π, 2π/3, π/4."""
    A = np.repeat([math.pi, 2 * math.pi / 3, math.pi / 4], [1, 3, 5])
    return sh.eval_basis(d, 3) @ (A[:, None] * L[:9])


@pytest.mark.parametrize("name", ["gltf", "threejs", "godot", "unity", "unreal"])
def test_converted_radiance_is_the_same_function_in_the_engine_frame(name):
    L, d = _light(3), _dirs()
    conv = engines.convert_sh(L, name)
    basis = _poly_cs if engines.get(name).cs_phase else _poly_nocs
    want = sh.eval_function(L, d)
    got = basis(_to_engine(name, d)) @ conv
    np.testing.assert_allclose(got, want, atol=5e-6 * np.abs(want).max())   # 6-digit engine constants


def test_without_the_frame_change_a_y_up_engine_is_far_off():
    """The 87 % trap: our Z-up coefficients evaluated as if they were three.js's."""
    L, d = _light(3), _dirs()
    want = sh.eval_function(L, d)
    naive = _poly_nocs(_to_engine("threejs", d)) @ L
    rel = np.linalg.norm(naive - want) / np.linalg.norm(want)
    assert rel > 0.5
    # and negating odd |m| (the old docs' "Unity" recipe) is no frame change either
    signs = engines.cs_signs(3)[:, None]
    assert np.linalg.norm(_poly_cs(_to_engine("unity", d)) @ (signs * L) - want) / np.linalg.norm(want) > 0.5


def test_rotation_matrices_are_exact_signed_entries():
    for name in engines.EXPORT_ENGINES:
        D = engines.sh_matrix(name, 4)
        np.testing.assert_allclose(D @ D.T, np.eye(16), atol=1e-12)        # orthogonal
        vals = set(np.round(np.abs(D[:9, :9][D[:9, :9] != 0]), 15))
        assert vals <= {1.0, 0.5, round(math.sqrt(3) / 2, 15)}, (name, vals)


def test_unity_sh_l2_through_srp_pack_and_sample_sh9():
    """SRP: SphericalHarmonicsL2 → PackCoefficients → SampleSH9 = irradiance / π (times albedo
    in the shaders), and UndoCosineRescaling (invNormConsts) gives back canonical radiance."""
    L, d = _light(3), _dirs()
    u = engines.unity_sh_l2(L)
    assert u.shape == (3, 9)
    # PackCoefficients, re-typed from SphericalHarmonicMath.cs
    pk = np.zeros((7, 4))
    for c in range(3):
        pk[c] = [u[c, 3], u[c, 1], u[c, 2], u[c, 0] - u[c, 6]]
        pk[3 + c] = [u[c, 4], u[c, 5], u[c, 6] * 3.0, u[c, 7]]
    pk[6] = [u[0, 8], u[1, 8], u[2, 8], 1.0]
    np.testing.assert_allclose(engines.unity_pack(u), pk)
    # SampleSH9 = SHEvalLinearL0L1 + SHEvalLinearL2, re-typed from SphericalHarmonics.hlsl
    n = _to_engine("unity", d)
    vA = np.concatenate([n, np.ones((len(n), 1))], 1)
    vB = n[:, [0, 1, 2, 2]] * n[:, [1, 2, 2, 0]]
    vC = n[:, 0] ** 2 - n[:, 1] ** 2
    res = np.stack([vA @ pk[c] + vB @ pk[3 + c] for c in range(3)], 1) + vC[:, None] * pk[6, :3]
    np.testing.assert_allclose(res, _irradiance(L, d) / math.pi, atol=1e-9)
    c0, c1, c2, c3, c4 = 0.28209479177387814347, 0.32573500793527994772, 0.27313710764801976764, \
        0.07884789131313000151, 0.13656855382400988382
    inv = np.array([1 / c0, -1 / c1, 1 / c1, -1 / c1, 1 / c2, -1 / c2, 1 / c3, -1 / c2, 1 / c4])
    canon = (u * inv).T                                  # UndoCosineRescaling
    k0, k1, k2, k3, k4 = 0.28209479177387814347, 0.48860251190291992159, 1.09254843059207907054, \
        0.31539156525252000603, 0.54627421529603953527     # SphericalHarmonicMath.ks, signs included
    x, y, z = n[:, 0], n[:, 1], n[:, 2]
    basis = np.stack([np.full_like(x, k0), -k1 * y, k1 * z, -k1 * x, k2 * x * y, -k2 * y * z, k3 * (3 * z * z - 1),
                      -k2 * x * z, k4 * (x * x - y * y)], 1)
    np.testing.assert_allclose(basis @ canon, sh.eval_function(L[:9], d), atol=1e-9)
    np.testing.assert_allclose(engines.unity_canonical(u), canon, atol=1e-12)


def test_godot_capture_data_through_its_scene_shader():
    """lm_compute.glsl stores 4/N Σ L·c (radiance/π); the scene shader's c1..c5 formula reads it."""
    L, d = _light(3), _dirs()
    s = engines.godot_capture_sh(L)
    n = _to_engine("godot", d)
    x, y, z = n[:, :1], n[:, 1:2], n[:, 2:]
    c1, c2, c3, c4, c5 = 0.429043, 0.511664, 0.743125, 0.886227, 0.247708
    amb = (c1 * s[8] * (x * x - y * y) + c3 * s[6] * z * z + c4 * s[0] - c5 * s[6] + 2 * c1 * s[4] * x * y
           + 2 * c1 * s[7] * x * z + 2 * c1 * s[5] * y * z + 2 * c2 * s[3] * x + 2 * c2 * s[1] * y + 2 * c2 * s[2] * z)
    np.testing.assert_allclose(amb, _irradiance(L, d) / math.pi, atol=2e-5 * np.abs(amb).max())
    # the lightmapper's own projection of the radiance (sphere quadrature in place of its random rays)
    q = _fibonacci(40000)
    rad = sh.eval_function(L, q)                          # radiance at Blender directions
    proj = 4.0 / len(q) * (_poly_nocs(_to_engine("godot", q)).T @ rad)
    np.testing.assert_allclose(proj, s, atol=2e-3 * np.abs(s).max())


def _fibonacci(n):
    i = np.arange(n) + 0.5
    z = 1 - 2 * i / n
    phi = i * math.pi * (3 - math.sqrt(5))
    r = np.sqrt(1 - z * z)
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], 1)


def test_unreal_irradiance_and_units():
    """Unreal: CalcDiffuseTransferSH3(N, 1) · SH / π = albedo-less diffuse lighting."""
    L, d = _light(3), _dirs()
    u = engines.unreal_sh(L)
    n = _to_engine("unreal", d)
    A = np.repeat([2 * math.pi / 2, 2 * math.pi / 3, 2 * math.pi / 8], [1, 3, 5])  # Exponent = 1
    lit = (_poly_cs(n) * A) @ u / math.pi
    np.testing.assert_allclose(lit, _irradiance(L, d) / math.pi, atol=2e-5 * np.abs(lit).max())
    np.testing.assert_allclose(engines.convert_positions([[1.0, 2.0, 3.0]], "unreal"), [[100.0, -200.0, 300.0]])


@pytest.mark.parametrize("name", engines.EXPORT_ENGINES)
def test_transfer_and_volume_matrices_keep_the_shading(name):
    order = 4
    T = RNG.normal(size=(50, 16, 3)).astype(np.float32)
    L = _light(order)
    want = np.einsum("vic,ic->vc", T.astype(np.float64), L)
    got = np.einsum("vic,ic->vc", engines.convert_transfer(T, name).astype(np.float64), engines.convert_sh(L, name))
    np.testing.assert_allclose(got, want, atol=1e-5)
    M = RNG.normal(size=(2, 3, 9, 16, 3)).astype(np.float32)   # (grid..., no², ni², rgb)
    R = np.einsum("...abc,bc->...ac", M.astype(np.float64), L)
    R2 = np.einsum("...abc,bc->...ac", engines.convert_volume_matrix(M, name).astype(np.float64),
                   engines.convert_sh(L, name))
    np.testing.assert_allclose(R2, np.moveaxis(engines.convert_sh(np.moveaxis(R, -2, 0), name), 0, -2), atol=1e-4)


def test_conversion_is_bit_identical_for_any_chunking():
    T = RNG.normal(size=(1000, 25, 3)).astype(np.float32)
    whole = engines.convert_transfer(T, "threejs")
    parts = np.concatenate([engines.convert_transfer(T[a:a + 137], "threejs") for a in range(0, 1000, 137)])
    assert np.array_equal(whole, parts)
    # and independent of memory layout (a BLAS product would pick kernels by stride)
    assert np.array_equal(engines.convert_transfer(np.asfortranarray(T), "threejs"), whole)


def test_engine_capacity_errors_name_the_option_that_fits():
    with pytest.raises(ValueError, match="mono") as err:
        engines.check_vertex_capacity("godot", 4, "rgb")
    assert "16 floats" in str(err.value) and "48" in str(err.value)
    engines.check_vertex_capacity("godot", 3, "mono")        # 9 + 3 = 12 floats fit _CUSTOM0..3
    engines.check_vertex_capacity("unity", 3, "mono")        # 12 floats fit TEXCOORD_1..7 (VEC2)
    with pytest.raises(ValueError, match=r"TEXCOORD_1..7.*--transfer-layout mono .* at order 3"):
        engines.check_vertex_capacity("unity", 3, "rgb")
    engines.check_vertex_capacity("threejs", 8, "rgb")       # custom attributes: no such limit
    with pytest.raises(ValueError, match="gltf, threejs, unity, godot, unreal"):
        engines.get("cryengine")


def test_mono_transfer_split():
    t = RNG.normal(size=(40, 9))
    alb = RNG.uniform(0.1, 0.9, size=(40, 3))
    T = t[:, :, None] * alb[:, None, :]
    mono, a, err = engines.mono_transfer(T)
    np.testing.assert_allclose(mono[:, :, None] * a[:, None, :], T, rtol=1e-5, atol=1e-6)
    assert err.max() < 1e-5
    np.testing.assert_allclose(a.max(axis=1), 1.0, rtol=1e-6)
    T2 = T + RNG.normal(scale=0.05, size=T.shape)           # coloured bounces: not rank one
    assert engines.mono_transfer(T2)[2].max() > 1e-3
