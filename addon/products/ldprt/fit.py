"""LDPRT in Blender: fit lobes to a transfer bake and store them in tangent space.

Two ways in, one way out:

- ``prt.fit_ldprt`` (:class:`FitRunner`): fits the stored (object-space) transfer of baked
  objects; the transfer must be up to date, i.e. the mesh in the pose it was baked in;
- ``prt.bake_transfer`` with *LDPRT lobes* > 0 and ``prt-bake --ldprt K`` (``addon/runner.py``):
  the fresh world-frame transfer of the bake is fitted before anything is written.

Both end in :func:`prepare` (UV map and tangent frames of every object, before any write; a
failure removes the UV maps it generated and raises ``ValueError``) and :func:`commit`
(encode in tangent space, normal-lobe fallback where the frame degenerates, write through
:data:`addon.storage.ldprt.WRITER`). Everything happens inside one operator call: one undo step.

Frames (:func:`mesh_frames`): MikkTSpace tangents of the render UV map on the *evaluated* mesh
(``Mesh.calc_tangents``, the same tangents EEVEE's Normal Map node uses), corner normals, one
frame per vertex (``core.tangents.vertex_frames``).
"""
from __future__ import annotations

import dataclasses
import time
import types

import bmesh
import bpy
import numpy as np

from ....core import frames, sh, tangents, transfer
from ....core import ldprt as core_ldprt
from ....core.jobs import Progress
from ....core.log import Log
from ....core.settings import validated
from ....core.version import VERSION
from ... import extract
from ...modal import StepsRunner
from ...runner import _workers as w
from ...storage import metadata
from ..sh_transfer import writer as transfer_writer
from . import writer as storage

WRITER = storage.WRITER


def _transfer_writer():
    return transfer_writer.WRITER


def _workers() -> int:
    return w()


# ---------------------------------------------------------------- UV map and frames
def _polygon_arrays(mesh):
    P = len(mesh.polygons)
    totals = np.empty(P, np.int32)
    mesh.polygons.foreach_get("loop_total", totals)
    normals = np.empty(P * 3, np.float32)
    mesh.polygons.foreach_get("normal", normals)
    return totals, normals.reshape(P, 3)


def generate_uv(mesh):
    """Add the generated box-projection UV map :data:`storage.UV_NAME` to ``mesh``."""
    if mesh.library is not None:
        raise ValueError(f"mesh {mesh.name!r} is linked from a library: cannot add a UV map for LDPRT")
    uv = mesh.uv_layers.new(name=storage.UV_NAME, do_init=False)
    if uv is None:
        raise ValueError(f"mesh {mesh.name!r} cannot take another UV map (Blender allows 8)")
    totals, fnormals = _polygon_arrays(mesh)
    cv = extract.read_corner_verts(mesh)
    cf = np.repeat(np.arange(len(totals)), totals)
    values = tangents.box_uv(extract.read_positions(mesh), cv, cf, fnormals)
    uv = mesh.uv_layers[storage.UV_NAME]   # the RNA pointer may move when a layer is added
    uv.data.foreach_set("uv", np.ascontiguousarray(values).reshape(-1))
    uv.active_render = True
    mesh.update()
    return uv


