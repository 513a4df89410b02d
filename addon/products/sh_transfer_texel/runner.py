"""The texel bake from the scene (product ``sh_transfer_texel``): :class:`TexelRunner`.

The runner interface of :mod:`.modal` (``advance``, ``run_blocking``, ``cancel``, ``fraction``,
``status_text``, ``log``), built on :class:`.runner.BakeRunner`: the same role rules, extraction
and transfer settings (``scene.prt``), plus the texel settings (``core.texel.FIELDS``), the UV
map and where the images go. After extraction each receiver becomes a
:class:`core.texel.TexelTarget` (``docs/texels.md`` §11): per-corner UVs of the chosen UV map
(``loop_triangles`` → loops → ``uv_layers[name].uv``) and split normals (``corner_normals``)
turned into the world frame, in the triangles' world winding. Nothing in Blender changes before
:meth:`TexelRunner.finish`, which rotates each target's arrays into object space
(``core.texel.to_object_space``) and hands them to the writer (:mod:`.storage.texel_images`).
"""
from __future__ import annotations

import bpy
import numpy as np

from ....core import frames
from ....core import texel as core_texel
from ....core.jobs import Progress
from ....core.settings import validated
from ... import extract, runner
from ...storage import mesh_attributes
from .. import sh_transfer
from . import writer as texel_writer

KIND = "sh_transfer_texel"
TEXEL_KEYS = ("resolution", "height", "margin", "supersample", "conservative", "overlap", "packing", "ldprt")


def uv_map_of(obj, name: str = ""):
    """The UV map ``name`` of ``obj`` (empty: the render-active one); ``ValueError`` naming the
    object when it has none."""
    mesh = obj.data
    layers = getattr(mesh, "uv_layers", None)
    if layers is None or len(layers) == 0:
        raise ValueError(f"Object {obj.name!r} has no UV map: a texel bake needs a unique UV layout "
                         "(UV ▸ Unwrap, or Smart UV Project)")
    if name:
        uv = layers.get(name)
        if uv is None:
            raise ValueError(f"Object {obj.name!r} has no UV map {name!r} (it has: "
                             f"{', '.join(l.name for l in layers)})")
        return uv
    for layer in layers:
        if layer.active_render:
            return layer
    return layers.active or layers[0]


def corner_arrays(ev_mesh, uv_name: str, matrix_world, flip: bool):
    """``(uv (F, 3, 2), normals (F, 3, 3))`` per triangle corner of the evaluated mesh, normals in
    the world frame (inverse transpose, unit); corners reordered like ``ObjectInput.world_faces``."""
    tris = ev_mesh.loop_triangles
    F = len(tris)
    loops = np.empty(F * 3, dtype=np.int32)
    tris.foreach_get("loops", loops)
    layer = ev_mesh.uv_layers.get(uv_name)
    if layer is None:
        raise ValueError(f"the evaluated mesh lost UV map {uv_name!r} (a modifier removes it)")
    nl = len(ev_mesh.loops)
    uv_all = np.empty(nl * 2, dtype=np.float32)
    layer.uv.foreach_get("vector", uv_all)
    uv = uv_all.reshape(nl, 2)[loops].reshape(F, 3, 2).astype(np.float64)
    cn = np.empty(nl * 3, dtype=np.float32)
    ev_mesh.corner_normals.foreach_get("vector", cn)
    lin = np.asarray(matrix_world, dtype=np.float64)[:3, :3]
    n = cn.reshape(nl, 3)[loops].astype(np.float64) @ np.linalg.inv(lin)
    ln = np.linalg.norm(n, axis=1, keepdims=True)
    n = np.where(ln > 1e-20, n / np.maximum(ln, 1e-20), 0.0).reshape(F, 3, 3)
    if flip:
        uv, n = uv[:, [0, 2, 1]], n[:, [0, 2, 1]]
        # an inside-out closed mesh is baked from outside (extract): its normals flip too
    return np.ascontiguousarray(uv), np.ascontiguousarray(n)


