"""Using a baked probe volume: relighting, lookups with the leak rule, SH gradients, PCA, files.

Everything here works on :class:`Volume`, a baked ``volume_sh`` result in memory (from
:class:`core.volume.VolumeResult` or an npz written by :meth:`Volume.save`). Shapes use
``G = (NX, NY, NZ)`` for the grid, ``no = n_out²``, ``ni = n_in²``.

- :func:`relight`: probe radiance SH ``R = M @ L`` for every probe at once, ``(*G, no, 3)``;
  :meth:`PCA.relight` does the same from the compressed form in time ∝ the component count.
- :func:`sample` / :meth:`Volume.sample`: radiance SH at arbitrary world points, trilinear
  between the 8 probes of the cell with the weighting rule below; exact at grid points.
- :func:`gradients`: per-probe spatial gradient of the radiance SH (central differences of
  valid neighbours, Annen et al. 2004), ``(*G, 3, no, 3)``; :func:`extrapolate` applies it.
- :func:`compress`: PCA of the probe matrices with the reconstruction error.

Lookup rule (``docs/volumes.md``, "Lookup"). For a query point ``x`` (world), optional
shading normal ``n`` and view vector ``v`` (towards the viewer), in grid units ``g = (x −
lo)/spacing``:

1. bias (EEVEE): ``g += normal_bias · n_g + view_bias · v_g`` with ``n_g = normalize(n / spacing)``;
   clamped into the grid;
2. per corner ``c`` of the cell: ``w_c = t_c · f_c · V_c · B_c`` with ``t_c`` the trilinear
   weight, ``f_c = clamp(½ cos θ_c + ½)² + 0.2 + facing_bias`` (``θ_c`` between ``n_g`` and the
   grid-space direction to the corner; 1 without a normal), ``V_c = 1`` for a valid probe
   and ``LEAK_FLOOR`` for a dilated one, ``B_c = 1`` when the segment from the biased point to
   the probe (at its virtual offset) is free and ``LEAK_FLOOR`` when geometry blocks it
   (only when the volume carries its scene, see ``visibility``);
3. ``R(x) = Σ_c w_c R_c / Σ_c w_c``.

Unlike EEVEE the trilinear weight has no +0.001 floor and invalid/blocked corners are damped,
not zeroed: a lookup exactly at a grid point returns that probe (its dilated value when
invalid), and the sum never vanishes.
"""
from __future__ import annotations

import dataclasses
import json

import numpy as np

from . import sh
from .volume import Grid

LEAK_FLOOR = 1e-3  # weight factor of a dilated or occluded corner (soft zero)
NORMAL_BIAS = 0.3  # EEVEE's defaults (DNA_lightprobe_defaults.h), in grid cells
VIEW_BIAS = 0.0
FACING_BIAS = 0.5
CORNERS = np.array([(i >> 2 & 1, i >> 1 & 1, i & 1) for i in range(8)])  # (8, 3) cell corner offsets


# ------------------------------------------------------------------------------ relighting
def relight(matrix: np.ndarray, light: np.ndarray) -> np.ndarray:
    """``R[..., a, c] = Σ_b matrix[..., a, b, c] · light[b, c]``.

    matrix : (..., no, ni, 3) float32; light : (ni', 3) radiance SH with ni' ≥ ni (extra
    coefficients are ignored) or ni' < ni (missing ones are zero). Returns (..., no, 3) float32.
    One BLAS product against a block-diagonal light (a strided einsum is 2–4× slower).
    """
    M = np.asarray(matrix)
    L = np.asarray(light, dtype=np.float64)
    ni = M.shape[-2]
    if L.ndim != 2 or L.shape[1] != 3 or M.shape[-1] != 3:
        raise ValueError(f"matrix (..., n_out², n_in², 3) and light (n², 3) expected, got {M.shape} and {L.shape}")
    Lp = np.zeros((ni, 3))
    k = min(ni, L.shape[0])
    Lp[:k] = L[:k]
    Lb = np.zeros((ni, 3, 3), dtype=np.float32)
    Lb[:, [0, 1, 2], [0, 1, 2]] = Lp
    lead = M.shape[:-2]
    return (M.reshape(-1, ni * 3) @ Lb.reshape(ni * 3, 3)).reshape(lead + (3,))


