"""Shadow-field preview cost: EEVEE frame time of a previewed ground with 0, 1, 4 and 16 casters.

    .venv/bin/python bench/bench_shadow_preview.py [--res 128] [--repeat 3] [--json OUT]

A 4 × 4 ground (32² quads) with a white preview material (the radiance of any PRT preview)
under N balls (icospheres, radius 0.2, hidden from the camera) whose shadow fields are baked
small (order 2, 4 shells, 6·8², 32 rays: the preview cost does not depend on them); the
preview scales the radiance by each caster's node group (addon/products/shadow_field/preview.py).
Reports the median render wall time of ``--repeat`` frames (orthographic top camera, 1 sample,
EEVEE), and its ratio to the same scene with no caster. Needs the bpy module.
"""
from __future__ import annotations

import argparse
import importlib
import json
import os
import pathlib
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests" / "blender"))


def enable_addon():
    import bpy  # noqa: F401  (first: it provides addon_utils)
    import addon_utils

    repo_dir = tempfile.mkdtemp(prefix="prt_repo_")
    os.symlink(ROOT, os.path.join(repo_dir, "prt_baker"))
    repos = bpy.context.preferences.extensions.repos
    if "prt_dev" not in {r.module for r in repos}:
        repos.new(name="prt_dev", module="prt_dev", custom_directory=repo_dir, source="USER")
    return addon_utils.enable("bl_ext.prt_dev.prt_baker", default_set=True)


def scene_with(addon, n: int, res: int):
    import bpy
    import numpy as np

    import preview_scenes as PS
    from tests.blender import scenes

    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    ground = scenes.add_grid("Ground", size=4.0, subdivisions=32)
    mats = importlib.import_module(addon.__name__ + ".addon.preview.materials")

    def white(tree):
        node = tree.nodes.new("ShaderNodeRGB")
        node.outputs[0].default_value = (1.0, 1.0, 1.0, 1.0)
        return node, node.outputs[0]

    mats.assign(ground, lambda i, k, orig: mats.build(ground, i, k, orig, "NODES", white, False, 1.0))
    rng = np.random.default_rng(0)
    names = []
    for i in range(n):
        b = scenes.add_sphere(f"Ball{i}", radius=0.2, location=(*rng.uniform(-1.5, 1.5, 2), rng.uniform(0.3, 1.0)))
        b.visible_camera = False
        names.append(b.name)
    if names:
        assert bpy.ops.prt.bake_shadow_field(objects=",".join(names), order=2, shells=4, pca=4, resolution=8,
                                             samples=32) == {"FINISHED"}
    PS.ortho_camera(scene, scale=4.0)
    PS.setup_render(scene, importlib.import_module(addon.__name__ + ".addon.preview.objects").eevee_engine_id(), res=res)
    return scene


def frame_time(scene, repeat: int, path: str) -> float:
    import bpy

    scene.render.filepath = path
    bpy.ops.render.render(write_still=True)  # warm-up: shader compilation
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        bpy.ops.render.render(write_still=True)
        times.append(time.perf_counter() - t)
    return sorted(times)[len(times) // 2]


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--res", type=int, default=128)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    addon = enable_addon()
    out = {"res": args.res, "frame_s": {}, "ratio_to_no_caster": {}}
    tmp = tempfile.mkdtemp(prefix="prt_bench_")
    for n in (0, 1, 4, 16):
        scene = scene_with(addon, n, args.res)
        out["frame_s"][n] = frame_time(scene, args.repeat, os.path.join(tmp, f"f{n}.exr"))
    for n, t in out["frame_s"].items():
        out["ratio_to_no_caster"][n] = t / out["frame_s"][0]
    text = json.dumps(out, indent=1)
    print(text)
    if args.json:
        from core import fileio

        with fileio.atomic_write(args.json) as fh:
            fh.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
