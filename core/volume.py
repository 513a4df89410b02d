"""Irradiance-volume probes: a relightable SH transfer matrix at every point of a 3D grid.

Product ``volume_sh`` (domain ``grid``). At each probe the incident radiance from all
directions is a spherical function; for distant lighting ``L`` given as SH it is linear in
``L``, so each probe stores a **transfer matrix** (D3DX's ``ComputeVolumeSamplesDirectSH``,
Sloan's "parameterized radiance volumes")::

    R[a, c] = Σ_b M[a, b, c] · L[b, c]          (probe radiance SH, order n_out, channel c)

with ``a`` over the ``n_out²`` probe coefficients and ``b`` over the ``n_in²`` lighting
coefficients (the lighting order may exceed the probe order: a 9×25 matrix keeps what a
sharp sun does to the probe's low-order radiance). Both indices are SH in the **world frame**
(``docs/conventions.md``); volumes are never rotated into an object frame.

Estimator. Each probe traces ``S`` rays over the whole sphere: one spherical-Fibonacci (or
Hammersley) set ``ω_k`` shared by every probe, turned by a random rotation ``Q_p`` per probe
(deterministic for the seed and the probe's grid index), weights ``w = 4π/S``. With
``d_k = Q_p ω_k``::

    M[a, b, c] = Σ_{k escapes}   w Y_a(d_k) Y_b(d_k)          (the environment seen directly)
               + Σ_{k front hit} w Y_a(d_k) T_hit,k[b, c]      (the surface's exit radiance)
               + f_esc · (I − Σ_k w Y_a(d_k) Y_b(d_k))          (quadrature correction)

``T_hit,k`` is the per-vertex transfer of a joint :class:`core.transfer.TransferBake` of the
scene's meshes, interpolated at the hit with barycentrics: so shadows *and* the light the
surfaces reflect (``bounces``) are in the matrix. Hits on back faces and on blocker meshes
contribute nothing; back faces make the probe invalid (below). ``f_esc`` is the escaping
fraction: the correction makes a probe in empty space exactly ``[I | 0]`` and vanishes as S
grows. Because ``Y(Q ω) = D(Q) Y(ω)``, every sum runs on the shared local set (one matrix
product per chunk of probes, no per-ray SH evaluation) and is rotated once per probe by
``D(Q_p)`` (:func:`core.sh_rotate.rotate_zyz_batch`).

``bounces`` counts surface reflections on the way to the probe: 0 = surfaces are black
occluders (shadows only), 1 = the surfaces' shadowed direct exit radiance, B ≥ 2 = the
surfaces' transfer interreflected with B − 1 bounces. The surfaces' transfer is baked at
``surface_order`` (default: ``order_in``; lower is faster): columns ``b ≥ surface_order²`` of
the matrix then hold only directly seen environment light (``docs/volumes.md``, "Orders").

Validity, virtual offset, dilation (``docs/volumes.md`` has the rules and their sources):

- ``validity`` = 1 − (fraction of the probe's rays that hit a back face) (EEVEE's definition);
  a probe with a back-face fraction above ``validity_threshold`` is inside geometry;
- virtual offset (DDGI's relocation rule, EEVEE's surface bias): an invalid probe moves along
  its closest back-face ray past that face by ``0.5 × surface_bias × spacing``; a valid probe
  closer than ``surface_bias × spacing`` to a front face moves out along that face's normal.
  A move is kept only if the total offset stays inside the ellipsoid of 0.45 × the grid
  spacing (DDGI's cap) and the probe is re-traced there (at most :data:`OFFSET_STEPS` times);
- dilation: probes still invalid are replaced by the 1/d²-weighted mean of valid neighbours
  within ``dilation_radius`` cells, repeated outwards until every probe is filled.

Product contract (registry kind ``volume_sh``, domain ``grid``; see :mod:`core.products`)
    Arrays of the one target (the volume's name): ``matrix`` (NX, NY, NZ, n_out², n_in², 3)
    float32, world frame; ``validity`` (NX, NY, NZ) float32; ``valid`` (NX, NY, NZ) bool
    (validity test passed after the virtual offset: false = the matrix was filled by
    dilation); ``offset`` (NX, NY, NZ, 3) float32 world units (the virtual offset the probe
    was traced at); ``positions`` (NX, NY, NZ, 3) float64 the grid points (``offset`` not
    added). Grid index ``[i, j, k]`` is the point ``bounds_min + (i, j, k) · spacing``.
    Metadata keys: ``matrix`` (the formula, in words), ``order`` (n_out), ``order_in``,
    ``surface_order`` (0: surfaces black), ``bounds`` ([x0, y0, z0, x1, y1, z1]), ``resolution`` ([NX, NY, NZ]),
    ``spacing``, ``samples`` (rays per probe), ``surface_samples``, ``bounces``, ``ray_set``,
    ``seed``, ``validity_threshold``, ``virtual_offset``, ``offset_limit``, ``surface_bias``,
    ``dilation_radius``, ``probes``, ``probes_invalid``, ``probes_offset``,
    ``probes_unfilled``, ``estimator`` (in words), ``ray_backend``, ``rays``, ``meshes`` and
    ``timings``. Settings: :data:`FIELDS` plus ``bounds`` and ``resolution`` (API only:
    they come from the volume object or the command line's ``--bounds``/``--resolution``).
    :func:`to_object_space` returns the arrays unchanged: a volume lives in the world frame
    and its grid is axis-aligned there.

Relighting, interpolation with the leak rule, SH gradients, PCA compression and npz files:
:mod:`core.volume_ops`.
"""
from __future__ import annotations

import dataclasses
import functools
import math
import time
from typing import NamedTuple

import numpy as np

from . import fixedsum, frames, jobs, sampling, sh, sh_rotate
from .jobs import Pass
from .log import Log
from .result import ProductResult
from .scene import PreparedScene, prepare as prepare_scene
from .settings import Field, check_ranges, defaults, tracing_fields, validated

KIND = "volume_sh"
LABEL = "PRT probe volume"
DOMAIN = "grid"

