"""Core bakes on a real Dask cluster (scheduler + 2 worker processes on 127.0.0.1, started by
the test as docs/cluster.md says): the arrays equal the local bake's bit for bit — transfer
with bounces, volume, texel — also when a worker is killed mid-bake; the workers get the code
by upload; cancel stops the tasks; memory is estimated before anything is sent."""
import importlib.util
import json
import os
import signal
import sys
import time

import numpy as np
import pytest

distributed = pytest.importorskip("distributed")

from core import cli, cluster, jobs, texel, transfer, volume  # noqa: E402
from core.log import Log  # noqa: E402
from core.scene import MeshInput  # noqa: E402
from tests import dask_cluster  # noqa: E402
from tests.core import meshes  # noqa: E402


@pytest.fixture(scope="module")
def dask(tmp_path_factory):
    c = dask_cluster.Cluster(tmp_path_factory.mktemp("dask"), workers=2)
    try:
        client = c.client()
        yield c, client
        client.close()
    finally:
        c.stop()


def scene(n=16):
    v, f = meshes.grid(n, 2.0)
    s, sf = meshes.sphere(2, 0.4, (0.1, 0.0, 0.42))
    return [MeshInput("floor", v, f, albedo=(0.8, 0.6, 0.4)), MeshInput("ball", s, sf, albedo=0.7)]


def bounce_settings(**kw):
    # workers=2 fixes the chunking (tapered ranges) of both bakes; small chunks: many tasks
    return transfer.BakeSettings(**{"order": 3, "samples": 32, "mode": "interreflected", "bounces": 2,
                                    "workers": 2, "chunk_rays": 1 << 11, **kw})


def assert_same_result(a, b):
    assert a.arrays.keys() == b.arrays.keys()
    for t in a.arrays:
        assert a.arrays[t].keys() == b.arrays[t].keys()
        for k in a.arrays[t]:
            x, y = a.arrays[t][k], b.arrays[t][k]
            assert x.dtype == y.dtype and x.shape == y.shape
            assert np.array_equal(x, y), f"{t}/{k} differs: max {np.abs(x.astype(float) - y).max()}"
    strip = lambda m: {k: v for k, v in m.items() if k != "timings"}  # noqa: E731
    assert json.dumps(strip(a.metadata), sort_keys=True, default=str) == \
        json.dumps(strip(b.metadata), sort_keys=True, default=str)


def test_workers_get_the_code_by_upload(dask):
    c, client = dask
    # started where the checkout is not importable: only the upload gives them the code
    assert not any(client.run(lambda: importlib.util.find_spec("core") is not None).values())
    cluster.ship_code(client)
    files = client.run(lambda: sys.modules["core"].__file__)
    assert all("prt_core_" in f and ".zip" in f for f in files.values()), files


def test_transfer_with_bounces_equals_the_local_bake(dask):
    _, client = dask
    local = jobs.run(transfer.TransferBake(scene(), bounce_settings()))
    seen = []
    job = transfer.TransferBake(scene(), bounce_settings())
    res = cluster.run(job, client, progress=seen.append)
    assert_same_result(local, res)
    stages = [p.stage for p in seen]
    assert stages[0] == "trace" and "bounce 2/2" in stages and stages[-1] == "done"
    assert all(b.fraction >= a.fraction for a, b in zip(seen, seen[1:]))  # progress as for a local bake
    assert res.metadata["rays"] == local.metadata["rays"] > 0


@pytest.fixture(scope="module")
def kill_reference():
    return jobs.run(transfer.TransferBake(scene(20), bounce_settings(chunk_rays=1 << 10)))


def kill(client, which):
    """SIGKILL the worker processes at the addresses ``which`` (their nannies restart them)."""
    pids = client.run(os.getpid)
    for w in which:
        os.kill(pids[w], signal.SIGKILL)
    return list(which)


def most_hit_records(client):
    held = {w: [k for k in keys if str(k).startswith("prt-trace-")] for w, keys in client.has_what().items()}
    return max(held, key=lambda w: len(held[w]))


