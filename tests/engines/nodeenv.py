"""The three.js runtime's npm package (runtimes/threejs/package.json + package-lock.json), installed with
``npm ci`` into build/engines-node (gitignored), and a way to run a node script there."""
import json
import pathlib
import shutil
import subprocess

import pytest

HERE = pathlib.Path(__file__).resolve().parent
PACKAGE = HERE.parents[1] / "runtimes" / "threejs"   # package.json + package-lock.json (three)
ROOT = HERE.parents[1]
PREFIX = ROOT / "build" / "engines-node"


def ensure_three() -> pathlib.Path:
    """build/engines-node with three.js from the lockfile (skips when node/npm are missing)."""
    npm, node = shutil.which("npm"), shutil.which("node")
    if npm is None or node is None:
        pytest.skip("node/npm are not installed: cannot run three.js")
    PREFIX.mkdir(parents=True, exist_ok=True)
    lock = (PACKAGE / "package-lock.json").read_bytes()
    stamp = PREFIX / ".lock-installed"
    if not (stamp.is_file() and stamp.read_bytes() == lock
            and (PREFIX / "node_modules" / "three" / "package.json").is_file()):
        for name in ("package.json", "package-lock.json"):
            shutil.copyfile(PACKAGE / name, PREFIX / name)
        proc = subprocess.run([npm, "ci", "--no-audit", "--no-fund"], cwd=PREFIX, capture_output=True,
                              text=True, timeout=300)
        assert proc.returncode == 0, f"npm ci (three.js) failed:\n{proc.stdout}\n{proc.stderr}"
        stamp.write_bytes(lock)
    return PREFIX


def run_node(script: pathlib.Path, payload, extra_files=()) -> dict:
    """Copy ``script`` (and ``extra_files``: (source, name)) next to node_modules, run it with
    ``payload`` as JSON on stdin, return its JSON stdout ('three' resolves from there)."""
    prefix = ensure_three()
    for src, name in [(script, script.name), *extra_files]:
        dst = prefix / name
        dst.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(src, dst)
    proc = subprocess.run([shutil.which("node"), str(prefix / script.name)], input=json.dumps(payload),
                          capture_output=True, text=True, timeout=120, cwd=prefix)
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout)
