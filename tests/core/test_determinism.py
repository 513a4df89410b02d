"""Same bake everywhere: bit-identical for any chunk size, worker count and BLAS kernel.

What the design guarantees (``docs/conventions.md``, Reproducibility): the Monte-Carlo sums
are exact (:mod:`core.fixedsum`; the probe volume's hit sums over real data too, through
``exact_products``), the ray directions and the SH rotations are fixed-order
elementwise sums (no BLAS), the bounce gathers are per-row segmented sums. So results are
compared with ``array_equal`` here, across chunkings and across OpenBLAS kernels (Haswell's
FMA kernels, Sandybridge's, Prescott's), each in its own process.
"""
import fractions
import hashlib
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from core import fixedsum, frames, jobs, sh_rotate, transfer, volume
from core.transfer import BakeSettings, MeshInput
from tests.core import meshes

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def test_exact_table_sums_are_exact_in_any_order():
    rng = np.random.default_rng(0)
    w = rng.standard_normal((300, 5)) * np.array([1e-9, 1e-3, 1.0, 1e3, 0.0])
    t = fixedsum.exact_table(w)
    assert np.all(np.abs(t - w) <= 2.0 ** -52 * np.abs(w).sum(axis=0) + 0.0)  # moved by ≤ q/2
    mask = rng.random((40, 300)) < 0.4
    got = fixedsum.masked_sums(mask, t)
    for r in range(0, 40, 7):  # the exact rational sum, rounded once, is what came out
        for c in range(5):
            ref = sum(fractions.Fraction(float(x)) for x in t[mask[r], c])
            assert got[r, c] == float(ref)
    perm = rng.permutation(300)  # another order of the samples: the same bits
    assert np.array_equal(fixedsum.masked_sums(mask[:, perm], t[perm]), got)
    assert np.array_equal(fixedsum.masked_sums(mask[:3], t), got[:3])  # another row count


def test_exact_products_are_exact_per_slice_and_close_to_the_float64_product():
    rng = np.random.default_rng(2)
    for S in (1, 7, 1000, 70000):  # one to three slices of the table
        a, b, n = fixedsum.product_bits(S)
        assert S * 2.0 ** (a + b) <= 2.0 ** 53 and n * b >= 30
        w = rng.standard_normal((S, 4)) * np.array([1e-6, 1.0, 1e4, 0.0])
        t = fixedsum.product_table(w)
        assert t.shape == (S, 4 * n) and np.array_equal(t.reshape(S, n, 4).sum(axis=1)[:, 3], np.zeros(S))
        x = (rng.standard_normal((9, S)) * np.exp(rng.uniform(-30, 30, (9, 1)))).astype(np.float32)
        x[3] = 0.0
        x[4, :-1] *= 1e-12  # one bright ray: the rest is rounded at 2^-27 of it
        got = fixedsum.exact_products(x, t)
        ref = x.astype(np.float64) @ w
        scale = np.abs(x).max(axis=1, keepdims=True).astype(np.float64) * np.abs(w).max(axis=0) * S
        assert np.all(np.abs(got - ref) <= 2.0 ** -26 * scale), S
        assert np.array_equal(got[3], np.zeros(4))
        perm = rng.permutation(S)  # another order of the samples, other rows around: the same bits
        assert np.array_equal(fixedsum.exact_products(x[:, perm], t[perm]), got)
        assert np.array_equal(fixedsum.exact_products(x[5:7], t), got[5:7])
    r, c = 3, 1  # an exact sum, slice by slice (S = 1000: the products of the first slice)
    x = rng.standard_normal((4, 1000)).astype(np.float32)
    a = fixedsum.product_bits(1000)[0]
    e = np.frexp(np.abs(x[r]).max())[1]
    xi = np.rint(np.ldexp(x[r].astype(np.float64), a - e))
    t = fixedsum.product_table(rng.standard_normal((1000, 2)))
    assert (xi @ t)[c] == float(sum(fractions.Fraction(float(p)) * fractions.Fraction(float(q))
                                    for p, q in zip(xi, t[:, c])))


def test_rotation_and_directions_do_not_depend_on_the_batch():
    rng = np.random.default_rng(1)
    D = sh_rotate.rotation_matrix(sh_rotate.euler_zyz_matrix(0.3, 1.1, -0.4), 5)
    t = rng.standard_normal((513, 25)).astype(np.float32)
    full = sh_rotate.apply_matrix(D, t)
    assert np.array_equal(np.concatenate([sh_rotate.apply_matrix(D, t[a:a + 37]) for a in range(0, 513, 37)]), full)
    assert np.abs(full - t @ D.T.astype(np.float32)).max() < 1e-5
    R = sh_rotate.euler_zyz_matrix(*rng.uniform(0, 3, (3, 97))).astype(np.float32)
    ld = rng.standard_normal((64, 3)).astype(np.float32)
    d = frames.rotate_directions(R, ld)
    assert np.array_equal(np.concatenate([frames.rotate_directions(R[a:a + 10], ld) for a in range(0, 97, 10)]), d)
    assert np.abs(d - np.matmul(ld[None], R.transpose(0, 2, 1)).reshape(-1, 3)).max() < 1e-6


