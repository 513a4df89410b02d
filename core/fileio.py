"""Crash- and full-disk-safe file output (bpy-free).

Every file the project writes for a user goes through one of these, so a full disk, a crash or
Ctrl-C in the middle of a write never leaves a truncated file under the final name and never
destroys the previous version of it:

- :func:`atomic_write` — an open file object on a temporary file beside the target;
- :func:`atomic_path` — a temporary *path* beside the target, for writers that take a file
  name (``numpy.savez_compressed``, Blender's ``save_as_mainfile``); the temporary name keeps
  the target's extension, since such writers often append or check it;
- :func:`staged_dir` — a temporary folder beside the targets, for writers that produce several
  files that refer to each other by name (a ``.gltf`` and its ``.bin``).

On success the data is flushed and ``fsync``-ed, an optional ``verify(tmp_path)`` check runs, and
the temporary file is renamed over the target with :func:`os.replace` (atomic on POSIX and
Windows when both are on one file system — which is why the temporary file sits in the
target's own folder). On any exception, or a failed check, the temporary file is removed and the
target is left exactly as it was.

:func:`writable_dir_problem` answers "can a file be created in this folder?" up front, so a
command line can reject an unwritable output before a long computation.
"""
from __future__ import annotations

import contextlib
import errno
import os
import secrets
import shutil
import tempfile
from typing import Callable, Iterator

TMP_TAG = ".prt-tmp-"  # in every temporary name: ``.<stem>.prt-tmp-<token><ext>``


class IncompleteWrite(OSError):
    """The writer reported success but the written file failed its check (e.g. a full disk)."""


def temp_name(path: str) -> str:
    """A fresh hidden temporary file name in ``path``'s folder that keeps its extension."""
    folder, base = os.path.split(os.path.abspath(os.fspath(path)))
    stem, ext = os.path.splitext(base)
    return os.path.join(folder, f".{stem}{TMP_TAG}{secrets.token_hex(4)}{ext}")


def _remove(path: str):
    with contextlib.suppress(FileNotFoundError, IsADirectoryError, PermissionError):
        os.remove(path)


def fsync_file(path: str):
    """Flush ``path``'s data to the device (errors such as ENOSPC surface here)."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def fsync_dir(folder: str):
    """Best effort: make a rename in ``folder`` durable (no-op where folders cannot be opened)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def commit(tmp: str, path: str, verify: Callable[[str], None] | None = None):
    """fsync ``tmp``, run ``verify(tmp)`` (raise to refuse), then rename it over ``path``.

    ``tmp`` is removed if anything fails; ``path`` is then untouched.
    """
    try:
        if not os.path.isfile(tmp):
            raise IncompleteWrite(errno.EIO, "the writer produced no file", path)
        fsync_file(tmp)
        if verify is not None:
            verify(tmp)
        os.replace(tmp, path)
    except BaseException:
        _remove(tmp)
        raise
    fsync_dir(os.path.dirname(os.path.abspath(path)))


@contextlib.contextmanager
def atomic_path(path, verify: Callable[[str], None] | None = None) -> Iterator[str]:
    """Yield a temporary path beside ``path``; write the whole file there.

    When the block exits normally the file is committed (:func:`commit`) to ``path``; when it
    raises, the temporary file is removed and ``path`` keeps its previous content.
    """
    path = os.path.abspath(os.fspath(path))
    tmp = temp_name(path)
    try:
        yield tmp
    except BaseException:
        _remove(tmp)
        raise
    commit(tmp, path, verify)


@contextlib.contextmanager
def atomic_write(path, mode: str = "w", *, encoding: str | None = None, newline: str | None = None,
                 verify: Callable[[str], None] | None = None):
    """``open()`` replacement: yields a file object on a temporary file, renamed over ``path``
    only after everything was written, flushed and synced (``mode``: ``"w"``, ``"wb"``, ...)."""
    if "r" in mode or "a" in mode or "+" in mode:
        raise ValueError(f"atomic_write is for writing whole files, not mode {mode!r}")
    if "b" not in mode and encoding is None:
        encoding = "utf-8"
    with atomic_path(path, verify) as tmp:
        with open(tmp, mode, encoding=encoding, newline=newline) as fh:
            yield fh
            fh.flush()
            os.fsync(fh.fileno())


@contextlib.contextmanager
def staged_dir(folder) -> Iterator[str]:
    """Yield a temporary folder inside ``folder``; write a set of files there under their final
    names. On success every file is synced and moved (:func:`os.replace`) to the same relative
    path in ``folder``; on an exception nothing is moved. The temporary folder is always removed.

    Each file arrives complete; a reader may briefly see some of the set before the rest.
    """
    folder = os.path.abspath(os.fspath(folder))
    tmpdir = tempfile.mkdtemp(prefix=TMP_TAG, dir=folder)  # hidden, like the temporary files
    try:
        yield tmpdir
        files = []
        for root, _dirs, names in os.walk(tmpdir):
            for name in names:
                src = os.path.join(root, name)
                files.append((src, os.path.join(folder, os.path.relpath(src, tmpdir))))
        for src, _ in files:
            fsync_file(src)
        for src, dst in files:
            os.makedirs(os.path.dirname(dst), exist_ok=True)
            os.replace(src, dst)
        fsync_dir(folder)
    finally:
        shutil.rmtree(tmpdir, ignore_errors=True)


def writable_dir_problem(path, is_dir: bool = False) -> str | None:
    """Why a file ``path`` (or, with ``is_dir``, a file inside folder ``path``) cannot be written
    — ``"folder does not exist: …"``, ``"… is not a folder"``, ``"folder is not writable: …"``,
    ``"… is a folder"`` or ``"file is not writable: …"`` — or ``None`` when it can.

    Checks by creating (and removing) a temporary file, which is what the real write will do
    (``os.access`` misses read-only mounts and ACLs).
    """
    path = os.path.abspath(os.fspath(path))
    folder = path if is_dir else os.path.dirname(path)
    if not os.path.exists(folder):
        return f"folder does not exist: {folder}"
    if not os.path.isdir(folder):
        return f"not a folder: {folder}"
    if not is_dir and os.path.isdir(path):
        return f"is a folder, not a file: {path}"
    try:
        fd, probe = tempfile.mkstemp(prefix=TMP_TAG + "probe-", dir=folder)
    except OSError as ex:
        return f"folder is not writable: {folder} ({ex.strerror or ex})"
    os.close(fd)
    _remove(probe)
    if not is_dir and os.path.exists(path) and not os.access(path, os.W_OK):
        # os.replace() would still succeed over a read-only file in a writable folder, but a
        # read-only target is the user saying "do not overwrite this".
        return f"file is not writable: {path}"
    return None


def folder_problem(folder) -> str | None:
    """Why new files could not be written into ``folder``, created with its parents when it is
    missing (the nearest existing ancestor must be a writable folder), or ``None``. For up-front
    checks before long work whose results are written there."""
    folder = os.path.abspath(os.fspath(folder))
    probe = folder
    while not os.path.exists(probe):
        parent = os.path.dirname(probe)
        if parent == probe:
            break
        probe = parent
    if not os.path.isdir(probe):
        return f"not a folder: {probe} (needed for {folder})"
    return writable_dir_problem(probe, is_dir=True)