# ------------------------------------------------------------------------------ PCA
@dataclasses.dataclass
class PCA:
    """``matrix ≈ mean + weights @ basis`` over probes (flattened matrices of D = no·ni·3).

    mean : (no, ni, 3) float32; basis : (K, no, ni, 3) float32 orthonormal rows (flattened);
    weights : (*G, K) float32. ``rel_error``: ‖M − M̂‖_F / ‖M‖_F over all probes;
    ``max_probe_error``: the largest per-probe ‖M_p − M̂_p‖ / ‖M_p‖; ``energy``: fraction of
    the centred variance the K components keep.
    """

    mean: np.ndarray
    basis: np.ndarray
    weights: np.ndarray
    rel_error: float
    max_probe_error: float
    energy: float

    @property
    def components(self) -> int:
        return len(self.basis)

    def reconstruct(self) -> np.ndarray:
        """(*G, no, ni, 3) float32."""
        G = self.weights.shape[:-1]
        K = self.components
        flat = self.weights.reshape(-1, K) @ self.basis.reshape(K, -1) + self.mean.reshape(1, -1)
        return flat.reshape(G + self.mean.shape).astype(np.float32)

    def relight(self, light) -> np.ndarray:
        """Probe radiance SH (*G, no, 3) straight from the compressed form:
        ``mean @ L + weights @ (basis @ L)`` — cost ∝ K, not ∝ ni."""
        G = self.weights.shape[:-1]
        mL = relight(self.mean, light)  # (no, 3)
        bL = relight(self.basis, light)  # (K, no, 3)
        out = self.weights.reshape(-1, self.components) @ bL.reshape(self.components, -1)
        return (out + mL.reshape(1, -1)).reshape(G + mL.shape).astype(np.float32)


def compress(matrix: np.ndarray, components: int) -> PCA:
    """PCA of the probe matrices (``D3DX``'s compressed volume buffers without clusters).

    matrix : (*G, no, ni, 3). components : K ≥ 1 (clamped to the rank available).
    The basis comes from the eigenvectors of the D×D covariance (float64), so the cost is one
    P×D×D product and one D×D eigen-decomposition.
    """
    if isinstance(components, bool) or not isinstance(components, (int, np.integer)) or components < 1:
        raise ValueError(f"PCA needs at least one component, got {components!r}")
    M = np.asarray(matrix, dtype=np.float32)
    G, shape = M.shape[:-3], M.shape[-3:]
    X = M.reshape(-1, int(np.prod(shape)))
    mean = X.mean(axis=0, dtype=np.float64)
    Xc = X - mean.astype(np.float32)
    C = (Xc.T @ Xc).astype(np.float64)  # float32 product (2x faster), float64 eigen-decomposition
    evals, evecs = np.linalg.eigh(C)
    order = np.argsort(evals)[::-1]
    evals, evecs = np.maximum(evals[order], 0.0), evecs[:, order]
    K = int(min(components, X.shape[1], X.shape[0]))
    B = evecs[:, :K].T.astype(np.float32)  # (K, D)
    W = Xc @ B.T  # (P, K)
    err = W @ B - Xc  # = reconstruction − original
    x2 = np.einsum("pd,pd->p", X, X, dtype=np.float64)
    e2 = np.einsum("pd,pd->p", err, err, dtype=np.float64)
    tot = float(x2.sum())
    per = np.sqrt(e2) / np.maximum(np.sqrt(x2), 1e-30)
    energy = float(evals[:K].sum() / evals.sum()) if evals.sum() > 0 else 1.0
    return PCA(mean.reshape(shape).astype(np.float32), B.reshape((K,) + shape),
               W.reshape(G + (K,)).astype(np.float32), float(np.sqrt(e2.sum() / max(tot, 1e-300))),
               float(per.max()) if len(per) else 0.0, energy)


