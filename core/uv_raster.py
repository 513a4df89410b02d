"""UV rasterisation: the texels of a UV layout as sample points — rasteriser, surface points,
margins, tangent frames.

Everything here is geometry; the bake product built on it is :mod:`core.texel`. Vectorised
numpy throughout (no per-texel and no per-triangle Python loop: triangles are rasterised in
chunks, scan-line spans from their edges, exact edge functions where a position is near a span's
end; conservative texels from edge functions over the boxes of the triangles near empty texels).

Image convention (also ``docs/texels.md``)
    An image is ``W`` texels wide and ``H`` high, stored ``(H, W, ...)`` with **row 0 = the top
    row** (v = 1), like every image of :mod:`core.imageio` and OpenEXR. Texel ``(row, col)`` has
    its centre at ``u = (col + 0.5) / W``, ``v = 1 − (row + 0.5) / H``; its flat index is
    ``row · W + col``. Blender's ``image.pixels`` runs bottom row first: flip rows
    (``a[::-1]``) when copying. One tile (UDIM-free): UVs outside [0, 1]² bake nothing there.

Coverage (:func:`rasterize`)
    With ``supersample`` s, each texel holds an s×s grid of sample positions at the centres of
    its sub-cells (s = 1: the texel centre). A sample is **covered** by a UV triangle when its
    position lies inside the triangle; a position exactly on an edge or vertex belongs to exactly
    one of the triangles sharing it (a tie rule equivalent to nudging every position by the same
    infinitesimal step, evaluated on the shared edge's canonical orientation so both triangles
    compute bit-identical edge values) — a watertight UV chart covers each position once, and
    the rasteriser never misses a centre that lies inside a triangle (unlike Blender's bake,
    which jitters positions, ``docs/texels.md``). Texels with at least one covered sample are
    class 1. With ``conservative=True`` a texel with no covered sample whose square still
    overlaps a UV triangle (thin triangles, chart borders) is class 2 and gets one sample at
    the point of the nearest such triangle closest to its centre (D3DX's "gutter texel
    evaluated as a full sample"). Overlapping UVs (a sample covered by several triangles) are
    counted and reported (:class:`Raster`).

Margins (:func:`margin_sources`)
    Blender's "Extend" margin: an empty texel within ``margin`` texels (Euclidean distance
    between centres) of a texel that has samples copies that texel's values, the nearest one
    (ties: a fixed order of offsets). Covered texels never change.

Tangent frames (:func:`corner_tangents`, :func:`tangent_space`)
    MikkTSpace-like per-corner tangents (exactly how in ``docs/texels.md``) and the inverse of
    Blender's Normal Map node, so that a tangent-space vector written here decodes to the
    intended world direction.
"""
from __future__ import annotations

import dataclasses

import numpy as np

from . import meshprep, tolerances

MAX_RESOLUTION = 8192
MAX_SUPERSAMPLE = 4
# Sample positions of one rasterisation (W·H·s²): 8192² at s = 1, 4096² at s = 2.
MAX_SAMPLE_POSITIONS = MAX_RESOLUTION * MAX_RESOLUTION
# Candidate (triangle, position) pairs evaluated per vectorised chunk: ~40 float64 temporaries
# of this length are alive at once (≈ 1.3 GB at 2²² would be too much; 2²⁰ ≈ 0.3 GB).
CHUNK_CANDIDATES = 1 << 20
# Positions this close (in samples) to a scan-line span's computed ends get the exact edge test.
SPAN_SLACK = 1e-6

EMPTY, INSIDE, CONSERVATIVE, MARGIN = 0, 1, 2, 3
COVERAGE_CODES = {EMPTY: "empty (no data)", INSIDE: "sampled: a sample position lies inside a UV triangle",
                  CONSERVATIVE: "sampled: no sample position inside, but the texel overlaps a UV triangle "
                                "(sampled at the triangle's point closest to the texel centre)",
                  MARGIN: "margin: copied from the nearest sampled texel"}


