"""LDPRT fit quality against an independent joint fit, and spatial coherence (issue 17).

The reference fit here is written independently of core.ldprt: greedy exhaustive search over
1000 Fibonacci hemisphere directions (each new lobe's direction by the exact joint
least-squares error with the lobes already placed, coefficients by numpy's pseudo-inverse),
then one joint Levenberg–Marquardt over all axes (scipy.optimize.least_squares, spherical
angles, coefficients eliminated per band with lstsq: variable projection).
"""
import math
import threading
import time

import numpy as np
import pytest
import trimesh
from scipy.optimize import least_squares

from core import envmap, imageio, jobs, ldprt, ldprt_coherent, relight, sh, sh_rotate
from core.transfer import BakeSettings, MeshInput, bake
from tests.core import meshes
from tests.testdata import data_path


# ---------------------------------------------------------------- the independent reference
def fib_hemisphere(n):
    i = np.arange(n) + 0.5
    z = i / n
    r = np.sqrt(1 - z * z)
    phi = i * math.pi * (3 - math.sqrt(5))
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], 1)


def sph(angles):
    th, ph = angles[..., 0], angles[..., 1]
    return np.stack([np.sin(th) * np.cos(ph), np.sin(th) * np.sin(ph), np.cos(th)], -1)


def varpro_residual(axes, t, order):
    """Residual of the best coefficients for fixed axes (K, 3): per band lstsq, band 0 one number."""
    Y = sh.eval_basis(axes, order)
    out = []
    for l in range(order):
        sl = slice(l * l, (l + 1) ** 2)
        A = Y[:, sl].T[:, :1] if l == 0 else Y[:, sl].T
        c, *_ = np.linalg.lstsq(A, t[sl], rcond=None)
        out.append((t[sl] - A @ c).ravel())
    return np.concatenate(out)


def joint_errors(prev, cands, t, order):
    axes = np.concatenate([np.broadcast_to(prev, (len(cands),) + prev.shape), cands[:, None]], 1)
    Y = sh.eval_basis(axes.reshape(-1, 3), order).reshape(len(cands), axes.shape[1], -1)
    err = np.zeros(len(cands))
    for l in range(1, order):
        sl = slice(l * l, (l + 1) ** 2)
        A = Y[:, :, sl].transpose(0, 2, 1)
        r = t[sl][None] - A @ np.linalg.pinv(A) @ t[sl][None]
        err += (r * r).sum((1, 2))
    return err


DIRS = fib_hemisphere(1000)


def reference_fit(t, K, order):
    """(n², 3) SH of the reference K-lobe fit of one transfer vector t (n², 3)."""
    axes = np.zeros((0, 3))
    for _ in range(K):
        axes = np.concatenate([axes, DIRS[[int(np.argmin(joint_errors(axes, DIRS, t, order)))]]])
    x0 = np.stack([np.arccos(np.clip(axes[:, 2], -1, 1)), np.arctan2(axes[:, 1], axes[:, 0])], 1).ravel()
    sol = least_squares(lambda x: varpro_residual(sph(x.reshape(-1, 2)), t, order), x0, method="lm",
                        xtol=1e-10, ftol=1e-10)
    return t - varpro_residual(sph(sol.x.reshape(-1, 2)), t, order).reshape(t.shape)


def rel_rms(got, ref):
    return float(np.sqrt(((got - ref) ** 2).mean() / (ref ** 2).mean())), float((got - ref).mean() / ref.mean())


@pytest.fixture(scope="module")
def cow():
    m = trimesh.load(str(data_path("cow.obj")), process=False, maintain_order=True)
    v, f = np.asarray(m.vertices), np.asarray(m.faces)
    res = bake([MeshInput("c", v, f, albedo=(0.8, 0.65, 0.5))],
               BakeSettings(order=6, samples=1024, mode="interreflected", bounces=2, seed=0))
    light = envmap.project(imageio.read_image(data_path("probes/pisa.hdr")), 6)  # the Pisa courtyard
    R = sh_rotate.euler_zyz_matrix(np.array([2.5]), np.array([0.6]), np.array([1.0]))[0]
    return res.transfers["c"].astype(np.float64), f, sh_rotate.rotate(light, R)