# When the kill happens: (progress stage it waits for, how many of its chunks first, whom).
KILLS = {
    "during the trace": ("trace", 3, "busiest"),
    "in bounce round 1": ("bounce 1", 1, "busiest"),  # the holder of most hit records
    "in bounce round 2": ("bounce 2", 1, "busiest"),
    "right before a gather": ("bounce 1", 1, "gather"),  # a finished result's worker, then gather it
    # Dask's active memory manager drops the broadcast copies down to one: the state's holder
    # dies with the only copy (a loaded machine's flake: FutureCancelledError in a gather)
    "with the only copy of the state": ("bounce 1", 2, "state"),
    "every worker at once": ("bounce 1", 2, "all"),  # the scattered state and round data are lost too
}


@pytest.mark.parametrize("moment", list(KILLS))
def test_a_worker_killed_mid_bake_gives_the_same_bytes(dask, kill_reference, moment, monkeypatch):
    """Workers are SIGKILLed at several moments of a bake with bounces: their running tasks, the
    hit records they held (jobs.Held), the results not yet gathered and, when every worker dies,
    the scattered state and round data are all recomputed or sent again (their nannies restart
    them; the upload plugin gives the new processes the code), and the arrays equal the local
    bake's bit for bit."""
    _, client = dask
    client.wait_for_workers(2, timeout=60)
    stage, after, whom = KILLS[moment]
    killed, seen = [], []

    def progress(p):
        seen.append(p.stage)
        if killed or sum(s.startswith(stage) for s in seen) < after:
            return
        if whom == "busiest":
            victim = most_hit_records(client)
            assert client.has_what()[victim], "the victim holds data of the bake"
            killed.extend(kill(client, [victim]))
        elif whom == "state":
            client.amm.run_once()
            holders = [w for k, ws in client.who_has().items() if str(k).startswith("TransferBake-") for w in ws]
            killed.extend(kill(client, holders[:1]))
        elif whom == "all":
            killed.extend(kill(client, list(client.run(os.getpid))))
        else:
            armed.append(True)

    armed = []
    if whom == "gather":
        result = distributed.Future.result

        def gather_after_kill(fut, *a, **kw):
            if armed and not killed and "-out-" in str(fut.key):
                while fut.status == "pending":  # finished: the client knows where it is...
                    time.sleep(0.002)
                killed.extend(kill(client, client.who_has(fut)[fut.key]))  # ...and that worker dies
            return result(fut, *a, **kw)
        monkeypatch.setattr(distributed.Future, "result", gather_after_kill)

    job = transfer.TransferBake(scene(20), bounce_settings(chunk_rays=1 << 10))
    res = cluster.run(job, client, progress=progress)
    monkeypatch.undo()
    assert killed, f"no worker was killed {moment}"
    assert_same_result(kill_reference, res)
    if whom == "all":  # Dask forgot the scattered data: sent again from here, the lost groups resubmitted
        assert job.timings["cluster_rescattered"] >= 1 and job.timings["cluster_resubmitted"] >= 1
    assert not client.futures, "every future of the bake was released"
    client.wait_for_workers(2, timeout=60)  # the nannies brought them back, for the next tests


def test_a_bake_lost_more_often_than_the_retries_is_one_clear_error(dask, monkeypatch):
    _, client = dask
    client.wait_for_workers(2, timeout=60)
    monkeypatch.setattr(cluster, "RETRIES", 0)  # the first loss is already one too many
    killed = []

    def progress(p):
        if p.stage.startswith("bounce 1") and not killed:
            killed.extend(kill(client, list(client.run(os.getpid))))

    job = transfer.TransferBake(scene(20), bounce_settings(chunk_rays=1 << 10))
    with pytest.raises(cluster.ClusterError, match=r"^chunks of the 'bounce-1of2' pass were lost with their "
                       r"workers 1 time \(FutureCancelledError: .*see their logs$") as ex:
        cluster.run(job, client, progress=progress)
    assert "\n" not in str(ex.value) and job.result is None
    assert not client.futures
    client.wait_for_workers(2, timeout=60)


