"""The product registry, the one place that lists the Blender side of every core product
(:data:`core.products.PRODUCTS`).

Each product is one folder, ``addon/products/<kind>/``, whose ``__init__.py`` defines
``PRODUCT``, a :class:`.base.BlenderProduct`: how it is baked (its core job and settings, run by
:mod:`addon.runner`), where it is stored (its writer), how it is previewed (its node group) and
exported (its :class:`addon.export.Exporter`), plus the summary the panels show. Adding a
product is two lines here (the import and the ``PRODUCTS`` tuple; ``docs/architecture.md``,
"Recipe"). Shared add-on modules reach products only through this module: :func:`get`,
:data:`PRODUCTS`, :data:`GROUPS`, :data:`EXPORTERS`; product folders never import it (it
imports them), they import :mod:`.base`. ``tests/blender/test_products.py`` checks every core
product has all of them and a section in ``docs/architecture.md``;
``tests/core/test_layering.py`` checks the folders and the import rules.

Everything that asks "is this object baked?" asks :func:`is_baked`; the status text panels
and properties show comes from :func:`status`.
"""
from __future__ import annotations

import dataclasses

from ..preview import sh_image
from ..runner import write_result  # noqa: F401  (the one write path: products.write_result)
from ..storage import metadata, owner
from ..storage.writer import stores_baked, stores_on  # noqa: F401
from . import ldprt, sh_transfer, sh_transfer_texel, volume_sh
from .base import BlenderProduct

DEFAULT_KIND = "sh_transfer"

PRODUCTS = {p.kind: p for p in (sh_transfer.PRODUCT, volume_sh.PRODUCT, ldprt.PRODUCT, sh_transfer_texel.PRODUCT)}
GROUPS = {k: p.preview for k, p in PRODUCTS.items()}       # kind -> preview node-group entry
EXPORTERS = {k: p.exporter for k, p in PRODUCTS.items()}   # kind -> export.Exporter

# Core products without a Blender side yet (kind -> what it lacks). tests/blender/test_products.py
# expects exactly these to lack one: adding a product's Blender side means removing it here.
PENDING = {}


def get(kind: str = DEFAULT_KIND) -> BlenderProduct:
    try:
        return PRODUCTS[kind]
    except KeyError:
        raise ValueError(f"no Blender support for bake product {kind!r}; known: {', '.join(PRODUCTS)}") from None


def kinds() -> tuple[str, ...]:
    return tuple(PRODUCTS)


# ---------------------------------------------------------------- "is it baked?"
def baked_kinds(obj) -> list[str]:
    """Kinds ``obj`` holds a bake of its own of (stale or not), in registry order."""
    if not metadata.has_any(obj):
        return []
    return [k for k, p in PRODUCTS.items() if p.writer.is_baked(obj)]


def is_baked(obj, kind: str | None = None) -> bool:
    """The one "is it baked?" predicate: ``obj`` has metadata and stored data of its own of
    ``kind`` (any product when None). Copies and linked duplicates that merely see another
    object's data are not baked."""
    if not metadata.has_any(obj):
        return False
    if kind is not None:
        return stores_baked(get(kind).writer, obj)
    return any(stores_baked(p.writer, obj) for p in PRODUCTS.values())


def has_any_data(obj) -> bool:
    """Anything the add-on wrote for ``obj`` (metadata, a copy modifier, attributes)."""
    if metadata.has_any(obj):
        return True
    for p in PRODUCTS.values():
        if p.writer.modifier(obj) is not None:
            return True
        data = getattr(obj, "data", None)
        if getattr(obj, "type", None) == "MESH" and data is not None and p.writer.mesh_names(data):
            return True
    return False


def clear(obj) -> bool:
    """Remove every product's bake of ``obj`` (only what ``obj`` owns; see storage.owner)."""
    changed = False
    for p in PRODUCTS.values():
        changed = p.writer.clear(obj) or changed
    if changed:
        metadata.changed()
    return changed


@dataclasses.dataclass
class Status:
    """What the panels and ``obj.prt.status`` say about one product's bake on an object."""

    baked: bool
    stale: str            # why the bake is outdated, "" when it is not (or not baked)
    text: str             # one line: "Not baked" | "Stale: …" | "Baked: order 3, …"
    details: list         # further lines (storage, date, why a copy is not baked)


def status(obj, kind: str = DEFAULT_KIND) -> Status:
    p = get(kind)
    w = p.writer
    meta = w.metadata(obj)
    if meta is None:
        return Status(False, "", "Not baked", [])
    if not w.is_baked(obj):
        why = w.not_owned_reason(obj) or w.stale_reason(obj, meta) or "the baked data is missing"
        return Status(False, "", "Not baked", [why])
    reason = w.stale_reason(obj, meta) or ""
    if p.details is not None:
        details = p.details(meta)
    else:
        where = "the mesh" if meta.get("storage") == "mesh" else "a helper mesh (modifiers)"
        details = [f"{meta.get('vertex_count')} vertices, stored on {where}"]
        if meta.get("date"):
            details.append(f"Baked {meta['date']}")
    text = f"Stale: {reason}" if reason else f"Baked: {p.summary(meta)}"
    return Status(True, reason, text, details)


# ---------------------------------------------------------------- file life cycle
def _holders(obj):
    for p in PRODUCTS.values():
        st = p.writer.storage(obj)
        if st is not None:
            yield obj, st.holder, p.kind


def after_load(data):
    """New session ids after a file load: re-stamp every owner tag (storage.owner, rule 3)."""
    owner.new_session()
    triples = [t for obj in data.objects if obj.library is None and metadata.has_any(obj)
               for t in _holders(obj)]
    owner.restamp(triples)


def before_save(data):
    """Owner tags carry their owner's current name into the file (renames survive reloads);
    the products' images (``before_save`` hooks: LDPRT's band images) and the transfer
    previews' lighting image are packed with their current pixels."""
    owner.refresh_names(data)
    for p in PRODUCTS.values():
        if p.before_save is not None:
            p.before_save()
    sh_image.pack()


def forget():
    """Drop every product's memory-only caches (``forget`` hooks; file loads, undo)."""
    for p in PRODUCTS.values():
        if p.forget is not None:
            p.forget()
