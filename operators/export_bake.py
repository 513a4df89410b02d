"""``prt.export_bake``: every baked product of the chosen objects → its sidecar and files
(transfer + LDPRT: JSON + .npz + glTF; probe volumes: .volumes.json + .npz + EXR atlas; texel
bakes: .texels.json + EXR images; see addon/export.py)."""
import os
from bpy_extras.io_utils import ExportHelper

import bpy

from ..addon import engine_export, export, products
from ..core.log import Log
from . import common


class PRT_OT_export_bake(bpy.types.Operator, ExportHelper):
    bl_idname = "prt.export_bake"
    bl_label = "Export PRT Bake"
    bl_description = ("Export every PRT bake of the chosen objects: transfer (a JSON sidecar, one .npz per "
                      "object, a glTF with _PRT_* vertex attributes), probe volumes (.npz + EXR atlas) and "
                      "texel images (EXR), each product with its own sidecar")
    bl_options = {'PRESET'}

    filename_ext = ".json"
    filter_glob: bpy.props.StringProperty(default="*.json", options={'HIDDEN'})

    scope: bpy.props.EnumProperty(
        name="Objects", default="AUTO",
        items=(("AUTO", "Auto", "The selected baked objects, or every baked object when none is selected"),
               ("SELECTED", "Selected", "The selected baked objects"),
               ("ALL", "All", "Every baked object of the scene")))
    write_npz: bpy.props.BoolProperty(name="NumPy (.npz)", default=True,
                                      description="One .npz per object: positions, normals, faces, transfer")
    write_gltf: bpy.props.BoolProperty(name="glTF", default=True,
                                       description="glTF with the transfer as _PRT_* VEC4 vertex attributes")
    gltf_format: bpy.props.EnumProperty(
        name="glTF Format", default="GLTF_SEPARATE",
        items=(("GLTF_SEPARATE", "glTF Separate", ".gltf + .bin"),
               ("GLB", "glTF Binary", ".glb")))
    include_lighting: bpy.props.BoolProperty(
        name="Include Lighting", default=True,
        description="Write the scene's SH lighting (world frame) into the sidecar")
    vertex_colors: bpy.props.BoolProperty(
        name="Vertex Colours", default=True,
        description="Write each mesh's own render colour attribute (the camera icon in Mesh > Color "
                    "Attributes) as glTF COLOR_0. The _prt_* layers are never written as colours")

    engine: bpy.props.EnumProperty(
        name="Engine", default="NONE",
        items=(("NONE", "PRT Baker", "The project's own layout (Blender frame); glTF as chosen above"),
               ("gltf", "glTF", "A .glb with the transfer in glTF's frame and the PRTBAKER_radiance_transfer extension"),
               ("threejs", "three.js", "glTF frame, three.js SH basis; probe volumes as <volume>.three.json"),
               ("unity", "Unity", "Unity's frame as UnityGLTF imports it; probes as SphericalHarmonicsL2"),
               ("godot", "Godot", "Godot's frame and SH basis; probes as LightmapGI capture data"),
               ("unreal", "Unreal", "Unreal's left-handed Z-up frame, centimetres")),
        description="Write the export for a game engine: data in its frame, handedness, units and SH "
                    "layout (docs/engines.md); files go into the chosen file's folder")
    transfer_layout: bpy.props.EnumProperty(
        name="Transfer Layout", default="rgb",
        items=(("rgb", "RGB", "3 x n² floats per vertex"),
               ("mono", "Mono + Albedo", "n² floats + albedo: fits Godot's _CUSTOM0..3 and Unity's UVs")))

    collection: bpy.props.StringProperty(
        name="Collection", default="", options={'HIDDEN'},
        description="Set by a Collection Exporter (Blender 4.2+): export this collection's baked objects")

    @classmethod
    def poll(cls, context):
        return common.poll_scene_has_bake(cls, context)

    def execute(self, context):
        if self.collection:
            return self._collection_export(context)
        if self.engine != "NONE":
            return self._engine_export(context)
        objs = [o for o in context.scene.objects if products.is_baked(o)]
        selected = [o for o in objs if o.select_get()]
        if self.scope == "SELECTED" or (self.scope == "AUTO" and selected):
            objs = selected
        if not objs:
            self.report({'ERROR'}, "No baked object to export")
            return {'CANCELLED'}
        if not (self.write_npz or self.write_gltf):
            self.report({'ERROR'}, "Nothing to write: enable .npz or glTF")
            return {'CANCELLED'}
        log = Log()
        try:
            done = export.export_products(context, objs, self.filepath, products.PRODUCTS.values(), npz=self.write_npz,
                                          gltf=self.write_gltf, gltf_format=self.gltf_format,
                                          include_lighting=self.include_lighting, log=log,
                                          vertex_colors=self.vertex_colors)
        except (ValueError, RuntimeError, OSError) as ex:
            self.report({'ERROR'}, f"PRT export failed: {ex}")
            return {'CANCELLED'}
        common.report_log(self, log)
        files = [os.path.basename(side.get("paths", {}).get("json", "")) or kind for kind, side in done.items()]
        self.report({'INFO'}, "Exported " + ", ".join(files))
        return {'FINISHED'}


    def _objects(self, context):
        if self.collection:
            coll = bpy.data.collections.get(self.collection)
            return [o for o in coll.all_objects if products.is_baked(o)] if coll is not None else []
        objs = [o for o in context.scene.objects if products.is_baked(o)]
        selected = [o for o in objs if o.select_get()]
        return selected if self.scope == "SELECTED" or (self.scope == "AUTO" and selected) else objs

    def _collection_export(self, context):
        """A Collection Exporter's call: the collection's baked objects, with the options stored
        on the exporter."""
        if self.engine != "NONE":
            return self._engine_export(context)
        objs = self._objects(context)
        if not objs:
            self.report({'ERROR'}, f"Collection {self.collection!r} has no baked object to export")
            return {'CANCELLED'}
        log = Log()
        try:
            export.export_products(context, objs, bpy.path.abspath(self.filepath), products.PRODUCTS.values(),
                                   npz=self.write_npz,
                                   gltf=self.write_gltf, gltf_format=self.gltf_format,
                                   include_lighting=self.include_lighting, log=log, vertex_colors=self.vertex_colors)
        except (ValueError, RuntimeError, OSError) as ex:
            self.report({'ERROR'}, f"PRT export failed: {ex}")
            return {'CANCELLED'}
        common.report_log(self, log)
        return {'FINISHED'}

    def _engine_export(self, context):
        objs = self._objects(context)
        if not objs:
            self.report({'ERROR'}, "No baked object to export")
            return {'CANCELLED'}
        path = bpy.path.abspath(self.filepath)
        stem = os.path.splitext(os.path.basename(path))[0] or "prt"
        log = Log()
        try:
            done = engine_export.export(context, objs, os.path.dirname(path) or ".", stem, self.engine,
                                        self.transfer_layout, log=log)
        except (ValueError, RuntimeError, OSError) as ex:
            self.report({'ERROR'}, f"PRT export failed: {ex}")
            return {'CANCELLED'}
        common.report_log(self, log)
        self.report({'INFO'}, f"Exported for {self.engine}: " + ", ".join(os.path.basename(f) for f in done["files"]))
        return {'FINISHED'}


