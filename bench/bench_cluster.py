"""Cluster-bake benchmark: a 2-worker local Dask cluster against the local 2-thread bake.

    .venv/bin/python bench/bench_cluster.py [--mesh PATH] [--samples 128] [--order 3] [--bounces 2]
                                            [--rounds 3] [--json OUT]

Starts ``dask scheduler`` + 2 ``dask worker --nthreads 1`` processes on 127.0.0.1 (as
docs/cluster.md sets a cluster up), uploads the code once, then runs ``--rounds`` interleaved
rounds of (local bake with 2 threads, the same bake on the cluster); each round's ratio is
cluster wall ÷ local wall (goal <= 1.5). Both bakes' results are checked bit-identical.

It also names the measured serial parts of a cluster bake — the scene preparation on the
client (``prepare_s``), shipping the job state to the workers (``cluster_ship_state_s``), the
per-round broadcasts of the previous bounce (``cluster_broadcast_s``) — and the parallel part
(the tasks' compute time from Dask's task stream), and models the wall time on N machines:

    T(N) = prepare + reduce + (ship + broadcasts) · (1 + log2 N) + loop / N

with ``loop`` the local 2-thread bake's loop (the parallel work of one 2-core machine),
``ship`` the job state's scatter and ``broadcasts`` the bounce rounds' (the client sends to one
worker, Dask's replicate copies along a binary tree: log2 N more rounds), ``reduce`` the
client's ordered reduce and the task round trips (cluster wall − the rest, measured).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import pathlib
import statistics
import sys
import tempfile
import time

import distributed
import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from core import cluster, jobs, transfer  # noqa: E402
from core.transfer import BakeSettings, MeshInput, TransferBake  # noqa: E402
from tests import dask_cluster  # noqa: E402
from tests.testdata import data_path  # noqa: E402


def load(path):
    import trimesh

    m = trimesh.load(str(path), process=False, maintain_order=True)
    return np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64)


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--mesh", default=str(data_path("stanford-bunny.obj")))
    ap.add_argument("--samples", type=int, default=128)
    ap.add_argument("--order", type=int, default=3)
    ap.add_argument("--bounces", type=int, default=2)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    v, f = load(a.mesh)
    meshes = [MeshInput("mesh", v, f, albedo=0.7)]

    def settings():
        return BakeSettings(order=a.order, samples=a.samples, mode="interreflected", bounces=a.bounces, workers=2)

    tmp = pathlib.Path(tempfile.mkdtemp(prefix="prt_bench_cluster_"))
    c = dask_cluster.Cluster(tmp, workers=2, threads=1, memory="4GiB")
    rows = []
    try:
        client = c.client()
        cluster.ship_code(client)
        # warm-up: imports on the workers, the first engine build
        cluster.run(TransferBake(meshes, BakeSettings(order=2, samples=8, workers=2)), client)
        for r in range(a.rounds):
            t0 = time.perf_counter()
            local_job = TransferBake(meshes, settings())
            local = jobs.run(local_job)
            t_local = time.perf_counter() - t0
            t0 = time.perf_counter()
            job = TransferBake(meshes, settings())
            with distributed.get_task_stream(client=client) as ts:
                res = cluster.run(job, client)
            t_cluster = time.perf_counter() - t0
            same = all(np.array_equal(local.transfers[n], res.transfers[n]) for n in local.transfers)
            compute = sum(sum(s["stop"] - s["start"] for s in t.get("startstops", []) if s["action"] == "compute")
                          for t in ts.data if str(t.get("key", "")).startswith("prt-"))
            tm = job.timings
            row = {"local_s": t_local, "cluster_s": t_cluster, "ratio": t_cluster / t_local, "identical": same,
                   "prepare_s": tm["prepare_s"], "ship_s": tm["cluster_ship_state_s"],
                   "ship_mib": tm["cluster_ship_state_bytes"] / 2 ** 20,
                   "broadcast_s": tm["cluster_broadcast_s"], "broadcast_mib": tm["cluster_broadcast_bytes"] / 2 ** 20,
                   "tasks": tm["cluster_tasks"], "compute_s": compute,
                   "local_loop_s": local_job.timings["loop_s"], "local_prepare_s": local_job.timings["prepare_s"]}
            row["reduce_s"] = max(0.0, t_cluster - row["prepare_s"] - row["ship_s"] - row["broadcast_s"] - compute / 2)
            rows.append(row)
            print(f"round {r + 1}: local {t_local:.3f} s, cluster {t_cluster:.3f} s, ratio {row['ratio']:.2f}, "
                  f"identical {same}; prepare {row['prepare_s']:.3f}, ship {row['ship_s']:.3f} s "
                  f"({row['ship_mib']:.1f} MiB), broadcasts {row['broadcast_s']:.3f} s ({row['broadcast_mib']:.1f} MiB), "
                  f"compute {compute:.3f} s over {row['tasks']} tasks", flush=True)
        client.close()
    finally:
        c.stop()
    med = {k: statistics.median(r[k] for r in rows) for k in rows[0] if k != "identical"}
    print(f"\n{len(v)} vertices, {a.samples} samples, order {a.order}, {a.bounces} bounces; load average "
          f"{os.getloadavg()[0]:.1f} (a shared 2-core box: other jobs ran beside this one)")
    print(f"cluster ÷ local 2-thread wall: median {med['ratio']:.2f} [{min(r['ratio'] for r in rows):.2f}–"
          f"{max(r['ratio'] for r in rows):.2f}] (goal <= 1.5); bit-identical in every round: "
          f"{all(r['identical'] for r in rows)}")
    # The model: the local bake's loop time is the parallel work of one 2-core machine.
    par = med["local_loop_s"]
    serial = med["prepare_s"] + med["reduce_s"]
    print("model T(N) = prepare + reduce + (ship + broadcasts)·(1 + log2 N) + loop/N, from the medians: "
          f"prepare {med['prepare_s']:.3f} s, reduce+overhead {med['reduce_s']:.3f} s, ship {med['ship_s'] / 2:.3f} s "
          f"and broadcasts {med['broadcast_s'] / 2:.3f} s per tree level, local loop {par:.3f} s")
    model = {}
    for n in (1, 2, 4, 8, 16, 32, 64):
        t = serial + (1 + math.log2(n)) * (med["ship_s"] + med["broadcast_s"]) / 2 + par / n
        model[n] = {"wall_s": t, "speedup": (med["local_s"]) / t}
        print(f"  N = {n:3d} machines: {t:7.3f} s, speed-up {model[n]['speedup']:.2f}× over one machine")
    if a.json:
        pathlib.Path(a.json).write_text(json.dumps({"rounds": rows, "median": med, "model": model}, indent=1))


if __name__ == "__main__":
    main()
