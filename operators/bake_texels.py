"""``prt.bake_texels``: bake SH transfer into float images over a UV layout (``sh_transfer_texel``).

Thin, like ``prt.bake_transfer``: :class:`addon.modal.BakeModalMixin` drives
:class:`addon.products.sh_transfer_texel.runner.TexelRunner` (modal with a progress bar and Esc in the UI, blocking
in background/CLI or as ``execute``); the images are written by :meth:`finish` only after the
whole bake succeeded, in one undo step. Transfer settings (order, samples, mode) are the
scene's (``scene.prt``); the texel options are the operator's.
"""
import time

import bpy

from ..addon import modal, settings_props
from ..addon.products.sh_transfer_texel import runner as texel_runner
from ..core import ldprt as core_ldprt
from ..core import texel as core_texel
from . import common


def _field(name):
    return settings_props.field(core_texel.FIELDS, name)


class PRT_OT_bake_texels(modal.BakeModalMixin, bpy.types.Operator):
    """Bake SH transfer (PRT) into 32-bit float images over a UV map of the selected meshes; every other visible mesh occludes"""

    bl_idname = "prt.bake_texels"
    bl_label = "Bake PRT Texels"
    bl_options = {"REGISTER", "UNDO"}

    objects: bpy.props.StringProperty(
        name="Objects", default="", options={"SKIP_SAVE"},
        description="Comma-separated receiver names (empty: selected meshes and Receiver roles)")
    uv_map: bpy.props.StringProperty(
        name="UV Map", default="", description="UV map to bake into (empty: each object's render-active one)")
    # Defaults and limits are core.texel.FIELDS' (settings_props.prop), with the operator's own
    # labels. Resolution and lobes keep no hard limit (min 0, no max): an out-of-range value is
    # an error the core reports, not a silent clamp.
    resolution: settings_props.prop(_field("resolution"), name="Resolution", min=0, max=None, soft_min=16,
                                    description="Image width and height in texels")
    margin: settings_props.prop(_field("margin"), name="Margin",
                                description="Texels around each UV chart filled from the nearest baked texel (Extend)")
    supersample: settings_props.prop(_field("supersample"), name="Samples per Texel",
                                     description="An s × s grid of sample positions per texel, averaged")
    overlap: settings_props.prop(_field("overlap"))
    ldprt_lobes: settings_props.prop(
        _field("ldprt"), name="LDPRT Lobes", max=None, soft_max=core_ldprt.MAX_LOBES,
        description="Also bake LDPRT maps: per lobe a tangent-space axis normal map and ZH coefficient images "
                    "(a relightable normal map + AO); 0 = off")
    selected_to_active: bpy.props.BoolProperty(
        name="Selected to Active", default=False,
        description="Bake the selected high-poly meshes onto the active (low-poly) object's UV map: rays "
                    "along ± its normal within the cage distance find them; the low-poly is left out of the scene")
    high: bpy.props.StringProperty(
        name="High-Poly", default="", options={"SKIP_SAVE"},
        description="Comma-separated high-poly object names (empty: the selected meshes other than the active one)")
    cage: settings_props.prop(
        _field("cage"), name="Cage Distance", soft_max=1.0, subtype="DISTANCE",
        description="How far (world units) rays search along ± the low-poly normal for the high-poly")
    storage: bpy.props.EnumProperty(
        name="Storage", default="PACKED",
        items=(("PACKED", "Packed", "Pack the OpenEXR images into the .blend"),
               ("FILE", "OpenEXR Files", "Write OpenEXR images + JSON sidecar to //prt_texels/ beside the .blend")))

    @classmethod
    def poll(cls, context):
        if not common.poll_idle_object_mode(cls, context, "bake"):
            return False
        # Cheap and independent of the selection (issue 7 items 10, 15): a script may name the
        # objects with nothing selected; nothing to bake is reported by execute(), with the reason.
        if getattr(context, "view_layer", None) is None:
            cls.poll_message_set("No view layer in this context")
            return False
        return True

    def _receivers(self):
        names = [n.strip() for n in self.objects.split(",") if n.strip()]
        return names or None

    def make_runner(self, context):
        if self.resolution > core_texel.uv_raster.MAX_RESOLUTION:
            raise ValueError(f"resolution {self.resolution} is over the limit of "
                             f"{core_texel.uv_raster.MAX_RESOLUTION} texels per side")
        texel = {"resolution": self.resolution, "margin": self.margin, "supersample": self.supersample,
                 "ldprt": self.ldprt_lobes, "overlap": self.overlap.lower()}
        receivers, high, cage = self._receivers(), (), None
        if self.selected_to_active:
            low = receivers[0] if receivers else getattr(context.view_layer.objects.active, "name", None)
            if low is None:
                raise ValueError("Selected to Active: make the low-poly object the active one")
            if receivers and len(receivers) > 1:
                raise ValueError("Selected to Active bakes one low-poly object")
            high = tuple(n.strip() for n in self.high.split(",") if n.strip()) or tuple(
                o.name for o in context.view_layer.objects if o.select_get() and o.type == "MESH" and o.name != low)
            if not high:
                raise ValueError("Selected to Active: select the high-poly mesh(es) besides the active low-poly")
            receivers, cage = [low], self.cage
        return texel_runner.TexelRunner(context, receivers=receivers, texel=texel, uv_map=self.uv_map,
                                        storage=self.storage.lower(), high=high, cage=cage)

    def finish(self, context, r):
        written = r.finish()
        common.report_log(self, r.log)
        if not written:
            self.report({"ERROR"}, "PRT texel bake finished but no object could be written")
            return {"CANCELLED"}
        dt = time.perf_counter() - r.t0
        W, H = r.texel.size
        self.report({"INFO"}, f"Baked PRT texels ({W}×{H}, order {r.settings['order']}) on {len(written)} "
                              f"object(s) in {dt:.1f} s ({r.storage}): {', '.join(written)}")
        return {"FINISHED"}
