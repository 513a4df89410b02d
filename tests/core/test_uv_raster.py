"""UV rasterisation (core/uv_raster.py): the texels of a UV layout as sample points.

References are independent of the code under test: brute-force point-in-triangle tests for the
rasteriser, brute-force nearest neighbours for the margins, Blender's Normal Map node formula
for the tangent frames. The texel bakes built on it: tests/core/test_texels.py.
"""
import numpy as np
import pytest

from core import uv_raster
from tests.core import meshes
from tests.testdata import data_path


def texel_centres(W, H):
    """(H·W, 2) UV of every texel centre, flat index order (row 0 = top)."""
    rows, cols = np.divmod(np.arange(W * H), W)
    return np.stack([(cols + 0.5) / W, 1.0 - (rows + 0.5) / H], axis=1)


def brute_cover(uv, P):
    """(F, N) bool: point P inside UV triangle f (strictly; random data has no ties)."""
    out = np.zeros((len(uv), len(P)), bool)
    for f, (a, b, c) in enumerate(uv):
        def side(p, q):
            return (q[0] - p[0]) * (P[:, 1] - p[1]) - (q[1] - p[1]) * (P[:, 0] - p[0])
        e = np.stack([side(b, c), side(c, a), side(a, b)], axis=1)
        out[f] = np.all(e > 0, axis=1) | np.all(e < 0, axis=1)
    return out


