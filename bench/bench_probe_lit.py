"""Probe-lit previews in Blender: what a moving object, a lighting change and a re-read cost.

Run with the project's bpy: ``.venv/bin/python bench/bench_probe_lit.py [N]`` (default N = 32:
an N³ volume of 9×25 matrices, synthetic values, written through the volume's storage writer).
Prints the time to store the EXR atlas, read it back (image pixels → arrays), relight every
probe and take the gradients, refill the per-pixel atlas, and one handler update of a moved
probe-lit object (lookup at the origin + gradient + 48 socket writes)."""
import os
import pathlib
import sys
import tempfile
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "blender"))


def main(n=32):
    import bpy
    import addon_utils

    repo = tempfile.mkdtemp(prefix="prt_repo_")
    os.symlink(ROOT, os.path.join(repo, "prt_baker"))
    bpy.context.preferences.extensions.repos.new(name="prt_dev", module="prt_dev", custom_directory=repo,
                                                 source="USER")
    mod = addon_utils.enable("bl_ext.prt_dev.prt_baker", default_set=False)
    base = mod.__name__
    import importlib

    products = importlib.import_module(base + ".addon.products")
    vo = importlib.import_module(base + ".addon.products.volume_sh.object")
    pl = importlib.import_module(base + ".addon.products.volume_sh.probe_lit")
    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    vol = vo.add(bpy.context, "Volume", scale=(4, 4, 2), resolution=(n, n, n))
    bounds, res = vo.grid(vol)
    rng = np.random.default_rng(0)
    M = (rng.normal(size=(n, n, n, 9, 25, 3)) * 0.01).astype(np.float32)
    M[..., 0, 0, :] += 1.0
    arrays = {"matrix": M, "validity": np.ones((n, n, n), np.float32), "valid": np.ones((n, n, n), bool),
              "offset": np.zeros((n, n, n, 3), np.float32)}
    lo, hi = np.array(bounds[:3]), np.array(bounds[3:])
    core = {"bounds": list(bounds), "resolution": list(res), "order": 3, "order_in": 5,
            "spacing": ((hi - lo) / (np.array(res) - 1)).tolist(), "probes": n ** 3}
    w = products.get("volume_sh").writer
    t = time.perf_counter()
    w.write(vol, None, arrays, {"core": core}, storage="packed")
    t_write = time.perf_counter() - t
    bpy.ops.mesh.primitive_ico_sphere_add(radius=0.2)
    obj = bpy.context.object
    t = time.perf_counter()
    st = pl.volume_state(vol)
    t_read = time.perf_counter() - t
    L = np.zeros((64, 3))
    L[0] = 1.0
    t = time.perf_counter()
    st.relight(L, "bench")
    t_relight = time.perf_counter() - t
    t = time.perf_counter()
    pl._fill_atlas(vol, st)
    t_atlas = time.perf_counter() - t
    pl.setup(obj, scene, vol, "OBJECT")
    times = []
    for i in range(20):
        obj.location = (0.1 * i - 1.0, 0.05 * i, 0.3)
        t = time.perf_counter()
        bpy.context.view_layer.update()  # depsgraph_update_post → probe_lit.sync
        times.append(time.perf_counter() - t)
    print(f"{n}³ probes, 9×25 matrices ({M.nbytes / 2**20:.0f} MiB): store EXR atlas {t_write:.2f} s, "
          f"read back {t_read:.2f} s, relight + gradients {1e3 * t_relight:.0f} ms, per-pixel atlas refill "
          f"{1e3 * t_atlas:.0f} ms, moved object update (median of 20, incl. depsgraph) "
          f"{1e3 * float(np.median(times)):.1f} ms")


if __name__ == "__main__":
    main(int(sys.argv[1]) if len(sys.argv) > 1 else 32)
