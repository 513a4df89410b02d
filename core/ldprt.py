"""LDPRT: per-vertex zonal-harmonic lobes fitted to SH transfer (Sloan, Luna & Snyder 2005).

Each transfer vector ``t`` (n², 3) is approximated by K zonal-harmonic lobes, each a unit
axis ``s_k`` shared by the three colour channels and one coefficient per band and channel
``z_klc``. With ``c_l = √(4π/(2l+1))`` (:func:`core.sh_ops.zh_scale`)::

    t̂_lm,c = Σ_k c_l z_klc Y_lm(s_k)                      (a lobe's SH coefficients)
    z_l    = c_l Σ_m t_lm Y_lm(s)                          (LS optimum, one lobe, fixed axis)
    best s maximises Σ_l c_l² (Σ_m t_lm Y_lm(s))²          (one lobe)
    exit radiance = Σ_k Σ_l z_klc T_lc(s_k),  T_lc(s) = c_l Σ_m L_lm,c Y_lm(s)

(:func:`band_lighting` is ``T``). ``(s, z_l)`` and ``(−s, (−1)^l z_l)`` are the same lobe; the
sign rule here: the axis is the one whose band-1 coefficient summed over channels is ≥ 0
(for an unshadowed surface: the normal, with the clamped-cosine lobe); a lobe with almost no
band-1 part (below ``SIGN_BAND1`` of its coefficient norm) faces the vertex normal instead.

Fit (:func:`fit`), vectorised over all vertices at once:

1. every lobe, the first included, starts from a **global search**: the matching-pursuit score
   of ``SEARCH_DIRS`` hemisphere directions on the current residual (one matrix product,
   :func:`_search_axes`); the ``SEARCH_TOP`` best of them and the residual's optimal linear
   (band-1 eigenvector, shared by the channels) and band-2 axes are compared by their exact
   joint least-squares error with the lobes already placed, and the best one is kept;
2. after each added lobe, all axes are refined **jointly** by Levenberg–Marquardt on the
   variable-projection problem: the coefficients are the exact (ridge-regularised, below)
   least-squares solution for the current axes (per band a K×K solve; Gram
   ``Y_l(s_j)·Y_l(s_k) = (2l+1)/4π P_l(s_j·s_k)``), the axes move in their tangent planes with
   Kaufman's Jacobian ``−P⊥ (∂B/∂θ) z``;
3. with several lobes the coefficients minimise ``‖t − t̂‖² + ENERGY_PENALTY Σ_k ‖lobe k‖²``:
   it rules out nearly parallel lobes with large opposite coefficients, which fit a little
   better at a vertex but interpolate across a triangle to garbage;
4. the error never increases with K: a vertex where the K-lobe fit is worse than the
   (K−1)-lobe one keeps the latter plus a zero lobe;
5. with the mesh's faces (or a texel grid's edges), :mod:`core.ldprt_coherent` makes the lobes
   spatially coherent: order and sign by a traversal, refits warm-started from the neighbours
   where a triangle's interpolation is off, each vertex within a tolerance of its optimum.

Error: per-vertex relative L2 over the sphere ``‖t − t̂‖ / ‖t‖`` (SH are orthonormal, so this
is the coefficient norm over all bands and channels); 0 for zero transfer.

Product contract (registry kind ``ldprt``, domain ``vertex``; see :mod:`core.products`)
    Arrays per mesh: ``axes`` (V, K, 3) float32 unit lobe axes and ``zh`` (V, K, n, 3) float32
    coefficients ``z_klc``, both in the frame of the input transfer; ``error`` (V,) float32.
    :func:`to_object_space` turns axes by ``Rᵀ`` (also for mirrors: a lobe turned by R has
    axis R s); the ZH coefficients do not change.
    Metadata keys: ``ldprt`` (the formulas above, in words), ``order``, ``lobes``,
    ``iterations``, ``sign_rule``, ``error_summary`` (mean / median / p95 / max of the error),
    ``source`` (the transfer bake's metadata), ``timings``, ``coherence`` (only for a fit
    with faces: the figure's definition, the tolerance, per target the per-triangle figure's
    mean / p95 / p99 / max before and after the coherence pass).
"""
from __future__ import annotations

