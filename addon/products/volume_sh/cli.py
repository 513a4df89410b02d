"""The headless command's probe-volume options (``addon/cli.py``): ``--volume``, ``--probe-lit``.

``prt-bake SCENE.blend --objects Ground,Wall --volume VOL --probe-lit Sphere[,Other] --order N
--samples S --bounces B --seed K --preview --output OUT.blend`` bakes the surfaces (as without
``--volume``), then the Light Probe Volume ``VOL``, and gives each ``--probe-lit`` object a
probe-lit preview that follows it when it moves (frame-change handler: animations render
correctly headless). Shared options apply to both bakes: ``--order`` is also the probes' order,
``--samples`` their rays, ``--seed`` their seed; the probes see the surfaces with one reflection
more than the surfaces' own bounces (volume bounces = B + 1: shadowed surfaces for B = 0).
Everything is checked before the first bake: a ``--volume`` that is not a Light Probe Volume
(or is rotated), a ``--probe-lit`` object that is not a mesh or does not exist — exit code 1
with the reason, nothing written.
"""
from __future__ import annotations

import dataclasses

import bpy

from . import object as volume_object
from . import probe_lit
from . import runner as volume_runner
from . import writer as volume_writer


def add_arguments(p):
    g = p.add_argument_group("probe volume")
    g.add_argument("--volume", metavar="VOLUME", default=None,
                   help="also bake this Light Probe Volume object's relightable probes (volume_sh)")
    g.add_argument("--probe-lit", metavar="A,B", default=None,
                   help="comma-separated mesh objects lit by the volume (left out of the static bakes; "
                        "needs --volume or a baked volume in the file)")
    g.add_argument("--probe-lit-mode", choices=("object", "pixel"), default="object",
                   help="probe-lit shading: per object (origin + gradient, default) or per pixel (atlas)")
    g.add_argument("--order-in", type=int, default=None,
                   help="lighting order of the volume's matrices (default: the volume object's, 5)")
    g.add_argument("--surface-samples", type=int, default=None,
                   help="rays per surface vertex of the volume's own surface bake (when it cannot reuse "
                        "the surfaces' bake)")
    g.add_argument("--volume-storage", choices=("packed", "file"), default="packed",
                   help="pack the probe atlas into the .blend (default) or write it next to the saved file")


@dataclasses.dataclass
class Plan:
    volume: object = None                 # the Light Probe Volume object to bake (or None)
    volume_baked: object = None           # without --volume: the file's one baked volume
    probe_lit: list = dataclasses.field(default_factory=list)
    mode: str = "OBJECT"
    storage: str = "packed"
    overrides: dict = dataclasses.field(default_factory=dict)

    @property
    def active(self) -> bool:
        return self.volume is not None or bool(self.probe_lit)


def prepare(args, context) -> Plan:
    """Check the options against the open file (``ValueError`` with the reason) and mark the
    probe-lit objects as dynamic, so the surface bake leaves them out."""
    plan = Plan(mode=args.probe_lit_mode.upper(), storage=args.volume_storage)
    if args.volume is not None:
        obj = bpy.data.objects.get(args.volume)
        if obj is None:
            raise ValueError(f"--volume {args.volume!r}: no such object")
        why = volume_object.not_volume_reason(obj)
        if why:
            raise ValueError(f"--volume: {why}")
        volume_object.grid(obj)  # rotated boxes are refused here, before any bake
        plan.volume = obj
    if args.probe_lit is not None:
        names = [n.strip() for n in args.probe_lit.split(",") if n.strip()]
        if not names:
            raise ValueError("--probe-lit needs at least one object name")
        missing = [n for n in names if n not in bpy.data.objects]
        if missing:
            raise ValueError("--probe-lit: no such object: " + ", ".join(missing))
        objs = [bpy.data.objects[n] for n in names]
        bad = [f"{o.name!r} is {volume_object.describe(o)}" for o in objs if o.type != "MESH"]
        if bad:
            raise ValueError("--probe-lit: only mesh objects can be probe-lit: " + "; ".join(bad))
        if plan.volume is None:
            w = volume_writer.WRITER
            baked = [o for o in context.scene.objects if volume_object.is_volume(o) and w.is_baked(o)]
            if len(baked) != 1:
                raise ValueError("--probe-lit needs --volume (the file has "
                                 f"{len(baked) or 'no'} baked probe volume{'s' if len(baked) != 1 else ''})")
            plan.volume_baked = baked[0]
        plan.probe_lit = objs
    for o in plan.probe_lit:
        o.prt_probe.mode = plan.mode  # dynamic: no part of the static scene (extract, volume bake)
    for key in ("order_in", "surface_samples"):
        if getattr(args, key) is not None:
            plan.overrides[key] = getattr(args, key)
    return plan


