"""Texel-bake benchmark: 1024² texels × 256 rays at order 3, against the ray engine alone on the
same rays in the same run.

    .venv/bin/python bench/bench_texels.py [--resolution 1024] [--samples 256] [--order 3] \
        [--workers 2] [--ldprt K] [--atlas] [--scene terrain|spot] [--json OUT]

Scene (default ``terrain``): a bumpy 256×256-vertex terrain (self-shadowing, as in
bench_transfer.py) with a planar UV map, so every one of the W×H texels is covered and baked on
the terrain itself. ``spot``: Spot baked on its own UV atlas (about half the texels, margins
around every chart). Reports:

1. rasterising the layout (and, with --atlas, Spot's real UV atlas at the same resolution);
2. the end-to-end texel bake (rasterise, sample points, BVH build, trace, per-texel mean,
   margins; with --ldprt K the LDPRT fit too): wall time, texels/s, rays/s (texels × samples
   / wall time); goal < 60 s at 1024² × 256 on 2 cores;
3. the ray engine alone (embreex OCCLUDED) on the exact rays of the bake (asked of the job,
   chunk by chunk, the same thread count), and the bake's ratio to it.
"""
from __future__ import annotations

import argparse
import json
import os
import pathlib
import resource
import sys
import threading
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import scenes  # noqa: E402  (bench/scenes.py)
from core import jobs, texel, transfer, uv_raster  # noqa: E402
from core.scene import MeshInput  # noqa: E402

from tests.testdata import data_path  # noqa: E402


def engine_alone(job: texel.TexelBake, threads: int, chunk_points: int = 4096):
    """Rays/s of the ray engine on the texel rays of ``job`` (generated chunk by chunk outside
    the timed section), ``threads`` threads tracing halves of each chunk."""
    inner = job.inner
    rows_all = np.arange(inner.extra_rows[next(iter(job.keys.values()))].start, len(inner.points))
    eng = inner.engine
    traced_rays, t_trace = 0, 0.0
    for a in range(0, len(rows_all), chunk_points):
        _, org, dirs = inner.ray_batch(rows_all[a:a + chunk_points])
        parts = np.array_split(np.arange(len(org)), threads)
        t0 = time.perf_counter()
        if threads == 1:
            eng.occluded(org, dirs, local=True)
        else:
            ths = [threading.Thread(target=eng.occluded, args=(org[p[0]:p[-1] + 1], dirs[p[0]:p[-1] + 1]),
                                    kwargs={"local": True}) for p in parts]
            for th in ths:
                th.start()
            for th in ths:
                th.join()
        t_trace += time.perf_counter() - t0
        traced_rays += len(org)
    return traced_rays / t_trace, traced_rays, t_trace


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--resolution", type=int, default=1024)
    ap.add_argument("--samples", type=int, default=256)
    ap.add_argument("--order", type=int, default=3)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--ldprt", type=int, default=0, help="also fit K LDPRT lobes per texel")
    ap.add_argument("--atlas", action="store_true", help="also rasterise Spot's UV atlas")
    ap.add_argument("--scene", choices=("terrain", "spot"), default="terrain")
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    R, S = a.resolution, a.samples
    if a.scene == "terrain":
        v, f, uv = scenes.terrain(256, uv=True)
        uv = uv[f]
    else:
        from core import texel_cli

        (_, v, f, uv), = texel_cli.load_uv_meshes(str(data_path("spot.obj")))
    report = {"scene": a.scene, "resolution": R, "samples": S, "order": a.order, "workers": a.workers,
              "cpus": os.cpu_count(), "ldprt": a.ldprt, "vertices": len(v), "triangles": len(f),
              "load_average_before": os.getloadavg()}
    t = time.perf_counter()
    r = uv_raster.rasterize(uv, R)
    report["rasterise_s"] = time.perf_counter() - t
    assert a.scene != "terrain" or (r.coverage == uv_raster.INSIDE).all()
    if a.atlas:
        from core import texel_cli

        (_, _, sf, suv), = texel_cli.load_uv_meshes(str(data_path("spot.obj")))
        t = time.perf_counter()
        rs = uv_raster.rasterize(suv, R)
        report["atlas_rasterise_s"] = time.perf_counter() - t
        report["atlas_texels"] = int((rs.coverage != 0).sum())
    mesh = MeshInput(a.scene, v, f, albedo=0.8)
    settings = transfer.BakeSettings(order=a.order, samples=S, workers=a.workers)
    tx = texel.TexelSettings(resolution=R, margin=16, ldprt=a.ldprt)
    t0 = time.perf_counter()
    job = texel.TexelBake([mesh], [texel.TexelTarget(mesh, uv)], settings, tx)
    t_setup = time.perf_counter() - t0
    res = jobs.run(job)
    wall = time.perf_counter() - t0
    T = int((res.arrays[a.scene]["coverage"] % 3 != 0).sum())  # texels with samples (classes 1, 2)
    report.update({"texels": T, "setup_s": t_setup, "wall_s": wall, "texels_per_s": T / wall,
                   "rays_per_s": T * S / wall, "timings": res.metadata["timings"],
                   "peak_rss_gib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024**2})
    assert np.all(np.isfinite(res.arrays[a.scene]["transfer"]))
    eng_rate, eng_rays, eng_s = engine_alone(job, a.workers)
    report.update({"engine_rays_per_s": eng_rate, "engine_rays": eng_rays, "engine_s": eng_s,
                   "bake_over_engine": (T * S / wall) / eng_rate,
                   "trace_over_engine": (T * S / res.metadata["timings"]["trace_s"]) / eng_rate})
    report["load_average_after"] = os.getloadavg()
    goal = 60.0 * (T * S) / (1024 * 1024 * 256)
    report["goal_s"] = goal
    print(f"{a.scene}: {R}×{R} image, {T} texels × {S} rays, order {a.order}, {a.workers} workers"
          f"{f', LDPRT {a.ldprt} lobe(s)' if a.ldprt else ''}: {wall:.1f} s "
          f"(goal < {goal:.1f} s), {T / wall / 1e3:.0f} k texels/s, {T * S / wall / 1e6:.2f} M rays/s; "
          f"ray engine alone {eng_rate / 1e6:.2f} M rays/s (bake ÷ engine {report['bake_over_engine']:.2f}, "
          f"trace pass ÷ engine {report['trace_over_engine']:.2f}); rasterise {report['rasterise_s']:.2f} s"
          + (f", Spot atlas {report['atlas_rasterise_s']:.2f} s ({report['atlas_texels']} texels)" if a.atlas else ""))
    print(json.dumps(report, indent=1))
    if a.json:
        pathlib.Path(a.json).write_text(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
