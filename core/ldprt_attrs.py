"""How LDPRT lobes are stored in vec4 attributes and how the preview's band images are laid out
(bpy-free; the Blender side is ``addon/products/ldprt/writer.py`` and ``preview.py``).

Attributes (POINT ``FLOAT_COLOR``, glTF ``VEC4`` ``_PRT_LDPRT_{K}_{J}``), per lobe ``k`` and
``j = 0 .. max(n, 3) − 1`` (n = SH order = bands)::

    _prt_ldprt_{k}_{j}.xyz = (z[k, j, r], z[k, j, g], z[k, j, b])   band j's RGB coefficient (0 for j ≥ n)
    _prt_ldprt_{k}_{j}.w   = axis_ts[k, j]                          tangent-space axis component (j < 3; else 0)

``axis_ts = (a·T, a·B, a·N)`` in the rest pose's tangent frame (:mod:`core.tangents`), so the
shader gets the world axis from a Normal Map node (tangent space). One lobe is one vec4 per
band: ``lobes · max(n, 3)`` attributes (order 4, 3 lobes: 12; plus EEVEE's tangent: 13 of 14).
``_prt_ldprt_error`` (POINT ``FLOAT``) is the per-vertex relative fit error.

Band images (one per band l, shared by every LDPRT object, world frame): ``T_l(s) =
c_l Σ_m L_lm Y_lm(s)`` (:func:`core.ldprt.band_lighting`) on a 64×32 lat-long grid in Blender's
equirect mapping (:func:`core.envmap.equirect_uv`: ``u = 0.5 − atan2(y, x)/2π``, ``v = 0.5 +
atan2(z, hypot(x, y))/π``), stored with one extra row beyond each pole, i.e. 64×(32+2) texels:
the extra rows hold the directions half a texel *across* the pole (latitude ±(90° + 2.8°), i.e.
the row next to the pole seen from the opposite azimuth). The shader looks the image up with an
Environment Texture node (Linear; Blender samples equirect environment textures without
mipmaps, so the u seam shows no artefact, and wraps u) at the direction whose latitude is
``λ' = λ · 32/34``, which lands on ``v' = (32 v + 1)/34``: the bilinear lookup is continuous over
the poles too. Measured lookup error of a band-3 function: ≤ 1.6 % of its peak anywhere (the
plain 64×32 image: 7 % within 2° of the poles, where v is clamped).
"""
from __future__ import annotations

import math
import re

import numpy as np

from . import sh

PATTERN = "_prt_ldprt_{k}_{j}"
ERROR_ATTR = "_prt_ldprt_error"
UV_NAME = "_prt_ldprt_uv"        # the generated UV map of meshes without one
NAME_RE = re.compile(r"^_prt_ldprt_(\d+)_(\d+)$")
MAX_LOBES = 4
BAND_W, BAND_H, BAND_PAD = 64, 32, 1


def per_lobe(order: int) -> int:
    """vec4 attributes per lobe: one per band, at least 3 (the axis needs three w slots)."""
    return max(int(order), 3)


def attribute_count(order: int, lobes: int) -> int:
    return int(lobes) * per_lobe(order)


def name(k: int, j: int) -> str:
    return PATTERN.format(k=int(k), j=int(j))


def names(order: int, lobes: int) -> list[str]:
    """Lobe-major, band ascending: ``_prt_ldprt_0_0 .. _prt_ldprt_0_{m-1}, _prt_ldprt_1_0 ..``."""
    return [name(k, j) for k in range(int(lobes)) for j in range(per_lobe(order))]


def owns(attr_name: str) -> bool:
    return attr_name == ERROR_ATTR or NAME_RE.match(attr_name) is not None


def pack(axes_ts, zh) -> dict[str, np.ndarray]:
    """``axes_ts (V, K, 3)``, ``zh (V, K, n, 3)`` → ``{name: (V*4,) float32}`` (``foreach_set``)."""
    a = np.asarray(axes_ts, dtype=np.float32)
    z = np.asarray(zh, dtype=np.float32)
    if a.ndim != 3 or a.shape[2] != 3 or z.ndim != 4 or z.shape[3] != 3 or z.shape[:2] != a.shape[:2]:
        raise ValueError(f"axes (V, K, 3) and zh (V, K, n, 3) expected, got {a.shape} and {z.shape}")
    V, K, n, _ = z.shape
    out = {}
    for k in range(K):
        for j in range(per_lobe(n)):
            buf = np.zeros((V, 4), np.float32)
            if j < n:
                buf[:, :3] = z[:, k, j, :]
            if j < 3:
                buf[:, 3] = a[:, k, j]
            out[name(k, j)] = buf.reshape(-1)
    return out