import math

import numpy as np

from . import jobs, ldprt_coherent, sh
from .zh_lobes import (_CHUNK, ENERGY_PENALTY, SINGLE_LOBE_ITERATIONS, Stopped, _basis,  # noqa: F401
                       _refine, _solve, _sq_error, to_sh, zh_scales)
from .result import ProductResult
from .settings import Field, check_ranges, validated
from .version import VERSION

KIND = "ldprt"
LABEL = "LDPRT lobes"
DOMAIN = "vertex"
MAX_LOBES = 4
ARRAYS = {
    "axes": ("(V, K, 3)", "float32", "frame of the input transfer; object space once stored"),
    "zh": ("(V, K, n, 3)", "float32", "ZH coefficient z_l per lobe, band, channel"),
    "error": ("(V,)", "float32", "relative L2 fit error over the sphere"),
}
METADATA_KEYS = ("ldprt", "order", "lobes", "iterations", "sign_rule", "error_summary", "source", "timings",
                 "coherence")
FIELDS = (
    Field("lobes", int, 1, "LDPRT lobes", "zonal-harmonic lobes per vertex", minimum=1, maximum=MAX_LOBES),
    Field("iterations", int, 8, "Fit iterations", "Levenberg-Marquardt iterations of the joint refinement after each added lobe",
          minimum=0, maximum=200, ui=False),
)
SIGN_RULE = ("axis chosen so that the lobe's band-1 coefficient summed over channels is >= 0; a lobe whose "
             "band-1 part is below 1e-3 of its coefficient norm faces the vertex normal instead; in a fit with "
             "faces a vertex may instead sign (and order) its lobes to agree with its neighbours' axes "
             "(s . s_neighbour >= 0) where that lowers the error of the lobes interpolated across its "
             "triangles (core.ldprt_coherent); either way (s, z_l) and (-s, (-1)^l z_l) are the same lobe")
SIGN_BAND1 = 1e-3
FORMULA = ("lobe SH f_lm = c_l z_l Y_lm(s), c_l = sqrt(4 pi/(2l+1)); exit radiance = "
           "sum_k sum_l z_klc T_lc(s_k), T_lc(s) = c_l sum_m L_lmc Y_lm(s)")



COHERENCE_FIGURE = ("per triangle: relative L2 error over the sphere of the lobes interpolated to the centroid "
                    "(axes averaged and normalised, coefficients averaged) against the interpolated transfer")


def _coherent_tolerance() -> float:
    return ldprt_coherent.TOLERANCE


def check_inputs(transfer, lobes: int) -> tuple[np.ndarray, int]:
    t = np.asarray(transfer, dtype=np.float64)
    if t.ndim != 3 or t.shape[2] != 3:
        raise ValueError(f"transfer must have shape (V, n², 3), got {t.shape}")
    order = sh.order_from_num_coeffs(t.shape[1])
    if order < 2:
        raise ValueError("LDPRT needs transfer of order >= 2 (order 1 has no direction to fit a lobe axis to)")
    if isinstance(lobes, bool) or not isinstance(lobes, (int, np.integer)) or not 1 <= lobes <= MAX_LOBES:
        raise ValueError(f"LDPRT lobes must be an integer in 1..{MAX_LOBES}, got {lobes!r}")
    if not np.all(np.isfinite(t)):
        raise ValueError("transfer contains NaN or infinite values")
    return t, order