def test_cow_three_lobes_at_least_as_good_as_an_independent_joint_fit(cow):
    t, f, light = cow
    prt = relight.exit_radiance(t, light).astype(np.float64)
    a, z, e = ldprt.fit(t, 3, faces=f)  # the product's path: coherent lobes
    got = ldprt.exit_radiance(a, z, light).astype(np.float64)
    rms, bias = rel_rms(got, prt)
    sub = np.arange(0, len(t), 37)  # the reference is slow: every 37th vertex (79)
    ref_sh = np.array([reference_fit(t[v], 3, 6) for v in sub])
    ref_rms, ref_bias = rel_rms(relight.exit_radiance(ref_sh, light).astype(np.float64), prt[sub])
    sub_rms, _ = rel_rms(got[sub], prt[sub])
    ref_err = np.linalg.norm((ref_sh - t[sub]).reshape(len(sub), -1), axis=1) / np.linalg.norm(
        t[sub].reshape(len(sub), -1), axis=1)
    print(f"cow order 6, 3 lobes: LDPRT vs PRT relRMS {100 * rms:.3f} % bias {100 * bias:.3f} %; on {len(sub)} "
          f"vertices {100 * sub_rms:.3f} % vs the independent joint fit's {100 * ref_rms:.3f} %; mean fit error "
          f"{e[sub].mean():.4f} vs {ref_err.mean():.4f}")
    # measured: 0.69 % / 0.04 % over all vertices; subset 0.66 % vs reference 0.70 % (before issue 17: 1.21 %)
    assert sub_rms <= ref_rms
    assert rms <= 0.0155 and abs(bias) <= 0.0025
    assert e[sub].mean() <= 1.05 * ref_err.mean()


def test_cow_one_lobe_stays_in_range(cow):
    t, f, light = cow
    prt = relight.exit_radiance(t, light).astype(np.float64)
    a, z, _ = ldprt.fit(t, 1, faces=f)
    rms, _ = rel_rms(ldprt.exit_radiance(a, z, light).astype(np.float64), prt)
    print(f"cow order 6, 1 lobe: relRMS {100 * rms:.2f} %")  # measured 4.4 %
    assert 0.038 <= rms <= 0.079


def test_unshadowed_single_lobe_stays_exact_with_faces():
    v, f = meshes.sphere(2)
    t = bake([MeshInput("s", v, f)], BakeSettings(order=4, samples=16, mode="unshadowed")).transfers["s"]
    a, z, err = ldprt.fit(t, 1, faces=f)
    assert err.max() < 1e-5
    n = v / np.linalg.norm(v, axis=1, keepdims=True)
    assert np.einsum("vi,vi->v", a[:, 0], n).min() > 0.999


def test_signs_agree_between_neighbours():
    """One lobe whose band-1 coefficient changes sign across a grid: the per-vertex sign rule
    flips the axis along that line (a triangle there interpolates s and −s); the coherent fit
    keeps one sign over the whole mesh, with the same functions."""
    v, f = meshes.grid(12)
    V = len(v)
    ang = 0.3 + 2.4 * (v[:, 0] + 0.5)  # the axis tilts across the grid
    axes = np.stack([np.sin(ang), np.zeros(V), np.cos(ang)], 1)[:, None]
    z = np.zeros((V, 1, 4, 3))
    z[:, 0, 0] = 1.0
    z[:, 0, 1] = (v[:, 1] * 4.0)[:, None]  # band 1 changes sign at y = 0
    z[:, 0, 2] = 0.8
    z[:, 0, 3] = 0.3
    t = ldprt.to_sh(axes, z).astype(np.float64)
    edges = ldprt_coherent.edges_from_faces(f, V)
    a0, _, e0 = ldprt.fit(t, 1)
    a1, _, e1 = ldprt.fit(t, 1, faces=f)
    d0 = np.einsum("ei,ei->e", a0[edges[:, 0], 0], a0[edges[:, 1], 0])
    d1 = np.einsum("ei,ei->e", a1[edges[:, 0], 0], a1[edges[:, 1], 0])
    assert (d0 < 0).sum() > 0, "the test needs the per-vertex rule to flip somewhere"
    assert d1.min() > 0.9
    assert e0.max() < 1e-4 and np.all(e1 <= e0 + ldprt_coherent.TOLERANCE + 1e-6)


