"""Probe volumes (core/volume.py, core/volume_ops.py) against independent references.

Scenes are built here from subdivided rectangles and boxes; the Monte-Carlo references
intersect rays with the planes analytically (no ray engine) and evaluate the exit radiance of
a Lambertian plane in closed form.
"""
import json
import math

import numpy as np
import pytest

from core import cli, products, sh, sh_lights, sh_ops, sh_rotate, volume, volume_ops
from core.scene import MeshInput
from tests.testdata import data_path


# ------------------------------------------------------------------------------ helpers
def rect(origin, u, v, nu=8, nv=8):
    """Subdivided parallelogram origin + s·u + t·v; front normal u × v."""
    o, u, v = (np.asarray(a, dtype=np.float64) for a in (origin, u, v))
    s, t = np.meshgrid(np.linspace(0, 1, nu + 1), np.linspace(0, 1, nv + 1), indexing="ij")
    pts = o + s.reshape(-1, 1) * u + t.reshape(-1, 1) * v
    i = (np.arange(nu)[:, None] * (nv + 1) + np.arange(nv)[None, :]).reshape(-1)
    return pts, np.concatenate([np.stack([i, i + nv + 1, i + nv + 2], 1), np.stack([i, i + nv + 2, i + 1], 1)])


def merge(parts):
    off = np.cumsum([0] + [len(v) for v, _ in parts])
    return np.concatenate([v for v, _ in parts]), np.concatenate([f + o for (_, f), o in zip(parts, off)])


def box(lo, hi, n=2):
    """Closed box, outward normals."""
    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    X, Y, Z = np.diag(hi - lo)
    return merge([rect(lo, Y, X, n, n), rect(lo + Z, X, Y, n, n), rect(lo, X, Z, n, n),
                  rect(lo + Y, Z, X, n, n), rect(lo, Z, Y, n, n), rect(lo + X, Y, Z, n, n)])


def irradiance_error(c, ref, order=3):
    """rms over normals of the L2 irradiance difference / peak reference irradiance."""
    A = np.array([sh_ops.cosine_lobe_a(l) for l in sh.band_of(order)])
    Y = sh.eval_basis(volume.sphere_directions(2000), order) * A
    e, er = Y @ c, Y @ ref
    return float(np.sqrt(np.mean((e - er) ** 2)) / np.abs(er).max())


def far_speck():
    """A tiny sphere 100 units away: a scene (volumes need one) that no probe ray meets."""
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=1, radius=0.01)
    return [MeshInput("speck", np.asarray(m.vertices) + [100.0, 0, 0], np.asarray(m.faces))]


def lighting(order):
    return sh_lights.cone([0.6, -0.3, 0.75], 0.25, order, color=(3.0, 2.5, 2.0)) + \
        sh_lights.sky([0, 0, 1], order, (0.2, 0.3, 0.5))


# ------------------------------------------------------------------------------ the estimator
@pytest.mark.parametrize("order_in", [3, 5])
def test_probe_in_empty_space_is_the_identity(order_in):
    s = volume.VolumeSettings(bounds=(-1, -1, -1, 1, 1, 1), resolution=(2, 2, 2), order=3, order_in=order_in,
                              samples=512, bounces=1, surface_samples=16)
    res = volume.bake(far_speck(), s)
    M = res["matrix"]
    ident = np.zeros((9, order_in ** 2))
    ident[:, :9] = np.eye(9)
    assert M.shape == (2, 2, 2, 9, order_in ** 2, 3) and M.dtype == np.float32
    assert np.abs(M - ident[None, None, None, :, :, None]).max() < 1e-5  # float32 rotations
    assert res["valid"].all() and np.all(res["validity"] == 1.0) and not res["offset"].any()
    # so a probe returns the environment's own SH (here an HDR probe projected like core.cli project)
    L = cli._project(str(data_path("probes/grace.hdr")), order_in, "equirect")
    R = volume_ops.relight(M, L)
    assert np.allclose(R, L[:9], rtol=1e-5, atol=1e-5 * np.abs(L).max())


def test_ray_set_quadrature():
    """Why spherical Fibonacci: its raw quadrature of Y_a Y_b (the identity) is ~3x closer
    than Hammersley's at the default 1024 rays (the bake then corrects the remainder)."""
    errs = {}
    for name in volume.RAY_SETS:
        d = volume.sphere_directions(1024, name)
        assert np.allclose(np.linalg.norm(d, axis=1), 1.0)
        Y = sh.eval_basis(d, 5)
        Q = (Y[:, :9] * (4 * np.pi / len(d))).T @ Y
        I = np.zeros_like(Q)
        I[:, :9] = np.eye(9)
        errs[name] = np.linalg.norm(Q - I) / 3.0
    assert errs["fibonacci"] < 5e-4 and errs["fibonacci"] < errs["hammersley"] / 2
    with pytest.raises(ValueError, match="unknown ray set"):
        volume.sphere_directions(16, "random")


