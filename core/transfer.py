"""Per-vertex diffuse SH transfer (Sloan, Kautz & Snyder 2002), baked jointly for many meshes.

What a transfer vector means (also in ``docs/conventions.md``): for lighting coefficients
``L[i, c]`` (radiance SH, world frame) the exit radiance of vertex ``v`` in channel ``c`` is
``Σ_i L[i, c] · T[v, i, c]``. The albedo/π factor is folded into ``T``.

Estimator. For a point with normal ``n``, albedo ρ and visibility ``V(ω)``::

    T_i = ρ/π ∫_H V(ω) max(n·ω, 0) Y_i(ω) dω ≈ ρ (Σ_k w_k V_k Y_i(ω_k) + f_vis · e_i)

where ``e_i = A_l/π Y_i(n) − Σ_k w_k Y_i(ω_k)`` is the sample set's quadrature error on the
exactly known unoccluded integral (:func:`core.sh_ops.cosine_lobe_a`) and ``f_vis`` the
weighted visible fraction. The correction makes the estimate exact for fully visible
points (convex regions) and exactly zero for fully occluded ones; it vanishes as S grows. All points share one local sample set around +Z
(:mod:`core.sampling`), rotated into each point's frame with a random twist
(:mod:`core.frames`), so the Monte-Carlo sum is one matrix product in the local frame
followed by one exact SH rotation per point.

Interreflection (``mode="interreflected"``): the first pass records, for every ray that hits
the *front* of a non-blocker triangle, the triangle and barycentrics. Bounce b is then
``T^b(p) = ρ_p Σ_k w_k T^{b-1}(q_k)`` with ``T^{b-1}(q)`` interpolated from the hit
triangle's vertices — no re-tracing per bounce. The result is ``Σ_b T^b``.

Roles: ``receiver`` meshes get transfer in the result; ``reflector`` meshes occlude and, when
bouncing, reflect light (their transfer is computed internally but not returned);
``blocker`` meshes only occlude (D3DX's blocker mesh).

Product contract (registry kind ``sh_transfer``, domain ``vertex``; see :mod:`core.products`)
    Arrays per receiver mesh: ``transfer`` (V, n², 3) float32, in the world frame of the bake;
    :func:`to_object_space` rotates it into an object's frame (an SH rotation by R⁻¹ with
    parity for mirrors), which is how the Blender layer stores it.
    Metadata keys: ``transfer`` (the formula above, in words), ``order``, ``coefficients``
    (n²), ``mode``, ``samples``, ``bounces``, ``sampling``, ``pattern``, ``seed``,
    ``estimator`` (in words), ``ray_backend``, ``rays`` (traced), ``meshes`` (name, role,
    vertices of every mesh of the joint bake) and ``timings`` (seconds per stage).
    Settings: :data:`FIELDS`; the mode ↔ bounces rule lives only in
    :meth:`BakeSettings.validate`.
"""
from __future__ import annotations

import dataclasses
import functools
import time
from typing import NamedTuple

import numpy as np

from . import fixedsum, frames, jobs, raytrace, sampling, sh, sh_ops, sh_rotate
from .jobs import Pass
from .log import Log
from .points import SamplePoints, concat_points, vertex_points
from .result import ProductResult
from .scene import MeshInput, PreparedScene, prepare as prepare_scene  # MeshInput: part of this module's API
from .settings import Field, check_ranges, defaults, tracing_fields, validated

KIND = "sh_transfer"
LABEL = "PRT transfer"
DOMAIN = "vertex"
MODES = ("unshadowed", "shadowed", "interreflected")
# Storage contract of the transfer (Blender attributes; glTF upper-cases it to _PRT_T{C}_{K}):
# channel c in r, g, b; k-th vec4 of that channel's coefficients (docs/conventions.md).
ATTRIBUTE_PATTERN = "_prt_t{c}_{k}"
MAX_BOUNCES = 64

# Arrays of a result target (a receiver mesh): name -> (shape, dtype, frame).
ARRAYS = {"transfer": ("(V, n², 3)", "float32", "world frame of the bake; object space once stored")}
# Metadata keys every transfer result carries (besides ProductResult's common ones).
METADATA_KEYS = ("transfer", "order", "coefficients", "mode", "samples", "bounces", "sampling", "pattern",
                 "seed", "estimator", "ray_backend", "rays", "meshes", "timings")

