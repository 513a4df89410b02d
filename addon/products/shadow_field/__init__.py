"""The Blender side of the ``shadow_field`` product (``core/shadow_field.py``, ``docs/shadows.md``).

What is here: the caster flag ``Object.prt_shadow_caster`` (casters are dynamic: the extraction
leaves them out of every static bake, like probe-lit objects), the runner of ``prt.bake_shadow_field``
(:mod:`.runner`: the modal driver's runner interface, one core job per caster on its evaluated
object-space mesh) and the storage (:mod:`.storage`: the EXR set + JSON sidecar of
:mod:`core.shadow_field_exr`, packed into the .blend or in ``//prt_shadow/``, metadata under
``obj["prt_bake"]["shadow_field"]``).

Not yet (``addon/products.py: PENDING``): the EEVEE preview (receivers darkening under each
caster through shader nodes that read its transform), the exporter and the headless
``prt-bake --shadow-caster`` contract.
"""
import bpy


def register():
    bpy.types.Object.prt_shadow_caster = bpy.props.BoolProperty(
        name="Shadow Caster", default=False,
        description="A moving object whose shadow field darkens the baked scene: left out of the static "
                    "bakes of the other objects (set by Bake Shadow Field)")


def unregister():
    del bpy.types.Object.prt_shadow_caster
