"""``prt.bake_transfer``: bake SH transfer for the receivers of the view layer.

Thin: :class:`addon.modal.BakeModalMixin` drives :class:`addon.products.ldprt.runner.TransferRunner` (modal with
a progress bar and Esc in the UI, blocking in background/CLI or as ``execute``); this operator
only makes the runner and writes its result. Data is written only after the whole bake
succeeded, in one undo step.
"""
import json
import time

import bpy

from ..addon import modal, runner
from ..core import ldprt as core_ldprt
from ..addon.products.ldprt.runner import TransferRunner
from . import common


class PRT_OT_bake_transfer(modal.BakeModalMixin, bpy.types.Operator):
    """Bake per-vertex SH transfer (PRT) for the selected meshes (receivers); every other visible mesh occludes"""

    bl_idname = "prt.bake_transfer"
    bl_label = "Bake PRT Transfer"
    bl_options = {"REGISTER", "UNDO"}

    objects: bpy.props.StringProperty(
        name="Objects", default="", options={"SKIP_SAVE"},
        description="Comma-separated receiver names (empty: selected meshes and Receiver roles)")
    ldprt_lobes: bpy.props.IntProperty(
        name="LDPRT Lobes", default=0, soft_min=0, soft_max=core_ldprt.MAX_LOBES,   # no hard limits: 5 is an error
        description="Also fit this many LDPRT lobes (zonal harmonics whose axes follow deformation) "
                    "to the fresh transfer; 0 = off")

    @classmethod
    def poll(cls, context):
        # Cheap and independent of the selection: a script may name the receivers
        # (``objects="A,B"``) with nothing selected, and a poll cannot see that property.
        # Nothing to bake is reported by execute() (``extract.plan``), with the reason.
        if not common.poll_idle_object_mode(cls, context, "bake"):
            return False
        if getattr(context, "view_layer", None) is None:
            cls.poll_message_set("No view layer in this context")
            return False
        return True

    def _receivers(self):
        names = [n.strip() for n in self.objects.split(",") if n.strip()]
        return names or None

    def make_runner(self, context):
        r = TransferRunner(context, receivers=self._receivers(), ldprt_lobes=self.ldprt_lobes)
        # Adjust Last Operation re-runs the operator on the state before it (undo + execute): a
        # field that does not change the traced transfer (LDPRT Lobes) must not trace it again.
        prev = runner.last_finished(r.trace_key()) if getattr(self.options, "is_repeat", False) else None
        if prev is not None:
            r.reuse_trace(prev)
            r.log.info("Adjust Last Operation: the transfer did not change, the previous run's rays were "
                       "reused")
        return r

    def finish(self, context, r):
        written = r.finish()
        common.report_log(self, r.log)
        if not written:
            self.report({"ERROR"}, "PRT bake finished but no object could be written")
            return {"CANCELLED"}
        dt = time.perf_counter() - r.t0
        n = getattr(self, "ldprt_lobes", 0)   # (test stand-ins drive finish() without the property)
        lobes = f" + {n} LDPRT lobe(s)" if n else ""
        runner.remember_finished(r)
        rep = bake_report(r, written, dt)
        prog = getattr(getattr(context, "window_manager", None), "prt_progress", None)
        if prog is not None:
            prog.report = json.dumps(rep)
        self.report({"INFO"}, f"Baked PRT transfer (order {r.settings['order']}){lobes} on "
                              f"{len(written)} object(s) ({rep['names']}) in {dt:.1f} s: "
                              f"{rep['vertices']:,} vertices, {rep['rays_per_s'] / 1e6:.1f} M rays/s "
                              f"({rep['backend']})")
        for w in rep["warnings"]:
            self.report({"WARNING"}, w)
        return {"FINISHED"}


SLOW_BACKEND = ("Traced with the slow NumPy ray tracer (embreex is not available here): install the "
                "PRT Baker zip made for this platform for about 10× faster bakes")


def bake_report(r, written, seconds: float) -> dict:
    """What the panels show about a finished bake (``window_manager.prt_progress.report``)."""
    meta = getattr(getattr(r.bake, "result", None), "metadata", None) or {}
    rays = int(meta.get("rays") or 0)
    backend = str(meta.get("ray_backend") or "?")
    vertices = sum(int(getattr(i, "vertex_count", 0)) for i in getattr(r, "inputs", ())
                   if getattr(i, "role", "receiver") == "receiver" and getattr(i, "name", None) in written)
    return {"objects": len(written), "names": common.summarize(written), "vertices": vertices,
            "seconds": round(seconds, 3), "rays": rays, "rays_per_s": rays / seconds if seconds > 0 else 0.0,
            "backend": {"embree": "Embree", "numpy": "NumPy"}.get(backend, backend),
            "order": int(r.settings.get("order", 0)), "mode": str(r.settings.get("mode", "")),
            "warnings": [SLOW_BACKEND] if backend == "numpy" else []}
