"""The core CLI never destroys a file and answers bad input with one line (exit 2).

Every output goes through core/fileio.py (via core/npzio.py): a write that fails or is killed
half-way leaves the previous file; the folder is checked before the bake; the path reported is
the one written; an output equal to an input is refused. Bad files and options get one line
naming them and what would be right.
"""
import json
import os
import signal
import subprocess
import sys
import zipfile

import numpy as np
import pytest

from core import cli, npzio
from tests.core import meshes
from tests.testdata import data_path

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
ENV = str(data_path("probes/grace.hdr"))


def write_obj(path, v, f):
    with open(path, "w") as fh:
        fh.writelines(f"v {x} {y} {z}\n" for x, y, z in v)
        fh.writelines(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in f)
    return str(path)


@pytest.fixture
def obj(tmp_path):
    v, f = meshes.sphere(1)
    return write_obj(tmp_path / "ball.obj", v, f)


def run_main(capsys, *args):
    code = cli.main([str(a) for a in args])
    err = capsys.readouterr().err
    return code, err


def bake(capsys, obj, out, *extra):
    code, err = run_main(capsys, "bake", obj, "--order", "2", "--samples", "8", *extra, "--out", out)
    assert code == 0, err
    return err


def one_line_error(code, err, *words):
    lines = [ln for ln in err.strip().splitlines() if ln.startswith("prt: error")]
    assert code == 2, err
    assert len(lines) == 1 and "Traceback" not in err, err
    for w in words:
        assert w in lines[0], (w, lines[0])


# ------------------------------------------------------------------------------ files on disk
def test_reported_path_is_the_written_one(tmp_path, capsys, obj):
    err = bake(capsys, obj, tmp_path / "nosuffix")
    assert (tmp_path / "nosuffix.npz").is_file() and not (tmp_path / "nosuffix").exists()
    assert err.strip().endswith(str(tmp_path / "nosuffix.npz"))
    assert not [p for p in os.listdir(tmp_path) if ".prt-tmp-" in p]  # nothing left behind


def test_failed_write_keeps_the_previous_file(tmp_path, capsys, obj, monkeypatch):
    out = tmp_path / "t.npz"
    bake(capsys, obj, out)
    before = out.read_bytes()

    def full_disk(path, **arrays):  # writes half a file, then the disk is full
        with open(path, "wb") as fh:
            fh.write(b"PK\x03\x04" + b"\0" * 100)
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(np, "savez", full_disk)
    code, err = run_main(capsys, "bake", obj, "--order", "2", "--samples", "8", "--out", out)
    one_line_error(code, err, "No space left")
    assert out.read_bytes() == before
    assert not [p for p in os.listdir(tmp_path) if ".prt-tmp-" in p]


_KILL_MID_WRITE = r"""
import os, signal, sys
sys.path.insert(0, {root!r})
import numpy as np
from core import cli
real = np.savez
def dying(path, **arrays):
    real(path, **arrays)                      # the file is complete under its temporary name...
    with open(path, "r+b") as fh:
        fh.truncate(os.path.getsize(path) // 2)   # ...half of it reached the disk
    os.kill(os.getpid(), signal.{sig})
np.savez = dying
sys.exit(cli.main(sys.argv[1:]))
"""


@pytest.mark.parametrize("sig", ["SIGKILL", "SIGTERM", "SIGINT"])
def test_killed_mid_write_keeps_the_previous_file(tmp_path, capsys, obj, sig):
    out = tmp_path / "t.npz"
    bake(capsys, obj, out)
    before = out.read_bytes()
    p = subprocess.run([sys.executable, "-c", _KILL_MID_WRITE.format(root=ROOT, sig=sig), "bake", obj,
                        "--order", "2", "--samples", "8", "--seed", "3", "--out", str(out)],
                       capture_output=True, text=True, timeout=120, cwd=ROOT)
    want = {"SIGKILL": -9, "SIGTERM": 143, "SIGINT": 130}[sig]
    assert p.returncode == want, p.stderr
    assert out.read_bytes() == before
    if sig != "SIGKILL":  # caught: the temporary file is removed and the reason given
        assert "Traceback" not in p.stderr and ("interrupted" in p.stderr or "terminated" in p.stderr)
        assert not [x for x in os.listdir(tmp_path) if ".prt-tmp-" in x]


