"""Property groups: scene-level bake settings and per-object bake role/status.

- ``scene.prt`` (:class:`PRT_PG_settings`): the transfer's settings, generated from its
  field table (``core.transfer.FIELDS`` via :mod:`.settings_props`): order, samples, mode,
  bounces, sampling, seed. Enum identifiers are the core values upper-cased.
- ``object.prt`` (:class:`PRT_PG_object`): the object's role in a bake, plus read-only status
  (``baked``, ``stale``, ``status``) from :func:`addon.products.status`, never saved as state.
- ``window_manager.prt_progress`` (:class:`PRT_PG_progress`): progress of the bake running in
  the UI, for the panels' progress bar. Runtime display only: the bake state itself lives in
  the modal operator, never in saved scene or object properties.
"""
import bpy

from ..core import transfer
from . import settings_props
from . import products

ROLE_ITEMS = (
    ("AUTO", "Auto", "Receiver when selected at bake time, otherwise reflector (casts shadows and bounces light)"),
    ("RECEIVER", "Receiver", "Always gets a transfer bake (and occludes/reflects for the others)"),
    ("REFLECTOR", "Reflector", "Casts shadows and reflects light onto receivers, gets no bake"),
    ("BLOCKER", "Blocker", "Only casts shadows (black for bounces), gets no bake"),
    ("IGNORE", "Ignore", "Not part of the bake at all"),
)


def _status(self):
    return products.status(self.id_data)


class PRT_PG_settings(bpy.types.PropertyGroup):
    __annotations__ = settings_props.annotations(transfer.FIELDS)


class PRT_PG_object(bpy.types.PropertyGroup):
    role: bpy.props.EnumProperty(
        name="PRT Role", items=ROLE_ITEMS, default="AUTO",
        description="How this object takes part in a PRT transfer bake")
    baked: bpy.props.BoolProperty(name="Baked", get=lambda self: _status(self).baked,
                                  description="The object holds a PRT transfer bake of its own")
    stale: bpy.props.BoolProperty(
        name="Stale", get=lambda self: bool(_status(self).stale),
        description="The object's evaluated mesh no longer matches its bake (re-bake it)")
    status: bpy.props.StringProperty(name="Status", get=lambda self: _status(self).text)


class PRT_PG_progress(bpy.types.PropertyGroup):
    """Runtime progress of the UI bake (window manager: never scene data)."""

    running: bpy.props.BoolProperty(name="Running", default=False)
    fraction: bpy.props.FloatProperty(name="Progress", default=0.0, min=0.0, max=1.0,
                                      subtype="FACTOR")
    text: bpy.props.StringProperty(name="Stage", default="")
    report: bpy.props.StringProperty(
        name="Last Bake", default="", options={'HIDDEN', 'SKIP_SAVE'},
        description="The last bake of this session (JSON: object count, names, vertices, time, rays, "
                    "rays/s, ray backend, warnings), shown in the PRT panels")


classes = (PRT_PG_settings, PRT_PG_object, PRT_PG_progress)
_register, _unregister = bpy.utils.register_classes_factory(classes)


def register():
    _register()
    bpy.types.Scene.prt = bpy.props.PointerProperty(type=PRT_PG_settings)
    bpy.types.Object.prt = bpy.props.PointerProperty(type=PRT_PG_object)
    bpy.types.WindowManager.prt_progress = bpy.props.PointerProperty(type=PRT_PG_progress)


def unregister():
    del bpy.types.WindowManager.prt_progress
    del bpy.types.Object.prt
    del bpy.types.Scene.prt
    _unregister()
