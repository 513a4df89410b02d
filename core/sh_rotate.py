"""Rotation of SH coefficient vectors (exact, all bands).

Semantics used everywhere in the project: rotating coefficients ``c`` by a 3×3 rotation
``R`` yields the coefficients of the turned function ``f'(s) = f(R⁻¹ s)``, so that
``Y(R s) = D(R) Y(s)`` with the block-diagonal SH rotation matrix ``D``.

Two implementations:

- :func:`band_matrices` / :func:`rotation_matrix`: Ivanic & Ruedenberg's recurrence (1996,
  with the 1998 erratum), batched over any number of rotations. It is derived for real SH
  without the Condon–Shortley phase; our basis has it, and the two differ by the sign
  ``(-1)^|m|`` per coefficient, so we conjugate each band by ``S = diag((-1)^|m|)``.
- :func:`rotate_zyz_batch`: ``D(Rz(α) Ry(β) Rz(γ))`` applied to many coefficient vectors
  without forming matrices: z-rotations mix ``±m`` pairs with ``cos/sin(mα)`` and
  ``Ry(β) = Rx(-90°) Rz(β) Rx(+90°)`` uses two constant matrices. The transfer bake uses
  it to rotate one local-frame vector per vertex into world space.
"""
from __future__ import annotations

import functools
import math

import numpy as np

from . import sh, tolerances


def _cs_sign(l: int) -> np.ndarray:
    m = np.arange(-l, l + 1)
    return np.where(np.abs(m) % 2 == 1, -1.0, 1.0)


def _check_rotation(R) -> np.ndarray:
    R = np.asarray(R, dtype=np.float64)
    if R.shape[-2:] != (3, 3):
        raise ValueError(f"rotation must have shape (..., 3, 3), got {R.shape}")
    if not np.all(np.isfinite(R)):
        raise ValueError("rotation matrix contains NaN or infinite values")
    eye = np.einsum("...ji,...jk->...ik", R, R)
    if np.abs(eye - np.eye(3)).max() > tolerances.ORTHONORMAL or np.any(np.linalg.det(R) < 0):
        raise ValueError("matrix is not a proper rotation (orthonormal, det +1)")
    return R


def band_matrices(R, order: int) -> list[np.ndarray]:
    """Per-band SH rotation matrices.

    Parameters
    ----------
    R : (..., 3, 3) float
        Proper rotation matrices.
    order : int
        Number of bands.

    Returns
    -------
    list of (..., 2l+1, 2l+1) float64, for l = 0 .. order-1, in our (CS-phase) basis.
    """
    order = sh.check_order(order)
    R = _check_rotation(R)
    batch = R.shape[:-2]
    out = [np.ones(batch + (1, 1))]
    if order == 1:
        return out
    # Band 1 without CS phase: coefficient order (m=-1,0,1) ~ (y, z, x).
    perm = [1, 2, 0]
    r1 = R[..., perm, :][..., :, perm]
    prev = r1
    nocs = [out[0], r1]
    for l in range(2, order):
        cur = np.zeros(batch + (2 * l + 1, 2 * l + 1))
        for m in range(-l, l + 1):
            for n in range(-l, l + 1):
                cur[..., m + l, n + l] = _ir_entry(r1, prev, l, m, n)
        nocs.append(cur)
        prev = cur
    for l in range(1, order):
        s = _cs_sign(l)
        out.append(nocs[l] * s[:, None] * s[None, :])
    return out


def _ir_P(r1, prev, i, l, a, b):
    # r1 indexed [-1..1] -> [0..2]; prev is band l-1 indexed [-(l-1)..(l-1)].
    lp = l - 1
    ri1 = r1[..., i + 1, 2]
    rim1 = r1[..., i + 1, 0]
    ri0 = r1[..., i + 1, 1]
    if b == l:
        return ri1 * prev[..., a + lp, 2 * lp] - rim1 * prev[..., a + lp, 0]
    if b == -l:
        return ri1 * prev[..., a + lp, 0] + rim1 * prev[..., a + lp, 2 * lp]
    return ri0 * prev[..., a + lp, b + lp]


