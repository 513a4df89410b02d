"""The probe-volume bake from the scene: :class:`VolumeRunner` (the runner interface of
:mod:`.modal`: ``advance``, ``run_blocking``, ``cancel``, ``fraction``, ``status_text``, ``log``,
a :class:`addon.runner.BakeRunner`).

Construction does the cheap checks (``ValueError`` with the reason: not a Light Probe Volume,
a rotated box, bad settings, no geometry); the steps then extract every mesh that renders
(:func:`.extract.gather_steps`, Blender's render rules, instances as occluders) — except the
objects lit by probes (``object.prt_probe.mode``): they move, so they are no part of the static
scene the probes see — and run :class:`core.volume.VolumeBake` (surfaces' transfer, probes,
virtual offsets). Nothing in Blender changes before :meth:`VolumeRunner.finish`, which hands the
result to the product's writer (:mod:`.storage.volume_images`) in one go.
"""
from __future__ import annotations

import bpy

from ....core import volume as core_volume
from ....core.jobs import Progress
from ....core.settings import validated
from ... import extract, runner, settings_props
from . import object as volume_object
from . import probe_lit
from . import writer as volume_writer

KIND = "volume_sh"


def settings_from_object(obj, **overrides) -> dict:
    """Core settings (``core.volume.FIELDS`` spelling) from ``obj.prt_volume``, with keyword
    overrides (None = keep)."""
    fields = core_volume.FIELDS
    s = settings_props.values(obj.prt_volume, fields)
    s.update({k: v for k, v in overrides.items() if v is not None})
    return s


def probe_lit_objects(view_layer) -> list:
    """Objects of the view layer that a probe volume lights (left out of every static bake)."""
    return [o for o in view_layer.objects
            if getattr(getattr(o, "prt_probe", None), "mode", "NONE") != "NONE"]


class VolumeRunner(runner.BakeRunner):
    """One volume bake of Light Probe Volume ``volume`` (an object or its name).

    settings : core settings (default: the object's ``prt_volume``); exclude : names of
    further objects left out of the scene (besides the probe-lit ones); storage :
    ``"packed"`` | ``"file"`` (default: the object's choice); surface_transfer : optional
    ``{mesh name: (V, n², 3)}`` world-frame transfer of the same meshes to reuse, or a callable
    ``(extracted inputs) -> that dict or None`` asked once the scene is extracted.

    The shared :class:`addon.runner.BakeRunner`'s start (:meth:`_begin`), settings check
    (:meth:`_checked`), extraction (:func:`addon.runner.extract_steps`), driving and cancel;
    its own target (the volume object), scene (everything but the probe-lit objects) and write.
    """

    LABEL = "PRT volume bake"

    def __init__(self, context, volume, settings: dict | None = None, log=None, storage: str | None = None,
                 exclude=(), surface_transfer: dict | None = None):
        self._begin(context, log, KIND, volume_writer.WRITER)
        obj = bpy.data.objects.get(volume) if isinstance(volume, str) else volume
        if obj is None:
            raise ValueError(f"No such object: {volume!r} (the volume must be a Light Probe Volume)")
        why = volume_object.not_volume_reason(obj)
        if why:
            raise ValueError(f"Cannot bake a probe volume: {why}")
        self.volume = obj
        self.volume_name = obj.name
        self.view_layer.update()  # matrix_world after edits made since the last evaluation
        bounds, res = volume_object.grid(obj)
        given = dict(settings) if settings is not None else settings_from_object(obj)
        self._checked(given, core_volume.FIELDS, lambda s: validated(core_volume.VolumeSettings(
            bounds=bounds, resolution=res, **{"workers": runner._workers(), **s})))
        core_settings = self.core_settings
        self.storage = (storage or obj.prt_volume.storage).lower()
        if self.storage not in ("packed", "file"):
            raise ValueError(f"volume storage must be 'packed' or 'file', got {storage!r}")
        if self.storage == "file":  # before the bake: an unwritable folder never costs one
            problem = self.writer.file_problem(obj.name)
            if problem:
                raise ValueError(problem)
        self.surface_transfer = surface_transfer
        skip = {o.name for o in probe_lit_objects(self.view_layer)} | set(exclude)
        vis = extract.render_visible_set(self.view_layer)
        self._pairs = [(o, r) for o, r in extract.resolve_roles(self.view_layer, set(), vis) if o.name not in skip]
        self.excluded = sorted(skip)
        self._skip = skip
        if not self._pairs and not self._instances_possible(vis):
            raise ValueError("Nothing for the probes to see: no mesh renders in the view layer "
                             "(a volume needs the scene's geometry around it)")
        self._steps = self._all_steps(core_settings)

    def _instances_possible(self, vis) -> bool:
        return any(((o.type in extract.OCCLUDER_TYPES and o.type != "MESH") or o.is_instancer)
                   and o.as_pointer() in vis and o.name not in self._skip for o in self.view_layer.objects)

    def _all_steps(self, core_settings):
        inputs = yield from runner.extract_steps(self.view_layer, self.log, self._pairs,
                                                 need_reflector_albedo=core_settings.bounces > 0,
                                                 interreflected=core_settings.bounces > 1)
        self.inputs = [i for i in inputs if i.name not in self._skip]
        if not self.inputs:
            raise ValueError("Nothing for the probes to see: no geometry renders in the view layer")
        meshes = [i.mesh_input() for i in self.inputs]
        given = self.surface_transfer
        if callable(given):  # decided on the extracted scene (e.g. the CLI's reuse of a surface bake)
            given = given(self.inputs)
        self.bake = yield from runner.prepared_job(lambda: core_volume.VolumeBake(
            meshes, core_settings, self.log, name=self.volume_name, surface_transfer=given))
        yield from runner.job_steps(self.bake)

    # ---- driving (step / advance / fraction / status_text) and cancel: runner.BakeRunner's
    def finish(self):
        """Write the volume (call once, after the bake completed). Returns ``[volume name]``."""
        if not self.done or self.bake.result is None:
            raise RuntimeError("the bake has not completed")
        obj = bpy.data.objects.get(self.volume_name)
        if obj is None or not volume_object.is_volume(obj):
            raise ValueError(f"The volume object {self.volume_name!r} was removed during the bake; nothing written")
        res = self.bake.result
        if list(volume_object.grid(obj)[1]) != list(res.metadata["resolution"]):
            raise ValueError(f"The volume {obj.name!r} changed during the bake; nothing written (bake again)")
        entry = {"settings": {k: v for k, v in self.settings.items() if k not in ("workers", "chunk_rays")},
                 "excluded": self.excluded, "core": res.metadata}
        self.writer.write(obj, None, res.arrays[res.name], entry, storage=self.storage)
        self.written = [obj.name]
        probe_lit.volume_changed(obj)
        return self.written
