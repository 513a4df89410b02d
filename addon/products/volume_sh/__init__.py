"""Product ``volume_sh``: relightable irradiance volumes (``core/volume.py``).

The target is a Light Probe Volume object (:mod:`.object`); runner :mod:`.runner`
(``prt.bake_volume``), its properties :mod:`.props` (``object.prt_volume``), headless options
:mod:`.cli`, writer :mod:`.writer` (EXR probe atlas + JSON sidecar), preview :mod:`.preview`
(the "PRT Probe Lit" groups that light *other* objects), kept current by :mod:`.probe_lit`,
probe display :mod:`.display`, export :mod:`.export`.
"""
from __future__ import annotations

from ....core import volume
from ..base import BlenderProduct
from . import cli, export, preview, probe_lit, props, writer


def make_job(meshes, settings, log):
    return volume.VolumeBake(meshes, settings, log)


def entry(inp, result, settings) -> dict:
    return {"settings": dict(settings), "core": result.metadata}


def summary(meta) -> str:
    res = "×".join(str(v) for v in meta.get("resolution", ()))
    return f"{res} probes, order {meta.get('order')}×{meta.get('order_in')}, {meta.get('probes_invalid', 0)} invalid"


def details(meta) -> list:
    where = "packed in the .blend" if meta.get("storage") == "packed" else f"in {meta.get('path')}"
    out = [f"probe atlas {meta.get('image')!r}, {where}"]
    if meta.get("date"):
        out.append(f"Baked {meta['date']}")
    return out


PRODUCT = BlenderProduct(
    kind="volume_sh",
    label="PRT probe volume",
    writer=writer.WRITER,
    preview=preview.ProbeLitGroup,
    exporter=export.EXPORTER,
    make_job=make_job,
    settings_type=volume.VolumeSettings,
    entry=entry,
    summary=summary,
    cli=cli,
    details=details,
    modules=(props, probe_lit),
)