# ------------------------------------------------------------------------------ gradients
def gradients(field: np.ndarray, spacing, valid: np.ndarray | None = None) -> np.ndarray:
    """Spatial gradient of a per-probe field by central differences (Annen et al. 2004 use the
    gradient for first-order extrapolation; this estimates it from the neighbours).

    field : (NX, NY, NZ, ...) e.g. the relit radiance (*G, no, 3) or the matrices.
    spacing : (3,) world units. valid : (*G,) bool; invalid (dilated) probes are not used as
    neighbours when a valid one is on the other side.
    Per axis: both neighbours usable → ``(f₊ − f₋)/(2h)``; one → one-sided ``(f₊ − f₀)/h`` or
    ``(f₀ − f₋)/h``; none → 0. Returns (*G, 3, ...) float32, d/dx, d/dy, d/dz.
    """
    f = np.asarray(field, dtype=np.float32)
    G = f.shape[:3]
    ok = np.ones(G, dtype=bool) if valid is None else np.asarray(valid, dtype=bool)
    h = np.asarray(spacing, dtype=np.float64)
    out = np.zeros(G + (3,) + f.shape[3:], dtype=np.float32)
    extra = (1,) * (f.ndim - 3)
    for ax in range(3):
        n = G[ax]
        fwd = np.zeros(G, dtype=bool)
        bwd = np.zeros(G, dtype=bool)
        sl = [slice(None)] * 3
        sl_p = list(sl)
        sl_m = list(sl)
        sl[ax], sl_p[ax] = slice(0, n - 1), slice(1, n)
        fwd[tuple(sl)] = ok[tuple(sl_p)]  # the +1 neighbour exists and is valid
        sl_m[ax], sl2 = slice(1, n), list([slice(None)] * 3)
        sl2[ax] = slice(0, n - 1)
        bwd[tuple(sl_m)] = ok[tuple(sl2)]
        # An invalid neighbour still serves when it is the only one (the dilated value).
        has_p = np.zeros(G, dtype=bool)
        has_m = np.zeros(G, dtype=bool)
        has_p[tuple(sl)] = True
        has_m[tuple(sl_m)] = True
        use_p = np.where(fwd | bwd, fwd, has_p)
        use_m = np.where(fwd | bwd, bwd, has_m)
        fp = np.zeros_like(f)
        fm = np.zeros_like(f)
        fp[tuple(sl)] = f[tuple(sl_p)]
        fm[tuple(sl_m)] = f[tuple(sl2)]
        both = use_p & use_m
        d = np.where(both.reshape(G + extra), (fp - fm) / (2 * h[ax]),
                     np.where(use_p.reshape(G + extra), (fp - f) / h[ax],
                              np.where(use_m.reshape(G + extra), (f - fm) / h[ax], 0.0)))
        out[:, :, :, ax] = d
    return out


def extrapolate(coeffs: np.ndarray, gradient: np.ndarray, delta) -> np.ndarray:
    """First-order Taylor step of SH ``coeffs (..., no, 3)`` with ``gradient (..., 3, no, 3)``
    by world offsets ``delta (..., 3)``: ``coeffs + Σ_a delta_a · gradient[a]``."""
    d = np.asarray(delta, dtype=np.float64)
    return (np.asarray(coeffs) + np.einsum("...a,...aij->...ij", d, np.asarray(gradient))).astype(np.float32)


