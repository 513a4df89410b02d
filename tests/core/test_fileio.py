"""core/fileio.py: a failed or interrupted write never truncates or replaces the target."""
import errno
import json
import os

import numpy as np
import pytest

from tests.unwritable import unwritable_folder

from core import fileio


def _leftovers(folder):
    return sorted(n for n in os.listdir(folder) if fileio.TMP_TAG.strip(".") in n)


@pytest.fixture
def unwritable_dir(tmp_path):
    with unwritable_folder(tmp_path) as d:
        yield d


def test_atomic_write_replaces_only_when_complete(tmp_path):
    target = tmp_path / "out.json"
    target.write_text("old")
    with fileio.atomic_write(target) as fh:
        json.dump({"a": 1}, fh)
        assert target.read_text() == "old"  # nothing visible under the final name yet
    assert json.loads(target.read_text()) == {"a": 1}
    assert _leftovers(tmp_path) == []


def test_full_disk_mid_write_keeps_the_old_file(tmp_path):
    target = tmp_path / "out.bin"
    target.write_bytes(b"previous version")
    with pytest.raises(OSError) as ei:
        with fileio.atomic_write(target, "wb") as fh:
            fh.write(b"x" * 1000)
            raise OSError(errno.ENOSPC, "No space left on device")
    assert ei.value.errno == errno.ENOSPC
    assert target.read_bytes() == b"previous version"
    assert _leftovers(tmp_path) == []


def test_interrupt_mid_write_leaves_no_file(tmp_path):
    target = tmp_path / "new.txt"
    with pytest.raises(KeyboardInterrupt):
        with fileio.atomic_write(target) as fh:
            fh.write("half")
            raise KeyboardInterrupt
    assert not target.exists() and _leftovers(tmp_path) == []


def test_atomic_path_keeps_the_extension_for_numpy(tmp_path):
    target = tmp_path / "scene.Plane.npz"
    with fileio.atomic_path(target) as tmp:
        assert tmp.endswith(".npz") and os.path.dirname(tmp) == str(tmp_path)
        np.savez_compressed(tmp, a=np.arange(5))  # would append ".npz" to any other name
    with np.load(target) as z:
        assert z["a"].tolist() == [0, 1, 2, 3, 4]
    assert sorted(os.listdir(tmp_path)) == ["scene.Plane.npz"]


def test_failed_verification_keeps_the_old_file(tmp_path):
    """Blender's save can report success on a full disk: the check refuses a short file."""
    target = tmp_path / "scene.blend"
    target.write_bytes(b"good old file")

    def verify(p):
        if os.path.getsize(p) < 100:
            raise fileio.IncompleteWrite(errno.EIO, "short file", p)

    with pytest.raises(fileio.IncompleteWrite):
        with fileio.atomic_path(target, verify=verify) as tmp:
            with open(tmp, "wb") as fh:
                fh.write(b"trunc")
    assert target.read_bytes() == b"good old file" and _leftovers(tmp_path) == []


def test_writer_that_writes_nothing_is_an_error(tmp_path):
    target = tmp_path / "x.png"
    with pytest.raises(fileio.IncompleteWrite):
        with fileio.atomic_path(target):
            pass
    assert not target.exists()


def test_staged_dir_moves_a_set_of_files_or_none(tmp_path):
    with fileio.staged_dir(tmp_path) as d:
        assert os.path.basename(d).startswith(".")  # hidden while it exists
        (open(os.path.join(d, "m.gltf"), "w")).close()
        with open(os.path.join(d, "m.bin"), "wb") as fh:
            fh.write(b"\0" * 8)
    assert sorted(os.listdir(tmp_path)) == ["m.bin", "m.gltf"]
    with pytest.raises(RuntimeError):
        with fileio.staged_dir(tmp_path) as d:
            with open(os.path.join(d, "n.gltf"), "w") as fh:
                fh.write("{}")
            raise RuntimeError("exporter failed")
    assert sorted(os.listdir(tmp_path)) == ["m.bin", "m.gltf"]


def test_writable_dir_problem(tmp_path, unwritable_dir):
    assert fileio.writable_dir_problem(tmp_path / "a.blend") is None
    assert fileio.writable_dir_problem(tmp_path, is_dir=True) is None
    assert "does not exist" in fileio.writable_dir_problem(tmp_path / "no" / "a.blend")
    (tmp_path / "f").write_text("")
    assert "not a folder" in fileio.writable_dir_problem(tmp_path / "f" / "a.blend")
    assert "is a folder" in fileio.writable_dir_problem(tmp_path)
    assert "not writable" in fileio.writable_dir_problem(os.path.join(unwritable_dir, "a.blend"))
    assert _leftovers(tmp_path) == []


def test_folder_problem_for_a_folder_still_to_be_created(tmp_path, unwritable_dir):
    assert fileio.folder_problem(tmp_path / "a" / "b") is None           # created with its parents later
    assert not (tmp_path / "a").exists()                                  # the check creates nothing
    (tmp_path / "blocked").write_text("a file")
    assert "not a folder" in fileio.folder_problem(tmp_path / "blocked" / "x")
    assert "not writable" in fileio.folder_problem(os.path.join(unwritable_dir, "new"))