MAX_AXIS = 256  # probes along one axis
MAX_PROBES = 1 << 18  # 262 144 = 64³ probes: 0.7 GiB of 9×25 RGB float32 matrices
OFFSET_LIMIT = 0.45  # DDGI: offsets stay inside the ellipsoid of 0.45 × spacing
OFFSET_STEPS = 3  # re-traces of moved probes at most
MAX_COLOUR_CLASSES = 2  # up to this many albedo chromaticities: hit gathers per class
RAY_SETS = ("fibonacci", "hammersley")

ARRAYS = {
    "matrix": ("(NX, NY, NZ, n_out², n_in², 3)", "float32", "world frame (both SH indices); never rotated"),
    "validity": ("(NX, NY, NZ)", "float32", "-"),
    "valid": ("(NX, NY, NZ)", "bool", "-"),
    "offset": ("(NX, NY, NZ, 3)", "float32", "world frame"),
    "positions": ("(NX, NY, NZ, 3)", "float64", "world frame"),
}
METADATA_KEYS = ("matrix", "order", "order_in", "surface_order", "bounds", "resolution", "spacing", "samples",
                 "surface_samples", "bounces", "ray_set", "seed", "validity_threshold", "virtual_offset",
                 "offset_limit", "surface_bias", "dilation_radius", "probes", "probes_invalid", "probes_offset",
                 "probes_unfilled", "estimator", "ray_backend", "rays", "meshes", "timings")

FIELDS = (
    Field("order", int, 3, "Order", "probe SH order n_out (the radiance each probe returns: n_out² coefficients)",
          minimum=1, maximum=8),
    Field("order_in", int, 5, "Lighting order", "lighting SH order n_in the matrices take (may exceed the probe "
          "order: 5 → 9×25 matrices keep more of a sharp sun)", minimum=1, maximum=8),
    Field("samples", int, 1024, "Samples", "rays per probe over the whole sphere", minimum=1,
          maximum=sampling.MAX_SAMPLES, soft_maximum=8192),
    Field("surface_samples", int, 256, "Surface samples", "rays per surface vertex for the surfaces' transfer",
          minimum=1, maximum=sampling.MAX_SAMPLES, soft_maximum=4096),
    Field("surface_order", int, None, "Surface order", "SH order of the surfaces' transfer that probes see "
          "(default: the lighting order; lower is faster and blurs the lighting's effect on the surfaces)",
          minimum=1, maximum=8, ui=False),
    Field("bounces", int, 1, "Bounces", "surface reflections on the way to a probe (0: surfaces only shadow; "
          "1: their direct exit radiance; B: B-1 interreflection bounces between them)", minimum=0, maximum=64,
          soft_maximum=4),
    Field("seed", int, 0, "Seed", "random seed of the per-probe ray rotations and the surface bake", minimum=0),
    Field("validity_threshold", float, 0.5, "Validity threshold", "back-face fraction of a probe's rays above "
          "which it is inside geometry (invalid)", minimum=0.0, maximum=1.0),
    Field("virtual_offset", bool, True, "Virtual offset", "move probes stuck just inside walls (or sitting on a "
          "surface) out to free space, by at most 0.45 × the grid spacing"),
    Field("surface_bias", float, 0.05, "Surface bias", "distance probes keep from front faces, × the smallest "
          "grid spacing", minimum=0.0, maximum=0.45, ui=False),
    Field("dilation_radius", int, 1, "Dilation radius", "cells searched for valid neighbours to fill an invalid "
          "probe (repeated outwards until every probe is filled)", minimum=1, maximum=5),
    Field("ray_set", str, "fibonacci", "Ray set", "the low-discrepancy direction set every probe turns",
          choices=(("fibonacci", "Spherical Fibonacci", "Spherical Fibonacci points (lowest quadrature error)"),
                   ("hammersley", "Hammersley", "Hammersley points mapped to the sphere")),
          ui=False),
    *tracing_fields(1 << 16),
)
_DEFAULTS = defaults(FIELDS)


@dataclasses.dataclass
class VolumeSettings:
    """Settings of a volume bake: :data:`FIELDS` plus the grid (``bounds``, ``resolution``)."""

    bounds: tuple = (0.0, 0.0, 0.0, 1.0, 1.0, 1.0)  # x0, y0, z0, x1, y1, z1 (world)
    resolution: tuple = (4, 4, 4)  # NX, NY, NZ probes, bounds inclusive
    order: int = _DEFAULTS["order"]
    order_in: int = _DEFAULTS["order_in"]
    samples: int = _DEFAULTS["samples"]
    surface_samples: int = _DEFAULTS["surface_samples"]
    surface_order: int = _DEFAULTS["surface_order"]
    bounces: int = _DEFAULTS["bounces"]
    seed: int = _DEFAULTS["seed"]
    validity_threshold: float = _DEFAULTS["validity_threshold"]
    virtual_offset: bool = _DEFAULTS["virtual_offset"]
    surface_bias: float = _DEFAULTS["surface_bias"]
    dilation_radius: int = _DEFAULTS["dilation_radius"]
    ray_set: str = _DEFAULTS["ray_set"]
    workers: int = _DEFAULTS["workers"]
    chunk_rays: int = _DEFAULTS["chunk_rays"]
    backend: str = _DEFAULTS["backend"]

    def validate(self) -> "VolumeSettings":
        """Check the grid and every field (in place; returns self). ``ValueError`` with the reason."""
        self.bounds = check_bounds(self.bounds)
        self.resolution = check_resolution(self.resolution)
        sh.check_order(self.order)
        sh.check_order(self.order_in)
        sampling.check_samples(self.samples)
        sampling.check_samples(self.surface_samples)
        if isinstance(self.validity_threshold, int) and not isinstance(self.validity_threshold, bool):
            self.validity_threshold = float(self.validity_threshold)
        if isinstance(self.surface_bias, int) and not isinstance(self.surface_bias, bool):
            self.surface_bias = float(self.surface_bias)
        check_ranges(self, FIELDS)
        if not isinstance(self.virtual_offset, (bool, np.bool_)):
            raise ValueError(f"virtual_offset must be true or false, got {self.virtual_offset!r}")
        self.surface_order = self.order_in if self.surface_order is None else min(int(self.surface_order),
                                                                                    int(self.order_in))
        return self


