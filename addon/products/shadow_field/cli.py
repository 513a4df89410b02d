"""Headless shadow casters: ``scripts/prt-bake SCENE.blend --objects Ground --shadow-caster Ball
--order 3 --samples 256 --preview --output OUT.blend`` (this product's stage of :mod:`addon.cli`).

The casters are marked dynamic before anything is baked (``prepare``/``excluded``: the receivers'
static bake leaves them out), their fields are baked after the receivers (``after_bake``;
``--order``/``--samples`` as given: SH order and rays per direction and shell) and stored packed,
and the receivers' previews get the casters' shadow nodes (``after_preview``), so rendering any
frame shows each caster's shadow where it is.
"""
from __future__ import annotations

import dataclasses

import bpy

from . import preview
from .runner import ShadowFieldRunner


@dataclasses.dataclass
class Plan:
    names: list
    order: int | None = None
    samples: int | None = None


def add_arguments(p):
    p.add_argument("--shadow-caster", action="append", default=[], metavar="A,B",
                   help="objects that move over the baked scene: left out of the static bake, their shadow "
                        "fields baked and shown by the preview (repeatable or comma-separated; docs/shadows.md)")


def prepare(args, context) -> Plan:
    """Check and mark the casters (``ValueError`` naming a bad one)."""
    names = [n.strip() for a in args.shadow_caster for n in a.split(",") if n.strip()]
    if args.shadow_caster and not names:
        raise ValueError("--shadow-caster needs at least one object name")
    receivers = {n.strip() for n in (args.objects or "").split(",") if n.strip()}
    for n in names:
        obj = bpy.data.objects.get(n)
        if obj is None:
            raise ValueError(f"--shadow-caster: no object named {n!r} in the file")
        if obj.type != "MESH":
            raise ValueError(f"--shadow-caster: {n!r} is a {obj.type.lower()}, not a mesh")
        if n in receivers:
            raise ValueError(f"--shadow-caster: {n!r} is also in --objects (a caster moves: it is no receiver)")
    for n in names:
        bpy.data.objects[n].prt_shadow_caster = True
    return Plan(names, args.order, args.samples)


def excluded(plan: Plan) -> list:
    return [bpy.data.objects[n] for n in plan.names]


def after_bake(plan: Plan, context, job, run, info) -> list[str]:
    """Bake and store the casters' fields (``run(runner)`` drives it). Returns the names."""
    if not plan.names:
        return []
    settings = {k: v for k, v in (("order", plan.order), ("samples", plan.samples)) if v is not None}
    r = ShadowFieldRunner(context, plan.names, settings)
    run(r)
    written = r.finish()
    info(f"baked the shadow field of {', '.join(written)}")
    return written


def after_preview(plan: Plan, context, log, clear_preview) -> list[str]:
    if plan.names:
        preview.attach_all(context.scene)
    return []