FIELDS = (
    Field("order", int, 3, "Order", "SH order n (bands 0..n-1, n² coefficients per colour channel)",
          minimum=1, maximum=8),
    Field("samples", int, 256, "Samples", "rays per point", minimum=1, maximum=sampling.MAX_SAMPLES,
          soft_maximum=4096),
    Field("mode", str, "shadowed", "Mode", "what the baked transfer includes: the cosine falloff only, "
          "plus shadows (self- and inter-object), or plus light bounced between surfaces",
          cli_note="interreflected when --bounces > 0 is given without --mode",
          choices=(("unshadowed", "Unshadowed", "Cosine-weighted transfer, no visibility (diffuse, no shadows)"),
                   ("shadowed", "Shadowed", "Transfer with self- and inter-object shadowing"),
                   ("interreflected", "Interreflected",
                    "Shadowed transfer plus diffuse bounces between surfaces"))),
    Field("bounces", int, None, "Bounces", "diffuse interreflection bounces (interreflected mode; "
          "default 1 there, 0 otherwise)", minimum=0, maximum=MAX_BOUNCES, soft_maximum=4, ui_default=1),
    Field("sampling", str, "cosine", "Sampling", "how each vertex's rays are spread over its hemisphere: "
          "Cosine sends more rays near the normal, where diffuse transfer gets most of its light (less "
          "noise for the same samples); Uniform spreads them evenly",
          choices=(("cosine", "Cosine", "Cosine-weighted hemisphere sampling (lower noise for diffuse transfer)"),
                   ("uniform", "Uniform", "Uniform hemisphere sampling"))),
    Field("pattern", str, "hammersley", "Pattern", "the point set the directions come from",
          choices=(("hammersley", "Hammersley", "Low-discrepancy Hammersley set (deterministic)"),
                   ("stratified", "Stratified", "Jittered strata (random within each cell)")),
          ui=False),
    Field("seed", int, 0, "Seed", "random seed of the sample pattern and per-point twists", minimum=0),
    *tracing_fields(1 << 17),
)
_DEFAULTS = defaults(FIELDS)


@dataclasses.dataclass
class BakeSettings:
    """Settings of a transfer bake; the field table :data:`FIELDS` is the source of truth."""

    order: int = _DEFAULTS["order"]
    samples: int = _DEFAULTS["samples"]
    bounces: int | None = _DEFAULTS["bounces"]
    mode: str | None = _DEFAULTS["mode"]
    sampling: str = _DEFAULTS["sampling"]
    pattern: str = _DEFAULTS["pattern"]
    seed: int = _DEFAULTS["seed"]
    workers: int = _DEFAULTS["workers"]
    chunk_rays: int = _DEFAULTS["chunk_rays"]
    backend: str = _DEFAULTS["backend"]
    keep_hit_records: bool = False  # keep pass-0 hits so TransferBake.bounce() works afterwards

    def validate(self) -> "BakeSettings":
        """Check every field and apply the one mode ↔ bounces rule (in place; returns self).

        - no mode (None): interreflected when bounces > 0, else shadowed;
        - no bounce count given: 1 when interreflected, else 0;
        - interreflected needs bounces >= 1; other modes take no bounces.
        """
        sh.check_order(self.order)
        sampling.check_samples(self.samples)
        check_ranges(self, FIELDS)
        if self.mode is None:
            self.mode = "interreflected" if self.bounces else "shadowed"
        if self.bounces is None:
            self.bounces = 1 if self.mode == "interreflected" else 0
        if self.mode == "interreflected" and self.bounces == 0:
            raise ValueError("mode 'interreflected' needs bounces >= 1 (use 'shadowed' for none)")
        if self.mode != "interreflected" and self.bounces:
            raise ValueError(f"bounces={self.bounces} needs mode 'interreflected' (got {self.mode!r})")
        return self


class BakeResult(ProductResult):
    """A :class:`ProductResult` of kind ``sh_transfer``; ``transfers`` is ``{mesh: (V, n², 3)}``."""

    def __init__(self, transfers: dict, metadata: dict):
        super().__init__(KIND, DOMAIN, {n: {"transfer": t} for n, t in transfers.items()}, metadata)

    @property
    def transfers(self) -> dict:
        return self.array("transfer")


def settings_from_options(given: dict, **fixed) -> BakeSettings:
    """Settings from command-line options that were given (``settings.from_namespace``) plus
    ``fixed`` values: a bounce count given without a mode implies interreflected."""
    kw = {"mode": None, **fixed, **given}
    return BakeSettings(**kw).validate()


