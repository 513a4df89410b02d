"""Spatially coherent LDPRT lobes: neighbours carry lobes that interpolate.

The preview interpolates each lobe's axis and coefficients across a triangle (or a bilinear
texel lookup blends four texels); that interpolates the *function* only if the corners' lobes
belong together. An independent per-vertex fit (:func:`core.ldprt.fit` without a graph) does
not see its neighbours: the sign convention ``(s, z_l) ~ (−s, (−1)^l z_l)`` may differ between
neighbours (their interpolated axis then passes near zero), the lobes may come in another
order, or the function may be split differently. Given the mesh graph, :func:`cohere`:

1. **Sign (and order) by traversal** (:func:`align`). Breadth-first over the graph from one
   seed per connected part (its lowest-index vertex, which keeps the per-vertex sign rule),
   each vertex flips each lobe to the sign whose axis agrees with its already-visited
   neighbours' energy-weighted axes (``s·r ≥ 0``); it takes another lobe order only where
   that cuts the SH distance of corresponding lobes to those neighbours below ``REORDER``
   of the fit's own (greedy, strongest-first) order. A lobe without energy (the zero lobe of
   a vertex that K−1 lobes already fit) takes the neighbours' axis. The traversal only
   relabels (every vertex keeps its function); the mesh takes it if it lowers the summed
   squared relative centroid error of all triangles (it mends whole regions of flipped signs,
   which no vertex-by-vertex move can), and offers the other labelling to every vertex as a
   candidate of step 2 (measured: imposed, it helps the cow and hurts Spot and texel maps).
2. **Warm starts from the neighbours** (:class:`Smoother`, ``SWEEPS`` sweeps). The corners
   of triangles whose centroid error (below) exceeds their corners' fit error by ``TRIGGER``
   are refitted, one independent set of the graph (:func:`colour_classes`) at a time, so each
   vertex is judged against fixed neighbours. Candidates: the vertex's own lobes with the
   signs/order that match its current neighbours, the other labelling of step 1, the
   neighbours' energy-weighted mean axes ``r_k`` with least-squares coefficients, and the
   variable-projection Levenberg–Marquardt of :mod:`core.ldprt` started *at* ``r_k`` with the
   smoothness term ``SMOOTHNESS ‖t‖² Σ_k w_k ‖s_k − r_k‖²`` (``w_k`` the lobe's energy share).
3. **Acceptance and tolerance.** A candidate replaces the vertex's lobes only if it lowers
   the sum over the vertex's triangles of their squared relative centroid error, raises
   none of them above the current worst, keeps the lobes' energy below ``ENERGY_LIMIT`` × the
   transfer's (no cancelling lobes), and keeps the vertex's relative L2 fit error within
   ``TOLERANCE`` (absolute: 0.3 % of its transfer) of its independent optimum.

Band 0 is the same for every axis, so how it is split between lobes does not matter: it
interpolates exactly whatever the lobes do.

The figure of merit, :func:`triangle_coherence`: per triangle, the relative L2 error (over the
sphere) of the *interpolated lobes* at the centroid — axes averaged and normalised,
coefficients averaged, as the preview's rasteriser and Normal Map node do — against the
interpolated transfer (which is what the PRT preview shows). With ``light``, the same for the
exit radiance. Texels: :func:`grid_edges` / :func:`grid_faces` make the graph and the
triangles of a texel grid.
"""
from __future__ import annotations

import itertools
import math

import numpy as np

from . import relight, zh_lobes

TOLERANCE = 0.003
SMOOTHNESS = 0.05
SWEEPS = 1
SWEEP_ITERATIONS = 3  # LM iterations of the warm-started candidate (0: no LM candidate; measured: texel maps and Spot lose a third of the gain)
REORDER = 0.5  # a lobe permutation must cut the lobe distance to the neighbours below this fraction
TRIGGER = 0.03  # a triangle whose centroid error exceeds its corners' fit error by this much gets its corners refitted (0.01 measured no better, 2x slower)
ENERGY_LIMIT = 1.25  # lobe energies (bands >= 1) summed, relative to the transfer's: a refit may not exceed it


