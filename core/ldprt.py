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

1. lobe 1 starts at the optimal linear direction: the top eigenvector of Σ_c d_c d_cᵀ with
   ``d_c = (−t_11, −t_1−1, t_10)`` the band-1 vector (Condon–Shortley sign), which maximises
   the band-1 part of the objective for axes shared by the channels;
2. lobe k+1 starts greedily the same way on the residual of the k-lobe fit;
3. after each added lobe, all axes are refined **jointly** by Levenberg–Marquardt on the
   variable-projection problem: the coefficients are the exact least-squares solution for the
   current axes (per band a K×K solve; Gram ``Y_l(s_j)·Y_l(s_k) = (2l+1)/4π P_l(s_j·s_k)``),
   the axes move in their tangent planes with Kaufman's Jacobian ``−P⊥ (∂B/∂θ) z``;
4. the error never increases with K: a vertex where the K-lobe fit is worse than the
   (K−1)-lobe one keeps the latter plus a zero lobe.

Error: per-vertex relative L2 over the sphere ``‖t − t̂‖ / ‖t‖`` (SH are orthonormal, so this
is the coefficient norm over all bands and channels); 0 for zero transfer.

Product contract (registry kind ``ldprt``, domain ``vertex``; see :mod:`core.products`)
    Arrays per mesh: ``axes`` (V, K, 3) float32 unit lobe axes and ``zh`` (V, K, n, 3) float32
    coefficients ``z_klc``, both in the frame of the input transfer; ``error`` (V,) float32.
    :func:`to_object_space` turns axes by ``Rᵀ`` (also for mirrors: a lobe turned by R has
    axis R s); the ZH coefficients do not change.
    Metadata keys: ``ldprt`` (the formulas above, in words), ``order``, ``lobes``,
    ``iterations``, ``sign_rule``, ``error_summary`` (mean / median / p95 / max of the error),
    ``source`` (the transfer bake's metadata), ``timings``.
"""
from __future__ import annotations

import math

import numpy as np

from . import jobs, sh
from .result import ProductResult
from .settings import Field, check_ranges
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
METADATA_KEYS = ("ldprt", "order", "lobes", "iterations", "sign_rule", "error_summary", "source", "timings")
FIELDS = (
    Field("lobes", int, 1, "LDPRT lobes", "zonal-harmonic lobes per vertex", minimum=1, maximum=MAX_LOBES),
    Field("iterations", int, 6, "Fit iterations", "Levenberg-Marquardt iterations of the joint refinement after each added lobe",
          minimum=0, maximum=200, ui=False),
)
SIGN_RULE = ("axis chosen so that the lobe's band-1 coefficient summed over channels is >= 0; a lobe whose "
             "band-1 part is below 1e-3 of its coefficient norm faces the vertex normal instead")
SIGN_BAND1 = 1e-3
FORMULA = ("lobe SH f_lm = c_l z_l Y_lm(s), c_l = sqrt(4 pi/(2l+1)); exit radiance = "
           "sum_k sum_l z_klc T_lc(s_k), T_lc(s) = c_l sum_m L_lmc Y_lm(s)")

# Levenberg–Marquardt constants: start damping, its factor on reject/accept, the ridge
# (relative to a Gram matrix's diagonal) that keeps (nearly) parallel axes solvable — it
# biases coefficients by ~1e-7 relative — the finite-difference step of the basis derivative
# (forward differences: error ~h; the Jacobian only steers the steps, every step's error is
# evaluated exactly), and the relative error decrease below which a vertex has converged.
_LM_START, _LM_UP, _LM_DOWN = 1e-3, 10.0, 0.3
_RIDGE = 1e-7
_FD_STEP = 1e-6
_CONVERGED = 1e-6
_CHUNK = 16384
SINGLE_LOBE_ITERATIONS = 3
# Refinement steps for intermediate lobe counts (the final count gets ``iterations``):
# measured on the bunny at order 4, K = 3: 2 steps give the full-refinement error within 3 %
# at half the time.
INTERMEDIATE_ITERATIONS = 2  # vertices per vectorised block (bounds the Jacobian's memory)


def zh_scales(order: int) -> np.ndarray:
    """``c_l`` for l = 0..order-1, (order,) float64."""
    return np.array([math.sqrt(4.0 * math.pi / (2 * l + 1)) for l in range(order)])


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
def _tangents(s):
    """Two unit tangents (..., 3) orthogonal to unit axes ``s`` (..., 3)."""
    a = np.where(np.abs(s[..., :1]) < 0.9, np.array([1.0, 0.0, 0.0]), np.array([0.0, 1.0, 0.0]))
    t1 = np.cross(s, a)
    t1 /= np.linalg.norm(t1, axis=-1, keepdims=True)
    return t1, np.cross(s, t1)


def _basis(s, order):
    """Y (V, K, n²) at axes (V, K, 3)."""
    V, K, _ = s.shape
    return sh.eval_basis(s.reshape(-1, 3), order).reshape(V, K, -1)


def _inv_small(A):
    """Inverse of a stack of symmetric K×K matrices (V, K, K): closed forms for K ≤ 3
    (``np.linalg.inv`` on 16k 3×3 matrices costs 10x a batched matmul)."""
    K = A.shape[1]
    if K == 1:
        return 1.0 / A
    if K == 2:
        a, b, d = A[:, 0, 0], A[:, 0, 1], A[:, 1, 1]
        inv_det = 1.0 / (a * d - b * b)
        return np.stack([np.stack([d, -b], -1), np.stack([-b, a], -1)], 1) * inv_det[:, None, None]
    if K == 3:
        r0, r1, r2 = A[:, 0], A[:, 1], A[:, 2]
        c0, c1, c2 = np.cross(r1, r2), np.cross(r2, r0), np.cross(r0, r1)  # adjugate columns
        inv_det = 1.0 / np.einsum("vi,vi->v", r0, c0)
        return np.stack([c0, c1, c2], 2) * inv_det[:, None, None]
    return np.linalg.inv(A)


def _grams(s, order):
    """Per band the Gram matrices (V, K, K) of the lobes' basis rows, by the addition theorem
    ``Y_l(s_i)·Y_l(s_j) = (2l+1)/4π P_l(s_i·s_j)`` (one dot-product matrix for all bands)."""
    x = np.clip(s @ s.transpose(0, 2, 1), -1.0, 1.0)
    K = s.shape[1]
    ridge = _RIDGE * np.eye(K)  # relative to the diagonal (2l+1)/4π
    out = []
    p_prev, p = np.ones_like(x), x
    for l in range(order):
        if l == 0:
            P = p_prev
        elif l == 1:
            P = p
        else:  # Bonnet: l P_l = (2l−1) x P_{l−1} − (l−1) P_{l−2}
            p_prev, p = p, ((2 * l - 1) * x * p - (l - 1) * p_prev) / l
            P = p
        out.append((2 * l + 1) / (4.0 * math.pi) * (P + ridge))
    return out


def _solve(Y, t, order, s):
    """LS coefficients for axes ``s`` (V, K, 3) with basis Y (V, K, n²).

    Returns ``G`` (V, K, n, 3) with ``G_klc = c_l z_klc``, the residual (V, n², 3) and per band
    the inverse Gram matrix (V, K, K) (reused by the Jacobian).
    """
    V, K, _ = Y.shape
    G = np.zeros((V, K, order, 3))
    resid = np.empty_like(t)
    inv = []
    # Band 0 is constant (Y_00 = 1/√4π for every axis): one free number, carried by lobe 0.
    G[:, 0, 0, :] = t[:, 0, :] * math.sqrt(4.0 * math.pi)
    resid[:, 0, :] = 0.0
    inv.append(None)
    for l, A in enumerate(_grams(s, order)):
        if l == 0:
            continue
        sl = slice(l * l, (l + 1) * (l + 1))
        B = Y[:, :, sl]  # (V, K, 2l+1): B_lᵀ
        A_inv = _inv_small(A)
        g = A_inv @ (B @ t[:, sl, :])  # (V, K, 3)
        G[:, :, l, :] = g
        resid[:, sl, :] = t[:, sl, :] - B.transpose(0, 2, 1) @ g
        inv.append(A_inv)
    return G, resid, inv


def _normal_equations(s, Y, G, inv, resid, order):
    """Gauss–Newton normal equations ``JᵀJ`` (V, 2K, 2K) and ``Jᵀr`` (V, 2K) for the axes'
    tangent-plane angles (parameter ``2k + j``: lobe k, tangent j), without forming J.

    Moving axis k by angle θ_kj changes only row k of Bᵀ, by ``D_k = ∂Y_l(s_k)/∂θ_kj``, so
    ``(∂B/∂θ_kj) G = D_k ⊗ G_k``; Kaufman's variable-projection column is
    ``−Q_kj ⊗ G_k`` with ``Q = D − P D`` and ``P = Bᵀ (BBᵀ)⁻¹ B``. Column products then
    factor per band: ``(Q_p·Q_q)(G_p·G_q)``, and ``Jᵀr = −Σ_m Q_p (r G_p)``.
    """
    V, K, _ = s.shape
    t1, t2 = _tangents(s)
    dYs = []
    for tj in (t1, t2):
        sp = s + _FD_STEP * tj  # a rotation by _FD_STEP about the other tangent, to first order
        sp /= np.linalg.norm(sp, axis=-1, keepdims=True)
        dYs.append((_basis(sp, order) - Y) / _FD_STEP)  # (V, K, n²), forward difference
    dY = np.stack(dYs, axis=2).reshape(V, 2 * K, -1)  # row 2k + j
    JtJ = np.zeros((V, 2 * K, 2 * K))
    Jtr = np.zeros((V, 2 * K))
    for l in range(1, order):  # band 0 does not depend on the axes
        sl = slice(l * l, (l + 1) * (l + 1))
        B = Y[:, :, sl]  # (V, K, m)
        D = dY[:, :, sl]  # (V, 2K, m)
        coef = inv[l] @ (B @ D.transpose(0, 2, 1))  # (V, K, 2K)
        Q = D - coef.transpose(0, 2, 1) @ B  # (V, 2K, m)
        Gp = np.repeat(G[:, :, l, :], 2, axis=1)  # (V, 2K, 3): G_k of parameter 2k + j
        JtJ += (Q @ Q.transpose(0, 2, 1)) * (Gp @ Gp.transpose(0, 2, 1))
        Jtr -= ((Q @ resid[:, sl, :]) * Gp).sum(axis=2)
    return JtJ, Jtr, t1, t2


def _sq_error(resid):
    return np.einsum("vij,vij->v", resid, resid)


def _refine(s, t, order, iterations):
    """Joint LM refinement of all axes (V, K, 3) for transfer t (V, n², 3)."""
    V, K, _ = s.shape
    Y = _basis(s, order)
    G, resid, inv = _solve(Y, t, order, s)
    err = _sq_error(resid)
    lam = np.full(V, _LM_START)
    active = np.ones(V, dtype=bool)
    for _ in range(iterations):
        idx = np.flatnonzero(active & (err > 0))
        if len(idx) == 0:
            break
        JtJ, g, t1, t2 = _normal_equations(s[idx], Y[idx], G[idx], [None] + [a[idx] for a in inv[1:]],
                                           resid[idx], order)
        diag = np.einsum("vii->vi", JtJ)
        M = JtJ + (lam[idx, None] * (diag + 1e-12))[:, :, None] * np.eye(2 * K)
        delta = -np.linalg.solve(M, g[:, :, None])[:, :, 0]  # (n, 2K)
        d = delta.reshape(len(idx), K, 2)
        s_new = s[idx] + d[:, :, :1] * t1 + d[:, :, 1:] * t2
        s_new /= np.linalg.norm(s_new, axis=-1, keepdims=True)
        Y_new = _basis(s_new, order)
        G_new, resid_new, inv_new = _solve(Y_new, t[idx], order, s_new)
        err_new = _sq_error(resid_new)
        better = err_new < err[idx]
        settled = better & (err[idx] - err_new <= _CONVERGED * err[idx])
        acc = idx[better]
        s[acc], Y[acc], G[acc], resid[acc], err[acc] = s_new[better], Y_new[better], G_new[better], \
            resid_new[better], err_new[better]
        for a, a_new in zip(inv[1:], inv_new[1:]):
            a[acc] = a_new[better]
        lam[acc] *= _LM_DOWN
        lam[idx[~better]] *= _LM_UP
        # converged: an accepted step that changed nothing measurable, or damping gone huge
        active[idx[settled | (lam[idx] > 1e8)]] = False
    return s, G, err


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


# Start directions tried for an added lobe besides the residual's own axes: the 6 vertices
# of an icosahedron's upper half (antipodes are the same lobe).
_PHI = (1.0 + math.sqrt(5.0)) / 2.0
_STARTS = np.array([[0, 1, _PHI], [0, -1, _PHI], [1, _PHI, 0], [-1, _PHI, 0], [_PHI, 0, 1], [-_PHI, 0, 1]],
                   dtype=np.float64) / math.sqrt(1.0 + _PHI * _PHI)


def _best_new_axis(s, resid, t, order):
    """Axes (V, K+1, 3): the current ones plus the start for a new lobe that gives the lowest
    least-squares error among the residual's linear and band-2 axes and fixed directions."""
    V = len(t)
    cands = [_linear_axis(resid, s[:, 0])]
    if order >= 3:
        cands.append(_band2_axis(resid, s[:, 0]))
    cands.extend(np.broadcast_to(d, (V, 3)) for d in _STARTS)
    best, best_err = None, np.full(V, np.inf)
    for c in cands:
        trial = np.concatenate([s, c[:, None, :]], axis=1)
        _, r, _ = _solve(_basis(trial, order), t, order, trial)
        e = _sq_error(r)
        better = e < best_err
        best = trial if best is None else np.where(better[:, None, None], trial, best)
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


def _fit_block(t, order, lobes, iterations, fallback):
    V = len(t)
    norm2 = np.einsum("vij,vij->v", t, t)
    s = _linear_axis(t, fallback)[:, None, :]
    # One lobe converges in a few steps from the optimal linear direction (measured on the
    # bunny at order 4: 3 steps reach the 12-step error to 1e-6); the same count in every fit,
    # so the K-lobe fit still contains the 1-lobe fit exactly.
    best_s, G, err = _refine(s.copy(), t, order, min(iterations, SINGLE_LOBE_ITERATIONS))
    for k in range(2, lobes + 1):
        _, resid, _ = _solve(_basis(best_s, order), t, order, best_s)
        s_init = _best_new_axis(best_s, resid, t, order)
        # Every lobe count gets the same refinement, so the K−1 stage inside a K-lobe fit is
        # the (K−1)-lobe fit itself and the error never increases with K across fits.
        s_k, G_k, err_k = _refine(s_init, t, order, iterations)
        worse = err_k > err
        # never worse than K−1 lobes: keep that fit plus a zero lobe (on the first axis)
        keep_s = np.concatenate([best_s, best_s[:, :1]], axis=1)
        keep_G = np.concatenate([G, np.zeros_like(G[:, :1])], axis=1)
        best_s = np.where(worse[:, None, None], keep_s, s_k)
        G = np.where(worse[:, None, None, None], keep_G, G_k)
        err = np.where(worse, err, err_k)
    best_s, G = _canonical_sign(best_s, G, fallback)
    z = G / zh_scales(order)[None, None, :, None]
    rel = np.sqrt(np.divide(err, norm2, out=np.zeros(V), where=norm2 > 0))
    return best_s, z, rel


def fit(transfer, lobes: int = 1, iterations: int = 6, normals=None):
    """Fit ``lobes`` ZH lobes per vertex.

    transfer : (V, n², 3) SH transfer (any frame; the axes come out in the same frame).
    normals : (V, 3) or None, fallback axes where the transfer has no direction (zero rows).
    Returns ``axes (V, K, 3) float32, zh (V, K, n, 3) float32, error (V,) float32``.
    """
    t, order = check_inputs(transfer, lobes)
    V = len(t)
    fallback = np.tile([0.0, 0.0, 1.0], (V, 1)) if normals is None else np.asarray(normals, dtype=np.float64)
    if fallback.shape != (V, 3):
        raise ValueError(f"normals must have shape {(V, 3)}, got {fallback.shape}")
    fb_norm = np.linalg.norm(fallback, axis=1, keepdims=True)
    fallback = np.where(fb_norm > 0, fallback / np.where(fb_norm > 0, fb_norm, 1.0), [0.0, 0.0, 1.0])
    axes = np.zeros((V, lobes, 3), np.float32)
    zh = np.zeros((V, lobes, order, 3), np.float32)
    err = np.zeros(V, np.float32)
    for a in range(0, V, _CHUNK):
        b = min(V, a + _CHUNK)
        s_, z_, e_ = _fit_block(t[a:b], order, lobes, int(iterations), fallback[a:b])
        axes[a:b], zh[a:b], err[a:b] = s_, z_, e_
    return axes, zh, err


def to_sh(axes, zh) -> np.ndarray:
    """The lobes' SH transfer (V, n², 3): ``Σ_k c_l z_klc Y_lm(s_k)``."""
    axes = np.asarray(axes, dtype=np.float64)
    zh = np.asarray(zh, dtype=np.float64)
    V, K, order, C = zh.shape
    Y = _basis(axes, order)  # (V, K, n²)
    bands = sh.band_of(order)
    coef = zh[:, :, bands, :] * zh_scales(order)[bands][None, None, :, None]  # (V, K, n², C)
    return np.einsum("vki,vkic->vic", Y, coef).astype(np.float32)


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


# Vertices per job chunk: small enough that two workers share the work evenly, large enough
# that the per-chunk numpy overhead stays below a few percent.
JOB_CHUNK = 4096


class FitJob(jobs.ChunkedJob):
    """Fit lobes to every target of a transfer result on the shared job loop.

    transfers : {name: (V, n², 3)} (e.g. ``BakeResult.transfers``, or a bake file's arrays);
    normals : {name: (V, 3)} fallback axes (optional). The result is a
    :class:`core.result.ProductResult` of kind ``ldprt`` with ``axes``, ``zh``, ``error`` per
    target (module docstring), in the frame of the input transfer.
    """

    def __init__(self, transfers: dict, settings: Settings, normals: dict | None = None, source: dict | None = None):
        super().__init__()
        self.settings = settings.validate()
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
        K = self.settings.lobes
        self.out = {name: {"axes": np.zeros((len(t), K, 3), np.float32),
                           "zh": np.zeros((len(t), K, self.order, 3), np.float32),
                           "error": np.zeros(len(t), np.float32)} for name, (t, _) in self.inputs.items()}

    def total_cost(self) -> float:
        return float(sum(len(t) for t, _ in self.inputs.values()))

    def passes(self):
        items = [(name, a, min(len(t), a + JOB_CHUNK)) for name, (t, _) in self.inputs.items()
                 for a in range(0, len(t), JOB_CHUNK)]

        def work(item):
            name, a, b = item
            t, n = self.inputs[name]
            return fit(t[a:b], self.settings.lobes, self.settings.iterations, None if n is None else n[a:b])

        def reduce(item, res):
            name, a, b = item
            o = self.out[name]
            o["axes"][a:b], o["zh"][a:b], o["error"][a:b] = res

        yield jobs.Pass("fit", items, work, reduce, cost=lambda it: it[2] - it[1])

    def finish(self, rays: int) -> ProductResult:
        err = np.concatenate([o["error"] for o in self.out.values()]) if self.out else np.zeros(0)
        meta = metadata(self.order, self.settings.lobes, self.settings.iterations, err, self.source)
        meta["prt_baker_version"] = VERSION
        meta["convention"] = sh.convention()
        meta["timings"] = {k: round(v, 4) for k, v in self.timings.items()}
        return ProductResult(KIND, DOMAIN, self.out, meta)
