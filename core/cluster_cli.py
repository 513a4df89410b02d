"""``--scheduler tcp://HOST:PORT`` for the core's bake commands (``bake``, ``volume``, ``texel``):
the same bake with its chunks on a Dask cluster (:mod:`core.cluster`, ``docs/cluster.md``).
Kept out of :mod:`core.cli` so the commands need two lines each: the option, and
``for pr in cluster_cli.steps(job, args, log)`` in place of ``job.steps()``."""
from __future__ import annotations


def add_scheduler_option(parser):
    parser.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                        help="run the bake's chunks on this Dask scheduler's workers (needs the optional "
                             "'distributed' package; docs/cluster.md); the file is the same as a local bake's")


def steps(job, args, log=None):
    """``job.steps()``, or with ``args.scheduler`` the cluster's steps (``ClusterError``, a
    ``ValueError``, for a missing ``distributed`` or an unreachable scheduler)."""
    address = getattr(args, "scheduler", None)
    if not address:
        yield from job.steps()
        return
    from . import cluster

    client = cluster.connect(address)
    try:
        yield from cluster.steps(job, client, log)
    finally:
        client.close()