# ---------------------------------------------------------------- graphs
def edges_from_faces(faces, count: int) -> np.ndarray:
    """Unique undirected edges (E, 2) int64 of triangles (F, 3) over ``count`` vertices."""
    f = np.asarray(faces, dtype=np.int64)
    if f.size == 0:
        return np.zeros((0, 2), np.int64)
    if f.ndim != 2 or f.shape[1] < 2:
        raise ValueError(f"faces must have shape (F, 3), got {f.shape}")
    if f.min() < 0 or f.max() >= count:
        raise ValueError(f"faces index vertices outside 0..{count - 1}")
    k = f.shape[1]
    e = np.concatenate([f[:, [i, (i + 1) % k]] for i in range(k)])
    e = np.sort(e, axis=1)
    e = e[e[:, 0] != e[:, 1]]
    return np.unique(e, axis=0)


def grid_edges(rows, width: int, height: int) -> np.ndarray:
    """Edges (E, 2) between 4-neighbouring texels of an image: ``rows`` are the flat texel
    indices (y · width + x) of the fitted texels, the edges index into ``rows``. Texture-space
    neighbours are what a bilinear lookup blends (across UV-island borders too)."""
    rows = np.asarray(rows, dtype=np.int64)
    where = np.full(width * height, -1, np.int64)
    where[rows] = np.arange(len(rows))
    x, y = rows % width, rows // width
    out = []
    for dx, dy in ((1, 0), (0, 1)):
        ok = (x + dx < width) & (y + dy < height)
        j = np.where(ok, where[np.where(ok, rows + dx + dy * width, 0)], -1)
        keep = j >= 0
        out.append(np.stack([np.arange(len(rows))[keep], j[keep]], 1))
    return np.concatenate(out) if out else np.zeros((0, 2), np.int64)


def grid_faces(rows, width: int, height: int) -> np.ndarray:
    """Triangles (F, 3) over the fitted texels ``rows`` (flat indices y · width + x; the
    triangles index into ``rows``): each 2×2 block of fitted texels gives two, a block with
    three fitted texels one — what the coherence pass checks a bilinear lookup against."""
    rows = np.asarray(rows, dtype=np.int64)
    where = np.full(width * height + 1, -1, np.int64)
    where[rows] = np.arange(len(rows))
    x, y = rows % width, rows // width
    ok = (x + 1 < width) & (y + 1 < height)
    r = rows[ok]
    a, b, c, d = where[r], where[r + 1], where[r + width], where[r + width + 1]  # (x,y) (x+1,y) (x,y+1) (x+1,y+1)
    out = []
    for tri in ((a, b, d), (a, d, c), (a, b, c), (b, d, c)):
        out.append(np.stack(tri, 1))
    full = (a >= 0) & (b >= 0) & (c >= 0) & (d >= 0)
    t1, t2, t3, t4 = out
    pick = [t1[full], t2[full]]
    # three of four: the one triangle they span
    three = ~full & ((a >= 0).astype(int) + (b >= 0) + (c >= 0) + (d >= 0) == 3)
    for tri in (t1, t2, t3, t4):
        pick.append(tri[three & (tri >= 0).all(axis=1)])
    f = np.concatenate(pick) if pick else np.zeros((0, 3), np.int64)
    return f