# ---------------------------------------------------------------- model pieces
def _linear_axis(t, fallback):
    """Optimal linear direction (V, 3) of transfer t (V, n², 3), shared by the channels."""
    d = np.stack([-t[:, 3, :], -t[:, 1, :], t[:, 2, :]], axis=1)  # (V, 3 xyz, 3 channels)
    M = d @ d.transpose(0, 2, 1)
    w, vecs = np.linalg.eigh(M)
    axis = vecs[:, :, -1]
    strong = w[:, -1] > 1e-24
    # band 1 empty (e.g. a pure band-2 residual): the band-2 quadratic form's extreme eigenvector
    if np.any(~strong) and t.shape[1] >= 9:
        axis[~strong] = _band2_axis(t[~strong], fallback[~strong])
    elif np.any(~strong):
        axis[~strong] = fallback[~strong]
    sign = np.sign(np.einsum("vic,vi->v", d, axis))
    axis *= np.where(sign == 0, 1.0, sign)[:, None]
    return axis


def _band2_axis(t, fallback):
    """Axis maximising the band-2 energy: Σ_m t_2m Y_2m(s) = sᵀ Q s for a symmetric Q."""
    # Q from the basis: evaluate at the 6 directions that determine a symmetric 3×3 form.
    e = np.eye(3)
    dirs = np.concatenate([e, (e[[0, 0, 1]] + e[[1, 2, 2]]) / math.sqrt(2.0)])
    Y2 = sh.eval_basis(dirs, 3)[:, 4:9]  # (6, 5)
    q = np.einsum("dm,vmc->vdc", Y2, t[:, 4:9, :]).sum(axis=2)  # quadratic form values (V, 6)
    Q = np.zeros((len(t), 3, 3))
    Q[:, 0, 0], Q[:, 1, 1], Q[:, 2, 2] = q[:, 0], q[:, 1], q[:, 2]
    for k, (i, j) in enumerate(((0, 1), (0, 2), (1, 2))):
        off = q[:, 3 + k] - 0.5 * (q[:, i] + q[:, j])  # sᵀQs at (e_i+e_j)/√2 = (Q_ii+Q_jj)/2 + Q_ij
        Q[:, i, j] = Q[:, j, i] = off
    w, vecs = np.linalg.eigh(Q)
    pick = np.where(np.abs(w[:, 0]) > np.abs(w[:, -1]), 0, 2)
    axis = vecs[np.arange(len(t)), :, pick]
    dead = np.abs(w).max(axis=1) <= 1e-24
    axis[dead] = fallback[dead]
    return axis


def _best_new_axis(s, resid, t, order, fallback=None):
    """Axes (V, K+1, 3): the current ones plus the start for a new lobe that gives the lowest
    least-squares error among the residual's linear and band-2 axes and the global search's
    best directions (:func:`_search_axes`)."""
    fb = s[:, 0] if fallback is None else fallback
    cands = [_linear_axis(resid, fb)]
    if order >= 3:
        cands.append(_band2_axis(resid, fb))
    found = _search_axes(resid, order, SEARCH_TOP)
    cands.extend(found[:, j] for j in range(found.shape[1]))
    best, best_err = None, None
    for c in cands:
        trial = np.concatenate([s, c[:, None, :]], axis=1)
        _, r, _ = _solve(_basis(trial, order), t, order, trial)
        e = _sq_error(r)
        if best is None:
            best, best_err = trial, e
            continue
        better = e < best_err
        best = np.where(better[:, None, None], trial, best)
        best_err = np.where(better, e, best_err)
    return best


def _canonical_sign(s, G, normals):
    """Apply the sign rule: flip (s, G_l) → (−s, (−1)^l G_l) where Σ_c G_1c < 0; a lobe with
    (almost) no band-1 part (|Σ_c G_1c| ≤ SIGN_BAND1 × its coefficient norm) instead faces the
    vertex normal (s·n ≥ 0), so neighbouring vertices do not pick signs at random."""
    g1 = G[:, :, 1, :].sum(axis=-1)  # (V, K)
    weak = np.abs(g1) <= SIGN_BAND1 * np.sqrt((G * G).sum(axis=(2, 3)))
    flip = np.where(weak, np.einsum("vki,vi->vk", s, normals) < 0, g1 < 0)
    s = np.where(flip[..., None], -s, s)
    parity = np.where(np.arange(G.shape[2]) % 2 == 1, -1.0, 1.0)
    G = np.where(flip[:, :, None, None], G * parity[None, None, :, None], G)
    return s, G


