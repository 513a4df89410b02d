"""Texel-space SH transfer (and LDPRT maps) baked into images over a UV layout.

A texel is a point with a normal: the texels of a target mesh's UV layout (:mod:`core.uv_raster`)
are baked by :class:`core.transfer.TransferBake` as ``extra_points``, so they get exactly the
vertices' estimator, shadows, blockers and joint scenes. Their bounces gather from the
**per-vertex** transfer of the surfaces their rays hit (interpolated over the hit triangle):
interreflection off a coarse mesh is as coarse as its vertices.

Two ways to place the samples (:class:`TexelTarget`):

- **on the target itself**: each sample is the target's surface point at its UV position, with
  the interpolated (smooth) corner normal; the target is part of the scene.
- **high → low** ("Selected to Active", ``high`` names scene meshes, ``cage`` a distance): from
  each sample of the low-poly target, two rays along ± its interpolated normal, each reaching
  ``cage`` (world units), find the nearest high-poly surface; the transfer is baked at that hit
  point with the high-poly's interpolated normal, albedo and ray offset. The low-poly is not part
  of the scene (it would shadow its own high-poly). Samples without a hit are dropped (their
  texel stays empty when all its samples miss; a warning gives the count).

A texel's value is the mean of its samples' transfer. Empty texels within ``margin`` texels of
a sampled one copy the nearest sampled texel (Blender's "Extend"), the same for every array.

LDPRT maps (``ldprt = K > 0``): :func:`core.ldprt.fit` on each texel's transfer; the lobe axes
are also expressed in the target's tangent space (MikkTSpace-like corner tangents, or the
caller's, interpolated as Blender's Normal Map node does: ``docs/texels.md``), so the first axis
is a drop-in tangent-space normal map and the ZH coefficients a relightable AO.

Product contract (registry kind ``sh_transfer_texel``, domain ``texel``; see :mod:`core.products`)
    Arrays per target (a target mesh's name), images ``(H, W, ...)`` with row 0 = top (v = 1):
    ``transfer`` (H, W, n², 3) float32, world frame of the bake (object space once stored;
    :func:`to_object_space` rotates it like vertex transfer); ``coverage`` (H, W) uint8, the
    texel classes of :data:`core.uv_raster.COVERAGE_CODES` (0 empty, 1 sampled, 2 conservative
    edge texel, 3 margin copy). LDPRT maps only: ``axes`` (H, W, K, 3) float32 unit lobe axes
    in the world frame (turned by ``Rᵀ`` into object space), ``axes_tangent`` (H, W, K, 3)
    float32 the same axes in the target's tangent space (x along T, y along B = +v, z along N:
    OpenGL convention; unchanged by object rotation), ``zh`` (H, W, K, n, 3) float32 ZH
    coefficients ``z_klc`` and ``error`` (H, W) float32 the relative L2 fit error.
    Metadata keys: ``transfer`` (the formula, in words), ``order``, ``coefficients``,
    ``resolution`` ([W, H]), ``supersample``, ``conservative``, ``margin``, ``overlap`` (the
    overlapping-UV policy), ``image_convention`` (rows, texel centres), ``coverage_codes``,
    ``targets`` (per target: texel counts per class, samples, overlap count, high-poly names,
    cage, misses), ``high_to_low`` (the search rule, in words), ``tangent_space`` (how the frame
    is built, in words), ``ldprt`` (the LDPRT fit's metadata or None), ``source`` (the transfer
    bake's metadata: mode, samples, bounces, seed, rays, ...), ``timings``.
    Settings: :data:`FIELDS` (texel settings; the transfer settings are :data:`core.transfer.FIELDS`),
    cross-field rules in :meth:`TexelSettings.validate`.
"""
from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

from . import jobs, ldprt, meshprep, sh, transfer, uv_raster
from .jobs import Pass
from .log import Log
from .points import make_points
from .raytrace import RayEngine
from .result import ProductResult
from .scene import MeshInput, albedo_array
from .settings import Field, check_ranges, defaults, validated
from .version import VERSION