# ------------------------------------------------------------------------------ lookups
@dataclasses.dataclass
class Sample:
    """Result of :func:`sample` for N points."""

    coefficients: np.ndarray  # (N, no, 3) float32 radiance SH
    valid: np.ndarray  # (N,) bool: the nearest probe passed the validity test
    corners: np.ndarray  # (N, 8) int64 flat probe indices of the cell corners
    weights: np.ndarray  # (N, 8) float64 normalised lookup weights
    inside: np.ndarray  # (N,) bool: the (unbiased) point lies inside the volume's box

    def apply(self, field: np.ndarray) -> np.ndarray:
        """The same weighted interpolation of any per-probe field ``(*G, ...)`` — e.g. the
        gradients (:func:`gradients`) at the looked-up points: returns ``(N, ...)``."""
        f = np.asarray(field)
        flat = f.reshape((-1,) + f.shape[3:])
        return np.einsum("nc,nc...->n...", self.weights, flat[self.corners]).astype(np.float32)


def _corner_geometry(grid: Grid, points, normals, views, normal_bias, view_bias):
    g = grid.to_grid(points)
    h = grid.spacing
    n_g = None
    if normals is not None:
        n_g = np.asarray(normals, dtype=np.float64) / h
        n_g /= np.maximum(np.linalg.norm(n_g, axis=1, keepdims=True), 1e-30)
        g = g + normal_bias * n_g
    if views is not None and view_bias:
        v_g = np.asarray(views, dtype=np.float64) / h
        v_g /= np.maximum(np.linalg.norm(v_g, axis=1, keepdims=True), 1e-30)
        g = g + view_bias * v_g
    res = np.array(grid.resolution)
    g = np.clip(g, 0.0, res - 1)
    cell = np.minimum(np.floor(g).astype(np.int64), res - 2)
    frac = g - cell
    return g, cell, frac, n_g


def sample(volume: "Volume", radiance: np.ndarray, points, normals=None, views=None, *, visibility: bool = True,
           normal_bias: float = NORMAL_BIAS, view_bias: float = VIEW_BIAS, facing_bias: float = FACING_BIAS,
           leak_rule: bool = True) -> Sample:
    """Radiance SH at world points with the module's lookup rule.

    radiance : (*G, no, 3) the relit volume (:func:`relight`). points : (N, 3).
    normals / views : optional (N, 3) (bias and facing weight need a normal).
    visibility : damp corners the scene hides from the point (needs ``volume.scene``).
    leak_rule : False gives plain trilinear interpolation (for comparisons).
    """
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    grid = volume.grid
    R = np.asarray(radiance).reshape((grid.count,) + np.asarray(radiance).shape[3:])
    lo, hi = grid.lo, grid.hi
    inside = np.all((p >= lo - 1e-9 * (hi - lo)) & (p <= hi + 1e-9 * (hi - lo)), axis=1)
    if not leak_rule:
        normals = views = None
    g, cell, frac, n_g = _corner_geometry(grid, p, normals, views, normal_bias if leak_rule else 0.0, view_bias)
    res = np.array(grid.resolution)
    corner_ijk = cell[:, None, :] + CORNERS[None]  # (N, 8, 3)
    corners = np.ravel_multi_index(tuple(corner_ijk.transpose(2, 0, 1)), grid.resolution)
    t = np.prod(np.where(CORNERS[None] > 0, frac[:, None, :], 1.0 - frac[:, None, :]), axis=2)  # (N, 8)
    w = t.copy()
    if leak_rule:
        if n_g is not None:
            vec = CORNERS[None].astype(np.float64) - frac[:, None, :]
            ln = np.linalg.norm(vec, axis=2)
            cos = np.where(ln > 1e-8, np.einsum("nci,ni->nc", vec, n_g) / np.maximum(ln, 1e-30), 1.0)
            w *= np.clip(0.5 * cos + 0.5, 0.0, 1.0) ** 2 + 0.2 + facing_bias
        w *= np.where(volume.valid.reshape(-1)[corners], 1.0, LEAK_FLOOR)
        if visibility and volume.scene is not None:
            w *= np.where(_visible(volume, grid.lo + g * grid.spacing, corners, t), 1.0, LEAK_FLOOR)
    w /= w.sum(axis=1, keepdims=True)
    coeffs = np.einsum("nc,nc...->n...", w, R[corners]).astype(np.float32)
    nearest = np.ravel_multi_index(tuple(np.clip(np.rint(grid.to_grid(p)), 0, res - 1).astype(np.int64).T),
                                   grid.resolution)
    return Sample(coeffs, volume.valid.reshape(-1)[nearest].copy(), corners, w, inside)


