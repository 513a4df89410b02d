"""The headless command's transfer options (``addon/cli.py`` runs every product's stage).

``--order``, ``--samples``, ``--bounces``, ``--mode``, ``--sampling``, ``--seed`` are generated
from ``core.transfer.FIELDS`` (defaulting to "not given": the file's ``scene.prt`` settings fill
the rest). The transfer settings are every surface bake's (per vertex, or into images with
``--target image``): :func:`settings`. ``--bounces`` without interreflected ``--mode`` is a
usage error; the core's own ``validate()`` runs before the file is opened (:func:`problem`).
"""
from __future__ import annotations

from ....core import settings as core_settings
from ....core import transfer
from ... import runner

FIELDS = transfer.FIELDS

# the fields the command offers (the others are the add-on's or the core CLI's business)
SKIP = ("pattern", "workers", "backend")
HELP = {"order": "SH order 1..8 (default: the scene's, 3)", "samples": "rays per vertex (default: the scene's)",
        "mode": "transfer mode (default: the scene's)", "seed": "sample pattern seed"}


def add_arguments(p):
    core_settings.add_arguments(p, FIELDS, keep_defaults=False, skip=SKIP)
    for action in p._actions:      # the scene's settings are the defaults here, not the core's
        if action.dest in HELP:
            action.help = HELP[action.dest]


def mode(args):
    """The transfer mode asked for (``--bounces`` alone means interreflected; None = the scene's)."""
    return "interreflected" if args.mode is None and args.bounces else args.mode


def check(args) -> str:
    if args.bounces and mode(args) != "interreflected":
        return f"--bounces {args.bounces} needs --mode interreflected"
    return ""


def problem(args) -> str:
    """Why the transfer settings given on the command line are invalid ('' when they are not):
    the core's own checks (``BakeSettings.validate``) on the values given, the rest defaulted."""
    given = {k: v for k, v in core_settings.from_namespace(args, FIELDS).items() if k != "mode"}
    try:
        transfer.BakeSettings(mode=mode(args), **given).validate()
    except ValueError as ex:
        return str(ex)
    return ""


def settings(args, scene, product) -> dict:
    """The transfer settings of this run (``product``: this registry entry): the scene's, with
    the options given."""
    given = core_settings.from_namespace(args, FIELDS)
    given["mode"] = mode(args)
    s = runner.settings_from_scene(scene, product, **given)
    if s.get("mode") == "interreflected" and s["bounces"] == 0 and args.bounces is None:
        s["bounces"] = 1
    return s


def describe(s: dict) -> str:
    return f"order {s['order']}, {s['samples']} samples, mode {s['mode']}, bounces {s['bounces']}"