def wall_scene(albedo=(0.8, 0.6, 0.4)):
    """A 40 × 40 wall in the plane x = 0 facing +x."""
    v, f = rect((0, -20, -20), (0, 40, 0), (0, 0, 40), 16, 16)
    return [MeshInput("wall", v, f, albedo=albedo)]


def wall_reference(p, L, order_out, order_in, albedo, bounce=True, n=400_000, seed=5):
    """Brute-force probe radiance SH at ``p`` in front of the wall: uniform random rays; a ray
    meeting the wall's square sees its exact exit radiance ρ Σ_l A_l/π L_lm Y_lm(x̂) (an
    unoccluded Lambertian plane under distant light), any other ray the lighting itself."""
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = -p[0] / d[:, 0]
    q = p + t[:, None] * d
    hit = (d[:, 0] < 0) & (np.abs(q[:, 1]) < 20) & (np.abs(q[:, 2]) < 20)
    rad = sh.eval_basis(d, order_in) @ L
    exit_ = np.zeros(3)
    if bounce:
        yn = sh.eval_basis(np.array([[1.0, 0, 0]]), order_in)[0]
        for l in range(order_in):
            for m in range(-l, l + 1):
                exit_ += sh_ops.cosine_lobe_a(l) / np.pi * L[sh.index(l, m)] * yn[sh.index(l, m)]
        exit_ *= np.asarray(albedo)
    rad[hit] = exit_
    return (sh.eval_basis(d, order_out) * (4 * np.pi / n)).T @ rad


@pytest.mark.parametrize("bounces", [1, 0])
def test_probe_near_a_bright_wall_matches_brute_force(bounces):
    albedo = (0.8, 0.6, 0.4)
    p = np.array([0.5, -0.5, -0.5])
    s = volume.VolumeSettings(bounds=(0.5, -0.5, -0.5, 1.5, 0.5, 0.5), resolution=(2, 2, 2), order=3, order_in=5,
                              samples=1024, bounces=bounces, surface_samples=64, seed=3)
    res = volume.bake(wall_scene(albedo), s)
    M = res["matrix"][0, 0, 0]
    R0 = sh_rotate.rotation_matrix(sh_rotate.euler_zyz_matrix(0.7, 1.1, -0.4), 5)
    for L in (lighting(5), R0 @ lighting(5)):  # the lighting and a turned copy of it
        ref = wall_reference(p, L, 3, 5, albedo, bounce=bounces > 0)
        R = volume_ops.relight(M, L)
        rel = np.linalg.norm(R - ref) / np.linalg.norm(ref)
        assert rel < 0.015, rel  # measured 0.5 %; the reference's own noise is ~0.2 %
        assert irradiance_error(R, ref) < 0.01
    if bounces:  # the wall's bounced light is in: brighter than the black-wall probe
        dark = volume.bake(wall_scene(albedo), volume.VolumeSettings(**{**vars(s), "bounces": 0}))
        assert np.all(volume_ops.relight(M, lighting(5))[0] > volume_ops.relight(dark["matrix"][0, 0, 0],
                                                                                 lighting(5))[0] + 0.1)


def test_rotating_the_lighting_equals_rotating_the_scene():
    """M(x) @ D(R) L (environment turned by R) equals D(R) M'(R⁻¹x) @ L, where M' is a fresh bake
    of the scene turned by R⁻¹ (the same relative configuration)."""
    parts = [rect((-3, -3, 0), (6, 0, 0), (0, 6, 0), 6, 6), box((0.3, -0.6, 0), (1.1, 0.4, 0.9)),
             rect((-1.6, -3, 0), (0, 6, 0), (0, 0, 2), 6, 2)]
    Rz = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])  # 90° about z: the grid maps onto itself
    s = volume.VolumeSettings(bounds=(-1, -1, 0.3, 1, 1, 1.3), resolution=(3, 3, 2), order=3, order_in=4,
                              samples=2048, bounces=1, surface_samples=64, seed=1)

    def meshes(R):
        return [MeshInput(f"m{i}", v @ R.T, f, albedo=0.7) for i, (v, f) in enumerate(parts)]

    M = volume.bake(meshes(np.eye(3)), s)["matrix"]
    Mr = volume.bake(meshes(Rz.T), s)["matrix"]  # scene turned by R⁻¹
    L = lighting(4)
    D4, D3 = sh_rotate.rotation_matrix(Rz, 4), sh_rotate.rotation_matrix(Rz, 3)
    lhs = volume_ops.relight(M, D4 @ L)  # (3, 3, 2, 9, 3)
    # grid point x = (i, j) ↦ R⁻¹x: (x, y) → (y, −x), i.e. [i, j] → [j, 2 − i]
    rhs = np.einsum("ab,ijkbc->ijkac", D3, volume_ops.relight(Mr, L))
    rhs = np.stack([np.stack([rhs[j, 2 - i] for j in range(3)]) for i in range(3)])
    errs = [irradiance_error(lhs[i, j, k], rhs[i, j, k]) for i in range(3) for j in range(3) for k in range(2)]
    assert max(errs) < 0.03, errs  # different per-probe ray rotations: Monte-Carlo noise only


