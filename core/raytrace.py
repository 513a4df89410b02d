"""Batched ray queries against a triangle scene: embreex when available, numpy otherwise.

The scene is re-centred and scaled to a unit-diagonal box before it is handed to the
float32 tracer: Embree works in float32, and geometry far from the origin would lose
precision (trimesh's ray_pyembree does the same). Origins and ``tfar`` are transformed
into that frame; distances ``t`` are returned in the caller's units.

Both backends answer two queries, in bounded-memory chunks:

- :meth:`RayEngine.occluded`: any hit with ``0 < t < tfar``;
- :meth:`RayEngine.intersect`: closest hit as :class:`Hits` (primitive, barycentrics, t);
- :meth:`RayEngine.closest_prim`: the closest hit's primitive only (Embree's cheapest
  closest-hit query: no per-ray output records; barycentrics, where needed, come from
  :func:`barycentrics` on the few rays that hit).

Every triangle is two-sided for the tracer; front/back decisions belong to the caller.
At the limit the backends differ: Embree also counts a hit at exactly ``t = 0`` (a ray that
starts on a triangle), the numpy tracer does not. The bake relies on neither: its ray set-up
keeps origins off the surfaces a point touches (``docs/conventions.md``, "Ray origins").
"""
from __future__ import annotations

import logging
import warnings
from typing import NamedTuple

import numpy as np

_logger = logging.getLogger(__name__)

try:  # embreex ships wheels for linux-x64, windows-x64 and macOS arm64 only
    from embreex import rtcore_scene as _rs
    from embreex.mesh_construction import TriangleMesh as _TriangleMesh

    HAVE_EMBREE = True
except Exception:  # pragma: no cover - exercised on platforms without the wheel
    HAVE_EMBREE = False

CHUNK_RAYS = 1 << 18


class Hits(NamedTuple):
    """Closest-hit records for N rays.

    prim : (N,) int32, triangle index, -1 for a miss.
    u, v : (N,) float32, barycentrics: hit = (1-u-v)·v0 + u·v1 + v·v2.
    t : (N,) float32, distance along the (unit) direction, inf for a miss.
    """

    prim: np.ndarray
    u: np.ndarray
    v: np.ndarray
    t: np.ndarray