KIND = "sh_transfer_texel"
LABEL = "PRT transfer (image)"
DOMAIN = "texel"
ARRAYS = {
    "transfer": ("(H, W, n², 3)", "float32", "world frame of the bake; object space once stored"),
    "coverage": ("(H, W)", "uint8", "texel class: 0 empty, 1 sampled, 2 conservative edge texel, 3 margin copy"),
    "axes": ("(H, W, K, 3)", "float32", "LDPRT maps only: unit lobe axes, world frame; object space once stored"),
    "axes_tangent": ("(H, W, K, 3)", "float32", "LDPRT maps only: the axes in the target's tangent space "
                     "(T, B = +v, N; OpenGL)"),
    "zh": ("(H, W, K, n, 3)", "float32", "LDPRT maps only: ZH coefficient z_l per lobe, band, channel"),
    "error": ("(H, W)", "float32", "LDPRT maps only: relative L2 fit error"),
}
METADATA_KEYS = ("transfer", "order", "coefficients", "resolution", "supersample", "conservative", "margin",
                 "overlap", "image_convention", "coverage_codes", "targets", "high_to_low", "tangent_space",
                 "ldprt", "source", "timings")

FIELDS = (
    Field("resolution", int, 1024, "Resolution", "image width in texels (and height unless --height is given)",
          minimum=1, maximum=uv_raster.MAX_RESOLUTION, soft_maximum=4096),
    Field("height", int, 0, "Height", "image height in texels (0 = the same as the resolution)",
          minimum=0, maximum=uv_raster.MAX_RESOLUTION, soft_maximum=4096),
    Field("margin", int, 16, "Margin", "texels around each UV chart filled from the nearest baked texel "
          "(Blender's Extend margin), so mip-mapped lookups do not bleed black", minimum=0, maximum=256,
          soft_maximum=64),
    Field("supersample", int, 1, "Samples per texel", "an s x s grid of sample positions per texel, averaged",
          minimum=1, maximum=uv_raster.MAX_SUPERSAMPLE),
    Field("conservative", bool, True, "Conservative", "also bake texels that only touch a UV triangle "
          "(thin triangles, chart borders), at the triangle's nearest point"),
    Field("overlap", str, "error", "Overlapping UVs", "what to do with texels covered by more than one triangle",
          choices=(("error", "Error", "Refuse to bake: a texel bake needs a unique UV layout"),
                   ("first", "First face", "Keep the lowest face index in each overlapped texel (warning)"))),
    Field("cage", float, None, "Cage distance", "high -> low: how far (world units) rays search along +/- the "
          "low-poly normal for the high-poly surface", minimum=0.0, ui_default=0.05),
    Field("ldprt", int, 0, "LDPRT lobes", "also fit this many zonal-harmonic lobes per texel (0 = none): "
          "tangent-space axis maps plus ZH coefficient images", minimum=0, maximum=ldprt.MAX_LOBES),
    Field("iterations", int, 8, "Fit iterations", "Levenberg-Marquardt iterations of the LDPRT fit",
          minimum=0, maximum=200, ui=False),
    Field("packing", str, "rgb", "Image packing", "how the coefficient images are written (docs/texels.md)",
          choices=(("rgb", "RGB per coefficient", "one RGB image per SH coefficient (order 3: 9 images)"),
                   ("rgba", "RGBA packed", "coefficient-major values packed 4 per RGBA image (order 3: 7 images)"))),
)
_DEFAULTS = defaults(FIELDS)

IMAGE_CONVENTION = ("images are (H, W, ...) with row 0 = the top row (v = 1); texel (row, col) has its centre at "
                    "u = (col + 0.5) / W, v = 1 - (row + 0.5) / H; one tile, UVs outside [0, 1] bake nothing")
HIGH_TO_LOW = ("from each low-poly sample, two rays along +/- its interpolated normal, each reaching the cage "
               "distance, find the nearest high-poly surface; the transfer is baked there with the high-poly's "
               "interpolated normal, albedo and ray offset; the low-poly is not part of the scene")
TANGENT_SPACE = ("x along T, y along B = w * cross(N, T), z along N, where T is the barycentric interpolation of "
                 "unit per-corner tangents (MikkTSpace-like unless given) and N the renormalised interpolation of "
                 "the corner normals; stored x solves normalize(x T + y B + z N) = axis exactly (Blender's Normal "
                 "Map node); colour images use 0.5 * x + 0.5 (OpenGL, +Y = +v)")
# Work units per texel for the progress bar, in "rays": an LDPRT fit measured at ~40 rays' worth
# per lobe at order 3; the assembly (averaging, margins) at ~1.
FIT_COST = 40.0
ASSEMBLE_COST = 1.0
COHERE_COST = 15.0  # the LDPRT coherence pass per texel and lobe, same units (measured ~1/3 of the fit)
FIT_CHUNK = 4096


