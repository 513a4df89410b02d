"""The headless command's LDPRT option (``addon/cli.py`` runs every product's stage): ``--ldprt K``
fits K lobes (1..``core.ldprt.MAX_LOBES``) to the baked transfer before anything is written
(with ``--target image``: LDPRT maps, :mod:`addon.products.sh_transfer_texel.cli`). This stage
also makes the per-vertex surface bake, ``--target vertices`` (the default): the transfer with
its optional fit, :class:`.runner.TransferRunner`.
"""
from __future__ import annotations

from ....core import ldprt as core_ldprt
from . import runner

TARGET = "vertices"          # --target: the per-vertex surface bake is this stage's


def add_arguments(p):
    p.add_argument("--ldprt", type=int, default=0, metavar="K",
                   help=f"also fit K LDPRT lobes (1..{core_ldprt.MAX_LOBES}; zonal harmonics whose axes follow "
                        "deformation) to the baked transfer; with --preview the objects get the LDPRT preview "
                        "(default 0: off)")


def check(args) -> str:
    if args.ldprt and not 1 <= args.ldprt <= core_ldprt.MAX_LOBES:
        return f"--ldprt must be 0 (off) or 1..{core_ldprt.MAX_LOBES} lobes, got {args.ldprt}"
    return ""


def describe(args) -> str:
    return f", {args.ldprt} LDPRT lobe(s)" if args.ldprt else ""


def make_runner(args, context, receivers, settings):
    return runner.TransferRunner(context, receivers=receivers, settings=settings, ldprt_lobes=args.ldprt)
