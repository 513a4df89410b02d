"""The npz files of the products: one layout, one writer and one reader per product.

Every npz the project writes (``core.cli bake / ldprt / relight / volume``, the Blender
exporters) and every npz it reads goes through here, so a file is written atomically
(:mod:`core.fileio`: a failed or interrupted write leaves the previous file) and a bad file is
refused with one line naming it and saying what was expected, never a ``KeyError`` or
``BadZipFile`` traceback.

Mesh products (``sh_transfer``, ``sh_transfer_texel``, ``ldprt``, ``radiance``) share one layout
(:func:`write_targets` / :func:`read_targets`)::

    meshes    (N,) str           the targets' names, in order
    metadata  () str             JSON; "product" is the product kind
    NAME/KEY  arrays             per target, e.g. NAME/transfer, NAME/positions

Required arrays per kind are in :data:`REQUIRED`. Probe volumes (``volume_sh``) keep their own
layout (``docs/volumes.md``, "Files"), written and read by :class:`core.volume_ops.Volume`
through :func:`write_npz` / :func:`read_npz`.

Names for callers: :func:`npz_path`, :func:`check_output`, :func:`write_npz`, :func:`read_npz`,
:func:`write_targets`, :func:`read_targets`, :func:`read_relightable`.
"""
from __future__ import annotations

import json
import os
import pathlib
import zipfile
import zlib
from typing import NamedTuple

import numpy as np

from . import fileio

# Arrays every target of a kind must hold, with their rank and what the last axes mean.
REQUIRED = {
    "sh_transfer": ("transfer",),
    "sh_transfer_texel": ("transfer",),
    "ldprt": ("axes", "zh"),
    "radiance": ("radiance",),
}
# What each kind is, for messages ("holds ... , expected ...").
DESCRIPTION = {
    "sh_transfer": "a per-vertex transfer bake ('core.cli bake')",
    "sh_transfer_texel": "a texel transfer bake",
    "ldprt": "an LDPRT fit ('core.cli ldprt')",
    "radiance": "relit radiance ('core.cli relight')",
    "volume_sh": "a probe volume ('core.cli volume')",
}


class TargetsFile(NamedTuple):
    kind: str  # the product kind (metadata "product")
    names: list  # target names, in file order
    arrays: dict  # {name: {key: array}}
    metadata: dict
    path: str


def npz_path(path) -> pathlib.Path:
    """The file an npz writer really creates for ``path``: numpy appends ``.npz`` to a name
    without it, so ``--out nosuffix`` writes ``nosuffix.npz``."""
    p = pathlib.Path(os.fspath(path))
    return p if p.suffix.lower() == ".npz" else p.with_name(p.name + ".npz")


def check_output(path, inputs=(), option: str = "--out", npz: bool = True) -> pathlib.Path:
    """Up-front check of an output file, before any work: the path actually written (``.npz``
    appended when ``npz``), refused (``ValueError`` naming ``option``) when its folder cannot be
    written or it is one of the ``inputs`` (writing it would destroy the input)."""
    out = (npz_path(path) if npz else pathlib.Path(os.fspath(path))).absolute()
    for src in inputs:
        if src is None:
            continue
        s = pathlib.Path(os.fspath(src)).absolute()
        same = s == out
        if not same and s.exists() and out.exists():
            try:
                same = os.path.samefile(s, out)
            except OSError:
                same = False
        if same:
            raise ValueError(f"{option} {out} is also an input ({src}): writing it would destroy the input; "
                             "choose another output file")
    folder = out.parent
    if not folder.exists():
        problem = fileio.folder_problem(folder)
    else:
        problem = fileio.writable_dir_problem(out)
    if problem:
        raise ValueError(f"{option} {path}: {problem}")
    return out


def _verify_npz(tmp: str):
    """The written file is a complete zip whose members' CRCs check (a full disk can leave a
    short file that the writer did not notice)."""
    try:
        with zipfile.ZipFile(tmp) as z:
            bad = z.testzip()
    except (zipfile.BadZipFile, OSError, EOFError, zlib.error) as ex:
        raise fileio.IncompleteWrite(f"the written npz is unreadable ({ex})") from None
    if bad is not None:
        raise fileio.IncompleteWrite(f"the written npz has a corrupt member {bad!r}")


def write_npz(path, arrays: dict, compressed: bool = False) -> pathlib.Path:
    """Write ``arrays`` as an npz atomically (:func:`core.fileio.atomic_path`, checked after
    writing); returns the path written (``.npz`` appended when missing)."""
    out = npz_path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    with fileio.atomic_path(out, verify=_verify_npz) as tmp:
        (np.savez_compressed if compressed else np.savez)(tmp, **arrays)
    return out


def read_npz(path, expected: str) -> dict:
    """All arrays of an npz, loaded (so every member's CRC is checked), or ``ValueError``:
    ``"<path>: <what is wrong>; expected <expected>"``. Object (pickled) arrays are refused."""
    p = pathlib.Path(os.fspath(path))
    if not p.exists():
        raise ValueError(f"{path}: file not found; expected {expected}")
    if p.is_dir():
        raise ValueError(f"{path}: is a folder; expected {expected}")
    try:
        with open(p, "rb") as fh:
            magic = fh.read(6)
    except OSError as ex:
        raise ValueError(f"{path}: cannot be read ({ex.strerror or ex}); expected {expected}") from None
    if not magic.startswith(b"PK"):
        what = "a single .npy array, not an npz" if magic.startswith(b"\x93NUMPY") else "not an npz file"
        raise ValueError(f"{path}: {what}; expected {expected}")
    try:
        with np.load(p, allow_pickle=False) as d:
            return {k: d[k] for k in d.files}
    except ValueError as ex:
        why = ("holds pickled objects, which are not read" if "pickle" in str(ex).lower()
               else f"damaged npz ({ex})")
    except (zipfile.BadZipFile, OSError, EOFError, zlib.error, KeyError) as ex:
        why = f"damaged or truncated npz ({type(ex).__name__}: {ex})"
    raise ValueError(f"{path}: {why}; expected {expected}")