@dataclasses.dataclass
class TexelSettings:
    """Texel settings; the field table :data:`FIELDS` is the source of truth."""

    resolution: int = _DEFAULTS["resolution"]
    height: int = _DEFAULTS["height"]
    margin: int = _DEFAULTS["margin"]
    supersample: int = _DEFAULTS["supersample"]
    conservative: bool = _DEFAULTS["conservative"]
    overlap: str = _DEFAULTS["overlap"]
    cage: float | None = _DEFAULTS["cage"]
    ldprt: int = _DEFAULTS["ldprt"]
    iterations: int = _DEFAULTS["iterations"]
    packing: str = _DEFAULTS["packing"]

    @property
    def size(self) -> tuple[int, int]:
        """``(W, H)``."""
        return self.resolution, self.height or self.resolution

    def validate(self) -> "TexelSettings":
        """Field checks plus: the image size within :data:`core.uv_raster.MAX_SAMPLE_POSITIONS`
        (with supersampling), a cage (when given) finite and > 0."""
        if isinstance(self.conservative, (bool, np.bool_)):
            self.conservative = bool(self.conservative)
        else:
            raise ValueError(f"conservative must be True or False, got {self.conservative!r}")
        check_ranges(self, FIELDS)
        W, H = self.size
        uv_raster.check_resolution(W, H, self.supersample)
        if self.cage is not None:
            check_cage(self.cage)
        return self


def check_cage(cage) -> float:
    try:
        c = float(cage)
    except (TypeError, ValueError):
        raise ValueError(f"cage distance must be a number, got {cage!r}") from None
    if not math.isfinite(c) or c <= 0.0:
        raise ValueError(f"cage distance must be a finite distance > 0 (world units), got {cage!r}")
    return c


@dataclasses.dataclass
class TexelTarget:
    """One image to bake: a mesh's UV layout.

    mesh : the mesh whose UV layout is baked (world frame, like every scene mesh). Without
        ``high`` it is (or is added to) the scene; with ``high`` it is the low-poly and must not
        be in the scene.
    uv : (F, 3, 2) per face corner, or (V, 2) per vertex; (u, v) with v up (OpenGL/Blender).
    normals : (F, 3, 3) corner normals (Blender's split normals), or None for ``mesh.normals``
        (per vertex) or area-weighted vertex normals.
    tangents : (F, 3, 4) per-corner tangents (xyz unit, w = ±1 bitangent sign, in the bake's
        world frame: Blender's MikkTSpace tangents turned by the object's matrix, w multiplied by
        the sign of its determinant), or None for :func:`core.uv_raster.corner_tangents`.
    high : names of scene meshes to bake from ("Selected to Active"); empty for a bake onto the
        mesh itself. cage : search distance for ``high`` (default: :attr:`TexelSettings.cage`).
    """

    mesh: MeshInput
    uv: object
    normals: object = None
    tangents: object = None
    high: tuple = ()
    cage: float | None = None

    @property
    def name(self) -> str:
        return self.mesh.name


class TexelResult(ProductResult):
    """A :class:`ProductResult` of kind ``sh_transfer_texel`` (arrays per target: module docstring)."""

    def __init__(self, arrays: dict, metadata: dict):
        super().__init__(KIND, DOMAIN, arrays, metadata)


def to_object_space(arrays: dict, R) -> dict:
    """A target's arrays, world frame of the bake → the frame whose world rotation is ``R``:
    the transfer image rotates like vertex transfer (:func:`core.transfer.to_object_space`),
    world axes by ``Rᵀ``; tangent-space axes, ZH coefficients, coverage and error do not change."""
    out = dict(arrays)
    t = np.asarray(arrays["transfer"])
    flat = transfer.to_object_space({"transfer": t.reshape((-1,) + t.shape[-2:])}, R)["transfer"]
    out["transfer"] = np.ascontiguousarray(flat.reshape(t.shape), dtype=np.float32)
    if "axes" in arrays:
        from .frames import rows_times  # fixed order (not BLAS): the same axes on every CPU

        out["axes"] = rows_times(arrays["axes"], R).astype(np.float32)
    return out


class _Prepared:
    """One target after rasterising and placing its samples."""

    def __init__(self, target, raster, keep, frames, stats):
        self.target = target
        self.raster = raster  # samples kept (misses of high -> low removed, weights renormalised)
        self.keep = keep
        self.frames = frames  # (N, 3, 3) tangent frames of the target at its samples, or None
        self.stats = stats


