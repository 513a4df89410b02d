"""Registers every class of the add-on, in one place and one order."""
from .. import operators, panels
from . import cli, gltf_user_extension, handlers, lighting, preferences, preview, props, volume_props
from .preview import probe_lit

# Modules with register()/unregister(), registered in this order, unregistered reversed.
_modules = (preferences, props, volume_props, lighting, preview, operators, panels, cli, handlers, probe_lit,
            gltf_user_extension)


def register():
    for mod in _modules:
        mod.register()


def unregister():
    for mod in reversed(_modules):
        mod.unregister()