def to_object_space(arrays: dict, R) -> dict:
    """A target's arrays, world frame of the bake → the frame whose world rotation is ``R``
    (3, 3), possibly improper: the transfer is an SH function of the incident direction, so
    it rotates by ``R⁻¹`` like lighting (:func:`core.frames.sh_rotation_matrix`, with parity)."""
    t = np.asarray(arrays["transfer"])
    if frames.is_identity(R):  # unrotated objects (the common case): no work
        return {**arrays, "transfer": np.ascontiguousarray(t, dtype=np.float32)}
    order = sh.order_from_num_coeffs(t.shape[1])
    M = frames.sh_rotation_matrix(np.asarray(R, dtype=np.float64).T, order).astype(np.float32)
    return {**arrays, "transfer": np.ascontiguousarray(sh_rotate.apply_matrix(M, t.astype(np.float32, copy=False)),
                                                        dtype=np.float32)}


def bake_mask(scene: PreparedScene, mode: str, extra: bool = False) -> np.ndarray:
    """(Vall,) bool: receivers get transfer; reflectors too when bouncing (light off them).
    ``extra``: other points (texels) are baked too, so the scene may have no receiver."""
    mask = np.zeros(scene.vertex_count, dtype=bool)
    for i, r in enumerate(scene.roles):
        if r == "receiver" or (r == "reflector" and mode == "interreflected"):
            mask[scene.mesh_vertices(i)] = True
    if not extra and not any(r == "receiver" for r in scene.roles):
        raise ValueError("nothing to bake: no mesh has the receiver role")
    return mask


class _Chunk(NamedTuple):
    rows: np.ndarray  # point rows (indices into the bake's SamplePoints) of this chunk
    transfer: np.ndarray  # (Pc, n², 3) float32, pass 0
    hits: "jobs.Held | None"  # its front hits (interreflected): Held(_Block, info=_HitRows)


class _HitRows(NamedTuple):
    """What the driving thread reads of a chunk's hit records (the rest stays held)."""

    rows: np.ndarray  # (R,) int64 point rows that have hits, ascending
    rays: int  # rays traced by the chunk's points (for progress)


# Bounce work counted in "ray equivalents" per bounce and ray, so the progress bar moves
# evenly (a bounce gather measured at about a quarter of tracing its rays).
BOUNCE_COST = 0.25


