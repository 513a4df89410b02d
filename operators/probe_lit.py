"""``prt.setup_probe_lit`` / ``prt.remove_probe_lit``: light moving objects from a baked PRT
probe volume in EEVEE (work in ``addon/preview/probe_lit.py``)."""
import bpy

from ..addon.products.volume_sh import object as volume_object
from ..addon.preview import objects as preview_objects
from ..addon.products.volume_sh import probe_lit
from ..addon.products.volume_sh.props import PROBE_MODE_ITEMS
from ..core.log import Log
from . import common
from ..addon import products


class PRT_OT_setup_probe_lit(bpy.types.Operator):
    bl_idname = "prt.setup_probe_lit"
    bl_label = "Light from Probe Volume"
    bl_description = ("Give the selected meshes a preview material lit by a baked PRT probe volume "
                      "(follows the objects as they move, the lighting and the frame)")
    bl_options = {'REGISTER', 'UNDO'}

    objects: bpy.props.StringProperty(name="Objects", default="", options={"SKIP_SAVE"},
                                      description="Comma-separated object names (empty: the selected objects)")
    volume: bpy.props.StringProperty(name="Volume", default="", options={"SKIP_SAVE"},
                                     description="The baked Light Probe Volume (empty: the objects' own choice, "
                                                 "else the only baked volume of the scene)")
    mode: bpy.props.EnumProperty(name="Mode", items=[i for i in PROBE_MODE_ITEMS if i[0] != "NONE"],
                                 default="OBJECT")

    @classmethod
    def poll(cls, context):
        return common.poll_idle_object_mode(cls, context, "set up a probe-lit preview")

    def _targets(self, context):
        names = [n.strip() for n in self.objects.split(",") if n.strip()]
        if names:
            missing = [n for n in names if n not in bpy.data.objects]
            if missing:
                raise ValueError("No such object: " + ", ".join(missing))
            return [bpy.data.objects[n] for n in names]
        objs = list(getattr(context, "selected_objects", None) or ())
        objs = [o for o in objs if not volume_object.is_volume(o)]
        if not objs:
            raise ValueError("Select the objects to light (meshes)")
        return objs

    def _volume_for(self, obj, context):
        if self.volume:
            vol = bpy.data.objects.get(self.volume)
            if vol is None:
                raise ValueError(f"No object named {self.volume!r}")
            return vol
        if obj.prt_probe.volume is not None:
            return obj.prt_probe.volume

        baked = [o for o in context.scene.objects if volume_object.is_volume(o)
                 and products.get("volume_sh").writer.is_baked(o)]
        if len(baked) == 1:
            return baked[0]
        raise ValueError("Choose the probe volume (none or several baked volumes in the scene)")

    def execute(self, context):
        log = Log()
        try:
            targets = self._targets(context)
            plan = [(o, self._volume_for(o, context)) for o in targets]
            for o, v in plan:  # every object checked before the first change
                probe_lit.check(o, v, self.mode)
        except ValueError as ex:
            self.report({'ERROR'}, str(ex))
            return {'CANCELLED'}
        for o, v in plan:
            probe_lit.setup(o, context.scene, v, self.mode, log, clear_preview=preview_objects.remove)
        common.report_log(self, log)
        self.report({'INFO'}, f"Probe-lit preview on {len(plan)} object(s)")
        return {'FINISHED'}


class PRT_OT_remove_probe_lit(bpy.types.Operator):
    bl_idname = "prt.remove_probe_lit"
    bl_label = "Remove Probe Lighting"
    bl_description = "Restore the original materials of probe-lit objects"
    bl_options = {'REGISTER', 'UNDO'}

    scope: bpy.props.EnumProperty(name="Objects", items=common.SCOPE_ITEMS, default="AUTO")

    @classmethod
    def poll(cls, context):
        # Scene-level fact from the probe-lit index (no scan of the scene's objects on each
        # redraw), or the active object's own mode (chosen but not set up yet).
        obj = getattr(context, "object", None)
        chosen = obj is not None and getattr(getattr(obj, "prt_probe", None), "mode", "NONE") != "NONE"
        if context.scene is None or not (chosen or probe_lit.has_targets(context.scene)):
            cls.poll_message_set("No object is probe-lit")
            return False
        return True

    def execute(self, context):
        objs = common.targets(context, self.scope, lambda o: o.prt_probe.mode != "NONE")
        n = sum(1 for o in objs if probe_lit.remove(o) or True)
        self.report({'INFO'}, f"Removed probe lighting from {n} object(s)")
        return {'FINISHED'}