@pytest.fixture(scope="module")
def spot3():
    m = trimesh.load(str(data_path("spot.obj")), process=False, maintain_order=True)
    v, f = np.asarray(m.vertices), np.asarray(m.faces)
    t = bake([MeshInput("s", v, f)], BakeSettings(order=3, samples=1024, mode="shadowed", seed=0)).transfers["s"]
    return t.astype(np.float64), f


def surface_rel_rms(axes, zh, t, v, f, light):
    """Area-weighted relRMS over the surface (15 barycentric points per triangle) of the exit
    radiance of the interpolated lobes (axes interpolated and normalised, as the preview does)
    against the interpolated PRT radiance (the PRT preview): the rest-pose preview comparison
    without a renderer."""
    area = 0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)
    bs = np.array([(i / 4, j / 4, 1 - i / 4 - j / 4) for i in range(5) for j in range(5 - i)]) * 0.9 + 0.1 / 3
    num = den = 0.0
    for b in bs:
        ax = np.einsum("j,tjki->tki", b, axes[f])
        ax /= np.linalg.norm(ax, axis=-1, keepdims=True)
        got = ldprt.exit_radiance(ax, np.einsum("j,tjklc->tklc", b, zh[f]), light).astype(np.float64)
        ref = relight.exit_radiance(np.einsum("j,tjic->tic", b, t[f]), light).astype(np.float64)
        num += (area[:, None] * (got - ref) ** 2).sum()
        den += (area[:, None] * ref ** 2).sum()
    return float(np.sqrt(num / den))


def test_coherent_lobes_interpolate_better_on_spot(spot3):
    """Spot, order 3, 3 lobes (the issue's preview case): the per-triangle centroid error of the
    interpolated lobes drops, and no vertex pays more than TOLERANCE of fit error for it."""
    t, f = spot3
    a0, z0, e0 = ldprt.fit(t, 3)
    a1, z1, e1 = ldprt.fit(t, 3, faces=f)
    light = envmap.project(imageio.read_image(data_path("probes/grace.hdr")), 3)
    before = ldprt_coherent.coherence_summary(ldprt_coherent.triangle_coherence(a0, z0, t, f))
    after = ldprt_coherent.coherence_summary(ldprt_coherent.triangle_coherence(a1, z1, t, f))
    rb = ldprt_coherent.coherence_summary(ldprt_coherent.triangle_coherence(a0, z0, t, f, light=light))
    ra = ldprt_coherent.coherence_summary(ldprt_coherent.triangle_coherence(a1, z1, t, f, light=light))
    print("spot order 3, 3 lobes, triangle coherence (transfer) before", before, "after", after)
    print("  (radiance, grace) before", rb, "after", ra)
    assert np.all(e1 <= e0 + ldprt_coherent.TOLERANCE + 1e-6)
    # measured: mean 0.043 -> 0.037, p99 0.24 -> 0.21, max 0.47 -> 0.29
    assert after["max"] < 0.8 * before["max"] and after["p99"] < before["p99"] and after["mean"] < before["mean"]
    assert ra["p99"] < rb["p99"] and ra["max"] < rb["max"]
    # over the whole surface, under the rotated Pisa courtyard: measured 2.92 % -> 1.76 %
    # (the fit before issue 17: 2.61 %)
    m = trimesh.load(str(data_path("spot.obj")), process=False, maintain_order=True)
    v = np.asarray(m.vertices)
    pisa = sh_rotate.rotate(envmap.project(imageio.read_image(data_path("probes/pisa.hdr")), 3),
                            sh_rotate.euler_zyz_matrix(np.array([2.5]), np.array([0.6]), np.array([1.0]))[0])
    s0 = surface_rel_rms(a0.astype(np.float64), z0.astype(np.float64), t, v, f, pisa)
    s1 = surface_rel_rms(a1.astype(np.float64), z1.astype(np.float64), t, v, f, pisa)
    print(f"  surface relRMS of the lobe-interpolated vs the PRT-interpolated radiance: {100 * s0:.2f} % -> {100 * s1:.2f} %")
    assert s1 < 0.75 * s0