def test_bake_is_deterministic_whatever_the_threads():
    m = [MeshInput("b", *box((-0.3, -0.3, -0.3), (0.3, 0.3, 0.3)), albedo=0.6),
         MeshInput("g", *rect((-2, -2, -0.31), (4, 0, 0), (0, 4, 0), 4, 4), albedo=0.5)]
    base = dict(bounds=(-1, -1, -0.2, 1, 1, 1), resolution=(3, 3, 3), samples=128, surface_samples=32, bounces=2)
    a = volume.bake(m, volume.VolumeSettings(**base, workers=1, chunk_rays=1024))
    b = volume.bake(m, volume.VolumeSettings(**base, workers=2, chunk_rays=1024))
    c = volume.bake(m, volume.VolumeSettings(**base, workers=2, chunk_rays=300))
    for k in ("matrix", "validity", "valid", "offset"):
        assert np.array_equal(a[k], b[k]), k
        # another chunk size changes only BLAS's float32 summation order
        assert np.allclose(a[k], c[k], rtol=1e-5, atol=1e-6), k


@pytest.mark.parametrize("colours", [2, 3])
def test_colour_factored_hit_gathers_equal_the_full_ones(colours):
    """One bounce with per-mesh albedo takes the colour-factored path (per colour class for up
    to two chromaticities, per hit slot beyond); both must equal the plain 3-channel gathers."""
    m = [MeshInput("w", *rect((0, -3, -3), (0, 6, 0), (0, 0, 6), 6, 6), albedo=(0.9, 0.3, 0.1)),
         MeshInput("g", *rect((-3, -3, -1), (6, 0, 0), (0, 6, 0), 6, 6), albedo=(0.4, 0.4, 0.4)),
         MeshInput("c", *rect((-3, -3, 1), (0, 6, 0), (6, 0, 0), 6, 6), albedo=(0.2, 0.5, 0.8))][:colours + 1]
    if colours == 2:
        m[2] = MeshInput("c", m[2].positions, m[2].faces, albedo=0.7)  # grey again: the ground's chromaticity
    s = volume.VolumeSettings(bounds=(0.3, -1, -0.5, 1.5, 1, 0.5), resolution=(2, 3, 2), samples=256,
                              surface_samples=32, bounces=1)
    fast = volume.VolumeBake(m, s)
    full = volume.VolumeBake(m, s)
    full.allow_factoring = False
    a, b = volume.jobs.run(fast), volume.jobs.run(full)
    assert fast.factored and not full.factored
    assert (fast._face_class is not None) == (colours <= volume.MAX_COLOUR_CLASSES)
    assert np.allclose(a["matrix"], b["matrix"], rtol=1e-5, atol=1e-6)


def test_reused_surface_transfer_equals_baking_it():
    from core import transfer

    m = wall_scene()
    s = volume.VolumeSettings(bounds=(0.5, -0.5, -0.5, 1.5, 0.5, 0.5), resolution=(2, 2, 2), samples=256,
                              surface_samples=64, bounces=1)
    baked = volume.bake(m, s)
    t = transfer.bake(m, transfer.BakeSettings(order=5, samples=64, mode="shadowed", seed=0)).transfers
    reused = volume.bake(m, s, surface_transfer=t)
    assert np.allclose(baked["matrix"], reused["matrix"], atol=1e-6)
    with pytest.raises(ValueError, match="unknown meshes"):
        volume.VolumeBake(m, s, surface_transfer={"nope": t["wall"]})


# ------------------------------------------------------------------------------ validity
def test_probe_inside_a_closed_box_is_invalid_and_filled_from_neighbours():
    m = [MeshInput("box", *box((-0.3, -0.3, -0.3), (0.3, 0.3, 0.3)))]
    s = volume.VolumeSettings(bounds=(-1, -1, -1, 1, 1, 1), resolution=(5, 5, 5), order=2, order_in=2, samples=256,
                              bounces=0)
    job = volume.VolumeBake(m, s)
    res = volume.jobs.run(job)
    valid, M = res["valid"], res["matrix"]
    # the centre is 0.3 deep: more than 0.45 × the 0.5 spacing, so it cannot be moved out
    assert not valid[2, 2, 2] and res["validity"][2, 2, 2] == 0.0 and not res["offset"][2, 2, 2].any()
    assert valid.sum() == 124 and res.metadata["probes_invalid"] == 1
    # filled with the 1/d²-weighted mean of its 26 valid neighbours (the raw matrices of the job)
    nb = [(2 + a, 2 + b, 2 + c) for a in (-1, 0, 1) for b in (-1, 0, 1) for c in (-1, 0, 1) if (a, b, c) != (0, 0, 0)]
    w = np.array([1.0 / ((i - 2) ** 2 + (j - 2) ** 2 + (k - 2) ** 2) for i, j, k in nb])
    expect = sum(wi * M[i, j, k] for wi, (i, j, k) in zip(w, nb)) / w.sum()
    assert np.allclose(M[2, 2, 2], expect, atol=1e-6)
    assert np.abs(M[2, 2, 2]).max() > 0.1  # not the black interior