class Graph:
    """CSR adjacency of an undirected graph over ``count`` nodes."""

    def __init__(self, edges, count: int):
        e = np.asarray(edges, dtype=np.int64).reshape(-1, 2)
        if len(e) and (e.min() < 0 or e.max() >= count):
            raise ValueError(f"edges index nodes outside 0..{count - 1}")
        u = np.concatenate([e[:, 0], e[:, 1]])
        w = np.concatenate([e[:, 1], e[:, 0]])
        o = np.lexsort((w, u))
        self.src, self.nbr = u[o], w[o]
        self.indptr = np.concatenate([[0], np.cumsum(np.bincount(self.src, minlength=count))])
        self.count = count

    def components(self) -> np.ndarray:
        """Per node the lowest node index of its connected part (min-label propagation with
        pointer jumping: a few dozen vectorised sweeps even on long meshes)."""
        label = np.arange(self.count)
        if len(self.nbr) == 0:
            return label
        deg = np.diff(self.indptr)
        has = deg > 0
        starts = self.indptr[:-1][has]
        while True:
            m = label.copy()
            m[has] = np.minimum(m[has], np.minimum.reduceat(label[self.nbr], starts))
            # hook each label's root to the smallest label seen at any of its members
            np.minimum.at(m, label, m)
            while True:  # shortcut: follow labels to their roots
                nxt = m[m]
                if np.array_equal(nxt, m):
                    break
                m = nxt
            if np.array_equal(m, label):
                return label
            label = m

    def layers(self):
        """Breadth-first layers (list of node arrays) from every part's lowest-index node at once."""
        comp = self.components()
        visited = np.zeros(self.count, bool)
        frontier = np.flatnonzero(comp == np.arange(self.count))
        out = []
        while len(frontier):
            visited[frontier] = True
            out.append(frontier)
            a, b = self.indptr[frontier], self.indptr[frontier + 1]
            cnt = b - a
            if cnt.sum() == 0:
                break
            idx = np.repeat(a - np.concatenate([[0], np.cumsum(cnt)[:-1]]), cnt) + np.arange(cnt.sum())
            cand = np.unique(self.nbr[idx])
            frontier = cand[~visited[cand]]
        return out


# ---------------------------------------------------------------- lobes
def _energy(G, order):
    """Per lobe the SH energy ‖c_l z_l Y_l(s)‖² over bands ≥ 1: Σ_lc G_lc² (2l+1)/4π (V, K)."""
    w = np.array([(2 * l + 1) / (4.0 * math.pi) for l in range(order)])
    w[0] = 0.0
    return np.einsum("vklc,l->vk", G * G, w)


_PARITY: dict = {}


def _flip(s, G, mask):
    """(s, G_l) → (−s, (−1)^l G_l) where ``mask`` (V, K)."""
    n = G.shape[2]
    if n not in _PARITY:
        _PARITY[n] = np.where(np.arange(n) % 2 == 1, -1.0, 1.0)
    s = np.where(mask[..., None], -s, s)
    G = np.where(mask[:, :, None, None], G * _PARITY[n][None, None, :, None], G)
    return s, G


def _sum_by(owner, values, n):
    """Sum of ``values`` (m, ...) per ``owner`` (m,) into (n, ...) (bincount per component:
    much faster than ``np.add.at``)."""
    flat = values.reshape(len(values), -1)
    out = np.stack([np.bincount(owner, flat[:, j], minlength=n) for j in range(flat.shape[1])], 1)
    return out.reshape((n,) + values.shape[1:])


def _neighbour_axes(graph, s, E, rows):
    """Energy-weighted sum (len(rows), K, 3) of the neighbours' axes, each lobe k's neighbours
    sign-aligned to the node's own axis k."""
    a, b = graph.indptr[rows], graph.indptr[rows + 1]
    cnt = b - a
    total = int(cnt.sum())
    R = np.zeros((len(rows), s.shape[1], 3))
    if total == 0:
        return R
    owner = np.repeat(np.arange(len(rows)), cnt)
    idx = np.repeat(a - np.concatenate([[0], np.cumsum(cnt)[:-1]]), cnt) + np.arange(total)
    w = graph.nbr[idx]
    sw = s[w]
    dots = np.einsum("eki,eki->ek", sw, s[rows][owner])
    contrib = sw * (np.sqrt(E[w]) * np.where(dots < 0, -1.0, 1.0))[..., None]
    return _sum_by(owner, contrib, len(rows))


def _lobe_distance(s1, G1, s2, G2, order):
    """Squared SH distance (...,) between lobes (s1, G1) and (s2, G2) (bands ≥ 1; the same
    for either sign convention of a lobe): Σ_l (2l+1)/4π (|G1_l|² + |G2_l|² − 2 G1_l·G2_l P_l(s1·s2))."""
    x = np.clip(np.einsum("...i,...i->...", s1, s2), -1.0, 1.0)
    out = np.zeros(x.shape)
    p_prev, p = np.ones_like(x), x
    for l in range(1, order):
        if l >= 2:
            p_prev, p = p, ((2 * l - 1) * x * p - (l - 1) * p_prev) / l
        g1, g2 = G1[..., l, :], G2[..., l, :]
        out += (2 * l + 1) / (4.0 * math.pi) * ((g1 * g1).sum(-1) + (g2 * g2).sum(-1) - 2.0 * (g1 * g2).sum(-1) * p)
    return out


