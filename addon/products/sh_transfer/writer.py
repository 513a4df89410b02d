"""Where per-vertex SH transfer is stored: POINT ``FLOAT_COLOR`` attributes ``_prt_t{c}_{k}``
(``docs/conventions.md``, "Attributes") on the object's mesh, or on a helper mesh copied in by
the ``PRT Transfer`` Geometry Nodes modifier (:mod:`addon.storage.mesh_attributes`)."""
from __future__ import annotations

from ....core.transfer import ATTRIBUTE_PATTERN  # glTF: _PRT_T{C}_{K}
from ...storage.mesh_attributes import AttributeWriter

WRITER = AttributeWriter("sh_transfer", ATTRIBUTE_PATTERN, "transfer", "PRT Transfer", "prt_bake_order")
