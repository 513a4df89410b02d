"""Estimate before allocating: a request that cannot fit is refused before any work, with the
estimate and the machine's memory (core/memory.py, ChunkedJob.estimate_bytes)."""
import time
import tracemalloc

import numpy as np
import pytest

from core import cli, jobs, memory, transfer, volume
from core.transfer import BakeSettings, MeshInput
from tests.core import meshes
from tests.testdata import data_path

LIMIT = 16 * 2**30  # a 16 GiB machine, whatever this one has


@pytest.mark.parametrize("args,words", [
    (["texel", data_path("spot.obj"), "--resolution", "8192", "--order", "8", "--samples", "16"],
     ["texel bake", "8192x8192", "order 8", "96.0 GiB"]),
    (["volume", data_path("cow.obj"), "--bounds", "-1,-1,-1,1,1,1", "--resolution", "64,64,64", "--order", "8",
      "--order-in", "8"], ["64x64x64 probes", "8->8"]),
    (["bake", data_path("stanford-bunny.obj"), "--samples", "65536", "--bounces", "1"],
     ["interreflected transfer bake", "65536 samples", "hit records"]),
])
def test_requests_that_cannot_fit_are_refused_up_front(tmp_path, capsys, monkeypatch, args, words):
    monkeypatch.setenv(memory.ENV_LIMIT, str(LIMIT))
    t = time.perf_counter()
    code = cli.main([str(a) for a in args] + ["--out", str(tmp_path / "out")])
    dt = time.perf_counter() - t
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.startswith("prt: error")]
    assert code == 2 and len(lines) == 1, err
    for w in words + ["needs about", "of memory, but this machine has 16.0 GiB"]:
        assert w in lines[0], (w, lines[0])
    assert "%" not in err and dt < 10  # before any work (no progress line, no rasterising)
    assert not list(tmp_path.iterdir())


def _peak(job):
    tracemalloc.start()
    try:
        list(job.steps())
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


@pytest.mark.parametrize("kw", [dict(order=4, samples=256), dict(order=4, samples=128, mode="interreflected", bounces=2),
                                dict(order=3, samples=64, mode="interreflected", bounces=1)])
def test_transfer_estimate_bounds_the_real_peak(kw):
    v, f = meshes.room(6)
    albedo = np.random.default_rng(0).uniform(0.2, 0.9, (len(v), 3)) if kw.get("bounces") == 1 else 0.7
    job = transfer.TransferBake([MeshInput("r", v, f, albedo=albedo)], BakeSettings(workers=2, **kw))
    est, peak = job.estimate_bytes(), _peak(job)
    assert peak <= est < 8 * peak, (peak, est)


@pytest.mark.parametrize("bounces", [0, 1])
def test_volume_estimate_bounds_the_real_peak(bounces):
    v, f = meshes.room(6)
    s = volume.VolumeSettings(bounds=(-0.8, -0.8, -0.8, 0.8, 0.8, 0.8), resolution=(12, 12, 12), order=4, order_in=4,
                              samples=128, bounces=bounces)
    job = volume.VolumeBake([MeshInput("r", v, f)], s)
    est, peak = job.estimate_bytes(), _peak(job)
    assert peak <= est < 8 * peak, (peak, est)


def test_the_job_loop_checks_every_job(monkeypatch):
    class Big(jobs.ChunkedJob):
        ran = False

        def estimate_bytes(self):
            return 10 * LIMIT

        def passes(self):
            Big.ran = True
            yield from ()

        def total_cost(self):
            return 1.0

        def finish(self, rays):
            return "done"

    monkeypatch.setenv(memory.ENV_LIMIT, str(LIMIT))
    with pytest.raises(memory.MemoryRefused, match="needs about 160.0 GiB"):
        jobs.run(Big())
    assert not Big.ran