class PRT_OT_export_without_prt(bpy.types.Operator, ExportHelper):
    """Export the scene with Blender's glTF or FBX exporter (their default options) leaving the
    PRT layers out: those exporters write every colour attribute, so the _prt_* bake attributes
    would otherwise travel as extra vertex-colour layers"""

    bl_idname = "prt.export_without_prt"
    bl_label = "Export Without PRT Layers"
    bl_options = {'PRESET'}

    filename_ext = ".glb"
    filter_glob: bpy.props.StringProperty(default="*.glb;*.gltf;*.fbx", options={'HIDDEN'})
    file_format: bpy.props.EnumProperty(
        name="Format", default="GLB",
        items=(("GLB", "glTF Binary (.glb)", "Blender's glTF exporter, binary"),
               ("GLTF_SEPARATE", "glTF Separate (.gltf + .bin)", "Blender's glTF exporter, separate files"),
               ("FBX", "FBX (.fbx)", "Blender's FBX exporter")))
    use_selection: bpy.props.BoolProperty(name="Selected Only", default=False,
                                          description="Export the selected objects only")

    def check(self, context):
        self.filename_ext = {"FBX": ".fbx", "GLB": ".glb"}.get(self.file_format, ".gltf")
        return super().check(context)

    def execute(self, context):
        objs = [o for o in context.scene.objects if not self.use_selection or o.select_get()]
        path = bpy.path.ensure_ext(self.filepath, {"FBX": ".fbx", "GLB": ".glb"}.get(self.file_format, ".gltf"))
        os.makedirs(os.path.dirname(os.path.abspath(path)) or ".", exist_ok=True)
        try:
            with export.without_prt_layers(objs) as n:
                if self.file_format == "FBX":
                    res = bpy.ops.export_scene.fbx(filepath=path, use_selection=self.use_selection)
                else:
                    res = bpy.ops.export_scene.gltf(filepath=path, export_format=self.file_format,
                                                    use_selection=self.use_selection)
        except (RuntimeError, OSError, AttributeError) as ex:
            self.report({'ERROR'}, f"Export failed: {ex}")
            return {'CANCELLED'}
        if "FINISHED" not in res:
            self.report({'ERROR'}, f"Export failed: {res}")
            return {'CANCELLED'}
        self.report({'INFO'}, f"Exported {os.path.basename(path)} without {n} PRT layer(s)")
        return {'FINISHED'}


class PRT_FH_export_bake(bpy.types.FileHandler):
    """Lets *Export PRT Bake* act as a Collection Exporter (Collection properties ▸ Exporters)."""

    bl_idname = "PRT_FH_export_bake"
    bl_label = "PRT Bake"
    bl_export_operator = "prt.export_bake"
    bl_file_extensions = ".json"


def menu_export(self, context):
    """File ▸ Export entries."""
    self.layout.operator(PRT_OT_export_bake.bl_idname, text="PRT Bake (.json + .npz / glTF)")
    self.layout.operator(PRT_OT_export_without_prt.bl_idname, text="glTF / FBX without PRT Layers")
