"""Per-point rotation frames that take the local +Z sample set onto each surface normal.

A frame is ``R = Rz(α) · Ry(β) · Rz(γ)`` with ``(β, α)`` the polar/azimuth angles of the
normal and ``γ`` a per-point twist about the normal (decorrelates the shared sample
pattern between neighbouring points). ``R @ ẑ = n``. The same angles rotate SH vectors
exactly and cheaply (:func:`core.sh_rotate.rotate_zyz_batch`).
"""
from __future__ import annotations

import threading

import numpy as np

from . import tolerances
from .sh_rotate import euler_zyz_matrix


def normal_frames(normals: np.ndarray, twist: np.ndarray):
    """Frames for unit normals.

    normals : (V, 3) float, unit length. twist : (V,) float radians.
    Returns ``alpha, beta, gamma`` (V,) float64 and ``R`` (V, 3, 3) float64.
    """
    n = np.asarray(normals, dtype=np.float64)
    beta = np.arccos(np.clip(n[:, 2], -1.0, 1.0))
    alpha = np.arctan2(n[:, 1], n[:, 0])
    gamma = np.asarray(twist, dtype=np.float64)
    return alpha, beta, gamma, euler_zyz_matrix(alpha, beta, gamma)


def rotate_directions(frames_R: np.ndarray, local_dirs: np.ndarray) -> np.ndarray:
    """``(P·S, 3) float32`` directions ``R_p @ l_k`` (point-major) of a shared local set.

    frames_R : (P, 3, 3) float32; local_dirs : (S, 3) float32. Written as three multiply-adds
    per component in a fixed order (``R[:, i, 0]·x + R[:, i, 1]·y + R[:, i, 2]·z``) rather
    than one batched ``matmul``: numpy hands that to BLAS, whose kernel (FMA or not) differs
    between CPUs, so the rays, and through grazing hits the bake, would too. Each step runs
    along the S axis (long inner loops) in per-thread scratch buffers (fresh ones cost page
    faults on every chunk).
    """
    R = np.asarray(frames_R, dtype=np.float32)
    lt = np.ascontiguousarray(np.asarray(local_dirs, dtype=np.float32).T)  # (3, S)
    P, S = R.shape[0], lt.shape[1]
    out = np.empty((P, S, 3), dtype=np.float32)
    acc, tmp = _scratch(P * S)
    acc, tmp = acc[: P * S].reshape(P, S), tmp[: P * S].reshape(P, S)
    for i in range(3):
        np.multiply(R[:, i, 0:1], lt[0][None], out=acc)
        np.multiply(R[:, i, 1:2], lt[1][None], out=tmp)
        acc += tmp
        np.multiply(R[:, i, 2:3], lt[2][None], out=tmp)
        acc += tmp
        out[:, :, i] = acc
    return out.reshape(-1, 3)


_SCRATCH = threading.local()


def _scratch(n: int):
    """Two float32 work arrays of at least ``n`` elements, kept per thread (bounded by the
    largest chunk a thread has seen)."""
    buf = getattr(_SCRATCH, "buf", None)
    if buf is None or buf[0].size < n:
        buf = (np.empty(n, dtype=np.float32), np.empty(n, dtype=np.float32))
        _SCRATCH.buf = buf
    return buf


def rows_times(a: np.ndarray, R: np.ndarray) -> np.ndarray:
    """``a @ R`` for row vectors ``a (..., 3)`` and one ``R (3, 3)``, as fixed-order
    multiply-adds in float64 (a matmul's BLAS kernel rounds differently between CPUs)."""
    a = np.asarray(a, dtype=np.float64)
    R = np.asarray(R, dtype=np.float64)
    return a[..., 0:1] * R[0] + a[..., 1:2] * R[1] + a[..., 2:3] * R[2]


def twist_angles(count: int, seed: int) -> np.ndarray:
    """Deterministic per-point twists ``(count,)`` in [0, 2π) for a seed."""
    return np.random.default_rng([seed, 0x7157]).random(count) * (2.0 * np.pi)


# ---------------------------------------------------------------- object frames
def world_rotation(matrix_world) -> np.ndarray:
    """Rotation part ``R`` (3, 3) float64 of a (4, 4) or (3, 3) world matrix.

    Polar decomposition (SVD), scale and shear removed. For a mirroring matrix (negative
    determinant) the result is an improper orthogonal matrix; :func:`sh_rotation_matrix`
    handles it. Raises ``ValueError`` for a singular (zero-scale) matrix.
    """
    m = np.asarray(matrix_world, dtype=np.float64)
    a = m[:3, :3]
    u, s, vt = np.linalg.svd(a)
    if s.min() <= tolerances.SINGULAR_SCALE * max(s.max(), 1e-300):
        raise ValueError("object matrix is singular (zero scale); cannot derive its rotation")
    return u @ vt


def sh_rotation_matrix(R, order: int) -> np.ndarray:
    """``(n², n²)`` float64 ``M`` with ``sh_rotate.rotate(c, R) == M @ c``; also for improper ``R``.

    An improper ``R = (-I)(-R)``: ``-R`` is a proper rotation and the parity ``-I`` multiplies
    band ``l`` by ``(-1)^l`` (``Y_lm(-ω) = (-1)^l Y_lm(ω)``).
    """
    from . import sh_rotate

    R = np.asarray(R, dtype=np.float64)
    if np.linalg.det(R) < 0:
        M = sh_rotate.rotation_matrix(-R, order)
        bands = np.repeat(np.arange(order), 2 * np.arange(order) + 1)
        return M * np.where(bands % 2 == 1, -1.0, 1.0)[None, :]
    return sh_rotate.rotation_matrix(R, order)


def is_identity(R, atol: float = tolerances.IDENTITY_ROTATION) -> bool:
    """True for an (unrotated) identity frame: the common case, which needs no work."""
    return bool(np.allclose(np.asarray(R, dtype=np.float64), np.eye(3), atol=atol))


def sh_to_frame(coeffs, R) -> np.ndarray:
    """SH ``(n², ...)`` given in the world frame → the frame whose world rotation is ``R``.

    That is a rotation by ``R⁻¹ = Rᵀ``: lighting rotated this way dotted with object-space
    transfer equals world lighting dotted with world-space transfer.
    """
    c = np.asarray(coeffs, dtype=np.float64)
    order = int(round(np.sqrt(c.shape[0])))
    if order * order != c.shape[0]:
        raise ValueError(f"{c.shape[0]} SH coefficients is not a square number (order²)")
    return np.tensordot(sh_rotation_matrix(np.asarray(R).T, order), c, axes=(1, 0))