def test_unwritable_folder_is_refused_before_the_bake(tmp_path, capsys, obj):
    code, err = run_main(capsys, "bake", obj, "--order", "2", "--samples", "8", "--out", tmp_path / "no" / "such" / "t.npz")
    assert code == 0, err  # a missing folder is created
    blocker = tmp_path / "a-file"
    blocker.write_text("x")  # a file where the output's folder should be: refused up front
    code, err = run_main(capsys, "bake", obj, "--order", "2", "--samples", "8", "--out", blocker / "t.npz")
    one_line_error(code, err, "--out", "not a folder")
    assert "%" not in err
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        if os.access(ro, os.W_OK):
            pytest.skip("running as a user that can write anywhere")
        code, err = run_main(capsys, "bake", obj, "--order", "2", "--samples", "8", "--out", ro / "t.npz")
        one_line_error(code, err, "--out", "not writable")
        assert "%" not in err  # refused before any work: no progress line
    finally:
        ro.chmod(0o700)


def test_output_equal_to_an_input_is_refused(tmp_path, capsys, obj):
    t = tmp_path / "t.npz"
    bake(capsys, obj, t)
    before = t.read_bytes()
    for args in (["relight", t, "--env", ENV, "--out", t], ["ldprt", t, "--out", t],
                 ["relight", t, "--env", ENV, "--out", tmp_path / "t"]):
        one_line_error(*run_main(capsys, *args), "also an input")
    assert t.read_bytes() == before
    one_line_error(*run_main(capsys, "bake", obj, "--order", "2", "--out", obj[:-4] + ".npz", "--blocker",
                             obj[:-4] + ".npz"), "also an input")


def test_every_command_writes_through_the_atomic_helpers(tmp_path, capsys, obj, monkeypatch):
    from core import fileio

    calls = []
    real = fileio.atomic_path

    def spy(path, *a, **k):
        calls.append(os.path.basename(str(path)))
        return real(path, *a, **k)

    monkeypatch.setattr(fileio, "atomic_path", spy)
    t = tmp_path / "t.npz"
    bake(capsys, obj, t)
    assert run_main(capsys, "relight", t, "--env", ENV, "--out", tmp_path / "r.npz")[0] == 0
    assert run_main(capsys, "ldprt", t, "--lobes", "1", "--out", tmp_path / "z.npz")[0] == 0
    assert run_main(capsys, "project", ENV, "--order", "2", "--json", tmp_path / "l.json")[0] == 0
    v = tmp_path / "v.npz"
    assert run_main(capsys, "volume", obj, "--bounds", "-2,-2,-2,2,2,2", "--resolution", "2,2,2", "--order", "2",
                    "--samples", "16", "--bounces", "0", "--out", v)[0] == 0
    assert run_main(capsys, "probe", v, "--env", ENV, "--at", "-1,0,0", "--json", tmp_path / "p.json")[0] == 0
    assert calls == ["t.npz", "r.npz", "z.npz", "l.json", "v.npz", "p.json"]
    d = npzio.read_targets(tmp_path / "r.npz", ("radiance",))
    assert d.names == ["ball"] and d.arrays["ball"]["radiance"].shape[1] == 3