def test_coherence_figure_against_brute_force():
    """triangle_coherence equals evaluating the interpolated lobes and the interpolated transfer
    on a dense sphere grid."""
    rng = np.random.default_rng(4)
    V, K, order = 6, 2, 3
    axes = rng.normal(size=(V, K, 3))
    axes /= np.linalg.norm(axes, axis=2, keepdims=True)
    z = rng.normal(size=(V, K, order, 3))
    t = ldprt.to_sh(axes, z).astype(np.float64) + 0.1 * rng.normal(size=(V, order * order, 3))
    f = np.array([[0, 1, 2], [3, 4, 5]])
    got = ldprt_coherent.triangle_coherence(axes, z, t, f)
    d, w = envmap.geometry("equirect", (128, 256))
    d, w = d.reshape(-1, 3), w.reshape(-1)
    Y = sh.eval_basis(d, order)
    for i, tri in enumerate(f):
        s = axes[tri].mean(0)
        s /= np.linalg.norm(s, axis=1, keepdims=True)
        zz = z[tri].mean(0)
        fun = np.zeros((len(d), 3))
        for k in range(K):
            y0 = sh.eval_basis(np.stack([np.zeros(len(d)), np.zeros(len(d)), d @ s[k]], 1), order)
            for l in range(order):
                fun += zz[k, l][None] * y0[:, [sh.index(l, 0)]]
        ref = Y @ t[tri].mean(0)
        num = np.sqrt((w[:, None] * (fun - ref) ** 2).sum())
        den = np.sqrt((w[:, None] * ref ** 2).sum())
        assert abs(got[i] - num / den) < 0.01 * num / den + 1e-4


def test_graph_helpers():
    # two separate triangles and a lone vertex
    f = np.array([[0, 1, 2], [3, 4, 5]])
    g = ldprt_coherent.Graph(ldprt_coherent.edges_from_faces(f, 7), 7)
    assert list(g.components()) == [0, 0, 0, 3, 3, 3, 6]
    layers = g.layers()
    assert sorted(np.concatenate(layers)) == list(range(7)) and list(layers[0]) == [0, 3, 6]
    v, f = meshes.grid(9)
    e = ldprt_coherent.edges_from_faces(f, len(v))
    g = ldprt_coherent.Graph(e, len(v))
    classes = ldprt_coherent.colour_classes(g)
    colour = np.full(len(v), -1)
    for c, rows in enumerate(classes):
        colour[rows] = c
    assert (colour >= 0).all() and np.all(colour[e[:, 0]] != colour[e[:, 1]]) and len(classes) <= 8
    # texel grid: a 3×3 block with one hole → 4 full 2×2 blocks minus the hole's
    W, H = 4, 3
    rows = np.array([y * W + x for y in range(3) for x in range(3) if (x, y) != (2, 2)])
    tri = ldprt_coherent.grid_faces(rows, W, H)
    assert len(tri) == 2 + 2 + 2 + 1 and tri.max() < len(rows)
    ge = ldprt_coherent.grid_edges(rows, W, H)
    assert len(ge) == 10  # 12 grid edges of a 3×3 block minus the 2 at the hole


