"""Product ``sh_transfer``: per-vertex diffuse SH transfer (``core/transfer.py``).

Writer :mod:`.writer` (mesh attributes), preview :mod:`.preview` (``TransferGroup``), export
:mod:`.export` (npz + JSON sidecar + glTF ``_PRT_*`` attributes); baked by the shared
:class:`addon.runner.BakeRunner` through :func:`make_job`.
"""
from __future__ import annotations

from ....core import sh, transfer
from ..base import BlenderProduct
from . import cli, export, preview, writer


def make_job(meshes, settings, log):
    return transfer.TransferBake(meshes, settings, log)


def entry(inp, result, settings) -> dict:
    return {
        "order": int(settings["order"]),
        "mode": str(settings["mode"]),
        "samples": int(settings["samples"]),
        "bounces": int(settings.get("bounces") or 0),
        "seed": int(settings.get("seed", 0)),
        "sampling": settings.get("sampling"),
        "convention": result.metadata.get("convention") or sh.convention(),
        "core": {k: result.metadata.get(k) for k in
                 ("prt_baker_version", "ray_backend", "rays", "pattern", "estimator") if k in result.metadata},
        "albedo_notes": getattr(inp, "notes", None) or None,
    }


def summary(meta) -> str:
    return f"order {meta.get('order')}, {meta.get('mode')}, {meta.get('samples')} samples"


PRODUCT = BlenderProduct(
    kind="sh_transfer",
    label="PRT transfer",
    writer=writer.WRITER,
    preview=preview.TransferGroup,
    exporter=export.EXPORTER,
    make_job=make_job,
    settings_type=transfer.BakeSettings,
    entry=entry,
    summary=summary,
    cli=cli,
)