def mesh_frames(mesh, uv_name: str) -> tangents.Frames:
    """Per-vertex tangent frames of ``mesh`` for UV map ``uv_name`` (``mesh`` is modified:
    tangents computed, n-gons triangulated; pass a temporary copy such as ``to_mesh()``)."""
    if mesh.uv_layers.get(uv_name) is None:
        raise ValueError(f"the evaluated mesh has no UV map {uv_name!r} (a modifier drops it?)")
    totals, _ = _polygon_arrays(mesh)
    if len(totals) and totals.max() > 4:           # calc_tangents takes triangles and quads only

        bm = bmesh.new()
        bm.from_mesh(mesh)
        bmesh.ops.triangulate(bm, faces=[f for f in bm.faces if len(f.verts) > 4])
        bm.to_mesh(mesh)
        bm.free()
    V, C = len(mesh.vertices), len(mesh.loops)
    fallback = extract.read_vertex_normals(mesh)
    if C == 0:
        return tangents.vertex_frames(V, np.zeros(0, np.int64), np.zeros((0, 3)), np.zeros((0, 3)),
                                      np.zeros(0), fallback)
    try:
        mesh.calc_tangents(uvmap=uv_name)
    except RuntimeError as ex:
        raise ValueError(f"Blender cannot compute tangents for UV map {uv_name!r}: {ex}") from None
    cv = np.empty(C, np.int32)
    mesh.loops.foreach_get("vertex_index", cv)
    cn = np.empty(C * 3, np.float32)
    mesh.loops.foreach_get("normal", cn)
    ct = np.empty(C * 3, np.float32)
    mesh.loops.foreach_get("tangent", ct)
    cs = np.empty(C, np.float32)
    mesh.loops.foreach_get("bitangent_sign", cs)
    mesh.free_tangents()
    uv = np.empty(C * 2, np.float32)
    mesh.uv_layers[uv_name].data.foreach_get("uv", uv)
    totals, _ = _polygon_arrays(mesh)
    valid = tangents.uv_valid_corners(uv.reshape(C, 2), totals)
    return tangents.vertex_frames(V, cv, cn.reshape(C, 3), ct.reshape(C, 3), cs, fallback, valid)


def evaluated_frames(obj, depsgraph, uv_name: str) -> tangents.Frames:
    ev = obj.evaluated_get(depsgraph)
    me = ev.to_mesh()
    try:
        return mesh_frames(me, uv_name)
    finally:
        ev.to_mesh_clear()


# ---------------------------------------------------------------- inputs
@dataclasses.dataclass
class FitInput:
    """One object to fit: its transfer (frame ``R``: world rotation of that frame, identity for
    object space) and what the writer needs (``inp``: vertex_count, topology_hash,
    store_on_mesh, local_positions, faces)."""

    name: str
    transfer: np.ndarray
    inp: object
    R: np.ndarray

    def object_transfer(self) -> np.ndarray:
        """The transfer in the object's frame (what the normal fallback refits)."""
        if frames.is_identity(self.R):
            return np.asarray(self.transfer)
        return transfer.to_object_space({"transfer": self.transfer}, self.R)["transfer"]


def stored_transfer_input(obj, depsgraph=None) -> FitInput:
    """A :class:`FitInput` from ``obj``'s stored transfer bake; ``ValueError`` (with what to do)
    when there is none of its own, it is stale, or its order is 1."""
    tw = _transfer_writer()
    if getattr(obj, "type", None) != "MESH":
        raise ValueError(f"{obj.name!r} is not a mesh")
    if not tw.is_baked(obj):
        why = tw.not_owned_reason(obj) or "bake the PRT transfer first"
        raise ValueError(f"{obj.name!r} has no PRT transfer bake of its own to fit LDPRT to ({why})")
    meta = tw.metadata(obj)
    reason = tw.stale_reason(obj, meta, depsgraph)
    if reason:
        raise ValueError(f"{obj.name!r}: the transfer bake is stale ({reason}); bake it again, or put "
                         "the mesh back in the pose it was baked in, before fitting LDPRT")
    order = tw.order(obj)
    if order is None or order < 2:
        raise ValueError(f"{obj.name!r}: LDPRT needs a transfer of order >= 2 (this one is order {order}: "
                         "order 1 has no direction to fit a lobe axis to)")
    t = tw.read(obj)
    ev = obj.evaluated_get(depsgraph or bpy.context.evaluated_depsgraph_get()).data
    inp = types.SimpleNamespace(
        name=obj.name, vertex_count=int(meta["vertex_count"]), topology_hash=str(meta.get("topology_hash")),
        store_on_mesh=meta.get("storage") == "mesh", local_positions=extract.read_positions(ev),
        faces=extract.read_triangles(ev))
    if len(t) != inp.vertex_count:
        raise ValueError(f"{obj.name!r}: the stored transfer has {len(t)} rows for {inp.vertex_count} vertices")
    return FitInput(obj.name, t, inp, np.eye(3))


def check_lobes(lobes, iterations=None) -> core_ldprt.Settings:
    """The one check of the fit settings (``core.ldprt.Settings.validate``)."""
    kw = {"lobes": lobes, "workers": _workers()}
    if iterations is not None:
        kw["iterations"] = iterations
    try:
        return validated(core_ldprt.Settings(**kw))   # the FitJob takes it as it is
    except ValueError as ex:
        raise ValueError(f"LDPRT {ex}") from None


