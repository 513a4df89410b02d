"""Mesh validation and derived per-vertex quantities (normals, local edge scale)."""
from __future__ import annotations

import numpy as np

from . import tolerances


def validate(name: str, positions, faces) -> tuple[np.ndarray, np.ndarray]:
    """Check and convert a triangle mesh.

    Returns ``positions (V,3) float64`` and ``faces (F,3) int64``; raises ``ValueError``
    with the mesh name and the reason for anything unusable.
    """
    p = np.asarray(positions, dtype=np.float64)
    f = np.asarray(faces)
    if p.ndim != 2 or p.shape[1] != 3:
        raise ValueError(f"mesh {name!r}: positions must have shape (V, 3), got {p.shape}")
    if len(p) == 0:
        raise ValueError(f"mesh {name!r} is empty (no vertices)")
    if f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
        raise ValueError(f"mesh {name!r} has no triangles (faces must be (F, 3), got {f.shape}); "
                         "triangulate n-gons first (core.meshprep.triangulate_polygons)")
    if not np.issubdtype(f.dtype, np.integer):
        raise ValueError(f"mesh {name!r}: face indices must be integers")
    if not np.all(np.isfinite(p)):
        bad = int((~np.isfinite(p)).any(axis=1).sum())
        raise ValueError(f"mesh {name!r} has {bad} vertices with NaN or infinite coordinates")
    f = f.astype(np.int64)
    if f.min() < 0 or f.max() >= len(p):
        raise ValueError(f"mesh {name!r}: face index out of range 0..{len(p) - 1}")
    return p, f


def triangulate_polygons(loop_start, loop_total, corner_verts) -> np.ndarray:
    """Fan-triangulate polygons given Blender-style arrays; returns ``(T, 3) int64``.

    Polygons with fewer than 3 corners are dropped.
    """
    start = np.asarray(loop_start, dtype=np.int64)
    total = np.asarray(loop_total, dtype=np.int64)
    cv = np.asarray(corner_verts, dtype=np.int64)
    keep = total >= 3
    start, total = start[keep], total[keep]
    ntri = total - 2
    poly = np.repeat(np.arange(len(start)), ntri)
    k = np.arange(ntri.sum()) - np.repeat(np.cumsum(ntri) - ntri, ntri)
    s = start[poly]
    return np.stack([cv[s], cv[s + k + 1], cv[s + k + 2]], axis=1)


def face_normals(p: np.ndarray, f: np.ndarray) -> np.ndarray:
    """Unnormalised face normals ``(F, 3)`` (length = 2 × area), CCW winding = front."""
    # np.take, not p[f[:, k]]: row gathers ~2x faster. Written out: np.cross's axis handling
    # costs ~3x on millions of faces.
    p0 = np.take(p, f[:, 0], axis=0)
    a = np.take(p, f[:, 1], axis=0) - p0
    b = np.take(p, f[:, 2], axis=0) - p0
    out = np.empty_like(a)
    out[:, 0] = a[:, 1] * b[:, 2] - a[:, 2] * b[:, 1]
    out[:, 1] = a[:, 2] * b[:, 0] - a[:, 0] * b[:, 2]
    out[:, 2] = a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]
    return out


def row_norms(v: np.ndarray) -> np.ndarray:
    """Euclidean length of each row of ``(N, 3)`` (faster than ``np.linalg.norm(axis=1)``)."""
    return np.sqrt(np.einsum("ij,ij->i", v, v))


def vertex_normals(p: np.ndarray, f: np.ndarray, fn: np.ndarray | None = None) -> np.ndarray:
    """Area-weighted unit vertex normals ``(V, 3) float64``; zero for loose vertices or
    vertices whose faces all have zero area.

    Scale-free: the summed face normals (length 2 × area) are scaled by a power of two that
    brings the mesh's extent to [0.5, 1) before the degenerate test, so a mesh 10⁻¹² units
    across gets the normals of the same mesh 1 unit across (the scaling is exact: for
    unit-sized meshes the result is bit for bit what it was)."""
    if fn is None:
        fn = face_normals(p, f)
    idx = f.reshape(-1)
    n = np.stack([np.bincount(idx, np.repeat(fn[:, c], 3), minlength=len(p)) for c in range(3)], axis=1)
    k = -extent_exponent(p)
    return normalize_or_zero(np.ldexp(n, 2 * k) if k else n)


