"""The prepared scene every bake product traces against, and the one ray set-up they share.

A joint bake concatenates its meshes into one triangle scene (:func:`prepare`). The result,
:class:`PreparedScene`, is public: products read its arrays, the benchmark asks it for the
exact rays a bake traces (:meth:`PreparedScene.hemisphere_rays`), and the Blender layer never
sees it.

Arrays (``Vall`` = all vertices of all meshes, ``F`` = all non-degenerate triangles)::

    positions     (Vall, 3) float64  world frame of the bake
    normals       (Vall, 3) float64  unit, or zero for vertices without a normal
    albedo        (Vall, 3) float32  diffuse reflectance in [0, 1]
    eps           (Vall,)   float64  ray-origin offset (world units), see ``docs/conventions.md``
    faces         (F, 3)    int64    global vertex ids, counter-clockwise = front
    face_normals  (F, 3)    float32  unnormalised (|n| = 2 × area), front side
    face_blocker  (F,)      bool     the triangle belongs to a blocker mesh
    offsets       (M+1,)    int64    mesh i owns vertices offsets[i]:offsets[i+1]

Roles: ``receiver`` meshes get a product, ``reflector`` meshes occlude and (when bouncing)
reflect, ``blocker`` meshes only occlude (D3DX's blocker mesh).
"""
from __future__ import annotations

import dataclasses
import threading

import numpy as np

from . import contact, frames, meshprep, tolerances
from .log import Log
from .raytrace import HAVE_EMBREE, RayEngine

ROLES = ("receiver", "reflector", "blocker")
_NEAR_LOCK = threading.Lock()  # PreparedScene.ray_origins builds its NearGrid once
# What the scene set-up is doing now, per thread (``threading.get_ident() -> text``): a driver
# that prepares a bake on a worker thread says so while it waits (the Blender "prepare" step).
STAGES: dict = {}


def _stage(text: str):
    STAGES[threading.get_ident()] = text


@dataclasses.dataclass
class MeshInput:
    """One mesh of a joint bake. Positions in the shared (world) frame.

    positions : (V, 3) float; faces : (F, 3) int triangles; normals : (V, 3) or None
    (area-weighted from faces); albedo : scalar, (3,) or (V, 3) in [0, 1].
    """

    name: str
    positions: np.ndarray
    faces: np.ndarray
    normals: np.ndarray | None = None
    albedo: object = 1.0
    role: str = "receiver"