def _hemisphere(n):
    """``n`` near-uniform unit directions on the upper hemisphere (a Fibonacci spiral): the
    global search's candidates (a lobe and its antipode are the same lobe)."""
    i = np.arange(n) + 0.5
    z = i / n
    r = np.sqrt(1.0 - z * z)
    phi = i * math.pi * (3.0 - math.sqrt(5.0))
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], 1)


# Global search for each added lobe: the matching-pursuit score of every candidate direction
# d on the current residual r, Σ_l (4π/(2l+1)) Σ_c (Y_l(d)·r_lc)² (the error decrease of the
# new lobe alone, the other lobes' coefficients held), then the SEARCH_TOP best candidates
# (and the residual's linear / band-2 axes) by the exact joint least-squares error. The score
# is a quadratic form in Y_l(d): Σ_l Y_l(d)ᵀ (Σ_c r_lc r_lcᵀ) Y_l(d), so one matrix product
# (V, pairs) @ (pairs, D) over the upper-triangle pairs (i ≤ j) of every band scores all
# directions of all vertices (no (D, V, 3) temporaries).
SEARCH_DIRS = 256
SEARCH_TOP = 3
_SEARCH_BLOCK = 4096  # vertices per score block (bounds the (vertices, dirs) score matrix)
_SEARCH = _hemisphere(SEARCH_DIRS)
_SEARCH_FORMS: dict = {}


def _search_form(order):
    """(pairs, D) float32 weights ``w_ij Y_i(d) Y_j(d)`` and the pair indices (i, j) of bands 1..n−1."""
    if order not in _SEARCH_FORMS:
        Yd = sh.eval_basis(_SEARCH, order)  # (D, n²)
        ii, jj, w = [], [], []
        for l in range(1, order):
            idx = np.arange(l * l, (l + 1) * (l + 1))
            i, j = np.triu_indices(len(idx))
            ii.append(idx[i])
            jj.append(idx[j])
            w.append(np.where(i == j, 1.0, 2.0) * 4.0 * math.pi / (2 * l + 1))
        ii, jj, w = np.concatenate(ii), np.concatenate(jj), np.concatenate(w)
        _SEARCH_FORMS[order] = (np.ascontiguousarray((w[:, None] * Yd[:, ii].T * Yd[:, jj].T).astype(np.float32)), ii, jj)
    return _SEARCH_FORMS[order]


def _search_axes(resid, order, top):
    """The ``top`` best candidate directions (V, top, 3) for a new lobe on residual (V, n², 3)."""
    V = len(resid)
    form, ii, jj = _search_form(order)
    out = np.empty((V, top), np.int64)
    for a in range(0, V, _SEARCH_BLOCK):
        b = min(V, a + _SEARCH_BLOCK)
        r = resid[a:b]
        M = np.einsum("vic,vic->vi", r[:, ii, :], r[:, jj, :]).astype(np.float32)  # (V, pairs)
        score = M @ form  # (V, D)
        out[a:b] = np.argpartition(score, len(_SEARCH) - top, axis=1)[:, -top:]
    return _SEARCH[out]