def volume_settings(plan: Plan, transfer_settings: dict) -> dict:
    """The volume's settings: its object's, with the command's shared options."""
    t = transfer_settings
    extra = 1 + (int(t.get("bounces") or 0) if t.get("mode") == "interreflected" else 0)
    return volume_runner.settings_from_object(plan.volume, order=t.get("order"), samples=t.get("samples"),
                                              seed=t.get("seed"), bounces=extra, **plan.overrides)


def reusable_transfer(job, settings: dict, log):
    """A callable for :class:`VolumeRunner` ``surface_transfer``: the surfaces' bake reused
    when it covers every surface the probes see at a high enough order, else None."""
    result = getattr(job.bake, "result", None)
    if result is None or job.settings.get("mode") == "unshadowed":
        return None
    given = {name: a["transfer"] for name, a in result.arrays.items() if "transfer" in a}

    def pick(inputs):
        need = {i.name for i in inputs if i.role != "blocker"}
        order = int(job.settings["order"])
        if not need <= set(given):
            log.info("volume: baking its own surface transfer (the surface bake does not cover "
                     + ", ".join(sorted(need - set(given))) + ")")
            return None
        if order < int(settings["order_in"]):
            log.info(f"volume: baking its own surface transfer at order {settings['order_in']} (the surface "
                     f"bake has order {order} < the lighting order)")
            return None
        log.info("volume: reusing the surfaces' transfer bake for the light they reflect")
        return {n: given[n] for n in need}

    return pick


def bake(plan: Plan, context, job, run, info) -> list[str]:
    """Bake the volume (``run(runner)``: the command's blocking driver). Returns the names written."""
    if plan.volume is None:
        return []
    settings = volume_settings(plan, job.settings if job is not None else {})
    r = volume_runner.VolumeRunner(context, plan.volume, settings=settings, storage=plan.storage)
    if job is not None:
        pick = reusable_transfer(job, r.settings, r.log)
        if pick is not None:
            r.surface_transfer = pick
    info(f"baking volume {plan.volume.name}: {'×'.join(map(str, volume_object.resolution(plan.volume)))} "
         f"probes, order {r.settings['order']}×{r.settings['order_in']}, {r.settings['samples']} rays, "
         f"bounces {r.settings['bounces']}")
    run(r)
    written = r.finish()
    for level, msg in r.log.messages():
        info(f"{level.lower()}: {msg}")
    return written


def preview(plan: Plan, context, log, clear_preview=None) -> list[str]:
    """Probe-lit previews for ``--probe-lit`` objects."""
    vol = plan.volume if plan.volume is not None else plan.volume_baked
    out = []
    for o in plan.probe_lit:
        probe_lit.setup(o, context.scene, vol, plan.mode, log, clear_preview=clear_preview)
        out.append(o.name)
    return out


# ---------------------------------------------------------------- the command's stage hooks
def excluded(plan: Plan) -> list:
    """Objects no surface bake takes as receivers: the probe-lit (dynamic) ones."""
    return list(plan.probe_lit)


def after_bake(plan: Plan, context, job, run, info) -> list[str]:
    """After the surface bake: the volume's (``ValueError`` with the reason)."""
    if plan.volume is None:
        return []
    written = bake(plan, context, job, run, info)
    info(f"baked volume {plan.volume.name}")
    return written


def after_preview(plan: Plan, context, log, clear_preview) -> list[str]:
    """After the surface previews: the probe-lit ones."""
    if not plan.probe_lit:
        return []
    try:
        return preview(plan, context, log, clear_preview=clear_preview)
    except ValueError as ex:
        raise ValueError(f"probe-lit set-up failed: {ex}") from None
