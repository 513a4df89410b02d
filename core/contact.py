"""Ray origins for points that touch another surface (a box standing on a floor).

The ray set-up (:meth:`core.scene.PreparedScene.hemisphere_rays`) starts every ray of a point
``p`` with normal ``n`` at ``o = p + eps·n``. That fails where ``p`` lies on *another* surface:

- a floor vertex on a wall's foot line: ``o`` lies in the wall's plane, so rays hit the wall at
  t = 0 in every direction (Embree counts t = 0 hits, the numpy tracer does not: the backends
  disagree, and with Embree the vertex bakes black);
- a box vertex on the floor whose smooth normal points down into the floor: ``o`` lies below the
  floor, so half of its rays escape under it and see the lower half of the environment.

The rule (``docs/conventions.md``, "Ray origins"): **a point that touches another surface starts
its rays on that surface's front side**. "Another" means another connected component (another
mesh, or a separate part of one mesh: a box merged into its floor's mesh); contact within one
connected surface (a limb touching its own body) is not looked for. A surface "touches" ``p``
when ``p`` lies within ``CONTACT_PLANE × eps`` of its plane; it needs fixing when ``o`` is
behind it or less than ``CONTACT_CLEARANCE × eps`` in front of it. Nothing else moves: an
origin with no such surface within reach is exactly ``p + eps·n``, bit for bit.

Which points are looked at: only those within ``CONTACT_REACH × eps_max`` of the bounding box
of a triangle of another component (:class:`NearGrid`, built once per scene: connected
components, a grid over the triangles that come near another component, a box test per
point). A scene that is one connected surface (the benchmark's bunny) or whose objects stand
apart needs no probes at all; a box on a floor, only the points along its foot.

How, per such point (vectorised; the second and third steps only for the few that touch):

1. Three short closest-hit probes from ``o``, 45° between ``−n`` and three tangents 120°
   apart in the point's frame, each started ``CONTACT_BACKUP × eps`` behind ``o`` so that a
   surface through ``o`` is met at t > 0 by both ray backends. A probe is judged by the plane
   of the triangle it hits (the signed distances of ``o`` and ``p`` from it), not by ``t``.
   Aiming at the point's own side reaches a surface pressed against it (whose plane is the
   point's own tangent plane) next to ``p`` rather than at ``p``, where it meets the point's
   own faces and which triangle a ray reports is arbitrary; a wall through ``o`` is crossed
   at once. The probes reach ``3 (|o − p| + CONTACT_PLANE × eps)``: a plane within
   ``CONTACT_PLANE × eps`` of ``p`` is at most ``|o − p| + CONTACT_PLANE × eps`` from ``o``,
   and for the contacts above one probe meets it at a slope of at least 0.35.
2. Touching points get candidate origins ``p + k·eps·a``, ``a`` = unit ``n + Σ m_j`` over the
   non-empty subsets of the (up to three) distinct front normals ``m_j`` of the surfaces they
   touch, largest subsets first; ``k ∈ [1, 4]`` keeps the origin ``2 × CONTACT_CLEARANCE × eps``
   in front of its own plane and of each surface of the subset.
3. The probes are repeated from every candidate; the first candidate from which the fewest
   probes find a surface to fix wins, if they are fewer than from ``p + eps·n`` (one probe
   aimed exactly at the contact line may still report the pressed face there). A subset whose
   ``|n + Σ m_j|`` is below ``CONTACT_ENCLOSED`` (a face pressed flat onto another, such as a
   box's bottom on the floor, or the rim of a plate lying on it) has no free side: when no
   candidate wins, such a point starts its rays just in front of the surface it is pressed
   against, so they are all blocked (its transfer is zero, as for any enclosed point).
   Otherwise the point keeps ``p + eps·n``.

Moving the origin *along the normal side of the contact* rather than along each ray keeps the
concave-crease guarantee (a grazing ray never starts beyond the adjacent wall), and a point that
touches nothing is untouched, so thin plates and closed boxes behave exactly as before.
Coincident faces (a face pressed onto another) cannot be told apart by a ray — which of two
triangles at the same distance is reported is arbitrary — so only surfaces that the probes see
are handled; a pressed face is hidden from view either way.
"""
from __future__ import annotations

