"""Measured errors of the shadow field's attenuation against traced shadows (docs/shadows.md).

    .venv/bin/python bench/shadow_field_errors.py [--samples 4096] [--json OUT]

A unit ball (icosphere, 1280 triangles) baked at the ``core.cli shadowfield`` defaults (order 4,
8 shells, 6·16² directions, 256 rays, PCA 16); receivers on a ground plane (normal +Z) at lateral
offsets 0 … 3 below the ball's centre at heights from touching (1.02) to far (8), and on a wall
(normal +X) beside it; lighting: uniform sky, and sky + a sun (cone of 0.4 rad) at 17° from the
zenith (order 4, Hanning-windowed so its radiance is positive everywhere). Reference: ``--samples`` cosine-weighted rays per receiver against the placed
ball, the radiance being the SH lighting per ray. Prints max and mean |error| of the attenuation
per height, receiver normal and normal mode.
"""
from __future__ import annotations

import argparse
import json
import pathlib
import sys

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from core import sh_lights, shadow_field as sf  # noqa: E402
from tests.core.meshes import sphere  # noqa: E402
from tests.core.test_shadow_field import _sun, traced  # noqa: E402

HEIGHTS = (1.02, 1.25, 1.5, 2.0, 3.0, 5.0, 8.0)
OFFSETS = (0.0, 0.4, 0.8, 1.2, 1.8, 2.5, 3.0)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--samples", type=int, default=4096)
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    v, f = sphere(3, 1.0)
    field = sf.ShadowField.from_result(sf.bake(v, f, sf.ShadowFieldSettings()))
    lights = {"sky": sh_lights.constant(4),
              "sky+sun": _sun([0.3, 0.2, 1.0])}
    rows = []
    for receiver, normal in (("ground", (0.0, 0.0, 1.0)), ("wall", (1.0, 0.0, 0.0))):
        n = np.array(normal)
        for h in HEIGHTS:
            if receiver == "ground":
                pts = np.array([[x, 0.0, 0.0] for x in OFFSETS])
                pos = np.array([0.0, 0.0, h])
            else:  # the wall at x = 0, the ball at distance h in front of it
                pts = np.array([[0.0, y, 0.5] for y in OFFSETS])
                pos = np.array([h, 0.0, 0.5])
            nrm = np.tile(n, (len(pts), 1))
            c = sf.Caster(field, pos)
            for lname, L in lights.items():
                ref = traced(v + pos, f, L, pts, nrm, args.samples)
                row = {"receiver": receiver, "height": h, "light": lname, "min_reference": float(ref[:, 0].min())}
                for m in sf.NORMAL_MODES:
                    e = np.abs(sf.attenuation(c, L, pts, nrm, normal_mode=m) - ref)
                    row[m] = {"max": float(e.max()), "mean": float(e.mean())}
                rows.append(row)
    print(f"{'receiver':8} {'d':>5} {'light':8} {'min ref':>7} " + " ".join(f"{m:>13}" for m in sf.NORMAL_MODES))
    for r in rows:
        print(f"{r['receiver']:8} {r['height']:5.2f} {r['light']:8} {r['min_reference']:7.3f} "
              + " ".join(f"{r[m]['max']:6.3f}/{r[m]['mean']:.3f}" for m in sf.NORMAL_MODES))
    if args.json:
        from core import fileio

        with fileio.atomic_write(args.json) as fh:
            json.dump(rows, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