def _metadata(d: dict, path, expected: str) -> dict:
    if "metadata" not in d:
        raise ValueError(f"{path}: no 'metadata' array, so not a PRT Baker file; expected {expected}")
    try:
        meta = json.loads(str(d["metadata"]))
    except (TypeError, ValueError):
        raise ValueError(f"{path}: its 'metadata' is not JSON; expected {expected}") from None
    if not isinstance(meta, dict):
        raise ValueError(f"{path}: its 'metadata' is not a JSON object; expected {expected}")
    return meta


def write_targets(path, kind: str, targets: dict, metadata: dict, compressed: bool = False,
                  extra: dict | None = None) -> pathlib.Path:
    """Write a mesh product: ``targets`` ``{name: {key: array}}`` (every target holding the
    arrays :data:`REQUIRED` for ``kind``), ``metadata`` stored as JSON with ``product = kind``,
    ``extra`` top-level arrays without a ``/`` (e.g. relight's ``light``). Returns the path
    written."""
    if kind not in REQUIRED:
        raise ValueError(f"unknown product kind {kind!r} (one of {', '.join(REQUIRED)})")
    arrays = {"meshes": np.array([str(n) for n in targets]),
              "metadata": np.array(json.dumps({**metadata, "product": kind}))}
    for key, arr in (extra or {}).items():
        if "/" in key or key in arrays:
            raise ValueError(f"extra array name {key!r} clashes with the layout")
        arrays[key] = np.asarray(arr)
    for name, arrs in targets.items():
        # A name may hold "/" (glTF node paths): readers go by the `meshes` list, not by splitting keys.
        missing = [k for k in REQUIRED[kind] if k not in arrs]
        if missing:
            raise ValueError(f"target {name!r} lacks {missing} for a {kind} file")
        for key, arr in arrs.items():
            arrays[f"{name}/{key}"] = np.asarray(arr)
    return write_npz(path, arrays, compressed)


def read_targets(path, kinds=("sh_transfer",), expected: str | None = None) -> TargetsFile:
    """Read a mesh product of one of ``kinds`` (``ValueError`` with one line otherwise): the
    file, its layout, the required arrays per target and that they are finite and shaped as
    the metadata says."""
    kinds = tuple(kinds)
    expected = expected or " or ".join(DESCRIPTION.get(k, k) for k in kinds)
    d = read_npz(path, expected)
    meta = _metadata(d, path, expected)
    kind = meta.get("product", "sh_transfer")  # files of early versions carry no product
    if kind not in kinds:
        raise ValueError(f"{path}: holds {DESCRIPTION.get(kind, repr(kind))}; expected {expected}")
    if "meshes" not in d:
        raise ValueError(f"{path}: no 'meshes' array; expected {expected}")
    names = [str(n) for n in np.atleast_1d(d["meshes"])]
    arrays = {}
    for n in names:
        prefix = f"{n}/"
        arrs = {k[len(prefix):]: v for k, v in d.items() if k.startswith(prefix)}
        for key in REQUIRED[kind]:
            if key not in arrs:
                raise ValueError(f"{path}: mesh {n!r} has no '{key}' array; expected {expected}")
        for key in REQUIRED[kind]:
            a = arrs[key]
            if a.dtype.kind != "f":
                raise ValueError(f"{path}: {n}/{key} is {a.dtype}, not floating point; expected {expected}")
            if not np.all(np.isfinite(a)):
                bad = int(np.count_nonzero(~np.isfinite(a)))
                raise ValueError(f"{path}: {n}/{key} holds {bad} NaN or infinite value(s): the file is damaged; "
                                 "bake it again")
        _check_shapes(path, kind, n, arrs, meta)
        arrays[n] = arrs
    return TargetsFile(kind, names, arrays, meta, str(path))


def _check_shapes(path, kind, name, arrs, meta):
    order = meta.get("order")
    if kind in ("sh_transfer", "sh_transfer_texel"):
        t = arrs["transfer"]
        if t.ndim < 3 or t.shape[-1] != 3:
            raise ValueError(f"{path}: {name}/transfer has shape {t.shape}, expected (..., n², 3)")
        if isinstance(order, int) and t.shape[-2] != order * order:
            raise ValueError(f"{path}: {name}/transfer has {t.shape[-2]} coefficients, but its metadata says "
                             f"order {order} ({order * order})")
    elif kind == "ldprt":
        a, z = arrs["axes"], arrs["zh"]
        if a.ndim != 3 or a.shape[-1] != 3 or z.ndim != 4 or z.shape[:2] != a.shape[:2] or z.shape[-1] != 3:
            raise ValueError(f"{path}: {name}/axes {a.shape} and {name}/zh {z.shape} are not (V, K, 3) and "
                             "(V, K, n, 3)")


def read_relightable(path) -> TargetsFile:
    """A file ``core.cli relight`` can light: a transfer bake (vertex or texel) or an LDPRT fit."""
    return read_targets(path, ("sh_transfer", "sh_transfer_texel", "ldprt"),
                        "a transfer bake ('core.cli bake') or an LDPRT fit ('core.cli ldprt')")