def test_ctrl_c_while_lost_chunks_are_resubmitted_cancels_every_task(dask, monkeypatch):
    _, client = dask
    client.wait_for_workers(2, timeout=60)
    revive, killed, revived = cluster._Mapper._revive, [], []

    def revive_then_ctrl_c(self, *a):
        revive(self, *a)  # the lost data scattered again, the lost groups resubmitted...
        revived.append(self.stats["resubmitted"])
        raise KeyboardInterrupt  # ...and Ctrl-C right then

    monkeypatch.setattr(cluster._Mapper, "_revive", revive_then_ctrl_c)

    def progress(p):
        if p.stage.startswith("bounce 1") and not killed:
            killed.extend(kill(client, list(client.run(os.getpid))))

    job = transfer.TransferBake(scene(20), bounce_settings(chunk_rays=1 << 10))
    with pytest.raises(KeyboardInterrupt):
        cluster.run(job, client, progress=progress)
    assert killed and revived and revived[0] >= 1
    assert job.result is None and not client.futures, "the resubmitted futures were cancelled too"
    client.wait_for_workers(2, timeout=60)


def test_volume_equals_the_local_bake(dask):
    _, client = dask
    # bounces=2: the surfaces' interreflected transfer bake runs first, then probes and offsets
    s = dict(bounds=(-1.0, -1.0, 0.02, 1.0, 1.0, 0.9), resolution=(4, 4, 3), order=2, order_in=3, samples=64,
             surface_samples=16, bounces=2, workers=2, chunk_rays=1 << 10)
    local = jobs.run(volume.VolumeBake(scene(8), volume.VolumeSettings(**s)))
    seen = []
    res = cluster.run(volume.VolumeBake(scene(8), volume.VolumeSettings(**s)), client, progress=seen.append)
    assert_same_result(local, res)
    stages = {p.stage.split(" ")[0] + (" " + p.stage.split(" ")[1] if p.stage.startswith("surface") else "")
              for p in seen}
    assert {"surface trace", "surface bounce", "probe", "offset"} <= stages
    assert res.metadata["probes_offset"] > 0  # the offset passes (round data: the offsets) ran


def test_texel_equals_the_local_bake(dask):
    _, client = dask
    quad_v = np.array([[-1.0, -1.0, 0.0], [1.0, -1.0, 0.0], [1.0, 1.0, 0.0], [-1.0, 1.0, 0.0]])
    quad_f = np.array([[0, 1, 2], [0, 2, 3]])
    plane = MeshInput("plane", quad_v, quad_f, albedo=0.8)
    bv, bf = meshes.sphere(1, 0.3, (0.0, 0.0, 0.35))

    def job():
        return texel.TexelBake([plane, MeshInput("ball", bv, bf, albedo=0.6)],
                               [texel.TexelTarget(plane, (quad_v[:, :2] + 1.0) / 2.0)],
                               bounce_settings(samples=16, bounces=1),
                               texel.TexelSettings(resolution=16, margin=2, ldprt=1, iterations=2))

    local = jobs.run(job())
    res = cluster.run(job(), client)  # LDPRT fit and assembly run here, the tracing on the cluster
    assert_same_result(local, res)


def test_closing_the_steps_cancels_every_task(dask):
    _, client = dask
    job = transfer.TransferBake(scene(20), bounce_settings(chunk_rays=1 << 9))
    it = cluster.steps(job, client)
    next(it)
    it.close()  # what Ctrl-C or Esc does
    assert job.result is None
    assert not client.futures, "no future of the bake is left on the cluster"


def test_ctrl_c_mid_bake_cancels_every_task(dask):
    _, client = dask
    job = transfer.TransferBake(scene(20), bounce_settings(chunk_rays=1 << 9))

    def progress(p):
        if p.stage.startswith("bounce"):
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        cluster.run(job, client, progress=progress)
    assert job.result is None and not client.futures