def corner_tangents(ev_mesh, uv_name: str, matrix_world, flip: bool):
    """``(F, 3, 4)`` MikkTSpace tangents per triangle corner (``mesh.calc_tangents``), in the world
    frame as ``docs/texels.md`` §6 asks: xyz turned by the normal matrix and renormalised, w times
    the sign of ``det(matrix_world)``; corners reordered like ``ObjectInput.world_faces``."""
    try:
        ev_mesh.calc_tangents(uvmap=uv_name)
    except RuntimeError as ex:
        raise ValueError(f"cannot compute tangents for UV map {uv_name!r}: {ex}") from None
    tris = ev_mesh.loop_triangles
    F = len(tris)
    loops = np.empty(F * 3, dtype=np.int32)
    tris.foreach_get("loops", loops)
    nl = len(ev_mesh.loops)
    t = np.empty(nl * 3, dtype=np.float32)
    w = np.empty(nl, dtype=np.float32)
    ev_mesh.loops.foreach_get("tangent", t)
    ev_mesh.loops.foreach_get("bitangent_sign", w)
    lin = np.asarray(matrix_world, dtype=np.float64)[:3, :3]
    tw = t.reshape(nl, 3)[loops].astype(np.float64) @ np.linalg.inv(lin)
    ln = np.linalg.norm(tw, axis=1, keepdims=True)
    tw = np.where(ln > 1e-20, tw / np.maximum(ln, 1e-20), 0.0)
    out = np.concatenate([tw, (w[loops].astype(np.float64) * np.sign(np.linalg.det(lin)))[:, None]], axis=1)
    out = out.reshape(F, 3, 4)
    if flip:
        out = out[:, [0, 2, 1]]
    return np.ascontiguousarray(out)


