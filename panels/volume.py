"""PRT probe volumes in the UI: Properties ▸ Object Data of a Light Probe Volume, and the 3D View
sidebar's PRT tab (the active volume's bake, or the active mesh's probe lighting). Draw only."""
import bpy

from ..addon import products
from ..addon.products.volume_sh import object as volume_object
from . import common


def _summary(meta) -> str:
    res = "×".join(str(v) for v in meta.get("resolution", ()))
    return (f"{res} probes, {meta.get('order', 0) ** 2}×{meta.get('order_in', 0) ** 2} matrices, "
            f"{meta.get('probes_invalid', 0)} invalid")


def _set(op, **values):
    """Operator properties of a button (``layout.operator`` gives None when it cannot be drawn)."""
    if op is not None:
        for k, v in values.items():
            setattr(op, k, v)


def draw_volume(layout, context, obj):
    s = obj.prt_volume
    col = layout.column()
    col.use_property_split = True
    col.use_property_decorate = False
    for name in ("order", "order_in", "samples", "bounces", "surface_samples", "seed",
                 "validity_threshold", "virtual_offset", "dilation_radius", "storage"):
        col.prop(s, name)
    try:
        bounds, res = volume_object.grid(obj)
        col.label(text=f"{res[0]}×{res[1]}×{res[2]} probes (EEVEE's sample positions)", icon="LIGHTPROBE_VOLUME")
    except ValueError as ex:
        col.label(text=str(ex), icon="ERROR")
    running = common.draw_progress(layout, context)
    row = layout.row(align=True)
    row.scale_y = 1.3
    row.enabled = not running
    _set(row.operator("prt.bake_volume", icon="RENDER_STILL"), volume=obj.name)
    w = products.get("volume_sh").writer
    meta = w.metadata(obj)
    if meta is None:
        layout.label(text="Not baked", icon="DOT")
        return
    if not w.is_baked(obj):
        layout.label(text=w.not_owned_reason(obj) or "Not baked", icon="INFO")
        return
    stale = w.stale_reason(obj, meta)
    if stale:
        box = layout.box()
        box.label(text="Bake is stale: re-bake", icon="ERROR")
        box.label(text=stale)
    else:
        layout.label(text=f"Baked: {_summary(meta)}", icon="CHECKMARK")
    layout.label(text=f"Stored: {'packed in the .blend' if meta.get('storage') == 'packed' else meta.get('path')}")
    row = layout.row(align=True)
    row.prop(s, "show_probes")
    sub = row.row()
    sub.active = s.show_probes
    sub.prop(s, "probe_size", text="Size")


def draw_probe_lit(layout, obj):
    pv = obj.prt_probe
    col = layout.column()
    col.use_property_split = True
    col.use_property_decorate = False
    col.prop(pv, "volume")
    row = layout.row(align=True)
    vol = pv.volume.name if pv.volume is not None else ""
    _set(row.operator("prt.setup_probe_lit", text="Per Object", icon="LIGHTPROBE_VOLUME"), mode="OBJECT",
         volume=vol, objects=obj.name)
    _set(row.operator("prt.setup_probe_lit", text="Per Pixel", icon="TEXTURE"), mode="PIXEL", volume=vol,
         objects=obj.name)
    _set(row.operator("prt.remove_probe_lit", text="", icon="X"), scope="SELECTED")
    if pv.active:
        layout.label(text=pv.note, icon="SHADING_RENDERED")


class PRT_PT_volume_data(bpy.types.Panel):
    bl_label = "PRT Probe Volume"
    bl_idname = "PRT_PT_volume_data"
    bl_space_type = "PROPERTIES"
    bl_region_type = "WINDOW"
    bl_context = "data"

    @classmethod
    def poll(cls, context):
        return volume_object.is_volume(getattr(context, "object", None))

    def draw(self, context):
        draw_volume(self.layout, context, context.object)


class PRT_PT_view3d_volume(bpy.types.Panel):
    bl_label = "Probe Volume"
    bl_idname = "PRT_PT_view3d_volume"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "PRT"
    bl_options = {"DEFAULT_CLOSED"}

    @classmethod
    def poll(cls, context):
        obj = getattr(context, "object", None)
        return obj is not None and (volume_object.is_volume(obj) or obj.type == "MESH")

    def draw(self, context):
        obj = context.object
        if volume_object.is_volume(obj):
            draw_volume(self.layout, context, obj)
        else:
            self.layout.label(text=f"{obj.name}: lit by a probe volume")
            draw_probe_lit(self.layout, obj)


classes = (PRT_PT_volume_data, PRT_PT_view3d_volume)