def check_bounds(bounds) -> tuple:
    """``(x0, y0, z0, x1, y1, z1)`` floats with ``x0 < x1`` etc. (``ValueError`` otherwise)."""
    try:
        b = np.asarray(bounds, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise ValueError(f"bounds must be six numbers x0,y0,z0,x1,y1,z1, got {bounds!r}") from None
    if b.size != 6:
        raise ValueError(f"bounds must be six numbers x0,y0,z0,x1,y1,z1, got {b.size}")
    if not np.all(np.isfinite(b)):
        raise ValueError(f"bounds must be finite, got {b.tolist()}")
    lo, hi = b[:3], b[3:]
    for axis, a, z in zip("xyz", lo, hi):
        if z == a:
            raise ValueError(f"bounds are empty along {axis}: {axis}0 = {axis}1 = {a:g} (the box needs a size)")
        if z < a:
            raise ValueError(f"bounds are inverted along {axis}: {axis}0 = {a:g} > {axis}1 = {z:g} "
                             "(give the minimum corner first)")
    return tuple(float(x) for x in b)


def check_resolution(resolution) -> tuple:
    """``(NX, NY, NZ)`` ints, each in 2..:data:`MAX_AXIS`, product ≤ :data:`MAX_PROBES`."""
    try:
        r = [v for v in np.asarray(resolution).reshape(-1)]
    except (TypeError, ValueError):
        raise ValueError(f"resolution must be three integers NX,NY,NZ, got {resolution!r}") from None
    if len(r) != 3:
        raise ValueError(f"resolution must be three integers NX,NY,NZ, got {len(r)} values")
    out = []
    for axis, v in zip("XYZ", r):
        if isinstance(v, (bool, np.bool_)) or not float(v).is_integer():
            raise ValueError(f"resolution N{axis} must be an integer, got {v!r}")
        v = int(v)
        if v < 2:
            raise ValueError(f"resolution N{axis} = {v}: a volume needs at least 2 probes along each axis "
                             "(the bounds are inclusive)")
        if v > MAX_AXIS:
            raise ValueError(f"resolution N{axis} = {v} is absurd (limit {MAX_AXIS} probes per axis)")
        out.append(v)
    total = out[0] * out[1] * out[2]
    if total > MAX_PROBES:
        raise ValueError(f"resolution {out[0]}x{out[1]}x{out[2]} = {total} probes exceeds the limit of "
                         f"{MAX_PROBES} probes (64³); use a coarser grid or several volumes")
    return tuple(out)


# ------------------------------------------------------------------------------- the grid
@dataclasses.dataclass(frozen=True)
class Grid:
    """An axis-aligned probe grid: ``resolution`` points per axis from ``lo`` to ``hi`` inclusive."""

    lo: np.ndarray  # (3,) float64
    hi: np.ndarray  # (3,) float64
    resolution: tuple  # (NX, NY, NZ)

    @classmethod
    def from_bounds(cls, bounds, resolution) -> "Grid":
        b = check_bounds(bounds)
        return cls(np.array(b[:3]), np.array(b[3:]), check_resolution(resolution))

    @property
    def spacing(self) -> np.ndarray:
        """(3,) float64 distance between neighbouring probes along x, y, z."""
        return (self.hi - self.lo) / (np.array(self.resolution) - 1)

    @property
    def count(self) -> int:
        return int(np.prod(self.resolution))

    def points(self) -> np.ndarray:
        """(NX, NY, NZ, 3) float64 grid points, index ``[i, j, k]`` = lo + (i, j, k) · spacing."""
        axes = [np.linspace(a, b, n) for a, b, n in zip(self.lo, self.hi, self.resolution)]
        return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1)

    def to_grid(self, points) -> np.ndarray:
        """(N, 3) continuous grid coordinates of world points (0 .. N-1 inside the box)."""
        return (np.asarray(points, dtype=np.float64) - self.lo) / self.spacing


# ------------------------------------------------------------------------------- ray sets
def sphere_directions(samples: int, ray_set: str = "fibonacci") -> np.ndarray:
    """``(S, 3)`` float64 unit directions evenly covering the sphere (weight 4π/S each).

    ``fibonacci``: ``z_k = 1 − (2k+1)/S``, ``φ_k = k · 2π(1 − 1/φ_golden)`` (the spherical
    Fibonacci lattice). ``hammersley``: :func:`core.sampling.sphere`.
    """
    s = sampling.check_samples(samples)
    if ray_set == "fibonacci":
        k = np.arange(s, dtype=np.float64)
        z = 1.0 - (2.0 * k + 1.0) / s
        phi = k * (np.pi * (3.0 - math.sqrt(5.0)))  # golden angle
        r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
        return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)
    if ray_set == "hammersley":
        return sampling.sphere(s, "hammersley")
    raise ValueError(f"unknown ray set {ray_set!r}; use one of {', '.join(RAY_SETS)}")


def probe_rotations(count: int, seed: int):
    """Uniformly random rotations, one per probe: ``alpha, beta, gamma`` (count,) ZYZ Euler
    angles (``Rz(α) Ry(β) Rz(γ)``), deterministic for the seed and the probe's flat index."""
    u = np.random.default_rng([seed, 0x701]).random((count, 3))
    return 2.0 * np.pi * u[:, 0], np.arccos(1.0 - 2.0 * u[:, 1]), 2.0 * np.pi * u[:, 2]


# ------------------------------------------------------------------------------- results
class VolumeResult(ProductResult):
    """A :class:`ProductResult` of kind ``volume_sh`` with one target (the volume's name)."""

    def __init__(self, name: str, arrays: dict, metadata: dict):
        super().__init__(KIND, DOMAIN, {name: arrays}, metadata)
        self.name = name

    def __getitem__(self, key):
        return self.arrays[self.name][key]

    @property
    def grid(self) -> Grid:
        return Grid.from_bounds(self.metadata["bounds"], self.metadata["resolution"])


def to_object_space(arrays: dict, R) -> dict:
    """A volume's arrays are world-frame data on an axis-aligned world grid: returned as they
    are, whatever ``R`` (the Blender layer bakes a volume object's world-space box)."""
    return dict(arrays)


