"""Operators: one class per file, registered from the flat `classes` tuple below."""
import bpy

from .bake_shadow_field import PRT_OT_bake_shadow_field
from .bake_texels import PRT_OT_bake_texels
from .bake_transfer import PRT_OT_bake_transfer
from .bake_volume import PRT_OT_bake_volume
from .clear import PRT_OT_clear
from .export_bake import PRT_FH_export_bake, PRT_OT_export_bake, PRT_OT_export_without_prt, menu_export
from .fit_ldprt import PRT_OT_fit_ldprt
from .probe_lit import PRT_OT_remove_probe_lit, PRT_OT_setup_probe_lit
from .project_lighting import PRT_OT_project_lighting
from .remove_preview import PRT_OT_remove_preview
from .setup_preview import PRT_OT_setup_preview

classes = (
    PRT_OT_bake_transfer,
    PRT_OT_clear,
    PRT_OT_project_lighting,
    PRT_OT_setup_preview,
    PRT_OT_remove_preview,
    PRT_OT_export_bake,
    PRT_OT_export_without_prt,
    PRT_OT_fit_ldprt,
    PRT_OT_bake_volume,
    PRT_OT_setup_probe_lit,
    PRT_OT_remove_probe_lit,
    PRT_OT_bake_texels,
    PRT_OT_bake_shadow_field,
)


_register, _unregister = bpy.utils.register_classes_factory(classes)


def register():
    _register()
    bpy.utils.register_class(PRT_FH_export_bake)             # Export PRT Bake as a Collection Exporter
    bpy.types.TOPBAR_MT_file_export.append(menu_export)     # File ▸ Export ▸ PRT Bake


def unregister():
    bpy.types.TOPBAR_MT_file_export.remove(menu_export)
    bpy.utils.unregister_class(PRT_FH_export_bake)
    _unregister()