@dataclasses.dataclass
class PreparedScene:
    """Validated, concatenated meshes of one joint bake (see the module docstring)."""

    names: list
    roles: list
    offsets: np.ndarray
    positions: np.ndarray
    faces: np.ndarray
    face_blocker: np.ndarray
    normals: np.ndarray
    albedo: np.ndarray
    eps: np.ndarray
    face_normals: np.ndarray
    engine: RayEngine | None = None
    _near: object = dataclasses.field(default=None, repr=False)  # contact.NearGrid, False: none needed

    @property
    def vertex_count(self) -> int:
        return len(self.positions)

    def __getstate__(self):
        """Pickled (a cluster run ships the scene to its workers): the arrays only. An Embree
        scene cannot be pickled; each worker rebuilds engine and contact grid from the arrays."""
        return {**self.__dict__, "engine": None, "_near": None}

    def mesh_vertices(self, i: int) -> slice:
        """Global vertex ids of mesh ``i``."""
        return slice(int(self.offsets[i]), int(self.offsets[i + 1]))

    def build_engine(self, backend: str = "auto", log: Log | None = None) -> RayEngine:
        """Build (once) the ray engine over every triangle; also cache the tracer-frame arrays."""
        if self.engine is None:
            kind = "Embree BVH" if HAVE_EMBREE and backend != "numpy" else "numpy tracer"
            _stage(f"building the ray tracer ({kind} over {len(self.faces):,} triangles)")
            self.engine = RayEngine(self.positions, self.faces, backend=backend)
            if self.engine.backend == "numpy" and not HAVE_EMBREE and log is not None:
                log.warning("embreex is not available on this platform: tracing with the pure-numpy "
                            "fallback, roughly 10x slower")
        return self.engine

    # -- the one ray set-up -----------------------------------------------------------------
    def hemisphere_rays(self, positions_local: np.ndarray, normals: np.ndarray, eps_local: np.ndarray,
                        frames_R: np.ndarray, local_dirs: np.ndarray):
        """Rays of a shared local sample set around each point's normal, in the tracer frame.

        positions_local : (P, 3) float32 points in the tracer frame (``engine.to_local``).
        normals : (P, 3) float32 unit normals. eps_local : (P,) float32 origin offsets (tracer units).
        frames_R : (P, 3, 3) rotations with ``R @ ẑ = n`` (:func:`core.frames.normal_frames`).
        local_dirs : (S, 3) float32 sample directions around +Z.
        Returns ``origins, dirs`` (P·S, 3) float32, point-major (ray ``p·S + k``).

        Origins move off the surface along the normal only: pushing them along the ray too
        lets grazing rays at concave creases cross the adjacent wall and escape. A point that
        lies on another surface (a floor vertex at a wall's foot, a box vertex on the floor)
        starts its rays on that surface's front side instead (:func:`ray_origins`).
        """
        S = len(local_dirs)
        R32 = frames_R.astype(np.float32)
        # dirs[p, k] = R_p @ l_k in a fixed order (not BLAS: the same rays on every CPU).
        dirs = frames.rotate_directions(R32, local_dirs)
        org = np.repeat(self.ray_origins(positions_local, normals, eps_local, R32), S, axis=0)
        return org, dirs

    def prepare_contact(self):
        """Build (once) the grid of where surfaces of two components come close (the contact
        rule); :meth:`ray_origins` builds it on first use, a driver may build it up front."""
        if self._near is None:
            with _NEAR_LOCK:  # once per scene, whichever worker thread comes first
                if self._near is None:
                    _stage(f"finding contacts between surfaces ({len(self.faces):,} triangles)")
                    reach = tolerances.CONTACT_REACH * float(self.eps.max()) * self.engine.scale
                    grid = contact.NearGrid.build(self.engine, self.faces, self.vertex_count, reach)
                    self._near = grid if grid is not None else False

    def ray_origins(self, positions_local: np.ndarray, normals: np.ndarray, eps_local: np.ndarray,
                    frames_R: np.ndarray) -> np.ndarray:
        """``(P, 3) float32`` ray origins in the tracer frame (arguments as for
        :meth:`hemisphere_rays`): ``p + eps·n``, except that a point touching another surface
        starts on that surface's front side (the contact rule, :mod:`core.contact` and
        ``docs/conventions.md``). Three short probe rays per point where surfaces of two
        connected components come close (:class:`core.contact.NearGrid`), none elsewhere;
        needs the engine."""
        org = positions_local + normals * eps_local[:, None]
        if self.engine is None:
            raise ValueError("ray_origins needs the ray engine: call build_engine() first")
        self.prepare_contact()
        if self._near is False:  # no two components come near each other: nothing to touch
            return org
        rows = np.flatnonzero(self._near.near(positions_local))
        if len(rows) == 0:
            return org
        org[rows] = contact.contact_origins(self.engine, self.face_normals, positions_local[rows], normals[rows],
                                            eps_local[rows], frames_R[rows], org[rows])
        return org