# ---------------------------------------------------------------- rasteriser
@pytest.mark.parametrize("supersample", [1, 2])
def test_rasteriser_covers_exactly_the_positions_inside_each_triangle(supersample):
    rng = np.random.default_rng(3)
    uv = rng.random((40, 3, 2)) * 1.2 - 0.1  # overlapping, some partly outside the tile, both windings
    W, H, s = 37, 23, supersample
    r = uv_raster.rasterize(uv, W, H, supersample=s, conservative=False)
    # brute force on every sample position
    Ws, Hs = W * s, H * s
    P = texel_centres(Ws, Hs)
    cover = brute_cover(uv, P)  # (F, Ws·Hs), fine grid in its own flat order
    rows, cols = np.divmod(np.arange(Ws * Hs), Ws)
    texel_of = (rows // s) * W + cols // s
    count = cover.sum(axis=0)
    expect_cov = np.zeros(W * H, bool)
    expect_cov[texel_of[count > 0]] = True
    np.testing.assert_array_equal(r.coverage.reshape(-1) == uv_raster.INSIDE, expect_cov)
    assert r.overlap_texels == len(np.unique(texel_of[count > 1])) > 0
    # every sample: its face is the lowest-index triangle containing its position, and its
    # barycentrics reproduce the position
    assert len(r.texel) == int((count > 0).sum())
    pos = np.einsum("nk,nkc->nc", r.bary, uv[r.face])
    assert np.all(r.bary >= -1e-12)
    ti = r.texel
    # recover each sample's fine position from its texel and the barycentric point
    fine_col = np.floor(pos[:, 0] * Ws).astype(int)
    fine_row = np.floor((1.0 - pos[:, 1]) * Hs).astype(int)
    np.testing.assert_allclose(pos, texel_centres(Ws, Hs)[fine_row * Ws + fine_col], atol=1e-9)
    np.testing.assert_array_equal((fine_row // s) * W + fine_col // s, ti)
    first = np.argmax(cover[:, fine_row * Ws + fine_col], axis=0)
    np.testing.assert_array_equal(r.face, first)
    # weights: a texel's samples sum to one
    np.testing.assert_allclose(np.bincount(ti, r.weight, minlength=W * H)[expect_cov], 1.0)


@pytest.mark.parametrize("mirror", [False, True])
def test_shared_edges_and_vertices_on_sample_positions_are_covered_once(mirror):
    """A UV grid whose vertices sit exactly on texel centres and whose diagonals run through
    centres: the tie rule gives every position inside the grid exactly one triangle."""
    W = 16
    n = 7  # 7×7 quads, vertex k at (0.5 + 2k) texels
    t = (0.5 + 2.0 * np.arange(n + 1)) / W
    gu, gv = np.meshgrid(t, t, indexing="ij")
    V = np.stack([gu.ravel(), gv.ravel()], 1)
    i = (np.arange(n)[:, None] * (n + 1) + np.arange(n)[None, :]).ravel()
    F = np.concatenate([np.stack([i, i + n + 1, i + n + 2], 1), np.stack([i, i + n + 2, i + 1], 1)])
    if mirror:
        V = V.copy()
        V[:, 0] = 1.0 - V[:, 0]  # clockwise triangles
    uv = V[F]
    r = uv_raster.rasterize(uv, W, W, conservative=False)
    assert r.overlap_texels == 0
    c = texel_centres(W, W)
    lo, hi = V.min(axis=0), V.max(axis=0)
    strictly_inside = np.all((c > lo + 1e-9) & (c < hi - 1e-9), axis=1)
    cov = r.coverage.reshape(-1) == uv_raster.INSIDE
    assert np.all(cov[strictly_inside])
    assert not np.any(cov[np.any((c < lo - 1e-9) | (c > hi + 1e-9), axis=1)])


def test_a_jittered_mesh_snapped_to_sample_positions_has_no_holes_or_overlaps():
    """Random vertex jitter snapped to texel centres (every vertex on a centre, many edges
    through centres, horizontal and vertical edges along rows and columns): each position
    strictly inside a triangle or on an interior edge or vertex is covered exactly once."""
    W, n, step = 64, 12, 5
    k = np.arange(n + 1) * step + 2
    gx, gy = np.meshgrid(k, k, indexing="ij")
    i = (np.arange(n)[:, None] * (n + 1) + np.arange(n)[None, :]).ravel()
    rng = np.random.default_rng(11)
    P = np.stack([gx.ravel(), gy.ravel()], 1) + rng.integers(-2, 3, size=((n + 1) ** 2, 2))

    def area2(t):
        return (P[t[:, 1], 0] - P[t[:, 0], 0]) * (P[t[:, 2], 1] - P[t[:, 0], 1]) \
            - (P[t[:, 1], 1] - P[t[:, 0], 1]) * (P[t[:, 2], 0] - P[t[:, 0], 0])

    d1 = (np.stack([i, i + n + 1, i + n + 2], 1), np.stack([i, i + n + 2, i + 1], 1))  # one diagonal
    d2 = (np.stack([i, i + n + 1, i + 1], 1), np.stack([i + 1, i + n + 1, i + n + 2], 1))  # the other
    ok1 = (area2(d1[0]) > 0) & (area2(d1[1]) > 0)
    ok2 = (area2(d2[0]) > 0) & (area2(d2[1]) > 0)
    use2 = ok2 & (~ok1 | (rng.random(len(i)) < 0.5))  # both diagonals, never a folded triangle
    F = np.concatenate([np.where(use2[:, None], d2[0], d1[0]), np.where(use2[:, None], d2[1], d1[1])])
    assert np.all(area2(F) > 0)
    uv = (P[F] + 0.5) / W
    r = uv_raster.rasterize(uv, W, W, conservative=False)
    assert r.overlap_texels == 0
    c = texel_centres(W, W)
    strict = brute_cover(uv, c).any(axis=0)
    # inclusive containment count (on an edge counts): >= 2 means an interior edge or vertex
    incl = np.zeros(len(c), int)
    for a, b, d in uv:
        def side(p, q):
            return (q[0] - p[0]) * (c[:, 1] - p[1]) - (q[1] - p[1]) * (c[:, 0] - p[0])
        e = np.stack([side(b, d), side(d, a), side(a, b)], axis=1)
        incl += np.all(e >= -1e-15, axis=1) | np.all(e <= 1e-15, axis=1)
    # positions on the outer boundary (edges used by one triangle) may go either way
    e = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    ue, cnt = np.unique(e, axis=0, return_counts=True)
    on_boundary = np.zeros(len(c), bool)
    Pw = (P + 0.5) / W
    for a, b in ue[cnt == 1]:
        pa, pb = Pw[a], Pw[b]
        cr = (pb[0] - pa[0]) * (c[:, 1] - pa[1]) - (pb[1] - pa[1]) * (c[:, 0] - pa[0])
        t = np.einsum("ij,j->i", c - pa, pb - pa) / np.dot(pb - pa, pb - pa)
        on_boundary |= (np.abs(cr) < 1e-12) & (t >= -1e-12) & (t <= 1 + 1e-12)
    cov = r.coverage.reshape(-1) == uv_raster.INSIDE
    assert np.all(cov[strict | ((incl >= 2) & ~on_boundary)])
    assert not np.any(cov[incl == 0])


def test_conservative_texels_sample_the_nearest_triangle_point():
    W = 16
    # a sliver between two texel-centre columns (x = 4.02..4.04 texels): covers no centre
    uv = np.array([[[4.02 / W, 0.1], [4.04 / W, 0.1], [4.03 / W, 0.9]]])
    r0 = uv_raster.rasterize(uv, W, W, conservative=False)
    assert len(r0.texel) == 0
    r = uv_raster.rasterize(uv, W, W, conservative=True)
    assert len(r.texel) > 0 and np.all(r.coverage.reshape(-1)[r.texel] == uv_raster.CONSERVATIVE)
    pos = np.einsum("nk,nkc->nc", r.bary, uv[r.face])
    centre = texel_centres(W, W)[r.texel]
    # the sample lies on the triangle, within the texel's square (half-diagonal of the centre)
    assert np.all(r.bary >= -1e-12)
    assert np.all(np.abs(pos - centre) * W <= 0.5 + 1e-9)
    # the texel squares it touches are the columns 4 (x 4..5)
    assert set(r.texel % W) == {4}


def test_spot_uv_atlas_has_no_overlaps():
    """A real UV atlas (Spot, per-corner UVs with seams): no overlapping texels, every covered
    texel's barycentrics inside its face."""
    from core import texel_cli

    (_, v, f, uv), = texel_cli.load_uv_meshes(str(data_path("spot.obj")))
    assert uv.shape == (len(f), 3, 2)
    r = uv_raster.rasterize(uv, 256)
    assert r.overlap_texels == 0 and r.faces_outside == 0
    assert (r.coverage == uv_raster.INSIDE).sum() > 30000
    assert np.all(r.bary > -1e-12) and np.all(r.bary < 1 + 1e-12)


# ---------------------------------------------------------------- margins
def test_margin_fill_copies_the_nearest_sampled_texel_and_changes_no_sampled_texel():
    rng = np.random.default_rng(0)
    H, W, m = 24, 31, 3
    mask = np.zeros((H, W), bool)
    mask[4:9, 5:12] = True
    mask[15:20, 18:27] = rng.random((5, 9)) > 0.3
    src = uv_raster.margin_sources(mask, m)
    vals = rng.random((H, W, 2)).astype(np.float32)
    out = uv_raster.apply_sources(np.where(mask[..., None], vals, 0), src)
    np.testing.assert_array_equal(out[mask], vals[mask])  # sampled texels unchanged
    yy, xx = np.mgrid[0:H, 0:W]
    sy, sx = yy[mask], xx[mask]
    for y, x in zip(*np.nonzero(~mask)):
        d2 = (sy - y) ** 2 + (sx - x) ** 2
        if d2.min() > m * m:
            assert src[y, x] == -1 and not out[y, x].any()
            continue
        k = src[y, x]
        assert k >= 0 and mask.reshape(-1)[k]
        ky, kx = divmod(int(k), W)
        assert (ky - y) ** 2 + (kx - x) ** 2 == d2.min()  # a nearest sampled texel
        np.testing.assert_array_equal(out[y, x], vals[ky, kx])


# ---------------------------------------------------------------- tangent frames
def test_tangent_space_inverts_blenders_normal_map_node():
    rng = np.random.default_rng(5)
    N = 500
    frames = rng.normal(size=(N, 3, 3))  # arbitrary (non-orthogonal) T, B, N columns
    s = rng.normal(size=(N, 2, 3))
    s /= np.linalg.norm(s, axis=2, keepdims=True)
    x = uv_raster.tangent_space(s, frames)
    np.testing.assert_allclose(np.linalg.norm(x, axis=2), 1.0, atol=1e-12)
    # Blender: out = normalize(x T + y B + z N)
    dec = np.einsum("nij,nkj->nki", frames, x)
    dec /= np.linalg.norm(dec, axis=2, keepdims=True)
    np.testing.assert_allclose(dec, s, atol=1e-9)
    np.testing.assert_allclose(uv_raster.decode_tangent_space(x, frames), s, atol=1e-9)
    np.testing.assert_allclose(uv_raster.decode_normal_rgb(uv_raster.encode_normal_rgb(x)), x, atol=1e-6)


@pytest.mark.parametrize("mirror", [False, True])
def test_corner_tangents_follow_the_uv_gradient(mirror):
    v, f = meshes.grid(4, size=2.0)
    uv = ((v[:, :2] + 1) / 2)[f]
    theta = 0.6  # UVs turned by theta: +u runs along (cos, -sin) in xy
    c, s = np.cos(theta), np.sin(theta)
    uv = uv @ np.array([[c, s], [-s, c]])
    if mirror:
        uv[..., 0] = -uv[..., 0]
    n = np.tile([0.0, 0.0, 1.0], (len(f), 3, 1))
    tan = uv_raster.corner_tangents(v, f, uv, n)
    expect = np.array([c, -s, 0.0]) * (-1 if mirror else 1)
    np.testing.assert_allclose(tan[..., :3], np.broadcast_to(expect, tan[..., :3].shape), atol=1e-9)
    np.testing.assert_array_equal(tan[..., 3], -1.0 if mirror else 1.0)
    # B = w N × T points along +v
    b = tan[..., 3:] * np.cross(n, tan[..., :3])
    dv = np.array([s, c, 0.0])  # +v direction in xy (unmirrored v is unchanged by the u flip)
    np.testing.assert_allclose(b, np.broadcast_to(dv, b.shape), atol=1e-9)


# ---------------------------------------------------------------- bakes against references
