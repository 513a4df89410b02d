"""The product registry: every kind of bake result the project makes, keyed by kind.

A product is one core module (:mod:`core.transfer`, :mod:`core.ldprt`, :mod:`core.volume`,
:mod:`core.texel`) that defines, and documents in its docstring:

- ``KIND`` (registry key), ``LABEL``, ``DOMAIN`` (``"vertex"`` | ``"texel"`` | ``"grid"``);
- ``ARRAYS``: ``{array name: (shape, dtype, frame)}`` of each result target, and
  ``METADATA_KEYS``: the metadata it writes besides :class:`core.result.ProductResult`'s;
- ``FIELDS`` (:mod:`core.settings`): its settings table, which feeds the settings dataclass,
  the Blender properties and both CLIs; cross-field rules only in the dataclass's ``validate()``;
- ``to_object_space(arrays, R)``: how a target's arrays turn from the bake's world frame
  into an object frame with world rotation ``R`` (possibly improper);
- a job (a :class:`core.jobs.ChunkedJob`) or a post-pass that makes a
  :class:`core.result.ProductResult`.

The Blender layer mirrors this table (``addon/products.py``): per kind a storage writer, a
preview node group and an exporter; ``tests/core/test_products.py`` checks both sides and the
docs. The recipe for adding a product is in ``docs/architecture.md``.
"""
from __future__ import annotations

import importlib

# kind -> core module (relative to this package)
PRODUCTS = {
    "sh_transfer": "transfer",
    "volume_sh": "volume",
    "ldprt": "ldprt",
    "sh_transfer_texel": "texel",
}
REQUIRED = ("KIND", "LABEL", "DOMAIN", "ARRAYS", "METADATA_KEYS", "FIELDS", "to_object_space")


def kinds() -> tuple[str, ...]:
    return tuple(PRODUCTS)


def get(kind: str):
    """The core module of product ``kind`` (``ValueError`` for an unknown kind)."""
    try:
        name = PRODUCTS[kind]
    except KeyError:
        raise ValueError(f"unknown bake product {kind!r}; known: {', '.join(PRODUCTS)}") from None
    return importlib.import_module(f"{__package__}.{name}")