def _match(own_s, own_G, own_E, R, perms, owner=None, nb_s=None, nb_G=None, order=None):
    """Lobe permutation and sign of each node's lobes (n, K, ...) that best matches its
    neighbours: the permutation minimising the summed SH distance of corresponding lobes to
    the neighbours' (``owner`` index per neighbour pair, their lobes ``nb_s, nb_G``), the sign
    agreeing with the energy-weighted neighbour axes ``R`` (n, K, 3)."""
    n, K = own_s.shape[:2]
    if K > 1:
        # pairwise lobe distances own i vs neighbour k, summed over each node's neighbours
        D = _lobe_distance(own_s[owner][:, :, None], own_G[owner][:, :, None], nb_s[:, None], nb_G[:, None], order)
        Dn = np.stack([np.bincount(owner, D[:, i, k], minlength=n) for i in range(K) for k in range(K)], 1)
        Dn = Dn.reshape(n, K, K)
        cost = Dn[:, perms, np.arange(K)].sum(axis=2)  # (n, P): Σ_k D[own perm[k], neighbour k]
        # another order only where it matches clearly better than the fit's own (greedy) order
        best = np.argmin(cost, axis=1)
        best = np.where(cost[np.arange(n), best] < REORDER * cost[:, 0], best, 0)
        p = perms[best]
    else:
        p = np.zeros((n, 1), np.int64)
    s_r = np.take_along_axis(own_s, p[..., None], 1)
    G_r = np.take_along_axis(own_G, p[..., None, None], 1)
    E_r = np.take_along_axis(own_E, p, 1)
    s_r, G_r = _flip(s_r, G_r, np.einsum("nki,nki->nk", s_r, R) < 0)
    Rn = np.linalg.norm(R, axis=2)
    empty = (E_r <= 0) & (Rn > 0)  # a lobe without energy: the neighbours' axis
    s_r = np.where(empty[..., None], R / np.where(Rn > 0, Rn, 1.0)[..., None], s_r)
    return s_r, G_r, E_r


def _pairs(graph, rows, mask=None):
    """(owner index into rows, neighbour node) of every edge from ``rows``; only neighbours
    where ``mask`` if given."""
    a, b = graph.indptr[rows], graph.indptr[rows + 1]
    cnt = b - a
    owner = np.repeat(np.arange(len(rows)), cnt)
    idx = np.repeat(a - np.concatenate([[0], np.cumsum(cnt)[:-1]]), cnt) + np.arange(int(cnt.sum()))
    w = graph.nbr[idx]
    if mask is not None:
        keep = mask[w]
        owner, w = owner[keep], w[keep]
    return owner, w


def align(graph, s, G, order, stop=None):
    """Step 1: lobe order and sign by one breadth-first traversal, in place (module docstring)."""
    V, K, _ = s.shape
    E = _energy(G, order)
    perms = np.array(list(itertools.permutations(range(K))))  # (P, K)
    done = np.zeros(V, bool)
    for layer in graph.layers():
        if stop is not None and stop():
            raise zh_lobes.Stopped()
        owner, w = _pairs(graph, layer, done)
        has = np.bincount(owner, minlength=len(layer)) > 0
        seeds, rest = layer[~has], layer[has]
        # seeds keep the fit's order (greedy: the strongest single lobe first) and sign rule
        if len(rest):
            owner, w = _pairs(graph, rest, done)
            R = _sum_by(owner, s[w] * np.sqrt(E[w])[..., None], len(rest))
            s_o, G_o, E_o = _match(s[rest], G[rest], E[rest], R, perms, owner, s[w], G[w], order)
            s[rest], G[rest], E[rest] = s_o, G_o, E_o
        done[layer] = True
    return s, G


