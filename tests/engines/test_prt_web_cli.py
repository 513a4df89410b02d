"""scripts/prt-web: bad input is one line and exit 2, before any server or browser starts."""
import pathlib
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[2]


def _run(*args):
    return subprocess.run([sys.executable, str(ROOT / "scripts" / "prt-web"), *map(str, args)], capture_output=True,
                          text=True, timeout=60)


def test_bad_input(tmp_path):
    p = _run(tmp_path / "nope")
    assert p.returncode == 2 and "no such folder" in p.stderr
    p = _run(tmp_path)
    assert p.returncode == 2 and "no .glb" in p.stderr
    (tmp_path / "a.glb").write_bytes(b"glTF")
    p = _run(tmp_path, "--screenshot", tmp_path / "missing" / "x.png")
    assert p.returncode == 2 and "does not exist" in p.stderr
    p = _run(tmp_path, "--screenshot", tmp_path / "x.png", "--width", "4")
    assert p.returncode == 2 and "--width" in p.stderr
    assert len(p.stderr.strip().splitlines()) == 1