def unpack(arrays: dict, vertex_count: int, order: int, lobes: int):
    """Inverse of :func:`pack`: ``(axes_ts (V, K, 3), zh (V, K, n, 3))`` float32."""
    V, K, n = int(vertex_count), int(lobes), int(order)
    axes = np.zeros((V, K, 3), np.float32)
    zh = np.zeros((V, K, n, 3), np.float32)
    for k in range(K):
        for j in range(per_lobe(n)):
            nm = name(k, j)
            if nm not in arrays:
                raise ValueError(f"attribute {nm!r} is missing")
            buf = np.asarray(arrays[nm], dtype=np.float32).reshape(-1)
            if buf.size != 4 * V:
                raise ValueError(f"attribute {nm!r} has {buf.size} values, expected {4 * V}")
            buf = buf.reshape(V, 4)
            if j < n:
                zh[:, k, j, :] = buf[:, :3]
            if j < 3:
                axes[:, k, j] = buf[:, 3]
    return axes, zh


# ---------------------------------------------------------------- band images
LAT_SCALE = BAND_H / (BAND_H + 2 * BAND_PAD)   # λ' = λ · 32/34: the shader's latitude remap


def band_uv(dirs) -> np.ndarray:
    """(N, 3) directions → (N, 2) texture coordinates in the band image (what the shader's
    remapped Environment Texture lookup gives; u wraps)."""
    from . import envmap

    uv = envmap.equirect_uv(dirs)
    H, P = BAND_H, BAND_PAD
    return np.stack([uv[:, 0], (uv[:, 1] * H + P) / (H + 2 * P)], axis=1)


def _texel_dirs() -> np.ndarray:
    """Directions of the texels (W·(H+2), 3), bottom row first (Blender's order). The rows
    beyond a pole continue over it (cos(lat) < 0 turns the azimuth by π)."""
    W, H, P = BAND_W, BAND_H, BAND_PAD
    u = (np.arange(W) + 0.5) / W
    v = (np.arange(-P, H + P) + 0.5) / H
    uu, vv = np.meshgrid(u, v)
    phi = (0.5 - uu.ravel()) * 2.0 * math.pi
    lat = (vv.ravel() - 0.5) * math.pi
    c = np.cos(lat)
    return np.stack([c * np.cos(phi), c * np.sin(phi), np.sin(lat)], axis=1)


_basis_memo: dict = {}


def _texel_basis(order: int) -> np.ndarray:
    Y = _basis_memo.get(order)
    if Y is None:
        Y = sh.eval_basis(_texel_dirs(), order)
        _basis_memo[order] = Y
    return Y


def band_texels(light, order: int) -> np.ndarray:
    """``(order, W·(H+2)·4) float32`` RGBA texels (alpha 1) of the band images for world
    lighting ``light`` (≥ order² rows, RGB), ready for ``image.pixels.foreach_set``."""
    L = np.zeros((order * order, 3))
    src = np.asarray(light, dtype=np.float64)
    k = min(order * order, src.shape[0])
    L[:k] = src[:k, :3]
    Y = _texel_basis(order)
    npx = Y.shape[0]
    out = np.ones((order, npx, 4), np.float32)
    for l in range(order):
        sl = slice(l * l, (l + 1) * (l + 1))
        out[l, :, :3] = math.sqrt(4.0 * math.pi / (2 * l + 1)) * (Y[:, sl] @ L[sl])
    return out.reshape(order, -1)


def sample_bands(texels, dirs) -> np.ndarray:
    """CPU emulation of the shader's bilinear lookup: texels (order, ...) → (N, order, 3)."""
    W, H = BAND_W, BAND_H + 2 * BAND_PAD
    t = np.asarray(texels, dtype=np.float64).reshape(-1, H, W, 4)[..., :3]
    uv = band_uv(dirs)
    x = uv[:, 0] * W - 0.5                        # u wraps (repeat)
    y = np.clip(uv[:, 1] * H - 0.5, 0, H - 1)
    x0 = np.floor(x).astype(int)
    y0 = np.minimum(np.floor(y).astype(int), H - 2)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    xa, xb = x0 % W, (x0 + 1) % W
    out = np.empty((len(uv), t.shape[0], 3))
    for l in range(t.shape[0]):
        a = t[l]
        out[:, l] = ((a[y0, xa] * (1 - fx) + a[y0, xb] * fx) * (1 - fy)
                     + (a[y0 + 1, xa] * (1 - fx) + a[y0 + 1, xb] * fx) * fy)
    return out
