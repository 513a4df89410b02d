"""Exports never leave a truncated file (issue 7, item 13): each file of an export is written
to a temporary file beside it and renamed into place only when complete, so a full disk or
an error mid-export keeps the previous export intact and leaves no temporary files."""
import errno
import json
import os

import bpy
import numpy as np
import pytest

import scenes as S


@pytest.fixture
def baked(addon, clean_scene):
    plane = S.add_grid(subdivisions=3)
    S.select(plane)
    clean_scene.prt.samples = 8
    assert bpy.ops.prt.bake_transfer() == {"FINISHED"}
    return plane


def _export(path, **kw):
    assert bpy.ops.prt.export_bake(filepath=str(path), scope="ALL", **kw) == {"FINISHED"}


def _snapshot(folder):
    return {n: (folder / n).read_bytes() for n in sorted(os.listdir(folder))}


def _disk_full_after(nbytes):
    def write(fh, *a, **kw):
        fh.write(b"\0" * nbytes)
        fh.flush()
        raise OSError(errno.ENOSPC, "No space left on device")
    return write


def test_full_disk_in_npz_keeps_the_previous_export(baked, tmp_path, monkeypatch):
    out = tmp_path / "out"
    _export(out / "bake.json", write_gltf=False)
    before = _snapshot(out)
    assert sorted(before) == ["bake.Plane.npz", "bake.json"]
    real = np.savez_compressed

    def savez_then_disk_full(file, *a, **kw):
        with open(file, "wb") as fh:  # a partial archive under whatever name it was given
            _disk_full_after(100)(fh)

    monkeypatch.setattr(np, "savez_compressed", savez_then_disk_full)
    with pytest.raises(RuntimeError, match="No space left"):
        _export(out / "bake.json", write_gltf=False)
    monkeypatch.setattr(np, "savez_compressed", real)
    assert _snapshot(out) == before  # same names, same bytes: nothing truncated, no temp files
    with np.load(out / "bake.Plane.npz") as z:
        assert z[f"{baked.name}/transfer"].shape[0] == len(baked.data.vertices)


def test_full_disk_in_sidecar_keeps_the_previous_one(baked, tmp_path, monkeypatch):
    out = tmp_path / "out"
    _export(out / "bake.json", write_gltf=False)
    before = _snapshot(out)
    real = json.dump

    def dump_then_disk_full(obj, fh, *a, **kw):
        fh.write('{"format": "prt-baker-exp')
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(json, "dump", dump_then_disk_full)
    with pytest.raises(RuntimeError, match="No space left"):
        _export(out / "bake.json", write_gltf=False)
    monkeypatch.setattr(json, "dump", real)
    assert _snapshot(out) == before
    assert json.loads((out / "bake.json").read_text())["format"] == "prt-baker-export"


def test_gltf_files_appear_complete(baked, tmp_path):
    out = tmp_path / "out"
    _export(out / "bake.json", write_npz=False, gltf_format="GLTF_SEPARATE")
    names = sorted(os.listdir(out))
    assert names == ["bake.bin", "bake.gltf", "bake.json"], names  # no staging folder left
    gltf = json.loads((out / "bake.gltf").read_text())
    assert gltf["buffers"][0]["uri"] == "bake.bin"
    assert os.path.getsize(out / "bake.bin") == gltf["buffers"][0]["byteLength"]