def extent_exponent(p: np.ndarray) -> int:
    """``e`` with the mesh's largest bounding-box side in [2^(e-1), 2^e) (0 for a point)."""
    if len(p) == 0:
        return 0
    ext = float(np.max(np.max(p, axis=0) - np.min(p, axis=0)))
    return int(np.frexp(ext)[1]) if ext > 0 and np.isfinite(ext) else 0


# Stored float32 positions must be within this fraction of the mesh's size of the float64 ones.
STORE_FLOAT32_REL = 1e-6


def storage_positions(p: np.ndarray) -> np.ndarray:
    """Positions for a file: float32 (the layout's default) unless float32 cannot hold them to
    :data:`STORE_FLOAT32_REL` of the mesh's size — a mesh far from the origin (10⁸ units away a
    float32 step is 8 units) — then float64, so a stored mesh never collapses."""
    p = np.asarray(p, dtype=np.float64)
    p32 = p.astype(np.float32)
    if len(p) == 0:
        return p32
    size = float(np.max(np.max(p, axis=0) - np.min(p, axis=0)))
    err = float(np.max(np.abs(p32.astype(np.float64) - p)))
    return p if err > STORE_FLOAT32_REL * size else p32


def normalize_or_zero(v: np.ndarray) -> np.ndarray:
    """Rows scaled to unit length; rows that are zero, tiny or non-finite become 0."""
    v = np.asarray(v, dtype=np.float64)
    ln = row_norms(v)
    ok = np.isfinite(ln) & (ln > tolerances.DEGENERATE_EDGE)
    out = np.zeros_like(v)
    out[ok] = v[ok] / ln[ok, None]
    return out


def mean_edge_length(p: np.ndarray, f: np.ndarray) -> np.ndarray:
    """Mean length of the edges around each vertex ``(V,)``; 0 for loose vertices.

    Every face edge counts at both its ends (an interior edge twice, once per face); each
    vertex is an end of two edges per face corner, so the count is twice its corner count."""
    a = f.reshape(-1)
    b = np.roll(f, -1, axis=1).reshape(-1)  # edge corner i -> i+1
    d = np.take(p, a, axis=0)  # np.take: row gathers ~2x faster than p[a]
    d -= np.take(p, b, axis=0)
    ln = row_norms(d)
    acc = np.bincount(a, ln, minlength=len(p)) + np.bincount(b, ln, minlength=len(p))
    cnt = 2.0 * np.bincount(a, minlength=len(p))
    return np.divide(acc, cnt, out=np.zeros_like(acc), where=cnt > 0)


def is_closed_oriented(f: np.ndarray) -> bool:
    """True when every directed edge appears once and its reverse once (closed, consistently
    wound two-manifold), so the signed volume is meaningful."""
    n = int(f.max()) + 1
    a = f.reshape(-1)
    b = f[:, [1, 2, 0]].reshape(-1)
    # One sort per direction instead of unique/isin: closed and consistently wound iff every
    # directed edge is unique and the reversed edges are the same multiset.
    fwd = np.sort(a * n + b)
    if np.any(fwd[1:] == fwd[:-1]):
        return False
    return bool(np.array_equal(fwd, np.sort(b * n + a)))


def signed_volume(p: np.ndarray, f: np.ndarray, fn: np.ndarray | None = None) -> float:
    """Signed volume of a closed triangle mesh (positive when normals point outwards).

    ``fn``: the face normals, if already computed (``V = Σ p0 · n_f / 6``).
    """
    if fn is None:
        fn = face_normals(p, f)
    return float(np.einsum("ij,ij->", np.take(p, f[:, 0], axis=0), fn) / 6.0)


def is_inside_out(positions: np.ndarray, faces: np.ndarray, fn: np.ndarray | None = None) -> bool:
    """A closed, consistently wound mesh whose faces all face inwards (negative volume).

    positions (V, 3) float, faces (F, 3) int, fn (F, 3) unnormalised face normals or None.
    The cheap necessary conditions first (a closed surface's area-weighted normals sum to
    zero, an inside-out one has clearly negative volume), the exact edge test last.
    """
    p = np.asarray(positions, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    fn = face_normals(p, f) if fn is None else fn
    ext = p.max(axis=0) - p.min(axis=0)
    return bool(np.linalg.norm(fn.sum(axis=0)) < tolerances.CLOSED_NORMAL_SUM * float(row_norms(fn).sum())
                and signed_volume(p, f, fn) < -tolerances.INSIDE_OUT_VOLUME * float(np.prod(ext))
                and is_closed_oriented(f))
