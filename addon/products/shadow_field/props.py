"""``Object.prt_shadow_caster``: a moving object whose shadow field darkens the baked scene."""
import bpy


def register():
    bpy.types.Object.prt_shadow_caster = bpy.props.BoolProperty(
        name="Shadow Caster", default=False,
        description="A moving object whose shadow field darkens the baked scene: left out of the static "
                    "bakes of the other objects (set by Bake Shadow Field)")


def unregister():
    del bpy.types.Object.prt_shadow_caster
