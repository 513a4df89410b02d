"""Texel-space bakes (core/texel.py, core/texel_exr.py, core/texel_cli.py); the UV rasteriser
under them is tested in tests/core/test_uv_raster.py.

References are independent of the code under test: the per-vertex transfer bake of a dense copy
of the same surface (and of the high-poly itself) for the texel values, brute-force nearest
neighbours for the margins of a bake, Blender's Normal Map node formula for the tangent-space
axes.
"""
import json
import os

import numpy as np
import pytest

from core import cli, envmap, imageio, jobs, ldprt, raytrace, relight, texel, texel_exr, transfer, uv_raster
from core.log import Log
from core.scene import MeshInput
from tests.core import meshes
from tests.core.test_uv_raster import texel_centres
from tests.testdata import probe

# ---------------------------------------------------------------- helpers
QUAD_V = np.array([[-1.0, -1.0, 0.0], [1.0, -1.0, 0.0], [1.0, 1.0, 0.0], [-1.0, 1.0, 0.0]])
QUAD_F = np.array([[0, 1, 2], [0, 2, 3]])
QUAD_UV = (QUAD_V[:, :2] + 1.0) / 2.0  # per vertex: u = (x+1)/2, v = (y+1)/2


def light():
    return envmap.project(imageio.read_image(probe("grace")), 3)


def box(center, size):
    import trimesh

    m = trimesh.creation.box(extents=(size, size, size))
    m.apply_translation(center)
    return np.asarray(m.vertices), np.asarray(m.faces)


def rms(a, b, scale):
    return float(np.sqrt(np.mean((a - b) ** 2)) / scale)


# ---------------------------------------------------------------- texel bakes
@pytest.mark.parametrize("mode,bounces", [("shadowed", 0), ("interreflected", 1)])
def test_texel_bake_of_a_plane_under_a_box_equals_the_dense_vertex_bake(mode, bounces):
    """A 4-vertex plane baked at 32×32 texels against the per-vertex bake of a 65×65-vertex
    copy whose vertices sit on the texel centres (per texel vs interpolated per vertex, the
    interpolation landing on vertices). The only difference is Monte-Carlo noise (other
    twists, other rays): its size is measured as the difference of two vertex bakes with
    different seeds. Measured: texel−vertex RMS 0.83 % (shadowed) / 0.68 % (1 bounce) of the
    mean relit radiance, seed−seed 0.82 % / 0.67 %, mean bias < 0.02 %."""
    R, S = 32, 256
    bv, bf = box((0.1, 0.0, 0.5), 0.6)
    s = transfer.BakeSettings(order=3, samples=S, mode=mode, bounces=bounces)
    plane = MeshInput("plane", QUAD_V, QUAD_F, albedo=0.8)
    blocker = MeshInput("box", bv, bf, albedo=0.7, role="reflector")
    res = texel.bake([plane, blocker], [texel.TexelTarget(plane, QUAD_UV)], s,
                     texel.TexelSettings(resolution=R, margin=0))
    T = res.arrays["plane"]["transfer"]
    assert T.shape == (R, R, 9, 3) and T.dtype == np.float32
    assert np.all(res.arrays["plane"]["coverage"] == uv_raster.INSIDE)
    gv, gf = meshes.grid(2 * R, size=2.0)
    refs = []
    for seed in (0, 1):
        r2 = transfer.bake([MeshInput("dense", gv, gf, albedo=0.8), blocker],
                           transfer.BakeSettings(order=3, samples=S, mode=mode, bounces=bounces, seed=seed))
        refs.append(r2.transfers["dense"])
    # interpolate the dense vertex transfer at the texel centres (barycentric, via a ray)
    uvc = texel_centres(R, R)
    xy = uvc * 2.0 - 1.0
    eng = raytrace.RayEngine(gv, gf)
    hits = eng.intersect(np.c_[xy, np.ones(len(xy))], np.tile([0.0, 0.0, -1.0], (len(xy), 1)))
    bary = np.stack([1 - hits.u - hits.v, hits.u, hits.v], axis=1).astype(np.float64)
    L = light()
    rt = relight.exit_radiance(T.reshape(-1, 9, 3), L)
    rv = [np.einsum("nk,nkc->nc", bary, relight.exit_radiance(r, L)[gf[hits.prim]]) for r in refs]
    mean = float(rv[0].mean())
    noise = rms(rv[1], rv[0], mean)
    err = rms(rt, rv[0], mean)
    bias = float((rt - rv[0]).mean()) / mean
    print(f"\n{mode}: texel-vertex RMS {100 * err:.2f} %, vertex seed-seed RMS {100 * noise:.2f} %, "
          f"bias {100 * bias:+.3f} % of the mean relit radiance")
    assert 0.002 < noise < 0.02  # the box's shadow is there and noisy at 256 rays
    assert err < 1.3 * noise
    assert abs(bias) < 0.002
    # the box's shadow is in the image: the darkest texel is well below the brightest
    lum = rt.mean(axis=1)
    assert lum.min() < 0.6 * lum.max()


