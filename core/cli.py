"""Command-line front end of the core, for pipelines without Blender.

    python -m core.cli bake MESH [MESH ...] --order N --samples S --bounces B \
        [--mode unshadowed|shadowed|interreflected] [--albedo R,G,B] [--seed K] \
        [--blocker MESH ...] --out T.npz
    python -m core.cli project IMAGE --order N [--mapping equirect|angular|cross] [--json OUT]
    python -m core.cli ldprt T.npz --lobes K [--iterations N] --out Z.npz
    python -m core.cli relight T.npz|Z.npz --env IMAGE [--rotate-z DEG] --out R.npz
    python -m core.cli volume MESH [MESH ...] --bounds X0,Y0,Z0,X1,Y1,Z1 --resolution NX,NY,NZ \
        --order N --samples S --bounces B [--albedo R,G,B] [--seed K] --out V.npz
    python -m core.cli probe V.npz --env IMAGE --at X,Y,Z [--at X,Y,Z ...] [--json OUT]
    python -m core.cli texel MESH [MESH ...] [--target NAME] --resolution 1024 --margin 16 --order N \
        --samples S [--bounces B] [--high HIGH.obj --cage D] [--ldprt K] --out DIR   (core/texel_cli.py)

Output layout of ``bake`` (npz): for each mesh ``NAME`` (the file stem, made unique)
``NAME/positions (V,3) float32``, ``NAME/normals (V,3) float32``, ``NAME/faces (F,3) int32``,
``NAME/transfer (V,n²,3) float32``; plus ``meshes`` (names in input order) and ``metadata``
(a JSON string: convention, order, mode, samples, bounces, seed, timings, ...).
Vertex count and order of every input file are kept exactly.
"""
from __future__ import annotations

import argparse
import json
import math
import pathlib
import sys
import time

import numpy as np

from . import cluster_cli, meshprep, sh
from . import settings as settings_mod
from .log import Log


def _stderr(msg: str):
    print(msg, file=sys.stderr, flush=True)


def load_meshes(path: str) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """Read OBJ/PLY/glTF/GLB/OFF/STL with trimesh, keeping vertex count and order.

    Returns ``[(name, positions (V,3) float64, faces (F,3) int64), ...]``; a scene file gives
    one entry per geometry instance with its scene transform applied.
    """
    import trimesh

    p = pathlib.Path(path)
    if not p.is_file():
        raise ValueError(f"mesh file not found: {path}")
    # process=False: no merging or reordering; maintain_order keeps OBJ 'v' lines 1:1
    # (without it trimesh splits vertices by UV and drops unreferenced ones).
    kw = {"process": False}
    if p.suffix.lower() == ".obj":
        kw["maintain_order"] = True
    try:
        loaded = trimesh.load(str(p), **kw)
    except Exception as ex:  # trimesh raises many types for bad files
        raise ValueError(f"could not read {path}: {ex}") from ex
    stem = p.stem
    out = []
    if isinstance(loaded, trimesh.Scene):
        for node in loaded.graph.nodes_geometry:
            T, geom_name = loaded.graph[node]
            g = loaded.geometry[geom_name]
            if not hasattr(g, "faces") or len(g.faces) == 0:
                continue
            v = trimesh.transform_points(np.asarray(g.vertices, dtype=np.float64), T)
            out.append((f"{stem}.{node}", v, np.asarray(g.faces, dtype=np.int64)))
    elif hasattr(loaded, "faces"):
        out.append((stem, np.asarray(loaded.vertices, dtype=np.float64), np.asarray(loaded.faces, dtype=np.int64)))
    if not out:
        raise ValueError(f"{path} contains no triangle mesh")
    return out


def _unique(names):
    seen = {}
    res = []
    for n in names:
        k = seen.get(n, 0)
        seen[n] = k + 1
        res.append(n if k == 0 else f"{n}.{k}")
    return res


def _parse_albedo(text: str):
    parts = [float(x) for x in text.split(",")]
    if len(parts) == 1:
        parts *= 3
    if len(parts) != 3:
        raise ValueError(f"--albedo takes R,G,B or one value, got {text!r}")
    return parts