def test_virtual_offset_moves_a_probe_stuck_just_inside_a_wall():
    """A slab whose face is 0.1 in front of a probe column (spacing 1): those probes escape past
    the face (0.1 < 0.45 × spacing); probes 1.1 deep stay invalid."""
    m = [MeshInput("slab", *box((-0.1, -5, -5), (3, 5, 5), 6))]
    s = volume.VolumeSettings(bounds=(-2, -1, -1, 1, 1, 1), resolution=(4, 3, 3), order=2, order_in=2, samples=512,
                              bounces=0)
    res = volume.bake(m, s)
    valid, off = res["valid"], res["offset"]
    assert valid[:2].all()  # x = -2, -1: in front
    assert valid[2].all()  # x = 0: was 0.1 inside, moved out
    bias = s.surface_bias * 1.0
    # past the face, then (surface bias) out to ``bias`` in front of it
    assert np.allclose(off[2, ..., 0], -(0.1 + bias), atol=1e-3)
    assert np.abs(off[2, ..., 1:]).max() < 0.02  # the closest back-face ray is only nearly -x
    assert np.all(np.linalg.norm(off, axis=-1) < 0.45)
    assert not valid[3].any() and not off[3].any()  # x = 1: 1.1 deep, stays, filled
    assert res.metadata["probes_offset"] == 9 and res.metadata["probes_invalid"] == 9
    no = volume.bake(m, volume.VolumeSettings(**{**vars(s), "virtual_offset": False}))
    assert not no["valid"][2].any() and not no["offset"].any()


def test_probes_on_a_surface_keep_the_surface_bias():
    """Probes exactly on a floor would trace rays that graze it at t = 0; they move up by the
    surface bias (EEVEE's 0.05 × spacing) and then see the floor below."""
    m = [MeshInput("floor", *rect((-3, -3, 0), (6, 0, 0), (0, 6, 0), 6, 6), albedo=0.5)]
    s = volume.VolumeSettings(bounds=(-1, -1, 0, 1, 1, 1), resolution=(3, 3, 2), samples=512, bounces=1,
                              surface_samples=32)
    res = volume.bake(m, s)
    assert res["valid"].all()
    assert np.allclose(res["offset"][:, :, 0], [0, 0, 0.05], atol=1e-4) and not res["offset"][:, :, 1].any()
    # the moved probes see what a probe baked at z = 0.05 sees (ray noise only)
    ref = volume.bake(m, volume.VolumeSettings(**{**vars(s), "bounds": (-1, -1, 0.05, 1, 1, 1)}))
    L = lighting(5)
    moved, direct = volume_ops.relight(res["matrix"][:, :, 0], L), volume_ops.relight(ref["matrix"][:, :, 0], L)
    assert not ref["offset"].any()
    assert max(irradiance_error(moved[i, j], direct[i, j]) for i in range(3) for j in range(3)) < 0.01


# ------------------------------------------------------------------------------ lookups
def thin_wall_volume():
    """A 4 cm thick wall at x = 0.5 between probe planes x = 0 (shadow side) and x = 1 (sun)."""
    wall = box((0.48, -5, -5), (0.52, 5, 5), 8)
    floor = rect((-5, -5, -1), (10, 0, 0), (0, 10, 0), 10, 10)
    m = [MeshInput("wall", *wall, albedo=0.5), MeshInput("floor", *floor, albedo=0.5)]
    L = sh_lights.cone([1, 0.2, 0.3], 0.15, 5, color=(5, 5, 5)) + sh_lights.sky([0, 0, 1], 5, 0.05)
    s = volume.VolumeSettings(bounds=(0, -1, -0.5, 1, 1, 0.5), resolution=(2, 3, 3), samples=1024, bounces=1,
                              surface_samples=64)
    job = volume.VolumeBake(m, s)
    res = volume.jobs.run(job)
    return m, L, volume_ops.Volume.from_result(res, scene=job.scene)


def test_thin_wall_does_not_leak_through_the_lookup():
    m, L, vol = thin_wall_volume()
    rad = vol.relight(L)
    x = np.array([[0.4, 0.0, 0.0]])  # 8 cm in front of the wall, on the shadow side
    truth_s = volume.VolumeSettings(bounds=(0.4, 0, 0, 0.45, 0.05, 0.05), resolution=(2, 2, 2), samples=2048,
                                    bounces=1, surface_samples=64)
    truth = volume_ops.relight(volume.bake(m, truth_s)["matrix"][0, 0, 0], L)
    plain = irradiance_error(volume_ops.sample(vol, rad, x, leak_rule=False).coefficients[0], truth)
    eevee = irradiance_error(volume_ops.sample(vol, rad, x, normals=[[-1, 0, 0]], visibility=False).coefficients[0],
                             truth)
    vis = irradiance_error(volume_ops.sample(vol, rad, x).coefficients[0], truth)
    # measured: plain trilinear 287 % (60 % of the sunny probes), EEVEE's normal/facing bias 31 %,
    # with the visibility test 13 % (the shadow-side probe itself differs from the point by that)
    assert plain > 2.0
    assert eevee < 0.2 * plain
    assert vis < 0.2 and vis < eevee