def _ir_entry(r1, prev, l, m, n):
    d = 1.0 if m == 0 else 0.0
    denom = (l + n) * (l - n) if abs(n) < l else (2 * l) * (2 * l - 1)
    u = math.sqrt((l + m) * (l - m) / denom)
    v = 0.5 * math.sqrt((1 + d) * (l + abs(m) - 1) * (l + abs(m)) / denom) * (1 - 2 * d)
    w = -0.5 * math.sqrt(max(l - abs(m) - 1, 0) * (l - abs(m)) / denom) * (1 - d)
    val = 0.0
    if u != 0.0:
        val = val + u * _ir_P(r1, prev, 0, l, m, n)
    if v != 0.0:
        if m == 0:
            V = _ir_P(r1, prev, 1, l, 1, n) + _ir_P(r1, prev, -1, l, -1, n)
        elif m > 0:
            d1 = 1.0 if m == 1 else 0.0
            V = _ir_P(r1, prev, 1, l, m - 1, n) * math.sqrt(1 + d1)
            if d1 == 0.0:
                V = V - _ir_P(r1, prev, -1, l, -m + 1, n)
        else:
            d1 = 1.0 if m == -1 else 0.0
            V = _ir_P(r1, prev, -1, l, -m - 1, n) * math.sqrt(1 + d1)
            if d1 == 0.0:
                V = V + _ir_P(r1, prev, 1, l, m + 1, n)
        val = val + v * V
    if w != 0.0:
        if m > 0:
            W = _ir_P(r1, prev, 1, l, m + 1, n) + _ir_P(r1, prev, -1, l, -m - 1, n)
        else:
            W = _ir_P(r1, prev, 1, l, m - 1, n) - _ir_P(r1, prev, -1, l, -m + 1, n)
        val = val + w * W
    return val


def rotation_matrix(R, order: int) -> np.ndarray:
    """Full block-diagonal ``(n², n²)`` (or ``(..., n², n²)``) SH rotation matrix for ``R``."""
    blocks = band_matrices(R, order)
    batch = blocks[0].shape[:-2]
    n2 = order * order
    D = np.zeros(batch + (n2, n2))
    for l, B in enumerate(blocks):
        s = l * l
        D[..., s : s + 2 * l + 1, s : s + 2 * l + 1] = B
    return D


def rotate(coeffs, R) -> np.ndarray:
    """Rotate coefficients ``(n²,)`` or ``(n², C)`` by one rotation ``R`` (3, 3).

    Returns the coefficients of ``f(R⁻¹ s)``, same shape, float64.
    """
    c = np.asarray(coeffs, dtype=np.float64)
    order = sh.order_of(c)
    return rotation_matrix(R, order) @ c


# ---------------------------------------------------------------------------------------
# Fast batched path: ZYZ Euler angles.


def euler_zyz_matrix(alpha, beta, gamma) -> np.ndarray:
    """``Rz(alpha) @ Ry(beta) @ Rz(gamma)`` for arrays of angles; returns (..., 3, 3)."""
    alpha, beta, gamma = np.broadcast_arrays(*(np.asarray(a, dtype=np.float64) for a in (alpha, beta, gamma)))
    ca, sa, cb, sb, cg, sg = np.cos(alpha), np.sin(alpha), np.cos(beta), np.sin(beta), np.cos(gamma), np.sin(gamma)
    R = np.empty(alpha.shape + (3, 3))
    R[..., 0, 0] = ca * cb * cg - sa * sg
    R[..., 0, 1] = -ca * cb * sg - sa * cg
    R[..., 0, 2] = ca * sb
    R[..., 1, 0] = sa * cb * cg + ca * sg
    R[..., 1, 1] = -sa * cb * sg + ca * cg
    R[..., 1, 2] = sa * sb
    R[..., 2, 0] = -sb * cg
    R[..., 2, 1] = sb * sg
    R[..., 2, 2] = cb
    return R


