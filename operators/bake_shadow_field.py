"""``prt.bake_shadow_field``: bake the shadow field of moving objects (product ``shadow_field``).

Thin, like ``prt.bake_volume``: :class:`addon.modal.BakeModalMixin` drives
:class:`addon.products.shadow_field.runner.ShadowFieldRunner` (modal with a progress bar and Esc
in the UI, blocking in background/CLI); the fields are stored by :meth:`finish` only after every
caster's bake succeeded, in one undo step. The casters become dynamic (left out of the static
bakes of the other objects).
"""
import time

import bpy

from ..addon import modal, settings_props
from ..addon.products.shadow_field import preview as sf_preview
from ..addon.products.shadow_field import runner as sf_runner
from ..core import shadow_field as core_sf
from . import common


class PRT_OT_bake_shadow_field(modal.BakeModalMixin, bpy.types.Operator):
    """Bake the shadow field of the selected moving objects: how they darken the baked scene wherever they move (they leave the static bakes of the other objects)"""

    bl_idname = "prt.bake_shadow_field"
    bl_label = "Bake Shadow Field"
    bl_options = {"REGISTER", "UNDO"}

    objects: bpy.props.StringProperty(
        name="Casters", default="", options={"SKIP_SAVE"},
        description="Comma-separated names of the caster objects (empty: the selected meshes)")
    storage: bpy.props.EnumProperty(name="Storage", default="PACKED",
                                    items=(("PACKED", "Packed", "EXR images packed into the .blend"),
                                           ("FILE", "File", "EXR images and a JSON sidecar in //prt_shadow/")))

    @classmethod
    def poll(cls, context):
        return common.poll_idle_object_mode(cls, context, "bake")

    def _casters(self, context):
        if self.objects.strip():
            return [n.strip() for n in self.objects.split(",") if n.strip()]
        return [o for o in context.selected_objects if o.type == "MESH"]

    def make_runner(self, context):
        settings = settings_props.values(self, core_sf.FIELDS)
        return sf_runner.ShadowFieldRunner(context, self._casters(context), settings,
                                           storage_mode=self.storage.lower())

    def finish(self, context, r):
        written = r.finish()
        common.report_log(self, r.log)
        sf_preview.attach_all(context.scene)  # every previewed receiver darkens under the casters
        dt = time.perf_counter() - r.t0
        self.report({"INFO"}, f"Baked the shadow field of {', '.join(written)} (order {r.settings['order']}, "
                              f"{r.settings['shells']} shells, PCA {r.settings['pca']}) in {dt:.1f} s ({r.storage})")
        return {"FINISHED"}


# order, shells, pca, resolution, samples: from the product's one settings table
PRT_OT_bake_shadow_field.__annotations__.update(settings_props.annotations(core_sf.FIELDS))
