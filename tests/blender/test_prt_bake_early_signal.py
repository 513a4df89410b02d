"""``scripts/prt-bake``: Ctrl-C during its own start-up and re-exec exits 130, no traceback.

The signal is sent at moments measured from the launcher's "has no bpy module; using …" line,
which it prints just before re-executing itself with the venv's Python: 0–60 ms later the old
interpreter is exec-ing or the new one is starting up (importing its site-packages) — before
the fix a SIGINT there met Python's default handler (KeyboardInterrupt traceback, exit 1) or no
handler at all (killed, -2).
"""
import os
import pathlib
import signal
import subprocess
import sys
import time

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "scripts" / "prt-bake"


def _env(tmp_path):
    env = {k: v for k, v in os.environ.items() if k not in ("PRT_BAKE_REEXEC", "PYTHONPATH", "VIRTUAL_ENV")}
    env["HOME"] = str(tmp_path / "home")
    os.makedirs(env["HOME"], exist_ok=True)
    return env


@pytest.mark.parametrize("delay_ms", [0, 2, 5, 10, 20, 40, 60])
def test_sigint_around_the_reexec_exits_130(tmp_path, delay_ms):
    out = tmp_path / "out.blend"
    # -S: no site-packages, so this interpreter has no bpy and the script re-executes itself.
    p = subprocess.Popen([sys.executable, "-S", str(SCRIPT), str(tmp_path / "none.blend"), "--output", str(out)],
                         cwd=tmp_path, env=_env(tmp_path), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines = []
    for line in p.stderr:
        lines.append(line)
        if "has no bpy module; using" in line:
            break
    time.sleep(delay_ms / 1000.0)
    p.send_signal(signal.SIGINT)
    _, rest = p.communicate(timeout=120)
    err = "".join(lines) + rest
    assert p.returncode == 130, (p.returncode, err)
    assert "Traceback" not in err and "KeyboardInterrupt" not in err, err
    assert "interrupted" in err and not out.exists()