class TexelBake(jobs.ChunkedJob):
    """Bake texel images for ``targets`` in the joint scene ``meshes`` (``docs/core-api.md``).

    meshes : the scene (:class:`core.scene.MeshInput` list; roles as for vertex bakes).
    targets : :class:`TexelTarget` list. settings : :class:`core.transfer.BakeSettings`
    (order, samples, mode, bounces, ...). texel : :class:`TexelSettings`.

    Only texels are traced in shadowed and unshadowed bakes (the vertex bake underneath needs a
    receiver mesh, which is given no normals so none of its vertices is traced). Interreflected
    bakes also trace every non-blocker mesh's vertices, whose transfer the bounces gather from;
    when no mesh is a receiver there, the one with the fewest vertices becomes one.
    """

    def __init__(self, meshes, targets, settings: transfer.BakeSettings, texel: TexelSettings | None = None,
                 log: Log | None = None):
        super().__init__()
        t0 = time.perf_counter()
        self.log = log if log is not None else Log()
        self.settings = validated(settings)
        self.texel = validated(texel or TexelSettings())
        self.workers = self.settings.workers
        if not targets:
            raise ValueError("nothing to bake: no texel target given")
        names = [t.name for t in targets]
        if len(set(names)) != len(names):
            raise ValueError(f"texel target names must be unique, got {names}")
        scene = list(meshes)
        by_name = {m.name: m for m in scene}
        if len(by_name) != len(scene):
            raise ValueError(f"mesh names must be unique, got {[m.name for m in scene]}")
        if self.texel.ldprt and self.settings.order < 2:
            raise ValueError("LDPRT maps need order >= 2 (order 1 has no direction to fit a lobe axis to)")
        for t in targets:
            if t.high:
                if t.name in by_name:
                    raise ValueError(f"low-poly {t.name!r} must not be part of the scene of its own high -> low bake "
                                     "(it would shadow the high-poly); pass it only as the target")
                missing = [h for h in t.high if h not in by_name]
                if missing:
                    raise ValueError(f"high-poly mesh(es) {missing} of target {t.name!r} are not in the scene "
                                     f"(scene meshes: {sorted(by_name)})")
                blk = [h for h in t.high if by_name[h].role == "blocker"]
                if blk:
                    raise ValueError(f"high-poly mesh(es) {blk} are blockers: a blocker only occludes, it cannot be "
                                     "baked from")
                cage = t.cage if t.cage is not None else self.texel.cage
                if cage is None:
                    raise ValueError(f"target {t.name!r}: a high -> low bake needs a cage distance (> 0, world units)")
                check_cage(cage)
            else:
                if t.name in by_name:
                    m = by_name[t.name]
                    if m.role == "blocker":
                        raise ValueError(f"target {t.name!r} is a blocker mesh: blockers get no transfer")
                    if np.shape(m.positions) != np.shape(t.mesh.positions) or np.shape(m.faces) != np.shape(t.mesh.faces):
                        raise ValueError(f"target {t.name!r} differs from the scene mesh of the same name")
                else:
                    scene.append(t.mesh if t.mesh.role != "blocker" else dataclasses.replace(t.mesh, role="receiver"))
                    by_name[t.name] = scene[-1]
        # The vertex bake underneath needs a receiver. A texel result holds no vertex transfer,
        # and without bounces nothing reads it: then every mesh is a plain occluder and the one
        # receiver (the smallest) gets no normals, so none of its vertices is traced.
        cand = [i for i, m in enumerate(scene) if m.role != "blocker"]
        if not cand:
            raise ValueError("nothing to bake: every scene mesh is a blocker")
        smallest = min(cand, key=lambda k: len(np.asarray(scene[k].positions)))
        self._silent_receiver = None
        if self.settings.mode != "interreflected":
            scene = [dataclasses.replace(m, role="reflector") if m.role == "receiver" else m for m in scene]
            m = scene[smallest]
            scene[smallest] = dataclasses.replace(m, role="receiver", normals=np.zeros(np.shape(m.positions)))
            self._silent_receiver = m.name
        elif not any(m.role == "receiver" for m in scene):
            scene[smallest] = dataclasses.replace(scene[smallest], role="receiver")
        self.scene_meshes = scene
        valid = {m.name: meshprep.validate(m.name, m.positions, m.faces) for m in scene}
        allpos = np.concatenate([p for p, _ in valid.values()])
        diag = float(np.linalg.norm(allpos.max(axis=0) - allpos.min(axis=0))) or 1.0
        self.diagonal = diag
        W, H = self.texel.size
        self.prepared: list[_Prepared] = []
        self._n_targets = len(targets)
        self.check_memory()  # the images alone, before rasterising (which is slow at 8192²)
        extra = {}
        self.keys = {}
        for k, t in enumerate(targets):
            prep, pts = self._prepare_target(t, valid, by_name, diag, stream=1 + k)
            self.prepared.append(prep)
            key = f"{t.name} [texels]"
            while key in by_name:
                key += "'"
            self.keys[t.name] = key
            extra[key] = pts
        inner_log = _Buffer()
        self.inner = transfer.TransferBake(scene, self.settings, inner_log, extra_points=extra)
        self.check_memory()  # images + the per-sample transfer, before tracing
        for lvl, msg in inner_log.messages():
            if self._silent_receiver is not None and msg.startswith(f"mesh {self._silent_receiver!r}: ") \
                    and "have no normal" in msg:
                continue  # the untraced receiver above, not the user's mesh
            getattr(self.log, lvl.lower())(msg)
        self._out = {}
        self.timings["texel_prepare_s"] = time.perf_counter() - t0 - self.inner.timings.get("prepare_s", 0.0)

    # -- memory ------------------------------------------------------------------------------
    def estimate_bytes(self) -> int:
        """Peak bytes (core/memory.py): per target the per-texel transfer image twice (the
        per-texel means and the margin-filled result, W·H·n²·3 float32 each) and, with LDPRT,
        the axis/tangent/ZH/error maps twice; once rasterised, the inner bake's own estimate
        (its per-sample transfer) on top. Checked before rasterising and again after."""
        W, H = self.texel.size
        n2, K = self.settings.order ** 2, self.texel.ldprt
        per_texel = n2 * 3 * 4 + (K * (3 + 3 + self.settings.order * 3) + 1) * 4 * bool(K)
        need = 2 * W * H * per_texel * self._n_targets
        inner = getattr(self, "inner", None)
        return int(need + (inner.estimate_bytes() if inner is not None else 0))

    def memory_request(self):
        W, H = self.texel.size
        return (f"a texel bake of {self._n_targets} target(s) at {W}x{H}, order {self.settings.order}"
                + (f" with {self.texel.ldprt} LDPRT lobe(s)" if self.texel.ldprt else ""),
                "lower the resolution or the order")

    # -- set-up ------------------------------------------------------------------------------
    def _prepare_target(self, t: TexelTarget, valid, by_name, diag, stream):
        tx = self.texel
        W, H = tx.size
        p_low, f_low = meshprep.validate(t.name, t.mesh.positions, t.mesh.faces)
        uv = uv_raster.corner_uvs(t.name, t.uv, f_low)
        cn = uv_raster.corner_normals(p_low, f_low, t.normals if t.normals is not None else t.mesh.normals)
        raster = uv_raster.rasterize(uv, W, H, tx.supersample, tx.conservative)
        if raster.faces_outside:
            self.log.warning(f"mesh {t.name!r}: {raster.faces_outside} UV triangles lie outside the [0, 1] tile and "
                             "bake nothing (texel bakes are single-tile, UDIM-free)")
        if raster.overlap_texels:
            pairs = ", ".join(f"{a}/{b}" for a, b in raster.overlap_faces[:4])
            msg = (f"mesh {t.name!r}: overlapping UVs: {raster.overlap_texels} texels are covered by more than one "
                   f"triangle (faces {pairs}, ...); a texel bake needs a unique UV layout (no stacked or mirrored "
                   "islands)")
            if tx.overlap == "error":
                raise ValueError(msg + ": unwrap without overlaps, or allow overlap='first' (keeps the lowest face "
                                       "index per texel)")
            self.log.warning(msg + "; kept the lowest face index per texel")
        if len(raster.texel) == 0:
            raise ValueError(f"mesh {t.name!r}: its UV map covers no texel at {W}×{H} (all UV triangles are "
                             "degenerate or outside the [0, 1] tile)")
        frames = None
        if tx.ldprt:
            if t.tangents is not None:
                tan = np.asarray(t.tangents, dtype=np.float64)
                if tan.shape != (len(f_low), 3, 4) or not np.all(np.isfinite(tan)):
                    raise ValueError(f"mesh {t.name!r}: tangents must be finite (F, 3, 4) = ({len(f_low)}, 3, 4), "
                                     f"got {tan.shape}")
            else:
                tan = uv_raster.corner_tangents(p_low, f_low, uv, cn)
            frames = uv_raster.tangent_frames(tan, cn, raster.face, raster.bary)
        eps_v = uv_raster.vertex_ray_offsets(p_low, f_low, diag)
        pos, nrm, eps = uv_raster.surface_points(p_low, f_low, raster.face, raster.bary, cn, eps_v)
        stats = {"high": list(t.high), "cage": None, "high_misses": 0}
        if t.high:
            cage = check_cage(t.cage if t.cage is not None else tx.cage)
            stats["cage"] = cage
            pos, nrm, eps, alb, hit = self._high_points(t, valid, by_name, diag, pos, nrm, cage)
            keep = hit
            misses = int((~hit).sum())
            stats["high_misses"] = misses
            if misses:
                self.log.warning(f"mesh {t.name!r}: {misses} of {len(hit)} samples found no high-poly surface within "
                                 f"the cage distance {cage:g} (their texels stay empty unless a margin fills them)")
            if not hit.any():
                raise ValueError(f"mesh {t.name!r}: no sample found the high-poly {list(t.high)} within the cage "
                                 f"distance {cage:g}; increase the cage distance")
            raster = _subset(raster, keep)
            if frames is not None:
                frames = frames[keep]
            pos, nrm, eps, alb = pos[keep], nrm[keep], eps[keep], alb[keep]
        else:
            keep = np.ones(len(raster.texel), bool)
            m = by_name[t.name]
            alb_v = albedo_array(t.name, m.albedo, len(p_low), Log())
            alb = uv_raster.interpolate(alb_v[f_low], raster.face, raster.bary).astype(np.float32)
        cov = raster.coverage.reshape(-1)
        stats.update({"texels_sampled": int((cov == uv_raster.INSIDE).sum()),
                      "texels_conservative": int((cov == uv_raster.CONSERVATIVE).sum()),
                      "samples": int(len(raster.texel)), "overlap_texels": int(raster.overlap_texels),
                      "faces_outside": int(raster.faces_outside)})
        pts = make_points("texel", pos, nrm, alb, eps, self.settings.seed, stream=stream)
        return _Prepared(t, raster, keep, frames, stats), pts

    def _high_points(self, t, valid, by_name, diag, pos, nrm, cage):
        """Samples on the high-poly: ``positions, normals, eps, albedo (N, ...)`` and ``hit (N,)``."""
        parts, offset = [], 0
        for h in t.high:
            p, f = valid[h]
            parts.append((h, p, f, offset))
            offset += len(p)
        P = np.concatenate([p for _, p, _, _ in parts])
        Fh = np.concatenate([f + o for _, _, f, o in parts])
        N = np.concatenate([meshprep.vertex_normals(p, f) if by_name[h].normals is None
                            else meshprep.normalize_or_zero(np.asarray(by_name[h].normals, dtype=np.float64))
                            for h, p, f, _ in parts])
        eps_v = np.concatenate([uv_raster.vertex_ray_offsets(p, f, diag) for _, p, f, _ in parts])
        alb_v = np.concatenate([albedo_array(h, by_name[h].albedo, len(p), Log()) for h, p, _, _ in parts])
        engine = RayEngine(P, Fh, backend=self.settings.backend)
        n = len(pos)
        ok = nrm.any(axis=1)
        d = np.where(ok[:, None], nrm, [0.0, 0.0, 1.0])
        # Rays start a little behind the surface point on each side so that a high-poly surface
        # through the point itself is hit at t > 0 by both backends.
        back = uv_raster.tolerances.RAY_OFFSET_SCENE * diag
        org = np.concatenate([pos - back * d, pos + back * d])
        dirs = np.concatenate([d, -d])
        hits = engine.intersect(org, dirs, tfar=cage + back)
        dist = np.abs(hits.t.astype(np.float64) - back).reshape(2, n)
        dist[hits.prim.reshape(2, n) < 0] = np.inf
        side = np.argmin(dist, axis=0)
        rows = side * n + np.arange(n)
        prim = hits.prim[rows].astype(np.int64)
        hit = ok & np.isfinite(dist[side, np.arange(n)]) & (prim >= 0)
        u = hits.u[rows].astype(np.float64)
        v = hits.v[rows].astype(np.float64)
        bary = np.stack([1.0 - u - v, u, v], axis=1)
        prim = np.where(hit, prim, 0)
        hp, hn, he = uv_raster.surface_points(P, Fh, prim, bary, N[Fh], eps_v)
        ha = uv_raster.interpolate(alb_v[Fh], prim, bary).astype(np.float32)
        return hp, hn, he, ha, hit

    # -- the job ---------------------------------------------------------------------------
    def total_cost(self) -> float:
        T = sum(len(p.raster.sampled) for p in self.prepared)
        fit = (FIT_COST + COHERE_COST) * self.texel.ldprt * T
        return self.inner.total_cost() + fit + ASSEMBLE_COST * T

    def passes(self):
        t0 = time.perf_counter()
        yield from self.inner.passes()
        self.inner.timings["loop_s"] = time.perf_counter() - t0
        res = self.inner.finish(0)
        self._source = res.metadata
        s = self.settings
        n2 = s.order * s.order
        W, H = self.texel.size
        per = {}
        for prep in self.prepared:
            name = prep.target.name
            samples = res.arrays[self.keys[name]]["transfer"]
            tex = prep.raster.texel_sum(samples.astype(np.float32))  # (H·W, n², 3)
            sampled = prep.raster.sampled
            per[name] = {"transfer": tex, "sampled": sampled}
            if self.texel.ldprt:
                per[name]["fallback"] = prep.raster.texel_sum(self.inner.points.normals[self.inner.extra_rows[self.keys[name]]])
                per[name]["frames"] = prep.raster.texel_sum(prep.frames)
            del samples
        del res  # the per-sample transfer: only the per-texel means are needed from here on
        K = self.texel.ldprt
        if K:
            items = [(name, a, min(len(d["sampled"]), a + FIT_CHUNK)) for name, d in per.items()
                     for a in range(0, len(d["sampled"]), FIT_CHUNK)]
            for name, d in per.items():
                T = len(d["sampled"])
                d["axes"] = np.zeros((T, K, 3), np.float32)
                d["zh"] = np.zeros((T, K, s.order, 3), np.float32)
                d["error"] = np.zeros(T, np.float32)

            def work(item):
                name, a, b = item
                d = per[name]
                rows = d["sampled"][a:b]
                try:
                    return ldprt.fit(d["transfer"][rows], K, self.texel.iterations, d["fallback"][rows],
                                     stop=lambda: self.cancelled)
                except ldprt.Stopped:
                    return None

            def reduce(item, r):
                name, a, b = item
                d = per[name]
                d["axes"][a:b], d["zh"][a:b], d["error"][a:b] = r

            yield Pass("fit", items, work, reduce, cost=lambda it: FIT_COST * K * (it[2] - it[1]))

            # neighbouring texels carry the same lobes, so a bilinear lookup blends lobes that
            # belong together (core.ldprt_coherent over the texel grid of each target)
            from . import ldprt_coherent

            def cohere(name):
                d = per[name]
                rows = d["sampled"]
                try:
                    return ldprt.cohere_fitted(d["transfer"][rows], d["axes"], d["zh"], d["error"],
                                               ldprt_coherent.grid_faces(rows, W, H), stop=lambda: self.cancelled)
                except ldprt.Stopped:
                    return None

            def keep(name, r):
                d = per[name]
                d["axes"], d["zh"], d["error"], self._coherence[name] = r

            self._coherence = {}
            yield Pass("cohere", list(per), cohere, keep, cost=lambda name: COHERE_COST * K * len(per[name]["sampled"]))

        def assemble(name):
            d = per[name]
            prep = next(p for p in self.prepared if p.target.name == name)
            cov = prep.raster.coverage.copy()
            src = uv_raster.margin_sources(cov != uv_raster.EMPTY, self.texel.margin)
            filled = (src.reshape(-1) >= 0) & (cov.reshape(-1) == uv_raster.EMPTY)
            cov.reshape(-1)[filled] = uv_raster.MARGIN
            out = {"transfer": uv_raster.apply_sources(d["transfer"].reshape(H, W, n2, 3), src).astype(np.float32, copy=False),
                   "coverage": cov}
            d["transfer"] = None
            if K:
                frames = d["frames"][d["sampled"]]
                tan = uv_raster.tangent_space(d["axes"].astype(np.float64), frames).astype(np.float32)
                for key, arr in (("axes", d["axes"]), ("axes_tangent", tan), ("zh", d["zh"]), ("error", d["error"])):
                    full = np.zeros((H * W,) + arr.shape[1:], np.float32)
                    full[d["sampled"]] = arr
                    out[key] = uv_raster.apply_sources(full.reshape((H, W) + arr.shape[1:]), src)
            return out

        def store(name, out):
            self._out[name] = out

        yield Pass("assemble", list(per), assemble, store,
                   cost=lambda name: ASSEMBLE_COST * len(per[name]["sampled"]), parallel=False)

    def finish(self, rays: int) -> TexelResult:
        s, tx = self.settings, self.texel
        self.timings["total_s"] = self.timings.get("loop_s", 0.0) + self.inner.timings.get("prepare_s", 0.0) \
            + self.timings.get("texel_prepare_s", 0.0)
        source = dict(self._source)
        # the estimator's rays (points with a normal × samples; the job loop counts every point)
        traced = int(self.inner.points.normals.any(axis=1).sum()) if s.mode != "unshadowed" else 0
        source["rays"] = traced * s.samples
        source.pop("timings", None)
        W, H = tx.size
        targets = {}
        for prep in self.prepared:
            name = prep.target.name
            cov = self._out[name]["coverage"]
            st = dict(prep.stats)
            st["texels_margin"] = int((cov == uv_raster.MARGIN).sum())
            if tx.ldprt:
                e = self._out[name]["error"][(cov == uv_raster.INSIDE) | (cov == uv_raster.CONSERVATIVE)]
                st["ldprt_error"] = ldprt.summary(e)
            targets[name] = st
        ld = None
        if tx.ldprt:
            errs = np.concatenate([self._out[p.target.name]["error"][(self._out[p.target.name]["coverage"] == 1)
                                                                    | (self._out[p.target.name]["coverage"] == 2)]
                                   for p in self.prepared])
            ld = ldprt.metadata(s.order, tx.ldprt, tx.iterations, errs)
            ld.pop("source", None)
            ld["coherence"] = {"figure": ldprt.COHERENCE_FIGURE + " (texel-grid triangles)",
                               "targets": getattr(self, "_coherence", {})}
        meta = {
            "product": KIND, "domain": DOMAIN, "prt_baker_version": VERSION, "convention": sh.convention(),
            "transfer": "exit radiance = sum_i light[i,c] * transfer[row,col,i,c]; albedo/pi folded in; diffuse, "
                        "world frame of the bake; a texel is the mean of its samples",
            "order": s.order, "coefficients": s.order * s.order, "resolution": [W, H],
            "supersample": tx.supersample, "conservative": tx.conservative, "margin": tx.margin,
            "overlap": tx.overlap, "image_convention": IMAGE_CONVENTION,
            "coverage_codes": {str(k): v for k, v in uv_raster.COVERAGE_CODES.items()},
            "targets": targets, "high_to_low": HIGH_TO_LOW, "tangent_space": TANGENT_SPACE if tx.ldprt else None,
            "ldprt": ld, "source": source,
            "timings": {k: round(v, 4) for k, v in {**self.inner.timings, **self.timings}.items()
                        if k not in ("loop_s",)},
        }
        return TexelResult(dict(self._out), meta)


