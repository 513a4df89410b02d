"""Shadow fields: how a moving object darkens the baked scene around it (product ``shadow_field``).

The other products say how a scene lights itself and how it lights an object; this one says how
an *object* takes light away from the scene wherever it moves: ambient-occlusion fields after
Kontkanen & Laine (2005) and the PRV ("precomputed radiance vector") shadow fields of the course
notes' "Projected Shadows with PRV" / "Projected Ambient Occlusion". Method, approximations and
measured errors: ``docs/shadows.md``.

Geometry (object frame of the caster: the mesh as given, which the Blender layer passes in
object space). ``center`` = the centre of the mesh's bounding box, ``radius`` R = the largest
vertex distance from it (the bounding sphere). A receiver point at distance ``d ≥ R`` from the
centre in direction ω (unit, from the centre to the point) is described by ω and
``u = (R/d)²`` (1 on the bounding sphere, 0 at infinity: ``u`` is ``1/d²`` in units of
``1/R²``). Directions are stored as a cube map in :mod:`core.envmap`'s ``cube6`` layout
(faces +X, −X, +Y, −Y, +Z, −Z, ``(6, N, N)``, texel centres), in the caster's object frame.

What is traced. For each cube-map direction ω and each of the ``K`` shells ``u_k = k/K``
(``k = 1..K``; the shell ``u = 0`` at infinity is implicit and unshadowed) a receiver point
``p = center + R/√u_k · ω`` with its normal facing the centre (``n = −ω``) traces ``S`` rays
spread uniformly over the cap the bounding sphere subtends (half-angle ``asin √u_k``; the
caster lies inside it, so no ray is wasted on the empty rest of the hemisphere). The
**occlusion transfer vector** is what the caster takes away from that receiver's transfer::

    occlusion[k, ω, i] = ∫ (1 − V(ω')) max(n·ω', 0) Y_i(ω') dω'  ≈  Ω_cap/S · Σ_hits (n·ω') Y_i(ω')

so for distant lighting ``L`` (radiance SH, object frame) the receiver's irradiance drops from
``U = Σ_l A_l L_lm Y_lm(n)`` (unshadowed) to ``U − occlusion·L``. Sums run in float64 over a
fixed ray order per point, so a bake is bit-identical for any chunking or thread count (no BLAS
on any result path; see ``_fixed_dot``).

Stored fields (per direction):

- *AO field* (Kontkanen & Laine): ``ao_visibility`` = the caster's visibility ``1 − V`` seen from
  the point on the bounding sphere (``u = 1``) projected into the first SH basis function
  (``Y00 · Ω_occluded``, a scalar cube map), and ``ao_slope`` ``s``: the facing receiver's
  cosine-weighted ambient occlusion ``AO(u) = occlusion[·, 0] / (π Y00)`` fitted as the line
  ``s · u`` (linear in ``1/d²``, zero at infinity) by least squares over the shells.
- *PRV shadow field*: per direction and coefficient the quadratic ``a·u² + b·u`` (zero at
  ``u = 0``) fitted to the shells by least squares, then the ``2n²`` numbers ``(a, b)`` of every
  direction compressed by PCA (the notes: 16 vectors at order 4): ``prv_mean``,
  ``prv_basis``, ``prv_weights``. With ``pca = 0`` the basis is the identity (no compression).
- *Moment field* (for receivers of any normal): the same rays give the first moments
  ``moments[a, i] = ∫ (1 − V) ω_a Y_i dω`` (a = x, y, z), fitted and compressed the same way
  (``mom_*``, ``3·pca`` vectors). While the caster stays above a receiver's horizon,
  ``max(n·ω, 0) = n·ω`` over it, so the lost irradiance of a receiver of normal ``n`` is exactly
  ``Σ_a n_a moments[a]·L`` up to the fits (the PRV vector is the special case ``n = −ω``).

Runtime (:func:`attenuation`): the shadowed irradiance over the unshadowed one (``mode="ratio"``)
or the occluded irradiance over the *largest* unshadowed irradiance of any normal
(``mode="max"``: only the bright part of the lighting casts a shadow), with the receiver's
normal taken into account by ``normal_mode`` (``facing``, ``cosine`` or ``sphere``); several
casters multiply (:func:`combine`).

Product contract (registry kind ``shadow_field``, domain ``field``; see :mod:`core.products`)
    Arrays of the one target (the caster's name), all in the caster's **object frame**:
    ``ao_visibility`` (6, N, N) float32; ``ao_slope`` (6, N, N) float32; ``prv_mean``
    (2, n²) float32 (row 0: ``a``, row 1: ``b``); ``prv_basis`` (P, 2, n²) float32 (orthonormal
    rows over the flattened 2n²); ``prv_weights`` (6, N, N, P) float32; ``occlusion``
    (K, 6, N, N, n²) float32 the traced shells (shell k at ``u = (k+1)/K``), kept for checks and
    refits; ``mom_mean`` (2, 3, n²), ``mom_basis`` (PM, 2, 3, n²), ``mom_weights`` (6, N, N, PM)
    and ``moments`` (K, 6, N, N, 3, n²) float32 the same for the moment vectors
    (PM = :func:`moment_components`). Metadata keys: ``order``, ``shells``, ``shell_u``, ``pca`` (P), ``resolution`` (N),
    ``samples``, ``center``, ``radius``, ``fit`` (the formulas, in words), ``fit_error``
    (relative RMS of the quadratic vs the shells), ``pca_error`` (relative RMS of the PCA vs
    the uncompressed fit), ``mom_fit_error`` and ``mom_pca_error`` (the same for the moment
    vectors), ``ao_fit_error``, ``directions`` (6 N²), ``layout`` (the cube-map
    layout), ``estimator``, ``ray_backend``, ``rays``, ``triangles`` and ``timings``.
    :func:`to_object_space` returns the arrays unchanged: the field is baked from the caster's
    object-space mesh, and the runtime turns the lighting into that frame.
"""
from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

