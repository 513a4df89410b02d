"""Where a product's sample points come from: :class:`SamplePoints`.

A product integrates over "points with normals", not over vertices: vertices of the scene's
meshes (:func:`vertex_points`) or texels of a UV layout (:func:`make_points` with domain
``"texel"``, from ``core.uv_raster``); a volume's grid points have no normals and stay in
``core.volume.Grid``.
Every estimator reads only these arrays (``P`` points)::

    positions  (P, 3) float64  world frame of the bake
    normals    (P, 3) float64  unit, or zero (no normal: the point gets zero)
    albedo     (P, 3) float32  reflectance used where the product folds albedo in
    eps        (P,)   float64  ray-origin offset (world units), see ``docs/conventions.md``
    twist      (P,)   float64  per-point rotation of the shared sample set about the normal
    vertex_ids (P,)   int64    global scene vertex of each point (vertex domain), else None
"""
from __future__ import annotations

import dataclasses

import numpy as np

from . import frames
from .scene import PreparedScene


@dataclasses.dataclass
class SamplePoints:
    domain: str
    positions: np.ndarray
    normals: np.ndarray
    albedo: np.ndarray
    eps: np.ndarray
    twist: np.ndarray
    vertex_ids: np.ndarray | None = None

    def __len__(self):
        return len(self.positions)


def vertex_points(scene: PreparedScene, mask: np.ndarray, seed: int) -> SamplePoints:
    """The scene vertices selected by ``mask`` (Vall,) bool, in global vertex order.

    The twist of a vertex depends only on its global id and the seed, so a vertex's rays do
    not change when other meshes are added as receivers or reflectors.
    """
    ids = np.flatnonzero(mask)
    twist = frames.twist_angles(scene.vertex_count, seed)[ids]
    return SamplePoints("vertex", scene.positions[ids], scene.normals[ids], scene.albedo[ids],
                        scene.eps[ids], twist, ids)


def concat_points(parts) -> SamplePoints:
    """One :class:`SamplePoints` from several, in order; ``vertex_ids`` is -1 for points that
    are not scene vertices."""
    ids = [p.vertex_ids if p.vertex_ids is not None else np.full(len(p), -1, np.int64) for p in parts]
    return SamplePoints("mixed" if len({p.domain for p in parts}) > 1 else parts[0].domain,
                        np.concatenate([p.positions for p in parts]), np.concatenate([p.normals for p in parts]),
                        np.concatenate([p.albedo for p in parts]), np.concatenate([p.eps for p in parts]),
                        np.concatenate([p.twist for p in parts]), np.concatenate(ids))


def make_points(domain: str, positions, normals, albedo, eps, seed: int, stream: int = 1) -> SamplePoints:
    """Points that are not scene vertices (texels, grid points): arrays as in the module
    docstring (albedo (P, 3) or broadcastable, eps (P,) or scalar). The twists come from
    their own random stream (``stream``) so they never repeat the vertices' twists."""
    pos = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    n = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
    if n.shape != pos.shape:
        raise ValueError(f"normals must have shape {pos.shape}, got {n.shape}")
    ln = np.linalg.norm(n, axis=1, keepdims=True)
    n = np.where(ln > 0, n / np.where(ln > 0, ln, 1.0), 0.0)
    P = len(pos)
    alb = np.broadcast_to(np.asarray(albedo, dtype=np.float32), (P, 3)).copy()
    e = np.broadcast_to(np.asarray(eps, dtype=np.float64), (P,)).copy()
    twist = np.random.default_rng([seed, 0x7157, stream]).random(P) * (2.0 * np.pi)
    return SamplePoints(domain, pos, n, alb, e, twist, None)