def test_memory_is_estimated_and_a_job_too_big_refused(dask, monkeypatch):
    _, client = dask
    job = transfer.TransferBake(scene(), bounce_settings())
    est = cluster.estimate(job, workers=2, threads=1)
    assert est.state >= job.scene.positions.nbytes + job._face_records.nbytes
    assert est.held == -(-job.held_bytes() // 2)
    log = Log()
    cluster.check_memory(job, client, log)
    assert "GiB per worker" in log.messages()[-1][1]
    monkeypatch.setattr(cluster, "BYTES_PER_TRIANGLE", 1 << 30)  # a scene far too big for 3 GiB
    with pytest.raises(cluster.ClusterError, match=r"GiB per worker .* memory limit of 3\.00 GiB"):
        cluster.run(transfer.TransferBake(scene(), bounce_settings()), client)
    assert not client.futures  # refused before anything was sent


def test_cli_scheduler_option_writes_the_local_bytes(dask, tmp_path, capsys):
    import trimesh

    c, _ = dask
    v, f = meshes.sphere(2, 0.5)
    trimesh.Trimesh(v, f, process=False).export(tmp_path / "ball.obj")
    gv, gf = meshes.grid(8, 2.0, z=-0.5)
    trimesh.Trimesh(gv, gf, process=False).export(tmp_path / "floor.obj")
    common = [str(tmp_path / "ball.obj"), str(tmp_path / "floor.obj"), "--order", "2", "--samples", "16",
              "--bounces", "1", "--workers", "2"]
    assert cli.main(["bake", *common, "--out", str(tmp_path / "local.npz")]) == 0
    assert cli.main(["bake", *common, "--scheduler", c.address, "--out", str(tmp_path / "dask.npz")]) == 0
    a, b = np.load(tmp_path / "local.npz"), np.load(tmp_path / "dask.npz")
    assert sorted(a.files) == sorted(b.files)
    for k in a.files:
        if k != "metadata":
            assert np.array_equal(a[k], b[k]), k
    vol = [str(tmp_path / "ball.obj"), str(tmp_path / "floor.obj"), "--bounds", "-1,-1,-0.4,1,1,1",
           "--resolution", "3,3,3", "--order", "2", "--order-in", "2", "--samples", "32", "--surface-samples", "8",
           "--workers", "2"]
    assert cli.main(["volume", *vol, "--out", str(tmp_path / "vl.npz")]) == 0
    assert cli.main(["volume", *vol, "--scheduler", c.address, "--out", str(tmp_path / "vd.npz")]) == 0
    a, b = np.load(tmp_path / "vl.npz"), np.load(tmp_path / "vd.npz")
    assert sorted(a.files) == sorted(b.files)
    for k in a.files:
        if a[k].dtype.kind != "U":  # metadata (JSON, with timings)
            assert np.array_equal(a[k], b[k]), k
    capsys.readouterr()
    assert cli.main(["bake", *common, "--scheduler", "tcp://127.0.0.1:9", "--out", str(tmp_path / "x.npz")]) == 2
    err = capsys.readouterr().err
    assert "cannot reach the Dask scheduler at tcp://127.0.0.1:9" in err and "dask scheduler" in err
    assert not (tmp_path / "x.npz").exists()


def test_missing_distributed_is_one_line_naming_the_install(monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(sys.modules, "distributed", None)  # import distributed -> ImportError
    with pytest.raises(cluster.ClusterError, match=r"pip install distributed==\d"):
        cluster.connect("tcp://127.0.0.1:8786")
    v, f = meshes.sphere(1, 0.5)
    import trimesh

    trimesh.Trimesh(v, f, process=False).export(tmp_path / "ball.obj")
    rc = cli.main(["bake", str(tmp_path / "ball.obj"), "--scheduler", "tcp://127.0.0.1:8786",
                   "--out", str(tmp_path / "t.npz")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "pip install distributed==" in err[0]


def test_dask_is_not_bundled_in_the_extension_and_core_imports_without_it():
    import importlib.util as iu

    spec = iu.spec_from_file_location("build_extension", cluster.pathlib.Path(cli.__file__).parents[1]
                                      / "scripts" / "build_extension.py")
    build = iu.module_from_spec(spec)
    spec.loader.exec_module(build)
    bundled = {name for name, _ in build.BINARY_WHEELS + build.PURE_WHEELS}
    assert not bundled & {"dask", "distributed", "cloudpickle", "tornado", "msgpack"}, bundled
    # a bake without --scheduler never imports distributed (it stays optional for the core)
    code = ("import sys; sys.modules['distributed'] = None\n"
            "from core import cli, cluster, cluster_cli, batch, transfer, volume, texel\n"
            "assert cli.build_parser().parse_args(['bake', 'x.obj', '--out', 'y.npz']).scheduler is None\n")
    import subprocess

    out = subprocess.run([sys.executable, "-c", code], cwd=cluster.pathlib.Path(cli.__file__).parents[1],
                         capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