def displaced(n=64):
    def h(x, y):
        return 0.25 * np.exp(-((x - 0.3) ** 2 + (y + 0.2) ** 2) / 0.06) \
            - 0.15 * np.exp(-((x + 0.4) ** 2 + (y - 0.35) ** 2) / 0.04)

    hv, hf = meshes.grid(n, size=2.0)
    hv[:, 2] = h(hv[:, 0], hv[:, 1])
    return hv, hf, h


def test_high_to_low_reproduces_the_high_polys_relit_appearance():
    """A sculpted (displaced, 64×64-quad) plane baked onto a flat 2-triangle plane at 32×32:
    the texel images relit with the Grace probe match the high-poly's own per-vertex bake relit
    and interpolated at the points the cage rays hit. Tolerance (documented in docs/uv_raster.md):
    RMS < 1 % and max < 3 % of the mean relit radiance, within 2× the vertex bake's seed-to-seed
    noise; measured 0.14 % (noise 0.12 %), max 1.1 %. The LDPRT map (1 lobe, decoded from the
    tangent-space axis as Blender's Normal Map node would) is within 1 % (measured 0.37 %);
    a flat plane baked without the detail is 7.9 % off, so the detail is what matches."""
    R = 32
    hv, hf, h = displaced()
    high = MeshInput("high", hv, hf, albedo=0.8)
    low = MeshInput("low", QUAD_V, QUAD_F, albedo=0.8)
    s = transfer.BakeSettings(order=3, samples=256)
    res = texel.bake([high], [texel.TexelTarget(low, QUAD_UV, high=("high",), cage=0.4)], s,
                     texel.TexelSettings(resolution=R, margin=0, ldprt=1))
    a = res.arrays["low"]
    meta = res.metadata["targets"]["low"]
    assert meta["high_misses"] == 0 and meta["texels_sampled"] == R * R
    refs = [transfer.bake([high], transfer.BakeSettings(order=3, samples=256, seed=sd)).transfers["high"]
            for sd in (0, 1)]
    xy = texel_centres(R, R) * 2.0 - 1.0
    eng = raytrace.RayEngine(hv, hf)
    hits = eng.intersect(np.c_[xy, np.full(len(xy), 2.0)], np.tile([0.0, 0.0, -1.0], (len(xy), 1)))
    bary = np.stack([1 - hits.u - hits.v, hits.u, hits.v], axis=1).astype(np.float64)
    L = light()
    ref = [np.einsum("nk,nkc->nc", bary, relight.exit_radiance(r, L)[hf[hits.prim]]) for r in refs]
    rt = relight.exit_radiance(a["transfer"].reshape(-1, 9, 3), L)
    mean = float(ref[0].mean())
    err, noise = rms(rt, ref[0], mean), rms(ref[1], ref[0], mean)
    print(f"\nhigh->low: RMS {100 * err:.2f} % (vertex seed noise {100 * noise:.2f} %), "
          f"max {100 * np.abs(rt - ref[0]).max() / mean:.2f} %")
    assert err < 0.01 and err < 2.0 * noise + 1e-4
    assert np.abs(rt - ref[0]).max() / mean < 0.03
    # LDPRT: world axes decoded from the tangent-space map with the low-poly's frame (flat
    # plane, UV along x/y: T = +x, B = +y, N = +z) as Blender's Normal Map node does
    frames = np.tile(np.eye(3), (R * R, 1, 1))
    axes = uv_raster.decode_tangent_space(a["axes_tangent"].reshape(-1, 1, 3), frames)
    np.testing.assert_allclose(axes, a["axes"].reshape(-1, 1, 3), atol=1e-5)
    rl = ldprt.exit_radiance(axes, a["zh"].reshape(-1, 1, 3, 3), L)
    e_l = rms(rl, ref[0], mean)
    print(f"LDPRT map relit: RMS {100 * e_l:.2f} %")
    assert e_l < 0.01
    # the axis map is a normal map of the sculpt: it tilts down the slopes
    gx = (h(xy[:, 0] + 1e-4, xy[:, 1]) - h(xy[:, 0] - 1e-4, xy[:, 1])) / 2e-4
    gy = (h(xy[:, 0], xy[:, 1] + 1e-4) - h(xy[:, 0], xy[:, 1] - 1e-4)) / 2e-4
    at = a["axes_tangent"].reshape(-1, 3)
    assert np.corrcoef(at[:, 0], -gx)[0, 1] > 0.95 and np.corrcoef(at[:, 1], -gy)[0, 1] > 0.95
    # the flat plane without the detail does not match: the test can tell
    flat = transfer.bake([MeshInput("flat", *meshes.grid(8, size=2.0), albedo=0.8)], s).transfers["flat"]
    assert rms(relight.exit_radiance(flat[:1], L), ref[0], mean) > 0.05


