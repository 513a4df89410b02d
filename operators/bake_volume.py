"""``prt.bake_volume``: bake a Light Probe Volume's PRT transfer matrices (product ``volume_sh``).

Thin, like ``prt.bake_transfer``: :class:`addon.modal.BakeModalMixin` drives
:class:`addon.volume_runner.VolumeRunner` (modal with a progress bar and Esc in the UI, blocking
in background/CLI or as ``execute``); the result is written by :meth:`finish` only after the
whole bake succeeded, in one undo step.
"""
import time

import bpy

from ..addon import modal
from ..addon.products.volume_sh import object as volume_object, runner as volume_runner
from . import common


class PRT_OT_bake_volume(modal.BakeModalMixin, bpy.types.Operator):
    """Bake relightable SH transfer matrices at the probes of a Light Probe Volume (every visible mesh is the scene the probes see; probe-lit objects are left out)"""

    bl_idname = "prt.bake_volume"
    bl_label = "Bake Probe Volume"
    bl_options = {"REGISTER", "UNDO"}

    volume: bpy.props.StringProperty(
        name="Volume", default="", options={"SKIP_SAVE"},
        description="Name of the Light Probe Volume object (empty: the active object)")

    @classmethod
    def poll(cls, context):
        if not common.poll_idle_object_mode(cls, context, "bake"):
            return False
        scene = getattr(context, "scene", None)
        if scene is None or not any(volume_object.is_volume(o) for o in scene.objects):
            cls.poll_message_set("Add a Light Probe Volume to bake (Add ▸ Light Probe ▸ Volume)")
            return False
        return True

    def _volume(self, context):
        if self.volume:
            obj = bpy.data.objects.get(self.volume)
            if obj is None:
                raise ValueError(f"No object named {self.volume!r}")
            return obj
        obj = context.object
        if obj is None:
            raise ValueError("Make a Light Probe Volume the active object (or name it)")
        return obj

    def make_runner(self, context):
        return volume_runner.VolumeRunner(context, self._volume(context))

    def finish(self, context, r):
        written = r.finish()
        common.report_log(self, r.log)
        res = r.bake.result
        dt = time.perf_counter() - r.t0
        m = res.metadata
        self.report({"INFO"}, f"Baked probe volume {written[0]}: {'×'.join(map(str, m['resolution']))} probes, "
                              f"{m['order'] ** 2}×{m['order_in'] ** 2} matrices, {m['probes_invalid']} invalid, "
                              f"in {dt:.1f} s ({r.storage})")
        return {"FINISHED"}
