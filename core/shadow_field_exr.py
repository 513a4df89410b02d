"""Shadow fields as OpenEXR images plus a JSON sidecar (what the Blender layer stores and engines read).

Per caster ``NAME`` in one folder (written together with :func:`core.fileio.staged_dir`, so a
failed write leaves the previous set)::

    NAME.shadow.json          the sidecar: metadata, the PCA means and bases, the image names
    NAME.shadow_ao.exr        R = ao_slope, G = ao_visibility, B = A = 0
    NAME.shadow_prv_K.exr     RGBA = PRV PCA weights 4K … 4K+3 (zero-padded)
    NAME.shadow_mom_K.exr     RGBA = moment PCA weights 4K … 4K+3 (zero-padded)

Image layout: the six cube faces of :mod:`core.envmap`'s ``cube6`` side by side, ``(N, 6N)``,
face ``f`` (+X, −X, +Y, −Y, +Z, −Z) in columns ``f·N … f·N + N − 1``, row 0 = the face's top
row; 32-bit float, linear (non-colour) data. The sidecar's ``runtime`` entry spells out the
formula (``docs/shadows.md``).
"""
from __future__ import annotations

import json
import math
import os

import numpy as np

from . import fileio, imageio, sh
from .shadow_field import KIND, ShadowField

SIDECAR = "{name}.shadow.json"
FORMAT = "prt-shadow-field-exr-1"


def _to_image(table: np.ndarray) -> np.ndarray:
    """(6, N, N, C) → (N, 6N, C)."""
    t = np.asarray(table, dtype=np.float32)
    return np.concatenate(list(t), axis=1)


def _from_image(img: np.ndarray, n: int) -> np.ndarray:
    """(N, 6N, C) → (6, N, N, C)."""
    return np.stack([img[:, f * n:(f + 1) * n] for f in range(6)])


def _groups(weights: np.ndarray) -> list:
    """(6, N, N, P) → RGBA tables of 4 weights each (the last zero-padded)."""
    P = weights.shape[-1]
    out = []
    for k in range(int(math.ceil(P / 4))):
        g = np.zeros(weights.shape[:-1] + (4,), dtype=np.float32)
        part = weights[..., 4 * k:4 * k + 4]
        g[..., :part.shape[-1]] = part
        out.append(g)
    return out


def image_names(name: str, P: int, PM: int) -> dict:
    return {"ao": f"{name}.shadow_ao.exr",
            "prv": [f"{name}.shadow_prv_{k}.exr" for k in range(int(math.ceil(P / 4)))],
            "mom": [f"{name}.shadow_mom_{k}.exr" for k in range(int(math.ceil(PM / 4)))]}


def sidecar(field: ShadowField, name: str) -> dict:
    """The JSON sidecar of ``field`` (everything but the per-direction images)."""
    P, PM = field.prv_basis.shape[0], field.mom_basis.shape[0]
    meta = {k: v for k, v in field.metadata.items() if k != "name"}
    return {"format": FORMAT, "product": KIND, "name": name, "convention": sh.convention(),
            "order": field.order, "center": [float(c) for c in field.center], "radius": float(field.radius),
            "resolution": int(field.ao_slope.shape[1]), "pca": int(P), "moment_pca": int(PM),
            "images": image_names(name, P, PM),
            "layout": "cube6 faces +X,-X,+Y,-Y,+Z,-Z side by side (N rows, 6N columns), row 0 = top; "
                      "directions from the caster's centre to the receiver in the caster's object frame",
            "prv_mean": field.prv_mean.astype(float).tolist(), "prv_basis": field.prv_basis.astype(float).tolist(),
            "mom_mean": field.mom_mean.astype(float).tolist(), "mom_basis": field.mom_basis.astype(float).tolist(),
            "runtime": "u = min(1, (radius*scale/d)^2), w = direction to the receiver in the caster frame; "
                       "[a, b] = prv_mean + sum_p prv_weight_p(w) prv_basis[p]; occlusion = a u^2 + b u; "
                       "lost irradiance of a receiver facing the caster = occlusion . L_caster_frame; "
                       "attenuation = 1 - lost / unshadowed irradiance (docs/shadows.md)",
            "metadata": meta}