def _visible(volume: "Volume", points, corners, t) -> np.ndarray:
    """(N, 8) bool: is the segment from each point to each corner probe (at its offset) free?
    Corners with zero trilinear weight are not traced."""
    eng = volume.engine()
    pos = (volume.grid.points().reshape(-1, 3) + volume.offset.reshape(-1, 3))[corners]  # (N, 8, 3)
    src = np.broadcast_to(points[:, None, :], pos.shape)
    vec = pos - src
    dist = np.linalg.norm(vec, axis=2)
    need = (t > 0) & (dist > 1e-9 * max(volume.grid.spacing.min(), 1e-300))
    out = np.ones(t.shape, dtype=bool)
    if np.any(need):
        d = vec[need] / dist[need][:, None]
        # Stop just short of the probe so a probe sitting on a surface still sees the point.
        tf = dist[need] * (1.0 - 1e-4)
        out[need] = ~eng.occluded(src[need], d, tfar=tf)
    return out


# ------------------------------------------------------------------------------ the volume
class Volume:
    """A baked volume: the grid, the matrices (or their PCA), validity, offsets, metadata and
    optionally the scene triangles (for visibility-weighted lookups)."""

    def __init__(self, metadata: dict, matrix: np.ndarray | None, validity, valid, offset, pca: PCA | None = None,
                 scene: tuple | None = None):
        self.metadata = dict(metadata)
        self.grid = Grid.from_bounds(metadata["bounds"], metadata["resolution"])
        self.matrix = matrix
        self.pca = pca
        if matrix is None and pca is None:
            raise ValueError("a volume needs its matrices or their PCA")
        self.validity = np.asarray(validity, dtype=np.float32)
        self.valid = np.asarray(valid, dtype=bool)
        self.offset = np.asarray(offset, dtype=np.float32)
        self.scene = scene  # (positions (V, 3) float32, faces (F, 3) int32) or None
        self._engine = None

    @property
    def order(self) -> int:
        return int(self.metadata["order"])

    @property
    def order_in(self) -> int:
        return int(self.metadata["order_in"])

    @classmethod
    def from_result(cls, result, scene=None) -> "Volume":
        """From a :class:`core.volume.VolumeResult`; ``scene`` = a PreparedScene (or a
        ``(positions, faces)`` pair) for visibility lookups."""
        a = result.arrays[result.name] if hasattr(result, "name") else next(iter(result.arrays.values()))
        if scene is not None and not isinstance(scene, tuple):
            scene = (np.asarray(scene.positions, dtype=np.float32), np.asarray(scene.faces, dtype=np.int32))
        return cls(result.metadata, a["matrix"], a["validity"], a["valid"], a["offset"], scene=scene)

    def matrices(self) -> np.ndarray:
        """(*G, no, ni, 3) float32 (reconstructed from the PCA when only that is stored)."""
        return self.matrix if self.matrix is not None else self.pca.reconstruct()

    def relight(self, light) -> np.ndarray:
        """Probe radiance SH (*G, no, 3) under ``light`` (n_in², 3) radiance SH."""
        L = np.asarray(light, dtype=np.float64)
        if L.ndim != 2 or L.shape[1] != 3:
            raise ValueError(f"lighting must be (n², 3) radiance SH, got shape {L.shape}")
        if self.matrix is not None:
            return relight(self.matrix, L)
        return self.pca.relight(L)

    def engine(self):
        if self._engine is None and self.scene is not None:
            from .raytrace import RayEngine

            self._engine = RayEngine(self.scene[0], self.scene[1])
        return self._engine

    def sample(self, light, points, normals=None, views=None, **kw) -> Sample:
        """Relight and look up in one call (see :func:`sample` for the rule and options)."""
        return sample(self, self.relight(light), points, normals, views, **kw)

    def gradients(self, radiance) -> np.ndarray:
        """(*G, 3, no, 3) gradient of the relit radiance (see :func:`gradients`)."""
        return gradients(radiance, self.grid.spacing, self.valid)

    # -- files ---------------------------------------------------------------------------
    def save(self, path, pca_components: int | None = None, compressed: bool = False) -> dict:
        """Write the volume as npz (layout in ``docs/volumes.md``, "Files"). With
        ``pca_components`` the matrices are stored as their PCA (``pca_*`` arrays) and the
        metadata gains ``pca`` (components, rel_error, max_probe_error, energy). Returns the
        metadata written."""
        meta = dict(self.metadata)
        arrays = {"validity": self.validity, "valid": self.valid, "offset": self.offset,
                  "bounds": np.array(self.metadata["bounds"], dtype=np.float64),
                  "resolution": np.array(self.metadata["resolution"], dtype=np.int64)}
        pca = self.pca
        if pca_components:
            pca = compress(self.matrices(), pca_components)
        if pca is not None and (pca_components or self.matrix is None):
            arrays.update(pca_mean=pca.mean, pca_basis=pca.basis, pca_weights=pca.weights)
            meta["pca"] = {"components": pca.components, "rel_error": pca.rel_error,
                           "max_probe_error": pca.max_probe_error, "energy": pca.energy}
        else:
            arrays["matrix"] = self.matrix
            meta.pop("pca", None)
        if self.scene is not None:
            from . import meshprep

            arrays["scene_positions"] = meshprep.storage_positions(self.scene[0])  # float64 far from the origin
            arrays["scene_faces"] = np.asarray(self.scene[1], dtype=np.int32)
        arrays["metadata"] = np.array(json.dumps(meta))
        from . import npzio

        npzio.write_npz(path, arrays, compressed)  # atomic: a failed write keeps the old file
        return meta

    @classmethod
    def load(cls, path) -> "Volume":
        """Read an npz written by :meth:`save` (``ValueError`` for anything else)."""
        from . import npzio

        expected = npzio.DESCRIPTION["volume_sh"]
        d = npzio.read_npz(path, expected)
        meta = npzio._metadata(d, path, expected)
        if meta.get("product") != "volume_sh":
            raise ValueError(f"{path}: holds {npzio.DESCRIPTION.get(meta.get('product'), repr(meta.get('product')))}; "
                             f"expected {expected}")
        need = ["validity", "valid", "offset"] + (["pca_mean", "pca_basis", "pca_weights"] if "pca_basis" in d
                                                  else ["matrix"])
        missing = [k for k in need if k not in d]
        if missing:
            raise ValueError(f"{path}: lacks the array(s) {', '.join(missing)}; expected {expected}")
        for k in ("matrix", "pca_basis", "pca_weights", "pca_mean"):
            if k in d and (d[k].dtype.kind != "f" or not np.all(np.isfinite(d[k]))):
                raise ValueError(f"{path}: '{k}' holds NaN, infinite or non-float values: the file is damaged; "
                                 "bake it again")
        pca = None
        if "pca_basis" in d:
            pc = meta.get("pca", {})
            pca = PCA(d["pca_mean"], d["pca_basis"], d["pca_weights"], pc.get("rel_error", float("nan")),
                      pc.get("max_probe_error", float("nan")), pc.get("energy", float("nan")))
        matrix = d["matrix"] if "matrix" in d else None
        scene = (d["scene_positions"], d["scene_faces"]) if "scene_positions" in d else None
        return cls(meta, matrix, d["validity"], d["valid"], d["offset"], pca=pca, scene=scene)


def check_convention(meta: dict):
    """``ValueError`` unless a file's metadata uses this project's SH convention."""
    conv = meta.get("convention", {})
    if conv.get("name") != sh.CONVENTION_NAME:
        raise ValueError(f"volume uses SH convention {conv.get('name')!r}, expected {sh.CONVENTION_NAME!r}")