def check_resolution(width, height, supersample: int = 1) -> tuple[int, int, int]:
    """Validated ``(W, H, s)``; ``ValueError`` naming the limit otherwise."""
    for name, v in (("resolution", width), ("height", height), ("supersample", supersample)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
            raise ValueError(f"texel {name} must be an integer, got {v!r}")
    w, h, s = int(width), int(height), int(supersample)
    if not (1 <= w <= MAX_RESOLUTION and 1 <= h <= MAX_RESOLUTION):
        raise ValueError(f"texel resolution must be 1..{MAX_RESOLUTION} per side, got {w}×{h}")
    if not 1 <= s <= MAX_SUPERSAMPLE:
        raise ValueError(f"supersample must be 1..{MAX_SUPERSAMPLE}, got {s}")
    if w * h * s * s > MAX_SAMPLE_POSITIONS:
        raise ValueError(f"{w}×{h} texels with {s}×{s} samples each is {w * h * s * s:,} sample positions; "
                         f"the limit is {MAX_SAMPLE_POSITIONS:,} ({MAX_RESOLUTION}² at supersample 1)")
    return w, h, s


def corner_uvs(name: str, uv, faces) -> np.ndarray:
    """``(F, 3, 2) float64`` UVs per face corner from per-corner ``(F, 3, 2)`` or per-vertex
    ``(V, 2)`` input; ``ValueError`` for a missing or malformed UV map."""
    if uv is None:
        raise ValueError(f"mesh {name!r} has no UV map: a texel bake needs one (unwrap the mesh, "
                         "e.g. Smart UV Project, or bake to vertices)")
    f = np.asarray(faces, dtype=np.int64)
    a = np.asarray(uv, dtype=np.float64)
    if a.ndim == 3 and a.shape == (len(f), 3, 2):
        out = a
    elif a.ndim == 2 and a.shape[1] == 2 and len(a) > int(f.max(initial=-1)):
        out = a[f]
    else:
        raise ValueError(f"mesh {name!r}: UVs must be per face corner (F, 3, 2) = ({len(f)}, 3, 2) "
                         f"or per vertex (V, 2), got {a.shape}")
    if not np.all(np.isfinite(out)):
        raise ValueError(f"mesh {name!r}: the UV map has NaN or infinite coordinates")
    return np.ascontiguousarray(out)


@dataclasses.dataclass
class Raster:
    """Samples of one UV layout at ``width × height`` (module docstring).

    Sample arrays (N samples, sorted by texel, then by sub-sample)::

        texel   (N,)   int64    flat texel index, row 0 = top
        face    (N,)   int64    face (input triangle) of the sample
        bary    (N, 3) float64  barycentrics of the sample in that face (corner order of the face)
        weight  (N,)   float64  1 / (samples of its texel): a texel's value is the weighted sum

    ``coverage (H, W) uint8``: :data:`EMPTY`, :data:`INSIDE` or :data:`CONSERVATIVE`.
    ``overlap_texels``: texels with a sample position covered by more than one triangle
    (kept: the lowest face id), ``overlap_faces``: up to 8 such face pairs, for messages.
    """

    width: int
    height: int
    supersample: int
    texel: np.ndarray
    face: np.ndarray
    bary: np.ndarray
    weight: np.ndarray
    coverage: np.ndarray
    overlap_texels: int = 0
    overlap_faces: tuple = ()
    faces_outside: int = 0

    @property
    def sampled(self) -> np.ndarray:
        """``(T,)`` flat indices of the texels that have samples, ascending."""
        return np.flatnonzero(self.coverage.reshape(-1) != EMPTY)

    def texel_sum(self, values: np.ndarray) -> np.ndarray:
        """Per-texel weighted sums of per-sample ``values (N, ...)`` → ``(H·W, ...)`` (zero where
        a texel has no samples)."""
        v = np.asarray(values)
        out = np.zeros((self.width * self.height,) + v.shape[1:], dtype=np.result_type(v.dtype, np.float32))
        if len(v) == 0:
            return out
        starts = np.flatnonzero(np.r_[True, self.texel[1:] != self.texel[:-1]])
        if len(starts) == len(v):  # one sample per texel (weight 1): a scatter
            if len(v) == len(out):  # every texel, in order
                out[...] = v
            else:
                out[self.texel] = v
            return out
        # otherwise one scatter-add per rank of a sample within its texel (at most s² of them)
        rank = np.arange(len(v)) - np.repeat(starts, np.diff(np.r_[starts, len(v)]))
        w = self.weight.astype(out.dtype).reshape((-1,) + (1,) * (v.ndim - 1))
        for r in range(int(rank.max()) + 1):
            sel = np.flatnonzero(rank == r)
            out[self.texel[sel]] += v[sel] * w[sel]
        return out


# ---------------------------------------------------------------- rasteriser
def _edge_tables(q: np.ndarray):
    """Per triangle (CCW, (T, 3, 2) pixel coordinates) and edge k (opposite corner k): the
    canonical start point ``a (T, 3, 2)``, direction ``d (T, 3, 2)`` (lexicographically
    increasing) and the orientation sign ``s (T, 3)`` (+1: the triangle runs along the
    canonical direction). Edge value ``E = s · (d.x (p.y − a.y) − d.y (p.x − a.x))``, > 0 inside."""
    start = q[:, [1, 2, 0]]
    end = q[:, [2, 0, 1]]
    fwd = (start[..., 0] < end[..., 0]) | ((start[..., 0] == end[..., 0]) & (start[..., 1] < end[..., 1]))
    a = np.where(fwd[..., None], start, end)
    b = np.where(fwd[..., None], end, start)
    return a, b - a, np.where(fwd, 1.0, -1.0)


def _orient(uvpix: np.ndarray):
    """CCW corner order: ``(q (T, 3, 2), cw (T,) bool, area2 (T,))``: clockwise triangles swap
    corners 1 and 2 (``q``), ``area2`` is the doubled area (>= 0)."""
    e1 = uvpix[:, 1] - uvpix[:, 0]
    e2 = uvpix[:, 2] - uvpix[:, 0]
    area2 = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    cw = area2 < 0
    q = uvpix.copy()
    q[cw, 1], q[cw, 2] = uvpix[cw, 2], uvpix[cw, 1]
    return q, cw, np.abs(area2)


def _face_order(lam: np.ndarray, cw: np.ndarray) -> np.ndarray:
    """Barycentrics in CCW order (:func:`_orient`) back to the face's own corner order (in place)."""
    sw = np.flatnonzero(cw)
    lam[sw, 1], lam[sw, 2] = lam[sw, 2], lam[sw, 1].copy()
    return lam


def _pieces(i0, i1, j0, j1, cap):
    """Split per-triangle index boxes ``[i0, i1] × [j0, j1]`` (inclusive) into row bands of at
    most ``cap`` positions and yield chunks of at most ~``cap`` candidate positions as
    ``(tri (C,), i (C,), j (C,), runs)``; ``runs = (piece_tri (R,), counts (R,))`` describes
    ``tri`` as consecutive runs, so per-triangle values expand with ``np.repeat`` (sequential,
    much cheaper than a gather per candidate)."""
    nx = i1 - i0 + 1
    ny = j1 - j0 + 1
    tri = np.flatnonzero((nx > 0) & (ny > 0))
    if len(tri) == 0:
        return
    nx, ny = nx[tri], ny[tri]
    rows = np.maximum(1, cap // nx)
    npieces = -(-ny // rows)
    ptri = np.repeat(np.arange(len(tri)), npieces)
    k = np.arange(len(ptri)) - np.repeat(np.cumsum(npieces) - npieces, npieces)
    py0 = j0[tri][ptri] + k * rows[ptri]
    pny = np.minimum(rows[ptri], j1[tri][ptri] - py0 + 1)
    pnx = nx[ptri]
    px0 = i0[tri][ptri]
    ptri = tri[ptri]
    counts = pnx * pny
    ends = np.cumsum(counts)
    group = (ends - 1) // cap  # pieces grouped into chunks of about `cap` positions
    bounds = np.flatnonzero(np.r_[True, group[1:] != group[:-1], True])
    for g0, g1 in zip(bounds[:-1], bounds[1:]):
        c = counts[g0:g1]
        local = np.arange(int(c.sum())) - np.repeat(np.cumsum(c) - c, c)
        w = np.repeat(pnx[g0:g1], c)
        yield (np.repeat(ptri[g0:g1], c), np.repeat(px0[g0:g1], c) + local % w,
               np.repeat(py0[g0:g1], c) + local // w, (ptri[g0:g1], c))


def _edge_values(a, d, s, runs, px, py):
    """Signed edge values ``E (3, C)`` and the canonical values ``ec (3, C)`` at positions
    (px, py) for the per-triangle edge tables (:func:`_edge_tables`), expanded along ``runs``.
    ``ec = d.x (p.y − a.y) − d.y (p.x − a.x)``: for a position equal to either end of the edge
    this is exactly 0, and both triangles of a shared edge compute the same bits."""
    pt, c = runs
    E = np.empty((3, len(px)))
    ec = np.empty((3, len(px)))
    for k in range(3):
        ax, ay = np.repeat(a[pt, k, 0], c), np.repeat(a[pt, k, 1], c)
        dx, dy = np.repeat(d[pt, k, 0], c), np.repeat(d[pt, k, 1], c)
        e = dx * (py - ay)
        e -= dy * (px - ax)
        ec[k] = e
        E[k] = e * np.repeat(s[pt, k], c)
    return E, ec


def _bands(i0, i1, j0, j1, cap):
    """Row bands of per-triangle index boxes ``[i0, i1] × [j0, j1]`` (inclusive), grouped into
    chunks whose boxes hold about ``cap`` positions: yields ``(tri (B,), row0 (B,), rows (B,))``."""
    nx = i1 - i0 + 1
    ny = j1 - j0 + 1
    tri = np.flatnonzero((nx > 0) & (ny > 0))
    if len(tri) == 0:
        return
    nx, ny = nx[tri], ny[tri]
    per = np.maximum(1, cap // nx)
    npieces = -(-ny // per)
    ptri = np.repeat(np.arange(len(tri)), npieces)
    k = np.arange(len(ptri)) - np.repeat(np.cumsum(npieces) - npieces, npieces)
    row0 = j0[tri][ptri] + k * per[ptri]
    rows = np.minimum(per[ptri], j1[tri][ptri] - row0 + 1)
    group = (np.cumsum(nx[ptri] * rows) - 1) // cap
    bounds = np.flatnonzero(np.r_[True, group[1:] != group[:-1], True])
    for g0, g1 in zip(bounds[:-1], bounds[1:]):
        yield tri[ptri[g0:g1]], row0[g0:g1], rows[g0:g1]


def _scan_inside(q, a_tab, d_tab, s_tab, i0, i1, j0, j1, cap):
    """Covered sample positions of CCW pixel-space triangles ``q (T, 3, 2)``, scan-line by
    scan-line: yields ``(i (C,), j (C,), tri (C,), lam (C, 3))`` chunks, ``lam`` the barycentrics
    in ``q``'s corner order.

    Per (triangle, row) the span where the row's centre line crosses the triangle is computed
    from the edges; positions more than :data:`SPAN_SLACK` inside it are covered, positions
    within that of its ends (ties and near-ties) are decided by the exact edge functions and the
    tie rule (:func:`_edge_tables`), which is what makes shared edges and vertices covered once."""
    # affine barycentrics of corners 1 and 2: lam_k = ax_k * x + ay_k * y + c_k
    e1 = q[:, 1] - q[:, 0]
    e2 = q[:, 2] - q[:, 0]
    inv2a = 1.0 / (e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0])
    l1x, l1y = e2[:, 1] * inv2a, -e2[:, 0] * inv2a
    l2x, l2y = -e1[:, 1] * inv2a, e1[:, 0] * inv2a
    l1c = -(l1x * q[:, 0, 0] + l1y * q[:, 0, 1])
    l2c = -(l2x * q[:, 0, 0] + l2y * q[:, 0, 1])
    for btri, row0, rows in _bands(i0, i1, j0, j1, cap):
        # spans: one per (triangle, row)
        sb = np.repeat(np.arange(len(btri)), rows)
        st = btri[sb]
        sj = row0[sb] + (np.arange(len(sb)) - np.repeat(np.cumsum(rows) - rows, rows))
        y = sj + 0.5
        xl = np.full(len(st), np.inf)
        xr = np.full(len(st), -np.inf)
        flat = np.zeros(len(st), bool)  # the row runs along a horizontal edge: all ties
        for k in range(3):
            ax, ay = a_tab[st, k, 0], a_tab[st, k, 1]
            dx, dy = d_tab[st, k, 0], d_tab[st, k, 1]
            flat |= (dy == 0) & (ay == y)
            ylo, yhi = np.minimum(ay, ay + dy), np.maximum(ay, ay + dy)
            on = (y >= ylo) & (y <= yhi)
            with np.errstate(divide="ignore", invalid="ignore"):
                x = np.where(dy != 0, ax + (y - ay) * dx / np.where(dy != 0, dy, 1.0), ax)
            xl = np.where(on, np.minimum(xl, np.where(dy != 0, x, np.minimum(ax, ax + dx))), xl)
            xr = np.where(on, np.maximum(xr, np.where(dy != 0, x, np.maximum(ax, ax + dx))), xr)
        ok = xl <= xr
        # positions within SPAN_SLACK of the computed span ends are decided exactly; the span
        # ends themselves are off by ~1e-11 sample units at most (coordinates <= 2^15)
        s0 = np.where(ok, np.maximum(i0[st], np.ceil(xl - 0.5 - SPAN_SLACK)), 0).astype(np.int64)
        s1 = np.where(ok, np.minimum(i1[st], np.floor(xr - 0.5 + SPAN_SLACK)), -1).astype(np.int64)
        cnt = np.maximum(s1 - s0 + 1, 0)
        cs = np.repeat(np.arange(len(st)), cnt)
        if len(cs) == 0:
            continue
        i = s0[cs] + (np.arange(len(cs)) - np.repeat(np.cumsum(cnt) - cnt, cnt))
        inside = np.ones(len(cs), bool)
        px = i + 0.5
        border = np.flatnonzero((px - xl[cs] < SPAN_SLACK) | (xr[cs] - px < SPAN_SLACK) | flat[cs])
        if len(border):
            bt = st[cs[border]]
            px, py = i[border] + 0.5, y[cs[border]]
            keep = np.ones(len(border), bool)
            for k in range(3):
                ax, ay = a_tab[bt, k, 0], a_tab[bt, k, 1]
                dx, dy = d_tab[bt, k, 0], d_tab[bt, k, 1]
                ec = dx * (py - ay) - dy * (px - ax)
                sk = s_tab[bt, k]
                keep &= (ec * sk > 0) | ((ec == 0) & (sk > 0))
            inside[border] = keep
        cs, i = cs[inside], i[inside]
        t = st[cs]
        px, py = i + 0.5, y[cs]
        lam1 = l1x[t] * px + l1y[t] * py + l1c[t]
        lam2 = l2x[t] * px + l2y[t] * py + l2c[t]
        lam = np.stack([1.0 - lam1 - lam2, lam1, lam2], axis=1)
        np.clip(lam, 0.0, 1.0, out=lam)
        lam /= lam.sum(axis=1, keepdims=True)
        yield i, sj[cs], t, lam


def rasterize(uv, width: int, height: int | None = None, supersample: int = 1, conservative: bool = True,
              chunk: int = CHUNK_CANDIDATES) -> Raster:
    """Rasterise per-corner UVs ``(F, 3, 2)`` (module docstring for the rules).

    Returns a :class:`Raster`. Degenerate UV triangles (zero area) get no samples; faces
    entirely outside the [0, 1]² tile are counted in ``faces_outside``.
    """
    W, H, s = check_resolution(width, width if height is None else height, supersample)
    uv = np.asarray(uv, dtype=np.float64)
    Wf, Hf = W * s, H * s
    # Fine sample grid: position (i + 0.5, j + 0.5) in units of a sub-cell, j counted from the
    # bottom (v = 0); texel col = i // s, row (top first) = H - 1 - j // s.
    fine = uv * np.array([Wf, Hf], dtype=np.float64)
    lo, hi = fine.min(axis=1), fine.max(axis=1)
    outside = (hi[:, 0] <= 0) | (lo[:, 0] >= Wf) | (hi[:, 1] <= 0) | (lo[:, 1] >= Hf)
    q, cw, area2 = _orient(fine)
    good = (area2 > 0) & ~outside
    ids = np.flatnonzero(good)
    q, cw, area2 = q[ids], cw[ids], area2[ids]
    a_tab, d_tab, s_tab = _edge_tables(q)
    i0 = np.clip(np.ceil(lo[ids, 0] - 0.5), 0, Wf - 1).astype(np.int64)
    i1 = np.clip(np.floor(hi[ids, 0] - 0.5), -1, Wf - 1).astype(np.int64)
    j0 = np.clip(np.ceil(lo[ids, 1] - 0.5), 0, Hf - 1).astype(np.int64)
    j1 = np.clip(np.floor(hi[ids, 1] - 0.5), -1, Hf - 1).astype(np.int64)
    keys, tris, barys = [], [], []
    for i, j, t, lam in _scan_inside(q, a_tab, d_tab, s_tab, i0, i1, j0, j1, chunk):
        keys.append(j * Wf + i)
        tris.append(t)
        barys.append(lam)
    key = np.concatenate(keys) if keys else np.zeros(0, np.int64)
    tri = np.concatenate(tris) if tris else np.zeros(0, np.int64)
    E = np.concatenate(barys) if barys else np.zeros((0, 3))
    # Overlaps: one position covered by several triangles (keep the lowest face id). A count
    # per position finds them in O(n); the sort runs only when there are some.
    overlap_texels, overlap_faces = 0, ()
    if len(key) and np.bincount(key, minlength=Wf * Hf).max() > 1:
        order = np.lexsort((tri, key))
        key, tri, E = key[order], tri[order], E[order]
        first = np.r_[True, key[1:] != key[:-1]]
        dup = np.flatnonzero(~first)
        kept = np.maximum.accumulate(np.where(first, np.arange(len(key)), 0))
        overlap_texels = int(len(np.unique(_texel_of(key[dup], Wf, H, W, s))))
        pairs = []
        for d_ in dup[:64]:
            pr = (int(ids[tri[kept[d_]]]), int(ids[tri[d_]]))
            if pr not in pairs:
                pairs.append(pr)
            if len(pairs) == 8:
                break
        overlap_faces = tuple(pairs)
        key, tri, E = key[first], tri[first], E[first]
    # Barycentrics (CCW corner order) back to the face's own corner order.
    bary = _face_order(E, cw[tri])
    texel = _texel_of(key, Wf, H, W, s)
    sub = (key // Wf % s) * s + key % Wf % s
    face = ids[tri]
    cov = np.zeros(W * H, np.uint8)
    cov[texel] = INSIDE
    if conservative:
        ct, cf, cb = _conservative(uv * np.array([W, H], dtype=np.float64), good, W, H, cov, chunk)
        if len(ct):
            cov[ct] = CONSERVATIVE
            texel = np.concatenate([texel, ct])
            sub = np.concatenate([sub, np.zeros(len(ct), np.int64)])
            face = np.concatenate([face, cf])
            bary = np.concatenate([bary, cb])
    # Sort by (texel, sub-sample): the keys are unique, so a dense scatter sorts in O(W·H·s²).
    slot = np.full(W * H * s * s, -1, np.int64)
    slot[texel * (s * s) + sub] = np.arange(len(texel))
    order = slot[slot >= 0]
    texel, face, bary = texel[order], face[order], bary[order]
    if len(texel):
        starts = np.flatnonzero(np.r_[True, texel[1:] != texel[:-1]])
        counts = np.diff(np.r_[starts, len(texel)])
        weight = np.repeat(1.0 / counts, counts)
    else:
        weight = np.zeros(0)
    return Raster(W, H, s, texel, face, bary, weight, cov.reshape(H, W), overlap_texels, overlap_faces,
                  int(outside.sum()))


def _texel_of(key, Wf, H, W, s):
    i = key % Wf
    j = key // Wf
    return (H - 1 - j // s) * W + i // s


def _conservative(coarse_uv, good, W, H, cov, chunk):
    """Class-2 texels: empty texels whose square overlaps a UV triangle. Returns ``texel (M,),
    face (M,), bary (M, 3)`` of the triangle point closest to each such texel's centre (the
    nearest triangle; ties: the lowest face id)."""
    ids = np.flatnonzero(good)
    if len(ids) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 3))
    c = coarse_uv[ids]
    q, cw, _ = _orient(c)
    a_tab, d_tab, s_tab = _edge_tables(q)
    lo, hi = q.min(axis=1), q.max(axis=1)
    # texel squares [i, i+1] × [j, j+1] (j from the bottom) that overlap the bounding box
    i0 = np.clip(np.floor(lo[:, 0]), 0, W - 1).astype(np.int64)
    i1 = np.clip(np.ceil(hi[:, 0]) - 1, -1, W - 1).astype(np.int64)
    j0 = np.clip(np.floor(lo[:, 1]), 0, H - 1).astype(np.int64)
    j1 = np.clip(np.ceil(hi[:, 1]) - 1, -1, H - 1).astype(np.int64)
    empty = cov == EMPTY
    # Only triangles with an empty texel in their box: a summed-area table of the empty texels
    # (rows from the bottom) counts them per box in O(1).
    sat = np.zeros((H + 1, W + 1), np.int64)
    sat[1:, 1:] = np.cumsum(np.cumsum(empty.reshape(H, W)[::-1], axis=0), axis=1)
    a, b = np.maximum(i0, 0), np.maximum(i1 + 1, 0)
    n_empty = sat[j1 + 1, b] - sat[j0, b] - sat[j1 + 1, a] + sat[j0, a]
    near = (n_empty > 0) & (i1 >= i0) & (j1 >= j0)
    i1, j1 = np.where(near, i1, -1), np.where(near, j1, -1)
    out_t, out_f, out_b, out_d = [], [], [], []
    for t, i, j, runs in _pieces(i0, i1, j0, j1, chunk):
        tex = (H - 1 - j) * W + i
        keep = empty[tex]
        # strict bounding-box overlap (a square that only touches the box does not count)
        keep &= (lo[t, 0] < i + 1) & (hi[t, 0] > i) & (lo[t, 1] < j + 1) & (hi[t, 1] > j)
        if not keep.any():
            continue
        E, _ = _edge_values(a_tab, d_tab, s_tab, runs, i + 0.5, j + 0.5)
        t, i, j, tex, E = t[keep], i[keep], j[keep], tex[keep], E[:, keep]
        d = d_tab[t]
        reach = 0.5 * (np.abs(d[..., 0]) + np.abs(d[..., 1])).T  # max of E over the texel square
        hit = np.all(E + reach > 0, axis=0)
        t, tex, px, py = t[hit], tex[hit], i[hit] + 0.5, j[hit] + 0.5
        if len(t) == 0:
            continue
        lam, dist2 = _closest_point(q[t], np.stack([px, py], axis=1))
        b = _face_order(lam, cw[t])
        out_t.append(tex)
        out_f.append(ids[t])
        out_b.append(b)
        out_d.append(dist2)
    if not out_t:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 3))
    tex, face, bary, dist2 = (np.concatenate(x) for x in (out_t, out_f, out_b, out_d))
    order = np.lexsort((face, dist2, tex))
    tex, face, bary = tex[order], face[order], bary[order]
    first = np.r_[True, tex[1:] != tex[:-1]]
    return tex[first], face[first], bary[first]


def _closest_point(tri, p):
    """Barycentrics ``(N, 3)`` and squared distance ``(N,)`` of the point of each 2-D triangle
    ``tri (N, 3, 2)`` closest to ``p (N, 2)`` (inside: the point itself)."""
    e1 = tri[:, 1] - tri[:, 0]
    e2 = tri[:, 2] - tri[:, 0]
    r = p - tri[:, 0]
    area2 = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]
    l1 = (r[:, 0] * e2[:, 1] - r[:, 1] * e2[:, 0]) / area2
    l2 = (e1[:, 0] * r[:, 1] - e1[:, 1] * r[:, 0]) / area2
    lam = np.stack([1.0 - l1 - l2, l1, l2], axis=1)
    inside = np.all(lam >= 0, axis=1)
    best_d = np.full(len(p), np.inf)
    best = np.zeros_like(lam)
    for k in range(3):  # the three edges: corner k -> corner k+1
        a, b = tri[:, k], tri[:, (k + 1) % 3]
        ab = b - a
        tt = np.clip(np.einsum("ij,ij->i", p - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-300), 0, 1)
        d2 = np.sum((a + tt[:, None] * ab - p) ** 2, axis=1)
        better = d2 < best_d
        best_d = np.where(better, d2, best_d)
        cand = np.zeros_like(lam)
        cand[:, k] = 1.0 - tt
        cand[:, (k + 1) % 3] = tt
        best = np.where(better[:, None], cand, best)
    best = np.where(inside[:, None], lam, best)
    return best, np.where(inside, 0.0, best_d)


# ---------------------------------------------------------------- surface points
def vertex_ray_offsets(positions, faces, scene_diagonal: float) -> np.ndarray:
    """The vertex rule of ``docs/conventions.md`` ("Ray offsets"): ``(V,)`` offsets
    ``max(RAY_OFFSET_EDGE × mean adjacent edge length, RAY_OFFSET_SCENE × scene diagonal)``,
    exactly what :func:`core.scene.prepare` gives the same mesh's vertices."""
    p = np.asarray(positions, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    return np.maximum(tolerances.RAY_OFFSET_EDGE * meshprep.mean_edge_length(p, f),
                      tolerances.RAY_OFFSET_SCENE * (float(scene_diagonal) or 1.0))


def corner_normals(positions, faces, normals=None) -> np.ndarray:
    """``(F, 3, 3)`` unit normals per face corner from per-corner ``(F, 3, 3)`` (Blender's split
    normals), per-vertex ``(V, 3)`` or None (area-weighted vertex normals, as :func:`core.scene.prepare`)."""
    p = np.asarray(positions, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    if normals is None:
        return meshprep.vertex_normals(p, f)[f]
    n = np.asarray(normals, dtype=np.float64)
    if n.shape == (len(f), 3, 3):
        return meshprep.normalize_or_zero(np.where(np.isfinite(n), n, 0.0).reshape(-1, 3)).reshape(-1, 3, 3)
    if n.shape == p.shape:
        return meshprep.normalize_or_zero(np.where(np.isfinite(n), n, 0.0))[f]
    raise ValueError(f"normals must be per vertex {p.shape} or per face corner ({len(f)}, 3, 3), got {n.shape}")


def interpolate(corner_values, face, bary) -> np.ndarray:
    """``Σ_k bary_k · corner_values[face, k]``: ``(N, ...)`` from corner values ``(F, 3, ...)``."""
    cv = np.asarray(corner_values)
    return _bary_sum(bary, lambda k: cv[face, k])


def _bary_sum(bary, corner):
    """``Σ_k bary[:, k] · corner(k)`` for per-sample corner values ``corner(k) (N, ...)``
    (written out: an einsum over gathered (N, 3, ...) arrays costs ~3x)."""
    out = None
    for k in range(3):
        v = corner(k)
        b = bary[:, k].reshape((-1,) + (1,) * (v.ndim - 1))
        out = v * b if out is None else out + v * b
    return out


def surface_points(positions, faces, face, bary, corner_normal, vertex_eps):
    """World positions ``(N, 3)``, unit normals ``(N, 3)`` (barycentric interpolation of the
    corner normals, renormalised; zero where they cancel) and ray offsets ``(N,)`` (the
    barycentric interpolation of the vertex offsets: a sample at a vertex gets exactly that
    vertex's offset) of samples ``(face, bary)``."""
    p = np.asarray(positions, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)[face]
    e = np.asarray(vertex_eps, dtype=np.float64)
    pos = _bary_sum(bary, lambda k: p[f[:, k]])
    nrm = meshprep.normalize_or_zero(_bary_sum(bary, lambda k: corner_normal[face, k]))
    eps = _bary_sum(bary, lambda k: e[f[:, k]])
    return pos, nrm, eps


# ---------------------------------------------------------------- margins
def margin_sources(sampled: np.ndarray, margin: int) -> np.ndarray:
    """For an ``(H, W)`` bool mask of texels that have data, the ``(H, W) int64`` flat index of
    the texel each one takes its value from: itself where sampled, the nearest sampled texel
    within ``margin`` texels (Euclidean, centre to centre) for empty texels, -1 beyond.

    Exact separable distance transform limited to the margin: per column the nearest sampled
    row (up or down, ties: up), then per texel the minimum of ``dx² + dy(x + dx)²`` over
    ``|dx| <= margin`` (ties: the smallest ``|dx|``, then the negative side). ``2·margin + 1``
    whole-image passes; no per-texel loop."""
    m = np.asarray(sampled, dtype=bool)
    H, W = m.shape
    margin = int(margin)
    if margin < 0:
        raise ValueError(f"margin must be >= 0, got {margin}")
    own = np.arange(H * W).reshape(H, W)
    if margin == 0 or not m.any() or m.all():
        return np.where(m, own, -1)
    # int32 throughout (flat indices < 8192² < 2³¹): half the memory traffic of int64
    rows = np.arange(H, dtype=np.int32)[:, None]
    big = np.int32(1 << 30)
    up = np.maximum.accumulate(np.where(m, rows, -big), axis=0)            # nearest sampled row <= y
    down = np.minimum.accumulate(np.where(m, rows, big)[::-1], axis=0)[::-1]  # nearest sampled row >= y
    use_up = (rows - up) <= (down - rows)
    srow = np.where(use_up, up, down)
    gy = np.abs(srow - rows)
    near = gy <= margin
    gy2 = np.where(near, gy * gy, big).reshape(-1)  # squared column distance (big: none in reach)
    srow = srow.reshape(-1)
    # candidates: empty texels with a column within reach in the ±margin window of their row
    c = np.cumsum(near, axis=1)
    cols = np.arange(W)
    hi_c = c[:, np.minimum(cols + margin, W - 1)]
    lo_c = np.where(cols - margin - 1 >= 0, c[:, np.maximum(cols - margin - 1, 0)], 0)
    cand_mask = ~m & (hi_c - lo_c > 0)
    idx = np.flatnonzero(cand_mask.reshape(-1)).astype(np.int32)
    ey, ex = idx // W, idx % W
    best = np.full(len(idx), big, np.int32)
    src_c = np.full(len(idx), -1, np.int32)
    done_idx, done_src, done_best = [], [], []
    for k in range(margin + 1):
        for dx in ((0,) if k == 0 else (-k, k)):
            x = ex + dx
            ok = (x >= 0) & (x < W)
            at = ey * W + np.clip(x, 0, W - 1)
            cand = np.where(ok, gy2[at] + np.int32(dx * dx), big)
            better = cand < best
            best = np.where(better, cand, best)
            src_c = np.where(better, srow[at] * W + x, src_c)
        final = best <= (k + 1) * (k + 1)  # no |dx| > k can do better
        if final.any():
            done_idx.append(idx[final])
            done_src.append(src_c[final])
            done_best.append(best[final])
            keep = ~final
            idx, ey, ex, best, src_c = idx[keep], ey[keep], ex[keep], best[keep], src_c[keep]
        if len(idx) == 0:
            break
    done_idx.append(idx)
    done_src.append(src_c)
    done_best.append(best)
    src = np.where(m.reshape(-1), own.reshape(-1), -1).astype(np.int64)
    di, ds, db = (np.concatenate(x) for x in (done_idx, done_src, done_best))
    src[di] = np.where(db <= margin * margin, ds, -1)
    return src.reshape(H, W)


def apply_sources(image: np.ndarray, src: np.ndarray) -> np.ndarray:
    """``(H, W, ...)`` image with every texel replaced by its source texel's value (zero where
    the source is -1): the margin fill of :func:`margin_sources`. Returns a new array."""
    img = np.asarray(image)
    H, W = src.shape
    out = img.reshape((H * W,) + img.shape[2:]).copy()
    s = src.reshape(-1)
    moved = np.flatnonzero(s != np.arange(H * W))  # margin texels and empty ones, usually few
    s = s[moved]
    out[moved[s < 0]] = 0
    out[moved[s >= 0]] = out[s[s >= 0]]
    return out.reshape(img.shape)


# ---------------------------------------------------------------- tangent frames
def corner_tangents(positions, faces, uv, normals) -> np.ndarray:
    """MikkTSpace-like per-corner tangents ``(F, 3, 4)``: unit ``xyz`` ⊥ the corner normal
    along +u, ``w = ±1`` the bitangent sign (``B = w · N × T`` points along +v).

    positions (V, 3); faces (F, 3); uv (F, 3, 2) per corner; normals (F, 3, 3) unit corner
    normals. Per face: ``T_f = dP/du`` (from the UV gradient, oriented by the sign of the UV
    area), ``w_f = sign(UV area)`` (+1 when the UV triangle winds like the face). Per corner:
    ``T_f`` projected onto the corner normal's plane, weighted by the corner angle in that plane,
    summed over every corner with the same position, normal, UV and ``w`` (MikkTSpace's
    welding by value), normalised, re-orthogonalised against its own normal. Faces with zero UV
    area contribute nothing; a corner left without a tangent gets any unit vector ⊥ its normal.
    """
    p = np.asarray(positions, dtype=np.float64)[np.asarray(faces, dtype=np.int64)]  # (F, 3, 3)
    uv = np.asarray(uv, dtype=np.float64)
    n = np.asarray(normals, dtype=np.float64)
    F = len(p)
    d1, d2 = p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]
    t1, t2 = uv[:, 1] - uv[:, 0], uv[:, 2] - uv[:, 0]
    area = t1[:, 0] * t2[:, 1] - t1[:, 1] * t2[:, 0]
    sign = np.where(area < 0, -1.0, 1.0)
    tf = (t2[:, 1:2] * d1 - t1[:, 1:2] * d2) * sign[:, None]  # ∝ dP/du, |area| dropped
    tf = meshprep.normalize_or_zero(tf)
    tf[area == 0] = 0.0
    # corner angle in the corner normal's plane
    ea = np.roll(p, -1, axis=1) - p
    eb = np.roll(p, -2, axis=1) - p

    def proj(v):
        return meshprep.normalize_or_zero((v - np.sum(v * n, axis=2, keepdims=True) * n).reshape(-1, 3)).reshape(F, 3, 3)

    ang = np.arccos(np.clip(np.sum(proj(ea) * proj(eb), axis=2), -1.0, 1.0))  # (F, 3)
    tc = np.broadcast_to(tf[:, None, :], (F, 3, 3))
    tc = proj(tc) * ang[..., None]
    wc = np.broadcast_to(sign[:, None], (F, 3))
    # weld corners by value: position, normal, uv, sign
    key = np.concatenate([p.reshape(-1, 3), n.reshape(-1, 3), uv.reshape(-1, 2), wc.reshape(-1, 1)], axis=1)
    key = np.ascontiguousarray(key + 0.0)  # -0.0 -> 0.0 so equal values weld
    _, inv = np.unique(key.view(np.dtype((np.void, key.dtype.itemsize * key.shape[1]))).reshape(-1),
                       return_inverse=True)
    inv = inv.reshape(-1)
    acc = np.stack([np.bincount(inv, tc.reshape(-1, 3)[:, c], minlength=inv.max() + 1) for c in range(3)], axis=1)
    t = acc[inv].reshape(F, 3, 3)
    t = t - np.sum(t * n, axis=2, keepdims=True) * n
    t = meshprep.normalize_or_zero(t.reshape(-1, 3)).reshape(F, 3, 3)
    missing = ~t.any(axis=2)
    if missing.any():
        t[missing] = _any_perpendicular(n[missing])
    return np.concatenate([t, wc[..., None]], axis=2)


def _any_perpendicular(n):
    a = np.where(np.abs(n[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    return meshprep.normalize_or_zero(np.cross(n, a))


def tangent_frames(corner_tangent, corner_normal, face, bary):
    """The frame Blender's Normal Map node builds at samples ``(face, bary)``: ``T (N, 3)`` the
    interpolated (not renormalised) corner tangent, ``B = w · N × T`` and ``N (N, 3)`` the
    interpolated, renormalised corner normal; returned as ``(N, 3, 3)`` with columns T, B, N."""
    t = interpolate(corner_tangent[..., :3], face, bary)
    w = np.where(corner_tangent[face, 0, 3] < 0, -1.0, 1.0)
    nrm = meshprep.normalize_or_zero(interpolate(corner_normal, face, bary))
    b = w[:, None] * np.cross(nrm, t)
    return np.stack([t, b, nrm], axis=2)


def tangent_space(world_dirs, frames) -> np.ndarray:
    """Tangent-space unit vectors ``(N, ..., 3)`` that Blender's Normal Map node
    (``normalize(x T + y B + z N)``) decodes to the unit ``world_dirs (N, ..., 3)``: the
    solution of ``[T B N] x = s``, normalised. Where the frame is singular the orthonormal
    frame around N (or +Z) is used."""
    s = np.asarray(world_dirs, dtype=np.float64)
    M = np.asarray(frames, dtype=np.float64)
    c0, c1, c2 = M[..., 0], M[..., 1], M[..., 2]
    # inverse by the adjugate: rows of M⁻¹ are (c1×c2, c2×c0, c0×c1) / det
    r0, r1, r2 = np.cross(c1, c2), np.cross(c2, c0), np.cross(c0, c1)
    det = np.einsum("ij,ij->i", c0, r0)
    scale = np.linalg.norm(c0, axis=1) * np.linalg.norm(c1, axis=1) * np.linalg.norm(c2, axis=1)
    bad = ~(np.abs(det) > 1e-9 * np.maximum(scale, 1e-300))
    if bad.any():
        nb = c2[bad]
        nb = np.where(np.linalg.norm(nb, axis=1, keepdims=True) > 0, nb, [0.0, 0.0, 1.0])
        nb = meshprep.normalize_or_zero(nb)
        tb = _any_perpendicular(nb)
        bb = np.cross(nb, tb)
        c0, c1, c2 = c0.copy(), c1.copy(), c2.copy()
        c0[bad], c1[bad], c2[bad] = tb, bb, nb
        r0, r1, r2 = np.cross(c1, c2), np.cross(c2, c0), np.cross(c0, c1)
        det = np.einsum("ij,ij->i", c0, r0)
    inv = np.stack([r0, r1, r2], axis=1) / det[:, None, None]  # (N, 3, 3)
    shp = s.shape
    x = np.einsum("nij,nkj->nki", inv, s.reshape(shp[0], -1, 3))
    return meshprep.normalize_or_zero(x.reshape(-1, 3)).reshape(shp)


def decode_tangent_space(tangent_dirs, frames) -> np.ndarray:
    """Blender's Normal Map node: ``normalize(x T + y B + z N)`` for tangent-space vectors
    ``(N, ..., 3)`` and frames ``(N, 3, 3)`` (columns T, B, N) — the inverse of :func:`tangent_space`."""
    x = np.asarray(tangent_dirs, dtype=np.float64)
    M = np.asarray(frames, dtype=np.float64)
    shp = x.shape
    w = np.einsum("nij,nkj->nki", M, x.reshape(shp[0], -1, 3))
    return meshprep.normalize_or_zero(w.reshape(-1, 3)).reshape(shp)


def encode_normal_rgb(tangent_dirs) -> np.ndarray:
    """OpenGL-convention normal-map colour (+Y = +v, like Blender's Normal Map node):
    ``0.5 · x + 0.5``."""
    return (0.5 * np.asarray(tangent_dirs, dtype=np.float64) + 0.5).astype(np.float32)


def decode_normal_rgb(rgb) -> np.ndarray:
    """Inverse of :func:`encode_normal_rgb`: ``2 · c − 1``."""
    return 2.0 * np.asarray(rgb, dtype=np.float64) - 1.0
