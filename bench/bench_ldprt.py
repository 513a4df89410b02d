"""LDPRT benchmark: fit time on 100k vertices and the band-lighting table refill.

    .venv/bin/python bench/bench_ldprt.py [--vertices 100000] [--order 4] [--json OUT]

1. Bakes order-4 transfer (shadowed + 1 bounce, 64 samples) on a bumpy terrain of about
   ``--vertices`` vertices (the bake itself is not what is measured);
2. fits K = 1 and K = 3 lobes with 2 workers (goals: K = 1 < 1 s, K = 3 < 10 s), and K = 1
   with 1 worker for the scaling ratio; K = 3 also with the mesh's faces (coherent lobes,
   ``core.ldprt_coherent``), and the pre-issue-17 fit (``bench/ldprt_baseline.py``, frozen)
   **interleaved** with the new one in the same run, so the ratios hold on a loaded machine;
3. times the refill of the preview's per-band lat-long tables (64×32 directions, T_l(s) for
   every band) for a new lighting (goal < 5 ms) — the part of the EEVEE preview update that
   the core computes.
Each figure is the best of 3.
"""
from __future__ import annotations

import argparse
import json
import math
import pathlib
import sys
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import ldprt_baseline  # noqa: E402  (bench/ldprt_baseline.py: the fit before issue 17)
import scenes  # noqa: E402  (bench/scenes.py)
from core import jobs, ldprt  # noqa: E402
from core.transfer import BakeSettings, MeshInput, bake  # noqa: E402

REPEATS = 3


def best(fn):
    b, out = float("inf"), None
    for _ in range(REPEATS):
        t = time.perf_counter()
        out = fn()
        b = min(b, time.perf_counter() - t)
    return b, out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--vertices", type=int, default=100_000)
    ap.add_argument("--order", type=int, default=4)
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    n = int(math.ceil(math.sqrt(a.vertices)))
    v, f = scenes.terrain(n)
    t = bake([MeshInput("terrain", v, f, albedo=(0.8, 0.7, 0.6))],
             BakeSettings(order=a.order, samples=64, mode="interreflected", bounces=1)).transfers["terrain"]
    report = {"vertices": len(v), "order": a.order}
    for K, workers in ((1, 1), (1, 2)):
        dt, res = best(lambda: jobs.run(ldprt.FitJob({"t": t}, ldprt.Settings(lobes=K, workers=workers))))
        report[f"fit_K{K}_workers{workers}_s"] = dt
        report[f"fit_K{K}_error"] = res.metadata["error_summary"]
    report["fit_K1_two_over_one"] = report["fit_K1_workers1_s"] / report["fit_K1_workers2_s"]
    # K = 3: old fit, new per-vertex fit, new coherent fit, interleaved (best of REPEATS each)
    runs = {"baseline": lambda: jobs.run(ldprt_baseline.FitJob({"t": t}, ldprt_baseline.Settings(lobes=3, workers=2))),
            "new": lambda: jobs.run(ldprt.FitJob({"t": t}, ldprt.Settings(lobes=3, workers=2))),
            "coherent": lambda: jobs.run(ldprt.FitJob({"t": t}, ldprt.Settings(lobes=3, workers=2), faces={"t": f}))}
    times = {k: float("inf") for k in runs}
    results = {}
    for _ in range(REPEATS):
        for k, fn in runs.items():
            t0 = time.perf_counter()
            results[k] = fn()
            times[k] = min(times[k], time.perf_counter() - t0)
    report["fit_K3_baseline_workers2_s"] = times["baseline"]
    report["fit_K3_workers2_s"] = times["new"]
    report["fit_K3_coherent_workers2_s"] = times["coherent"]
    report["fit_K3_new_over_baseline"] = times["new"] / times["baseline"]
    report["fit_K3_coherent_over_baseline"] = times["coherent"] / times["baseline"]
    report["fit_K3_error"] = results["new"].metadata["error_summary"]
    report["fit_K3_baseline_error"] = results["baseline"].metadata["error_summary"]
    report["fit_K3_coherent_error"] = results["coherent"].metadata["error_summary"]
    report["fit_K3_coherence"] = results["coherent"].metadata["coherence"]["targets"]["t"]
    report["fit_K3_coherent_timings"] = results["coherent"].metadata["timings"]
    # band tables: 64×32 lat-long texel centres, Blender's equirect mapping (docs/lighting.md)
    from core import envmap

    W, H = 64, 32
    uu, vv = np.meshgrid((np.arange(W) + 0.5) / W, (np.arange(H) + 0.5) / H)
    phi = (uu - 0.5) * -2.0 * np.pi  # the inverse of envmap.equirect_uv, checked below
    theta = (vv - 0.5) * np.pi
    dirs = np.stack([np.cos(theta) * np.cos(phi), np.cos(theta) * np.sin(phi), np.sin(theta)], -1).reshape(-1, 3)
    back = envmap.equirect_uv(dirs)
    assert np.allclose(np.mod(back[:, 0], 1.0), np.mod(uu.ravel(), 1.0), atol=1e-9) and np.allclose(back[:, 1], vv.ravel(), atol=1e-9)
    light = np.random.default_rng(0).normal(size=(a.order * a.order, 3))
    from core import sh

    Y = sh.eval_basis(dirs, a.order)  # fixed per table size: cached by the preview
    scales = ldprt.zh_scales(a.order)

    def refill():
        out = np.empty((a.order, len(dirs), 3), np.float32)
        for l in range(a.order):
            sl = slice(l * l, (l + 1) * (l + 1))
            out[l] = scales[l] * (Y[:, sl] @ light[sl])
        return out

    dt, tables = best(refill)
    np.testing.assert_allclose(tables.transpose(1, 0, 2), ldprt.band_lighting(light, dirs), rtol=1e-5, atol=1e-6)
    report["band_tables_refill_ms"] = dt * 1e3
    goals = [("fit K=1, 100k vertices < 1 s", report["fit_K1_workers2_s"] < 1.0),
             ("fit K=3, 100k vertices < 10 s", report["fit_K3_workers2_s"] < 10.0),
             ("coherent fit K=3, 100k vertices < 10 s", report["fit_K3_coherent_workers2_s"] < 10.0),
             ("band-table refill < 5 ms", report["band_tables_refill_ms"] < 5.0)]
    report["goals"] = {k: bool(ok) for k, ok in goals}
    print(json.dumps(report, indent=1))
    if a.json:
        pathlib.Path(a.json).write_text(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
