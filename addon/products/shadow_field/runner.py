"""The shadow-field bake from the scene: :class:`ShadowFieldRunner` (the runner interface of
:mod:`addon.modal`). One :class:`core.shadow_field.ShadowFieldBake` per caster on its evaluated
mesh in **object space** (modifiers applied; the object's transform is what the preview and the
runtime read), one after the other on the job loop's pool; nothing in Blender changes before
:meth:`ShadowFieldRunner.finish`, which stores every field and marks the casters dynamic.
"""
from __future__ import annotations

import time

import bpy
import numpy as np

from ....core import shadow_field
from ....core.log import Log
from ....core.settings import validated
from ... import runner as bake_runner
from ...modal import StepsRunner
from . import writer as storage

KIND = "shadow_field"


def object_mesh(obj, depsgraph) -> tuple[np.ndarray, np.ndarray]:
    """``(positions (V, 3) float64, faces (F, 3) int64)`` of ``obj``'s evaluated mesh, object space."""
    eo = obj.evaluated_get(depsgraph)
    me = eo.to_mesh()
    try:
        me.calc_loop_triangles()
        v = np.empty(len(me.vertices) * 3, dtype=np.float64)
        me.vertices.foreach_get("co", v)
        f = np.empty(len(me.loop_triangles) * 3, dtype=np.int64)
        me.loop_triangles.foreach_get("vertices", f)
    finally:
        eo.to_mesh_clear()
    return v.reshape(-1, 3), f.reshape(-1, 3)


class ShadowFieldRunner(StepsRunner):
    LABEL = "PRT shadow-field bake"

    def __init__(self, context, casters, settings: dict | None = None, log=None, storage_mode: str = "packed"):
        self.t0 = time.perf_counter()
        self.log = log if log is not None else Log()
        names = []
        for c in casters:
            obj = bpy.data.objects.get(c) if isinstance(c, str) else c
            if obj is None:
                raise ValueError(f"No object named {c!r} to bake a shadow field for")
            if obj.type != "MESH":
                raise ValueError(f"{obj.name!r} is a {obj.type.lower()}, not a mesh: a shadow caster needs geometry")
            names.append(obj.name)
        if not names:
            raise ValueError("Select the moving objects to bake shadow fields for (or name them)")
        given = dict(settings or {})
        fields = {f.name for f in shadow_field.FIELDS}
        unknown = sorted(set(given) - fields)
        if unknown:
            raise ValueError(f"unknown {KIND} setting(s): {', '.join(unknown)}")
        # the one check of this bake (the job takes the validated settings as they are)
        self.core_settings = validated(
            shadow_field.ShadowFieldSettings(**{"workers": bake_runner._workers(), **given}))
        self.settings = {k: getattr(self.core_settings, k) for k in ("order", "shells", "pca", "resolution", "samples")}
        if storage_mode not in ("packed", "file"):
            raise ValueError(f"shadow-field storage must be 'packed' or 'file', got {storage_mode!r}")
        self.storage = storage_mode
        if storage_mode == "file":
            for n in names:
                problem = storage.file_problem(n)
                if problem:
                    raise ValueError(problem)
        self.casters = names
        self.depsgraph = context.evaluated_depsgraph_get()
        self.jobs = []
        self.current = None
        self._steps = self._all_steps()
        self.progress = None
        self.done = False
        self.cancelled = False
        self.written = []

    def _all_steps(self):
        n = len(self.casters)
        for i, name in enumerate(self.casters):
            obj = bpy.data.objects.get(name)
            if obj is None:
                raise ValueError(f"The caster {name!r} was removed during the bake; nothing written")
            v, f = object_mesh(obj, self.depsgraph)
            if len(f) == 0:
                raise ValueError(f"{name!r} has no faces: a shadow caster needs geometry")
            self.current = job = shadow_field.ShadowFieldBake(v, f, self.core_settings, self.log, name=name)
            self.jobs.append(job)
            inner = job.steps()
            try:
                for p in inner:
                    last = i == n - 1 and p.stage == "done"
                    stage = "done" if last else f"{name}: {'field' if p.stage == 'done' else p.stage}"
                    yield p._replace(fraction=(i + p.fraction) / n, stage=stage)
            finally:
                inner.close()

    def cancel(self):
        """Abandon the bake between chunks; nothing is written."""
        if self.done and self.written:
            return
        self.cancelled = True
        if self.current is not None:
            self.current.cancel()
        self._steps.close()

    def finish(self) -> list[str]:
        """Store every caster's field and mark the casters dynamic (call once, after the bake)."""
        if not self.done or len(self.jobs) != len(self.casters) or any(j.result is None for j in self.jobs):
            raise RuntimeError("the bake has not completed")
        for name, job in zip(self.casters, self.jobs):
            obj = bpy.data.objects.get(name)
            if obj is None:
                raise ValueError(f"The caster {name!r} was removed during the bake; nothing written")
        for name, job in zip(self.casters, self.jobs):
            obj = bpy.data.objects[name]
            try:
                storage.write(obj, job.result, self.settings, self.storage)
            except OSError as ex:  # a full disk, a read-only folder: one line, the earlier field kept
                raise ValueError(f"could not store the shadow field of {name!r}: {ex}") from None
            obj.prt_shadow_caster = True
            self.written.append(name)
        return self.written
