"""Product ``shadow_field``: moving objects shadow the baked scene (``core/shadow_field.py``,
``docs/shadows.md``).

Runner :mod:`.runner` (``prt.bake_shadow_field``: one core job per caster on its evaluated
object-space mesh), the caster flag :mod:`.props` (``Object.prt_shadow_caster``: casters are
dynamic, the extraction leaves them out of every static bake, like probe-lit objects), writer
:mod:`.writer` (the EXR set + JSON sidecar of :mod:`core.shadow_field_exr`, packed or in
``//prt_shadow/``, metadata ``obj["prt_bake"]["shadow_field"]``), preview :mod:`.preview` (no
preview of the caster itself: it decorates every other preview with node groups that read the
caster's transform), export :mod:`.export`, headless stage :mod:`.cli` (``--shadow-caster``).
"""
from __future__ import annotations

from ....core import shadow_field
from ..base import BlenderProduct
from . import cli, export, preview, props, writer


def make_job(meshes, settings, log):
    if len(meshes) != 1:
        raise ValueError("a shadow field is baked for one caster at a time")
    m = meshes[0]
    return shadow_field.ShadowFieldBake(m.positions, m.faces, settings, log, name=m.name)


def entry(inp, result, settings) -> dict:
    return {"settings": dict(settings), "core": result.metadata}


def summary(meta) -> str:
    s = meta.get("settings", {})
    return f"order {s.get('order')}, {s.get('shells')} shells, PCA {s.get('pca')}, {s.get('samples')} rays"


def details(meta) -> list:
    where = "packed in the .blend" if meta.get("storage") == "packed" else f"in {meta.get('folder')}"
    core = meta.get("core", {})
    return [f"{len(meta.get('images', {}))} EXR images, {where}",
            f"radius {core.get('radius', 0):.3g}, fit error {core.get('fit_error', 0):.3f}"]


PRODUCT = BlenderProduct(
    kind="shadow_field",
    label=shadow_field.LABEL,
    writer=writer.WRITER,
    preview=preview.ShadowFieldGroup,
    exporter=export.EXPORTER,
    make_job=make_job,
    settings_type=shadow_field.ShadowFieldSettings,
    entry=entry,
    summary=summary,
    details=details,
    modules=(props,),
    cli=cli,
)
