"""Product ``sh_transfer_texel``: texel-space SH transfer (and LDPRT maps) over a UV layout
(``core/texel.py``).

Runner :mod:`.runner` (``prt.bake_texels``: one ``TexelTarget`` per receiver), headless options
:mod:`.cli` (``--target image``), writer :mod:`.writer` (OpenEXR images + JSON sidecar), preview
:mod:`.preview` (UV → image textures), export :mod:`.export`.
"""
from __future__ import annotations

from ....core import transfer
from ..base import BlenderProduct
from . import cli, export, preview, writer


def make_job(meshes, settings, log):
    """Texel bakes need targets (UV layouts): :class:`.runner.TexelRunner` builds the core job."""
    raise ValueError("a texel bake is run by addon.products.sh_transfer_texel.runner.TexelRunner "
                     "(prt.bake_texels)")


def summary(meta) -> str:
    res = "×".join(str(v) for v in meta.get("resolution", ()))
    return f"{res} texels on UV map {meta.get('uv_map')!r}, order {meta.get('order')}, {meta.get('mode')}, " \
           f"{meta.get('samples')} samples"


def details(meta) -> list:
    where = "packed in the .blend" if meta.get("storage") == "packed" else f"in {meta.get('folder')}"
    out = [f"{len(meta.get('parts') or [])} float images, {where}"]
    if meta.get("date"):
        out.append(f"Baked {meta['date']}")
    return out


PRODUCT = BlenderProduct(
    kind="sh_transfer_texel",
    label="PRT transfer (image)",
    writer=writer.WRITER,
    preview=preview.TexelGroup,
    exporter=export.EXPORTER,
    make_job=make_job,
    settings_type=transfer.BakeSettings,
    entry=lambda inp, result, settings: {},   # the runner writes the entry (.runner)
    summary=summary,
    cli=cli,
    details=details,
)