def colour_classes(graph) -> list:
    """Independent sets covering the graph (no two nodes of a set are neighbours), by the
    Jones–Plassmann rule with deterministic priorities: the nodes of a set can be refitted
    together, each against fixed neighbours."""
    V = graph.count
    prio = (np.arange(V, dtype=np.uint64) * np.uint64(2654435761)) % np.uint64(4294967291)
    left = np.ones(V, bool)
    out = []
    owner = graph.src
    while left.any():
        p = np.where(left, prio.astype(np.float64), -1.0)
        nb = np.full(V, -1.0)
        if len(graph.nbr):
            np.maximum.at(nb, owner, np.where(left[graph.nbr], p[graph.nbr], -1.0))
        pick = left & (p > nb)
        out.append(np.flatnonzero(pick))
        left &= ~pick
    return out


def _corner_table(faces, V):
    """Per vertex its incident triangles as (owner index, triangle) pairs in CSR form."""
    f = np.asarray(faces, dtype=np.int64)
    v = f.reshape(-1)
    tri = np.repeat(np.arange(len(f)), 3)
    o = np.argsort(v, kind="stable")
    indptr = np.concatenate([[0], np.cumsum(np.bincount(v, minlength=V))])
    return indptr, tri[o]


def _centroid_sq_error(a_sum, g_sum, tbar, order):
    """Squared SH error (T,) of the lobes with summed corner axes ``a_sum`` (T, K, 3) and
    summed ``G`` (T, K, n, 3) (averaged: /3) against the interpolated transfer ``tbar``."""
    n = np.linalg.norm(a_sum, axis=-1, keepdims=True)
    a = a_sum / np.where(n > 1e-12, n, 1.0)
    Y = zh_lobes._basis(a, order)  # (T, K, n²)
    d = -tbar
    for l in range(order):
        sl = slice(l * l, (l + 1) * (l + 1))
        d[:, sl, :] += Y[:, :, sl].transpose(0, 2, 1) @ (g_sum[:, :, l, :] / 3.0)
    return np.einsum("tic,tic->t", d, d)


def _triangle_sq_error(s, G, faces, t, order, tris):
    """Squared SH error (len(tris),) of the centroid interpolation of triangles ``tris``."""
    f = faces[tris]
    return _centroid_sq_error(s[f].sum(axis=1), G[f].sum(axis=1), t[f].mean(axis=1), order)


