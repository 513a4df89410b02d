"""The headless command's texel options (``addon/cli.py``): ``--target image`` and its settings.

``prt-bake SCENE.blend --objects A --target image --uv UVMap --resolution 1024 --margin 8
[--supersample S] [--overlap error|first] [--texel-storage packed|file] [--ldprt K] ... --preview --output OUT.blend`` bakes the
receivers' SH transfer into float images over the UV map (product ``sh_transfer_texel``,
:class:`addon.texel_runner.TexelRunner`) instead of per vertex; ``--preview`` then gives them
the texel-image preview (with ``--ldprt K``: LDPRT maps, previewed through a Normal Map node). The options are checked before the file is opened (:func:`check`:
usage errors, exit code 2); a missing UV map is found once it is open (exit code 1).
"""
from __future__ import annotations

from ....core import settings as core_settings
from ....core import texel, uv_raster
from . import runner as texel_runner

TARGET = "image"          # --target image: the surface bake goes into images (addon/cli.py)
OPTIONS = ("resolution", "margin", "supersample", "overlap", "cage")   # the texel FIELDS offered here


def _field(name):
    """The texel setting ``name`` (defaults and limits live once, in ``core.texel.FIELDS``)."""
    return next(f for f in texel.FIELDS if f.name == name)


_RESOLUTION = _field("resolution")


def add_arguments(p):
    g = p.add_argument_group("texel bake (--target image: float images over a UV map, sh_transfer_texel)")
    g.add_argument("--uv", metavar="UVMAP", default="",
                   help="UV map to bake into (default: each object's render-active UV map)")
    # --resolution, --margin, --supersample, --cage: from core.texel.FIELDS (its defaults and limits)
    core_settings.add_arguments(g, [_field(n) for n in OPTIONS], keep_defaults=False)
    for action in g._group_actions:
        if action.dest == "resolution":
            action.help = f"image width and height in texels, 1..{uv_raster.MAX_RESOLUTION} (default {_RESOLUTION.default})"
        elif action.dest == "supersample":
            action.help = f"{_field('supersample').description}, 1..{uv_raster.MAX_SUPERSAMPLE} (default 1)"
    g.add_argument("--selected-to-active", metavar="HIGH[,HIGH2]", default=None,
                   help="bake these high-poly objects onto the one --objects low-poly (it leaves the scene)")
    g.add_argument("--texel-storage", choices=("packed", "file"), default="packed",
                   help="pack the OpenEXR images into the .blend (default) or write them (+ JSON sidecar) "
                        "to //prt_texels/ next to the file")


def texel_settings(args) -> dict:
    out = {"resolution": _RESOLUTION.default if args.resolution is None else args.resolution, "ldprt": int(args.ldprt or 0)}
    if args.margin is not None:
        out["margin"] = args.margin
    if args.supersample is not None:
        out["supersample"] = args.supersample
    if getattr(args, "overlap", None) is not None:
        out["overlap"] = args.overlap
    return out


def check(args) -> str:
    """A usage problem of the texel options ('' when there is none)."""
    image = args.target == TARGET
    if not image:
        given = [f"--{n}" for n in ("resolution", "margin", "supersample", "overlap") if getattr(args, n) is not None]
        if args.uv:
            given.append("--uv")
        if args.selected_to_active is not None:
            given.append("--selected-to-active")
        if args.cage is not None:
            given.append("--cage")
        return f"{', '.join(given)} need(s) --target image" if given else ""

    if args.selected_to_active is not None:
        if not [n for n in args.selected_to_active.split(",") if n.strip()]:
            return "--selected-to-active needs at least one high-poly object name"
        if args.cage is None:
            return "--selected-to-active needs --cage DISTANCE (> 0, world units)"
        try:
            texel.check_cage(args.cage)
        except ValueError as ex:
            return str(ex)
    elif args.cage is not None:
        return "--cage needs --selected-to-active"
    try:
        texel.TexelSettings(**texel_settings(args)).validate()
    except ValueError as ex:
        return str(ex)
    return ""


def make_runner(args, context, receivers, settings):
    high = tuple(n.strip() for n in (args.selected_to_active or "").split(",") if n.strip())
    return texel_runner.TexelRunner(context, receivers=receivers, settings=settings, texel=texel_settings(args),
                                    uv_map=args.uv, storage=args.texel_storage, high=high,
                                    cage=args.cage if high else None)