# ---------------------------------------------------------------- prepare / commit
@dataclasses.dataclass
class Prepared:
    obj: object
    fit: FitInput
    uv_name: str
    uv_generated: bool
    frames: tangents.Frames


def prepare(fits, log) -> list[Prepared]:
    """UV maps and tangent frames for every object of ``fits`` (before anything else is
    written). Adds the generated UV map where a mesh has none; on any failure removes the UV
    maps it added and raises ``ValueError``."""
    added = []
    try:
        plan = []
        for f in fits:
            obj = bpy.data.objects.get(f.name)
            if obj is None or obj.type != "MESH":
                raise ValueError(f"object {f.name!r} was removed")
            uv = storage.render_uv_name(obj.data)
            generated = False
            if uv is None:
                generate_uv(obj.data)
                added.append(obj.data)
                uv, generated = storage.UV_NAME, True
                log.info(f"{obj.name}: no UV map: generated {storage.UV_NAME!r} (box projection) for the "
                         "LDPRT tangent frames")
            plan.append((obj, f, uv, generated))
        if added:
            bpy.context.view_layer.update()
        depsgraph = bpy.context.evaluated_depsgraph_get()
        out = []
        for obj, f, uv, generated in plan:
            frames = evaluated_frames(obj, depsgraph, uv)
            if len(frames) != f.inp.vertex_count:
                raise ValueError(f"{obj.name!r}: the evaluated mesh has {len(frames)} vertices, the bake "
                                 f"{f.inp.vertex_count}")
            out.append(Prepared(obj, f, uv, generated, frames))
        return out
    except Exception:
        for mesh in added:
            storage.remove_generated_uv(mesh)
        raise


def _summary(error):
    return core_ldprt.summary(error)


def commit(prepared, result, settings, log) -> list[str]:
    """Write every prepared object's lobes (``result``: a ``core.ldprt.FitJob`` result keyed by
    object name, in each fit's frame). Returns the names written."""
    written = []
    for p in prepared:
        arrays = result.arrays[p.fit.name]
        local = core_ldprt.to_object_space(arrays, p.fit.R)
        axes, zh, err = local["axes"], local["zh"], local["error"]
        fr = p.frames
        n_deg, n_seam = int(fr.degenerate.sum()), int(fr.seam.sum())
        if n_deg:
            axes, zh, err = tangents.normal_fallback(p.fit.object_transfer(), axes, zh, err, fr, fr.degenerate)
            log.warning(f"{p.obj.name}: {n_deg} of {len(fr)} vertices have no usable tangent frame "
                        f"(degenerate UV map {p.uv_name!r}): their LDPRT lobe lies on the normal")
        if n_seam:
            log.info(f"{p.obj.name}: {n_seam} vertices lie on UV seams or sharp edges: the lobe axes "
                     "of the faces there are approximate")
        axes_ts = tangents.encode(axes, fr).astype(np.float32)
        tmeta = metadata.read(p.obj, "sh_transfer") or {}
        entry = {
            "order": int(zh.shape[2]), "lobes": int(zh.shape[1]), "iterations": int(settings.iterations),
            "ldprt": core_ldprt.FORMULA, "sign_rule": core_ldprt.SIGN_RULE,
            "error_summary": _summary(err), "uv_map": p.uv_name, "uv_generated": bool(p.uv_generated),
            "fallback_vertices": n_deg, "seam_vertices": n_seam,
            "source": {"kind": "sh_transfer", **{k: tmeta.get(k) for k in
                                                 ("date", "order", "mode", "samples", "bounces", "seed")}},
            "convention": sh.convention(), "prt_baker_version": VERSION,
        }
        WRITER.write(p.obj, p.fit.inp, {"axes_ts": axes_ts, "zh": zh, "error": err}, entry)
        s = entry["error_summary"]
        log.info(f"{p.obj.name}: LDPRT {entry['lobes']} lobe(s), order {entry['order']}: fit error mean "
                 f"{100 * s['mean']:.2f} %, p95 {100 * s['p95']:.2f} %, max {100 * s['max']:.2f} %")
        written.append(p.obj.name)
    return written