def test_cancel_ends_an_order_8_four_lobe_fit_quickly():
    rng = np.random.default_rng(5)
    t = rng.normal(size=(8192, 64, 3)) * np.exp(-0.3 * sh.band_of(8))[None, :, None]
    job = ldprt.FitJob({"x": t}, ldprt.Settings(lobes=4, workers=2))
    done = {}

    def go():
        try:
            jobs.run(job)
        except jobs.Cancelled:
            done["cancelled"] = time.perf_counter()

    th = threading.Thread(target=go)
    th.start()
    time.sleep(1.0)
    t0 = time.perf_counter()
    job.cancel()
    th.join(30)
    assert "cancelled" in done and job.result is None
    print(f"cancel took {done['cancelled'] - t0:.2f} s")
    assert done["cancelled"] - t0 < 2.0  # before: one 4096-vertex chunk, 9-11 s


def test_texel_ldprt_maps_are_coherent_over_the_texel_grid():
    """High -> low texel LDPRT maps (3 lobes): the texel-grid coherence figure (2×2 blocks as
    triangles, what a bilinear lookup blends) drops, each texel within TOLERANCE of its
    independent fit."""
    from core import texel, transfer as tr
    from tests.core.test_texels import QUAD_F, QUAD_UV, QUAD_V, displaced

    R = 24
    hv, hf, _ = displaced()
    res = texel.bake([MeshInput("high", hv, hf, albedo=0.8)],
                     [texel.TexelTarget(MeshInput("low", QUAD_V, QUAD_F, albedo=0.8), QUAD_UV, high=("high",), cage=0.4)],
                     tr.BakeSettings(order=3, samples=128), texel.TexelSettings(resolution=R, margin=0, ldprt=3))
    a = res.arrays["low"]
    c = res.metadata["ldprt"]["coherence"]["targets"]["low"]
    print("texel coherence before", c["before"], "after", c["after"])
    assert c["after"]["p99"] < c["before"]["p99"] and c["after"]["mean"] < c["before"]["mean"]
    rows = np.flatnonzero(a["coverage"].reshape(-1) > 0)
    t = a["transfer"].reshape(R * R, 9, 3)[rows].astype(np.float64)
    _, _, e0 = ldprt.fit(t, 3)
    e1 = a["error"].reshape(-1)[rows]
    assert np.all(e1 <= e0 + ldprt_coherent.TOLERANCE + 1e-5)
    # the stored maps are the coherent fit of the grid: recompute the figure from them
    f = ldprt_coherent.grid_faces(rows, R, R)
    got = ldprt_coherent.coherence_summary(ldprt_coherent.triangle_coherence(
        a["axes"].reshape(R * R, 3, 3)[rows], a["zh"].reshape(R * R, 3, 3, 3)[rows], t, f))
    assert abs(got["mean"] - c["after"]["mean"]) < 1e-3 * max(1.0, c["after"]["mean"])


def test_coherent_fit_job_is_deterministic_and_matches_fit(spot3):
    """The job's coherence passes (colour classes in row chunks, on the pool) give exactly the
    single-threaded fit(..., faces=...), for any worker count; the metadata carries the figure."""
    t, f = spot3
    t = t[:1200]
    f = f[(f < 1200).all(axis=1)]
    ref = ldprt.fit(t, 2, faces=f)
    for workers in (1, 2):
        r = jobs.run(ldprt.FitJob({"s": t}, ldprt.Settings(lobes=2, workers=workers), faces={"s": f}))
        for k, want in zip(("axes", "zh", "error"), ref):
            np.testing.assert_array_equal(r.arrays["s"][k], want)
        c = r.metadata["coherence"]["targets"]["s"]
        assert c["after"]["mean"] <= c["before"]["mean"] and r.metadata["coherence"]["tolerance"] == ldprt_coherent.TOLERANCE