from . import envmap, fileio, jobs, meshprep, sampling, sh, sh_ops, sh_rotate
from .jobs import Pass
from .log import Log
from .raytrace import RayEngine
from .result import ProductResult
from .settings import Field, check_ranges, defaults, tracing_fields, validated

KIND = "shadow_field"
LABEL = "PRT shadow field"
DOMAIN = "field"

Y00 = 0.28209479177387814
MAX_ARRAY_BYTES = 1 << 31  # the traced shells while baking; refuse a field larger than this
MAX_RAYS = 1 << 34
NORMAL_MODES = ("linear", "facing", "cosine", "sphere")
MODES = ("ratio", "max")

ARRAYS = {
    "ao_visibility": ("(6, N, N)", "float32", "caster object frame (cube-map directions)"),
    "ao_slope": ("(6, N, N)", "float32", "caster object frame (cube-map directions)"),
    "prv_mean": ("(2, n²)", "float32", "caster object frame (SH)"),
    "prv_basis": ("(P, 2, n²)", "float32", "caster object frame (SH)"),
    "prv_weights": ("(6, N, N, P)", "float32", "caster object frame (cube-map directions)"),
    "occlusion": ("(K, 6, N, N, n²)", "float32", "caster object frame (directions and SH)"),
    "mom_mean": ("(2, 3, n²)", "float32", "caster object frame (axes and SH)"),
    "mom_basis": ("(PM, 2, 3, n²)", "float32", "caster object frame (axes and SH)"),
    "mom_weights": ("(6, N, N, PM)", "float32", "caster object frame (cube-map directions)"),
    "moments": ("(K, 6, N, N, 3, n²)", "float32", "caster object frame (directions, axes and SH)"),
}
METADATA_KEYS = ("order", "shells", "shell_u", "pca", "resolution", "samples", "center", "radius", "fit",
                 "fit_error", "pca_error", "mom_fit_error", "mom_pca_error", "ao_fit_error", "directions", "layout", "estimator", "ray_backend",
                 "rays", "triangles", "timings")

FIELDS = (
    Field("order", int, 4, "Order", "SH order of the occlusion transfer vectors (n² coefficients)",
          minimum=1, maximum=8),
    Field("shells", int, 8, "Shells", "distances traced, uniform in 1/d² from the bounding sphere (one more "
          "is implicit at infinity)", minimum=2, maximum=64),
    Field("pca", int, 16, "PCA vectors", "PCA vectors that compress the per-direction quadratic fits "
          "(0: no compression; at most 2·order²)", minimum=0, maximum=128),
    Field("resolution", int, 16, "Resolution", "cube-map face size of the direction tables (6·N² directions)",
          minimum=2, maximum=128, soft_maximum=64),
    Field("samples", int, 256, "Samples", "rays per direction and shell, over the cap of the bounding sphere",
          minimum=1, maximum=sampling.MAX_SAMPLES, soft_maximum=4096),
    *tracing_fields(1 << 16),
)
_DEFAULTS = defaults(FIELDS)


@dataclasses.dataclass
class ShadowFieldSettings:
    order: int = _DEFAULTS["order"]
    shells: int = _DEFAULTS["shells"]
    pca: int = _DEFAULTS["pca"]
    resolution: int = _DEFAULTS["resolution"]
    samples: int = _DEFAULTS["samples"]
    workers: int = _DEFAULTS["workers"]
    chunk_rays: int = _DEFAULTS["chunk_rays"]
    backend: str = _DEFAULTS["backend"]

    def validate(self) -> "ShadowFieldSettings":
        """Check every field (in place; returns self). ``ValueError`` with the reason."""
        sh.check_order(self.order)
        sampling.check_samples(self.samples)
        check_ranges(self, FIELDS)
        n2 = 2 * self.order * self.order
        if self.pca > n2:
            raise ValueError(f"pca {self.pca} exceeds the {n2} numbers per direction at order {self.order} "
                             f"(2·order²); use --pca {n2} or fewer (0: no compression)")
        # the traced shells: occlusion + 3 moments per coefficient, float64 while baking and
        # float32 in the result: 4 × (8 + 4) bytes per shell, direction and coefficient
        nbytes = self.shells * 6 * self.resolution ** 2 * self.order ** 2 * 48
        if nbytes > MAX_ARRAY_BYTES:
            raise ValueError(f"a field of {self.shells} shells × 6·{self.resolution}² directions × order "
                             f"{self.order} needs {nbytes / 2 ** 30:.1f} GiB (limit {MAX_ARRAY_BYTES / 2 ** 30:.0f} "
                             "GiB); use fewer shells, a lower resolution or a lower order")
        rays = self.shells * 6 * self.resolution ** 2 * self.samples
        if rays > MAX_RAYS:
            raise ValueError(f"{rays:.3g} rays is absurd (limit {MAX_RAYS:.3g}); use fewer samples")
        return self


def to_object_space(arrays: dict, R) -> dict:
    """The field is baked from the caster's object-space mesh: already in its object frame."""
    return dict(arrays)


def bounding_sphere(positions) -> tuple[np.ndarray, float]:
    """``(center (3,) float64, radius)``: the bounding box's centre and the farthest vertex from it."""
    p = np.asarray(positions, dtype=np.float64)
    c = (p.min(axis=0) + p.max(axis=0)) / 2.0
    r = float(np.sqrt(((p - c) ** 2).sum(axis=1).max()))
    return c, r


