"""Product ``ldprt``: LDPRT lobes fitted to the per-vertex transfer (``core/ldprt.py``, a
post-pass: no rays).

Fit :mod:`.fit` (``prt.fit_ldprt``, and the transfer bake's ``--ldprt K`` through
:mod:`.runner`), writer :mod:`.writer` (tangent-space attributes ``_prt_ldprt_{k}_{j}``),
preview :mod:`.preview` with the shared world-frame :mod:`.band_images`, export :mod:`.export`
(a section of the transfer's sidecar, glTF tangents).
"""
from __future__ import annotations

from ....core import ldprt
from ..base import BlenderProduct
from . import band_images, cli, export, preview, writer


def make_job(transfers, settings, log):
    """LDPRT is a post-pass: its "meshes" are ``{name: transfer (V, n², 3)}`` (:mod:`.fit`)."""
    return ldprt.FitJob(transfers, settings)


def entry(inp, result, settings) -> dict:
    return {"order": int(result.metadata.get("order")), "lobes": int(result.metadata.get("lobes")),
            "iterations": int(result.metadata.get("iterations")), "sign_rule": result.metadata.get("sign_rule")}


def summary(meta) -> str:
    err = (meta.get("error_summary") or {}).get("mean")
    lobes = meta.get("lobes")
    text = f"{lobes} lobe{'s' if lobes != 1 else ''}, order {meta.get('order')}"
    return text + (f", mean fit error {100 * err:.1f} %" if err is not None else "")


PRODUCT = BlenderProduct(
    kind="ldprt",
    label="LDPRT lobes",
    writer=writer.WRITER,
    preview=preview.LdprtGroup,
    exporter=export.EXPORTER,
    make_job=make_job,
    settings_type=ldprt.Settings,
    entry=entry,
    summary=summary,
    cli=cli,
    before_save=band_images.pack,
    forget=band_images.forget,
)