class RayEngine:
    """Ray tracer over one triangle soup.

    Parameters
    ----------
    vertices : (V, 3) float
    faces : (F, 3) int
    backend : "auto" | "embree" | "numpy"
    """

    def __init__(self, vertices, faces, backend: str = "auto"):
        v = np.asarray(vertices, dtype=np.float64)
        f = np.asarray(faces, dtype=np.int64)
        if v.ndim != 2 or v.shape[1] != 3 or f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
            raise ValueError("ray engine needs vertices (V, 3) and at least one triangle (F, 3)")
        lo, hi = v.min(axis=0), v.max(axis=0)
        self.center = (lo + hi) / 2.0
        diag = float(np.linalg.norm(hi - lo))
        self.scale = 1.0 / diag if diag > 0 else 1.0
        self.diagonal = diag
        local = ((v - self.center) * self.scale).astype(np.float32)
        self._local, self._faces = local, f
        if backend == "auto":
            backend = "embree" if HAVE_EMBREE else "numpy"
        if backend == "embree":
            if not HAVE_EMBREE:
                raise ValueError("embreex is not installed; use backend='numpy'")
            self._scene = _rs.EmbreeScene()
            # Indexed geometry: embreex copies a triangle soup twice as slowly (2.6 s vs 1.3 s
            # for 2 M triangles; the BVH build itself is 0.5 s). primID/u/v are unchanged.
            _TriangleMesh(self._scene, np.ascontiguousarray(local), np.ascontiguousarray(f, dtype=np.int32))
            self._np = None
        elif backend == "numpy":
            if HAVE_EMBREE is False:
                warnings.warn(
                    "embreex is not available on this platform: using the pure-numpy ray tracer, "
                    "which is much slower", RuntimeWarning, stacklevel=2)
            from .raytrace_numpy import NumpyTracer

            self._np = NumpyTracer(local, f)
            self._scene = None
        else:
            raise ValueError(f"unknown ray backend {backend!r}")
        self.backend = backend

    # -- helpers -------------------------------------------------------------------------
    def to_local(self, points) -> np.ndarray:
        """``(N, 3) float32`` points in the tracer's centred, unit-diagonal frame."""
        return ((np.asarray(points, dtype=np.float64) - self.center) * self.scale).astype(np.float32)

    def _to_local(self, origins, dirs, tfar, local=False):
        if local:  # hot path: the caller already works in the tracer frame, skip a copy
            o = np.ascontiguousarray(origins, dtype=np.float32)
        else:
            o = self.to_local(origins)
        d = np.asarray(dirs, dtype=np.float32)
        if tfar is None:
            tf = None
        else:
            tf = np.broadcast_to(np.asarray(tfar, dtype=np.float64) * (1.0 if local else self.scale), (len(o),))
            tf = np.ascontiguousarray(np.minimum(tf, 3.0e38), dtype=np.float32)
        return o, np.ascontiguousarray(d), tf

    def occluded(self, origins, dirs, tfar=None, local=False) -> np.ndarray:
        """``(N,) bool``: does the ray ``o + t·d`` hit anything with ``0 < t < tfar``?

        origins, dirs : (N, 3) float; dirs should be unit length. tfar : None, float or (N,).
        local : origins and tfar are already in the tracer frame (:meth:`to_local`).
        """
        o, d, tf = self._to_local(origins, dirs, tfar, local)
        n = len(o)
        out = np.empty(n, dtype=bool)
        for s in range(0, n, CHUNK_RAYS):
            e = min(n, s + CHUNK_RAYS)
            if self._scene is not None:
                if tf is None:
                    r = self._scene.run(o[s:e], d[s:e], query="OCCLUDED")
                else:
                    r = self._scene.run(o[s:e], d[s:e], dists=tf[s:e], query="OCCLUDED")
                out[s:e] = r != -1
            else:
                out[s:e] = self._np.occluded(o[s:e], d[s:e], None if tf is None else tf[s:e])
        return out

    def closest_prim(self, origins, dirs, local=False, tfar=None) -> np.ndarray:
        """``(N,) int32``: triangle of the closest hit with ``0 < t < tfar``, -1 for a miss."""
        o, d, tf = self._to_local(origins, dirs, tfar, local)
        n = len(o)
        prim = np.empty(n, dtype=np.int32)
        for s in range(0, n, CHUNK_RAYS):
            e = min(n, s + CHUNK_RAYS)
            if self._scene is not None:
                kw = {} if tf is None else {"dists": tf[s:e]}
                prim[s:e] = self._scene.run(o[s:e], d[s:e], query="INTERSECT", **kw)
            else:
                prim[s:e] = self._np.intersect(o[s:e], d[s:e], None if tf is None else tf[s:e])[0]
        prim[prim < 0] = -1
        return prim

    def local_triangles(self, prim) -> np.ndarray:
        """``(N, 3, 3) float32`` corners of triangles ``prim`` in the tracer frame."""
        return self._local[self._faces[prim]]

    def intersect(self, origins, dirs, tfar=None, local=False) -> Hits:
        """Closest hits for ``(N, 3)`` rays; see :class:`Hits` (``t`` in the caller's units,
        or tracer units when ``local``)."""
        o, d, tf = self._to_local(origins, dirs, tfar, local)
        n = len(o)
        prim = np.empty(n, dtype=np.int32)
        u = np.empty(n, dtype=np.float32)
        v = np.empty(n, dtype=np.float32)
        t = np.empty(n, dtype=np.float32)
        for s in range(0, n, CHUNK_RAYS):
            e = min(n, s + CHUNK_RAYS)
            if self._scene is not None:
                kw = {} if tf is None else {"dists": tf[s:e]}
                r = self._scene.run(o[s:e], d[s:e], query="INTERSECT", output=1, **kw)
                prim[s:e] = r["primID"]
                u[s:e], v[s:e], t[s:e] = r["u"], r["v"], r["tfar"]
            else:
                p, uu, vv, tt = self._np.intersect(o[s:e], d[s:e], None if tf is None else tf[s:e])
                prim[s:e], u[s:e], v[s:e], t[s:e] = p, uu, vv, tt
        miss = prim < 0
        prim[miss] = -1
        if not local:
            t = (t / self.scale).astype(np.float32)
        t[miss] = np.inf
        return Hits(prim, u, v, t)


