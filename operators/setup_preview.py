"""``prt.setup_preview``: EEVEE preview materials for baked objects (work in ``addon/preview``)."""
import bpy

from ..addon import engines, handlers, lighting, products
from ..addon.preview import objects as preview
from ..core.log import Log
from . import common


class PRT_OT_setup_preview(bpy.types.Operator):
    bl_idname = "prt.setup_preview"
    bl_label = "Set Up Preview"
    bl_description = ("Give baked objects a preview material that relights their PRT transfer with the "
                      "scene's SH lighting (EEVEE; updates when the lighting or object rotation changes)")
    bl_options = {'REGISTER', 'UNDO'}

    scope: bpy.props.EnumProperty(name="Objects", items=common.SCOPE_ITEMS, default="AUTO")
    method: bpy.props.EnumProperty(
        name="Method", default="SCENE",
        items=(("SCENE", "Scene Setting", "Use the scene's preview method"),) + preview.METHOD_ITEMS)
    product: bpy.props.EnumProperty(
        name="Product", default="AUTO",
        items=(("AUTO", "Auto", "The texel images where the object has a texel bake, else LDPRT where it "
                                "has an LDPRT fit (it follows deformation), else the PRT transfer"),
               ("sh_transfer", "PRT Transfer", "Relight the per-vertex SH transfer"),
               ("ldprt", "LDPRT", "Relight the LDPRT lobes (axes follow deformation)"),
               ("sh_transfer_texel", "PRT Texels", "Relight the texel bake's coefficient images (through its UV map)")))

    @classmethod
    def poll(cls, context):
        return common.poll_scene_has_bake(cls, context)

    def execute(self, context):
        scene = context.scene
        if self.method != "SCENE":
            scene.prt_preview.method = self.method
        kind = None if self.product == "AUTO" else self.product
        objs = common.targets(context, self.scope, preview.is_baked if kind is None
                              else (lambda o: products.is_baked(o, kind)))
        if not objs:
            self.report({'ERROR'}, "No baked object to preview (bake first, or select baked objects)")
            return {'CANCELLED'}
        depsgraph = context.evaluated_depsgraph_get()
        log = Log()
        if not scene.prt_light.coefficients:
            _c, source, _log = lighting.update_scene(scene, depsgraph, log=log)
            log.info(f"SH lighting: {source}")
        counts = {"NODES": 0, "CPU": 0}
        for obj in objs:
            try:
                counts[preview.setup(obj, scene, log, kind=kind)] += 1
            except ValueError as ex:
                log.warning(str(ex))
        handlers.reset()
        handlers.sync(scene, depsgraph, force=True)
        common.report_log(self, log)
        if not engines.is_eevee(scene.render.engine):
            self.report({'INFO'}, "The preview is built for EEVEE (it also renders in Cycles)")
        self.report({'INFO'}, f"PRT preview on {counts['NODES'] + counts['CPU']} object(s): "
                              f"{counts['NODES']} shader nodes, {counts['CPU']} CPU colour")
        return {'FINISHED'}