def test_lookup_is_exact_at_grid_points_and_trilinear_in_free_space():
    m = [MeshInput("b", *box((-0.6, -0.6, -0.6), (0.6, 0.6, 0.6)), albedo=0.7)]
    s = volume.VolumeSettings(bounds=(-2, -2, -2, 2, 2, 2), resolution=(5, 5, 5), samples=256, bounces=1,
                              surface_samples=16)
    job = volume.VolumeBake(m, s)
    res = volume.jobs.run(job)
    vol = volume_ops.Volume.from_result(res, scene=job.scene)
    assert not res["valid"][2, 2, 2] and res["valid"].sum() == 124  # the centre is 0.6 deep (> 0.45)
    rad = vol.relight(lighting(5))
    pts = res["positions"].reshape(-1, 3)
    smp = volume_ops.sample(vol, rad, pts)
    assert np.array_equal(smp.coefficients, rad.reshape(-1, 9, 3))  # invalid centre included (its dilated value)
    assert np.array_equal(smp.valid, res["valid"].reshape(-1)) and smp.inside.all()
    # away from the box all 8 corners are valid and visible: plain trilinear
    q = np.array([[-1.5, 1.2, 1.7]])
    g = q[0] + 2
    c0 = np.floor(g).astype(int)
    f = g - c0
    expect = sum(np.prod(np.where(o, f, 1 - f)) * rad[tuple(c0 + o)] for o in volume_ops.CORNERS)
    assert np.allclose(volume_ops.sample(vol, rad, q).coefficients[0], expect, atol=1e-5)
    # next to the invalid centre its weight is damped: the valid corners carry the lookup
    near = volume_ops.sample(vol, rad, np.array([[0.2, 0.8, 0.7]]))  # outside the box, in a cell of the centre
    centre = int(np.ravel_multi_index((2, 2, 2), (5, 5, 5)))
    assert near.weights[0][list(near.corners[0]).index(centre)] < 1e-3


def test_gradients_and_first_order_extrapolation():
    rng = np.random.default_rng(0)
    G = (4, 3, 5)
    h = np.array([0.5, 1.0, 0.25])
    a = rng.normal(size=(3, 9, 3))
    pts = np.stack(np.meshgrid(*[np.arange(n) * hh for n, hh in zip(G, h)], indexing="ij"), -1)
    field = np.einsum("ijkx,xac->ijkac", pts, a) + 1.0
    grad = volume_ops.gradients(field, h)
    assert grad.shape == G + (3, 9, 3)
    assert np.allclose(grad, np.broadcast_to(a, G + a.shape), atol=1e-4)  # exact for a linear field, borders too
    valid = np.ones(G, bool)
    valid[2, 1, 2] = False
    field2 = field.copy()
    field2[2, 1, 2] = 99.0  # an invalid (dilated) probe is skipped by its neighbours
    g2 = volume_ops.gradients(field2, h, valid)
    assert np.allclose(g2[1, 1, 2, 0], a[0], atol=1e-4)  # one-sided, away from the invalid probe
    assert np.allclose(g2[2, 1, 2, 0], a[0], atol=1e-4)  # the invalid probe's own: central, both valid
    # the last probe's only neighbour is the invalid one: it is used (its dilated value)
    assert np.allclose(g2[3, 1, 2, 0], (field[3, 1, 2] - 99.0) / h[0], atol=1e-3)
    ex = volume_ops.extrapolate(field[1, 1, 1], grad[1, 1, 1], [0.1, -0.2, 0.05])
    assert np.allclose(ex, field[1, 1, 1] + np.einsum("x,xac->ac", [0.1, -0.2, 0.05], a), atol=1e-5)
    # a lookup's weights carry any per-probe field: the gradient at a point between probes
    vol = volume_ops.Volume({"bounds": [0, 0, 0, *((np.array(G) - 1) * h)], "resolution": list(G), "order": 3,
                             "order_in": 3}, np.zeros(G + (9, 9, 3), np.float32), np.ones(G), np.ones(G, bool),
                            np.zeros(G + (3,)))
    smp = volume_ops.sample(vol, field, np.array([[0.6, 1.3, 0.4]]))
    assert np.allclose(smp.apply(grad)[0], a, atol=1e-4)
    assert np.allclose(smp.coefficients[0], np.einsum("x,xac->ac", [0.6, 1.3, 0.4], a) + 1.0, atol=1e-4)