def test_supersampled_unoccluded_texels_are_exact_and_no_vertex_is_traced():
    """An open plane sees the whole sky: the estimator is exact for every sample, so every texel
    (mean of 2×2 samples, conservative edge texels too) is the closed-form cosine transfer
    ρ/π · A_l · Y_l0(n). In a shadowed bake no vertex is traced (the texels are the only rays)."""
    from core import sh, sh_ops

    uv = QUAD_UV * 0.7 + 0.14  # chart edges at 2.8 and 16.8 texels: edge texels with no sample inside
    plane = MeshInput("plane", QUAD_V, QUAD_F, albedo=[0.8, 0.6, 0.4])
    job = texel.TexelBake([plane], [texel.TexelTarget(plane, uv)], transfer.BakeSettings(order=3, samples=64),
                          texel.TexelSettings(resolution=20, supersample=2, margin=0))
    res = jobs.run(job)
    n_vert = job.inner.extra_rows[job.keys["plane"]].start
    assert n_vert == 4 and not job.inner.points.normals[:n_vert].any()
    assert res.metadata["targets"]["plane"]["samples"] > 4 * (res.arrays["plane"]["coverage"] == 1).sum() - 1
    exact = np.zeros(9)
    for l in range(3):
        exact[sh.index(l, 0)] = sh_ops.cosine_lobe_a(l) / np.pi * np.sqrt((2 * l + 1) / (4 * np.pi))
    expect = exact[:, None] * np.array([0.8, 0.6, 0.4])[None, :]
    cov = res.arrays["plane"]["coverage"]
    assert (cov == uv_raster.CONSERVATIVE).sum() > 0
    T = res.arrays["plane"]["transfer"][cov != uv_raster.EMPTY]
    np.testing.assert_allclose(T, np.broadcast_to(expect, T.shape), atol=2e-6)