# ---------------------------------------------------------------- the fit jobs
class FitsByOrder:
    """One ``core.ldprt.FitJob`` per transfer order (a FitJob takes one order), run one after
    the other; ``result.arrays`` holds every object's arrays once all have finished."""

    def __init__(self, fits, settings):
        by_order: dict = {}
        for f in fits:
            by_order.setdefault(int(np.asarray(f.transfer).shape[1]), []).append(f)
        # faces: the fit makes the lobes coherent over each mesh (core.ldprt_coherent)
        self.jobs = [core_ldprt.FitJob({f.name: f.transfer for f in group}, settings,
                                       source={"kind": "sh_transfer"},
                                       faces={f.name: getattr(f.inp, "faces", None) for f in group})
                     for _n2, group in sorted(by_order.items())]
        self.costs = [job.total_cost() for job in self.jobs]
        self.result = None
        self._cancelled = False

    def cancel(self):
        self._cancelled = True
        for job in self.jobs:
            job.cancel()

    def steps(self):
        total = max(sum(self.costs), 1e-12)
        done = 0.0
        for job, cost in zip(self.jobs, self.costs):
            inner = job.steps()
            try:
                for p in inner:
                    if self._cancelled:
                        return
                    if p.stage == "done":
                        break
                    yield p._replace(fraction=(done + cost * p.fraction) / total)
            finally:
                inner.close()
            if job.result is None:
                return
            done += cost
        arrays = {}
        for job in self.jobs:
            arrays.update(job.result.arrays)
        self.result = types.SimpleNamespace(arrays=arrays, metadata=self.jobs[0].result.metadata)
        yield Progress(1.0, "done", 0, 0.0)


# ---------------------------------------------------------------- the runner (prt.fit_ldprt)
class FitRunner(StepsRunner):
    """Fit LDPRT lobes to the stored transfer of ``objects`` (the runner protocol of
    :mod:`addon.modal`). Construction raises ``ValueError`` on bad input (nothing written)."""

    LABEL = "LDPRT fit"

    def __init__(self, objects, lobes: int, iterations: int | None = None, log=None):
        self.t0 = time.perf_counter()
        self.log = log if log is not None else Log()
        self.settings = check_lobes(lobes, iterations)
        depsgraph = bpy.context.evaluated_depsgraph_get()
        self.fits = [stored_transfer_input(o, depsgraph) for o in objects]
        if not self.fits:
            raise ValueError("no object to fit LDPRT to (select objects with a PRT transfer bake)")
        self.job = FitsByOrder(self.fits, self.settings)
        self._steps = self.job.steps()
        self.progress = None
        self.done = False
        self.cancelled = False
        self.written = []

    def status_text(self) -> str:
        p = self.progress
        return "LDPRT fit: starting" if p is None else f"LDPRT fit {100 * p.fraction:5.1f}%"

    def cancel(self):
        self.cancelled = True
        self.job.cancel()
        self._steps.close()

    def finish(self):
        if not self.done or self.job.result is None:
            raise RuntimeError("the LDPRT fit has not completed")
        prepared = prepare(self.fits, self.log)
        self.written = commit(prepared, self.job.result, self.settings, self.log)
        return self.written


# ---------------------------------------------------------------- inside a bake (addon/runner.py)
def bake_fit_inputs(inputs, result) -> list[FitInput]:
    """:class:`FitInput` s of a finished transfer bake's receivers (world-frame transfer)."""
    out = []
    arrays = result.array("transfer")
    for inp in inputs:
        if inp.role != "receiver" or inp.name not in arrays:
            continue
        t = arrays[inp.name]
        R = frames.world_rotation(inp.matrix_world)
        out.append(FitInput(inp.name, t, inp, R))
    return out


def fit_steps(fits, settings):
    """The FitJob of a bake's receivers and its steps (``Progress``)."""
    job = FitsByOrder(fits, settings)
    return job, job.steps()


__all__ = ["FitRunner", "prepare", "commit", "mesh_frames", "evaluated_frames", "generate_uv",
           "stored_transfer_input", "check_lobes", "bake_fit_inputs", "fit_steps", "Progress"]
