"""``prt.fit_ldprt``: fit LDPRT lobes to the existing transfer bake of objects (``addon/ldprt.py``).

Modal with Esc in the UI, blocking in background (:class:`addon.modal.BakeModalMixin`); the
lobes are written only after the fit of every object succeeded, in one undo step. An object
whose preview showed the transfer gets its preview rebuilt with the LDPRT group.
"""
import time

import bpy

from ..addon.products.ldprt import fit as ldprt
from ..addon import modal, products, scene_state
from ..core import ldprt as core_ldprt
from . import common
from ..addon import handlers
from ..addon.preview import objects as preview


class PRT_OT_fit_ldprt(modal.BakeModalMixin, bpy.types.Operator):
    """Fit LDPRT lobes (zonal harmonics whose axes follow deformation) to the PRT transfer bake of the selected objects"""

    bl_idname = "prt.fit_ldprt"
    bl_label = "Fit LDPRT Lobes"
    bl_options = {"REGISTER", "UNDO"}

    lobes: bpy.props.IntProperty(
        name="LDPRT Lobes", default=core_ldprt.FIELDS[0].default, soft_min=1, soft_max=core_ldprt.MAX_LOBES,
        description="Zonal-harmonic lobes per vertex (order 4: 3 lobes are nearly exact and still fit "
                    "EEVEE's attribute budget)")
    scope: bpy.props.EnumProperty(name="Objects", items=common.SCOPE_ITEMS, default="AUTO")
    objects: bpy.props.StringProperty(
        name="Objects", default="", options={"SKIP_SAVE"},
        description="Comma-separated object names (empty: the scope)")

    @classmethod
    def poll(cls, context):
        if not common.poll_idle_object_mode(cls, context, "fit LDPRT lobes"):
            return False
        if context.scene is None or not scene_state.has_bake(context.scene, "sh_transfer"):
            cls.poll_message_set("No object in the scene has a PRT transfer bake to fit")
            return False
        return True

    def _targets(self, context):
        names = [n.strip() for n in self.objects.split(",") if n.strip()]
        if names:
            missing = [n for n in names if n not in bpy.data.objects]
            if missing:
                raise ValueError("no object named " + ", ".join(repr(n) for n in missing))
            return [bpy.data.objects[n] for n in names]
        return common.targets(context, self.scope, lambda o: products.is_baked(o, "sh_transfer"))

    def make_runner(self, context):
        return ldprt.FitRunner(self._targets(context), self.lobes)

    def finish(self, context, r):
        written = r.finish()
        common.report_log(self, r.log)
        if not written:
            self.report({"ERROR"}, "The LDPRT fit finished but no object could be written")
            return {"CANCELLED"}
        for name in written:
            obj = bpy.data.objects[name]
            pv = getattr(obj, "prt_preview", None)
            if pv is not None and pv.active:
                preview.setup(obj, context.scene)
        handlers.reset()
        dt = time.perf_counter() - r.t0
        self.report({"INFO"}, f"Fitted {self.lobes} LDPRT lobe(s) on {len(written)} object(s) in {dt:.1f} s: "
                              f"{', '.join(written)}")
        return {"FINISHED"}
