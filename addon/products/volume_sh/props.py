"""Property groups of the probe-volume product (``volume_sh``).

- ``object.prt_volume`` (:class:`PRT_PG_volume`): a Light Probe Volume object's PRT bake
  settings, generated from ``core.volume.FIELDS`` (:mod:`.settings_props`), plus where the
  bake is stored (packed in the .blend or written next to it) and the viewport display of the
  probes;
- ``object.prt_probe`` (:class:`PRT_PG_probe_lit`): a dynamic object's probe-lit preview —
  which volume lights it, per object or per pixel (written by :mod:`.preview.probe_lit`).
"""
import bpy

from ....core import volume
from ... import settings_props
from . import object as volume_object
from . import probe_lit

STORAGE_ITEMS = (
    ("PACKED", "Packed", "Pack the probe atlas (EXR + sidecar) into the .blend file"),
    ("FILE", "Next to the .blend", "Write the probe atlas as //prt_volumes/<object>.exr and .json next to the "
                                   "saved .blend file"),
)
PROBE_MODE_ITEMS = (
    ("NONE", "Off", "Not lit by a PRT probe volume"),
    ("OBJECT", "Per Object", "The handler interpolates the probes at the object's origin (plus their gradient); "
                             "the shader extrapolates across the object"),
    ("PIXEL", "Per Pixel", "The shader samples the probe atlas at every shading point (large objects)"),
)


def _is_volume(self, obj):
    return volume_object.is_volume(obj)


def _viz_changed(self, context):
    probe_lit.forget_users()  # Show Probes changes which volumes the handler looks at
    obj = self.id_data
    try:
        probe_lit.update_display(obj)
    except (ValueError, ReferenceError):
        pass


class PRT_PG_volume(bpy.types.PropertyGroup):
    __annotations__ = {
        **settings_props.annotations(volume.FIELDS),
        "storage": bpy.props.EnumProperty(name="Storage", items=STORAGE_ITEMS, default="PACKED",
                                          description="Where the baked probe atlas is stored"),
        "show_probes": bpy.props.BoolProperty(
            name="Show Probes", default=False, update=_viz_changed,
            description="Draw the baked probes as small spheres shaded by their SH (invalid probes in red)"),
        "probe_size": bpy.props.FloatProperty(
            name="Probe Size", default=0.1, min=0.001, soft_max=1.0, update=_viz_changed,
            description="Radius of the probe spheres, in grid spacings"),
    }


class PRT_PG_probe_lit(bpy.types.PropertyGroup):
    mode: bpy.props.EnumProperty(name="Probe Lit", items=PROBE_MODE_ITEMS, default="NONE",
                                 description="Light this (moving) object from a PRT probe volume")
    volume: bpy.props.PointerProperty(name="Volume", type=bpy.types.Object, poll=_is_volume,
                                      description="The baked Light Probe Volume that lights this object")
    active: bpy.props.BoolProperty(name="Active", default=False, options={'HIDDEN'},
                                   description="The probe-lit preview is set up (materials swapped)")
    note: bpy.props.StringProperty(name="Note", description="State of the probe-lit preview")


classes = (PRT_PG_volume, PRT_PG_probe_lit)
_register, _unregister = bpy.utils.register_classes_factory(classes)


def register():
    _register()
    bpy.types.Object.prt_volume = bpy.props.PointerProperty(type=PRT_PG_volume)
    bpy.types.Object.prt_probe = bpy.props.PointerProperty(type=PRT_PG_probe_lit)


def unregister():
    del bpy.types.Object.prt_probe
    del bpy.types.Object.prt_volume
    _unregister()