def test_gradient_extrapolation_beats_the_nearest_probe_near_a_wall():
    """Annen et al.'s use: radiance SH at a point between probes from the nearest probe plus its
    gradient is closer to a probe baked at that point than the nearest probe alone."""
    albedo = (0.8, 0.8, 0.8)
    s = volume.VolumeSettings(bounds=(0.3, -0.5, -0.5, 1.5, 0.5, 0.5), resolution=(4, 2, 2), samples=2048,
                              bounces=1, surface_samples=32)
    res = volume.bake(wall_scene(albedo), s)
    L = lighting(5)
    rad = volume_ops.relight(res["matrix"], L)
    grad = volume_ops.gradients(rad, np.array([0.4, 1.0, 1.0]), res["valid"])
    x = np.array([0.45, -0.5, -0.5])  # 0.15 from the probe at x = 0.3
    truth = volume_ops.relight(volume.bake(wall_scene(albedo), volume.VolumeSettings(
        **{**vars(s), "bounds": (0.45, -0.5, -0.5, 0.5, -0.45, -0.45), "resolution": (2, 2, 2)}))["matrix"][0, 0, 0], L)
    near = rad[0, 0, 0]
    ext = volume_ops.extrapolate(near, grad[0, 0, 0], x - res["positions"][0, 0, 0])
    e_near, e_ext = np.linalg.norm(near - truth), np.linalg.norm(ext - truth)
    assert e_ext < 0.6 * e_near, (e_near, e_ext)


# ------------------------------------------------------------------------------ relight, PCA, files
def test_relight_pca_and_files(tmp_path):
    m = [MeshInput("b", *box((-0.4, -0.4, 0), (0.4, 0.4, 0.8)), albedo=(0.8, 0.5, 0.3)),
         MeshInput("g", *rect((-3, -3, 0), (6, 0, 0), (0, 6, 0), 6, 6), albedo=0.6)]
    s = volume.VolumeSettings(bounds=(-1.5, -1.5, 0.1, 1.5, 1.5, 1.5), resolution=(4, 4, 3), samples=256,
                              bounces=1, surface_samples=32)
    job = volume.VolumeBake(m, s)
    res = volume.jobs.run(job)
    M = res["matrix"]
    L = lighting(5)
    R = volume_ops.relight(M, L)
    assert np.allclose(R, np.einsum("...abc,bc->...ac", M, L), rtol=1e-4, atol=1e-5)
    assert np.allclose(volume_ops.relight(M, L[:16]), np.einsum("...abc,bc->...ac", M[..., :16, :], L[:16]),
                       rtol=1e-4, atol=1e-5)  # a lower-order lighting: the missing coefficients are zero
    errs = []
    for k in (1, 4, 16, 48):
        pca = volume_ops.compress(M, k)
        Mh = pca.reconstruct()
        rel = np.linalg.norm(Mh - M) / np.linalg.norm(M)
        assert abs(rel - pca.rel_error) < 1e-4
        assert np.allclose(pca.relight(L), volume_ops.relight(Mh, L), rtol=1e-3, atol=1e-4)
        errs.append(pca.rel_error)
    assert errs == sorted(errs, reverse=True) and errs[-1] < 1e-5  # 48 probes: the full rank
    # files: full and PCA round trips
    vol = volume_ops.Volume.from_result(res, scene=job.scene)
    vol.save(tmp_path / "v.npz")
    back = volume_ops.Volume.load(tmp_path / "v.npz")
    assert np.array_equal(back.matrix, M) and np.array_equal(back.valid, res["valid"])
    assert back.metadata["order_in"] == 5 and back.scene is not None
    meta = vol.save(tmp_path / "p.npz", pca_components=4)
    pb = volume_ops.Volume.load(tmp_path / "p.npz")
    assert pb.matrix is None and pb.pca.components == 4 and meta["pca"]["rel_error"] == pytest.approx(errs[1])
    assert np.allclose(pb.relight(L), volume_ops.compress(M, 4).relight(L), atol=1e-5)
    with pytest.raises(ValueError, match="not an npz file; expected a probe volume"):
        (tmp_path / "x.npz").write_bytes(b"junk")
        volume_ops.Volume.load(tmp_path / "x.npz")


# ------------------------------------------------------------------------------ bad input
@pytest.mark.parametrize("kw, msg", [
    ({"bounds": (0, 0, 0, 1, 0, 1)}, "empty along y"),
    ({"bounds": (0, 0, 2, 1, 1, 1)}, "inverted along z"),
    ({"bounds": (0, 0, 0, 1, 1)}, "six numbers"),
    ({"bounds": (0, 0, 0, 1, 1, float("nan"))}, "finite"),
    ({"resolution": (1, 4, 4)}, "at least 2 probes"),
    ({"resolution": (4, 4, 1000)}, "absurd"),
    ({"resolution": (100, 100, 100)}, "exceeds the limit"),
    ({"resolution": (4, 4.5, 4)}, "integer"),
    ({"order": 9}, "out of range"),
    ({"samples": 0}, "at least 1"),
    ({"validity_threshold": 1.5}, "validity_threshold"),
    ({"dilation_radius": 0}, "dilation_radius"),
    ({"ray_set": "random"}, "unknown ray_set"),
])
def test_bad_settings(kw, msg):
    with pytest.raises(ValueError, match=msg):
        volume.VolumeSettings(**kw).validate()


