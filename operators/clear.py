"""``prt.clear``: remove what PRT Baker wrote for objects (attributes, metadata, helper data,
modifiers), every product, only what each object owns (a copy's or linked duplicate's clear
never touches the original's data)."""
import bpy

from ..addon.preview import objects as preview
from ..addon import products
from . import common


class PRT_OT_clear(bpy.types.Operator):
    """Remove the PRT bake (attributes, metadata, helper mesh and modifier) from objects"""

    bl_idname = "prt.clear"
    bl_label = "Clear PRT Bake"
    bl_options = {"REGISTER", "UNDO"}

    all_objects: bpy.props.BoolProperty(
        name="All Objects", default=False,
        description="Clear every object in the file, not only the selected ones")

    def _targets(self, context):
        if self.all_objects:
            return [o for o in bpy.data.objects if o.library is None and products.has_any_data(o)]
        objs = list(getattr(context, "selected_objects", None) or ())
        active = getattr(context, "object", None)
        if active is not None and active not in objs:
            objs.append(active)
        return [o for o in objs if products.has_any_data(o)]

    @classmethod
    def poll(cls, context):
        return common.poll_idle_object_mode(cls, context, "clear")

    def execute(self, context):
        targets = self._targets(context)
        if not targets:
            self.report({"WARNING"}, "No PRT bake to clear on the "
                        + ("objects of this file" if self.all_objects else "selected objects"))
            return {"CANCELLED"}
        for obj in targets:
            preview.remove(obj)  # the preview reads the attributes removed below
            products.clear(obj)
        self.report({"INFO"}, f"Cleared PRT bake from {len(targets)} object(s)")
        return {"FINISHED"}