def test_margin_texels_of_a_bake_equal_their_nearest_sampled_texel():
    R, m = 24, 3
    uv = QUAD_UV * 0.5 + 0.2  # the quad's UV island covers [0.2, 0.7]²
    plane = MeshInput("plane", QUAD_V, QUAD_F, albedo=0.8)
    bv, bf = box((0.3, 0.0, 0.5), 0.6)
    res = texel.bake([plane, MeshInput("box", bv, bf, role="reflector")], [texel.TexelTarget(plane, uv)],
                     transfer.BakeSettings(order=2, samples=32), texel.TexelSettings(resolution=R, margin=m))
    a = res.arrays["plane"]
    cov = a["coverage"]
    sampled = (cov == uv_raster.INSIDE) | (cov == uv_raster.CONSERVATIVE)
    assert (cov == uv_raster.MARGIN).sum() > 0
    T = a["transfer"]
    yy, xx = np.mgrid[0:R, 0:R]
    sy, sx = yy[sampled], xx[sampled]
    for y, x in zip(*np.nonzero(cov == uv_raster.MARGIN)):
        d2 = (sy - y) ** 2 + (sx - x) ** 2
        assert d2.min() <= m * m
        near = d2 == d2.min()
        assert any(np.array_equal(T[y, x], T[a_, b_]) for a_, b_ in zip(sy[near], sx[near]))
    far = (cov == uv_raster.EMPTY)
    assert not T[far].any()
    # no sampled texel changed: a bake without margins has the same sampled texels
    res0 = texel.bake([plane, MeshInput("box", bv, bf, role="reflector")], [texel.TexelTarget(plane, uv)],
                      transfer.BakeSettings(order=2, samples=32), texel.TexelSettings(resolution=R, margin=0))
    np.testing.assert_array_equal(res0.arrays["plane"]["transfer"][sampled], T[sampled])