def rotate_z_batch(coeffs: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rotate ``(B, n², ...)`` coefficients about +Z by per-item angles ``(B,)``.

    For each band and ``m > 0``: ``c'_m = c_m cos mα − c_-m sin mα``,
    ``c'_-m = c_m sin mα + c_-m cos mα``. Written as ``c·cos(|m|α) + c[partner]·(±sin(|m|α))``
    over all coefficients at once: six numpy calls whatever the order (a loop over (l, m)
    pairs issued ~70 tiny calls at order 4, which held the GIL between ray batches).
    """
    c = np.asarray(coeffs)
    order = sh.order_of(c[0]) if c.ndim > 1 else sh.order_of(c)
    cos_col, sin_col, partner = _z_tables(order)
    ang = np.asarray(angle, dtype=np.float64).reshape(-1, 1) * np.arange(order)  # (B, order): m·α
    cs = np.cos(ang).astype(c.dtype, copy=False)
    sn = np.sin(ang).astype(c.dtype, copy=False)
    cos_i = cs[:, cos_col]  # (B, n²): cos(|m|α) per coefficient
    sin_i = np.concatenate([-sn, sn], axis=1)[:, sin_col]  # -sin(mα) for m > 0, +sin(|m|α) for m < 0
    if c.ndim > 2:
        cos_i = cos_i.reshape(cos_i.shape + (1,) * (c.ndim - 2))
        sin_i = sin_i.reshape(cos_i.shape)
    out = c * cos_i
    out += c[:, partner] * sin_i
    return out


@functools.lru_cache(maxsize=None)
def _z_tables(order: int):
    """Index tables of :func:`rotate_z_batch` per coefficient ``(l, m)``: the column of
    ``cos(|m|α)`` in the (B, order) cosine table, the column of its signed sine in the
    (B, 2·order) table ``[-sin(mα), +sin(mα)]`` (m = 0 reads sin 0 = 0), and the index of
    the partner coefficient ``(l, -m)``."""
    cos_col, sin_col, partner = [], [], []
    for l in range(order):
        for m in range(-l, l + 1):
            cos_col.append(abs(m))
            sin_col.append(m if m >= 0 else order - m)
            partner.append(sh.index(l, -m))
    return np.array(cos_col), np.array(sin_col), np.array(partner)


@functools.lru_cache(maxsize=None)
def _x90_blocks(order: int):
    rx_p = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])  # Rx(+90°)
    return rotation_matrix(rx_p, order), rotation_matrix(rx_p.T, order)


def rotate_zyz_batch(coeffs: np.ndarray, alpha, beta, gamma) -> np.ndarray:
    """Apply ``D(Rz(α) Ry(β) Rz(γ))`` to a batch of coefficient vectors.

    Parameters
    ----------
    coeffs : (B, n²) or (B, n², C) float
    alpha, beta, gamma : (B,) float, radians

    Returns
    -------
    Same shape and dtype as ``coeffs``.

    ``Ry(β) = Rx(-90°) Rz(β) Rx(+90°)``, applied right to left. Everything runs on the
    coefficient-major layout ``(n², B, C)`` (long inner loops, one transpose in and one out)
    and in a fixed order of elementwise operations — no BLAS — so an item's result does not
    depend on the batch it shares nor on the CPU (see :func:`apply_matrix`).
    """
    c = np.asarray(coeffs)
    if c.dtype.kind != "f":
        c = c.astype(np.float64)
    B, n2 = c.shape[:2]
    order = sh.order_of(c[0])
    dxp, dxm = _x90_blocks(order)
    sp, sm = _x90_spans(order)
    X = np.ascontiguousarray(np.moveaxis(c, 1, 0)).reshape(n2, -1)  # (n², B·K)
    K = X.shape[1] // max(B, 1)
    Y = np.empty_like(X)  # three work buffers for the five steps: no temporaries
    T = np.empty_like(X)
    _rotate_z_t(X, Y, T, np.asarray(gamma), order, K)
    _apply_t(dxp.astype(c.dtype), sp, Y, X, T)
    _rotate_z_t(X, Y, T, np.asarray(beta), order, K)
    _apply_t(dxm.astype(c.dtype), sm, Y, X, T)
    _rotate_z_t(X, Y, T, np.asarray(alpha), order, K)
    return np.ascontiguousarray(np.moveaxis(Y.reshape((n2, B) + c.shape[2:]), 0, 1))


def _rotate_z_t(X: np.ndarray, out: np.ndarray, tmp: np.ndarray, angle, order: int, K: int = 1):
    """:func:`rotate_z_batch` on the coefficient-major layout ``X (n², B·K)`` into ``out``
    (``tmp``: scratch of the same shape)."""
    cos_col, sin_col, partner = _z_tables(order)
    ang = np.arange(order, dtype=np.float64)[:, None] * np.asarray(angle, dtype=np.float64).reshape(1, -1)
    cs = np.cos(ang).astype(X.dtype, copy=False)
    sn = np.sin(ang).astype(X.dtype, copy=False)
    cos_i = cs[cos_col]  # (n², B): cos(|m|α)
    sin_i = np.concatenate([-sn, sn], axis=0)[sin_col]  # -sin(mα) for m > 0, +sin(|m|α) for m < 0
    if K > 1:
        cos_i = np.repeat(cos_i, K, axis=1)
        sin_i = np.repeat(sin_i, K, axis=1)
    np.multiply(X, cos_i, out=out)
    np.take(X, partner, axis=0, out=tmp)
    tmp *= sin_i
    out += tmp


def _apply_t(D: np.ndarray, spans, X: np.ndarray, out: np.ndarray | None = None, tmp: np.ndarray | None = None):
    """``D @ X`` on the coefficient-major layout ``X (n², N)`` (into ``out`` if given): per
    input coefficient ``j`` (ascending) one multiply-add over the rows ``lo:hi`` its column
    reaches."""
    out = np.zeros_like(X) if out is None else out
    out[...] = 0.0
    tmp = np.empty_like(X) if tmp is None else tmp
    for j, (lo, hi) in enumerate(spans):
        if lo == hi:
            continue
        w = tmp[: hi - lo]
        np.multiply(D[lo:hi, j, None], X[j][None, :], out=w)
        out[lo:hi] += w
    return out


@functools.lru_cache(maxsize=None)
def _x90_spans(order: int):
    return tuple(tuple(_column_spans(D)) for D in _x90_blocks(order))


def apply_matrix(D: np.ndarray, t: np.ndarray) -> np.ndarray:
    """``D @ t[b]`` for every item of ``(B, n²)`` or ``(B, n², C)``, in ``t``'s dtype.

    A fixed-order sum, not BLAS: output ``i`` is ``Σ_j D[i, j] t[j]`` added over ascending
    ``j`` by elementwise multiply-adds, so an item's result never depends on how many items
    share the call (chunking) nor on the CPU's BLAS kernel (FMA or not), which a ``t @ D.T``
    did. One multiply-add per input coefficient over the rows it reaches (its band for the
    block-diagonal SH rotations), run on the transposed layout (long inner loops).
    """
    D = np.asarray(D)
    t = np.asarray(t)
    n2 = t.shape[1]
    if D.shape != (n2, n2):
        raise ValueError(f"matrix of shape {D.shape} cannot act on {n2} coefficients")
    dt = np.result_type(D.dtype, t.dtype) if t.dtype.kind != "f" else t.dtype
    tt = np.ascontiguousarray(np.moveaxis(t, 1, 0).reshape(n2, -1), dtype=dt)  # (n², B·C)
    out = _apply_t(D.astype(dt, copy=False), tuple(_column_spans(D)), tt)  # (n², B·C)
    return np.ascontiguousarray(np.moveaxis(out.reshape((n2, t.shape[0]) + t.shape[2:]), 0, 1))


def _column_spans(D: np.ndarray):
    """``(lo, hi)`` per column of ``D``: the row range holding its non-zeros (``lo == hi``
    for an all-zero column)."""
    nz = np.asarray(D) != 0
    n = nz.shape[0]
    lo = np.argmax(nz, axis=0)
    hi = n - np.argmax(nz[::-1], axis=0)
    empty = ~nz.any(axis=0)
    lo[empty] = 0
    hi[empty] = 0
    return zip(lo.tolist(), hi.tolist())
