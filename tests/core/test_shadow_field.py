"""Shadow fields (core/shadow_field.py) against independent references: the attenuation traced
from each receiver point against the placed caster, the analytic spherical cap, the shells the
fits were made from, and the far field."""
import json
import math
import subprocess
import sys

import numpy as np
import pytest
import trimesh

from core import sampling, sh, sh_lights, sh_ops
from core import shadow_field as sf
from core.raytrace import RayEngine
from tests.core.meshes import sphere

ORDER = 4


def _settings(**kw):
    base = dict(order=ORDER, shells=8, pca=16, resolution=12, samples=192)
    base.update(kw)
    return sf.ShadowFieldSettings(**base)


@pytest.fixture(scope="module")
def ball():
    v, f = sphere(3, 1.0)
    res = sf.bake(v, f, _settings())
    return v, f, res, sf.ShadowField.from_result(res)


def _box(extents=(2.0, 1.0, 0.6)):
    m = trimesh.creation.box(extents=extents)
    return np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces)


@pytest.fixture(scope="module")
def box():
    v, f = _box()
    res = sf.bake(v, f, _settings())
    return v, f, res, sf.ShadowField.from_result(res)


def _frames(n):
    n = np.asarray(n, dtype=np.float64)
    a = np.array([0.0, 0.0, 1.0]) if abs(n[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    t = np.cross(a, n)
    t /= np.linalg.norm(t)
    return np.stack([t, np.cross(n, t), n], axis=1)


def traced(v_world, f, light, points, normals, samples=2048):
    """The exact attenuation: cosine-weighted rays from each receiver against the placed caster,
    the radiance being the SH lighting evaluated per ray (clamped at 0)."""
    eng = RayEngine(v_world, f)
    loc = sampling.hemisphere(samples, "cosine")[0]
    out = []
    for p, n in zip(points, normals):
        d = loc @ _frames(n).T
        hit = eng.occluded(np.repeat(p[None] + 1e-6 * n, samples, 0), d)
        rad = np.maximum(sh.eval_basis(d, ORDER) @ light, 0.0)
        out.append((rad * ~hit[:, None]).sum(0) / rad.sum(0))
    return np.array(out)


def _sun(direction, sky=0.3, colour=(1.0, 0.9, 0.8)):
    """Sky + a sun (0.4 rad cone), Hanning-windowed so the order-4 radiance is positive everywhere
    (≥ 0.23): the traced reference and the SH integrals then see the same lighting."""
    return sh_ops.window(sky * sh_lights.constant(ORDER) + sh_lights.cone(direction, 0.4, ORDER, colour), "hanning")


def _light():
    return _sun([0.3, 0.2, 1.0])


# ------------------------------------------------------------------------------- fits, AO
def test_quadratic_fits_follow_the_shells_and_vanish_at_infinity(ball):
    _, _, res, field = ball
    occ = res["occlusion"].astype(np.float64)  # (K, 6, N, N, n²)
    u = np.array(res.metadata["shell_u"])
    dirs = sf.envmap.cube6_directions(12).reshape(-1, 3)
    scale = np.sqrt(np.mean(occ ** 2))
    for k in (0, 3, 7):  # at the texel centres the lookup returns the stored directions exactly
        got = field.occlusion_vector(dirs, np.full(len(dirs), u[k])).reshape(occ.shape[1:])
        assert np.sqrt(np.mean((got - occ[k]) ** 2)) / scale < 0.08, k
    assert res.metadata["fit_error"] < 0.06 and res.metadata["pca_error"] < 0.01
    assert np.all(field.occlusion_vector(dirs, np.zeros(len(dirs))) == 0.0)
    # between shells the quadratic stays between its neighbours (facing AO rises with u)
    mid = field.ambient_occlusion(dirs, np.full(len(dirs), 0.5 * (u[2] + u[3])))
    lo, hi = occ[2, ..., 0].reshape(-1) / (math.pi * sf.Y00), occ[3, ..., 0].reshape(-1) / (math.pi * sf.Y00)
    assert np.all(mid > lo - 0.01) and np.all(mid < hi + 0.01)


def test_ao_field_of_a_sphere_is_the_analytic_cap(ball):
    """A sphere of radius r seen from distance d covers a cap with sin²α = (r/d)²; a receiver
    facing it loses the cosine-weighted fraction sin²α = u exactly (linear in 1/d²)."""
    _, _, res, field = ball
    u = np.array(res.metadata["shell_u"])
    ao = res["occlusion"][..., 0] / (math.pi * sf.Y00)  # (K, 6, N, N)
    # the icosphere lies inside its bounding sphere by up to ~1.5 % of r
    assert np.allclose(ao.mean(axis=(1, 2, 3)), u, rtol=0.03, atol=0.003)
    assert np.allclose(res["ao_slope"], 1.0, atol=0.03)
    # ao_visibility: Y00 · occluded solid angle from the bounding sphere = a hemisphere (2π)
    assert np.allclose(res["ao_visibility"], sf.Y00 * 2 * math.pi, rtol=0.12)
    # under uniform light the attenuation of a facing receiver is 1 − (r/d)²
    c = sf.Caster(field, np.zeros(3))
    for d in (1.2, 2.0, 4.0):
        pts = d * sf.envmap.cube6_directions(2).reshape(-1, 3)
        a = sf.attenuation(c, sh_lights.constant(ORDER), pts)[:, 0]
        assert np.allclose(a, 1.0 - 1.0 / d ** 2, atol=0.02), d


def _cap_fraction(cos_beta, sin_alpha, n=200000):
    """Numerical ∫_cap max(n·ω, 0) dω / π of a cap of angular radius α at angle β."""
    ca = math.sqrt(1 - sin_alpha ** 2)
    loc = sf.cap_directions(n, ca)
    sb = math.sqrt(max(0.0, 1 - cos_beta ** 2))
    cosines = np.maximum(loc[:, 2] * cos_beta + loc[:, 0] * sb, 0.0)
    return cosines.mean() * 2 * math.pi * (1 - ca) / math.pi


def test_sphere_normal_factor_matches_the_cap_integral():
    for s in (0.1, 0.5, 0.8, 0.99):
        for beta in np.radians([0, 30, 60, 80, 95, 120, 150]):
            ref = _cap_fraction(math.cos(beta), s)
            got = float(sf.sphere_cosine_factor(math.cos(beta), s * s)) * s * s
            assert abs(got - ref) < 2e-3 * max(1.0, ref / (s * s)), (s, math.degrees(beta), got, ref)


# ------------------------------------------------------------------------------- vs tracing
GROUND = np.array([[x, y, 0.0] for x in (0.0, 0.6, 1.3, 2.5) for y in (0.0, 0.7)])


@pytest.mark.parametrize("height", [1.02, 1.5, 2.5, 5.0])
def test_ground_under_a_ball_matches_the_traced_shadow(ball, height):
    v, f, _, field = ball
    L = _light()
    up = np.tile([0.0, 0.0, 1.0], (len(GROUND), 1))
    ref = traced(v + [0, 0, height], f, L, GROUND, up)
    c = sf.Caster(field, np.array([0.0, 0.0, height]))
    err = {m: np.abs(sf.attenuation(c, L, GROUND, up, normal_mode=m) - ref).max() for m in sf.NORMAL_MODES}
    print(height, {m: round(float(e), 4) for m, e in err.items()})
    # measured (docs/shadows.md): linear 0.017 / 0.014 / 0.009 / 0.002, cosine 0.10 at touching
    assert err["linear"] < 0.05 and err["cosine"] < 0.2 and err["sphere"] < 0.2, err
    # the receiver's normal matters: taking every receiver as facing the ball is worse
    assert err["linear"] < err["facing"], err
    if height < 1.1:  # touching: the moments beat the scalar modulations by far
        assert err["linear"] < err["cosine"] / 3, err


@pytest.mark.parametrize("normal", [(1.0, 0.0, 0.0), (0.0, -1.0, 0.0), (-0.7071, 0.0, 0.7071)])
def test_walls_and_slopes_beside_a_box_match_the_traced_shadow(box, normal):
    """A non-spherical caster (a 2 × 1 × 0.6 box), turned about +Z, beside receivers whose
    normals are horizontal or tilted."""
    v, f, _, field = box
    n = np.array(normal) / np.linalg.norm(normal)
    # sky and a sun on the caster's side, above the receiver's horizon
    L = _sun(n + [0.2, 0.1, 0.5], sky=0.5)
    R = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # 90° about +Z
    pos = np.array([0.3, 0.2, 1.0])
    pts = pos - n * np.array([[1.6], [2.2], [3.5], [6.0]]) + np.array([[0, 0.3, 0.2]])
    nrm = np.tile(n, (len(pts), 1))
    ref = traced(v @ R.T + pos, f, L, pts, nrm)
    a = sf.attenuation(sf.Caster(field, pos, R), L, pts, nrm)
    print(normal, np.abs(a - ref).max(axis=1).round(4), ref[:, 0].round(3))
    assert np.abs(a - ref).max() < 0.04, (a[:, 0], ref[:, 0])  # measured <= 0.014
    assert ref[:, 0].min() < 0.85  # the case casts a strong shadow


def test_no_darkening_far_away_or_behind(ball):
    _, _, _, field = ball
    L = _light()
    c = sf.Caster(field, np.array([0.0, 0.0, 60.0]))
    up = np.tile([0.0, 0.0, 1.0], (len(GROUND), 1))
    for mode in sf.MODES:
        a = sf.attenuation(c, L, GROUND, up, mode=mode)
        assert np.all(a > 0.999) and np.all(a <= 1.0)
    # attenuation rises monotonically to 1 with the height
    hs = [1.1, 1.5, 2, 3, 5, 10, 30, 100]
    a = [sf.attenuation(sf.Caster(field, np.array([0, 0, h])), L, GROUND[:1], up[:1])[0, 0] for h in hs]
    assert np.all(np.diff(a) > 0) and a[-2] > 0.995 and a[-1] > 0.9997
    # a receiver facing away from the caster keeps its light (cosine / sphere normal modes)
    below = sf.Caster(field, np.array([0.0, 0.0, -2.0]))
    for m in ("cosine", "sphere"):
        assert np.all(sf.attenuation(below, L, GROUND, up, normal_mode=m) == 1.0)


def test_casters_multiply_and_double_darken(ball):
    v, f, _, field = ball
    L = sh_lights.constant(ORDER)
    up = np.tile([0.0, 0.0, 1.0], (len(GROUND), 1))
    c1, c2 = sf.Caster(field, np.array([0.0, 0.0, 1.5])), sf.Caster(field, np.array([1.5, 0.0, 2.0]))
    a1, a2 = sf.attenuation(c1, L, GROUND, up), sf.attenuation(c2, L, GROUND, up)
    assert np.allclose(sf.attenuation([c1, c2], L, GROUND, up), a1 * a2)
    # the limit: two casters on one spot darken twice where the sky is lost once
    both = sf.attenuation([c1, c1], L, GROUND[:1], up[:1])[0, 0]
    once = traced(v + [0, 0, 1.5], f, L, GROUND[:1], up[:1])[0, 0]
    assert both < once - 0.2


def test_max_mode_shadows_only_the_bright_part(ball):
    _, _, _, field = ball
    up = np.tile([0.0, 0.0, 1.0], (len(GROUND), 1))
    c = sf.Caster(field, np.array([0.0, 0.0, 1.5]))
    uni = sh_lights.constant(ORDER)
    # uniform light: every normal sees the same irradiance, the two modes agree
    assert np.allclose(sf.attenuation(c, uni, GROUND, up, mode="max"), sf.attenuation(c, uni, GROUND, up), atol=1e-6)
    # a sun low on the other side: the receiver's own irradiance is small, so the ratio darkens a
    # lot; against the brightest irradiance the ball's (dim) part of the sky matters little
    sun = 0.5 * uni + sh_lights.cone([-1.0, 0.0, 0.2], 0.3, ORDER)
    r, m = sf.attenuation(c, sun, GROUND[:1], up[:1]), sf.attenuation(c, sun, GROUND[:1], up[:1], mode="max")
    print(r, m)
    assert np.all(m > r + 0.1)


# ------------------------------------------------------------------------------- the bake
def test_bake_is_identical_for_any_chunking_and_thread_count():
    v, f = _box()
    a = sf.bake(v, f, _settings(resolution=4, samples=32, chunk_rays=1 << 20, workers=1))
    b = sf.bake(v, f, _settings(resolution=4, samples=32, chunk_rays=300, workers=2))
    for k in sf.ARRAYS:
        assert a[k].shape == b[k].shape and np.array_equal(a[k], b[k]), k
    assert a["prv_weights"].shape == (6, 4, 4, 16) and a["occlusion"].shape == (8, 6, 4, 4, 16)


def test_settings_refuse_bad_input_with_the_reason():
    with pytest.raises(ValueError, match="pca 40 exceeds"):
        _settings(pca=40).validate()
    with pytest.raises(ValueError, match="GiB"):
        _settings(resolution=128, shells=64, order=8, pca=0).validate()
    with pytest.raises(ValueError, match="shells must be in"):
        _settings(shells=1).validate()
    v, f = _box()
    with pytest.raises(ValueError, match="zero surface area"):
        sf.bake(np.zeros((3, 3)), np.array([[0, 1, 2]]), _settings())


# ------------------------------------------------------------------------------- CLI
def _cli(*args):
    return subprocess.run([sys.executable, "-m", "core.cli", *args], capture_output=True, text=True, timeout=120)


def test_cli_bakes_and_attenuates_like_the_api(tmp_path, capsys):
    from tests.testdata import data_path

    v, f = _box()
    mesh = tmp_path / "case.obj"
    trimesh.Trimesh(v, f, process=False).export(mesh)
    out = tmp_path / "S.npz"
    r = _cli("shadowfield", str(mesh), "--order", "3", "--shells", "4", "--pca", "8", "--resolution", "4",
             "--samples", "32", "--out", str(out))
    assert r.returncode == 0, r.stderr
    np.save(tmp_path / "P.npy", GROUND)
    np.save(tmp_path / "N.npy", np.tile([0.0, 0.0, 1.0], (len(GROUND), 1)))
    env = data_path("probes/grace.hdr")
    r = _cli("attenuate", str(out), "--env", str(env), "--caster-at", "-0.2,0,1.2", "--caster-at", "1,0,2",
             "--points", str(tmp_path / "P.npy"), "--normals", str(tmp_path / "N.npy"), "--json",
             str(tmp_path / "a.json"))
    assert r.returncode == 0, r.stderr
    got = np.array(json.loads((tmp_path / "a.json").read_text())["attenuation"])
    from core import envmap, imageio

    field = sf.ShadowField.load(out)
    light = envmap.project(imageio.read_image(env), 3)
    want = sf.attenuation([sf.Caster(field, np.array([-0.2, 0, 1.2])), sf.Caster(field, np.array([1.0, 0, 2]))],
                          light, GROUND, np.tile([0.0, 0.0, 1.0], (len(GROUND), 1)))
    assert got.shape == (len(GROUND), 3) and np.allclose(got, want, atol=1e-12) and got.min() < 0.9
    # bad input: status 2, one line naming the option or file, the earlier output untouched
    before = (tmp_path / "a.json").read_bytes()
    np.save(tmp_path / "bad.npy", np.zeros((3, 2)))
    from core import cli

    for args, msg in [(["--points", str(tmp_path / "bad.npy")], "--points"),
                      (["--points", str(tmp_path / "P.npy"), "--normals", str(tmp_path / "missing.npy")], "--normals"),
                      (["--points", str(tmp_path / "P.npy"), "--caster-scale", "0"], "--caster-scale"),
                      (["--points", str(tmp_path / "P.npy"), "--env", str(tmp_path / "none.hdr")], "--env")]:
        capsys.readouterr()
        rc = cli.main(["attenuate", str(out), "--env", str(env), "--caster-at", "0,0,1", *args, "--json",
                       str(tmp_path / "a.json")])
        err = capsys.readouterr().err
        assert rc == 2 and msg in err and len(err.strip().splitlines()) == 1, err
    assert (tmp_path / "a.json").read_bytes() == before
    rc = cli.main(["shadowfield", str(mesh), "--out", str(tmp_path / "no" / "S.npz")])
    err = capsys.readouterr().err
    assert rc == 2 and "--out" in err and "folder does not exist" in err


def test_pca_is_lapack_accurate_and_reconstructs():
    rng = np.random.default_rng(3)
    X = rng.normal(size=(500, 7)) @ rng.normal(size=(7, 32)) + rng.normal(size=32)  # rank 7 + mean
    mean, basis, w = sf.pca(X, 7)
    assert np.abs(basis @ basis.T - np.eye(7)).max() < 1e-12
    assert np.abs(mean + w @ basis - X).max() < 1e-9 * np.abs(X).max()
    C = np.cov((X - mean).T, bias=True) * len(X)
    top = np.sort(np.linalg.eigvalsh(C))[::-1][:7]
    assert np.allclose(np.sort(np.sum(w * w, axis=0))[::-1], top, rtol=1e-10)


def test_exr_images_and_sidecar_round_trip(tmp_path, box):
    from core import shadow_field_exr

    _, _, res, field = box
    files = shadow_field_exr.write_images(tmp_path / "out", "case", field)
    assert "case.shadow.json" in files and "case.shadow_ao.exr" in files
    assert len([f for f in files if "_prv_" in f]) == 4 and len([f for f in files if "_mom_" in f]) == 12
    back = shadow_field_exr.read_images(tmp_path / "out", "case")
    for k in ("ao_slope", "ao_visibility", "prv_mean", "prv_basis", "prv_weights", "mom_mean", "mom_basis",
              "mom_weights"):
        assert np.array_equal(getattr(back, k), getattr(field, k)), k
    L, pts = _light(), GROUND + [0, 0, 0.0]
    up = np.tile([0.0, 0.0, 1.0], (len(pts), 1))
    c = np.array([0.2, 0.1, 1.4])
    assert np.array_equal(sf.attenuation(sf.Caster(back, c), L, pts, up), sf.attenuation(sf.Caster(field, c), L, pts, up))
    (tmp_path / "out" / "case.shadow_mom_3.exr").unlink()
    with pytest.raises(ValueError, match="image missing"):
        shadow_field_exr.read_images(tmp_path / "out", "case")