class _ProgressPrinter:
    def __init__(self, every_s: float = 0.5):
        self.every = every_s
        self.last = 0.0

    def __call__(self, p):
        now = time.perf_counter()
        if now - self.last >= self.every or p.stage == "done":
            self.last = now
            _stderr(f"prt: {100.0 * p.fraction:5.1f}% {p.stage} {p.rays_per_s / 1e6:.2f} Mrays/s")


def _scene_meshes(args) -> list:
    """``MeshInput`` s of a joint bake from ``args.meshes`` (receivers) and ``args.blocker``,
    with unique names (file stems) and ``args.albedo``."""
    from .scene import MeshInput

    albedo = _parse_albedo(args.albedo)
    entries = []
    for path in args.meshes:
        entries.extend((e, "receiver") for e in load_meshes(path))
    for path in args.blocker:
        entries.extend((e, "blocker") for e in load_meshes(path))
    names = _unique([e[0][0] for e in entries])
    return [MeshInput(n, v, f, albedo=albedo, role=role) for n, ((_, v, f), role) in zip(names, entries)]


def cmd_bake(args) -> int:
    from . import transfer

    all_meshes = _scene_meshes(args)
    meshes = [m for m in all_meshes if m.role == "receiver"]
    names = [m.name for m in meshes]
    settings = transfer.settings_from_options(settings_mod.from_namespace(args, transfer.FIELDS))
    log = Log()
    job = transfer.TransferBake(all_meshes, settings, log)
    printer = _ProgressPrinter()
    for pr in cluster_cli.steps(job, args, log):
        printer(pr)
    res = job.result
    for lvl, msg in log.messages():
        _stderr(f"prt: {lvl.lower()}: {msg}")
    arrays = {"meshes": np.array(names), "metadata": np.array(json.dumps(res.metadata))}
    for m in meshes:
        p, f = meshprep.validate(m.name, m.positions, m.faces)
        arrays[f"{m.name}/positions"] = p.astype(np.float32)
        arrays[f"{m.name}/normals"] = meshprep.vertex_normals(p, f).astype(np.float32)
        arrays[f"{m.name}/faces"] = f.astype(np.int32)
        arrays[f"{m.name}/transfer"] = res.transfers[m.name]
    out = pathlib.Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(out, **arrays) if args.compress else np.savez(out, **arrays)
    tm = res.metadata["timings"]
    _stderr(f"prt: baked {len(meshes)} mesh(es), {sum(len(m.positions) for m in meshes)} vertices, "
            f"order {settings.order}, {settings.samples} samples, mode {settings.mode}, {settings.bounces} bounces "
            f"in {tm['total_s']:.2f} s -> {out}")
    print(json.dumps({"out": str(out), "meshes": names, "vertices": [len(m.positions) for m in meshes],
                      "timings": tm}))
    return 0


def _project(image: str, order: int, mapping: str) -> np.ndarray:
    from . import envmap, imageio

    pixels = imageio.read_image(image)
    return envmap.project(pixels, order, mapping=mapping)


def cmd_project(args) -> int:
    coeffs = _project(args.image, args.order, args.mapping)
    doc = {"image": str(args.image), "mapping": args.mapping, "order": args.order,
           "convention": sh.convention(), "quantity": "radiance",
           "coefficients": [[float(c) for c in row] for row in coeffs]}
    text = json.dumps(doc, indent=1)
    if args.json:
        pathlib.Path(args.json).write_text(text)
        _stderr(f"prt: wrote {len(coeffs)} coefficients to {args.json}")
    else:
        print(text)
    return 0


def rotation_z(deg: float) -> np.ndarray:
    a = math.radians(deg)
    return np.array([[math.cos(a), -math.sin(a), 0.0], [math.sin(a), math.cos(a), 0.0], [0.0, 0.0, 1.0]])