def barycentrics(corners: np.ndarray, origins: np.ndarray, dirs: np.ndarray):
    """Barycentrics ``(u, v)`` (N,) float32 of where rays meet the planes of their triangles.

    corners : (N, 3, 3) float32 triangle corners v0, v1, v2; origins, dirs : (N, 3) float32.
    Möller–Trumbore without the inside test (the tracer already decided the hit): the point
    is ``(1-u-v)·v0 + u·v1 + v·v2``. Clamped into the triangle so interpolation never
    extrapolates on float32 round-off. Written per component: ``np.cross``/``einsum`` on
    (N, 3) rows cost 4x more.
    """
    c = np.ascontiguousarray(corners.transpose(2, 1, 0))  # (xyz, corner, N)
    d = np.ascontiguousarray(dirs.T)
    o = np.ascontiguousarray(origins.T)
    e1 = c[:, 1] - c[:, 0]
    e2 = c[:, 2] - c[:, 0]
    tv = o - c[:, 0]
    pv = (d[1] * e2[2] - d[2] * e2[1], d[2] * e2[0] - d[0] * e2[2], d[0] * e2[1] - d[1] * e2[0])
    det = e1[0] * pv[0] + e1[1] * pv[1] + e1[2] * pv[2]
    det[det == 0] = np.float32(1e-30)
    inv = np.float32(1.0) / det
    u = (tv[0] * pv[0] + tv[1] * pv[1] + tv[2] * pv[2]) * inv
    qv = (tv[1] * e1[2] - tv[2] * e1[1], tv[2] * e1[0] - tv[0] * e1[2], tv[0] * e1[1] - tv[1] * e1[0])
    v = (d[0] * qv[0] + d[1] * qv[1] + d[2] * qv[2]) * inv
    np.clip(u, 0.0, 1.0, out=u)
    np.clip(v, 0.0, 1.0, out=v)
    over = u + v > 1.0
    if np.any(over):
        s = (u + v)[over]
        u[over] /= s
        v[over] /= s
    return u.astype(np.float32, copy=False), v.astype(np.float32, copy=False)


# Layout of a face record (:func:`face_records`): what a hit needs to be located in its triangle.
RECORD_NORMAL, RECORD_V0, RECORD_C1, RECORD_C2 = slice(0, 3), slice(3, 6), slice(6, 9), slice(9, 12)


def face_records(corners: np.ndarray) -> np.ndarray:
    """``(F, 12) float32`` per triangle, in the frame of ``corners``: the unnormalised normal
    ``n = e1 × e2``, the corner ``v0`` and the dual edge vectors ``c1 = (e2 × n)/|n|²``,
    ``c2 = (n × e1)/|n|²`` (``e1 = v1 − v0``, ``e2 = v2 − v0``), so that a point ``x`` of the
    plane has barycentrics ``u = (x − v0)·c1``, ``v = (x − v0)·c2``. Computed once, in float32
    like the tracer; a hit then needs one 48-byte gather and a few dot products
    (:func:`hit_barycentrics`).

    corners : (F, 3, 3) float, triangles v0, v1, v2 (non-degenerate).
    """
    ct = np.ascontiguousarray(np.asarray(corners, dtype=np.float32).transpose(1, 2, 0))  # (corner, xyz, F)
    v0 = ct[0]
    e1 = ct[1] - v0
    e2 = ct[2] - v0

    def cross(a, b):  # rows x, y, z: written out (np.cross on (F, 3) rows costs 3x)
        return np.stack([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])

    n = cross(e1, e2)
    nn = n[0] * n[0] + n[1] * n[1] + n[2] * n[2]
    inv = np.divide(np.float32(1.0), nn, out=np.zeros_like(nn), where=nn > 0)  # degenerate: barycentrics 0
    out = np.concatenate([n, v0, cross(e2, n) * inv, cross(n, e1) * inv])  # (12, F)
    return np.ascontiguousarray(out.T)


def hit_barycentrics(records: np.ndarray, origins: np.ndarray, dirs: np.ndarray):
    """Where rays meet the planes of their hit triangles.

    records : (H, 12) float32 face records of the hit triangles (:func:`face_records`);
    origins, dirs : (H, 3) float32, same frame. Returns ``dn (H,)`` = d·n (negative: the ray
    met the front side) and barycentrics ``u, v (H,)`` float32, clamped into the triangle so
    interpolation never extrapolates on float32 round-off. Equal to :func:`barycentrics` on
    the same hits up to float32 round-off.
    """
    dot = "ij,ij->i"
    n = records[:, RECORD_NORMAL]
    dn = np.einsum(dot, dirs, n)
    r = origins - records[:, RECORD_V0]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = -np.einsum(dot, r, n) / dn
    t[~np.isfinite(t)] = 0.0  # a ray parallel to its plane (grazing): take the origin's projection
    r += t[:, None] * dirs  # x − v0
    u = np.einsum(dot, r, records[:, RECORD_C1])
    v = np.einsum(dot, r, records[:, RECORD_C2])
    np.clip(u, 0.0, 1.0, out=u)
    np.clip(v, 0.0, 1.0, out=v)
    s = u + v
    over = s > 1.0
    if np.any(over):
        u[over] /= s[over]
        v[over] /= s[over]
    return dn, u, v