def _scene():
    v, f = meshes.room(3)
    cz = v[f].mean(axis=1)[:, 2]
    f = f[cz < v[:, 2].max() - 1e-9]
    sv, sf = meshes.sphere(2, radius=0.3, center=(0.1, -0.2, -0.5))
    return [MeshInput("box", v, f, albedo=(0.7, 0.6, 0.5)), MeshInput("ball", sv, sf, albedo=0.5)]


@pytest.mark.parametrize("mode,bounces", [("shadowed", 0), ("interreflected", 2)])
def test_bake_is_bit_identical_for_any_chunking_and_workers(mode, bounces):
    ms = _scene()
    ref = None
    for workers, chunk in ((1, 1 << 17), (2, 64 * 3), (2, 64 * 41), (1, 64 * 7)):
        got = transfer.bake(ms, BakeSettings(order=4, samples=64, mode=mode, bounces=bounces, seed=3,
                                             workers=workers, chunk_rays=chunk)).transfers
        if ref is None:
            ref = got
            assert np.abs(got["box"]).max() > 0
        for k in ref:
            assert np.array_equal(got[k], ref[k]), (workers, chunk, k)


_VOLUME = dict(bounds=(-0.8, -0.8, -0.8, 0.8, 0.8, 0.8), resolution=(3, 3, 3), order=3, order_in=4, samples=64,
               surface_samples=32)


@pytest.mark.parametrize("bounces", [1, 2])  # 1: colour-factored hit gathers; 2 (coloured box): unfactored
def test_volume_with_bounces_is_bit_identical_for_any_chunking_and_workers(bounces):
    ref = None
    for workers, chunk in ((1, 1 << 17), (2, 64 * 2), (2, 64 * 5), (1, 64 * 7)):
        job = volume.VolumeBake(_scene(), volume.VolumeSettings(**_VOLUME, bounces=bounces, workers=workers,
                                                                chunk_rays=chunk))
        got = jobs.run(job)["matrix"]
        if ref is None:
            ref = got
            assert job.surface_order == 4 and job.factored == (bounces == 1)
            assert np.abs(got[..., :, 1:, :]).max() > 1e-3  # the hit term is in the matrices
        assert np.array_equal(got, ref), (workers, chunk, np.abs(got - ref).max())


_CHILD = r"""
import hashlib, json, sys
import numpy as np
sys.path.insert(0, {root!r})
from tests.core.test_determinism import _scene
from core import transfer, volume
from core.transfer import BakeSettings
out = {{}}
for mode, b in (("shadowed", 0), ("interreflected", 1)):
    t = transfer.bake(_scene(), BakeSettings(order=4, samples=64, mode=mode, bounces=b, chunk_rays=64 * 37)).transfers
    out[mode] = hashlib.sha256(b"".join(t[k].tobytes() for k in sorted(t))).hexdigest()
vs = volume.VolumeSettings(bounds=(-0.8, -0.8, -0.8, 0.8, 0.8, 0.8), resolution=(3, 3, 3), order=3, samples=64,
                           bounces=0, chunk_rays=64 * 5)
out["volume"] = hashlib.sha256(np.ascontiguousarray(volume.bake(_scene(), vs)["matrix"]).tobytes()).hexdigest()
from tests.core.test_determinism import _VOLUME
for b in (1, 2):
    m = volume.bake(_scene(), volume.VolumeSettings(**_VOLUME, bounces=b, chunk_rays=64 * 5))["matrix"]
    out[f"volume bounces {{b}}"] = hashlib.sha256(np.ascontiguousarray(m).tobytes()).hexdigest()
print(json.dumps(out))
"""


def test_bake_is_bit_identical_across_blas_kernels():
    """Each OpenBLAS kernel family in its own process (it picks one at load time)."""
    res = {}
    for core in ("Haswell", "Sandybridge", "Prescott"):
        env = {**os.environ, "OPENBLAS_CORETYPE": core, "OPENBLAS_VERBOSE": "2"}
        p = subprocess.run([sys.executable, "-c", _CHILD.format(root=ROOT)], capture_output=True, text=True,
                           env=env, cwd=ROOT, timeout=300)
        assert p.returncode == 0, p.stderr[-2000:]
        res[core] = json.loads(p.stdout.strip().splitlines()[-1])
    assert res["Haswell"] == res["Sandybridge"] == res["Prescott"], res
