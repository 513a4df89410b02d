"""``prt.remove_preview``: restore the original materials of previewed objects."""
import bpy

from ..addon import handlers, scene_state
from ..addon.preview import objects as preview
from . import common


class PRT_OT_remove_preview(bpy.types.Operator):
    bl_idname = "prt.remove_preview"
    bl_label = "Remove Preview"
    bl_description = "Restore the original materials of previewed objects and drop their preview data"
    bl_options = {'REGISTER', 'UNDO'}

    scope: bpy.props.EnumProperty(name="Objects", items=common.SCOPE_ITEMS, default="AUTO")

    @classmethod
    def poll(cls, context):
        if not scene_state.has_preview(context.scene):
            cls.poll_message_set("No object has a PRT preview")
            return False
        return True

    def execute(self, context):
        objs = common.targets(context, self.scope,
                       lambda o: hasattr(o, "prt_preview") and o.prt_preview.active)
        n = sum(1 for obj in objs if preview.remove(obj))
        handlers.reset()
        self.report({'INFO'}, f"Removed the PRT preview from {n} object(s)")
        return {'FINISHED'}
