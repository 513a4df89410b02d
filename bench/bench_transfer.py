"""Transfer-bake benchmark: ratios against baselines measured in the same run.

    .venv/bin/python bench/bench_transfer.py [--mesh PATH] [--samples 256] [--order 4] [--big]

Reports, on one mesh and one set of rays:
1. raw ray-engine throughput (the exact rays of the bake, OCCLUDED), 1 and 2 threads;
2. end-to-end shadowed bake throughput (the rays it traces / wall time, set-up and transfer
   included), 1 and 2 workers, and its ratio to (1) with the same thread count (goal >= 0.85);
3. scaling 2 workers / 1 worker (goal >= 1.7);
4. the cost of 3 bounces relative to the shadowed bake (goal <= +30 %), and a 3-bounce bake
   with per-vertex RGB albedo against one with per-vertex grey albedo (goal <= 1.5x);
5. a straightforward per-vertex loop baseline (trace S rays, evaluate SH, sum; timed on a
   subset) and the speed-up over it;
6. with --big: 1 M vertices × 256 samples at order 4 (goal < 60 s, < 4 GiB peak RSS),
   run in a child process so its peak memory is its own.

(1)-(4) come from ``ROUNDS`` interleaved rounds (engine 1 thread, bake 1 worker, engine 2
threads, bake 2 workers, 3-bounce bake 2 workers), each ratio formed within its round; the
report gives the medians and their spread.
"""
from __future__ import annotations

import argparse
import json
import os
import pathlib
import resource
import subprocess
import sys
import threading
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import scenes  # noqa: E402  (bench/scenes.py)
from core import meshprep, sh, transfer  # noqa: E402
from core.transfer import BakeSettings, MeshInput, TransferBake  # noqa: E402

from tests.testdata import data_path  # noqa: E402  (tests/data: part of the repository)

DEFAULT_MESH = data_path("stanford-bunny.obj")


def load(path):
    import trimesh

    m = trimesh.load(str(path), process=False, maintain_order=True)
    return np.asarray(m.vertices), np.asarray(m.faces)


def bake_rays(job: TransferBake):
    """The exact (origins, dirs) the shadowed bake traces, in the tracer frame (asked of the
    job itself, so a change to the estimator's rays changes the baseline with it)."""
    _, org, dirs = job.ray_batch(np.arange(len(job.points)))
    return np.ascontiguousarray(org), np.ascontiguousarray(dirs)


def raw_throughput(engine, org, dirs, threads):
    n = len(org)
    parts = np.array_split(np.arange(n), threads * 8)
    lock = threading.Lock()
    queue = list(parts)

    def work():
        while True:
            with lock:
                if not queue:
                    return
                idx = queue.pop()
            engine.occluded(org[idx[0]: idx[-1] + 1], dirs[idx[0]: idx[-1] + 1], local=True)

    t = time.perf_counter()
    ths = [threading.Thread(target=work) for _ in range(threads)]
    for th in ths:
        th.start()
    for th in ths:
        th.join()
    return n / (time.perf_counter() - t)


def _proc_trace(args):
    """Child process: rebuild the same engine and rays, trace its share, report its time."""
    mesh, S, order, part, parts = args
    v, f = load(mesh)
    job = TransferBake([MeshInput("mesh", v, f)], BakeSettings(order=order, samples=S))
    org, dirs = bake_rays(job)
    idx = np.array_split(np.arange(len(org)), parts)[part]
    t = time.perf_counter()
    job.engine.occluded(org[idx], dirs[idx], local=True)
    return len(idx), time.perf_counter() - t


def process_throughput(mesh, S, order, procs):
    """Rays/s of ``procs`` processes tracing disjoint halves (start-up excluded)."""
    import concurrent.futures as cf

    with cf.ProcessPoolExecutor(procs) as ex:
        res = list(ex.map(_proc_trace, [(mesh, S, order, i, procs) for i in range(procs)]))
    return sum(n for n, _ in res) / max(t for _, t in res)


REPEATS = 3  # best of N: single ~1 s runs on a shared 2-core box swing by +-20 %
ROUNDS = 5  # interleaved rounds of engine + bakes; the goals use their medians


