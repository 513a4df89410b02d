"""Shadow-field benchmark: the field of a 10 000-triangle caster, against the ray engine alone.

    .venv/bin/python bench/bench_shadow_field.py [--order 4] [--shells 8] [--pca 16] [--resolution 16]
                                                 [--samples 256] [--workers 2] [--repeat 2] [--json OUT]

Caster: a torus (100 × 50 sections = 10 000 triangles, radii 1 and 0.35), baked at the
defaults of ``core.cli shadowfield`` (order 4, 8 shells, 6·16² directions, 256 rays each,
PCA 16).

Reports, in one run and on one machine:
1. the bake's wall time (trace pass, fits and PCA) — goal < 10 s on 2 cores;
2. the trace pass's ray throughput as a ratio of the ray engine alone tracing the very same
   rays (Embree occlusion queries, the same threads) — what the per-ray SH sums cost;
3. the runtime: attenuation of 10 000 ground receivers under 1, 4 and 16 casters
   (``shadow_field.attenuation``, linear normal mode), per receiver and caster.
Each timing is the best of ``--repeat`` runs; CPU seconds (all threads) are given beside wall
time, as on a shared box they are the stable figure.
"""
from __future__ import annotations

import argparse
import concurrent.futures as cf
import json
import pathlib
import sys
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from core import sh_lights, shadow_field as sf  # noqa: E402
from core.raytrace import RayEngine  # noqa: E402


def caster():
    import trimesh

    m = trimesh.creation.torus(major_radius=1.0, minor_radius=0.35, major_sections=100, minor_sections=50)
    return np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces)


def _timed(fn):
    w, c = time.perf_counter(), time.process_time()
    out = fn()
    return out, time.perf_counter() - w, time.process_time() - c


def engine_alone(job: sf.ShadowFieldBake, threads: int):
    """Wall and CPU seconds of the ray engine tracing the bake's own rays (set up beforehand)."""
    batches = []
    for a, b in job._chunks():
        R = job._frames[a:b]
        for k, u in enumerate(job.shell_u):
            loc = job._local[k][0]
            org = np.repeat(job.center + job.radius / np.sqrt(u) * job.dirs[a:b], len(loc), axis=0)
            d = np.einsum("jab,sb->jsa", R, loc).reshape(-1, 3)
            batches.append((org, d))
    eng = job.engine

    def trace():
        with cf.ThreadPoolExecutor(threads) as pool:
            return sum(int(h.sum()) for h in pool.map(lambda od: eng.occluded(*od), batches))

    _, wall, cpu = _timed(trace)
    return wall, cpu, sum(len(o) for o, _ in batches)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--order", type=int, default=4)
    ap.add_argument("--shells", type=int, default=8)
    ap.add_argument("--pca", type=int, default=16)
    ap.add_argument("--resolution", type=int, default=16)
    ap.add_argument("--samples", type=int, default=256)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--repeat", type=int, default=2)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    v, f = caster()
    s = sf.ShadowFieldSettings(order=args.order, shells=args.shells, pca=args.pca, resolution=args.resolution,
                               samples=args.samples, workers=args.workers)
    best = None
    for _ in range(args.repeat):
        job = sf.ShadowFieldBake(v, f, s, name="torus")
        res, wall, cpu = _timed(lambda: sf.jobs.run(job))
        trace_s = job.timings["trace_s"]
        if best is None or wall < best["bake_wall_s"]:
            best = {"bake_wall_s": wall, "bake_cpu_s": cpu, "trace_s": trace_s, "fit_s": job.timings["fit_s"],
                    "rays": res.metadata["rays"], "job": job, "res": res}
    eng = min((engine_alone(best["job"], args.workers) for _ in range(args.repeat)), key=lambda t: t[0])
    res = best.pop("res")
    best.pop("job")
    field = sf.ShadowField.from_result(res)
    L = 0.3 * sh_lights.constant(args.order) + sh_lights.cone([0.3, 0.2, 1.0], 0.4, args.order)
    g = np.linspace(-4, 4, 100)
    pts = np.stack(list(np.meshgrid(g, g, indexing="ij")) + [np.zeros((100, 100))], axis=-1).reshape(-1, 3)
    up = np.tile([0.0, 0.0, 1.0], (len(pts), 1))
    runtime = {}
    rng = np.random.default_rng(0)
    for n in (1, 4, 16):
        cs = [sf.Caster(field, np.array([*rng.uniform(-3, 3, 2), rng.uniform(1.0, 3.0)])) for _ in range(n)]
        t = min(_timed(lambda: sf.attenuation(cs, L, pts, up))[1] for _ in range(args.repeat))
        runtime[f"{n}_casters_s"] = t
        runtime[f"{n}_casters_ns_per_receiver_caster"] = t / (len(pts) * n) * 1e9
    out = {
        "caster_triangles": int(len(f)), "settings": {k: getattr(s, k) for k in ("order", "shells", "pca",
                                                                                 "resolution", "samples", "workers")},
        **best, "engine_alone_wall_s": eng[0], "engine_alone_cpu_s": eng[1], "engine_rays": eng[2],
        "throughput_ratio_wall": eng[0] / best["trace_s"], "throughput_ratio_cpu": eng[1] / max(best["bake_cpu_s"], 1e-9),
        "fit_error": res.metadata["fit_error"], "pca_error": res.metadata["pca_error"],
        "mom_fit_error": res.metadata["mom_fit_error"], "mom_pca_error": res.metadata["mom_pca_error"],
        "runtime_10k_receivers": runtime,
    }
    text = json.dumps(out, indent=1)
    print(text)
    if args.json:
        from core import fileio

        with fileio.atomic_write(args.json) as fh:
            fh.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