def _fit_block(t, order, lobes, iterations, fallback, stop=None, raw=False):
    V = len(t)
    norm2 = np.einsum("vij,vij->v", t, t)
    s = _best_new_axis(np.zeros((V, 0, 3)), t, t, order, fallback)
    # One lobe converges in a few steps from the optimal linear direction (measured on the
    # bunny at order 4: 3 steps reach the 12-step error to 1e-6); the same count in every fit,
    # so the K-lobe fit still contains the 1-lobe fit exactly.
    best_s, G, err = _refine(s.copy(), t, order, min(iterations, SINGLE_LOBE_ITERATIONS), stop=stop)
    for k in range(2, lobes + 1):
        _, resid, _ = _solve(_basis(best_s, order), t, order, best_s)
        s_init = _best_new_axis(best_s, resid, t, order)
        # Every lobe count gets the same refinement, so the K−1 stage inside a K-lobe fit is
        # the (K−1)-lobe fit itself and the error never increases with K across fits.
        s_k, G_k, err_k = _refine(s_init, t, order, iterations, stop=stop)
        worse = err_k > err
        # never worse than K−1 lobes: keep that fit plus a zero lobe (on the first axis)
        keep_s = np.concatenate([best_s, best_s[:, :1]], axis=1)
        keep_G = np.concatenate([G, np.zeros_like(G[:, :1])], axis=1)
        best_s = np.where(worse[:, None, None], keep_s, s_k)
        G = np.where(worse[:, None, None, None], keep_G, G_k)
        err = np.where(worse, err, err_k)
    best_s, G = _canonical_sign(best_s, G, fallback)
    if raw:
        return best_s, G, err
    return _finish(best_s, G, err, t, order)


def _fallback_axes(normals, V):
    fallback = np.tile([0.0, 0.0, 1.0], (V, 1)) if normals is None else np.asarray(normals, dtype=np.float64)
    if fallback.shape != (V, 3):
        raise ValueError(f"normals must have shape {(V, 3)}, got {fallback.shape}")
    fb_norm = np.linalg.norm(fallback, axis=1, keepdims=True)
    return np.where(fb_norm > 0, fallback / np.where(fb_norm > 0, fb_norm, 1.0), [0.0, 0.0, 1.0])


def _finish(s, G, err2, t, order):
    """float32 ``axes, zh, error`` from the fit's float64 state."""
    norm2 = np.einsum("vij,vij->v", t, t)
    z = G / zh_scales(order)[None, None, :, None]
    rel = np.sqrt(np.divide(err2, norm2, out=np.zeros(len(t)), where=norm2 > 0))
    return s.astype(np.float32), z.astype(np.float32), rel.astype(np.float32)


def fit(transfer, lobes: int = 1, iterations: int = FIELDS[1].default, normals=None, faces=None, stop=None):
    """Fit ``lobes`` ZH lobes per vertex.

    transfer : (V, n², 3) SH transfer (any frame; the axes come out in the same frame).
    normals : (V, 3) or None, fallback axes where the transfer has no direction (zero rows).
    faces : (F, 3) triangles over the V vertices (texels: :func:`core.ldprt_coherent.grid_faces`),
    or None: with faces the lobes are made spatially coherent (:mod:`core.ldprt_coherent`:
    consistent signs and order, warm starts from the neighbours, each vertex within
    ``TOLERANCE`` of its independent optimum); without, every vertex is fitted on its own.
    stop : a callable polled between iterations; true raises :class:`Stopped`.
    Returns ``axes (V, K, 3) float32, zh (V, K, n, 3) float32, error (V,) float32``.
    """
    t, order = check_inputs(transfer, lobes)
    V = len(t)
    fallback = _fallback_axes(normals, V)
    graph = _graph(faces, V)
    s = np.zeros((V, lobes, 3))
    G = np.zeros((V, lobes, order, 3))
    err2 = np.zeros(V)
    for a in range(0, V, _CHUNK):
        b = min(V, a + _CHUNK)
        s[a:b], G[a:b], err2[a:b] = _fit_block(t[a:b], order, lobes, int(iterations), fallback[a:b], stop, raw=True)
    if graph is not None:
        ldprt_coherent.cohere(graph, t, s, G, err2, order, faces=faces, stop=stop)
    return _finish(s, G, err2, t, order)


