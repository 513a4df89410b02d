"""OpenEXR images of a texel bake, with a JSON sidecar that says what every channel holds.

One target (a mesh's UV layout) becomes a set of single-part scanline EXR files (32-bit float by
default, row 0 = top, like every image of :mod:`core.imageio`) in one folder, plus
``STEM.prt.json``. ``STEM`` is the target name with characters other than letters, digits,
``._-`` replaced by ``_``. Layout (also ``docs/texels.md``):

``transfer`` (``packing="rgb"``, the default)
    ``STEM.T00.exr … STEM.T{n²-1}.exr``: file ``k`` holds SH coefficient ``k`` (flat index
    ``l² + l + m``) of the three colour channels as ``R, G, B``. A preview shades
    ``Σ_k L_k ⊙ T_k`` (``L_k`` the RGB lighting coefficient k): order 3 is 9 RGB images.
``transfer`` (``packing="rgba"``)
    Coefficient-major values ``j = 3k + c`` packed four per file: ``STEM.TP0.exr …`` file
    ``j // 4``, channel ``"RGBA"[j % 4]``; the last file is zero padded. Order 3 is 7 RGBA images.
``coverage``
    ``STEM.coverage.exr``, channel ``Y``: the texel classes 0..3 as floats (0 empty, 1 sampled,
    2 conservative edge texel, 3 margin copy).
LDPRT maps (when the bake has them), for lobe ``k`` (K lobes) and band ``l``:
    ``STEM.axis{k}.exr``: the tangent-space axis as a normal map, ``RGB = 0.5 · x + 0.5``
    (OpenGL, +Y = +v, what Blender's Normal Map node reads in Tangent Space); empty texels hold
    the flat normal (0.5, 0.5, 1). ``STEM.zh{k}_l{l}.exr``: the ZH coefficients ``z_klc`` as
    ``R, G, B``. ``STEM.error.exr``, channel ``Y``: the relative fit error.

The sidecar (``format`` ``"prt_baker.texel_images"``, ``version`` 1) lists every file and, per
channel, the array element it holds (``{"array": "transfer", "index": [k, c]}``), plus the
convention (:func:`core.sh.convention`), order, resolution, frame, packing, image convention and
the bake's metadata. :func:`read_images` rebuilds the arrays from it alone.
"""
from __future__ import annotations

import contextlib
import json
import os
import re

import numpy as np

from . import fileio, imageio, sh, uv_raster

FORMAT = "prt_baker.texel_images"
VERSION = 1
PACKINGS = ("rgb", "rgba")
CHANNELS = ("r", "g", "b")


def stem(name: str) -> str:
    """File-name stem of a target (letters, digits and ``._-`` kept, the rest ``_``)."""
    s = re.sub(r"[^A-Za-z0-9._-]", "_", str(name)).strip(".")
    return s or "target"


