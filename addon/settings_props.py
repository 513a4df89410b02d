"""``bpy.props`` from a product's settings table (:mod:`core.settings`), and back.

:func:`annotations` turns every ``Field`` with ``ui=True`` into a property: ints and floats
with the table's limits (``soft_maximum`` limits the slider), enums whose identifiers are the
core values upper-cased (``"shadowed"`` → ``"SHADOWED"``), the UI default
(``Field.effective_ui_default``: e.g. bounces 1, so choosing Interreflected bakes one bounce).
:func:`values` reads a property group back into core spelling. Nothing else lists the fields.
"""
from __future__ import annotations

import bpy


def _tooltip(text: str) -> str:
    return text[:1].upper() + text[1:] if text else text


def enum_id(value: str) -> str:
    return str(value).upper()


def field(fields, name: str):
    """The ``Field`` called ``name`` of a settings table."""
    for f in fields:
        if f.name == name:
            return f
    raise KeyError(f"no setting {name!r} in the table")


def prop(field, **overrides):
    """The ``bpy.props`` definition of one field; ``overrides`` replace the generated keywords
    (an operator's own label, or ``min=0`` where a bad value must reach ``validate()`` and be
    reported instead of clamped); an override of None drops that keyword."""
    kw = {"name": field.label, "description": _tooltip(field.description)}
    default = field.effective_ui_default
    if field.choices:
        items = tuple((enum_id(v), label, _tooltip(desc)) for v, label, desc in field.choices)
        return bpy.props.EnumProperty(items=items, **_merged({"default": enum_id(default), **kw}, overrides))
    if field.type is bool:
        return bpy.props.BoolProperty(**_merged({"default": bool(default), **kw}, overrides))
    limits = {}
    if field.minimum is not None:
        limits["min"] = field.minimum
    if field.maximum is not None:
        limits["max"] = field.maximum
    if field.soft_maximum is not None:
        limits["soft_max"] = field.soft_maximum
    if field.type is int:
        limits = {k: int(v) for k, v in limits.items()}
        return bpy.props.IntProperty(**_merged({"default": int(default or 0), **limits, **kw}, overrides))
    if field.type is float:
        return bpy.props.FloatProperty(**_merged({"default": float(default or 0.0), **limits, **kw}, overrides))
    return bpy.props.StringProperty(**_merged({"default": str(default or ""), **kw}, overrides))


def _merged(kw: dict, overrides: dict) -> dict:
    out = {**kw, **overrides}
    return {k: v for k, v in out.items() if v is not None}


def annotations(fields) -> dict:
    """``{name: bpy.props definition}`` of the UI fields, for a ``PropertyGroup``."""
    return {f.name: prop(f) for f in fields if f.ui}


def values(group, fields) -> dict:
    """``{name: core value}`` of the UI fields of a property group built by :func:`annotations`."""
    out = {}
    for f in fields:
        if not f.ui:
            continue
        v = getattr(group, f.name)
        if f.choices:
            by_id = {enum_id(c): c for c in f.values}
            v = by_id[v]
        out[f.name] = v
    return out