class _Buffer:
    """A :class:`core.log.Log` stand-in that only records (the texel bake forwards what it keeps)."""

    def __init__(self):
        self._records = []

    def info(self, msg):
        self._records.append(("INFO", msg))

    def warning(self, msg):
        self._records.append(("WARNING", msg))

    def error(self, msg):
        self._records.append(("ERROR", msg))

    def messages(self):
        return list(self._records)


def _subset(raster: uv_raster.Raster, keep: np.ndarray) -> uv_raster.Raster:
    """The raster's samples ``keep`` (N,) bool; weights renormalised per texel, texels without a
    kept sample back to EMPTY."""
    texel = raster.texel[keep]
    cov = raster.coverage.copy().reshape(-1)
    had = np.unique(raster.texel)
    has = np.unique(texel)
    cov[np.setdiff1d(had, has)] = uv_raster.EMPTY
    if len(texel):
        starts = np.flatnonzero(np.r_[True, texel[1:] != texel[:-1]])
        counts = np.diff(np.r_[starts, len(texel)])
        weight = np.repeat(1.0 / counts, counts)
    else:
        weight = np.zeros(0)
    return dataclasses.replace(raster, texel=texel, face=raster.face[keep], bary=raster.bary[keep], weight=weight,
                               coverage=cov.reshape(raster.coverage.shape))


def bake(meshes, targets, settings: transfer.BakeSettings, texel: TexelSettings | None = None, progress=None,
         log: Log | None = None) -> TexelResult:
    """Blocking texel bake. ``progress(Progress)`` is called after every chunk."""
    return jobs.run(TexelBake(meshes, targets, settings, texel, log), progress)