def timed_bake(meshes, repeats=REPEATS, **kw):
    best, res = float("inf"), None
    for _ in range(repeats):
        t = time.perf_counter()
        res = transfer.bake(meshes, BakeSettings(**kw))
        best = min(best, time.perf_counter() - t)
    return best, res


def naive_loop(v, f, normals, samples, order, verts):
    """Straightforward baseline: per vertex, build a frame, trace S rays, evaluate the SH
    basis on the world directions and accumulate."""
    from core.raytrace import RayEngine
    from core import sampling

    eng = RayEngine(v, f)
    local, w = sampling.hemisphere(samples)
    eps = np.maximum(1e-3 * meshprep.mean_edge_length(v, f), 2e-6 * eng.diagonal)
    count = len(verts)
    out = np.zeros((count, order * order))
    t = time.perf_counter()
    for row, i in enumerate(verts):
        n = normals[i]
        a = np.array([1.0, 0, 0]) if abs(n[0]) < 0.9 else np.array([0, 1.0, 0])
        tx = np.cross(n, a)
        tx /= np.linalg.norm(tx)
        ty = np.cross(n, tx)
        d = local[:, :1] * tx + local[:, 1:2] * ty + local[:, 2:3] * n
        o = np.broadcast_to(v[i] + n * eps[i], d.shape)
        vis = ~eng.occluded(o, d)
        out[row] = (sh.eval_basis(d, order) * (vis * w)[:, None]).sum(0)
    return count * samples / (time.perf_counter() - t)