class Smoother:
    """Steps 2–3 (module docstring) on the state ``s, G, err2`` (changed in place by
    :meth:`apply`). Per sweep: :meth:`flag`, then for every colour class its rows in chunks:
    :meth:`refit` (pure: reads the state, may run on worker threads — the rows of one class
    are never neighbours, so one chunk's writes are never another's inputs) and :meth:`apply`."""

    def __init__(self, graph, faces, t, s, G, err2, order, iterations=SWEEP_ITERATIONS, traverse=True):
        self.graph, self.t, self.s, self.G, self.err2, self.order = graph, t, s, G, err2, order
        self.faces = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
        self.iterations = iterations
        V = len(t)
        self.norm2 = np.einsum("vij,vij->v", t, t)
        self.band_norm2 = np.einsum("vij,vij->v", t[:, 1:], t[:, 1:])
        self.err_ind = np.sqrt(np.divide(err2, self.norm2, out=np.zeros(V), where=self.norm2 > 0))
        self.cptr, self.ctri = _corner_table(self.faces, V)
        self.classes = colour_classes(graph)
        self.perms = np.array(list(itertools.permutations(range(s.shape[1]))))
        self.tri_norm2 = np.einsum("tic,tic->t", *(2 * (t[self.faces].mean(axis=1),)))
        self.alt = None
        if traverse:
            # step 1's traversal: taken for the whole mesh where it lowers the summed squared
            # relative centroid error (it fixes whole regions of flipped signs, which no
            # vertex-by-vertex move can); the loser is offered to every vertex as a candidate
            # (measured: imposed, it helps the cow and hurts Spot and texel maps)
            alt = align(graph, s.copy(), G.copy(), order)
            if self._total(*alt) < self._total(s, G):
                self.alt = (s.copy(), G.copy())
                s[:], G[:] = alt
            else:
                self.alt = alt

    def _total(self, s, G):
        f = self.faces
        e = _triangle_sq_error(s, G, f, self.t, self.order, np.arange(len(f)))
        return float(np.divide(e, self.tri_norm2, out=np.zeros(len(f)), where=self.tri_norm2 > 0).sum())

    def flag(self) -> list:
        """Per colour class the rows to refit this sweep: corners of triangles whose centroid
        error exceeds their corners' fit error by ``TRIGGER`` (only those that have triangles)."""
        f, V = self.faces, len(self.t)
        rel = np.sqrt(np.divide(_triangle_sq_error(self.s, self.G, f, self.t, self.order, np.arange(len(f))),
                                self.tri_norm2, out=np.zeros(len(f)), where=self.tri_norm2 > 0))
        corner = np.sqrt(np.divide(self.err2, self.norm2, out=np.zeros(V), where=self.norm2 > 0))[f].max(axis=1)
        flagged = np.zeros(V, bool)
        flagged[f[rel > corner + TRIGGER].reshape(-1)] = True
        flagged &= np.diff(self.cptr) > 0
        return [rows[flagged[rows]] for rows in self.classes]

    def refit(self, rows, stop=None):
        """Best lobes for ``rows`` (one colour class's, or part of it) against fixed neighbours:
        ``(rows, s, G, err2)`` for the rows that change."""
        s, G, t, order, faces = self.s, self.G, self.t, self.order, self.faces
        cptr, ctri, norm2 = self.cptr, self.ctri, self.norm2
        cnt = cptr[rows + 1] - cptr[rows]
        owner = np.repeat(np.arange(len(rows)), cnt)
        idx = np.repeat(cptr[rows] - np.concatenate([[0], np.cumsum(cnt)[:-1]]), cnt) + np.arange(int(cnt.sum()))
        tris = ctri[idx]
        who = rows[owner]
        inv = 1.0 / np.maximum(self.tri_norm2[tris], 1e-300)  # relative: every triangle counts alike

        def score(e2):  # per node: Σ and max over its triangles of the relative squared error
            r2 = e2 * inv
            mx = np.zeros(len(rows))
            np.maximum.at(mx, owner, r2)
            return np.bincount(owner, r2, minlength=len(rows)), mx

        fc = faces[tris]
        tbar = t[fc].mean(axis=1)
        s_sum, G_sum = s[fc].sum(axis=1), G[fc].sum(axis=1)
        s_other, G_other = s_sum - s[who], G_sum - G[who]  # the two corners that stay
        cur, cur_max = score(_centroid_sq_error(s_sum, G_sum, tbar.copy(), order))
        E = _energy(G, order)
        R = _neighbour_axes(self.graph, s, E, rows)
        Rn = np.linalg.norm(R, axis=2)
        own = s[rows]
        target = np.where((Rn > 0)[..., None], R / np.where(Rn > 0, Rn, 1.0)[..., None], own)
        Er = E[rows]
        share = Er / np.maximum(Er.sum(axis=1, keepdims=True), 1e-300)
        tt = t[rows]
        mu = SMOOTHNESS * norm2[rows][:, None] * share
        limit = np.maximum(Er.sum(axis=1), ENERGY_LIMIT * self.band_norm2[rows])
        best_s, best_G, best_e, best = own, G[rows], self.err2[rows], cur
        changed = np.zeros(len(rows), bool)
        G_t, r_t, _ = zh_lobes._solve(zh_lobes._basis(target, order), tt, order, target)
        # the vertex's own lobes with the order and signs of its neighbours (the same function)
        owner_n, w = _pairs(self.graph, rows)
        s_m, G_m, _ = _match(own, G[rows], Er, R, self.perms, owner_n, s[w], G[w], order)
        cands = [(s_m, G_m, self.err2[rows], False)]
        if self.alt is not None:  # the traversal's order and signs (the same functions)
            cands.append((self.alt[0][rows], self.alt[1][rows], self.err2[rows], False))
        cands.append((target, G_t, zh_lobes._sq_error(r_t), True))
        if self.iterations:
            cands.append(zh_lobes._refine(target.copy(), tt, order, self.iterations, target, mu, stop) + (True,))
        for s_c, G_c, e_c, resign in cands:
            if resign:
                s_c, G_c = _flip(s_c, G_c, np.einsum("nki,nki->nk", s_c, own) < 0)
            rel = np.sqrt(np.divide(e_c, norm2[rows], out=np.zeros(len(rows)), where=norm2[rows] > 0))
            tri_e, tri_max = score(_centroid_sq_error(s_other + s_c[owner], G_other + G_c[owner], tbar.copy(), order))
            ok = (tri_e < best) & (tri_max <= cur_max) & (rel <= self.err_ind[rows] + TOLERANCE) \
                & (_energy(G_c, order).sum(axis=1) <= limit)
            best_s = np.where(ok[:, None, None], s_c, best_s)
            best_G = np.where(ok[:, None, None, None], G_c, best_G)
            best_e = np.where(ok, e_c, best_e)
            best = np.where(ok, tri_e, best)
            changed |= ok
        return rows[changed], best_s[changed], best_G[changed], best_e[changed]

    def apply(self, res):
        rows, s, G, e = res
        self.s[rows], self.G[rows], self.err2[rows] = s, G, e