def transfer_layout(order: int, packing: str = "rgb") -> list[dict]:
    """``[{"part": str, "channels": {name: [coefficient, colour]}}]`` of the transfer images."""
    n2 = sh.num_coeffs(sh.check_order(order))
    if packing == "rgb":
        return [{"part": f"T{k:02d}", "channels": {ch: [k, c] for c, ch in enumerate("RGB")}} for k in range(n2)]
    if packing == "rgba":
        out = []
        for m in range(-(-3 * n2 // 4)):
            chans = {}
            for q, ch in enumerate("RGBA"):
                j = 4 * m + q
                if j < 3 * n2:
                    chans[ch] = [j // 3, j % 3]
            out.append({"part": f"TP{m}", "channels": chans})
        return out
    raise ValueError(f"unknown packing {packing!r}; use one of {', '.join(PACKINGS)}")


def sampler_count(order: int, packing: str = "rgb", lobes: int = 0) -> dict:
    """Image textures a preview needs: ``{"transfer": …, "ldprt": …}`` (LDPRT: one normal map
    plus ``order`` ZH images per lobe)."""
    return {"transfer": len(transfer_layout(order, packing)), "ldprt": int(lobes) * (1 + int(order))}


def write_images(folder, name: str, arrays: dict, metadata: dict, packing: str = "rgb",
                 pixel_type: str = "float", frame: str = "world", durable: bool = True) -> dict:
    """Write one target's images and sidecar into ``folder`` (created if missing); returns the
    sidecar (a dict, also written as ``STEM.prt.json``). All files appear together or not at
    all (:func:`core.fileio.staged_dir`); ``durable=False`` writes straight into ``folder``
    with no staging and no fsync, for a private temporary folder whose files are read back
    at once (packed storage: the .blend's own save is what must be durable).

    arrays : the target's arrays of a texel result (``transfer``, ``coverage`` and, for LDPRT
    maps, ``axes_tangent``, ``zh``, ``error``). frame : what the transfer's frame is
    (``"world"`` for the bake's frame, ``"object"`` after :func:`core.texel.to_object_space`).
    """
    t = np.asarray(arrays["transfer"], dtype=np.float32)
    if t.ndim != 4 or t.shape[3] != 3:
        raise ValueError(f"transfer image must be (H, W, n², 3), got {t.shape}")
    H, W, n2, _ = t.shape
    order = sh.order_from_num_coeffs(n2)
    cov = np.asarray(arrays["coverage"])
    st = stem(name)
    planes = {}  # file name -> {channel: (H, W)}
    files = {"transfer": []}
    for part in transfer_layout(order, packing):
        fname = f"{st}.{part['part']}.exr"
        chans = {ch: t[:, :, k, c] for ch, (k, c) in part["channels"].items()}
        if packing == "rgba":
            for ch in "RGBA":
                chans.setdefault(ch, np.zeros((H, W), np.float32))
        planes[fname] = chans
        files["transfer"].append({"file": fname, "channels": {ch: {"array": "transfer", "index": kc}
                                                              for ch, kc in part["channels"].items()}})
    fname = f"{st}.coverage.exr"
    planes[fname] = {"Y": cov.astype(np.float32)}
    files["coverage"] = {"file": fname, "channels": {"Y": {"array": "coverage", "index": []}}}
    lobes = 0
    if "axes_tangent" in arrays:
        at = np.asarray(arrays["axes_tangent"], dtype=np.float64)
        zh = np.asarray(arrays["zh"], dtype=np.float32)
        lobes = at.shape[2]
        files["axes_tangent"], files["zh"] = [], []
        empty = ~at.any(axis=3)
        at = np.where(empty[..., None], [0.0, 0.0, 1.0], at)
        rgb = uv_raster.encode_normal_rgb(at)
        for k in range(lobes):
            fname = f"{st}.axis{k}.exr"
            planes[fname] = {ch: rgb[:, :, k, c] for c, ch in enumerate("RGB")}
            files["axes_tangent"].append({"file": fname, "encoding": "normal map: rgb = 0.5 * x + 0.5",
                                          "channels": {ch: {"array": "axes_tangent", "index": [k, c]}
                                                       for c, ch in enumerate("RGB")}})
            for l in range(zh.shape[3]):
                fname = f"{st}.zh{k}_l{l}.exr"
                planes[fname] = {ch: zh[:, :, k, l, c] for c, ch in enumerate("RGB")}
                files["zh"].append({"file": fname, "channels": {ch: {"array": "zh", "index": [k, l, c]}
                                                                for c, ch in enumerate("RGB")}})
        fname = f"{st}.error.exr"
        planes[fname] = {"Y": np.asarray(arrays["error"], dtype=np.float32)}
        files["error"] = {"file": fname, "channels": {"Y": {"array": "error", "index": []}}}
    sidecar = {
        "format": FORMAT, "version": VERSION, "product": metadata.get("product", "sh_transfer_texel"),
        "target": str(name), "frame": frame, "resolution": [int(W), int(H)], "order": order,
        "coefficients": n2, "packing": packing, "pixel_type": pixel_type, "lobes": lobes,
        "image_convention": metadata.get("image_convention"), "convention": sh.convention(),
        "shading": "exit radiance[c] = sum_k light[k, c] * transfer[k, c] (light: radiance SH, same frame); "
                   "LDPRT: sum_lobes sum_l zh[l, c] * c_l * sum_m light[l, m, c] * Y_lm(axis)",
        "coverage_codes": {str(k): v for k, v in uv_raster.COVERAGE_CODES.items()},
        "samplers": sampler_count(order, packing, lobes),
        "files": files,
        "metadata": metadata,
    }
    os.makedirs(os.fspath(folder), exist_ok=True)
    attrs = {"prt_product": sidecar["product"], "prt_sidecar": f"{st}.prt.json"}
    with (fileio.staged_dir(folder) if durable else contextlib.nullcontext(os.fspath(folder))) as tmp:
        for fname, chans in planes.items():
            imageio.write_exr(os.path.join(tmp, fname), chans, header_attrs=attrs, pixel_type=pixel_type)
        with open(os.path.join(tmp, f"{st}.prt.json"), "w", encoding="utf-8") as fh:
            json.dump(sidecar, fh, indent=1, default=_json_default)
    return sidecar


def _json_default(o):
    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def read_images(sidecar_path) -> tuple[dict, dict]:
    """Rebuild a target's arrays from its sidecar: ``(arrays, sidecar)`` with ``transfer``
    (H, W, n², 3), ``coverage`` (H, W) uint8 and, when present, ``axes_tangent`` (H, W, K, 3)
    (decoded, renormalised), ``zh`` (H, W, K, n, 3) and ``error`` (H, W)."""
    path = os.fspath(sidecar_path)
    with open(path, encoding="utf-8") as fh:
        side = json.load(fh)
    if side.get("format") != FORMAT:
        raise ValueError(f"{path} is not a PRT Baker texel sidecar (format {side.get('format')!r})")
    folder = os.path.dirname(os.path.abspath(path))
    W, H = side["resolution"]
    n2, order, K = side["coefficients"], side["order"], side["lobes"]
    shapes = {"transfer": (H, W, n2, 3), "coverage": (H, W), "axes_tangent": (H, W, K, 3),
              "zh": (H, W, K, order, 3), "error": (H, W)}
    out = {}

    def load(entry):
        chans, _ = imageio.read_exr_channels(os.path.join(folder, entry["file"]))
        for ch, where in entry["channels"].items():
            name = where["array"]
            if name not in out:
                out[name] = np.zeros(shapes[name], np.float32)
            out[name][(slice(None), slice(None)) + tuple(where["index"])] = chans[ch]

    for key, entry in side["files"].items():
        for e in entry if isinstance(entry, list) else [entry]:
            load(e)
    out["coverage"] = np.rint(out["coverage"]).astype(np.uint8)
    if "axes_tangent" in out:
        out["axes_tangent"] = uv_raster.meshprep.normalize_or_zero(
            uv_raster.decode_normal_rgb(out["axes_tangent"]).reshape(-1, 3)).reshape(shapes["axes_tangent"]).astype(np.float32)
    return out, side
