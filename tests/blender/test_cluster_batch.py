"""``scripts/prt-bake-batch`` on a real Dask cluster (scheduler + 2 workers on 127.0.0.1): three
.blend files, one of them broken; per-file status and log, the broken one retried, a summary,
the good ones baked into the output folder and nothing written there for the broken one."""
import json
import os
import pathlib
import subprocess
import sys

import bpy
import pytest

import scenes as S

pytest.importorskip("distributed")

ROOT = pathlib.Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
from tests import dask_cluster  # noqa: E402

SCRIPT = ROOT / "scripts" / "prt-bake-batch"


@pytest.fixture
def blends(clean_scene, tmp_path):
    src = tmp_path / "in"
    src.mkdir()
    paths = []
    for name, subdiv in (("alpha", 2), ("beta", 3)):
        bpy.ops.wm.read_homefile(use_empty=True)
        plane = S.add_grid(subdivisions=subdiv)
        S.select(plane)
        paths.append(src / f"{name}.blend")
        bpy.ops.wm.save_as_mainfile(filepath=str(paths[-1]))
    broken = src / "broken.blend"
    broken.write_bytes(b"BLENDER-v405 this is not a blend file\n" * 50)
    return [paths[0], broken, paths[1]]


def test_a_batch_with_a_broken_file(blends, tmp_path):
    cluster = dask_cluster.Cluster(tmp_path / "dask", workers=2)
    try:
        cluster.client().close()  # both workers are up
        out = tmp_path / "out"
        env = {**os.environ, "HOME": str(tmp_path / "home")}
        proc = subprocess.run([sys.executable, str(SCRIPT), "--scheduler", cluster.address, *map(str, blends),
                               "--order", "1", "--samples", "4", "--output-dir", str(out), "--retries", "1"],
                              capture_output=True, text=True, timeout=300, env=env)
    finally:
        cluster.stop()
    assert proc.returncode == 1, proc.stderr  # some file failed
    assert proc.stdout.strip(), proc.stderr
    doc = json.loads(proc.stdout)
    by = {pathlib.Path(r["file"]).stem: r for r in doc["results"]}
    assert [pathlib.Path(r["file"]).stem for r in doc["results"]] == ["alpha", "broken", "beta"]  # input order
    assert (doc["files"], doc["ok"], doc["failed"]) == (3, 2, 1)
    assert by["alpha"]["status"] == by["beta"]["status"] == "ok" and by["alpha"]["attempts"] == 1
    assert by["broken"]["status"] == "failed" and by["broken"]["returncode"] == 2
    assert by["broken"]["attempts"] == 2  # retried once
    assert "summary: 2 of 3 baked, 1 failed" in proc.stderr
    # per-file logs (with prt-bake's own message for the broken file), and the summary file
    logs = out / "logs"
    assert "broken.blend" in (logs / "broken.log").read_text()
    assert "saved" in (logs / "alpha.log").read_text()
    assert json.loads((logs / "prt-bake-batch.json").read_text())["failed"] == 1
    # the output folder: the two baked files, nothing for the broken one, no temporary left
    assert sorted(p.name for p in out.iterdir()) == ["alpha.blend", "beta.blend", "logs"]
    for name, verts in (("alpha", 9), ("beta", 16)):
        bpy.ops.wm.open_mainfile(filepath=str(out / f"{name}.blend"))
        obj = next(o for o in bpy.data.objects if o.type == "MESH")
        meta = json.loads(obj["prt_bake"])["sh_transfer"]
        assert meta["order"] == 1 and meta["samples"] == 4
        assert len(obj.data.vertices) == verts


def test_batch_usage_errors_are_one_line_each(tmp_path):
    (tmp_path / "a.blend").write_bytes(b"x")
    proc = subprocess.run([sys.executable, str(SCRIPT), "--scheduler", "tcp://127.0.0.1:9", str(tmp_path / "a.blend"),
                           str(tmp_path / "missing.blend"), "--output", "x.blend", "--output-dir", str(tmp_path / "o")],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert any("missing.blend: file not found" in ln for ln in lines), lines
    assert any("--output is set by the batch" in ln for ln in lines), lines
    assert "Traceback" not in proc.stderr and not (tmp_path / "o").exists()