def albedo_array(name, albedo, nverts, log) -> np.ndarray:
    """``(V, 3) float32`` albedo from a scalar, RGB, (V,) or (V, 3); clamped to [0, 1] with a warning."""
    a = np.asarray(albedo, dtype=np.float64)
    if a.ndim == 0:
        a = np.full((nverts, 3), float(a))
    elif a.shape == (3,):
        a = np.tile(a, (nverts, 1))
    elif a.shape == (nverts,):
        a = np.repeat(a[:, None], 3, axis=1)
    elif a.shape != (nverts, 3):
        raise ValueError(f"mesh {name!r}: albedo must be a scalar, RGB, (V,) or (V, 3); got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"mesh {name!r}: albedo contains NaN or infinite values")
    if a.min() < 0.0 or a.max() > 1.0:
        log.warning(f"mesh {name!r}: albedo outside [0, 1] clamped (a diffuse surface cannot reflect more than it receives)")
        a = np.clip(a, 0.0, 1.0)
    return a.astype(np.float32)


_TINY = 1e-140  # meshes smaller than this have triangle areas (size²) below double precision's range
_OFFSET_SIZES = 20.0  # a mesh smaller than this many scene ray offsets gets the "too small" warning


def prepare(meshes, log: Log) -> PreparedScene:
    """Validate and concatenate the meshes of a joint bake (``ValueError`` with the reason)."""
    if not meshes:
        raise ValueError("nothing to bake: no meshes given")
    _stage(f"preparing the scene ({len(meshes)} meshes, {sum(len(m.positions) for m in meshes):,} vertices)")
    names = [m.name for m in meshes]
    if len(set(names)) != len(names):
        raise ValueError(f"mesh names must be unique, got {names}")
    roles = []
    pos_l, face_l, blk_l, nrm_l, alb_l, eps_l, fn_l = [], [], [], [], [], [], []
    offset = 0
    offsets = [0]
    for m in meshes:
        if m.role not in ROLES:
            raise ValueError(f"mesh {m.name!r}: unknown role {m.role!r}; use one of {', '.join(ROLES)}")
        p, f = meshprep.validate(m.name, m.positions, m.faces)
        fn = meshprep.face_normals(p, f)  # computed once: normals, areas and front tests use it
        if m.normals is None:
            n = meshprep.vertex_normals(p, f, fn)
        else:
            n = np.asarray(m.normals, dtype=np.float64)
            if n.shape != p.shape:
                raise ValueError(f"mesh {m.name!r}: normals must have shape {p.shape}, got {n.shape}")
            n = meshprep.normalize_or_zero(np.where(np.isfinite(n), n, 0.0))
        area = 0.5 * meshprep.row_norms(fn)
        if not np.any(area > 0):
            size = float(np.max(p.max(axis=0) - p.min(axis=0)))
            if size > 0 and size < _TINY:
                raise ValueError(f"mesh {m.name!r} is too small to bake: {size:.3g} units across, its triangle "
                                 "areas vanish in double precision; scale it up (and the scene with it)")
            raise ValueError(f"mesh {m.name!r} has zero surface area (all faces degenerate)")
        if m.role != "blocker" and meshprep.is_inside_out(p, f, fn):
            # Not flipped: a closed mesh facing inwards is a valid interior (a room).
            log.info(f"mesh {m.name!r} is closed with inward-facing normals: baked as an interior "
                     "(flip its normals if it should be lit from outside)")
        nz = int((~n.any(axis=1)).sum())
        if nz and m.role != "blocker":
            log.warning(f"mesh {m.name!r}: {nz} vertices have no normal (loose or on degenerate faces); "
                        "their transfer is zero")
        fn_l.append(fn[area > 0].astype(np.float32))
        eps_l.append(meshprep.mean_edge_length(p, f))
        pos_l.append(p)
        face_l.append(f[area > 0] + offset)
        blk_l.append(np.full(int((area > 0).sum()), m.role == "blocker"))
        nrm_l.append(n)
        alb_l.append(albedo_array(m.name, m.albedo, len(p), log))
        roles.append(m.role)
        offset += len(p)
        offsets.append(offset)
    positions = np.concatenate(pos_l)
    lo, hi = positions.min(axis=0), positions.max(axis=0)
    diag = float(np.linalg.norm(hi - lo)) or 1.0
    # Ray offset: a small fraction of the local edge length, floored well above float32
    # resolution of the scene so rays never re-hit their own surface, but far below any
    # plausible wall thickness so nothing leaks through thin geometry.
    eps = np.maximum(tolerances.RAY_OFFSET_EDGE * np.concatenate(eps_l), tolerances.RAY_OFFSET_SCENE * diag)
    floor = tolerances.RAY_OFFSET_SCENE * diag
    for i, m in enumerate(meshes):  # a mesh next to the scene's floor offset cannot shadow itself
        if m.role == "blocker":
            continue
        pm = pos_l[i]
        size = float(np.max(pm.max(axis=0) - pm.min(axis=0)))
        if size < _OFFSET_SIZES * floor:
            log.warning(f"mesh {m.name!r} is too small for the ray offsets of this scene: {size:.3g} units across, "
                        f"while rays start {floor:.3g} off the surface ({tolerances.RAY_OFFSET_SCENE:g} of the scene's "
                        f"{diag:.3g} diagonal); its own shadows are lost: bake it in a smaller scene or scale it up")
    return PreparedScene(names, roles, np.array(offsets), positions, np.concatenate(face_l),
                         np.concatenate(blk_l), np.concatenate(nrm_l), np.concatenate(alb_l), eps,
                         np.concatenate(fn_l))
