"""The LDPRT preview's band images: per SH band l one small float lat-long image holding
``T_l(s)`` of the current world lighting (``core/ldprt_attrs.py``: 64×32 in Blender's equirect
mapping with a one-texel border, i.e. 66×34 texels), world frame, shared by every LDPRT
preview in the file.

:func:`fill` writes them (``foreach_set``; skipped when the lighting and the images are the
ones last written); :mod:`addon.handlers` calls it through the preview's ``apply`` whenever the
world, its Mapping rotation, its strength or a Sun changes. The images are generated float
images (32-bit on the GPU, Non-Color); :func:`pack` embeds their current pixels before a save
so a file renders right even where the add-on is not installed.
"""
from __future__ import annotations

import hashlib
import time

import bpy
import numpy as np

from ....core import ldprt_attrs

PREFIX = ".PRT LDPRT T"          # ".PRT LDPRT T0", ".PRT LDPRT T1", ...: hidden from ID menus
TAG = "prt_ldprt_band"
WIDTH = ldprt_attrs.BAND_W
HEIGHT = ldprt_attrs.BAND_H + 2 * ldprt_attrs.BAND_PAD

_filled: dict = {}     # band -> (image session_uid, lighting digest) last written
stats = {"fills": 0, "last_ms": 0.0}


def name(band: int) -> str:
    return f"{PREFIX}{int(band)}"


def _valid(img) -> bool:
    return (img is not None and tuple(img.size) == (WIDTH, HEIGHT) and img.is_float
            and img.get(TAG) is not None)


def image(band: int, create: bool = True):
    """The band image of ``band`` (created when missing or unusable)."""
    img = bpy.data.images.get(name(band))
    if _valid(img) or not create:
        return img if _valid(img) else None
    if img is not None:
        img.name = name(band) + " (old)"
    img = bpy.data.images.new(name(band), WIDTH, HEIGHT, alpha=True, float_buffer=True)
    img[TAG] = int(band)
    img.colorspace_settings.name = "Non-Color"
    if hasattr(img, "use_half_precision"):
        img.use_half_precision = False
    img.alpha_mode = "STRAIGHT"
    return img


def ensure(order: int) -> list:
    return [image(l) for l in range(int(order))]


def existing() -> list:
    """The band images present, in band order (stops at the first missing band)."""
    out = []
    while True:
        img = image(len(out), create=False)
        if img is None:
            return out
        out.append(img)


def _digest(L) -> str:
    return hashlib.blake2b(np.ascontiguousarray(L, dtype=np.float64).tobytes(), digest_size=8).hexdigest()


def fill(L_world, force: bool = False) -> bool:
    """Write ``T_l`` of world lighting ``L_world`` (n², 3) into every band image present.
    Returns True when something was written."""
    imgs = existing()
    if not imgs:
        return False
    order = len(imgs)
    L = np.zeros((order * order, 3))
    src = np.asarray(L_world, dtype=np.float64)
    k = min(order * order, src.shape[0])
    L[:k] = src[:k, :3]
    dig = _digest(L)
    todo = [l for l, img in enumerate(imgs) if force or _filled.get(l) != (img.session_uid, dig)]
    if not todo:
        return False
    t0 = time.perf_counter()
    texels = ldprt_attrs.band_texels(L, order)
    for l in todo:
        img = imgs[l]
        img.pixels.foreach_set(texels[l])
        img.update()
        _filled[l] = (img.session_uid, dig)
    stats["fills"] += 1
    stats["last_ms"] = (time.perf_counter() - t0) * 1e3
    return True


def forget():
    """Forget what was written (after undo, file load)."""
    _filled.clear()


def pack():
    """Embed the band images' current pixels (before a save)."""
    for img in existing():
        try:
            img.pack()
        except RuntimeError:
            pass