# ------------------------------------------------------------------------------- the bake
class _Traced(NamedTuple):
    rows: np.ndarray  # (Pc,) flat probe indices
    matrix: np.ndarray  # (Pc, n_out², n_in², 3) float32
    back_fraction: np.ndarray  # (Pc,) float32
    back_t: np.ndarray  # (Pc,) float64 world distance of the closest back face (inf: none)
    back_dir: np.ndarray  # (Pc, 3) float64 its ray direction
    front_h: np.ndarray  # (Pc,) float64 distance to the closest front face's plane (inf: none)
    front_n: np.ndarray  # (Pc, 3) float64 that face's unit normal


class VolumeBake(jobs.ChunkedJob):
    """The probe-volume product's job (``docs/volumes.md``, ``docs/core-api.md``).

    meshes : list of :class:`core.scene.MeshInput` (the scene; ``receiver`` and ``reflector``
        meshes reflect light to the probes, ``blocker`` meshes only occlude).
    surface_transfer : optional ``{mesh name: (V, n², 3)}`` world-frame transfer of an existing
        joint bake of the same meshes to reuse instead of baking the surfaces (its order is the
        surface order, truncated to ``order_in``); meshes it lacks reflect nothing. Ignored
        when ``bounces`` is 0 (surfaces then only occlude).
    name : the result's target name (the volume object's name).

    Passes: the surfaces' transfer bake (stages ``surface trace``, ``surface bounce k/B``),
    ``probe`` (every probe), ``offset k`` (re-traces of moved probes); dilation runs in
    :meth:`finish`.
    """

    allow_factoring = True  # tests switch the colour-factored hit gathers off to compare

    def __init__(self, meshes, settings: VolumeSettings, log: Log | None = None, surface_transfer: dict | None = None,
                 name: str = "volume"):
        super().__init__()
        t0 = time.perf_counter()
        self.settings = s = validated(settings)
        self.log = log if log is not None else Log()
        self.workers = s.workers
        self.name = name
        self.grid = Grid.from_bounds(s.bounds, s.resolution)
        self.no2, self.ni2 = s.order * s.order, s.order_in * s.order_in
        self.check_memory()  # before the surfaces' bake and the scene set-up
        meshes = list(meshes)
        self.surface = None
        reflect = [m.role != "blocker" for m in meshes]
        if surface_transfer is None and s.bounces > 0 and any(reflect):
            from . import transfer

            # Every non-blocker mesh reflects light to the probes, so each needs a transfer.
            surf = [dataclasses.replace(m, role="receiver") if m.role == "reflector" else m for m in meshes]
            mode = "shadowed" if s.bounces == 1 else "interreflected"
            ts = transfer.BakeSettings(order=s.surface_order, samples=s.surface_samples, mode=mode,
                                       bounces=s.bounces - 1, seed=s.seed, workers=s.workers, backend=s.backend)
            self.surface = transfer.TransferBake(surf, ts, self.log)
            self.scene: PreparedScene = self.surface.scene
        else:
            self.scene = prepare_scene(meshes, self.log)
        self.surface_order = s.surface_order
        if surface_transfer is not None and s.bounces > 0:
            self._T = self._given_transfer(surface_transfer)
        elif self.surface is None:  # nothing reflects (or bounces = 0): surfaces are black occluders
            self.surface_order = 0
            self._T = None
        self.engine = self.scene.build_engine(s.backend, self.log)
        self._faces_t = np.ascontiguousarray(self.scene.faces.T, dtype=np.int32)  # (3, F)
        fn = self.scene.face_normals.astype(np.float64)
        self._face_units = (fn / np.maximum(np.linalg.norm(fn, axis=1), 1e-30)[:, None]).astype(np.float32)

        # The shared local ray set and its SH tables (float32, as the tracer works).
        S = s.samples
        self.local_dirs = sphere_directions(S, s.ray_set)
        self._local_dirs32 = self.local_dirs.astype(np.float32)
        self.weight = 4.0 * np.pi / S
        yo = sh.eval_basis(self.local_dirs, s.order)
        yi = sh.eval_basis(self.local_dirs, s.order_in)
        # w Y_a(ω_k) on the exact-product grid (core.fixedsum.exact_products): the hit term's
        # sum over the rays is the same bits for any chunking and BLAS kernel.
        self._yo_w = fixedsum.product_table(yo * self.weight)  # (S, n_out²) float64
        # Khatri–Rao table K[k, a·n_in² + b] = w Y_a(ω_k) Y_b(ω_k): escapes @ K is the escape sum.
        # On the exact-sum grid (core.fixedsum): blocked @ K is exact, so a probe's escape term
        # is the same bits for any chunking and BLAS kernel.
        self._kr = fixedsum.exact_table(((yo * self.weight)[:, :, None] * yi[:, None, :]).reshape(S, -1))
        self.quad = self._kr.sum(axis=0).reshape(self.no2, self.ni2)  # exact (any order)
        ident = np.zeros((self.no2, self.ni2))
        m = min(self.no2, self.ni2)
        ident[np.arange(m), np.arange(m)] = 1.0
        self._ident = ident
        self.quad_error = (ident - self.quad).astype(np.float32)  # I − Σ_k w Y_a Y_b (local)

        P = self.grid.count
        self.points = self.grid.points().reshape(P, 3)
        self.alpha, self.beta, self.gamma = probe_rotations(P, s.seed)
        self._R = sh_rotate.euler_zyz_matrix(self.alpha, self.beta, self.gamma).astype(np.float32)
        spacing = self.grid.spacing
        self.bias = float(s.surface_bias * spacing.min())
        self.offset = np.zeros((P, 3))
        self.matrix = np.zeros((P, self.no2, self.ni2, 3), dtype=np.float32)
        self.back_fraction = np.zeros(P, dtype=np.float32)
        self.moved = np.zeros(P, dtype=bool)
        self._stats = None
        self.timings["prepare_s"] = time.perf_counter() - t0

    # -- cluster workers (core.cluster) ----------------------------------------------------
    # Driver-side state: results being assembled, the surface job (its passes ship their own
    # state), the offsets (an argument of _trace), the given transfer (laid out by _set_surface).
    local_only = ("engine", "surface", "matrix", "back_fraction", "moved", "_stats", "offset", "_T")

    def __getstate__(self):  # also on a worker (Dask copies states between workers)
        eng = self.__dict__.get("engine")
        return {**super().__getstate__(), "_worker_backend": eng.backend if eng is not None else self._worker_backend}

    def worker_setup(self):
        self.engine = self.scene.build_engine(self._worker_backend)

    def chunk_bytes(self) -> int:
        """Working memory of one chunk of probes (core.cluster's estimate): the rays, the dense
        (surface transfer rows × rays) hit gather (float32 and its float64 copy) and the chunk's matrices."""
        s = self.settings
        rows = 3 * (self.surface_order or 0) ** 2
        probes = max(1, s.chunk_rays // s.samples)
        return s.chunk_rays * (96 + 16 * rows) + probes * self.no2 * self.ni2 * 3 * 4 * 3

    # -- surfaces --------------------------------------------------------------------------
    def _given_transfer(self, given: dict) -> np.ndarray:
        sc = self.scene
        order = None
        T = None
        for i, name in enumerate(sc.names):
            if name not in given or sc.roles[i] == "blocker":
                continue
            t = np.asarray(given[name], dtype=np.float32)
            n = sc.offsets[i + 1] - sc.offsets[i]
            if t.ndim != 3 or t.shape[0] != n or t.shape[2] != 3:
                raise ValueError(f"surface transfer of mesh {name!r} must have shape ({n}, n², 3), got {t.shape}")
            o = sh.order_from_num_coeffs(t.shape[1])
            if order is None:
                order = min(o, self.settings.order_in)
                T = np.zeros((sc.vertex_count, order * order, 3), dtype=np.float32)
            elif min(o, self.settings.order_in) != order:
                raise ValueError("surface transfers of different orders given")
            T[sc.mesh_vertices(i)] = t[:, : order * order]
        unknown = set(given) - set(sc.names)
        if unknown:
            raise ValueError(f"surface transfer given for unknown meshes {sorted(unknown)}")
        if T is None:
            self.surface_order = 0
            return None
        self.surface_order = order
        return T

    def _set_surface(self, T: np.ndarray | None):
        """Lay out the surface transfer ``T (Vall, n_s², 3)`` for the hit gathers: transposed,
        with a zero column for misses.

        When ``T[v, :, c] = ρ_c(f) · G[v, :]`` with one colour ``ρ(f)`` per triangle (one bounce
        with triangle-constant albedo, or grey albedo with any bounces — the common cases), the
        hit term gathers the colourless ``G`` (n_s² rows instead of 3·n_s²) and multiplies by
        the hit triangle's colour afterwards: :attr:`factored` (the same sum, 2–3× less data).
        """
        self._Tt = self._Gt = self._St = self._face_class = None
        self.factored = False
        self._hit_rows = 0
        if T is None:
            return
        n = T.shape[0]
        self._hit_rows = T.shape[1]
        sc = self.scene
        fa = sc.albedo[sc.faces]  # (F, 3 corners, 3)
        if self.allow_factoring and np.all(fa == fa[:, :1]):
            # G'_v = T[v, :, c*] (c* = the vertex's brightest albedo channel); the triangle's
            # colour is its albedo's chromaticity ρ / max ρ (zero for black triangles).
            rho = sc.albedo.astype(np.float64)
            k = np.argmax(rho, axis=1)
            G = T[np.arange(n), :, k].astype(np.float64)
            top = rho[np.arange(n), k]
            chroma_v = rho / np.where(top > 0, top, 1.0)[:, None]
            err = np.abs(chroma_v[:, None, :] * G[:, :, None] - T).max() if n else 0.0
            if err <= 1e-5 * max(float(np.abs(T).max()), 1e-30):
                self._Gt = np.zeros((T.shape[1], n + 1), dtype=np.float32)
                self._Gt[:, :n] = G.T
                fr = fa[:, 0].astype(np.float64)
                ftop = fr.max(axis=1)
                chroma = np.where(ftop[:, None] > 0, fr / np.where(ftop > 0, ftop, 1.0)[:, None], 0.0)
                lit = (ftop > 0) & ~sc.face_blocker
                keys, cls = np.unique(np.round(chroma[lit], 6), axis=0, return_inverse=True)
                if len(keys) <= MAX_COLOUR_CLASSES:
                    # Few colours: one gather and one product per colour class, the colour
                    # applied to the (tiny) result (no per-slot colour multiply).
                    self._face_class = np.full(len(sc.faces), -1, dtype=np.int64)
                    self._face_class[lit] = cls.reshape(-1)
                    self._chromas = keys.astype(np.float32)
                else:
                    self._face_class = None
                    self._St = np.zeros((3, len(sc.faces) + 1), dtype=np.float32)
                    self._St[:, :-1] = chroma.T
                self.factored = True
                return
        Tt = np.zeros((T.shape[1] * 3, n + 1), dtype=np.float32)
        Tt[:, :n] = T.reshape(n, -1).T
        self._Tt = Tt

    # -- one chunk of probes -----------------------------------------------------------------
    def _trace(self, offset: np.ndarray, rows: np.ndarray) -> _Traced:
        """Trace probes ``rows`` at ``offset[rows]`` (the (P, 3) offsets are an argument, not
        state: a cluster run ships them once per pass, :mod:`core.cluster`)."""
        s = self.settings
        S, Pc = s.samples, len(rows)
        eng = self.engine
        org, dirs = self.ray_batch(rows, offset)
        hits = eng.intersect(org, dirs, local=True)  # u, v, t come with it at ~5 % over closest_prim
        prim = hits.prim
        hr = np.flatnonzero(prim >= 0)
        ph = prim[hr]
        fn = self._face_units[ph]
        dots = np.einsum("ij,ij->i", fn, dirs[hr])  # cos between the unit face normal and the ray
        front = dots < 0
        back_rows = hr[~front]
        back_count = np.bincount(back_rows // S, minlength=Pc)
        probe_ix = np.arange(Pc)

        # Relocation statistics: the closest back face (distance, direction) and the closest
        # front-face plane (perpendicular distance t·|n̂·d|, unit normal) of each probe.
        t = np.full(Pc * S, np.inf, dtype=np.float32)
        t[back_rows] = hits.t[back_rows]
        kb = t.reshape(Pc, S).argmin(axis=1)
        back_slot = probe_ix * S + kb
        back_t = t[back_slot].astype(np.float64) / eng.scale
        back_dir = dirs[back_slot].astype(np.float64)
        fh = hr[front]
        t[:] = np.inf
        t[fh] = hits.t[fh] * -dots[front]
        kf = t.reshape(Pc, S).argmin(axis=1)
        front_slot = probe_ix * S + kf
        front_h = t[front_slot].astype(np.float64) / eng.scale
        front_n = self._face_units[np.maximum(prim[front_slot], 0)].astype(np.float64)

        # Escape term, local frame: one product with the Khatri–Rao table, then the correction.
        # E = Σ_esc w Y_a Y_b + f_esc·(I − quad) = f_esc·I − (Σ_blocked w Y_a Y_b − f_blk·quad):
        # the blocked sum is exact (core.fixedsum), and both ends come out exact: nothing blocked
        # gives I, everything blocked 0.
        blk = np.zeros(Pc * S, dtype=bool)
        blk[hr] = True
        blk = blk.reshape(Pc, S)
        f_blk = np.count_nonzero(blk, axis=1) / S
        occ_sum = fixedsum.masked_sums(blk, self._kr).reshape(Pc, self.no2, self.ni2)
        E = ((1.0 - f_blk)[:, None, None] * self._ident
             - (occ_sum - f_blk[:, None, None] * self.quad)).astype(np.float32)
        # Input side to the world frame: E D_inᵀ = (D_in Eᵀ)ᵀ.
        E = sh_rotate.rotate_zyz_batch(np.ascontiguousarray(E.transpose(0, 2, 1)), self.alpha[rows],
                                       self.beta[rows], self.gamma[rows]).transpose(0, 2, 1)
        M = np.empty((Pc, self.no2, self.ni2, 3), dtype=np.float32)
        M[...] = E[..., None]

        # Hit term: front hits on reflecting triangles see the interpolated surface transfer.
        if self._hit_rows:
            keep = front & ~self.scene.face_blocker[ph]
            hk = hr[keep]
            if len(hk):
                M[:, :, : self._hit_rows, :] += self._hit_term(hk, ph[keep], hits, Pc)
        # Output side to the world frame.
        M = sh_rotate.rotate_zyz_batch(M.reshape(Pc, self.no2, -1), self.alpha[rows], self.beta[rows],
                                       self.gamma[rows]).reshape(Pc, self.no2, self.ni2, 3)
        return _Traced(rows, M.astype(np.float32, copy=False), (back_count / S).astype(np.float32),
                       back_t, back_dir, front_h, front_n)

    def _hit_term(self, hk, pk, hits, Pc):
        """``Σ_k w Y_a(ω_k) T(q_k)`` per probe, local output frame: (Pc, n_out², n_s², 3).

        hk : (H,) ray slots (``p·S + k``) of the front hits on reflecting triangles, pk their
        triangles. Transposed layout throughout (rows = the n_s²·3 transfer components): three
        contiguous-row gathers of the corners' transfer blended with the barycentrics, one gather
        into the dense (rows, Pc·S) slot layout, one product with ``w Y(ω_k)``.
        """
        S = self.settings.samples
        src = self._Gt if self.factored else self._Tt
        H = len(hk)
        # Index arrays of the column gathers are intp: np.take along axis 1 with int32
        # indices ran 1.2-2.3x slower here (numpy converts them on a slower path).
        pad = np.full(1, src.shape[1] - 1, dtype=np.intp)  # a zero column: the miss slot
        bu, bv = hits.u[hk], hits.v[hk]
        corner = [np.take(self._faces_t[j], pk).astype(np.intp) for j in range(3)]
        Tr = np.take(src, np.concatenate([corner[0], pad]), axis=1)
        Tr[:, :H] *= 1.0 - bu - bv
        g = np.take(src, corner[1], axis=1)
        g *= bu
        Tr[:, :H] += g
        g = np.take(src, corner[2], axis=1)
        g *= bv
        Tr[:, :H] += g
        ns = self._hit_rows
        if self.factored and self._face_class is not None:  # per colour class
            cls = self._face_class[pk]
            out = np.zeros((ns, 3, Pc, self.no2), dtype=np.float32)
            for m, colour in enumerate(self._chromas):
                sel = np.flatnonzero(cls == m)
                if len(sel) == 0:
                    continue
                slot_m = np.full(Pc * S, H, dtype=np.intp)
                slot_m[hk[sel]] = sel
                dense = np.take(Tr, slot_m, axis=1)
                Hm = self._ray_sums(dense.reshape(ns * Pc, S)).reshape(ns, 1, Pc, self.no2)
                out += Hm * colour[None, :, None, None]
            return out.transpose(2, 3, 0, 1)
        slot = np.full(Pc * S, H, dtype=np.intp)
        slot[hk] = np.arange(H)
        dense = np.take(Tr, slot, axis=1)  # (rows, Pc·S), misses read the zero column
        if self.factored:  # colour of each slot's triangle (zero for misses), then G ⊗ colour
            face = np.full(Pc * S, self._St.shape[1] - 1, dtype=np.intp)
            face[hk] = pk
            dense = dense[:, None, :] * np.take(self._St, face, axis=1)[None]  # (ns, 3, Pc·S)
        Hm = self._ray_sums(dense.reshape(ns * 3 * Pc, S)).reshape(ns, 3, Pc, self.no2)
        return Hm.transpose(2, 3, 0, 1)

    def _ray_sums(self, dense: np.ndarray) -> np.ndarray:
        """``Σ_k dense[r, k] · w Y_a(ω_k)``: (R, n_out²) float32 from one row of S ray values
        per (component, probe). Exact in float64 before the one rounding to float32
        (:func:`core.fixedsum.exact_products`), so a probe's hit term is the same bits for any
        chunking, worker count and BLAS kernel (a float32 BLAS product rounds its sums in a
        kernel- and shape-dependent order)."""
        return fixedsum.exact_products(dense, self._yo_w).astype(np.float32)

    def estimate_bytes(self) -> int:
        """Peak bytes (core/memory.py): the probe matrices (n_out²·n_in²·3 float32 per probe)
        twice (the bake's and the dilated result), and per chunk in flight (workers + 1) its
        matrices (×4: the float64 escape sums, the rotations' copies), per ray its origin and
        direction (24 B), hit record and mask (32 B) and the hit term's dense (n_s²·3 float32,
        and its float64 copy for the exact sums). The surfaces' transfer bake checks its own estimate."""
        s = self.settings
        P, S = self.grid.count, s.samples
        per_probe = self.no2 * self.ni2 * 3 * 4
        in_flight = (self.workers or jobs.cpu_count()) + 1
        pc = min(P, max(1, s.chunk_rays // S))
        ns2 = s.surface_order ** 2 if s.bounces > 0 else 0
        return int(2 * P * per_probe + in_flight * (4 * pc * per_probe + pc * S * (56 + ns2 * 3 * 12)))

    def memory_request(self):
        s = self.settings
        nx, ny, nz = self.grid.resolution
        return (f"a probe volume of {nx}x{ny}x{nz} probes with {s.order}->{s.order_in} matrices "
                f"({self.no2}x{self.ni2}x3 float32 each)",
                "lower the resolution or the orders (--order/--order-in)")

    def ray_batch(self, rows: np.ndarray, offset: np.ndarray | None = None):
        """The exact rays the bake traces for probes ``rows`` (flat indices) at their current
        offsets (or ``offset`` (P, 3)), in the tracer frame: ``origins, dirs (len(rows)·S, 3)
        float32``, probe-major (ray ``p·S + k``). Public so the benchmark measures the ray
        engine on these rays."""
        S = self.settings.samples
        R = self._R[rows]
        off = self.offset if offset is None else offset
        org = np.repeat(self.engine.to_local(self.points[rows] + off[rows]), S, axis=0)
        dirs = frames.rotate_directions(R, self._local_dirs32)  # fixed order: the same rays on any CPU
        return org, dirs

    # -- the job ---------------------------------------------------------------------------
    def _chunks(self, rows: np.ndarray) -> list:
        per = max(1, self.settings.chunk_rays // self.settings.samples)
        return [rows[a: a + per] for a in range(0, len(rows), per)]

    def total_cost(self) -> float:
        c = float(self.grid.count * self.settings.samples)
        if self.surface is not None:
            c += self.surface.total_cost()
        return c

    def passes(self):
        s = self.settings
        if self.surface is not None:
            t0 = time.perf_counter()
            for ps in self.surface.passes():
                yield dataclasses.replace(ps, stage="surface " + ps.stage)
            self.surface.timings["loop_s"] = time.perf_counter() - t0
            res = self.surface.finish(0)
            sc = self.scene
            T = np.zeros((sc.vertex_count, self.surface_order ** 2, 3), dtype=np.float32)
            for i, name in enumerate(sc.names):
                if name in res.transfers:
                    T[sc.mesh_vertices(i)] = res.transfers[name]
            self._set_surface(T)
        else:
            self._set_surface(self._T)
        P = self.grid.count
        st = {k: (np.full(P, np.inf) if k in ("back_t", "front_h") else np.zeros((P, 3)))
              for k in ("back_t", "back_dir", "front_h", "front_n")}
        self._stats = st

        def store(rows, out: _Traced):
            self.matrix[rows] = out.matrix
            self.back_fraction[rows] = out.back_fraction
            st["back_t"][rows], st["back_dir"][rows] = out.back_t, out.back_dir
            st["front_h"][rows], st["front_n"][rows] = out.front_h, out.front_n

        per_ray = s.samples
        yield Pass("probe", self._chunks(np.arange(P)), functools.partial(self._trace, self.offset), store,
                   cost=lambda r: len(r) * per_ray, rays=lambda r: len(r) * per_ray)
        if not s.virtual_offset:
            return
        stuck = np.zeros(P, dtype=bool)  # probes whose last move made things worse
        for step in range(OFFSET_STEPS):
            rows, new_off = self._proposals(stuck)
            if len(rows) == 0:
                break
            old = {"offset": self.offset[rows].copy(), "bf": self.back_fraction[rows].copy(),
                   "matrix": self.matrix[rows].copy(), **{k: v[rows].copy() for k, v in st.items()}}
            self.offset[rows] = new_off

            def store_moved(chunk, out: _Traced, old=old, rows=rows):
                idx = np.searchsorted(rows, chunk)  # rows ascend (flatnonzero)
                worse = out.back_fraction > old["bf"][idx] + 1e-6
                store(chunk, out)
                self.moved[chunk[~worse]] = True
                if np.any(worse):  # keep the probe where it was
                    w, iw = chunk[worse], idx[worse]
                    self.offset[w] = old["offset"][iw]
                    self.matrix[w] = old["matrix"][iw]
                    self.back_fraction[w] = old["bf"][iw]
                    for k in st:
                        st[k][w] = old[k][iw]
                    stuck[w] = True

            yield Pass(f"offset {step + 1}", self._chunks(rows), functools.partial(self._trace, self.offset), store_moved,
                       cost=lambda r: 0.0, rays=lambda r: len(r) * per_ray)

    def _proposals(self, stuck: np.ndarray):
        """Probes to move and their new offsets (DDGI relocation + EEVEE surface bias)."""
        s, st = self.settings, self._stats
        # A probe lying on a surface meets it at t ≈ 0 from both sides: treat it as "near" (move
        # out along the front normal) whatever its back-face count says.
        touch = 1e-6 * float(self.grid.spacing.min())
        on = (st["front_h"] < touch) & (st["back_t"] < touch)
        inside = (self.back_fraction > s.validity_threshold) & np.isfinite(st["back_t"]) & ~on
        near = ~inside & (st["front_h"] < self.bias)
        new = self.offset.copy()
        new[inside] += st["back_dir"][inside] * (st["back_t"][inside] + 0.5 * self.bias)[:, None]
        new[near] += st["front_n"][near] * (self.bias - st["front_h"][near])[:, None]
        ok = np.sum((new / self.grid.spacing) ** 2, axis=1) < OFFSET_LIMIT ** 2
        rows = np.flatnonzero((inside | near) & ok & ~stuck)
        return rows, new[rows]

    def finish(self, rays: int) -> VolumeResult:
        s = self.settings
        t0 = time.perf_counter()
        valid = self.back_fraction <= s.validity_threshold
        matrix, unfilled = dilate(self.matrix.reshape(self.grid.resolution + (-1,)),
                                  valid.reshape(self.grid.resolution), self.grid.spacing, s.dilation_radius)
        if unfilled:
            self.log.warning(f"volume {self.name!r}: {unfilled} probes have no valid probe to fill them "
                             "(every probe is inside geometry?); their matrices are zero")
        n_invalid = int((~valid).sum())
        if n_invalid:
            self.log.info(f"volume {self.name!r}: {n_invalid} of {len(valid)} probes are inside geometry; "
                          "filled from valid neighbours")
        self.timings["dilate_s"] = time.perf_counter() - t0
        self.timings["total_s"] = self.timings["loop_s"] + self.timings["prepare_s"] + self.timings["dilate_s"]
        res = self.grid.resolution
        arrays = {
            "matrix": np.ascontiguousarray(matrix.reshape(res + (self.no2, self.ni2, 3)), dtype=np.float32),
            "validity": (1.0 - self.back_fraction).reshape(res).astype(np.float32),
            "valid": valid.reshape(res).copy(),
            "offset": self.offset.reshape(res + (3,)).astype(np.float32),
            "positions": self.points.reshape(res + (3,)).copy(),
        }
        meta = self.metadata(rays, n_invalid, unfilled)
        self.matrix = None  # the result owns the (dilated) copy
        return VolumeResult(self.name, arrays, meta)

    def metadata(self, rays: int, n_invalid: int, unfilled: int) -> dict:
        from .transfer import version

        s, sc = self.settings, self.scene
        return {
            "product": KIND,
            "domain": DOMAIN,
            "prt_baker_version": version(),
            "convention": sh.convention(),
            "matrix": "probe radiance SH R[a,c] = sum_b matrix[i,j,k,a,b,c] * light[b,c]; light = distant "
                      "radiance SH (order_in), R = incident radiance SH at the probe (order); world frame",
            "order": s.order,
            "order_in": s.order_in,
            "surface_order": self.surface_order,
            "bounds": list(s.bounds),
            "resolution": list(s.resolution),
            "spacing": [float(x) for x in self.grid.spacing],
            "samples": s.samples,
            "surface_samples": s.surface_samples,
            "bounces": s.bounces,
            "ray_set": s.ray_set,
            "seed": s.seed,
            "validity_threshold": s.validity_threshold,
            "virtual_offset": bool(s.virtual_offset),
            "offset_limit": OFFSET_LIMIT,
            "surface_bias": s.surface_bias,
            "dilation_radius": s.dilation_radius,
            "probes": self.grid.count,
            "probes_invalid": n_invalid,
            "probes_offset": int(self.moved.sum()),
            "probes_unfilled": int(unfilled),
            "estimator": "low-discrepancy sphere set, randomly rotated per probe; escaping rays see the "
                         "environment, front hits the surfaces' interpolated transfer, back faces black; "
                         "plus the set's quadrature error scaled by the escaping fraction",
            "ray_backend": self.engine.backend,
            "rays": int(rays),
            "meshes": [{"name": n, "role": r, "vertices": int(sc.offsets[i + 1] - sc.offsets[i])}
                       for i, (n, r) in enumerate(zip(sc.names, sc.roles))],
            "timings": {k: round(v, 4) for k, v in self.timings.items()},
        }


def dilate(values: np.ndarray, valid: np.ndarray, spacing, radius: int = 1):
    """Fill invalid grid cells from valid neighbours (EEVEE/Unity dilation).

    values : (NX, NY, NZ, D) float; valid : (NX, NY, NZ) bool; spacing : (3,) world units.
    Each invalid cell gets ``Σ w_j v_j / Σ w_j`` over the valid cells ``j`` within ``radius``
    cells (a (2r+1)³ box), ``w_j = 1/d_j²`` (world distance). Cells with no valid neighbour
    wait for the next round, where the cells filled so far count as valid; rounds repeat until
    nothing changes. Returns ``(filled copy, number of cells that stayed unfilled (zero))``.
    """
    v = np.array(values, dtype=np.float32, copy=True)
    shape = valid.shape
    flat = v.reshape(-1, v.shape[-1])
    ok = valid.reshape(-1).copy()
    flat[~ok] = 0.0
    r = int(radius)
    offs = np.array([(a, b, c) for a in range(-r, r + 1) for b in range(-r, r + 1) for c in range(-r, r + 1)
                     if (a, b, c) != (0, 0, 0)])
    w_off = 1.0 / np.sum((offs * np.asarray(spacing, dtype=np.float64)) ** 2, axis=1)
    dims = np.array(shape)
    while True:
        todo = np.flatnonzero(~ok)
        if len(todo) == 0:
            return v, 0
        ijk = np.stack(np.unravel_index(todo, shape), axis=1)  # (n, 3)
        nb = ijk[:, None, :] + offs[None]  # (n, O, 3)
        inside = np.all((nb >= 0) & (nb < dims), axis=2)
        nb_flat = np.ravel_multi_index(tuple(np.clip(nb, 0, dims - 1).transpose(2, 0, 1)), shape)
        w = np.where(inside & ok[nb_flat], w_off[None], 0.0)
        wsum = w.sum(axis=1)
        fill = wsum > 0
        if not np.any(fill):
            return v, len(todo)
        rows, wf, nbf = todo[fill], (w[fill] / wsum[fill, None]).astype(np.float32), nb_flat[fill]
        out = np.empty((len(rows), flat.shape[1]), dtype=np.float32)
        step = max(1, (1 << 22) // (len(offs) * flat.shape[1]))  # bounded gathers
        for a in range(0, len(rows), step):
            out[a: a + step] = np.einsum("no,nod->nd", wf[a: a + step], flat[nbf[a: a + step]])
        flat[rows] = out  # one round reads only cells valid before it
        ok[rows] = True


def bake(meshes, settings: VolumeSettings, progress=None, log: Log | None = None, **kw) -> VolumeResult:
    """Blocking bake. ``progress(Progress)`` is called after every chunk."""
    return jobs.run(VolumeBake(meshes, settings, log, **kw), progress)