def cmd_relight(args) -> int:
    from . import relight, sh_rotate

    data = np.load(args.transfer, allow_pickle=False)
    meta = json.loads(str(data["metadata"]))
    order = int(meta["order"])
    light = _project(args.env, order, args.mapping)
    if args.rotate_z:
        light = sh_rotate.rotate(light, rotation_z(args.rotate_z))
    out = {"meshes": data["meshes"], "light": light.astype(np.float32),
           "metadata": np.array(json.dumps({"source": str(args.transfer), "env": str(args.env),
                                             "rotate_z_deg": args.rotate_z, "convention": sh.convention()}))}
    is_ldprt = meta.get("product") == "ldprt"
    for name in data["meshes"]:
        if is_ldprt:
            from . import ldprt

            out[f"{name}/radiance"] = ldprt.exit_radiance(data[f"{name}/axes"], data[f"{name}/zh"], light)
        else:
            out[f"{name}/radiance"] = relight.exit_radiance(data[f"{name}/transfer"], light)
    np.savez(args.out, **out)
    _stderr(f"prt: relit {len(data['meshes'])} mesh(es) -> {args.out}")
    return 0


def cmd_ldprt(args) -> int:
    from . import jobs, ldprt

    data = np.load(args.transfer, allow_pickle=False)
    if "metadata" not in data or "meshes" not in data:
        raise ValueError(f"{args.transfer} is not a PRT Baker bake file (no 'meshes'/'metadata')")
    meta = json.loads(str(data["metadata"]))
    if meta.get("product", "sh_transfer") != "sh_transfer":
        raise ValueError(f"{args.transfer} holds {meta.get('product')!r}, not transfer: fit LDPRT to a transfer bake")
    names = [str(n) for n in data["meshes"]]
    transfers = {n: data[f"{n}/transfer"] for n in names}
    normals = {n: data[f"{n}/normals"] for n in names if f"{n}/normals" in data}
    job = ldprt.FitJob(transfers, ldprt.Settings(**settings_mod.from_namespace(args, ldprt.FIELDS),
                                                 workers=args.workers),
                       normals=normals, source=meta)
    res = jobs.run(job, _ProgressPrinter())
    out = {"meshes": data["meshes"], "metadata": np.array(json.dumps(res.metadata))}
    for n in names:
        for key in ("positions", "normals", "faces"):
            if f"{n}/{key}" in data:
                out[f"{n}/{key}"] = data[f"{n}/{key}"]
        for key, arr in res.arrays[n].items():
            out[f"{n}/{key}"] = arr
    path = pathlib.Path(args.out)
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savez(path, **out)
    e = res.metadata["error_summary"]
    _stderr(f"prt: fitted {res.metadata['lobes']} lobe(s) at order {res.metadata['order']} to "
            f"{sum(len(res.arrays[n]['error']) for n in names)} vertices; relative L2 error mean {e['mean']:.4f}, "
            f"median {e['median']:.4f}, p95 {e['p95']:.4f}, max {e['max']:.4f} -> {path}")
    return 0


# -- probe volumes (core/volume.py, core/volume_ops.py) -----------------------------------
# Options whose values may start with "-" (negative coordinates): argparse would take
# "--bounds -3,-3,0,3,3,2.5" for an unknown option, so such pairs are joined into
# "--bounds=-3,..." before parsing.
_NEGATIVE_VALUE_OPTIONS = ("--bounds", "--at")


def _join_negative_values(argv: list[str]) -> list[str]:
    out, i = [], 0
    while i < len(argv):
        a = argv[i]
        if a in _NEGATIVE_VALUE_OPTIONS and i + 1 < len(argv) and argv[i + 1][:1] == "-" \
                and argv[i + 1][1:2] in "0123456789.":
            out.append(f"{a}={argv[i + 1]}")
            i += 2
            continue
        out.append(a)
        i += 1
    return out


def _numbers(count: int, what: str, kind=float):
    """argparse type: ``count`` comma-separated numbers (``kind``) as a tuple."""

    def parse(text: str):
        parts = [p.strip() for p in str(text).split(",")]
        try:
            vals = tuple(kind(p) for p in parts)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"{what} takes {count} comma-separated {'integers' if kind is int else 'numbers'}, got {text!r}") from None
        if len(vals) != count:
            raise argparse.ArgumentTypeError(f"{what} takes {count} comma-separated values, got {len(vals)} in {text!r}")
        if kind is float and not all(math.isfinite(v) for v in vals):
            raise argparse.ArgumentTypeError(f"{what} values must be finite, got {text!r}")
        return vals

    return parse


