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
