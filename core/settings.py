"""Bake settings declared once: one field table per product feeds its dataclass, the Blender
property group and both command lines.

A product module lists its settings as a tuple of :class:`Field`. From that one table:

- the product's settings dataclass takes its defaults (:func:`defaults`), and its
  ``validate()`` holds every rule (ranges from the table via :func:`check_ranges`, cross-field
  rules such as mode ↔ bounces written once, in the product);
- ``addon/settings_props.py`` builds ``bpy.props`` annotations (enum identifiers are the core
  values upper-cased; ``ui_default`` where the UI's default differs);
- :func:`add_arguments` adds ``--name`` options to an ``argparse`` parser for ``core.cli`` and
  the headless Blender CLI; :func:`from_namespace` collects the given ones back;
- :func:`validated` runs a settings object's ``validate()`` once on the way down: where the
  settings are built (the add-on's runner, a command line) and again in each job constructor,
  which then takes an object validated since its last change as it is.

Kept bpy-free so the table is tested without Blender.
"""
from __future__ import annotations

import argparse
import copy
import dataclasses
import weakref
from typing import Any, Iterable

import numpy as np


@dataclasses.dataclass(frozen=True)
class Field:
    """One setting of a product.

    name : attribute name (snake_case); ``--name-with-dashes`` on the command line.
    type : ``int``, ``float``, ``str`` (an enum when ``choices`` is set) or ``bool``.
    default : the core default. ``None`` means "derived in ``validate()``" (e.g. bounces from
        the mode); the UI then uses ``ui_default``.
    choices : for enums, ``((value, label, description), ...)``.
    minimum, maximum : hard limits, checked by :func:`check_ranges` and used by the UI;
        ``soft_maximum`` only limits the UI slider.
    ui, cli : whether the field appears in the Blender property group / on the command lines.
    cli_note : appended to ``description`` in the command-line help only (what only a command
        line does, e.g. a mode derived from other options); the UI tooltip is ``description``.
    """

    name: str
    type: type
    default: Any
    label: str
    description: str
    choices: tuple = ()
    minimum: float | None = None
    maximum: float | None = None
    soft_maximum: float | None = None
    ui: bool = True
    cli: bool = True
    ui_default: Any = None
    cli_note: str = ""

    @property
    def values(self) -> tuple:
        return tuple(c[0] for c in self.choices)

    @property
    def option(self) -> str:
        return "--" + self.name.replace("_", "-")

    @property
    def effective_ui_default(self):
        return self.default if self.ui_default is None else self.ui_default


def tracing_fields(chunk_rays: int) -> tuple:
    """The fields every ray-tracing product shares (threads, rays per chunk of work, ray
    backend), one definition for all of them; ``chunk_rays`` is the product's default."""
    return (
        Field("workers", int, 0, "Workers", "threads (0 = all cores)", minimum=0, ui=False),
        Field("chunk_rays", int, chunk_rays, "Chunk rays", "rays per chunk of work", minimum=1, ui=False, cli=False),
        Field("backend", str, "auto", "Ray backend", "ray tracer",
              choices=(("auto", "Auto", "embreex where installed, else the numpy tracer"),
                       ("embree", "Embree", "embreex"), ("numpy", "NumPy", "pure-numpy BVH (slow)")),
              ui=False),
    )


def defaults(fields: Iterable[Field]) -> dict:
    return {f.name: f.default for f in fields}


def check_ranges(obj, fields: Iterable[Field]) -> None:
    """Type, choice and range checks of every field of ``obj`` (None = derived, skipped)."""
    import numbers

    for f in fields:
        v = getattr(obj, f.name)
        if v is None:
            continue
        if f.choices:
            if v not in f.values:
                raise ValueError(f"unknown {f.name} {v!r}; use one of {', '.join(f.values)}")
            continue
        if f.type is int:
            if isinstance(v, bool) or not isinstance(v, numbers.Integral):
                raise ValueError(f"{f.name} must be an integer, got {v!r}")
        elif f.type is float:
            if isinstance(v, bool) or not isinstance(v, numbers.Real) or v != v:
                raise ValueError(f"{f.name} must be a number, got {v!r}")
        if f.minimum is not None and v < f.minimum or f.maximum is not None and v > f.maximum:
            lo = "" if f.minimum is None else f.minimum
            hi = "" if f.maximum is None else f.maximum
            raise ValueError(f"{f.name} must be in {lo}..{hi}, got {v!r}")


def add_arguments(parser: argparse.ArgumentParser, fields: Iterable[Field], *, keep_defaults: bool = True,
                  skip: Iterable[str] = ()) -> None:
    """Add ``--name`` options for every CLI field.

    keep_defaults : ``True`` gives each option the core default; ``False`` defaults every
        option to ``None`` ("not given"), for front ends that fill the rest from elsewhere
        (the Blender CLI takes the scene's settings).
    """
    skip = set(skip)
    for f in fields:
        if not f.cli or f.name in skip:
            continue
        default = f.default if keep_defaults else None
        kw: dict[str, Any] = {"dest": f.name, "default": default,
                              "help": f.description + (f" ({f.cli_note})" if f.cli_note else "")}
        if f.type is bool:
            kw["action"] = argparse.BooleanOptionalAction
        elif f.choices:
            kw["choices"] = f.values
        else:
            kw["type"] = f.type
        if f.default is not None and f.type is not bool:
            kw["help"] += f" (default: {f.default})"
        parser.add_argument(f.option, **kw)


def from_namespace(ns: argparse.Namespace, fields: Iterable[Field]) -> dict:
    """``{name: value}`` of the CLI fields that were given (not None)."""
    return {f.name: getattr(ns, f.name) for f in fields
            if f.cli and getattr(ns, f.name, None) is not None}


# ---------------------------------------------------------------- validate once
# id(settings) -> (weak reference, the values validated): kept beside the object, not in it, so
# ``vars(settings)``, ``==`` and ``repr`` stay the dataclass's own
_VALIDATED: dict = {}


def _same(a: dict, b: dict) -> bool:
    if a.keys() != b.keys():
        return False
    for k, x in a.items():
        y = b[k]
        try:
            if type(x) is not type(y) or not bool(x == y):
                return False
        except (TypeError, ValueError):   # arrays (e.g. a volume's bounds)
            if not np.array_equal(x, y):
                return False
    return True


def validated(settings):
    """``settings`` after its ``validate()`` (which checks every rule and normalises in place,
    e.g. mode ↔ bounces), run only when needed: an object this function validated before and
    whose values have not changed since is returned as it is, without a second check.

    The settings of one bake are validated once: where they are built (the add-on's runner
    before the extraction, a command line before the work) this is called, and each core job
    constructor calls it again on the object it is given — a no-op for that validated object,
    the one check for a raw one from the core API. A value changed after validation (or a
    copy) is checked again."""
    mark = _VALIDATED.get(id(settings))
    if mark is not None and mark[0]() is settings and _same(mark[1], vars(settings)):
        return settings
    out = settings.validate()
    key = id(out)
    if key not in _VALIDATED or _VALIDATED[key][0]() is not out:
        weakref.finalize(out, _VALIDATED.pop, key, None)
    _VALIDATED[key] = (weakref.ref(out), copy.deepcopy(vars(out)))
    return out