def cohere_fitted(transfer, axes, zh, error, faces, stop=None):
    """Make an existing fit (``axes, zh, error`` as :func:`fit` returns them, e.g. fitted
    in chunks) spatially coherent over triangles ``faces`` (F, 3) (texels:
    :func:`core.ldprt_coherent.grid_faces`). Returns ``axes, zh, error`` (float32) and the
    coherence figure's summary ``{"before": ..., "after": ...}``."""
    t = np.asarray(transfer, dtype=np.float64)
    order = zh.shape[2]
    s = np.asarray(axes, dtype=np.float64).copy()
    G = np.asarray(zh, dtype=np.float64) * zh_scales(order)[None, None, :, None]
    err2 = (np.asarray(error, dtype=np.float64) ** 2) * np.einsum("vij,vij->v", t, t)
    f = np.asarray(faces, dtype=np.int64).reshape(-1, 3)
    before = ldprt_coherent.coherence_summary(ldprt_coherent.triangle_coherence(axes, zh, t, f))
    graph = ldprt_coherent.Graph(ldprt_coherent.edges_from_faces(f, len(t)), len(t))
    ldprt_coherent.cohere(graph, t, s, G, err2, order, faces=f, stop=stop)
    out = _finish(s, G, err2, t, order)
    after = ldprt_coherent.coherence_summary(ldprt_coherent.triangle_coherence(out[0], out[1], t, f))
    return out[0], out[1], out[2], {"before": before, "after": after}


def _graph(faces, V):
    if faces is None:
        return None
    return ldprt_coherent.Graph(ldprt_coherent.edges_from_faces(faces, V), V)


def band_lighting(light, dirs) -> np.ndarray:
    """``T_lc(s) = c_l Σ_m L_lm,c Y_lm(s)``: (N, n, C) for lighting (n², C) and dirs (N, 3)."""
    L = np.asarray(light, dtype=np.float64)
    order = sh.order_from_num_coeffs(L.shape[0])
    Y = sh.eval_basis(np.asarray(dirs, dtype=np.float64).reshape(-1, 3), order)  # (N, n²)
    out = np.empty((len(Y), order, L.shape[1]))
    for l in range(order):
        sl = slice(l * l, (l + 1) * (l + 1))
        out[:, l, :] = zh_scales(order)[l] * (Y[:, sl] @ L[sl])
    return out


def exit_radiance(axes, zh, light) -> np.ndarray:
    """(V, 3) float32: ``Σ_k Σ_l z_klc T_lc(s_k)`` for lighting (n², 3) in the axes' frame."""
    axes = np.asarray(axes, dtype=np.float64)
    zh = np.asarray(zh, dtype=np.float64)
    V, K, order, C = zh.shape
    L = np.asarray(light, dtype=np.float64)[: order * order]
    T = band_lighting(L, axes.reshape(-1, 3)).reshape(V, K, order, -1)
    return np.einsum("vklc,vklc->vc", zh, T).astype(np.float32)


def to_object_space(arrays: dict, R) -> dict:
    """Axes world → the frame whose world rotation is ``R`` (3, 3): ``a' = Rᵀ a``."""
    R = np.asarray(R, dtype=np.float64)
    axes = np.asarray(arrays["axes"], dtype=np.float64)
    from .frames import rows_times  # fixed-order (not BLAS): the same axes on every CPU

    return {**arrays, "axes": rows_times(axes, R).astype(np.float32)}  # row vectors: (Rᵀ a)ᵀ = aᵀ R


def summary(error) -> dict:
    e = np.asarray(error, dtype=np.float64)
    if e.size == 0:
        return {"mean": 0.0, "median": 0.0, "p95": 0.0, "max": 0.0}
    return {"mean": float(e.mean()), "median": float(np.median(e)), "p95": float(np.percentile(e, 95)),
            "max": float(e.max())}


def metadata(order: int, lobes: int, iterations: int, error, source: dict | None = None) -> dict:
    return {"product": KIND, "domain": DOMAIN, "ldprt": FORMULA, "order": int(order), "lobes": int(lobes),
            "iterations": int(iterations), "sign_rule": SIGN_RULE, "error_summary": summary(error),
            "source": source or {}}