def test_cancel_keeps_nothing():
    job = volume.VolumeBake(wall_scene(), volume.VolumeSettings(bounds=(0.5, -1, -1, 1.5, 1, 1),
                                                                resolution=(4, 4, 4), samples=64, chunk_rays=256))
    for i, p in enumerate(job.steps()):
        if p.stage == "probe":
            job.cancel()
    assert job.result is None and job.cancelled
    with pytest.raises(volume.jobs.Cancelled):
        volume.jobs.run(job)


def test_no_meshes_is_an_error():
    with pytest.raises(ValueError, match="no meshes"):
        volume.VolumeBake([], volume.VolumeSettings())


def test_product_contract():
    mod = products.get("volume_sh")
    assert mod is volume and mod.DOMAIN == "grid"
    s = volume.VolumeSettings()
    for f in volume.FIELDS:
        assert getattr(s, f.name) == f.default, f.name
    arrays = {"matrix": np.zeros((2, 2, 2, 9, 25, 3), np.float32)}
    assert volume.to_object_space(arrays, np.diag([1.0, -1, 1]))["matrix"] is arrays["matrix"]  # world frame


# ------------------------------------------------------------------------------ command line
@pytest.fixture(scope="module")
def scene_files(tmp_path_factory):
    import trimesh

    d = tmp_path_factory.mktemp("vol")
    trimesh.Trimesh(*rect((-3, -3, 0), (6, 0, 0), (0, 6, 0), 6, 6), process=False).export(d / "ground.obj")
    trimesh.Trimesh(*box((-0.5, -0.5, 0), (0.5, 0.5, 1.0)), process=False).export(d / "cube.obj")
    return d


def run_cli(*args):
    return cli.main([str(a) for a in args])


@pytest.mark.parametrize("spelling", ["split", "equals"])
def test_cli_volume_and_probe(scene_files, tmp_path, capsys, spelling):
    out = tmp_path / "v.npz"
    bounds = "-3,-3,0,3,3,2.5"
    args = ["--bounds", bounds] if spelling == "split" else [f"--bounds={bounds}"]
    rc = run_cli("volume", scene_files / "ground.obj", scene_files / "cube.obj", *args, "--resolution", "4,4,3",
                 "--order", 3, "--samples", 256, "--bounces", 1, "--albedo", "0.8,0.7,0.6", "--seed", 2, "--out", out)
    assert rc == 0, capsys.readouterr().err
    summary = json.loads(capsys.readouterr().out)
    assert summary["probes"] == 48
    vol = volume_ops.Volume.load(out)
    assert vol.metadata["bounds"] == [-3, -3, 0, 3, 3, 2.5] and vol.metadata["seed"] == 2
    assert vol.matrix.shape == (4, 4, 3, 9, 25, 3)
    env = data_path("probes/grace.hdr")
    L = cli._project(str(env), 5, "equirect")
    rad = vol.relight(L)
    grid_pt = vol.grid.points()[1, 2, 0]  # (-1, 1, 0): a grid point, exact
    js = tmp_path / "p.json"
    at = [f"{grid_pt[0]:g},{grid_pt[1]:g},{grid_pt[2]:g}", "-2.5,-0.5,1.1", "0,0,0.5"]
    at_args = sum((["--at", a] if spelling == "split" else [f"--at={a}"] for a in at), [])
    assert run_cli("probe", out, "--env", env, *at_args, "--json", js) == 0
    doc = json.loads(js.read_text())
    assert list(doc) == ["probes"] and len(doc["probes"]) == 3
    for entry, a in zip(doc["probes"], at):
        assert list(entry) == ["at", "coefficients", "valid"]
        assert entry["at"] == [float(x) for x in a.split(",")]
        assert np.array(entry["coefficients"]).shape == (9, 3) and isinstance(entry["valid"], bool)
    assert np.allclose(doc["probes"][0]["coefficients"], rad[1, 2, 0], rtol=1e-6, atol=1e-7)
    # between probes: the weighted interpolation of its cell (free space here, plain trilinear)
    smp = volume_ops.sample(vol, rad, np.array([[-2.5, -0.5, 1.1]]))
    assert np.allclose(doc["probes"][1]["coefficients"], smp.coefficients[0], rtol=1e-5)
    assert doc["probes"][0]["valid"] and doc["probes"][1]["valid"]
    # (0, 0, 0.5) is inside the cube: its nearest probe (0 ± 1 spacing…) — at (1, 1, 0)/(2, 2, 1)?
    nearest = tuple(np.clip(np.rint(vol.grid.to_grid([[0, 0, 0.5]])[0]), 0, None).astype(int))
    assert doc["probes"][2]["valid"] == bool(vol.valid[nearest])