import numpy as np

from . import tolerances

# Non-empty subsets of up to three contact normals, largest first.
_SUBSETS = np.array([[1, 1, 1], [1, 1, 0], [1, 0, 1], [0, 1, 1], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=bool)
_MAX_CONTACTS = 3
_SAME_PLANE = 0.999  # two contact normals with a larger dot product are one surface orientation
_MAX_STRETCH = 4.0   # candidate origins are at most this × eps from the point
_REACH = 3.0  # probe reach as a multiple of the farthest contact plane's distance (step 1)
_TRIPOD = np.array([[np.cos(a), np.sin(a)] for a in (0.0, 2.0 * np.pi / 3.0, 4.0 * np.pi / 3.0)])
_TRIPOD_T = np.ascontiguousarray(_TRIPOD.T, dtype=np.float32)      # (2, 3)


def probe_dirs(normals: np.ndarray, frames_R: np.ndarray) -> np.ndarray:
    """``(P, 3, 3)`` unit probe directions: ``(−n + t_k)/√2`` for three tangents ``t_k`` 120°
    apart in each point's frame (``frames_R``, whose third column is ``n``)."""
    R = np.asarray(frames_R, dtype=np.float32)
    # (P, 3, 3), columns t_k; two multiply-adds in a fixed order (a matmul's BLAS rounding
    # differs between CPUs, and these probes decide where rays start).
    t = R[:, :, 0:1] * _TRIPOD_T[0][None, None, :] + R[:, :, 1:2] * _TRIPOD_T[1][None, None, :]
    return (t.transpose(0, 2, 1) - np.asarray(normals, dtype=np.float32)[:, None, :]) * np.float32(np.sqrt(0.5))


def _probe(engine, face_normals, p, o, eps, d, dist=None):
    """Which probes from origins ``o`` find a surface that must be fixed.

    face_normals : the scene's (F, 3); p, o : (Q, 3) float32 points and origins (tracer frame);
    eps : (Q,) float32 offsets; d : (Q, K, 3) float32 unit directions; dist : (Q,) ``|o − p|``
    if known (``eps`` for ``o = p + eps·n``). Returns
    ``fix (Q, K) bool`` and the hit surfaces' unit front normals ``m (Q, K, 3)`` (zero where
    nothing needs fixing). float32 is enough: the thresholds are ≥ 0.25 eps and eps is at least
    30 float32 steps of the tracer frame (``RAY_OFFSET_SCENE``).
    """
    Q, K = d.shape[:2]
    tau = np.float32(tolerances.CONTACT_BACKUP) * eps
    if dist is None:
        dist = np.linalg.norm(o - p, axis=1)
    reach = np.float32(_REACH) * (dist + np.float32(tolerances.CONTACT_PLANE) * eps)
    start = (o[:, None, :] - d * tau[:, None, None]).reshape(-1, 3)
    prim = engine.closest_prim(start, d.reshape(-1, 3), tfar=np.repeat(tau + reach, K), local=True)
    fix = np.zeros(Q * K, dtype=bool)
    m = np.zeros((Q * K, 3), dtype=np.float32)
    i = np.flatnonzero(prim >= 0)
    if len(i):
        fn = face_normals[prim[i]]
        mi = fn / np.linalg.norm(fn, axis=1, keepdims=True)       # unit front normals
        v0 = engine.local_triangles(prim[i])[:, 0]                # a corner: on the plane
        q = i // K
        s_o = np.einsum("ij,ij->i", o[q] - v0, mi)  # origin's signed distance from the plane (front > 0)
        s_p = np.einsum("ij,ij->i", p[q] - v0, mi)  # the point's
        e = eps[q]
        f = (np.abs(s_p) <= np.float32(tolerances.CONTACT_PLANE) * e) & (s_o < np.float32(tolerances.CONTACT_CLEARANCE) * e)
        fix[i] = f
        m[i[f]] = mi[f]
    return fix.reshape(Q, K), m.reshape(Q, K, 3)


def components(nverts: int, faces: np.ndarray) -> np.ndarray:
    """``(V,) int32`` connected-component label of every vertex (the smallest vertex id of its
    component; a vertex on no face is its own). Union-find in numpy: hook roots onto smaller
    roots across every edge, then jump pointers until flat, until no edge crosses two roots."""
    # intp labels and np.take: the gathers run 1.5x faster than int32 fancy indexing (the
    # bake asks this once per scene, on the first chunk, while the other threads wait).
    parent = np.arange(nverts, dtype=np.intp)
    f = np.asarray(faces, dtype=np.intp)
    a = np.concatenate([f[:, 0], f[:, 1]])  # edges 0-1 and 1-2 join all three corners
    b = np.concatenate([f[:, 1], f[:, 2]])
    while len(a):
        ra, rb = np.take(parent, a), np.take(parent, b)
        cross = np.flatnonzero(ra != rb)
        if len(cross) == 0:
            break
        a, b, ra, rb = np.take(a, cross), np.take(b, cross), np.take(ra, cross), np.take(rb, cross)
        parent[np.maximum(ra, rb)] = np.minimum(ra, rb)  # parents only decrease: a forest
        while True:
            pp = np.take(parent, parent)
            if np.array_equal(pp, parent):
                break
            parent = pp
    return parent.astype(np.int32)


class NearGrid:
    """Which points could touch another surface: those within ``reach`` of the bounding box of
    a triangle of another connected component. Everything else touches at most its own
    connected surface, so its origin is ``p + eps·n`` without probing.

    Broad phase: the triangles whose boxes (padded by ``reach``) meet the bounding box of
    another component; grid cells ``max(scene / GRID_CELLS, CELL_TRIANGLES × median triangle
    size)`` wide; the cells that such triangles of two or more components overlap are kept,
    sorted by key, with their triangles. Narrow phase
    (:meth:`near`): a point in such a cell is near when the padded boxes that contain it belong
    to two or more components (its own faces always contain it). :meth:`build` returns ``None``
    when no two components come near each other (one connected surface, or separate objects
    apart): no point needs probes.
    """

    GRID_CELLS = 256
    CELL_TRIANGLES = 1.5
    MAX_BOX_TEST = 64  # up to this many components, triangles are first tested against their boxes

    def __init__(self, origin, size, shape, keys, start, tris, lo, hi, comp):
        self.origin, self.size, self.shape = origin, size, shape
        self.keys, self.start, self.tris = keys, start, tris  # flagged cells: tris[start[i]:start[i+1]]
        self.lo, self.hi, self.comp = lo, hi, comp              # padded boxes and component per triangle

    @classmethod
    def build(cls, engine, faces, nverts, reach):
        comp = components(nverts, faces)[np.asarray(faces)[:, 0]]  # (F,) component of each face
        if np.all(comp == comp[0]):
            return None
        tri = engine.local_triangles(np.arange(len(faces)))            # (F, 3, 3) float32
        pad = np.float32(reach + 1e-6)  # + float32 rounding of the cell arithmetic (unit-diagonal frame)
        lo = np.minimum(np.minimum(tri[:, 0], tri[:, 1]), tri[:, 2]) - pad
        hi = np.maximum(np.maximum(tri[:, 0], tri[:, 1]), tri[:, 2]) + pad
        origin = lo.min(axis=0).astype(np.float64)
        extent = float((hi.max(axis=0) - origin).max())
        sample = slice(None, None, max(1, len(faces) // 4096))        # a median needs no more
        size = max(extent / cls.GRID_CELLS, cls.CELL_TRIANGLES * float(np.median((hi[sample] - lo[sample]).max(axis=1))))
        shape = tuple(int(x) + 1 for x in np.floor((hi.max(axis=0) - origin) / size).astype(np.int64))
        # Only triangles whose box meets another component's bounding box can be near it.
        labels, ci = np.unique(comp, return_inverse=True)
        keep = np.arange(len(faces))
        if len(labels) <= cls.MAX_BOX_TEST:
            # faces of a component mostly come in runs: reduce each run, then the few runs
            run = np.flatnonzero(np.r_[True, ci[1:] != ci[:-1]])
            clo = np.full((len(labels), 3), np.inf, dtype=np.float32)
            chi = np.full((len(labels), 3), -np.inf, dtype=np.float32)
            np.minimum.at(clo, ci[run], np.minimum.reduceat(lo, run, axis=0))
            np.maximum.at(chi, ci[run], np.maximum.reduceat(hi, run, axis=0))
            meets = np.zeros(len(faces), dtype=bool)
            for c in range(len(labels)):
                meets |= (ci != c) & np.all(lo <= chi[c], axis=1) & np.all(hi >= clo[c], axis=1)
            keep = np.flatnonzero(meets)
            if len(keep) == 0:  # no two components come near each other
                return None
        ilo = np.floor((lo[keep] - origin) / size).astype(np.int64)
        ihi = np.floor((hi[keep] - origin) / size).astype(np.int64)
        ext = ihi - ilo + 1
        count = ext[:, 0] * ext[:, 1] * ext[:, 2]                      # cells per triangle
        t = np.repeat(np.arange(len(keep)), count)
        k = np.arange(int(count.sum())) - np.repeat(np.cumsum(count) - count, count)
        e = ext[t]
        keys = np.ravel_multi_index((ilo[t, 0] + k % e[:, 0], ilo[t, 1] + (k // e[:, 0]) % e[:, 1],
                                     ilo[t, 2] + k // (e[:, 0] * e[:, 1])), shape)
        order = np.argsort(keys, kind="stable")
        keys, t = keys[order], keep[t[order]]
        first = np.flatnonzero(np.r_[True, keys[1:] != keys[:-1]])
        c = comp[t]
        mixed = np.minimum.reduceat(c, first) != np.maximum.reduceat(c, first)
        ends = np.r_[first[1:], len(keys)]
        sel_start, sel_end = first[mixed], ends[mixed]
        n = sel_end - sel_start
        take = np.repeat(sel_start, n) + (np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n))
        return cls(origin, size, shape, keys[sel_start], np.r_[0, np.cumsum(n)], t[take], lo, hi, comp)

    def near(self, points) -> np.ndarray:
        """``(P,) bool``: the point is within reach of triangles of two components."""
        p = np.asarray(points, dtype=np.float32)
        idx = np.floor((p.astype(np.float64) - self.origin) / self.size).astype(np.int64)
        out = np.zeros(len(idx), dtype=bool)
        inside = np.flatnonzero(np.all((idx >= 0) & (idx < self.shape), axis=1))
        if len(inside) == 0 or len(self.keys) == 0:
            return out
        key = np.ravel_multi_index(tuple(idx[inside].T), self.shape)
        pos = np.minimum(np.searchsorted(self.keys, key), len(self.keys) - 1)
        hit = self.keys[pos] == key
        cand, cell = inside[hit], pos[hit]
        if len(cand) == 0:
            return out
        n = self.start[cell + 1] - self.start[cell]                    # triangles in each cell
        row = np.repeat(np.arange(len(cand)), n)
        tri = self.tris[np.repeat(self.start[cell], n) + (np.arange(int(n.sum())) - np.repeat(np.cumsum(n) - n, n))]
        q = p[cand[row]]
        inbox = np.all((q >= self.lo[tri]) & (q <= self.hi[tri]), axis=1)
        row, c = row[inbox], self.comp[tri[inbox]]
        if len(row) == 0:
            return out
        cmin = np.full(len(cand), np.iinfo(np.int32).max)
        cmax = np.full(len(cand), -1)
        np.minimum.at(cmin, row, c)
        np.maximum.at(cmax, row, c)
        out[cand] = (cmax >= 0) & (cmin != cmax)
        return out


def _distinct(fix, m):
    """Up to three distinct contact normals per point: ``(Q, 3, 3)`` and their mask ``(Q, 3)``."""
    Q, K = fix.shape
    keep = fix.copy()
    for k in range(1, K):
        same = (np.einsum("qjc,qc->qj", m[:, :k], m[:, k]) > _SAME_PLANE) & keep[:, :k]
        keep[:, k] &= ~same.any(axis=1)
    rank = np.cumsum(keep, axis=1) - 1
    out = np.zeros((Q, _MAX_CONTACTS, 3))
    valid = np.zeros((Q, _MAX_CONTACTS), dtype=bool)
    qi, ki = np.nonzero(keep & (rank < _MAX_CONTACTS))
    out[qi, rank[qi, ki]] = m[qi, ki]
    valid[qi, rank[qi, ki]] = True
    return out, valid


def contact_origins(engine, face_normals, positions_local, normals, eps_local, frames_R, origins):
    """Ray origins ``(P, 3) float32`` (tracer frame) with the contact rule applied.

    face_normals : the scene's (F, 3) (front side); positions_local, normals, eps_local, frames_R :
    the arguments of :meth:`core.scene.PreparedScene.hemisphere_rays`; origins : ``p + eps·n``
    as it computes them (returned unchanged, bit for bit, for every point that touches nothing).
    """
    P = len(origins)
    if P == 0:
        return origins
    p32 = np.asarray(positions_local, dtype=np.float32)
    e32 = np.asarray(eps_local, dtype=np.float32)
    d = probe_dirs(normals, frames_R)
    fix, m = _probe(engine, face_normals, p32, np.asarray(origins, dtype=np.float32), e32, d, dist=e32)
    touch = np.flatnonzero(fix.any(axis=1))
    if len(touch) == 0:
        return origins
    out = np.array(origins, dtype=np.float32, copy=True)
    # The few touching points, in float64: pt, nt, et (T, ...) and their probe directions dt.
    pt = p32[touch].astype(np.float64)
    nt = np.asarray(normals, dtype=np.float64)[touch]
    et = e32[touch].astype(np.float64)
    dt = d[touch]
    mc, valid = _distinct(fix[touch], m[touch].astype(np.float64))
    # Candidates: (T, 7) subsets of the contact normals.
    usable = ~(_SUBSETS[None] & ~valid[:, None, :]).any(axis=2)      # every member present
    a = nt[:, None, :] + np.einsum("sj,tjc->tsc", _SUBSETS.astype(np.float64), mc)
    length = np.linalg.norm(a, axis=2)
    enclosed = usable & (length < tolerances.CONTACT_ENCLOSED)
    usable &= ~enclosed
    a = a / np.maximum(length, 1e-300)[..., None]
    # Clearance of the candidate direction from its own plane and from each chosen surface.
    cos_m = np.einsum("tsc,tjc->tsj", a, mc)
    cos_m = np.where(_SUBSETS[None] & valid[:, None, :], cos_m, np.inf).min(axis=2)
    clear = np.minimum(np.einsum("tsc,tc->ts", a, nt), cos_m)
    usable &= clear > 0
    stretch = np.clip(2.0 * tolerances.CONTACT_CLEARANCE / np.where(clear > 0, clear, 1.0), 1.0, _MAX_STRETCH)
    cand = pt[:, None, :] + a * (stretch * et[:, None])[..., None]    # (T, 7, 3)
    # Judge every candidate by how many probes still find a surface to fix; take the first
    # with the fewest, if that is fewer than from p + eps·n. (A probe aimed exactly at the
    # contact line, where the two surfaces and a pressed face meet, may report any of them.)
    ti, si = np.nonzero(usable)
    flags = np.full(usable.shape, len(_TRIPOD) + 1)
    if len(ti):
        cfix, _ = _probe(engine, face_normals, p32[touch][ti], cand[ti, si].astype(np.float32), e32[touch][ti], dt[ti])
        flags[ti, si] = cfix.sum(axis=1)
    best = np.argmin(flags, axis=1)                                      # first of the fewest
    has = flags[np.arange(len(best)), best] < fix[touch].sum(axis=1)
    out[touch[has]] = cand[np.flatnonzero(has), best[has]].astype(np.float32)
    # No better candidate but pressed flat onto a surface: start just in front of that surface
    # (the contact normal most opposed to n), so every ray is blocked by it.
    pressed = ~has & enclosed.any(axis=1)
    if pressed.any():
        r = np.flatnonzero(pressed)
        opp = np.where(valid[r], np.einsum("tjc,tc->tj", mc[r], nt[r]), np.inf).argmin(axis=1)
        out[touch[r]] = (pt[r] + mc[r, opp] * et[r, None]).astype(np.float32)
    return out