class Settings:
    """LDPRT fit settings; the field table :data:`FIELDS` is the source of truth."""

    def __init__(self, lobes: int = FIELDS[0].default, iterations: int = FIELDS[1].default, workers: int = 0):
        self.lobes, self.iterations, self.workers = lobes, iterations, workers

    def validate(self) -> "Settings":
        check_ranges(self, FIELDS)
        if not isinstance(self.workers, (int, np.integer)) or self.workers < 0:
            raise ValueError(f"workers must be an integer >= 0, got {self.workers!r}")
        return self


# Vertices per job chunk: small enough that two workers share the work evenly and that a
# cancel is seen soon (the fit also polls it once per iteration), large enough that the
# per-chunk numpy overhead stays below a few percent. Scaled down for costly fits (order 8
# with 4 lobes costs ~10x order 4 with 3 per vertex).
JOB_CHUNK = 4096
# Work units per vertex of the coherence pass, relative to the fit's 1 (for the progress bar).
COHERE_COST = 0.4
ALIGN_SHARE = 0.15  # of COHERE_COST: the traversal; the rest the refits
COHERE_CHUNK = 2048  # rows per refit chunk of one colour class


def job_chunk(order: int, lobes: int) -> int:
    return max(256, int(JOB_CHUNK * min(1.0, (3 * 16) / float(lobes * order * order))))


