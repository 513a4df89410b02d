"""``python -m core.cli texel``: bake texel images (SH transfer, optionally LDPRT maps) from mesh files.

    python -m core.cli texel MESH [MESH ...] [--target NAME ...] --resolution 1024 --margin 16 \
        --order 3 --samples 256 [--bounces B] [--high HIGH.obj ... --cage 0.05] [--ldprt K] \
        [--blocker MESH ...] [--albedo R,G,B] [--packing rgb|rgba] [--half] --out DIR

Every ``MESH`` is part of the scene; ``--target`` names the meshes (file stems, made unique as
for ``bake``) whose UV layouts are baked (default: the only mesh). With ``--high`` the targets
are low-poly meshes baked from the high-poly files ("Selected to Active"): the targets then
leave the scene and the ``--high`` meshes join it. Output: per target the EXR set and
``NAME.prt.json`` of :mod:`core.texel_exr` in ``DIR``; a JSON summary on stdout.

Mesh files keep their vertex order; UVs are per face corner (OBJ ``vt`` indices are read as
written, so UV seams need no split vertices and smooth normals stay smooth across them).
"""
from __future__ import annotations

import json
import pathlib

import numpy as np

from . import cluster_cli, fileio, meshprep
from . import settings as settings_mod
from .log import Log


def load_uv_meshes(path: str) -> list[tuple]:
    """``[(name, positions (V,3) f64, faces (F,3) i64, uv (F,3,2) f64 or None), ...]``.

    Positions and faces exactly as :func:`core.cli_common.load_meshes` reads them (for OBJ: one vertex
    per ``v`` line, file order). UVs per face corner from a second read without
    ``maintain_order`` (trimesh then splits vertices at UV seams and keeps every corner's UV),
    checked to describe the same triangles corner by corner; the meshes of a scene file are
    matched in the same order (its graph's geometry nodes). glTF and PLY are split at seams by
    the format, so both reads agree there.
    """
    import trimesh

    from .cli_common import load_meshes

    p = pathlib.Path(path)
    base = load_meshes(path)
    try:
        split = trimesh.load(str(p), process=False)
    except Exception as ex:  # trimesh raises many types for bad files
        raise ValueError(f"could not read {path}: {ex}") from ex
    if isinstance(split, trimesh.Scene):
        geoms = []
        for node in split.graph.nodes_geometry:
            T, geom_name = split.graph[node]
            g = split.geometry[geom_name]
            if hasattr(g, "faces") and len(g.faces):
                geoms.append((g, T))
    else:
        geoms = [(split, None)]
    if len(geoms) != len(base):
        raise ValueError(f"{path}: the UV read found {len(geoms)} meshes, the vertex read {len(base)}")
    out = []
    for (name, v, f), (g, T) in zip(base, geoms):
        uv = getattr(getattr(g, "visual", None), "uv", None)
        if uv is None or len(uv) != len(g.vertices):
            out.append((name, v, f, None))
            continue
        gv = np.asarray(g.vertices, dtype=np.float64)
        if T is not None:
            gv = trimesh.transform_points(gv, T)
        gf = np.asarray(g.faces, dtype=np.int64)
        if gf.shape != f.shape or not np.allclose(gv[gf], v[f], rtol=0, atol=1e-9 * (1 + np.abs(v).max())):
            raise ValueError(f"{path}: mesh {name!r}: the UV read does not match the vertex read corner by corner")
        out.append((name, v, f, np.asarray(uv, dtype=np.float64)[gf]))
    return out


def add_parser(sub):
    """Register the ``texel`` subcommand on an ``argparse`` sub-parser set."""
    from . import texel, transfer

    t = sub.add_parser("texel", help="bake SH transfer (and LDPRT maps) into images over a mesh's UV layout")
    t.add_argument("meshes", nargs="+", metavar="MESH")
    t.add_argument("--target", action="append", default=[], metavar="NAME",
                   help="mesh whose UV layout is baked (file stem; default: the only mesh); repeatable")
    t.add_argument("--high", action="append", default=[], metavar="MESH",
                   help="high-poly mesh file to bake from onto the targets (Selected to Active); repeatable")
    t.add_argument("--blocker", action="append", default=[], metavar="MESH",
                   help="a mesh that only casts shadows; repeatable")
    settings_mod.add_arguments(t, transfer.FIELDS, keep_defaults=False)
    settings_mod.add_arguments(t, texel.FIELDS, keep_defaults=False)
    t.add_argument("--albedo", default="1,1,1", help="R,G,B in [0,1] (or one value)")
    t.add_argument("--half", action="store_true", help="write 16-bit half-float EXR (default: 32-bit float)")
    t.add_argument("--out", required=True, metavar="DIR")
    cluster_cli.add_scheduler_option(t)
    return t