def big_child(samples, order):
    v, f = scenes.terrain(1000)
    t = time.perf_counter()
    res = transfer.bake([MeshInput("terrain", v, f)], BakeSettings(order=order, samples=samples))
    wall = time.perf_counter() - t
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024**2  # KiB -> GiB on Linux
    assert np.all(np.isfinite(res.transfers["terrain"]))
    print(json.dumps({"vertices": len(v), "samples": samples, "order": order, "wall_s": wall,
                      "timings": res.metadata["timings"],
                      "peak_rss_gib": peak, "rays_per_s": len(v) * samples / wall}))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--mesh", default=str(DEFAULT_MESH))
    ap.add_argument("--samples", type=int, default=256)
    ap.add_argument("--order", type=int, default=4)
    ap.add_argument("--big", action="store_true", help="also run 1M vertices x 256 samples")
    ap.add_argument("--big-child", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--json", default=None, help="write the report here too")
    a = ap.parse_args()
    if a.big_child:
        big_child(a.samples, a.order)
        return
    v, f = load(a.mesh)
    ms = [MeshInput("mesh", v, f)]
    S, order = a.samples, a.order
    V = len(v)
    report = {"mesh": pathlib.Path(a.mesh).name, "vertices": V, "samples": S, "order": order,
              "cpus": os.cpu_count()}

    job = TransferBake(ms, BakeSettings(order=order, samples=S))
    org, dirs = bake_rays(job)
    eng = job.engine
    traced = len(org)  # the rays the bake traces (vertices without a normal trace none)
    # Interleaved rounds: every round measures the engine and the bakes back to back and forms
    # its ratios from them, so a drift of the box's speed (a shared 2-core VM swings by +-25 %
    # over minutes) moves both sides of each ratio together; the report gives the medians.
    rounds = []
    for _ in range(ROUNDS):
        r = {"raw1": raw_throughput(eng, org, dirs, 1)}
        r["t1"], _ = timed_bake(ms, repeats=1, order=order, samples=S, workers=1)
        r["raw2"] = raw_throughput(eng, org, dirs, 2)
        r["t2"], res = timed_bake(ms, repeats=1, order=order, samples=S, workers=2)
        r["setup"] = res.metadata["timings"]["prepare_s"]
        r["t3"], r3 = timed_bake(ms, repeats=1, order=order, samples=S, workers=2, mode="interreflected", bounces=3)
        r["bounce3"] = r3.metadata["timings"].get("bounce_s", 0.0)
        rounds.append(r)
    assert res.metadata["rays"] == traced, (res.metadata["rays"], traced)
    del org, dirs

    def med(fn):
        return float(np.median([fn(r) for r in rounds]))

    def spread(fn):
        x = [fn(r) for r in rounds]
        return [float(min(x)), float(max(x))]

    proc2 = process_throughput(a.mesh, S, order, 2)
    rgb = np.random.default_rng(7).uniform(0.2, 0.9, size=(V, 3))  # per-vertex RGB albedo: 3 bounced channels
    grey = np.full((V, 3), 0.6)  # per-vertex grey (one bounced channel)
    t3g, _ = timed_bake([MeshInput("mesh", v, f, albedo=grey)], order=order, samples=S, workers=2,
                        mode="interreflected", bounces=3)
    t3c, r3c = timed_bake([MeshInput("mesh", v, f, albedo=rgb)], order=order, samples=S, workers=2,
                          mode="interreflected", bounces=3)
    naive_count = 400
    normals = meshprep.vertex_normals(v, f)
    has_normal = np.flatnonzero(np.linalg.norm(normals, axis=1) > 0)  # skip the scan's loose vertices
    naive = naive_loop(v, f, normals, S, order, has_normal[:naive_count])
    ratio1 = lambda r: traced / r["t1"] / r["raw1"]  # noqa: E731
    ratio2 = lambda r: traced / r["t2"] / r["raw2"]  # noqa: E731
    report.update({
        "rounds": ROUNDS,
        "traced_rays": traced,
        "raw_engine_rays_per_s": {"1": med(lambda r: r["raw1"]), "2": med(lambda r: r["raw2"])},
        "bake_rays_per_s": {"1": med(lambda r: traced / r["t1"]), "2": med(lambda r: traced / r["t2"])},
        "bake_over_engine": {"1": med(ratio1), "2": med(ratio2)},
        "bake_over_engine_spread": {"1": spread(ratio1), "2": spread(ratio2)},
        "bake_over_engine_excluding_setup": {"2": med(lambda r: traced / (r["t2"] - r["setup"]) / r["raw2"])},
        "setup_s": med(lambda r: r["setup"]),
        "two_over_one_core": med(lambda r: r["t1"] / r["t2"]),
        "two_over_one_core_spread": spread(lambda r: r["t1"] / r["t2"]),
        "engine_two_over_one": med(lambda r: r["raw2"] / r["raw1"]),
        "engine_two_processes_rays_per_s": proc2,
        "threads_over_processes": med(lambda r: r["raw2"]) / proc2,
        "shadowed_s": med(lambda r: r["t2"]),
        "interreflected_3_bounces_s": med(lambda r: r["t3"]),
        "bounces3_extra": med(lambda r: r["t3"] / r["t2"] - 1.0),
        "bounces3_extra_spread": spread(lambda r: r["t3"] / r["t2"] - 1.0),
        "bounce_s_3": med(lambda r: r["bounce3"]),
        "interreflected_3_grey_per_vertex_s": t3g,
        "interreflected_3_rgb_per_vertex_s": t3c,
        "rgb_over_grey_bake": t3c / t3g,
        "rgb_bounce_s_3": r3c.metadata["timings"].get("bounce_s", 0.0),
        "naive_loop_rays_per_s": naive,
        "speedup_over_naive_loop": med(lambda r: traced / r["t2"]) / naive,
        "peak_rss_gib_so_far": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024**2,
    })
    goals = [
        ("bake >= 0.85 x engine (2 threads)", report["bake_over_engine"]["2"] >= 0.85),
        ("2 cores >= 1.7 x 1 core", report["two_over_one_core"] >= 1.7),
        ("3 bounces add <= 30 %", report["bounces3_extra"] <= 0.30),
        ("per-vertex RGB albedo bake <= 1.5 x grey (3 bounces)", report["rgb_over_grey_bake"] <= 1.5),
    ]
    if a.big:
        r = subprocess.run([sys.executable, __file__, "--big-child", "--samples", "256", "--order", "4"],
                           capture_output=True, text=True, check=True)
        big = json.loads(r.stdout.strip().splitlines()[-1])
        report["big"] = big
        goals.append(("1M x 256 @ order 4 < 60 s", big["wall_s"] < 60))
        goals.append(("1M x 256 @ order 4 < 4 GiB", big["peak_rss_gib"] < 4))
    report["goals"] = {k: bool(ok) for k, ok in goals}
    print(json.dumps(report, indent=1))
    if a.json:
        pathlib.Path(a.json).write_text(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