def cap_directions(samples: int, cos_alpha: float) -> np.ndarray:
    """``(S, 3)`` float64 spherical-Fibonacci directions uniform over the cap ``z ≥ cos_alpha``
    around +Z (each stands for ``Ω_cap / S``, ``Ω_cap = 2π (1 − cos_alpha)``)."""
    k = np.arange(samples, dtype=np.float64)
    z = 1.0 - (1.0 - cos_alpha) * (k + 0.5) / samples
    phi = k * (np.pi * (3.0 - math.sqrt(5.0)))
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def _frames(n: np.ndarray) -> np.ndarray:
    """``(J, 3, 3)`` rotations with ``R @ ẑ = n`` (columns: tangent, bitangent, n); deterministic."""
    a = np.where(np.abs(n[:, 2:3]) < 0.9, np.array([[0.0, 0.0, 1.0]]), np.array([[1.0, 0.0, 0.0]]))
    t = np.cross(a, n)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    b = np.cross(n, t)
    return np.stack([t, b, n], axis=2)


def _fixed_dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``Σ_i a[..., i] · b[..., i]`` in float64 with an explicit loop over the small last axis:
    the same rounding on every CPU and for any number of rows (BLAS would not promise that)."""
    out = np.zeros(np.broadcast_shapes(a.shape[:-1], b.shape[:-1]))
    for i in range(a.shape[-1]):
        out += a[..., i].astype(np.float64) * b[..., i]
    return out


# ------------------------------------------------------------------------------- the bake
class ShadowFieldResult(ProductResult):
    """A :class:`ProductResult` of kind ``shadow_field`` with one target (the caster's name)."""

    def __init__(self, name: str, arrays: dict, metadata: dict):
        super().__init__(KIND, DOMAIN, {name: arrays}, metadata)
        self.name = name

    def __getitem__(self, key):
        return self.arrays[self.name][key]


class ShadowFieldBake(jobs.ChunkedJob):
    """The shadow-field product's job: one pass (``trace``) over chunks of cube-map directions;
    the fits and the PCA run in :meth:`finish`.

    positions, faces : the caster's mesh in its object frame. name : the result's target name.
    """

    def __init__(self, positions, faces, settings: ShadowFieldSettings, log: Log | None = None,
                 name: str = "caster"):
        super().__init__()
        t0 = time.perf_counter()
        self.settings = s = validated(settings)
        self.log = log if log is not None else Log()
        self.workers = s.workers
        self.name = name
        p, f = meshprep.validate(name, positions, faces)
        area = 0.5 * meshprep.row_norms(meshprep.face_normals(p, f))
        f = f[area > 0]
        if len(f) == 0:
            raise ValueError(f"caster {name!r} has zero surface area (all faces degenerate)")
        self.triangles = len(f)
        self.center, self.radius = bounding_sphere(p[np.unique(f)])
        if not self.radius > 0:
            raise ValueError(f"caster {name!r} has no extent (all vertices at one point)")
        self.engine = RayEngine(p, f, backend=s.backend)
        N, K, S = s.resolution, s.shells, s.samples
        self.dirs = envmap.cube6_directions(N).reshape(-1, 3)  # (J, 3) object frame
        self.J = len(self.dirs)
        self.shell_u = (np.arange(1, K + 1, dtype=np.float64)) / K
        # Per shell: the local cap set, its weights Ω_cap/S · cos (the receiver faces the centre).
        self._local = []
        for u in self.shell_u:
            cos_a = math.sqrt(max(0.0, 1.0 - u))
            loc = cap_directions(S, cos_a)
            self._local.append((loc, 2.0 * math.pi * (1.0 - cos_a) / S * loc[:, 2], 2.0 * math.pi * (1.0 - cos_a) / S))
        self._frames = _frames(-self.dirs)
        n2 = s.order * s.order
        self.occ = np.zeros((K, self.J, n2), dtype=np.float64)
        self.mom = np.zeros((K, self.J, 3 * n2), dtype=np.float64)
        self.vis = np.zeros(self.J, dtype=np.float64)
        self.timings["prepare_s"] = time.perf_counter() - t0

    def total_cost(self) -> float:
        return float(self.J * self.settings.shells * self.settings.samples)

    def _chunks(self) -> list:
        s = self.settings
        per = max(1, s.chunk_rays // (s.shells * s.samples))
        return [(a, min(self.J, a + per)) for a in range(0, self.J, per)]

    def _trace(self, rng):
        a, b = rng
        s = self.settings
        S, order = s.samples, s.order
        R = self._frames[a:b]  # (nj, 3, 3)
        n2 = order * order
        occ = np.zeros((s.shells, b - a, n2))
        mom = np.zeros((s.shells, b - a, 3 * n2))
        vis = np.zeros(b - a)
        for k, u in enumerate(self.shell_u):
            loc, w, wsolid = self._local[k]
            d = self.radius / math.sqrt(u)
            org = self.center + d * self.dirs[a:b]  # (nj, 3)
            # dirs[j, i] = R_j @ loc_i, written out per component (no matmul on the result path)
            dirs = (R[:, None, :, 0] * loc[None, :, 0:1] + R[:, None, :, 1] * loc[None, :, 1:2]
                    + R[:, None, :, 2] * loc[None, :, 2:3])  # (nj, S, 3)
            hit = self.engine.occluded(np.repeat(org, S, axis=0), dirs.reshape(-1, 3)).reshape(b - a, S)
            Y = sh.eval_basis(dirs.reshape(-1, 3), order).reshape(b - a, S, -1)
            occ[k] = (Y * (hit * w[None, :])[:, :, None]).sum(axis=1)
            for ax in range(3):  # first moments: ∫ (1 − V) ω_a Y_i dω
                mom[k, :, ax * n2:(ax + 1) * n2] = (Y * (hit * wsolid * dirs[:, :, ax])[:, :, None]).sum(axis=1)
            if k == s.shells - 1:  # u = 1: on the bounding sphere
                vis[:] = hit.sum(axis=1) * (wsolid * Y00)
        return occ, mom, vis

    def passes(self):
        S, K = self.settings.samples, self.settings.shells

        def store(rng, out):
            a, b = rng
            self.occ[:, a:b], self.mom[:, a:b], self.vis[a:b] = out

        yield Pass("trace", self._chunks(), self._trace, store, cost=lambda r: (r[1] - r[0]) * K * S,
                   rays=lambda r: (r[1] - r[0]) * K * S)

    def finish(self, rays: int) -> ShadowFieldResult:
        t0 = time.perf_counter()
        s = self.settings
        N, K, n2 = s.resolution, s.shells, s.order ** 2
        fit = fit_quadratic(self.shell_u, self.occ)  # (2, J, n²)
        ao = self.occ[:, :, 0] / (math.pi * Y00)  # (K, J) facing cosine-weighted AO per shell
        slope = fit_line(self.shell_u, ao)  # (J,)
        mfit = fit_quadratic(self.shell_u, self.mom)  # (2, J, 3n²)
        mean, basis, weights, fit_err, pca_err = _compress(fit, self.occ, self.shell_u, s.pca)
        vmean, vbasis, vweights, vfit_err, vpca_err = _compress(mfit, self.mom, self.shell_u,
                                                                moment_components(s.pca, s.order))
        P, PV = len(basis), len(vbasis)
        ao_scale = max(float(np.sqrt(np.mean(ao ** 2))), 1e-30)
        ao_err = float(np.sqrt(np.mean((slope[None] * self.shell_u[:, None] - ao) ** 2)) / ao_scale)
        self.timings["fit_s"] = time.perf_counter() - t0
        self.timings["total_s"] = self.timings.get("loop_s", 0.0) + self.timings["prepare_s"] + self.timings["fit_s"]
        arrays = {
            "ao_visibility": self.vis.reshape(6, N, N).astype(np.float32),
            "ao_slope": slope.reshape(6, N, N).astype(np.float32),
            "prv_mean": mean.reshape(2, n2).astype(np.float32),
            "prv_basis": basis.reshape(P, 2, n2).astype(np.float32),
            "prv_weights": weights.reshape(6, N, N, P).astype(np.float32),
            "occlusion": self.occ.reshape(K, 6, N, N, n2).astype(np.float32),
            "mom_mean": vmean.reshape(2, 3, n2).astype(np.float32),
            "mom_basis": vbasis.reshape(PV, 2, 3, n2).astype(np.float32),
            "mom_weights": vweights.reshape(6, N, N, PV).astype(np.float32),
            "moments": self.mom.reshape(K, 6, N, N, 3, n2).astype(np.float32),
        }
        from .transfer import version

        meta = {
            "product": KIND, "domain": DOMAIN, "prt_baker_version": version(), "convention": sh.convention(),
            "order": s.order, "shells": K, "shell_u": [float(u) for u in self.shell_u], "pca": int(s.pca),
            "resolution": N, "samples": s.samples, "center": [float(c) for c in self.center],
            "radius": float(self.radius),
            "fit": "u = (radius/d)^2; occlusion(u, w) = a(w) u^2 + b(w) u with [a; b] = prv_mean + "
                   "sum_p prv_weights[w, p] prv_basis[p]; facing AO(u, w) = ao_slope(w) u; shadowed irradiance "
                   "of a receiver facing the centre = sum_l A_l L_l Y_l(n) - occlusion . L (object frame)",
            "fit_error": fit_err, "pca_error": pca_err, "mom_fit_error": vfit_err, "mom_pca_error": vpca_err,
            "ao_fit_error": ao_err, "directions": self.J,
            "layout": "core.envmap cube6: faces +X,-X,+Y,-Y,+Z,-Z, (6, N, N), texel centres; direction from "
                      "the caster's centre to the receiver, caster object frame",
            "estimator": "per direction and shell, samples spherical-Fibonacci rays uniform over the cap of the "
                         "bounding sphere from a receiver whose normal faces the centre, cosine-weighted",
            "ray_backend": self.engine.backend, "rays": int(rays), "triangles": int(self.triangles),
            "timings": {k: round(v, 4) for k, v in self.timings.items()},
        }
        return ShadowFieldResult(self.name, arrays, meta)


def bake(positions, faces, settings: ShadowFieldSettings, progress=None, log: Log | None = None,
         name: str = "caster") -> ShadowFieldResult:
    """Blocking bake. ``progress(Progress)`` is called after every chunk."""
    return jobs.run(ShadowFieldBake(positions, faces, settings, log, name), progress)


# ------------------------------------------------------------------------------- fits
def fit_quadratic(u: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Least-squares ``y ≈ a u² + b u`` over the first axis (shells). ``u`` (K,), ``y`` (K, ...).
    Returns ``(2, ...)`` float64 ``[a, b]``; the 2×2 normal equations are summed in shell order."""
    u = np.asarray(u, dtype=np.float64)
    s4, s3, s2 = float(np.sum(u ** 4)), float(np.sum(u ** 3)), float(np.sum(u ** 2))
    r2 = np.zeros(y.shape[1:])
    r1 = np.zeros(y.shape[1:])
    for k in range(len(u)):
        r2 += u[k] ** 2 * y[k]
        r1 += u[k] * y[k]
    det = s4 * s2 - s3 * s3
    return np.stack([(s2 * r2 - s3 * r1) / det, (s4 * r1 - s3 * r2) / det])


def _eval_quadratic(ab: np.ndarray, u: np.ndarray) -> np.ndarray:
    u = np.asarray(u, dtype=np.float64).reshape((-1,) + (1,) * (ab.ndim - 1))
    return ab[0][None] * u * u + ab[1][None] * u


def _compress(fit: np.ndarray, shells: np.ndarray, u: np.ndarray, components: int):
    """PCA of the per-direction fits ``(2, J, D)`` → ``(mean (2D,), basis (P, 2D), weights (J, P),
    fit error, PCA error)``; errors are relative RMS (fit vs shells, PCA vs the full fit)."""
    J, D = fit.shape[1], fit.shape[2]
    X = fit.transpose(1, 0, 2).reshape(J, 2 * D)
    if components > 0:
        mean, basis, weights = pca(X, min(components, 2 * D))
    else:
        mean, basis, weights = np.zeros(2 * D), np.eye(2 * D), X.copy()
    recon = mean[None] + _fixed_dot(weights[:, None, :], basis.T[None, :, :])  # (J, 2D)
    model = _eval_quadratic(fit, u)
    fit_err = float(np.sqrt(np.mean((model - shells) ** 2)) / max(float(np.sqrt(np.mean(shells ** 2))), 1e-30))
    pca_err = float(np.sqrt(np.mean((recon - X) ** 2)) / max(float(np.sqrt(np.mean(X ** 2))), 1e-30))
    return mean, basis, weights, fit_err, pca_err


def moment_components(pca: int, order: int) -> int:
    """PCA vectors of the moment field: ``3 × pca`` (three vectors per direction), at most 6n²."""
    return 0 if pca <= 0 else min(6 * order * order, 3 * pca)


def fit_line(u: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Least-squares ``y ≈ s u`` through the origin over the first axis (shells)."""
    u = np.asarray(u, dtype=np.float64)
    num = np.zeros(y.shape[1:])
    for k in range(len(u)):
        num += u[k] * y[k]
    return num / float(np.sum(u * u))


def pca(X: np.ndarray, components: int):
    """``(mean (D,), basis (P, D), weights (J, P))`` of the rows of ``X`` (J, D), float64.

    The covariance is summed with a fixed order and diagonalised by cyclic Jacobi rotations
    (elementwise numpy only), so the basis is the same bit for bit on every CPU; each basis
    vector's largest component is made positive.
    """
    X = np.asarray(X, dtype=np.float64)
    J, D = X.shape
    mean = X.sum(axis=0) / J
    Xc = X - mean
    C = np.empty((D, D))
    for a in range(D):
        C[a] = (Xc * Xc[:, a:a + 1]).sum(axis=0)
    C = (C + C.T) / 2.0
    evals, evecs = _jacobi_eigh(C)
    order = np.argsort(-evals, kind="stable")[:components]
    basis = evecs[:, order].T.copy()
    for p in range(len(basis)):
        i = int(np.argmax(np.abs(basis[p])))
        if basis[p, i] < 0:
            basis[p] = -basis[p]
    weights = _fixed_dot(Xc[:, None, :], basis[None, :, :])
    return mean, basis, weights


def _jacobi_eigh(A: np.ndarray, sweeps: int = 40):
    """Eigenvalues and eigenvectors (columns) of a symmetric matrix by parallel cyclic Jacobi:
    each round turns n/2 disjoint index pairs at once (a round-robin tournament, so a sweep of
    n − 1 rounds meets every pair once), with elementwise numpy only — the same bits on any CPU."""
    A = np.array(A, dtype=np.float64)
    n = len(A)
    V = np.eye(n)
    if n < 2:
        return np.diag(A).copy(), V
    m = n + (n % 2)  # an odd size plays with a dummy index that never turns
    players = list(range(m))
    rounds = []
    for _ in range(m - 1):
        pairs = [(players[i], players[m - 1 - i]) for i in range(m // 2)]
        pairs = [(min(a, b), max(a, b)) for a, b in pairs if a < n and b < n]
        rounds.append((np.array([a for a, _ in pairs]), np.array([b for _, b in pairs])))
        players = [players[0]] + [players[-1]] + players[1:-1]
    scale = max(float(np.abs(A).max()), 1e-300)
    for _ in range(sweeps):
        if float(np.sqrt(np.sum(np.triu(A, 1) ** 2))) <= 1e-15 * scale:
            break
        for p, q in rounds:
            apq = A[p, q]
            live = np.abs(apq) > 1e-300
            safe = np.where(live, apq, 1.0)
            with np.errstate(over="ignore"):  # |θ| beyond 1e154: t = 1/(2θ) underflows to 0, a no-op turn
                theta = (A[q, q] - A[p, p]) / (2.0 * safe)
                t = np.where(theta >= 0, 1.0, -1.0) / (np.abs(theta) + np.sqrt(theta * theta + 1.0))
            c = np.where(live, 1.0 / np.sqrt(t * t + 1.0), 1.0)
            sn = np.where(live, t * c, 0.0)
            # columns, then rows: A ← Jᵀ A J with J the product of the disjoint rotations
            ap, aq = A[:, p].copy(), A[:, q].copy()
            A[:, p], A[:, q] = c * ap - sn * aq, sn * ap + c * aq
            ap, aq = A[p, :].copy(), A[q, :].copy()
            A[p, :], A[q, :] = c[:, None] * ap - sn[:, None] * aq, sn[:, None] * ap + c[:, None] * aq
            vp, vq = V[:, p].copy(), V[:, q].copy()
            V[:, p], V[:, q] = c * vp - sn * vq, sn * vp + c * vq
    return np.diag(A).copy(), V


# ------------------------------------------------------------------------------- runtime
@dataclasses.dataclass
class ShadowField:
    """A baked field ready for lookups (from a result or an npz file)."""

    order: int
    center: np.ndarray  # (3,) object frame
    radius: float
    ao_slope: np.ndarray  # (6, N, N)
    ao_visibility: np.ndarray  # (6, N, N)
    prv_mean: np.ndarray  # (2, n²)
    prv_basis: np.ndarray  # (P, 2, n²)
    prv_weights: np.ndarray  # (6, N, N, P)
    metadata: dict
    mom_mean: np.ndarray | None = None  # (2, 3, n²)
    mom_basis: np.ndarray | None = None  # (PM, 2, 3, n²)
    mom_weights: np.ndarray | None = None  # (6, N, N, PM)
    occlusion: np.ndarray | None = None
    moments: np.ndarray | None = None

    @classmethod
    def from_result(cls, res: ShadowFieldResult) -> "ShadowField":
        a, m = res.arrays[res.name], res.metadata
        return cls(int(m["order"]), np.array(m["center"]), float(m["radius"]), a["ao_slope"], a["ao_visibility"],
                   a["prv_mean"], a["prv_basis"], a["prv_weights"], dict(m, name=res.name), a["mom_mean"],
                   a["mom_basis"], a["mom_weights"], a["occlusion"], a["moments"])

    def save(self, path, with_shells: bool = True) -> None:
        """Write an npz (atomically, :mod:`core.fileio`): the arrays and ``metadata`` (JSON)."""
        import json

        arrays = {"ao_slope": self.ao_slope, "ao_visibility": self.ao_visibility, "prv_mean": self.prv_mean,
                  "prv_basis": self.prv_basis, "prv_weights": self.prv_weights, "mom_mean": self.mom_mean,
                  "mom_basis": self.mom_basis, "mom_weights": self.mom_weights,
                  "metadata": np.array(json.dumps(self.metadata))}
        if with_shells and self.occlusion is not None:
            arrays["occlusion"] = self.occlusion
            arrays["moments"] = self.moments
        with fileio.atomic_path(path) as tmp:
            np.savez(tmp, **arrays)

    @classmethod
    def load(cls, path) -> "ShadowField":
        """Read a file written by :meth:`save` (``ValueError`` naming the file when it is not one)."""
        import json
        import zipfile

        try:
            data = np.load(path, allow_pickle=False)
        except (OSError, ValueError, zipfile.BadZipFile) as ex:
            raise ValueError(f"could not read shadow field {path}: {ex}") from None
        with data:
            if "metadata" not in data:
                raise ValueError(f"{path} is not a PRT Baker file (no 'metadata')")
            m = json.loads(str(data["metadata"]))
            if m.get("product") != KIND:
                raise ValueError(f"{path} holds {m.get('product')!r}, not a shadow field (make one with "
                                 "'core.cli shadowfield')")
            if m.get("convention", {}).get("name") != sh.CONVENTION_NAME:
                raise ValueError(f"{path}: SH convention {m.get('convention')!r} is not {sh.CONVENTION_NAME}")
            arr = {k: data[k] for k in data.files if k != "metadata"}
        missing = [k for k in ARRAYS if k not in arr and k not in ("occlusion", "moments")]
        if missing:
            raise ValueError(f"{path}: shadow field without {', '.join(missing)} (a damaged or older file; re-bake)")
        return cls(int(m["order"]), np.array(m["center"], dtype=np.float64), float(m["radius"]), arr["ao_slope"],
                   arr["ao_visibility"], arr["prv_mean"], arr["prv_basis"], arr["prv_weights"], m,
                   arr["mom_mean"], arr["mom_basis"], arr["mom_weights"], arr.get("occlusion"), arr.get("moments"))

    # -- lookups (object frame) --------------------------------------------------------------
    def coefficients(self, dirs, which: str = "prv") -> np.ndarray:
        """``(M, 2, D)`` float64 quadratic coefficients ``[a, b]`` at object-frame directions of
        the occlusion transfer (``which="prv"``, D = n²) or the moments (``"mom"``, D = 3n²)."""
        mean, basis, weights = ((self.prv_mean, self.prv_basis, self.prv_weights) if which == "prv"
                                else (self.mom_mean, self.mom_basis, self.mom_weights))
        mean, basis = mean.reshape(2, -1), basis.reshape(len(basis), 2, -1)
        w = cube_lookup(weights, dirs)  # (M, P)
        basis = basis.astype(np.float64)
        out = np.broadcast_to(mean.astype(np.float64), (len(w),) + mean.shape).copy()
        for p in range(basis.shape[0]):
            out += w[:, p, None, None] * basis[p][None]
        return out

    def occlusion_vector(self, dirs, u) -> np.ndarray:
        """``(M, n²)`` occlusion transfer (object frame) of a facing receiver at ``(dir, u)``;
        ``u`` is clamped to 0..1 (inside the bounding sphere: as on it)."""
        ab = self.coefficients(dirs)
        u = np.clip(np.asarray(u, dtype=np.float64), 0.0, 1.0)[:, None]
        return ab[:, 0] * u * u + ab[:, 1] * u

    def moment_vectors(self, dirs, u) -> np.ndarray:
        """``(M, 3, n²)`` first moments ``∫ (1 − V) ω_a Y_i dω`` (object frame) seen from ``(dir, u)``:
        the lost irradiance of a receiver of normal n is ``Σ_a n_a moments[a]·L`` while the caster
        stays above its horizon."""
        ab = self.coefficients(dirs, "mom")
        u = np.clip(np.asarray(u, dtype=np.float64), 0.0, 1.0)[:, None]
        return (ab[:, 0] * u * u + ab[:, 1] * u).reshape(len(ab), 3, -1)

    def ambient_occlusion(self, dirs, u) -> np.ndarray:
        """``(M,)`` cosine-weighted AO of a receiver facing the centre (the AO field), in 0..1."""
        s = cube_lookup(self.ao_slope[..., None], dirs)[:, 0]
        return np.clip(s * np.clip(np.asarray(u, dtype=np.float64), 0.0, 1.0), 0.0, 1.0)


def cube_lookup(table: np.ndarray, dirs) -> np.ndarray:
    """Bilinear lookup in a ``cube6`` table ``(6, N, N, C)`` at unit directions ``(M, 3)``:
    ``(M, C)`` float64. Texel centres as :func:`core.envmap.cube6_directions`; clamped at the
    face edges (no filtering across faces)."""
    d = np.asarray(dirs, dtype=np.float64).reshape(-1, 3)
    t = np.asarray(table, dtype=np.float64)
    N = t.shape[1]
    ax = np.argmax(np.abs(d), axis=1)
    sign = d[np.arange(len(d)), ax] < 0
    face = 2 * ax + sign
    fr = envmap.CUBE_FACE_FRAMES[face]  # (M, 3 [fwd, right, up], 3)
    fwd = (d * fr[:, 0]).sum(axis=1)
    sx = (d * fr[:, 1]).sum(axis=1) / fwd
    sy = (d * fr[:, 2]).sum(axis=1) / fwd
    col = np.clip((sx + 1.0) * 0.5 * N - 0.5, 0.0, N - 1.0)
    row = np.clip((1.0 - sy) * 0.5 * N - 0.5, 0.0, N - 1.0)
    c0, r0 = np.minimum(col.astype(np.int64), N - 2 if N > 1 else 0), np.minimum(row.astype(np.int64), N - 2 if N > 1 else 0)
    fc, fr_ = (col - c0)[:, None], (row - r0)[:, None]
    c1, r1 = np.minimum(c0 + 1, N - 1), np.minimum(r0 + 1, N - 1)
    return ((1 - fr_) * ((1 - fc) * t[face, r0, c0] + fc * t[face, r0, c1])
            + fr_ * ((1 - fc) * t[face, r1, c0] + fc * t[face, r1, c1]))


def _band_factors(order: int) -> np.ndarray:
    """``A_l`` per flat coefficient: irradiance ``E(n) = Σ A_l L_lm Y_lm(n)``."""
    return np.array([sh_ops.cosine_lobe_a(l) for l in range(order)])[sh.band_of(order)]


def irradiance(lighting, normals) -> np.ndarray:
    """``(M, C)`` unshadowed irradiance of normals ``(M, 3)`` under radiance SH ``(n², C)``."""
    L = np.asarray(lighting, dtype=np.float64)
    order = sh.order_of(L)
    Y = sh.eval_basis(np.asarray(normals, dtype=np.float64).reshape(-1, 3), order) * _band_factors(order)
    return _fixed_dot(Y[:, None, :], L.T[None, :, :])


def max_irradiance(lighting, samples: int = 2048) -> np.ndarray:
    """``(C,)`` the largest unshadowed irradiance of any normal (over a Fibonacci set)."""
    from .volume import sphere_directions

    return np.maximum(irradiance(lighting, sphere_directions(samples)).max(axis=0), 1e-30)


def sphere_cosine_factor(cos_beta, sin2_alpha) -> np.ndarray:
    """Cosine-weighted solid angle of a spherical cap (angular radius α, ``sin2_alpha`` = sin²α)
    whose centre is at angle β from the normal, clipped at the horizon, over ``π sin²α`` (its
    value for a normal facing the cap). The exact closed form (Snyder 1996; Frostbite's
    ``illuminanceSphereOrDisk``); → ``max(cos β, 0)`` for small caps."""
    cb = np.clip(np.asarray(cos_beta, dtype=np.float64), -1.0, 1.0)
    s2 = np.clip(np.asarray(sin2_alpha, dtype=np.float64), 1e-12, 1.0)
    cb, s2 = np.broadcast_arrays(cb, s2)
    full = np.pi * s2 * np.maximum(cb, 0.0)
    sb = np.sqrt(np.maximum(0.0, 1.0 - cb * cb))
    x = np.sqrt(np.maximum(1.0 / s2 - 1.0, 0.0))
    with np.errstate(divide="ignore", invalid="ignore"):
        y = np.clip(-x * cb / np.where(sb > 0, sb, 1.0), -1.0, 1.0)
        sy = sb * np.sqrt(np.maximum(0.0, 1.0 - y * y))
        part = (cb * np.arccos(y) - x * sy) * s2 + np.where(x > 0, np.arctan(sy / np.where(x > 0, x, 1.0)),
                                                            0.5 * np.pi * sy / np.maximum(sy, 1e-300))
    out = np.where(cb * cb > s2, full, np.maximum(part, 0.0))
    out = np.where((cb < 0) & (cb * cb > s2), 0.0, out)
    return out / (np.pi * s2)


@dataclasses.dataclass
class Caster:
    """A baked field placed in the world: ``position`` (3,), ``rotation`` (3, 3) proper
    rotation (object → world), uniform ``scale``."""

    field: ShadowField
    position: np.ndarray
    rotation: np.ndarray | None = None
    scale: float = 1.0


def caster_attenuation(caster: Caster, lighting, points, normals=None, mode: str = "ratio",
                       normal_mode: str = "linear") -> np.ndarray:
    """``(M, C)`` in 0..1: how much one caster leaves of each receiver's irradiance.

    lighting : (n², C) world radiance SH (truncated/padded to the field's order).
    points : (M, 3) world receiver points; normals : (M, 3) unit world normals (None: every
    receiver faces the caster, the notes' basic form).
    mode : ``"ratio"`` = shadowed / unshadowed irradiance of the receiver; ``"max"`` =
    1 − occluded / (largest unshadowed irradiance of any normal).
    normal_mode : ``"linear"`` (default: the moment vectors dotted with the receiver's normal,
    exact while the caster is above the receiver's horizon; where it crosses it, plus the
    equivalent sphere's below-horizon share), ``"facing"`` (the field as baked: the receiver is taken to face the caster),
    ``"cosine"`` (occluded irradiance × max(cos β, 0), β between the normal and the direction to
    the caster: the notes' modulation for horizontal/vertical receivers) or ``"sphere"`` (the
    caster as the sphere of the same facing AO, clipped at the receiver's horizon:
    :func:`sphere_cosine_factor`; exact for a sphere under uniform light).
    """
    if mode not in MODES:
        raise ValueError(f"unknown mode {mode!r}; use one of {', '.join(MODES)}")
    if normal_mode not in NORMAL_MODES:
        raise ValueError(f"unknown normal mode {normal_mode!r}; use one of {', '.join(NORMAL_MODES)}")
    f = caster.field
    n2 = f.order * f.order
    L = np.asarray(lighting, dtype=np.float64)
    if L.ndim == 1:
        L = L[:, None]
    Lf = np.zeros((n2, L.shape[1]))
    m = min(n2, L.shape[0])
    Lf[:m] = L[:m]
    Rw = np.eye(3) if caster.rotation is None else np.asarray(caster.rotation, dtype=np.float64)
    s = float(caster.scale)
    if not s > 0:
        raise ValueError(f"caster scale must be positive, got {caster.scale!r}")
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    centre_w = np.asarray(caster.position, dtype=np.float64).reshape(3) + s * (Rw @ f.center)
    v = p - centre_w
    d = np.sqrt((v * v).sum(axis=1))
    d_safe = np.maximum(d, 1e-12)
    omega_w = v / d_safe[:, None]
    omega_o = _fixed_dot(omega_w[:, None, :], Rw.T[None, :, :])  # Rᵀ ω: object frame
    u = np.minimum((f.radius * s / d_safe) ** 2, 1.0)
    O = f.occlusion_vector(omega_o, u)  # (M, n²) object frame
    # lighting in the caster's object frame (explicit sums: no BLAS rounding in the result)
    D = sh_rotate.rotation_matrix(Rw.T, f.order)
    L_obj = _fixed_dot(D[:, None, :], Lf.T[None, :, :])  # (n², C)
    occ = _fixed_dot(O[:, None, :], L_obj.T[None, :, :])  # (M, C): facing receiver's lost irradiance
    to_caster = -omega_w
    if normals is None or normal_mode == "facing":
        unsh = irradiance(Lf, to_caster)
        g = np.ones(len(p))
    else:
        nrm = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
        unsh = irradiance(Lf, nrm)
        cb = (nrm * to_caster).sum(axis=1)
        if normal_mode == "cosine":
            g = np.maximum(cb, 0.0)
        else:
            s2 = np.clip(O[:, 0] / (math.pi * Y00), 1e-9, 1.0)  # sin² of the equivalent sphere
            g = sphere_cosine_factor(cb, s2)
    lost = np.maximum(g[:, None] * occ, 0.0)
    if normals is not None and normal_mode == "linear":
        # ∫ (1 − V) L (n·ω) dω = Σ_a n_a moments_a · L: exact (to the fits) while the caster's cap
        # is above the horizon, where max(n·ω, 0) = n·ω. Where it crosses the horizon the signed
        # integral counts the part below negatively; the equivalent sphere's clipped − signed
        # difference (g − cos β ≥ 0, zero above the horizon) times the facing loss adds it back,
        # which is exact for a sphere under uniform light and continuous everywhere.
        T = f.moment_vectors(omega_o, u)  # (M, 3, n²) object frame
        n_o = _fixed_dot(nrm[:, None, :], Rw.T[None, :, :])
        lin = np.zeros_like(occ)
        for a in range(3):
            lin += n_o[:, a:a + 1] * _fixed_dot(T[:, a, None, :], L_obj.T[None, :, :])
        lost = np.maximum(lin + (g - cb)[:, None] * occ, 0.0)
    if mode == "ratio":
        with np.errstate(divide="ignore", invalid="ignore"):
            att = np.where(unsh > 1e-12, 1.0 - lost / np.where(unsh > 1e-12, unsh, 1.0), 1.0)
    else:
        att = 1.0 - lost / max_irradiance(Lf)[None, :]
    return np.clip(att, 0.0, 1.0)


def combine(attenuations) -> np.ndarray:
    """Several casters: the product of their attenuations. Where two casters cover the same part
    of the sky the product darkens twice (the double-darkening limit, ``docs/shadows.md``)."""
    out = None
    for a in attenuations:
        out = np.array(a, dtype=np.float64) if out is None else out * a
    if out is None:
        raise ValueError("no casters given")
    return out


def attenuation(casters, lighting, points, normals=None, mode: str = "ratio", normal_mode: str = "linear"):
    """``(M, C)``: the product of :func:`caster_attenuation` over ``casters`` (a list of :class:`Caster`)."""
    if isinstance(casters, Caster):
        casters = [casters]
    return combine(caster_attenuation(c, lighting, points, normals, mode, normal_mode) for c in casters)
