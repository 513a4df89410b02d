"""A/B of the probe volume's hit term: the exact fixed-order sums (``fixedsum.exact_products``,
bit-identical on every CPU) against the float32 BLAS product it replaced, alternately in one
process on the same scene and settings.

    .venv/bin/python bench/ab_volume_hits.py [--scene "room, window"] [--resolution 8]
                                             [--samples 1024] [--bounces 1] [--repeat 3]

Reports the best wall time and CPU seconds of each variant (the probe passes, with the
surfaces' transfer given; ``--with-surfaces``: the whole bake) and the new/old ratios; also
the largest difference of the matrices.
"""
from __future__ import annotations

import argparse
import pathlib
import sys
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.volume_scenes import SCENES  # noqa: E402
from core import jobs, sh, volume  # noqa: E402


class BlasHits(volume.VolumeBake):
    """The old hit sum: one float32 BLAS product (rounding depends on kernel and shape)."""

    def _ray_sums(self, dense):
        if not hasattr(self, "_yo_w32"):
            self._yo_w32 = (sh.eval_basis(self.local_dirs, self.settings.order) * self.weight).astype(np.float32)
        return dense @ self._yo_w32


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--scene", default="room, window", choices=sorted(SCENES))
    ap.add_argument("--resolution", type=int, default=8)
    ap.add_argument("--samples", type=int, default=1024)
    ap.add_argument("--order", type=int, default=3)
    ap.add_argument("--order-in", type=int, default=5)
    ap.add_argument("--bounces", type=int, default=1)
    ap.add_argument("--workers", type=int, default=0)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--with-surfaces", action="store_true", help="time the surfaces' bake too (the whole bake)")
    ap.add_argument("--albedo", default="0.7", help="r,g,b or grey (coloured with --bounces 2: unfactored gathers)")
    a = ap.parse_args(argv)
    alb = [float(x) for x in a.albedo.split(",")]
    meshes, bounds = SCENES[a.scene](albedo=alb[0] if len(alb) == 1 else tuple(alb))

    # The surfaces' transfer once, shared (the A/B is about the probe passes).
    from core import transfer

    mode = "shadowed" if a.bounces == 1 else "interreflected"
    st = transfer.bake(meshes, transfer.BakeSettings(order=a.order_in, samples=256, mode=mode,
                                                     bounces=max(0, a.bounces - 1))).transfers
    s = dict(bounds=bounds, resolution=(a.resolution,) * 3, samples=a.samples, order=a.order,
             order_in=a.order_in, bounces=a.bounces, workers=a.workers)
    best = {"new": [np.inf, np.inf], "old": [np.inf, np.inf]}
    mats = {}
    for r in range(a.repeat):
        for name, cls in (("old", BlasHits), ("new", volume.VolumeBake)) if r % 2 else \
                (("new", volume.VolumeBake), ("old", BlasHits)):
            w0, c0 = time.perf_counter(), time.process_time()
            res = jobs.run(cls(meshes, volume.VolumeSettings(**s), surface_transfer=None if a.with_surfaces else st))
            w, c = time.perf_counter() - w0, time.process_time() - c0
            best[name] = [min(best[name][0], w), min(best[name][1], c)]
            mats[name] = res["matrix"]
    d = np.abs(mats["new"].astype(np.float64) - mats["old"]).max()
    print(f"scene {a.scene!r}, {a.resolution}^3 probes x {a.samples} rays, order {a.order}->{a.order_in}, "
          f"bounces {a.bounces}, albedo {a.albedo}, best of {a.repeat}")
    for k in ("old", "new"):
        print(f"  {k}: wall {best[k][0]:.3f} s, cpu {best[k][1]:.3f} s")
    print(f"  new/old: wall {best['new'][0] / best['old'][0]:.3f}, cpu {best['new'][1] / best['old'][1]:.3f}; "
          f"max |new - old| = {d:.3g} (max |matrix| {np.abs(mats['old']).max():.3g})")


if __name__ == "__main__":
    main()
