"""The Flamenco job type sketch (scripts/flamenco/prt_bake_batch.js) with a stand-in ``author``
object under node: one blender-render task per file, the headless prt_bake command line, and
refusals. NOT a test against Flamenco itself (none runs here): docs/cluster.md says so."""
import json
import pathlib
import shutil
import subprocess

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]
JOB = ROOT / "scripts" / "flamenco" / "prt_bake_batch.js"
NODE = shutil.which("node")

HARNESS = r"""
const fs = require("fs");
const src = fs.readFileSync(process.argv[2], "utf8");
const tasks = [];
const author = {
  Task: (name, type) => ({ name, type, commands: [], addCommand(c) { this.commands.push(c); } }),
  Command: (name, params) => ({ name, params }),
};
const job = { settings: JSON.parse(process.argv[3]), addTask: (t) => tasks.push(t) };
const fn = new Function("author", src + "\nreturn {JOB_TYPE, compileJob};");
const mod = fn(author);
try { mod.compileJob(job); console.log(JSON.stringify({ label: mod.JOB_TYPE.label, tasks })); }
catch (e) { console.log(JSON.stringify({ error: String(e) })); }
"""


def compile_job(tmp_path, settings):
    h = tmp_path / "harness.js"
    h.write_text(HARNESS)
    out = subprocess.run([NODE, str(h), str(JOB), json.dumps(settings)], capture_output=True, text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)


@pytest.mark.skipif(NODE is None, reason="node is not installed")
def test_one_blender_task_per_file_running_prt_bake(tmp_path):
    doc = compile_job(tmp_path, {"blendfiles": "/farm/a.blend; /farm/sub/b.blend", "output_dir": "/farm/out/",
                                 "options": "--order 2 --samples 64"})
    assert [t["name"] for t in doc["tasks"]] == ["prt-bake-a", "prt-bake-b"]
    cmd = doc["tasks"][1]["commands"][0]
    assert doc["tasks"][1]["type"] == "blender" and cmd["name"] == "blender-render"
    p = cmd["params"]
    # Flamenco runs {exe} {exeArgs} {argsBefore} {blendfile} {args}: blender -b -y -c prt_bake FILE ...
    assert p["argsBefore"] == ["-c", "prt_bake"] and p["blendfile"] == "/farm/sub/b.blend"
    assert p["args"] == ["--order", "2", "--samples", "64", "--output", "/farm/out/b.blend"]


@pytest.mark.skipif(NODE is None, reason="node is not installed")
def test_refuses_reserved_options_and_name_clashes(tmp_path):
    assert "--in-place is set" in compile_job(tmp_path, {"blendfiles": "a.blend", "output_dir": "o",
                                                         "options": "--in-place"})["error"]
    assert "two inputs named a.blend" in compile_job(tmp_path, {"blendfiles": "x/a.blend;y/a.blend",
                                                                "output_dir": "o", "options": ""})["error"]