def write_images(folder, name: str, field: ShadowField) -> list[str]:
    """Write the sidecar and images of ``field`` into ``folder`` (created if needed, checked
    first). Returns the file names written."""
    folder = os.fspath(folder)
    problem = fileio.folder_problem(folder)
    if problem:
        raise ValueError(problem)
    os.makedirs(folder, exist_ok=True)
    doc = sidecar(field, name)
    files = []
    with fileio.staged_dir(folder) as tmp:
        ao = np.stack([field.ao_slope, field.ao_visibility, np.zeros_like(field.ao_slope),
                       np.zeros_like(field.ao_slope)], axis=-1)
        imageio.write_exr(os.path.join(tmp, doc["images"]["ao"]), _to_image(ao))
        files.append(doc["images"]["ao"])
        for key, weights in (("prv", field.prv_weights), ("mom", field.mom_weights)):
            for fname, g in zip(doc["images"][key], _groups(weights)):
                imageio.write_exr(os.path.join(tmp, fname), _to_image(g))
                files.append(fname)
        side = SIDECAR.format(name=name)
        with open(os.path.join(tmp, side), "w", encoding="utf-8") as fh:
            json.dump(doc, fh, indent=1)
        files.append(side)
    return files


def field_from_sidecar(doc: dict, images: dict) -> ShadowField:
    """Rebuild a :class:`ShadowField` from a sidecar and its images, given as
    ``{file name: (N, 6N, 4) float32 pixels, row 0 = top}``."""
    if doc.get("format") != FORMAT:
        raise ValueError(f"not a PRT shadow-field sidecar (format {doc.get('format')!r}, expected {FORMAT})")
    n, P, PM = int(doc["resolution"]), int(doc["pca"]), int(doc["moment_pca"])
    names = doc["images"]

    def table(key, count):
        parts = [_from_image(np.asarray(images[f], dtype=np.float32)[..., :4], n) for f in names[key]]
        return np.concatenate(parts, axis=-1)[..., :count]

    ao = _from_image(np.asarray(images[names["ao"]], dtype=np.float32), n)
    return ShadowField(int(doc["order"]), np.array(doc["center"], dtype=np.float64), float(doc["radius"]),
                       ao[..., 0].copy(), ao[..., 1].copy(), np.array(doc["prv_mean"], dtype=np.float32),
                       np.array(doc["prv_basis"], dtype=np.float32), table("prv", P), dict(doc["metadata"]),
                       np.array(doc["mom_mean"], dtype=np.float32), np.array(doc["mom_basis"], dtype=np.float32),
                       table("mom", PM))


def read_images(folder, name: str) -> ShadowField:
    """Read what :func:`write_images` wrote (``ValueError`` naming the file when something is off)."""
    folder = os.fspath(folder)
    path = os.path.join(folder, SIDECAR.format(name=name))
    try:
        with open(path, encoding="utf-8") as fh:
            doc = json.load(fh)
    except (OSError, ValueError) as ex:
        raise ValueError(f"could not read shadow-field sidecar {path}: {ex}") from None
    files = [doc["images"]["ao"], *doc["images"]["prv"], *doc["images"]["mom"]]
    images = {}
    for f in files:
        try:
            px, _ = imageio.read_exr_channels(os.path.join(folder, f))
        except FileNotFoundError:
            raise ValueError(f"shadow field {name!r}: image missing: {os.path.join(folder, f)}") from None
        images[f] = np.stack([px[c] for c in ("R", "G", "B", "A")], axis=-1)
    return field_from_sidecar(doc, images)
