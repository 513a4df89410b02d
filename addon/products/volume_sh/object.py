"""Light Probe Volume objects as PRT probe grids (product ``volume_sh``).

A probe volume is Blender's own Light Probe object of type ``VOLUME`` (``'GRID'`` before 4.1);
its resolution is ``resolution_x/y/z`` (5.x) or ``grid_resolution_x/y/z`` (4.x). The PRT
probes sit **where EEVEE puts its samples**: ``N`` per axis at local ``(i + 1)/(N + 1)·2 − 1``
of the object's unit box (shader ``lightprobe_volume_grid_sample_position``), one spacing
inside each face. The core's grid is inclusive (``bounds_min + i · spacing``), so the bounds
handed to :class:`core.volume.VolumeSettings` are the world positions of the first and the
last sample: local ``±(N − 1)/(N + 1)`` per axis.

The core grid is axis-aligned in the world: a volume object whose world matrix rotates (or
shears) the box is refused with a clear message; scale and translation are fine.
"""
from __future__ import annotations

import bpy
import numpy as np

VOLUME_TYPES = ("VOLUME", "GRID")  # 4.1+ / before 4.1
_RES_ATTRS = (("resolution_x", "resolution_y", "resolution_z"),
              ("grid_resolution_x", "grid_resolution_y", "grid_resolution_z"))
AXIS_TOLERANCE = 1e-6  # |off-diagonal| / |diagonal| of the world matrix accepted as "not rotated"


def is_volume(obj) -> bool:
    """``obj`` is a Light Probe Volume object."""
    return (getattr(obj, "type", None) == "LIGHT_PROBE" and obj.data is not None
            and getattr(obj.data, "type", None) in VOLUME_TYPES)


def describe(obj) -> str:
    """What ``obj`` is, for messages ("a mesh", "a Light Probe Sphere", ...)."""
    t = getattr(obj, "type", None)
    if t == "LIGHT_PROBE":
        return f"a Light Probe {str(getattr(obj.data, 'type', '?')).title()}"
    if not t:
        return "not an object"
    word = str(t).lower().replace("_", " ")
    return f"{'an' if word[0] in 'aeiou' else 'a'} {word} object"  # "an empty object", "a curve object"


def not_volume_reason(obj) -> str | None:
    """Why ``obj`` cannot be a PRT probe volume, or None."""
    if obj is None:
        return "no object given"
    if not is_volume(obj):
        return (f"{obj.name!r} is {describe(obj)}, not a Light Probe Volume "
                "(Add ▸ Light Probe ▸ Volume)")
    return None


def resolution(obj) -> tuple[int, int, int]:
    lp = obj.data
    for names in _RES_ATTRS:
        if all(hasattr(lp, n) for n in names):
            return tuple(int(getattr(lp, n)) for n in names)
    raise ValueError(f"{obj.name!r}: cannot read the Light Probe Volume's resolution")


def sample_local(res) -> np.ndarray:
    """``(3,)`` local coordinate of the last sample per axis: ``(N − 1)/(N + 1)``."""
    n = np.asarray(res, dtype=np.float64)
    return (n - 1.0) / (n + 1.0)


def grid(obj, matrix_world=None) -> tuple[tuple, tuple]:
    """``(bounds, resolution)`` of the core grid for a volume object (``ValueError`` when the
    object is not a volume or its box is rotated)."""
    why = not_volume_reason(obj)
    if why:
        raise ValueError(why)
    m = np.array(obj.matrix_world if matrix_world is None else matrix_world, dtype=np.float64)
    lin, t = m[:3, :3], m[:3, 3]
    diag = np.abs(np.diag(lin))
    if np.any(diag < 1e-12) or np.any(np.abs(lin - np.diag(np.diag(lin))) > AXIS_TOLERANCE * diag.max()):
        raise ValueError(f"{obj.name!r}: PRT probe volumes are axis-aligned in the world; clear the "
                         "volume object's rotation (Alt+R) — scale and location are fine")
    res = resolution(obj)
    half = sample_local(res) * np.diag(lin)
    lo, hi = t - half, t + half
    bounds = tuple(float(v) for v in np.minimum(lo, hi)) + tuple(float(v) for v in np.maximum(lo, hi))
    return bounds, res


def signature(obj) -> dict:
    """What the bake depends on in the object itself: bounds and resolution (staleness)."""
    bounds, res = grid(obj)
    return {"bounds": [round(b, 6) for b in bounds], "resolution": list(res)}


def add(context, name="PRT Volume", location=(0.0, 0.0, 0.0), scale=(1.0, 1.0, 1.0), resolution=(4, 4, 4)):
    """A new Light Probe Volume object linked to the scene's collection (tests, scripts)."""
    types = {i.identifier for i in bpy.types.LightProbe.bl_rna.properties["type"].enum_items}
    lp = bpy.data.lightprobes.new(name, "VOLUME" if "VOLUME" in types else "GRID")
    obj = bpy.data.objects.new(name, lp)
    obj.location, obj.scale = location, scale
    context.scene.collection.objects.link(obj)
    for names in _RES_ATTRS:
        if all(hasattr(lp, n) for n in names):
            for n, v in zip(names, resolution):
                setattr(lp, n, int(v))
            break
    return obj