def test_cli_probe_reports_points_inside_geometry(scene_files, tmp_path, capsys):
    out = tmp_path / "v.npz"
    # a 3×3×3 grid over the cube: the centre probe (0, 0, 0.5) is 0.5 deep, more than 0.45 × 1
    assert run_cli("volume", scene_files / "cube.obj", "--bounds", "-1,-1,-0.5,1,1,1.5", "--resolution", "3,3,3",
                   "--order", 2, "--samples", 128, "--bounces", 1, "--out", out) == 0
    assert run_cli("probe", out, "--env", data_path("probes/grace.hdr"), "--at", "0,0,0.5", "--at", "-1,-1,-0.5",
                   "--json", tmp_path / "p.json") == 0
    doc = json.loads((tmp_path / "p.json").read_text())
    assert [p["valid"] for p in doc["probes"]] == [False, True]
    assert np.abs(doc["probes"][0]["coefficients"]).max() > 0  # the dilated value, not black
    capsys.readouterr()


@pytest.mark.parametrize("args, msg", [
    (["--bounds", "-3,-3,0,3,3", "--resolution", "4,4,4"], "takes 6"),
    (["--bounds", "3,-3,0,-3,3,2.5", "--resolution", "4,4,4"], "inverted along x"),
    (["--bounds", "-3,-3,0,3,3,0", "--resolution", "4,4,4"], "empty along z"),
    (["--bounds", "-3,-3,0,3,3,2", "--resolution", "1,4,4"], "at least 2"),
    (["--bounds", "-3,-3,0,3,3,2", "--resolution", "1000,1000,1000"], "absurd"),
    (["--bounds", "-3,-3,0,3,3,2", "--resolution", "4,x,4"], "integers"),
])
def test_cli_bad_input_exits_2_with_the_reason(scene_files, tmp_path, capsys, args, msg):
    with pytest.raises(SystemExit) as ex:  # argparse's own errors exit(2) too
        rc = run_cli("volume", scene_files / "cube.obj", *args, "--out", tmp_path / "v.npz")
        raise SystemExit(rc)
    assert ex.value.code == 2
    assert msg in capsys.readouterr().err


def test_cli_needs_a_mesh(capsys):
    with pytest.raises(SystemExit) as ex:
        run_cli("volume", "--bounds", "-3,-3,0,3,3,2", "--resolution", "2,2,2", "--out", "x.npz")
    assert ex.value.code == 2 and "MESH" in capsys.readouterr().err


def test_negative_values_are_joined_to_their_options():
    j = cli._join_negative_values
    assert j(["volume", "a.obj", "--bounds", "-3,-3,0,3,3,2.5"]) == ["volume", "a.obj", "--bounds=-3,-3,0,3,3,2.5"]
    assert j(["probe", "v.npz", "--at", "-.5,1,2", "--at", "1,2,3"]) == ["probe", "v.npz", "--at=-.5,1,2", "--at", "1,2,3"]
    assert j(["--bounds", "--out"]) == ["--bounds", "--out"]  # a real option stays an option
    assert j(["relight", "t.npz", "--rotate-z", "-1e3"]) == ["relight", "t.npz", "--rotate-z=-1e3"]
    assert j(["volume", "a.obj", "--resolution", "-3,3,3"]) == ["volume", "a.obj", "--resolution=-3,3,3"]
    assert j(["bake", "a.obj", "-o", "-3"]) == ["bake", "a.obj", "-o", "-3"]  # short options: argparse's rule


def test_cli_subprocess_round_trip(scene_files, tmp_path):
    import subprocess
    import sys

    out, js = tmp_path / "v.npz", tmp_path / "p.json"
    r = subprocess.run([sys.executable, "-m", "core.cli", "volume", str(scene_files / "ground.obj"), "--bounds",
                        "-2,-2,0.2,2,2,1.2", "--resolution", "2,2,2", "--order", "2", "--samples", "64", "--bounces",
                        "0", "--out", str(out)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "Mrays/s" in r.stderr and "baked 8 probes" in r.stderr
    r = subprocess.run([sys.executable, "-m", "core.cli", "probe", str(out), "--env",
                        str(data_path("probes/grace.hdr")), "--at", "-2,-2,0.2", "--json", str(js)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert len(json.loads(js.read_text())["probes"][0]["coefficients"]) == 4
    bad = subprocess.run([sys.executable, "-m", "core.cli", "volume", str(scene_files / "ground.obj"), "--bounds",
                          "2,2,2,-2,-2,-2", "--resolution", "2,2,2", "--out", str(out)], capture_output=True, text=True,
                         timeout=120)
    assert bad.returncode == 2 and "prt: error: bounds are inverted along x" in bad.stderr
