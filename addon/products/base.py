"""What a product folder declares: :class:`BlenderProduct`, one per kind, listed by the
registry (:mod:`addon.products`). Product folders import this module, never the registry itself
(the registry imports them)."""
from __future__ import annotations

import dataclasses
from typing import Callable

from ...core import products as core_products


@dataclasses.dataclass(frozen=True)
class BlenderProduct:
    """The Blender side of one core product (``core.products.PRODUCTS[kind]``).

    writer: its storage (:class:`addon.storage.writer.Writer`: write, read, remove and
    staleness of its own layout only); preview: its node-group entry (``build``, ``write_inputs``,
    ``attribute_count``; see :mod:`addon.products.sh_transfer.preview`); exporter: its
    :class:`addon.export.Exporter`; make_job / settings_type / entry: how the shared runner
    (:mod:`addon.runner`) bakes and records it; summary / details: the panels' status lines;
    before_save / forget: optional file-save and memo hooks (band images, caches); modules:
    its modules with ``register()`` / ``unregister()``; cli: its command-line stage."""

    kind: str
    label: str
    writer: object
    preview: object
    exporter: object
    make_job: Callable       # (meshes, core settings, log) -> core.jobs.ChunkedJob
    settings_type: type      # the core settings dataclass
    entry: Callable          # (inp, result, settings dict) -> the product's metadata keys
    summary: Callable        # (metadata entry) -> "order 3, shadowed, 256 samples"
    details: Callable | None = None   # (metadata entry) -> status lines (None: the vertex products')
    before_save: Callable | None = None   # () -> None, before a .blend is saved (pack images)
    forget: Callable | None = None        # () -> None, drop memory-only caches (loads, undo)
    modules: tuple = ()      # its modules with register()/unregister() (addon/registration.py)
    cli: object = None       # its command-line stage (addon/cli.py: add_arguments, check, ...)

    @property
    def core(self):
        return core_products.get(self.kind)

    @property
    def fields(self) -> tuple:
        """The core settings table (``core.settings.Field``) the UI and CLI are generated from."""
        return tuple(self.core.FIELDS)