class TransferBake(jobs.ChunkedJob):
    """The transfer product's job over the vertices of a prepared scene (``docs/core-api.md``).

    Symbols as in the module docstring: for the shared local sample set ``ω_k`` (around +Z)
    with weights ``w_k``, :attr:`wy` is ``w_k Y_i(ω_k)`` (S, n²); :attr:`exact` the unoccluded
    integral ``A_l/π Y_i(ẑ)`` (n²,); :attr:`quad` the sample set's own estimate of it,
    ``Σ_k w_k Y_i(ω_k)``; :attr:`quad_error` ``e_i = exact − quad``.
    """

    def __init__(self, meshes, settings: BakeSettings, log: Log | None = None, extra_points: dict | None = None):
        """extra_points : ``{target: SamplePoints}`` baked besides the vertices (e.g. texels of a
        UV layout, in the world frame of the bake). They get the same estimator; their bounces
        gather from the per-vertex transfer of the surfaces their rays hit. Results appear as
        ``result.arrays[target]["transfer"]`` (P, n², 3); a target must not be a mesh name."""
        super().__init__()
        self.settings = validated(settings)
        self.log = log if log is not None else Log()
        self.workers = self.settings.workers
        t0 = time.perf_counter()
        s = self.settings
        self.scene = prepare_scene(meshes, self.log)
        verts = vertex_points(self.scene, bake_mask(self.scene, s.mode, extra=bool(extra_points)), s.seed)
        # (Vall,) -> row in self.points, or -1 for vertices that get no transfer.
        self.point_index = np.full(self.scene.vertex_count, -1, dtype=np.int64)
        self.point_index[verts.vertex_ids] = np.arange(len(verts))
        self.extra_rows: dict[str, slice] = {}
        self.points: SamplePoints = verts
        if extra_points:
            clash = set(extra_points) & set(self.scene.names)
            if clash:
                raise ValueError(f"extra point targets must not be mesh names: {sorted(clash)}")
            parts, start = [verts], len(verts)
            for name, pts in extra_points.items():
                self.extra_rows[name] = slice(start, start + len(pts))
                start += len(pts)
                parts.append(pts)
            self.points = concat_points(parts)
        self.order = s.order
        self.n2 = s.order * s.order
        self.check_memory()  # before the tracer and sample tables are built
        self.local_dirs, self.weights = sampling.hemisphere(s.samples, s.sampling, s.pattern, s.seed)
        # [w_k Y_i(ω_k) | w_k] (S, n² + 1) on the exact-sum grid (core.fixedsum): the occluded
        # sums below are exact, so a point's transfer is the same bits for any chunk, worker
        # count and BLAS kernel.
        self._wy_w = fixedsum.exact_table(np.c_[sh.eval_basis(self.local_dirs, s.order) * self.weights[:, None],
                                                self.weights])
        exact = np.zeros(self.n2)
        for l in range(s.order):  # (A_l / π) Y_l0(ẑ), on m = 0 only
            exact[sh.index(l, 0)] = sh_ops.cosine_lobe_a(l) / np.pi * np.sqrt((2 * l + 1) / (4 * np.pi))
        self._exact64 = exact
        self._quad64 = self._wy_w[:, :-1].sum(axis=0)  # exact sums (any order)
        self._quad_error64 = exact - self._quad64
        self._weight_sum64 = float(self._wy_w[:, -1].sum())
        self.wy = self._wy_w[:, :-1].astype(np.float32)
        self.exact = exact.astype(np.float32)
        self.quad = self._quad64.astype(np.float32)
        self.quad_error = self._quad_error64.astype(np.float32)
        self.weights32 = self.weights.astype(np.float32)
        self.weight_sum = self._weight_sum64
        self.engine = None
        if s.mode != "unshadowed":
            self.engine = self.scene.build_engine(s.backend, self.log)
            # Ray set-up runs in float32 in the tracer's own frame (no per-ray conversion).
            pts = self.points
            self._pos_local = self.engine.to_local(pts.positions)
            self._eps_local = (pts.eps * self.engine.scale).astype(np.float32)
            self._normals32 = pts.normals.astype(np.float32)
            self._local_dirs32 = self.local_dirs.astype(np.float32)
        self._has_normal = self.points.normals.any(axis=1)
        if s.mode == "interreflected":  # what hit recording gathers per hit, precomputed once
            # (F, 3) point rows of the triangles' vertices (every reflecting vertex has one)
            self._face_rows32 = np.take(self.point_index, self.scene.faces).astype(np.int32)
            self._face_records = raytrace.face_records(self.engine.local_triangles(np.arange(len(self.scene.faces))))
            self._face_records[self.scene.face_blocker, raytrace.RECORD_NORMAL] = 0.0  # blockers reflect nothing
        self._blocks: list[jobs.Held] = []
        self._pass0 = None
        self.timings["prepare_s"] = time.perf_counter() - t0

    # -- memory ----------------------------------------------------------------------------
    def estimate_bytes(self) -> int:
        """Peak bytes of the arrays that grow with the request (core/memory.py).

        Per point: the pass-0 transfer, the summed total and the result copies (3 × n²·3
        float32). Per chunk in flight (workers + 1): its rays (origins and directions, 24 B),
        the occlusion in float64 (8 B) and tracer scratch (~16 B). Interreflected: the front
        hits of every ray, bounded by all of them hitting (3 corners × int32 column + float32
        weight = 24 B, +12 B of re-indexed columns from the second bounce on), the bounce
        source, current bounce and accumulator (3 × n²·3 float32 per point) and one block's
        gather (3 × n²·C float32 per ray, C = 1 when the albedo's channels are proportional)
        per chunk in flight."""
        s = self.settings
        P, S, n2 = len(self.points), s.samples, self.n2
        per_point = n2 * 3 * 4
        in_flight = (self.workers or jobs.cpu_count()) + 1
        chunk = min(max(S, s.chunk_rays // S * S), P * S)  # rays per chunk
        need = 3 * P * per_point + in_flight * chunk * 48
        if s.mode == "interreflected":
            a = self.points.albedo  # bounces move one channel when the channels are proportional
            C = 1 if (np.all(a == a[:1]) or np.all(a == a[:, :1])) else 3
            need += P * S * (24 + (12 if s.bounces > 1 else 0)) + 3 * P * per_point
            need += in_flight * chunk * 3 * n2 * C * 4
        return int(need)

    def memory_request(self):
        s = self.settings
        return (f"{'an' if s.mode[0] in 'aeiou' else 'a'} {s.mode} transfer bake of {len(self.points)} points at order {s.order}, {s.samples} samples"
                + (f", {s.bounces} bounce(s) (hit records for every ray)" if s.mode == "interreflected" else ""),
                "lower the samples" + (" or bake shadowed (no bounces)" if s.mode == "interreflected" else "")
                + ", or bake fewer/smaller meshes at a time")
    # -- cluster workers (core.cluster) ----------------------------------------------------
    local_only = ("engine", "_blocks", "_pass0")

    def __getstate__(self):  # also on a worker (Dask copies states between workers)
        eng = self.__dict__.get("engine")
        return {**super().__getstate__(),
                "_worker_backend": eng.backend if eng is not None else self.__dict__.get("_worker_backend")}

    def worker_setup(self):
        # the driver's tracer, rebuilt from the scene arrays
        self.engine = self.scene.build_engine(self._worker_backend) if self._worker_backend else None

    def held_bytes(self) -> int:
        """At most the bytes of the hit records the bounces keep (every ray a front hit): per
        hit 3 columns and 3 weights, plus 3 hit-row columns when there is a second bounce."""
        s = self.settings
        if s.mode != "interreflected":
            return 0
        return len(self.points) * (8 + s.samples * 3 * (8 + (4 if s.bounces > 1 else 0)))

    # -- rays ------------------------------------------------------------------------------
    def frames(self, rows: np.ndarray):
        """``valid (Pc,) bool, alpha, beta, gamma (Pc,), R (Pc, 3, 3)`` of point rows."""
        n = self.points.normals[rows]
        valid = n.any(axis=1)
        alpha, beta, gamma, R = frames.normal_frames(np.where(valid[:, None], n, [0.0, 0.0, 1.0]),
                                                     self.points.twist[rows])
        return valid, alpha, beta, gamma, R

    def ray_batch(self, rows: np.ndarray, R: np.ndarray | None = None):
        """The exact rays the bake traces for point ``rows`` that have a normal, in the
        tracer frame: ``traced (T,) rows, origins, dirs (T·S, 3) float32``. Public so the
        benchmark measures the ray engine on the bake's own rays."""
        valid, _, _, _, R_all = self.frames(rows) if R is None else (None, None, None, None, R)
        if valid is None:
            valid = self.points.normals[rows].any(axis=1)
        traced = np.flatnonzero(valid)
        gt = rows[traced]
        org, dirs = self.scene.hemisphere_rays(self._pos_local[gt], self._normals32[gt], self._eps_local[gt],
                                               R_all[traced], self._local_dirs32)
        return traced, org, dirs

    # -- pass 0 ----------------------------------------------------------------------------
    def _trace_chunk(self, rows: np.ndarray) -> _Chunk:
        s = self.settings
        valid, alpha, beta, gamma, R = self.frames(rows)
        vc, S = len(rows), s.samples
        local = np.broadcast_to(self.exact, (vc, self.n2)).copy()  # transfer in the local frame
        hit_row = np.zeros(0, np.int64)
        hit_cols = np.zeros(0, np.int32)
        hit_w = np.zeros(0, np.float32)
        if self.engine is not None:
            traced, org, dirs = self.ray_batch(rows, R)
            if len(traced) == 0:
                occ = np.zeros((vc, S), dtype=bool)
            elif s.mode == "shadowed":
                occ = self.engine.occluded(org, dirs, local=True).reshape(len(traced), S)
            else:
                occ, hit_row, hit_cols, hit_w = self._record_hits(traced, org, dirs)
            if len(traced) not in (0, vc):  # rows without a normal trace nothing: not occluded
                full = np.zeros((vc, S), dtype=bool)
                full[traced] = occ
                occ = full
            # One exact product gives both Σ_k w_k V̄_k Y_i(ω_k) and Σ_k w_k V̄_k (V̄: occluded).
            # (Skipping the fully open rows measured slower on the bunny: 15 % of its rows.)
            m = fixedsum.masked_sums(occ, self._wy_w)
            # MC estimate + f_vis · e = quad − m + (1 − o)·e = (exact − m) − o·e, o = occluded
            # fraction. Written so both ends are exact: fully visible (m = 0, o = 0) gives
            # `exact`, fully occluded (m = quad, o = 1) gives e − e = 0, bit for bit.
            o = m[:, -1] / self._weight_sum64
            local = ((self._exact64 - m[:, :-1]) - o[:, None] * self._quad_error64).astype(np.float32)
        t = sh_rotate.rotate_zyz_batch(local, alpha, beta, gamma).astype(np.float32)
        t[~valid] = 0.0
        out = t[:, :, None] * self.points.albedo[rows][:, None, :]
        hits = None
        if len(hit_row):
            starts = np.flatnonzero(np.r_[True, hit_row[1:] != hit_row[:-1]])
            bl = _Block(rows[hit_row[starts]], 3 * starts, hit_cols, hit_w, vc * S)
            hits = jobs.Held(bl, _HitRows(bl.rows, bl.rays))
        return _Chunk(rows, out, hits)

    def _record_hits(self, traced, org, dirs):
        """Closest hits of the traced rays: ``occ (T, S) bool`` and the front hits on
        non-blocker triangles as ``hit_row (H,)`` chunk rows (ascending), ``cols (3H,)`` the hit
        triangle's point rows and ``w (3H,)`` barycentric × w_k (entries 3h..3h+2 for hit h)."""
        S = self.settings.samples
        prim_all = self.engine.closest_prim(org, dirs, local=True)
        hit = prim_all >= 0
        occ = hit.reshape(len(traced), S)
        hr = np.flatnonzero(hit)
        # np.take rather than fancy indexing: ~3x faster for row gathers, and it releases the
        # GIL, which matters with two tracing threads.
        prim = np.take(prim_all, hr)
        # One 48-byte face record per hit gives the front test and the barycentrics (Embree's
        # per-ray output records cost more); blockers' records have n = 0, so they fail the
        # front test too.
        dn, bu, bv = raytrace.hit_barycentrics(np.take(self._face_records, prim, axis=0),
                                               np.take(org, hr, axis=0), np.take(dirs, hr, axis=0))
        keep = np.flatnonzero(dn < 0)
        hr, prim, bu, bv = np.take(hr, keep), np.take(prim, keep), np.take(bu, keep), np.take(bv, keep)
        w = np.take(self.weights32, hr % S)
        hit_row = np.take(traced, hr // S)
        cols = np.take(self._face_rows32, prim, axis=0).reshape(-1)
        hit_w = (np.stack([1.0 - bu - bv, bu, bv], axis=1) * w[:, None]).reshape(-1)
        return occ, hit_row, cols, hit_w

    # -- the job ---------------------------------------------------------------------------
    def _point_chunks(self):
        s = self.settings
        workers = self.workers or jobs.cpu_count()
        return [np.arange(a, b) for a, b in jobs.tapered_ranges(len(self.points), s.chunk_rays // s.samples, workers)]

    def total_cost(self) -> float:
        s = self.settings
        P = len(self.points)
        if self.engine is None:
            return P
        return P * s.samples * (1 + BOUNCE_COST * s.bounces)

    def passes(self):
        s = self.settings
        traced = self.engine is not None
        P = len(self.points)
        transfer0 = np.zeros((P, self.n2, 3), dtype=np.float32)
        # Each trace chunk's front hits (a _Block, rows ascending): the bounce passes' items as
        # they are (re-cutting them into a few large blocks bought nothing but a serial copy).
        blocks = []

        def keep(rows, ch):
            transfer0[rows] = ch.transfer
            if ch.hits is not None:
                blocks.append(ch.hits)

        yield Pass("trace", self._point_chunks(), self._trace_chunk, keep,
                   cost=(lambda r: len(r) * s.samples) if traced else len,
                   # rays actually traced: points without a normal trace none
                   rays=(lambda r: int(self._has_normal[r].sum()) * s.samples) if traced else (lambda r: 0),
                   parallel=traced)
        total = transfer0
        if s.mode == "interreflected":
            self._blocks = blocks
            prev, bounce_albedo, scale = _bounce_plan(transfer0, self.points.albedo)
            if prev is not None and blocks:
                total = transfer0.copy()
                yield from self._bounce_passes(blocks, prev, bounce_albedo, scale, total)
        self._pass0 = total

    def _bounce_passes(self, blocks, prev, bounce_albedo, scale, total):
        """The bounce passes, accumulated into ``total`` (P, n², 3).

        Only the R points that have front hits ("hit rows", ascending over the blocks) receive
        bounced light, so bounces run in that compact space: the first bounce gathers from the
        pass-0 transfer of all P points, later ones from the previous bounce's (n²·C, R + 1)
        array whose last column is zero (points without hits reflect no bounce light). Each
        block's rows are one contiguous column range there, so storing a block is a slice copy,
        and the bounces are added to ``total`` once at the end (before, every block and bounce
        scattered its columns into (n²·C, P) on the driving thread)."""
        s = self.settings
        P, C = prev.shape[0], prev.shape[2]
        n2 = self.n2
        hit_rows = np.concatenate([h.info.rows for h in blocks])
        R = len(hit_rows)
        first = np.cumsum([0] + [len(h.info.rows) for h in blocks])
        compact = np.full(P, R, dtype=np.int32)  # point row -> hit-row column; R: the zero column
        compact[hit_rows] = np.arange(R, dtype=np.int32)
        # The transposed layout (n²·C, ·): gathers and segmented sums run along contiguous rows
        # (3x faster than on (P, n²·C) for RGB).
        src = np.ascontiguousarray(prev.reshape(P, -1).T)
        albedo_c = np.ascontiguousarray(bounce_albedo[hit_rows].T)  # (C, R)
        acc = np.zeros((n2, 3, R), dtype=np.float32)  # Σ_b bounce b, channel-expanded
        cols_c = [None] * len(blocks)  # each block's columns in hit-row space (bounces >= 2), Held
        for b in range(s.bounces):
            cur = np.empty((n2 * C, R + 1), dtype=np.float32)
            cur[:, R] = 0.0
            # Items (i, block[, its hit-row columns]); work: a pure function of the round's
            # source and the item (a cluster run ships src once per round, core.cluster).
            if b == 0:
                items = [(i, h) for i, h in enumerate(blocks)]
                work = functools.partial(_bounce_first, src, compact if s.bounces > 1 else None)
            else:
                items = [(i, h, cols_c[i]) for i, h in enumerate(blocks)]
                work = functools.partial(_bounce_next, src)

            def store(item, out, cur=cur, b=b):
                i = item[0]
                cur[:, first[i]:first[i + 1]] = out[0]
                if b == 0:
                    cols_c[i] = out[1]

            yield Pass(f"bounce {b + 1}/{s.bounces}", items, work, store,
                       cost=lambda item: BOUNCE_COST * item[1].info.rays)
            body = cur[:, :R].reshape(n2, C, R)
            body *= albedo_c[None, :, :]
            acc += body * scale(b)[None, :, None]
            src = cur
        total[hit_rows] += acc.transpose(2, 0, 1)
        self._pass0 = total

    def finish(self, rays: int) -> BakeResult:
        s = self.settings
        if not s.keep_hit_records:
            self._blocks = []
        self.timings.setdefault("bounce_s", 0.0)
        self.timings["total_s"] = self.timings["loop_s"] + self.timings["prepare_s"]
        total, self._pass0 = self._pass0, None
        transfers = {}
        sc = self.scene
        for i, name in enumerate(sc.names):
            if sc.roles[i] != "receiver":
                continue
            transfers[name] = np.ascontiguousarray(total[self.point_index[sc.mesh_vertices(i)]])
        for name, rows in self.extra_rows.items():
            transfers[name] = np.ascontiguousarray(total[rows])
        return BakeResult(transfers, self.metadata(rays))

    def bounce(self, transfer_in: np.ndarray) -> np.ndarray:
        """One more bounce of arbitrary input transfer over the recorded hits (D3DX's
        ``ComputeBounce``): ``out(p) = ρ_p Σ_k w_k in(q_k)``.

        transfer_in : (P, n², C) over all baked points (receivers first, in mesh order,
        then reflectors — the order of :attr:`bake_points`). Needs ``keep_hit_records``.
        """
        if not self._blocks:
            raise ValueError("bounce() needs a finished interreflected bake with keep_hit_records=True")
        if any(h.value is None for h in self._blocks):
            raise ValueError("bounce() needs the hit records on this machine: a cluster bake keeps them on "
                             "its workers (bake locally with keep_hit_records=True)")
        t_in = np.asarray(transfer_in, dtype=np.float32)
        P, n2, C = t_in.shape
        in_t = np.ascontiguousarray(t_in.reshape(P, -1).T)
        albedo_t = np.ascontiguousarray((self.points.albedo if C == 3 else self.points.albedo[:, :1]).T)
        out_t = np.zeros_like(in_t)
        for h in self._blocks:
            out_t[:, h.value.rows] = _bounce_block(h.value, in_t)
        out_t.reshape(n2, C, P)[...] *= albedo_t[None, :, :]
        return np.ascontiguousarray(out_t.reshape(n2, C, P).transpose(2, 0, 1))

    @property
    def bake_points(self) -> np.ndarray:
        """``(P,)`` global vertex ids (concatenated input order) of every baked point; -1 for
        extra points (texels)."""
        return self.points.vertex_ids

    def metadata(self, rays: int) -> dict:
        s, sc = self.settings, self.scene
        return {
            "product": KIND,
            "domain": DOMAIN,
            "prt_baker_version": version(),
            "convention": sh.convention(),
            "transfer": "exit radiance = sum_i light[i,c] * transfer[v,i,c]; albedo/pi folded in; "
                        "diffuse, world frame of the bake",
            "order": s.order,
            "coefficients": s.order * s.order,
            "mode": s.mode,
            "samples": s.samples,
            "bounces": s.bounces,
            "sampling": s.sampling,
            "pattern": s.pattern,
            "seed": s.seed,
            "estimator": "Monte-Carlo visibility plus the sample set's quadrature error on the exact "
                         "unoccluded term, scaled by the visible fraction",
            "ray_backend": self.engine.backend if self.engine is not None else "none",
            "rays": int(rays),
            "meshes": [{"name": n, "role": r, "vertices": int(sc.offsets[i + 1] - sc.offsets[i])}
                       for i, (n, r) in enumerate(zip(sc.names, sc.roles))],
            "timings": {k: round(v, 4) for k, v in self.timings.items()},
        }


def _bounce_plan(transfer0: np.ndarray, albedo: np.ndarray):
    """How bounces can share work between colour channels.

    transfer0 : (P, n², 3) pass-0 transfer; albedo : (P, 3).
    Returns ``(start (P, n², C), bounce_albedo (P, C), scale(b) -> (3,))`` with C = 1 when
    the channels are proportional, so bounce gathers move a third of the data:

    - one RGB albedo everywhere: ``T^b_c = ρ_c^{b+1} G^b`` with G bounced at albedo 1;
    - grey albedo (equal channels per point, varying over points): the three channels of every
      bounce are equal, so one is bounced and broadcast;
    - otherwise all three channels (C = 3), scale 1.
    ``start`` is None when nothing can bounce (black albedo).
    """
    if np.all(albedo == albedo[:1]):
        rho = albedo[0].astype(np.float64)
        k = int(np.argmax(rho))
        if rho[k] == 0.0:
            return None, None, None
        start = transfer0[:, :, k : k + 1] / np.float32(rho[k])
        return start, np.ones((len(albedo), 1), np.float32), lambda b: (rho ** (b + 2)).astype(np.float32)
    if np.all(albedo == albedo[:, :1]):
        return transfer0[:, :, :1].copy(), albedo[:, :1], lambda b: np.ones(3, np.float32)
    return transfer0, albedo, lambda b: np.ones(3, np.float32)


class _Block(NamedTuple):
    """Pass-0 front hits of a run of points (one trace chunk) as a sparse gather (CSR-like,
    3 entries per hit: one per vertex of the hit triangle)."""

    rows: np.ndarray  # (R,) int64 point rows that have hits, ascending
    starts: np.ndarray  # (R,) int64 first entry of each row in cols / w
    cols: np.ndarray  # (E,) int32 point row of a hit triangle's vertex
    w: np.ndarray  # (E,) float32 its barycentric × the ray's sample weight w_k
    rays: int  # rays traced by the chunk's points (for progress)


def _bounce_first(src, compact, item):
    """Bounce 1 of block ``item = (i, Held(_Block))``: ``(gather, Held(its columns in hit-row
    space) or None)`` (``compact`` None: no later bounce needs them)."""
    bl = item[1].value
    return _bounce_block(bl, src), (jobs.Held(np.take(compact, bl.cols)) if compact is not None else None)


def _bounce_next(src, item):
    """Bounce b >= 2 of block ``item = (i, Held(_Block), Held(columns))``: ``(gather,)``."""
    return (_bounce_block(item[1].value, src, item[2].value),)


def _bounce_block(bl: _Block, prev_t: np.ndarray, cols: np.ndarray | None = None) -> np.ndarray:
    """One bounce gather for one block: ``Σ_k w_k Σ_j bary_kj prev[vert_kj]`` per row, before
    the receiving point's albedo.

    prev_t : (n²·C, N) the previous bounce, channel-minor columns (``reshape(P, -1).T``).
    cols : (E,) the entries' columns of ``prev_t`` (default ``bl.cols``, point rows).
    Returns (n²·C, R) float32 for ``bl.rows``. One gather, one in-place scale, one segmented
    sum, each along contiguous rows (on the (P, n²·C) layout the segmented sum alone was 10x
    slower for RGB); np.take releases the GIL, so blocks share the pool.
    """
    # intp indices: np.take along axis 1 with int32 ones is up to 2x slower (a slower numpy
    # path); converted per block so the stored records stay int32 (half the memory).
    g = np.take(prev_t, (bl.cols if cols is None else cols).astype(np.intp), axis=1)
    g *= bl.w[None, :]
    return np.add.reduceat(g, bl.starts, axis=1)


def bake(meshes, settings: BakeSettings, progress=None, log: Log | None = None) -> BakeResult:
    """Blocking bake. ``progress(Progress)`` is called after every chunk."""
    return jobs.run(TransferBake(meshes, settings, log), progress)


def version() -> str:
    """The extension's version, read from ``blender_manifest.toml`` (the one source)."""
    from . import version as _v

    return _v.VERSION