def test_object_space_arrays_relight_like_the_world_ones():
    from core import frames, sh_rotate

    R = 8
    hv, hf, _ = displaced(16)
    res = texel.bake([MeshInput("high", hv, hf)],
                     [texel.TexelTarget(MeshInput("low", QUAD_V, QUAD_F), QUAD_UV, high=("high",), cage=0.4)],
                     transfer.BakeSettings(order=3, samples=32), texel.TexelSettings(resolution=R, margin=0, ldprt=1))
    a = res.arrays["low"]
    Rw = frames.world_rotation(np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]]) @
                               np.array([[1.0, 0.0, 0.0], [0.0, 0.6, -0.8], [0.0, 0.8, 0.6]]))
    o = texel.to_object_space(a, Rw)
    L = light()
    Lo = sh_rotate.rotate(L, Rw.T)  # the world light in the object's frame
    np.testing.assert_allclose(relight.exit_radiance(o["transfer"].reshape(-1, 9, 3), Lo),
                               relight.exit_radiance(a["transfer"].reshape(-1, 9, 3), L), rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(o["axes"], a["axes"] @ Rw, atol=1e-6)
    np.testing.assert_array_equal(o["axes_tangent"], a["axes_tangent"])


# ---------------------------------------------------------------- images
@pytest.mark.parametrize("packing", ["rgb", "rgba"])
def test_exr_images_and_sidecar_round_trip(tmp_path, packing):
    R = 8
    hv, hf, _ = displaced(16)
    res = texel.bake([MeshInput("high", hv, hf)],
                     [texel.TexelTarget(MeshInput("low/1", QUAD_V, QUAD_F), QUAD_UV, high=("high",), cage=0.4)],
                     transfer.BakeSettings(order=3, samples=16), texel.TexelSettings(resolution=R, margin=1, ldprt=2))
    a = res.arrays["low/1"]
    side = texel_exr.write_images(tmp_path, "low/1", a, res.metadata, packing=packing)
    files = sorted(os.listdir(tmp_path))
    assert "low_1.prt.json" in files and not any(".prt-tmp-" in f for f in files)
    expect_t = 9 if packing == "rgb" else 7
    assert side["samplers"] == {"transfer": expect_t, "ldprt": 2 * 4}
    assert len([f for f in files if ".T" in f]) == expect_t
    got, side2 = texel_exr.read_images(tmp_path / "low_1.prt.json")
    assert side2["order"] == 3 and side2["packing"] == packing and side2["resolution"] == [R, R]
    assert side2["convention"] == res.metadata["convention"]
    np.testing.assert_array_equal(got["transfer"], a["transfer"])
    np.testing.assert_array_equal(got["coverage"], a["coverage"])
    np.testing.assert_array_equal(got["zh"], a["zh"])
    np.testing.assert_array_equal(got["error"], a["error"])
    np.testing.assert_allclose(got["axes_tangent"], a["axes_tangent"], atol=1e-6)
    # the documented packing: rgb file k = coefficient k; rgba value j = 3k + c at file j // 4
    t = a["transfer"]
    if packing == "rgb":
        chans, _ = imageio.read_exr_channels(tmp_path / "low_1.T04.exr")
        np.testing.assert_array_equal(chans["G"], t[:, :, 4, 1])
    else:
        chans, _ = imageio.read_exr_channels(tmp_path / "low_1.TP1.exr")  # j = 4..7
        np.testing.assert_array_equal(chans["R"], t[:, :, 1, 1])  # j = 4: k = 1, c = 1
        np.testing.assert_array_equal(chans["A"], t[:, :, 2, 1])  # j = 7: k = 2, c = 1
        last, _ = imageio.read_exr_channels(tmp_path / "low_1.TP6.exr")  # j = 24..27, 27 padding
        np.testing.assert_array_equal(last["A"], 0.0)
    chans, header = imageio.read_exr_channels(tmp_path / "low_1.axis0.exr")
    assert set(chans) == {"R", "G", "B"} and header["prt_sidecar"] == "low_1.prt.json"
    # the normal map is 0.5 x + 0.5
    np.testing.assert_allclose(chans["B"], 0.5 * a["axes_tangent"][:, :, 0, 2] + 0.5, atol=1e-6)


def test_sampler_budget_of_the_order_3_preview():
    """EEVEE material shaders get at least 16 − 6 = 10 samplers in the deferred pipeline
    (GL minimum 16; eevee_defines.hh reserves slots 2..7), 8 in forward: docs/uv_raster.md."""
    assert texel_exr.sampler_count(3, "rgb")["transfer"] == 9 <= 10
    assert texel_exr.sampler_count(3, "rgba")["transfer"] == 7 <= 8
    assert texel_exr.sampler_count(3, "rgb", lobes=1)["ldprt"] == 4


# ---------------------------------------------------------------- bad input
def plane_scene():
    p = MeshInput("plane", QUAD_V, QUAD_F)
    return p, [p]


def test_bad_input_is_refused_with_the_reason():
    p, scene = plane_scene()
    s = transfer.BakeSettings(order=2, samples=8)
    with pytest.raises(ValueError, match="has no UV map"):
        texel.TexelBake(scene, [texel.TexelTarget(p, None)], s)
    with pytest.raises(ValueError, match="per face corner"):
        texel.TexelBake(scene, [texel.TexelTarget(p, np.zeros((3, 2)))], s)
    for bad in (0, -4, uv_raster.MAX_RESOLUTION + 1, 100000):
        with pytest.raises(ValueError, match="resolution"):
            texel.TexelBake(scene, [texel.TexelTarget(p, QUAD_UV)], s, texel.TexelSettings(resolution=bad))
    with pytest.raises(ValueError, match="sample positions"):
        texel.TexelSettings(resolution=8192, supersample=2).validate()
    with pytest.raises(ValueError, match="covers no texel"):
        texel.TexelBake(scene, [texel.TexelTarget(p, np.zeros((4, 2)))], s, texel.TexelSettings(resolution=8))
    # overlapping UVs: both triangles on the same UV triangle
    stacked = np.array([[[0, 0], [1, 0], [1, 1]], [[0, 0], [1, 0], [1, 1]]], float)
    with pytest.raises(ValueError, match=r"overlapping UVs: \d+ texels"):
        texel.TexelBake(scene, [texel.TexelTarget(p, stacked)], s, texel.TexelSettings(resolution=8))
    log = Log()
    job = texel.TexelBake(scene, [texel.TexelTarget(p, stacked)], s, texel.TexelSettings(resolution=8, overlap="first"),
                          log)
    assert any("overlapping UVs" in w for w in log.warnings())
    assert np.all(job.prepared[0].raster.face == 0)
    # high -> low
    low = MeshInput("low", QUAD_V, QUAD_F)
    hv, hf, _ = displaced(8)
    high = MeshInput("high", hv, hf)
    with pytest.raises(ValueError, match="not in the scene"):
        texel.TexelBake([high], [texel.TexelTarget(low, QUAD_UV, high=("sculpt",), cage=0.1)], s)
    for cage in (0.0, -0.1, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="cage distance must be"):
            texel.TexelBake([high], [texel.TexelTarget(low, QUAD_UV, high=("high",), cage=cage)], s)
    with pytest.raises(ValueError, match="needs a cage distance"):
        texel.TexelBake([high], [texel.TexelTarget(low, QUAD_UV, high=("high",))], s)
    with pytest.raises(ValueError, match="must not be part of the scene"):
        texel.TexelBake([high, low], [texel.TexelTarget(low, QUAD_UV, high=("high",), cage=0.1)], s)
    with pytest.raises(ValueError, match="increase the cage"):
        far = MeshInput("far", hv + [0, 0, 5.0], hf)
        texel.TexelBake([far], [texel.TexelTarget(low, QUAD_UV, high=("far",), cage=0.1)], s,
                        texel.TexelSettings(resolution=8))
    with pytest.raises(ValueError, match="order >= 2"):
        texel.TexelBake(scene, [texel.TexelTarget(p, QUAD_UV)], transfer.BakeSettings(order=1, samples=8),
                        texel.TexelSettings(resolution=8, ldprt=1))


def test_a_partial_cage_miss_is_a_warning_and_leaves_texels_empty():
    low = MeshInput("low", QUAD_V * [1.5, 1.5, 1.0], QUAD_F)  # larger than the high-poly
    hv, hf, _ = displaced(8)
    log = Log()
    res = texel.bake([MeshInput("high", hv, hf)], [texel.TexelTarget(low, QUAD_UV, high=("high",), cage=0.5)],
                     transfer.BakeSettings(order=2, samples=8), texel.TexelSettings(resolution=12, margin=0), log=log)
    assert any("found no high-poly surface" in w for w in log.warnings())
    st = res.metadata["targets"]["low"]
    assert 0 < st["high_misses"] < 144
    cov = res.arrays["low"]["coverage"]
    assert (cov == uv_raster.EMPTY).sum() == st["high_misses"]
    assert not res.arrays["low"]["transfer"][cov == uv_raster.EMPTY].any()


def test_cancel_keeps_nothing():
    p, scene = plane_scene()
    job = texel.TexelBake(scene, [texel.TexelTarget(p, QUAD_UV)], transfer.BakeSettings(order=2, samples=64,
                                                                                        chunk_rays=512),
                          texel.TexelSettings(resolution=32))
    steps = job.steps()
    next(steps)
    steps.close()
    assert job.result is None
    with pytest.raises(jobs.Cancelled):
        job2 = texel.TexelBake(scene, [texel.TexelTarget(p, QUAD_UV)], transfer.BakeSettings(order=2, samples=8),
                               texel.TexelSettings(resolution=8))
        job2.cancel()
        jobs.run(job2)


# ---------------------------------------------------------------- command line
def write_obj(path, v, f, uv=None):
    with open(path, "w") as fh:
        for p in v:
            fh.write(f"v {p[0]:.9g} {p[1]:.9g} {p[2]:.9g}\n")
        if uv is not None:  # per corner: one vt per face corner (a seam everywhere)
            for t in uv.reshape(-1, 2):
                fh.write(f"vt {t[0]:.9g} {t[1]:.9g}\n")
            for i, tri in enumerate(f):
                fh.write("f " + " ".join(f"{a + 1}/{3 * i + k + 1}" for k, a in enumerate(tri)) + "\n")
        else:
            for tri in f:
                fh.write("f " + " ".join(str(a + 1) for a in tri) + "\n")


def test_cli_texel_end_to_end(tmp_path, capsys):
    write_obj(tmp_path / "plane.obj", QUAD_V, QUAD_F, QUAD_UV[QUAD_F])
    bv, bf = box((0.1, 0.0, 0.5), 0.6)
    write_obj(tmp_path / "box.obj", bv, bf)
    out = tmp_path / "out"
    rc = cli.main(["texel", str(tmp_path / "plane.obj"), str(tmp_path / "box.obj"), "--target", "plane",
                   "--resolution", "16", "--margin", "2", "--order", "3", "--samples", "32", "--bounces", "1",
                   "--albedo", "0.8", "--out", str(out)])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert summary["targets"]["plane"]["texels"] == 256
    got, side = texel_exr.read_images(out / "plane.prt.json")
    assert side["metadata"]["source"]["mode"] == "interreflected" and side["frame"] == "world"
    # the same bake through the API gives the same images (deterministic)
    plane = MeshInput("plane", QUAD_V, QUAD_F, albedo=0.8, role="reflector")
    res = texel.bake([plane, MeshInput("box", bv, bf, albedo=0.8, role="reflector")],
                     [texel.TexelTarget(plane, QUAD_UV[QUAD_F])],
                     transfer.BakeSettings(order=3, samples=32, bounces=1, mode="interreflected"),
                     texel.TexelSettings(resolution=16, margin=2))
    np.testing.assert_allclose(got["transfer"], res.arrays["plane"]["transfer"], atol=1e-6)
    # high -> low with LDPRT maps
    hv, hf, _ = displaced(16)
    write_obj(tmp_path / "high.obj", hv, hf)
    rc = cli.main(["texel", str(tmp_path / "plane.obj"), "--high", str(tmp_path / "high.obj"), "--cage", "0.4",
                   "--resolution", "8", "--samples", "16", "--ldprt", "1", "--packing", "rgba", "--out", str(out)])
    assert rc == 0
    got, side = texel_exr.read_images(out / "plane.prt.json")
    assert side["packing"] == "rgba" and side["lobes"] == 1 and got["axes_tangent"].shape == (8, 8, 1, 3)
    assert side["metadata"]["targets"]["plane"]["high"] == ["high"]


def test_cli_texel_bad_input_exits_2(tmp_path, capsys):
    write_obj(tmp_path / "nouv.obj", QUAD_V, QUAD_F)
    write_obj(tmp_path / "plane.obj", QUAD_V, QUAD_F, QUAD_UV[QUAD_F])
    out = str(tmp_path / "o")
    cases = [
        (["texel", str(tmp_path / "nouv.obj"), "--out", out], "no UV map"),
        (["texel", str(tmp_path / "plane.obj"), "--resolution", "0", "--out", out], "resolution"),
        (["texel", str(tmp_path / "plane.obj"), "--resolution", "20000", "--out", out], "resolution"),
        (["texel", str(tmp_path / "plane.obj"), "--high", str(tmp_path / "nouv.obj"), "--out", out], "needs --cage"),
        (["texel", str(tmp_path / "plane.obj"), "--high", str(tmp_path / "missing.obj"), "--cage", "0.1",
          "--out", out], "not found"),
        (["texel", str(tmp_path / "plane.obj"), "--high", str(tmp_path / "nouv.obj"), "--cage", "0", "--out", out],
         "cage"),
        (["texel", str(tmp_path / "plane.obj"), str(tmp_path / "nouv.obj"), "--out", out], "--target"),
    ]
    for argv, msg in cases:
        assert cli.main(argv) == 2, argv
        assert msg in capsys.readouterr().err, argv