def cmd_texel(args) -> int:
    from . import texel, texel_exr, transfer
    from .cli_common import ProgressPrinter as _ProgressPrinter, parse_albedo as _parse_albedo, \
        stderr as _stderr, unique as _unique

    albedo = _parse_albedo(args.albedo)
    out = pathlib.Path(args.out)
    problem = fileio.writable_dir_problem(out if out.exists() else out.parent, is_dir=True)
    if problem:
        raise ValueError(f"--out: {problem}")
    entries = []
    for path in args.meshes:
        entries.extend(("scene", e) for e in load_uv_meshes(path))
    for path in args.high:
        entries.extend(("high", e) for e in load_uv_meshes(path))
    for path in args.blocker:
        entries.extend(("blocker", (n, v, f, None)) for n, v, f in _load_plain(path))
    names = _unique([e[1][0] for e in entries])
    scene_names = [n for n, (kind, _) in zip(names, entries) if kind == "scene"]
    targets = list(args.target)
    if not targets:
        if len(scene_names) != 1:
            raise ValueError(f"several meshes given ({', '.join(scene_names)}): name the one(s) to bake with --target")
        targets = scene_names
    unknown = [t for t in targets if t not in scene_names]
    if unknown:
        raise ValueError(f"--target {unknown[0]!r} is not one of the meshes given ({', '.join(scene_names)})")
    high = [n for n, (kind, _) in zip(names, entries) if kind == "high"]
    given = settings_mod.from_namespace(args, texel.FIELDS)
    if given.get("cage") is not None and not high:
        raise ValueError("--cage needs --high (it is the search distance of a high -> low bake)")
    if high and given.get("cage") is None:
        raise ValueError("--high needs --cage DIST (> 0, world units): how far to search along the low-poly normal")
    tsettings = texel.TexelSettings(**given).validate()
    bsettings = transfer.settings_from_options(settings_mod.from_namespace(args, transfer.FIELDS))
    meshes, tgt = [], []
    for n, (kind, (_, v, f, uv)) in zip(names, entries):
        role = "blocker" if kind == "blocker" else "reflector"
        m = transfer.MeshInput(n, v, f, normals=_welded_normals(v, f), albedo=albedo, role=role)
        if kind == "scene" and n in targets:
            if uv is None:
                raise ValueError(f"mesh {n!r} has no UV map (no 'vt' texture coordinates): a texel bake needs one")
            tgt.append(texel.TexelTarget(m, uv, high=tuple(high), cage=tsettings.cage))
            if high:
                continue  # the low-poly leaves the scene
        meshes.append(m)
    log = Log()
    job = texel.TexelBake(meshes, tgt, bsettings, tsettings, log)
    printer = _ProgressPrinter()
    for pr in cluster_cli.steps(job, args, log):
        printer(pr)
    res = job.result
    for lvl, msg in log.messages():
        _stderr(f"prt: {lvl.lower()}: {msg}")
    summary = {}
    for t in tgt:
        side = texel_exr.write_images(out, t.name, res.arrays[t.name], res.metadata, packing=tsettings.packing,
                                      pixel_type="half" if args.half else "float")
        st = res.metadata["targets"][t.name]
        summary[t.name] = {"sidecar": str(out / f"{texel_exr.stem(t.name)}.prt.json"),
                           "files": [e["file"] for v in side["files"].values() for e in (v if isinstance(v, list) else [v])],
                           "texels": st["texels_sampled"] + st["texels_conservative"], "margin_texels": st["texels_margin"]}
    tm = res.metadata["timings"]
    W, H = tsettings.size
    _stderr(f"prt: baked {len(tgt)} texel target(s) at {W}×{H}, order {bsettings.order}, {bsettings.samples} samples, "
            f"mode {bsettings.mode} in {tm['total_s']:.2f} s -> {out}")
    print(json.dumps({"out": str(out), "targets": summary, "timings": tm}))
    return 0


def _load_plain(path):
    from .cli_common import load_meshes

    return load_meshes(path)


def _welded_normals(v, f):
    """Area-weighted normals over the mesh as indexed (OBJ vertex order: one vertex per position,
    so smooth across UV seams)."""
    return meshprep.vertex_normals(*meshprep.validate("mesh", v, f))