def cmd_volume(args) -> int:
    from . import volume, volume_ops

    meshes = _scene_meshes(args)
    settings = volume.VolumeSettings(bounds=args.bounds, resolution=args.resolution,
                                     **settings_mod.from_namespace(args, volume.FIELDS))
    log = Log()
    job = volume.VolumeBake(meshes, settings, log, name=args.name)
    printer = _ProgressPrinter()
    for pr in cluster_cli.steps(job, args, log):
        printer(pr)
    res = job.result
    for lvl, msg in log.messages():
        _stderr(f"prt: {lvl.lower()}: {msg}")
    vol = volume_ops.Volume.from_result(res, scene=None if args.no_scene else job.scene)
    meta = vol.save(args.out, pca_components=args.pca, compressed=args.compress)
    m, tm = res.metadata, res.metadata["timings"]
    pca = meta.get("pca")
    _stderr(f"prt: baked {m['probes']} probes ({'x'.join(map(str, m['resolution']))}), {m['order']}->"
            f"{m['order_in']} matrices ({m['order'] ** 2}x{m['order_in'] ** 2}x3), {m['samples']} rays each, "
            f"{m['bounces']} bounce(s); {m['probes_invalid']} invalid, {m['probes_offset']} moved"
            + (f"; PCA {pca['components']} components, relative error {pca['rel_error']:.4f}" if pca else "")
            + f" in {tm['total_s']:.2f} s -> {args.out}")
    print(json.dumps({"out": str(args.out), "probes": m["probes"], "invalid": m["probes_invalid"],
                      "offset": m["probes_offset"], "pca": pca, "timings": tm}))
    return 0


def cmd_probe(args) -> int:
    from . import sh_rotate, volume_ops

    vol = volume_ops.Volume.load(args.volume)
    volume_ops.check_convention(vol.metadata)
    light = _project(args.env, vol.order_in, args.mapping)
    if args.rotate_z:
        light = sh_rotate.rotate(light, rotation_z(args.rotate_z))
    pts = np.array(args.at, dtype=np.float64).reshape(-1, 3)
    smp = volume_ops.sample(vol, vol.relight(light), pts, visibility=not args.no_visibility)
    for p, ok in zip(pts, smp.inside):
        if not ok:
            _stderr(f"prt: warning: point {p.tolist()} lies outside the volume's bounds; clamped to the box")
    doc = {"probes": [{"at": [float(x) for x in p], "coefficients": [[float(c) for c in row] for row in co],
                       "valid": bool(v)} for p, co, v in zip(pts, smp.coefficients, smp.valid)]}
    text = json.dumps(doc, indent=1)
    if args.json:
        out = pathlib.Path(args.json)
        out.parent.mkdir(parents=True, exist_ok=True)
        out.write_text(text)
        _stderr(f"prt: wrote {len(pts)} probe lookup(s), {vol.order ** 2} coefficients each, to {args.json}")
    else:
        print(text)
    return 0