class TexelRunner(runner.BakeRunner):
    """One texel bake of the receivers (``receivers``: names, None = the selection).

    settings : transfer settings (core spelling; default the scene's); texel : texel settings
    (``core.texel.FIELDS`` names: resolution, margin, ...); uv_map : the UV map baked (empty:
    each object's render-active one); storage : ``"packed"`` | ``"file"``; high : names of
    high-poly objects baked onto the one receiver ("Selected to Active": the receiver is the
    low-poly and leaves the scene; rays along ± its normal within ``cage`` world units find them).
    """

    def __init__(self, context, receivers=None, settings: dict | None = None, texel: dict | None = None,
                 uv_map: str = "", storage: str = "packed", log=None, high=(), cage: float | None = None):
        super().__init__(context, sh_transfer.PRODUCT, receivers=receivers, settings=settings, log=log)
        self.high = tuple(high or ())
        self.cage = None
        if self.high:
            self._check_high(bpy, cage)
        self.kind, self.writer = KIND, texel_writer.WRITER   # baked with the transfer's settings
        texel = dict(texel or {})
        unknown = sorted(set(texel) - set(TEXEL_KEYS))
        if unknown:
            raise ValueError(f"unknown texel setting(s): {', '.join(unknown)}")
        try:
            self.texel = validated(core_texel.TexelSettings(**texel))   # the one check
        except TypeError as ex:
            raise ValueError(str(ex)) from None
        self.texel_settings = {k: getattr(self.texel, k) for k in TEXEL_KEYS}
        self.storage = str(storage).lower()
        if self.storage not in ("packed", "file"):
            raise ValueError(f"texel storage must be 'packed' or 'file', got {storage!r}")
        if self.storage == "file":
            for name in self.receivers:  # before the bake: an unwritable folder never costs one
                problem = self.writer.file_problem(name)
                if problem:
                    raise ValueError(problem)
        self.uv_names = {}
        for name in self.receivers:
            self.uv_names[name] = uv_map_of(bpy.data.objects[name], uv_map).name
        self.uv_map = uv_map
        self._steps.close()
        self._steps = self._texel_steps(self.core_settings)   # validated once, by BakeRunner

    def _check_high(self, bpy, cage):
        if len(self.receivers) != 1:
            raise ValueError(f"Selected to Active bakes one low-poly object (the active one), got "
                             f"{len(self.receivers)}: {', '.join(self.receivers) or 'none'}")
        low = self.receivers[0]
        if low in self.high:
            raise ValueError(f"the low-poly {low!r} cannot be its own high-poly")
        if cage is None:
            raise ValueError("Selected to Active needs a cage distance (> 0, world units)")
        self.cage = core_texel.check_cage(cage)
        roles = {o.name: r for o, r in self._pairs}
        for h in self.high:
            obj = bpy.data.objects.get(h)
            if obj is None:
                raise ValueError(f"No high-poly object named {h!r}")
            if obj.type != "MESH":
                raise ValueError(f"high-poly {h!r} is not a mesh object ({obj.type.lower()})")
            if h not in roles:
                raise ValueError(f"high-poly {h!r} does not render in the view layer (or its PRT role is Ignore)")
            if roles[h] == "blocker":
                raise ValueError(f"high-poly {h!r} is a Blocker: a blocker only occludes, it cannot be baked from")

    def _texel_steps(self, core_settings):
        self.inputs = yield from runner.extract_steps(
            self.view_layer, self.log, self._pairs,
            need_reflector_albedo=core_settings.mode == "interreflected" or bool(self.high),
            interreflected=core_settings.mode == "interreflected")
        yield Progress(runner.EXTRACT_SHARE, "prepare", 0, 0.0)
        missing = [h for h in self.high if h not in {i.name for i in self.inputs}]
        if missing:
            raise ValueError(f"high-poly object(s) {', '.join(missing)} could not be read (see the warnings)")

        dg = extract._evaluated(self.view_layer)
        meshes = [i.mesh_input() for i in self.inputs]
        by_name = {m.name: m for m in meshes}
        if self.high:   # the low-poly leaves the scene: it would shadow its own high-poly
            meshes = [m for m in meshes if m.name not in self.receivers]
        targets = []
        for inp in self.inputs:
            if inp.role != "receiver":
                continue
            ev = bpy.data.objects[inp.name].evaluated_get(dg)
            uv, nrm = corner_arrays(ev.data, self.uv_names[inp.name], inp.matrix_world, inp.flip_winding)
            if len(uv) != len(inp.faces):
                raise ValueError(f"Object {inp.name!r} changed during the bake; bake again")
            tan = None
            if self.texel.ldprt:
                tan = corner_tangents(ev.data, self.uv_names[inp.name], inp.matrix_world, inp.flip_winding)
            targets.append(core_texel.TexelTarget(by_name[inp.name], uv, normals=nrm, tangents=tan, high=self.high,
                                                  cage=self.cage))
        try:
            self.bake = yield from runner.prepared_job(
                lambda: core_texel.TexelBake(meshes, targets, core_settings, self.texel, self.log))
            yield from runner.job_steps(self.bake)
        except ValueError as ex:
            if "overlap='first'" not in str(ex):
                raise
            raise ValueError(f"{ex} (Bake PRT Texels: Overlapping UVs ▸ First Face, the menu beside the "
                             "button; prt-bake --overlap first)") from None

    def status_text(self) -> str:
        return super().status_text().replace("PRT bake", "PRT texel bake", 1)

    def finish(self):
        """Write every target's images (call once, after the bake completed)."""

        if not self.done or self.bake.result is None:
            raise RuntimeError("the bake has not completed")
        res = self.bake.result
        plan = []
        for inp in self.inputs:
            if inp.role != "receiver":
                continue
            obj = bpy.data.objects.get(inp.name)
            if obj is None or obj.type != "MESH":
                self.log.warning(f"Object {inp.name!r} was removed during the bake; skipped")
                continue
            arrays = res.arrays.get(inp.name)
            if arrays is None:
                self.log.warning(f"No texel images computed for {inp.name!r}")
                continue
            plan.append((obj, inp, arrays))
        written = []
        for obj, inp, arrays in plan:
            R = frames.world_rotation(inp.matrix_world)
            local = core_texel.to_object_space(arrays, R)
            tstats = res.metadata.get("targets", {}).get(inp.name, {})
            entry = {
                "order": int(self.settings["order"]), "mode": str(self.settings["mode"]),
                "samples": int(self.settings["samples"]), "bounces": int(self.settings.get("bounces") or 0),
                "seed": int(self.settings.get("seed", 0)), "uv_map": self.uv_names[inp.name],
                "texel": dict(self.texel_settings), "vertex_count": inp.vertex_count,
                "high": list(self.high), "cage": self.cage,
                "topology_hash": mesh_attributes.topology_hash(inp.faces, inp.vertex_count),
                "texels": {k: v for k, v in tstats.items() if isinstance(v, (int, float, str))},
                "convention": res.metadata.get("convention"),
                # The bake's metadata with this object's own target only: every target's stats
                # in every object's sidecar made N objects write O(N²) JSON (10 ms an object at 100).
                "core": {**{k: v for k, v in res.metadata.items() if k not in ("source", "targets")},
                         "targets": {inp.name: tstats},
                         "source": {k: v for k, v in (res.metadata.get("source") or {}).items()
                                    if isinstance(v, (int, float, str, bool))}},
            }
            self.writer.write(obj, inp, local, entry, storage=self.storage,
                                      packing=self.texel.packing)
            written.append(obj.name)
        self.written = written
        return written
