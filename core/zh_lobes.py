"""Zonal-harmonic lobe algebra for LDPRT (``core/ldprt.py``), bpy-free.

A lobe is an axis ``s`` (unit 3-vector) and per band ``l`` a coefficient ``z_l``; its SH transfer
is ``c_l z_l Y_lm(s)`` with ``c_l = sqrt(4π/(2l+1))`` (:func:`zh_scales`). This module holds the
per-vertex numerics shared by the independent fit (:func:`core.ldprt.fit`) and the coherent
pass (:mod:`core.ldprt_coherent`): the lobe basis ``(V, K, n²)`` (:func:`_basis`), the
closed-form coefficients per band for given axes (:func:`_solve`, a ridge-regularised
variable-projection solve), their squared error, the Levenberg–Marquardt refinement of the axes
(:func:`_refine`), and :func:`to_sh`. Kept apart so both callers import it and not each other.
"""
from __future__ import annotations

import math

import numpy as np

from . import sh

# Levenberg–Marquardt constants: start damping, its factor on reject/accept, the ridge
# (relative to a Gram matrix's diagonal) that keeps (nearly) parallel axes solvable — it
# biases coefficients by ~1e-7 relative — the finite-difference step of the basis derivative
# (forward differences: error ~h; the Jacobian only steers the steps, every step's error is
# evaluated exactly), and the relative error decrease below which a vertex has converged.
_LM_START, _LM_UP, _LM_DOWN = 1e-3, 10.0, 0.3
_RIDGE = 1e-7
# Several lobes: the coefficients minimise ‖t − t̂‖² + ENERGY_PENALTY Σ_k ‖lobe k‖² (a ridge on
# the Gram matrices, which are the lobes' energies). Without it, nearly parallel lobes with
# large opposite coefficients (measured on the cow at order 6: lobe energies up to 5000× the
# transfer's) win a little fit error and interpolate across a triangle to garbage. Costs a
# lobe set without cancellation ~ENERGY_PENALTY of its relative error.
ENERGY_PENALTY = 3e-4
_FD_STEP = 1e-6
_CONVERGED = 1e-6
_CHUNK = 16384  # vertices per vectorised block (bounds the Jacobian's memory)
SINGLE_LOBE_ITERATIONS = 3


def zh_scales(order: int) -> np.ndarray:
    """``c_l`` for l = 0..order-1, (order,) float64."""
    return np.array([math.sqrt(4.0 * math.pi / (2 * l + 1)) for l in range(order)])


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
    ridge = (_RIDGE if K == 1 else ENERGY_PENALTY) * np.eye(K)  # relative to the diagonal (2l+1)/4π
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


def _refine(s, t, order, iterations, target=None, mu=None, stop=None):
    """Joint LM refinement of all axes (V, K, 3) for transfer t (V, n², 3).

    With ``target`` (V, K, 3) unit axes and ``mu`` (V, K) weights, the objective gains the
    smoothness term ``Σ_k mu_k ‖s_k − target_k‖²`` (the coherence pass: its Gauss–Newton
    Hessian in the tangent-plane angles is ``mu_k I``). Returns the axes, ``G`` and the
    squared data error (without the smoothness term). ``stop``: a callable polled once per
    iteration; true ends the fit with :class:`Stopped`.
    """
    V, K, _ = s.shape
    Y = _basis(s, order)
    G, resid, inv = _solve(Y, t, order, s)
    err = _sq_error(resid)

    def penalty(ax, rows):
        if target is None:
            return 0.0
        d = ax - target[rows]
        return (mu[rows] * np.einsum("vki,vki->vk", d, d)).sum(axis=1)

    every = np.arange(V)
    obj = err + penalty(s, every)
    lam = np.full(V, _LM_START)
    active = np.ones(V, dtype=bool)
    for _ in range(iterations):
        if stop is not None and stop():
            raise Stopped()
        idx = np.flatnonzero(active & (obj > 0))
        if len(idx) == 0:
            break
        JtJ, g, t1, t2 = _normal_equations(s[idx], Y[idx], G[idx], [None] + [a[idx] for a in inv[1:]],
                                           resid[idx], order)
        if target is not None:
            d = s[idx] - target[idx]
            m = mu[idx]
            g += np.stack([m * np.einsum("vki,vki->vk", d, t1), m * np.einsum("vki,vki->vk", d, t2)], 2).reshape(len(idx), -1)
            JtJ += np.repeat(m, 2, axis=1)[:, :, None] * np.eye(2 * K)
        diag = np.einsum("vii->vi", JtJ)
        M = JtJ + (lam[idx, None] * (diag + 1e-12))[:, :, None] * np.eye(2 * K)
        delta = -np.linalg.solve(M, g[:, :, None])[:, :, 0]  # (n, 2K)
        d = delta.reshape(len(idx), K, 2)
        s_new = s[idx] + d[:, :, :1] * t1 + d[:, :, 1:] * t2
        s_new /= np.linalg.norm(s_new, axis=-1, keepdims=True)
        Y_new = _basis(s_new, order)
        G_new, resid_new, inv_new = _solve(Y_new, t[idx], order, s_new)
        err_new = _sq_error(resid_new)
        obj_new = err_new + penalty(s_new, idx)
        better = obj_new < obj[idx]
        settled = better & (obj[idx] - obj_new <= _CONVERGED * obj[idx])
        acc = idx[better]
        s[acc], Y[acc], G[acc], resid[acc], err[acc], obj[acc] = s_new[better], Y_new[better], G_new[better], \
            resid_new[better], err_new[better], obj_new[better]
        for a, a_new in zip(inv[1:], inv_new[1:]):
            a[acc] = a_new[better]
        lam[acc] *= _LM_DOWN
        lam[idx[~better]] *= _LM_UP
        # converged: an accepted step that changed nothing measurable, or damping gone huge
        active[idx[settled | (lam[idx] > 1e8)]] = False
    return s, G, err


class Stopped(Exception):
    """A fit ended early by its ``stop`` callable (the job was cancelled)."""


def to_sh(axes, zh) -> np.ndarray:
    """The lobes' SH transfer (V, n², 3): ``Σ_k c_l z_klc Y_lm(s_k)``."""
    axes = np.asarray(axes, dtype=np.float64)
    zh = np.asarray(zh, dtype=np.float64)
    V, K, order, C = zh.shape
    Y = _basis(axes, order)  # (V, K, n²)
    bands = sh.band_of(order)
    coef = zh[:, :, bands, :] * zh_scales(order)[bands][None, None, :, None]  # (V, K, n², C)
    return np.einsum("vki,vkic->vic", Y, coef).astype(np.float32)
