"""A/B of the transfer bake: this checkout against a baseline checkout, alternating processes.

    .venv/bin/python bench/ab_transfer.py --base /path/to/other/checkout [--rounds 6] [--json OUT]

Each round runs one child process per side (order alternating between rounds), each child
timing the bakes of ``CASES`` on the Stanford bunny (best of 2 per case; wall time, and the
process's CPU time as "[cpu]", which a loaded box disturbs less). Ratios (new ÷ old) are
formed within a round, so the box's drift (a shared VM swings ±25 % within
minutes) moves both sides together; the report gives per-case medians and spreads. Use a
``git worktree add /tmp/base <ref>`` (or ``git archive <ref> | tar -x -C /tmp/base``) for
the baseline; it must hold ``core/`` and ``tests/data``.

``--inprocess``: both cores imported side by side into one process (copied as packages
``core_old`` / ``core_new``), bakes alternating, CPU time of the process per bake (one worker,
BLAS on one thread): on a box loaded by other work this was the steadiest comparison.
"""
from __future__ import annotations

import argparse
import json
import pathlib
import subprocess
import sys

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
INPROC_CASES = {  # --inprocess: one worker each
    "shadowed o4 S256": dict(order=4, samples=256),
    "interreflected b3 o4 S256": dict(order=4, samples=256, mode="interreflected", bounces=3),
    "shadowed o8 S256": dict(order=8, samples=256),
}
CASES = {  # name -> BakeSettings keywords
    "shadowed o4 S256 w1": dict(order=4, samples=256, workers=1),
    "shadowed o4 S256 w2": dict(order=4, samples=256, workers=2),
    "interreflected b3 o4 S256 w2": dict(order=4, samples=256, workers=2, mode="interreflected", bounces=3),
    "shadowed o8 S256 w2": dict(order=8, samples=256, workers=2),
}

_CHILD = r"""
import json, resource, sys, time
sys.path.insert(0, {root!r})
import numpy as np, trimesh
from core import transfer
from core.transfer import BakeSettings, MeshInput
m = trimesh.load({mesh!r}, process=False, maintain_order=True)
ms = [MeshInput("mesh", np.asarray(m.vertices), np.asarray(m.faces))]
cases = json.loads({cases!r})
def cpu():
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime
out = {{}}
for name, kw in cases.items():
    best, best_cpu = float("inf"), float("inf")
    for _ in range(2):
        t, c = time.perf_counter(), cpu()
        transfer.bake(ms, BakeSettings(**kw))
        best, best_cpu = min(best, time.perf_counter() - t), min(best_cpu, cpu() - c)
    out[name] = best
    out[name + " [cpu]"] = best_cpu
print(json.dumps(out))
"""


def child(root: pathlib.Path, mesh: str) -> dict:
    code = _CHILD.format(root=str(root), mesh=mesh, cases=json.dumps(CASES))
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=str(root))
    if p.returncode != 0:
        raise SystemExit(f"child in {root} failed:\n{p.stderr[-3000:]}")
    return json.loads(p.stdout.strip().splitlines()[-1])


def inprocess(base: pathlib.Path, rounds: int, mesh: str) -> dict:
    import shutil
    import tempfile
    import time

    import trimesh

    tmp = pathlib.Path(tempfile.mkdtemp(prefix="prt-ab-"))
    try:
        shutil.copytree(base / "core", tmp / "core_old")
        shutil.copytree(ROOT / "core", tmp / "core_new")
        shutil.copy2(ROOT / "blender_manifest.toml", tmp / "blender_manifest.toml")
        sys.path.insert(0, str(tmp))
        import importlib

        import threadpoolctl

        sides = {k: importlib.import_module(f"core_{k}.transfer") for k in ("old", "new")}
        m = trimesh.load(mesh, process=False, maintain_order=True)
        v, f = np.asarray(m.vertices), np.asarray(m.faces)
        times = {k: {c: [] for c in INPROC_CASES} for k in sides}
        with threadpoolctl.threadpool_limits(1):
            for r in range(rounds):
                for name, kw in INPROC_CASES.items():
                    kw = {**kw, "workers": 1}
                    for side in (("old", "new") if r % 2 == 0 else ("new", "old")):
                        T = sides[side]
                        c = time.process_time()
                        T.bake([T.MeshInput("m", v, f)], T.BakeSettings(**kw))
                        times[side][name].append(time.process_time() - c)
                print(f"round {r + 1}: " + ", ".join(f"{k}: {times['new'][k][-1] / times['old'][k][-1]:.3f}"
                                                     for k in INPROC_CASES), flush=True)
        return {k: {"old_cpu_s": float(np.median(times["old"][k])), "new_cpu_s": float(np.median(times["new"][k])),
                    "ratio_new_over_old": float(np.median([a / b for a, b in zip(times["new"][k], times["old"][k])])),
                    "ratio_of_medians": float(np.median(times["new"][k]) / np.median(times["old"][k]))}
                for k in INPROC_CASES}
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--base", required=True, help="baseline checkout (its core/ is imported)")
    ap.add_argument("--rounds", type=int, default=6)
    ap.add_argument("--json", default=None)
    ap.add_argument("--inprocess", action="store_true", help="both cores in one process, CPU time, 1 worker")
    a = ap.parse_args()
    base = pathlib.Path(a.base).resolve()
    mesh = str(ROOT / "tests" / "data" / "stanford-bunny.obj")
    if a.inprocess:
        report = inprocess(base, a.rounds, mesh)
        print(json.dumps(report, indent=1))
        if a.json:
            pathlib.Path(a.json).write_text(json.dumps(report, indent=1))
        return
    rounds = []
    for r in range(a.rounds):
        order = [("old", base), ("new", ROOT)] if r % 2 == 0 else [("new", ROOT), ("old", base)]
        res = {side: child(root, mesh) for side, root in order}
        rounds.append(res)
        print(f"round {r + 1}: " + ", ".join(f"{k}: {res['new'][k] / res['old'][k]:.3f}" for k in res["new"]), flush=True)
    report = {}
    for k in rounds[0]["new"]:
        ratio = [rd["new"][k] / rd["old"][k] for rd in rounds]
        report[k] = {"old_s": float(np.median([rd["old"][k] for rd in rounds])),
                     "new_s": float(np.median([rd["new"][k] for rd in rounds])),
                     "ratio_new_over_old": float(np.median(ratio)), "spread": [min(ratio), max(ratio)]}
    print(json.dumps(report, indent=1))
    if a.json:
        pathlib.Path(a.json).write_text(json.dumps(report, indent=1))


if __name__ == "__main__":
    main()