def smooth(graph, faces, t, s, G, err2, order, sweeps=SWEEPS, iterations=SWEEP_ITERATIONS, stop=None):
    """Steps 2–3, single-threaded, in place (:class:`Smoother`)."""
    sm = Smoother(graph, faces, t, s, G, err2, order, iterations)
    for _ in range(sweeps):
        for rows in sm.flag():
            if stop is not None and stop():
                raise zh_lobes.Stopped()
            if len(rows):
                sm.apply(sm.refit(rows, stop))
    return s, G, err2


def cohere(graph, t, s, G, err2, order, faces=None, stop=None):
    """All three steps on a whole mesh (single-threaded); ``s, G, err2`` as from the
    independent fit (float64, changed in place and returned); ``faces`` (F, 3) the triangles
    the figure is judged on (texels: :func:`grid_faces`)."""
    if faces is not None:
        smooth(graph, faces, t, s, G, err2, order, stop=stop)
    return s, G, err2


# ---------------------------------------------------------------- the figure of merit
def triangle_coherence(axes, zh, transfer, faces, light=None) -> np.ndarray:
    """Per triangle (F,) the relative L2 error of the lobes interpolated to the centroid
    (axes averaged then normalised, coefficients averaged) against the interpolated transfer.
    With ``light`` (n², 3): instead the centroid's |radiance error| (RGB norm) relative to the
    mean |radiance| over the triangles."""
    f = np.asarray(faces, dtype=np.int64)
    a = np.asarray(axes, dtype=np.float64)[f].mean(axis=1)
    n = np.linalg.norm(a, axis=-1, keepdims=True)
    a = np.where(n > 1e-12, a / np.where(n > 1e-12, n, 1.0), [0.0, 0.0, 1.0])
    z = np.asarray(zh, dtype=np.float64)[f].mean(axis=1)
    tc = np.asarray(transfer, dtype=np.float64)[f].mean(axis=1)
    got = zh_lobes.to_sh(a, z).astype(np.float64)
    if light is not None:
        x, y = relight.exit_radiance(got, light), relight.exit_radiance(tc, light)
        num = np.linalg.norm(x - y, axis=1)
        den = np.full(len(f), np.linalg.norm(y, axis=1).mean())  # of the mean radiance: dark triangles do not blow up
    else:
        num, den = np.linalg.norm((got - tc).reshape(len(f), -1), axis=1), np.linalg.norm(tc.reshape(len(f), -1), axis=1)
    return np.divide(num, den, out=np.zeros(len(f)), where=den > 0)


def coherence_summary(per_triangle) -> dict:
    e = np.asarray(per_triangle, dtype=np.float64)
    if e.size == 0:
        return {"mean": 0.0, "p95": 0.0, "p99": 0.0, "max": 0.0}
    return {"mean": float(e.mean()), "p95": float(np.percentile(e, 95)), "p99": float(np.percentile(e, 99)),
            "max": float(e.max())}