def _add_volume_parsers(sub):
    from . import volume

    v = sub.add_parser("volume", help="bake a relightable probe volume (SH transfer matrices on a grid)")
    v.add_argument("meshes", nargs="+", metavar="MESH", help="the scene (baked jointly for its exit radiance)")
    v.add_argument("--bounds", required=True, type=_numbers(6, "--bounds"), metavar="X0,Y0,Z0,X1,Y1,Z1",
                   help="the grid's box (world units); the corner probes sit on it")
    v.add_argument("--resolution", required=True, type=_numbers(3, "--resolution", int), metavar="NX,NY,NZ",
                   help=f"probes per axis, bounds inclusive (2..{volume.MAX_AXIS}, at most {volume.MAX_PROBES} in all)")
    v.add_argument("--blocker", action="append", default=[], metavar="MESH",
                   help="a mesh that only occludes (reflects nothing); repeatable")
    settings_mod.add_arguments(v, volume.FIELDS, keep_defaults=False)
    v.add_argument("--albedo", default="1,1,1", help="R,G,B in [0,1] (or one value)")
    v.add_argument("--pca", type=int, default=None, metavar="K",
                   help="store the matrices as K PCA components (reconstruction error reported)")
    v.add_argument("--name", default="volume", help="the volume's name in the metadata")
    v.add_argument("--no-scene", action="store_true",
                   help="do not store the scene triangles (probe lookups then skip the visibility test)")
    v.add_argument("--compress", action="store_true", help="write a compressed npz")
    v.add_argument("--out", required=True)
    cluster_cli.add_scheduler_option(v)
    q = sub.add_parser("probe", help="radiance SH at points of a baked volume under an environment (JSON)")
    q.add_argument("volume", metavar="V.npz")
    q.add_argument("--env", required=True, help="environment image (projected at the volume's lighting order)")
    q.add_argument("--mapping", choices=("equirect", "angular", "cross"), default="equirect")
    q.add_argument("--rotate-z", type=float, default=0.0, help="turn the environment about +Z (degrees)")
    q.add_argument("--at", action="append", required=True, type=_numbers(3, "--at"), metavar="X,Y,Z",
                   help="a query point (world); repeatable")
    q.add_argument("--no-visibility", action="store_true",
                   help="skip the visibility test of the leak rule (plain validity-weighted trilinear)")
    q.add_argument("--json", default=None, help="output file (default: stdout)")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python -m core.cli", description="PRT Baker core tools")
    sub = ap.add_subparsers(dest="cmd", required=True)
    b = sub.add_parser("bake", help="bake per-vertex SH transfer for meshes (jointly)")
    b.add_argument("meshes", nargs="+", metavar="MESH")
    b.add_argument("--blocker", action="append", default=[], metavar="MESH",
                   help="a mesh that only casts shadows (gets no transfer, reflects nothing); repeatable")
    from . import transfer

    # Every bake setting comes from the product's field table; not given = None, so that
    # transfer.settings_from_options applies the one defaults/mode<->bounces rule.
    settings_mod.add_arguments(b, transfer.FIELDS, keep_defaults=False)
    b.add_argument("--albedo", default="1,1,1", help="R,G,B in [0,1] (or one value)")
    b.add_argument("--compress", action="store_true", help="write a compressed npz")
    b.add_argument("--out", required=True)
    cluster_cli.add_scheduler_option(b)
    p = sub.add_parser("project", help="project an environment image into SH lighting")
    p.add_argument("image")
    p.add_argument("--order", type=int, default=3)
    p.add_argument("--mapping", choices=("equirect", "angular", "cross"), default="equirect")
    p.add_argument("--json", default=None)
    from . import ldprt

    z = sub.add_parser("ldprt", help="fit zonal-harmonic lobes (LDPRT) to every mesh of a transfer bake file")
    z.add_argument("transfer", metavar="T.npz")
    settings_mod.add_arguments(z, ldprt.FIELDS, keep_defaults=False)
    z.add_argument("--workers", type=int, default=0, help="threads (0 = all cores)")
    z.add_argument("--out", required=True)
    r = sub.add_parser("relight", help="exit radiance per vertex from a bake (transfer or LDPRT) and an environment")
    r.add_argument("transfer", metavar="T.npz")
    r.add_argument("--env", required=True)
    r.add_argument("--mapping", choices=("equirect", "angular", "cross"), default="equirect")
    r.add_argument("--rotate-z", type=float, default=0.0, help="turn the environment about +Z (degrees)")
    r.add_argument("--out", required=True)
    _add_volume_parsers(sub)
    from . import texel_cli

    texel_cli.add_parser(sub)
    return ap


def main(argv=None) -> int:
    ap = build_parser()
    args = ap.parse_args(_join_negative_values(sys.argv[1:] if argv is None else list(argv)))
    try:
        if args.cmd == "texel":
            from . import texel_cli

            return texel_cli.cmd_texel(args)
        return {"bake": cmd_bake, "project": cmd_project, "relight": cmd_relight, "ldprt": cmd_ldprt,
                "volume": cmd_volume, "probe": cmd_probe}[args.cmd](args)
    except (ValueError, OSError) as ex:
        _stderr(f"prt: error: {ex}")
        return 2


if __name__ == "__main__":
    sys.exit(main())