# ------------------------------------------------------------------------------ bad input
@pytest.fixture
def files(tmp_path, capsys, obj):
    t = tmp_path / "t.npz"
    bake(capsys, obj, t)
    data = t.read_bytes()
    (tmp_path / "short.npz").write_bytes(data[: len(data) // 2])
    # flip one byte inside the first member's data: the zip stays readable, its CRC does not
    with zipfile.ZipFile(t) as z:
        info = z.infolist()[0]
    bad = bytearray(data)
    pos = info.header_offset + 30 + len(info.filename) + 80
    bad[pos] ^= 0xFF
    (tmp_path / "crc.npz").write_bytes(bytes(bad))
    d = dict(np.load(t))
    d["ball/transfer"] = d["ball/transfer"].copy()
    d["ball/transfer"][3, 1, 0] = np.nan
    np.savez(tmp_path / "nan.npz", **d)
    v = tmp_path / "v.npz"
    assert run_main(capsys, "volume", obj, "--bounds", "-2,-2,-2,2,2,2", "--resolution", "2,2,2", "--order", "2",
                    "--samples", "16", "--bounces", "0", "--out", v)[0] == 0
    np.savez(tmp_path / "pickled.npz", meshes=np.array([{"a": 1}], dtype=object))
    return {"t": t, "short": tmp_path / "short.npz", "crc": tmp_path / "crc.npz", "nan": tmp_path / "nan.npz",
            "volume": v, "obj": obj, "pickled": tmp_path / "pickled.npz", "out": tmp_path / "o.npz"}


@pytest.mark.parametrize("cmd", ["relight", "ldprt", "probe"])
@pytest.mark.parametrize("which,words", [
    ("short", ["short.npz", "truncated"]),
    ("crc", ["crc.npz", "damaged"]),
    ("obj", ["ball.obj", "not an npz"]),
    ("pickled", ["pickled.npz", "pickled"]),
    ("other", ["holds"]),
])
def test_bad_files_get_one_line(files, capsys, cmd, which, words):
    if which == "other":
        src = files["t"] if cmd == "probe" else files["volume"]
    else:
        src = files[which]
    args = {"relight": ["relight", src, "--env", ENV, "--out", files["out"]],
            "ldprt": ["ldprt", src, "--out", files["out"]],
            "probe": ["probe", src, "--env", ENV, "--at", "0,0,0"]}[cmd]
    one_line_error(*run_main(capsys, *args), "expected", *words)
    assert not files["out"].exists()


def test_nan_in_a_transfer_is_refused(files, capsys):
    for args in (["relight", files["nan"], "--env", ENV, "--out", files["out"]], ["ldprt", files["nan"], "--out", files["out"]]):
        one_line_error(*run_main(capsys, *args), "nan.npz", "ball/transfer", "NaN")


@pytest.mark.parametrize("args,words", [
    (["bake", "OBJ", "--albedo", "x", "--out", "OUT"], ["--albedo", "R,G,B"]),
    (["bake", "OBJ", "--albedo", "2", "--out", "OUT"], ["--albedo", "[0, 1]"]),
    (["relight", "T", "--env", ENV, "--rotate-z", "inf", "--out", "OUT"], ["--rotate-z", "finite"]),
    (["relight", "T", "--env", ENV, "--rotate-z", "nan", "--out", "OUT"], ["--rotate-z", "finite"]),
    (["volume", "OBJ", "--bounds", "-1,-1,-1,1,1,1", "--resolution", "-3,3,3", "--out", "OUT"], ["resolution", "NX"]),
    (["volume", "OBJ", "--bounds", "-1,-1,-1,1,1,1", "--resolution", "2,2,2", "--pca", "-1", "--out", "OUT"],
     ["--pca -1", "1..8"]),
    (["bake", "OBJ", "--order", "x", "--out", "OUT"], ["--order"]),
])
def test_bad_options_get_one_line_before_any_work(files, capsys, args, words):
    args = [files["obj"] if a == "OBJ" else files["t"] if a == "T" else files["out"] if a == "OUT" else a for a in args]
    code, err = run_main_exit(capsys, *args)
    one_line_error(code, err, *words)
    assert "%" not in err  # no progress: refused before the bake
    assert not files["out"].exists()


def run_main_exit(capsys, *args):
    try:
        return run_main(capsys, *args)
    except SystemExit as ex:  # argparse's own errors
        return ex.code, capsys.readouterr().err


def test_npz_layout_round_trip_and_kinds(tmp_path):
    t = np.zeros((4, 9, 3), np.float32)
    p = npzio.write_targets(tmp_path / "a", "sh_transfer", {"m": {"transfer": t}}, {"order": 3})
    assert p == tmp_path / "a.npz"
    f = npzio.read_relightable(p)
    assert f.kind == "sh_transfer" and f.names == ["m"] and np.array_equal(f.arrays["m"]["transfer"], t)
    with pytest.raises(ValueError, match="metadata says order 2"):
        npzio.read_targets(npzio.write_targets(tmp_path / "b", "sh_transfer", {"m": {"transfer": t}}, {"order": 2}))
    with pytest.raises(ValueError, match="lacks"):
        npzio.write_targets(tmp_path / "c", "ldprt", {"m": {"transfer": t}}, {})
    with pytest.raises(ValueError, match="holds relit radiance"):
        npzio.read_relightable(npzio.write_targets(tmp_path / "d", "radiance", {"m": {"radiance": t[:, 0]}}, {}))
    assert json.loads(str(np.load(p)["metadata"]))["product"] == "sh_transfer"
