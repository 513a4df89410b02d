"""Registers every class of the add-on, in one place and one order: the shared modules, then
each product's own (its registry entry's ``modules``: property groups, handlers), in registry
order. Unregistered in reverse."""
from .. import operators, panels
from . import cli, gltf_user_extension, handlers, lighting, preferences, products, props
from .preview import objects as preview

# Shared modules with register()/unregister(), registered in this order.
_shared = (preferences, props, lighting, preview, operators, panels, cli, handlers, gltf_user_extension)


def _modules() -> tuple:
    return _shared + tuple(m for p in products.PRODUCTS.values() for m in p.modules)


def register():
    for mod in _modules():
        mod.register()


def unregister():
    for mod in reversed(_modules()):
        mod.unregister()