class FitJob(jobs.ChunkedJob):
    """Fit lobes to every target of a transfer result on the shared job loop.

    transfers : {name: (V, n², 3)} (e.g. ``BakeResult.transfers``, or a bake file's arrays);
    normals : {name: (V, 3)} fallback axes (optional); faces : {name: (F, 3)} triangles
    (optional): targets with faces get spatially coherent lobes (:mod:`core.ldprt_coherent`,
    a second pass over whole meshes). The result is a :class:`core.result.ProductResult` of
    kind ``ldprt`` with ``axes``, ``zh``, ``error`` per target (module docstring), in the frame
    of the input transfer; metadata ``coherence`` (per target with faces: the per-triangle
    coherence figure before and after the pass).
    """

    def __init__(self, transfers: dict, settings: Settings, normals: dict | None = None, source: dict | None = None,
                 faces: dict | None = None):
        super().__init__()
        self.settings = validated(settings)
        self.workers = self.settings.workers
        if not transfers:
            raise ValueError("nothing to fit: no transfer given")
        self.inputs = {}
        orders = set()
        for name, t in transfers.items():
            t64, order = check_inputs(t, self.settings.lobes)
            orders.add(order)
            n = None if normals is None or name not in normals else np.asarray(normals[name], dtype=np.float64)
            self.inputs[name] = (t64, n)
        if len(orders) != 1:
            raise ValueError(f"all transfers of one fit must have the same order, got {sorted(orders)}")
        self.order = orders.pop()
        self.source = source or {}
        self.faces = {}
        for name, f in (faces or {}).items():
            if name in self.inputs and f is not None and len(f):
                f = np.asarray(f, dtype=np.int64)
                ldprt_coherent.edges_from_faces(f, len(self.inputs[name][0]))  # refuse bad indices up front
                self.faces[name] = f
        K = self.settings.lobes
        self.raw = {name: [np.zeros((len(t), K, 3)), np.zeros((len(t), K, self.order, 3)), np.zeros(len(t))]
                    for name, (t, _) in self.inputs.items()}
        self.out = {}
        self.coherence = {}

    def total_cost(self) -> float:
        return float(sum(len(t) for t, _ in self.inputs.values())
                     + COHERE_COST * sum(len(self.inputs[n][0]) for n in self.faces))

    def _stop(self):
        return self.cancelled

    def passes(self):
        chunk = job_chunk(self.order, self.settings.lobes)
        items = [(name, a, min(len(t), a + chunk)) for name, (t, _) in self.inputs.items()
                 for a in range(0, len(t), chunk)]

        def work(item):
            name, a, b = item
            t, n = self.inputs[name]
            try:
                return _fit_block(t[a:b], self.order, self.settings.lobes, int(self.settings.iterations),
                                  _fallback_axes(None if n is None else n[a:b], b - a), self._stop, raw=True)
            except Stopped:
                return None

        def reduce(item, res):
            name, a, b = item
            for arr, part in zip(self.raw[name], res):
                arr[a:b] = part

        yield jobs.Pass("fit", items, work, reduce, cost=lambda it: it[2] - it[1])
        if not self.faces:
            return
        # coherence: the traversal per mesh (cheap, sequential), then each sweep's colour
        # classes as parallel passes of row chunks (core.ldprt_coherent.Smoother)
        names = sorted(self.faces)
        state = {}

        def align(name):
            t, _ = self.inputs[name]
            s, G, err2 = self.raw[name]
            f = self.faces[name]
            before = ldprt_coherent.coherence_summary(ldprt_coherent.triangle_coherence(*_finish(s, G, err2, t, self.order)[:2], t, f))
            return ldprt_coherent.Graph(ldprt_coherent.edges_from_faces(f, len(t)), len(t)), before

        def aligned(name, res):
            t, _ = self.inputs[name]
            state[name] = (ldprt_coherent.Smoother(res[0], self.faces[name], t, *self.raw[name], self.order), res[1])

        share = COHERE_COST * ALIGN_SHARE
        yield jobs.Pass("cohere", names, align, aligned, cost=lambda name: share * len(self.inputs[name][0]))
        per_row = COHERE_COST * (1.0 - ALIGN_SHARE) / ldprt_coherent.SWEEPS
        for _sweep in range(ldprt_coherent.SWEEPS):
            flagged = {name: state[name][0].flag() for name in names}
            for c in range(max(len(state[n][0].classes) for n in names)):
                items = []
                for name in names:
                    sm = state[name][0]
                    if c >= len(sm.classes):
                        continue
                    rows, full = flagged[name][c], len(sm.classes[c])
                    parts = max(1, -(-len(rows) // COHERE_CHUNK))
                    for j in range(parts):
                        items.append((name, rows[j * COHERE_CHUNK:(j + 1) * COHERE_CHUNK], full / parts))

                def refit(item):
                    name, rows, _ = item
                    if len(rows) == 0:
                        return None
                    try:
                        return state[name][0].refit(rows, self._stop)
                    except Stopped:
                        return None

                def apply(item, res):
                    if res is not None:
                        state[item[0]][0].apply(res)

                yield jobs.Pass("cohere", items, refit, apply, cost=lambda it: per_row * it[2])
        for name in names:
            t, _ = self.inputs[name]
            after = ldprt_coherent.coherence_summary(ldprt_coherent.triangle_coherence(*_finish(*self.raw[name], t, self.order)[:2], t,
                                                               self.faces[name]))
            self.coherence[name] = {"before": state[name][1], "after": after}

    def finish(self, rays: int) -> ProductResult:
        for name, (t, _) in self.inputs.items():
            axes, zh, err = _finish(*self.raw[name], t, self.order)
            self.out[name] = {"axes": axes, "zh": zh, "error": err}
        err = np.concatenate([o["error"] for o in self.out.values()]) if self.out else np.zeros(0)
        meta = metadata(self.order, self.settings.lobes, self.settings.iterations, err, self.source)
        meta["prt_baker_version"] = VERSION
        meta["convention"] = sh.convention()
        meta["timings"] = {k: round(v, 4) for k, v in self.timings.items()}
        if self.coherence:
            meta["coherence"] = {"figure": COHERENCE_FIGURE, "tolerance": _coherent_tolerance(), "targets": self.coherence}
        return ProductResult(KIND, DOMAIN, self.out, meta)
