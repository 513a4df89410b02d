"""Sums of sample weights that come out the same on every CPU, for any chunking.

A bake's Monte-Carlo sums are ``Σ_k V_k w_k`` with ``V_k ∈ {0, 1}`` (occluded or not, escaped or
not) and fixed per-sample weights ``w_k`` (``w_k Y_i(ω_k)``, ``w_k``, …). Done as a float32
BLAS product, each row was rounded in an order that depends on the kernel (Haswell's FMA
kernels, Sandybridge's, Prescott's) and on how many rows shared the call, so a bake changed with
its chunk size, worker count and CPU.

Here the weights are rounded once, per column, onto a binary grid ``q·ℤ`` coarse enough that
every partial sum of any subset of a column is an integer multiple of ``q`` below ``2^52 q``
(:func:`exact_table`). Every such sum is then exact in float64, so it has one value whatever
the order of additions, the blocking, FMA or not: ``mask @ table`` (:func:`masked_sums`) may
run on any BLAS and still gives the same bits. The rounding moves a weight by at most
``q/2 ≤ 2^-52 Σ_k |w_k|``, far below float32 resolution of the result.
"""
from __future__ import annotations

import threading

import numpy as np

_MANTISSA = 52  # partial sums stay below 2^52 grid steps: exactly representable in float64


def exact_table(weights: np.ndarray) -> np.ndarray:
    """``(S, K)`` float64 copy of ``weights`` with column ``j`` rounded to multiples of a power
    of two ``q_j ≥ Σ_k |w_kj| · 2^-52``: any sum of its entries down a column is exact."""
    w = np.asarray(weights, dtype=np.float64)
    if w.ndim != 2 or not np.all(np.isfinite(w)):
        raise ValueError("sample weights must be a finite (S, K) table")
    total = np.abs(w).sum(axis=0)
    exp = np.where(total > 0, np.ceil(np.log2(np.where(total > 0, total, 1.0))), 0.0)
    q = np.ldexp(1.0, (exp - _MANTISSA).astype(np.int64))
    return np.round(w / q) * q


def masked_sums(mask: np.ndarray, table: np.ndarray) -> np.ndarray:
    """``(P, K)`` float64 ``Σ_k mask[p, k] · table[k, :]``, exact (so identical on every CPU
    and for every row count): ``mask`` (P, S) of 0/1, ``table`` from :func:`exact_table`."""
    return np.asarray(mask).astype(np.float64) @ table


# ------------------------------------------------------------------ exact products of real data
# ``A @ B`` with ``A`` (R, S) data (the gathered surface transfer at a probe's S ray hits) and
# ``B`` (S, N) a fixed table (``w Y_a(ω_k)``), after the error-free splitting of Ozaki et al.
# ("Error-free transformations of matrix multiplication by using fast routines of matrix
# multiplication and its applicability", Numer. Algorithms 59, 2012). Each row of ``A`` is
# rounded to ``a`` bits below its row's largest power of two (an integer after an exact
# power-of-two scaling); ``B`` is cut once into ``n`` column slices of ``b`` bits each below
# its column's largest power of two. With ``S · 2^(a+b) ≤ 2^53`` every product and partial sum
# of one slice's product is an integer multiple of one grid step below 2^53 steps: exact in
# float64 on any BLAS, in any order and blocking, FMA or not. The slices' exact sums are then
# added in a fixed order. ``A`` keeps ``a = 26`` bits below its row maximum (float32 has 24),
# ``B`` ``n·b ≥ 30`` bits below its column maximum.
_A_BITS = 26
_B_BITS = 30


def product_bits(samples: int) -> tuple:
    """``(a, b, n)`` for products over ``samples`` terms: bits of ``A``, bits of one slice of
    ``B``, number of slices of ``B`` (``samples · 2^(a+b) ≤ 2^53``)."""
    budget = _MANTISSA + 1 - max(1, int(samples) - 1).bit_length()  # ≥ 33 for S ≤ 2^20
    b = budget - _A_BITS
    if b < 4:
        raise ValueError(f"{samples} terms are too many for an exact product (at most 2^23)")
    return _A_BITS, b, -(-_B_BITS // b)


def product_table(table: np.ndarray) -> np.ndarray:
    """``(S, n·N)`` float64 slices ``[B_1 | … | B_n]`` of a fixed ``(S, N)`` table (``Σ_j B_j``
    is the table to ``n·b`` bits below each column's largest power of two, :func:`product_bits`):
    the ``table`` of :func:`exact_products`."""
    w = np.asarray(table, dtype=np.float64)
    if w.ndim != 2 or not np.all(np.isfinite(w)):
        raise ValueError("the product table must be a finite (S, N) array")
    _, b, n = product_bits(w.shape[0])
    e = np.frexp(np.abs(w).max(axis=0))[1]  # max |w| < 2^e per column
    rest, parts = w.copy(), []
    for j in range(n):
        q = np.ldexp(1.0, e - (j + 1) * b)
        parts.append(np.round(rest / q) * q)
        rest -= parts[-1]
    return np.concatenate(parts, axis=1)


def exact_products(a: np.ndarray, table: np.ndarray) -> np.ndarray:
    """``(R, N)`` float64 ``a @ B`` with ``a`` (R, S) finite floats and ``table`` the slices of
    ``B`` from :func:`product_table`: the same bits on every CPU and BLAS kernel, for any rows
    around (each row depends on itself only). ``a`` is rounded at ``2^-27`` of its row's
    largest entry (float32 rounds at ``2^-24`` of each entry). One float64 BLAS product (all
    slices at once) per block of rows, in a per-thread scratch buffer (a fresh one costs page
    faults on every call)."""
    a = np.asarray(a)
    R, S = a.shape
    abits, _, n = product_bits(S)
    N = table.shape[1] // n
    out = np.empty((R, N))
    rows = max(1, _BLOCK // max(S, 1))  # blocks of rows: the scratch stays in cache
    x_all = _scratch(min(R, rows) * S)
    for r0 in range(0, R, rows):
        blk = a[r0: r0 + rows]
        m = len(blk)
        top = np.maximum(blk.max(axis=1), -blk.min(axis=1)).astype(np.float64) if S else np.zeros(m)
        e = np.frexp(top)[1][:, None]  # |a[r]| < 2^e[r] (e = 0 for a zero row)
        x = x_all[: m * S].reshape(m, S)
        np.multiply(blk, np.ldexp(1.0, abits - e), out=x)  # exact power-of-two scaling: |x| < 2^a
        np.rint(x, out=x)
        parts = x @ table  # (m, n·N): each slice's sums exact (integers × its grid, below 2^53 steps)
        o = out[r0: r0 + m]
        o[...] = parts[:, :N]
        for j in range(1, n):  # fixed order: slice 1, 2, …
            o += parts[:, j * N: (j + 1) * N]
        o *= np.ldexp(1.0, e - abits)  # exact power-of-two scaling back
    return out


_BLOCK = 1 << 17  # float64 entries of a block of rows (1 MiB)
_SCRATCH = threading.local()


def _scratch(size: int) -> np.ndarray:
    """A float64 work array of at least ``size`` elements, kept per thread (bounded by the
    largest call a thread has seen)."""
    buf = getattr(_SCRATCH, "buf", None)
    if buf is None or buf.size < size:
        buf = np.empty(size)
        _SCRATCH.buf = buf
    return buf
