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
``NAME/positions (V,3) float32`` (float64 when float32 cannot hold them to 10⁻⁶ of the mesh's
size: a mesh far from the origin), ``NAME/normals (V,3) float32``, ``NAME/faces (F,3) int32``,
``NAME/transfer (V,n²,3) float32``; plus ``meshes`` (names in input order) and ``metadata``
(a JSON string: convention, order, mode, samples, bounces, seed, timings, ...).
Vertex count and order of every input file are kept exactly. Written atomically through
:mod:`core.npzio` (the same layout :func:`core.npzio.read_targets` reads).
"""
from __future__ import annotations

import argparse
import json
import math
import sys

import numpy as np

from . import cli_common, cluster_cli, fileio, meshprep, npzio, sh
from . import settings as settings_mod
from .cli_common import load_meshes  # noqa: F401  (public: core.cli.load_meshes)
from .log import Log


# Shared with core/texel_cli.py (and future subcommand modules) through core/cli_common.py;
# the private aliases keep older callers working.
_stderr = cli_common.stderr
_unique = cli_common.unique
_parse_albedo = cli_common.parse_albedo
_ProgressPrinter = cli_common.ProgressPrinter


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

    out = npzio.check_output(args.out, inputs=args.meshes + args.blocker)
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
    targets = {}
    for m in meshes:
        p, f = meshprep.validate(m.name, m.positions, m.faces)
        targets[m.name] = {"positions": meshprep.storage_positions(p),  # float64 where float32 would collapse
                           "normals": meshprep.vertex_normals(p, f).astype(np.float32),
                           "faces": f.astype(np.int32), "transfer": res.transfers[m.name]}
    out = npzio.write_targets(out, transfer.KIND, targets, res.metadata, compressed=args.compress)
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
    out = npzio.check_output(args.json, inputs=[args.image], option="--json", npz=False) if args.json else None
    sh.check_order(args.order)
    coeffs = _project(args.image, args.order, args.mapping)
    doc = {"image": str(args.image), "mapping": args.mapping, "order": args.order,
           "convention": sh.convention(), "quantity": "radiance",
           "coefficients": [[float(c) for c in row] for row in coeffs]}
    text = json.dumps(doc, indent=1)
    if out is not None:
        with fileio.atomic_write(out) as fh:
            fh.write(text)
        _stderr(f"prt: wrote {len(coeffs)} coefficients to {out}")
    else:
        print(text)
    return 0


def rotation_z(deg: float) -> np.ndarray:
    a = math.radians(deg)
    return np.array([[math.cos(a), -math.sin(a), 0.0], [math.sin(a), math.cos(a), 0.0], [0.0, 0.0, 1.0]])


def cmd_relight(args) -> int:
    from . import relight, sh_rotate

    out_path = npzio.check_output(args.out, inputs=[args.transfer, args.env])
    bf = npzio.read_relightable(args.transfer)
    order = _file_order(bf)
    light = _project(args.env, order, args.mapping)
    if args.rotate_z:
        light = sh_rotate.rotate(light, rotation_z(args.rotate_z))
    targets = {}
    for name in bf.names:
        a = bf.arrays[name]
        if bf.kind == "ldprt":
            from . import ldprt

            rad = ldprt.exit_radiance(a["axes"], a["zh"], light)
        else:  # per vertex (V, n², 3) or per texel (H, W, n², 3)
            t = a["transfer"]
            rad = relight.exit_radiance(t.reshape((-1,) + t.shape[-2:]), light).reshape(t.shape[:-2] + (3,))
        targets[name] = {"radiance": rad}
    meta = {"source": str(args.transfer), "source_product": bf.kind, "env": str(args.env),
            "rotate_z_deg": args.rotate_z, "convention": sh.convention(), "order": order}
    written = npzio.write_targets(out_path, "radiance", targets, meta, extra={"light": light.astype(np.float32)})
    _stderr(f"prt: relit {len(bf.names)} mesh(es) -> {written}")
    return 0


def _file_order(bf) -> int:
    """The SH order of a bake file, from its metadata (checked against its arrays on reading)."""
    order = bf.metadata.get("order")
    if not isinstance(order, int) or not 1 <= order <= sh.MAX_ORDER:
        raise ValueError(f"{bf.path}: its metadata gives no valid SH order ({order!r}); bake it again")
    return order


def cmd_ldprt(args) -> int:
    from . import jobs, ldprt

    out_path = npzio.check_output(args.out, inputs=[args.transfer])
    bf = npzio.read_targets(args.transfer, ("sh_transfer",),
                            "a per-vertex transfer bake ('core.cli bake'): LDPRT is fitted to one")
    names = bf.names
    transfers = {n: bf.arrays[n]["transfer"] for n in names}
    normals = {n: bf.arrays[n]["normals"] for n in names if "normals" in bf.arrays[n]}
    faces = {n: bf.arrays[n]["faces"] for n in names if "faces" in bf.arrays[n]}  # coherent lobes over each mesh
    job = ldprt.FitJob(transfers, ldprt.Settings(**settings_mod.from_namespace(args, ldprt.FIELDS),
                                                 workers=args.workers),
                       normals=normals, source=bf.metadata, faces=faces)
    res = jobs.run(job, _ProgressPrinter())
    targets = {}
    for n in names:
        keep = {k: bf.arrays[n][k] for k in ("positions", "normals", "faces") if k in bf.arrays[n]}
        targets[n] = {**keep, **res.arrays[n]}
    path = npzio.write_targets(out_path, ldprt.KIND, targets, res.metadata)
    e = res.metadata["error_summary"]
    _stderr(f"prt: fitted {res.metadata['lobes']} lobe(s) at order {res.metadata['order']} to "
            f"{sum(len(res.arrays[n]['error']) for n in names)} vertices; relative L2 error mean {e['mean']:.4f}, "
            f"median {e['median']:.4f}, p95 {e['p95']:.4f}, max {e['max']:.4f} -> {path}")
    return 0


# -- probe volumes (core/volume.py, core/volume_ops.py) -----------------------------------
# Values that start with "-" (negative coordinates, angles): argparse would take
# "--bounds -3,-3,0,3,3,2.5" for an unknown option, so "--opt -3,..." is joined into
# "--opt=-3,..." before parsing, for every long option (core/cli_common.py).
_join_negative_values = cli_common.join_negative_values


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

    out = npzio.check_output(args.out, inputs=args.meshes + args.blocker)
    settings = volume.VolumeSettings(bounds=args.bounds, resolution=args.resolution,
                                     **settings_mod.from_namespace(args, volume.FIELDS)).validate()
    if args.pca is not None:  # refused now, not after the bake
        probes = int(np.prod(settings.resolution))
        if args.pca < 1 or args.pca > probes:
            raise ValueError(f"--pca {args.pca}: the number of PCA components must be 1..{probes} "
                             f"(the volume has {probes} probes)")
    meshes = _scene_meshes(args)
    log = Log()
    job = volume.VolumeBake(meshes, settings, log, name=args.name)
    printer = _ProgressPrinter()
    for pr in cluster_cli.steps(job, args, log):
        printer(pr)
    res = job.result
    for lvl, msg in log.messages():
        _stderr(f"prt: {lvl.lower()}: {msg}")
    vol = volume_ops.Volume.from_result(res, scene=None if args.no_scene else job.scene)
    meta = vol.save(out, pca_components=args.pca, compressed=args.compress)
    m, tm = res.metadata, res.metadata["timings"]
    pca = meta.get("pca")
    _stderr(f"prt: baked {m['probes']} probes ({'x'.join(map(str, m['resolution']))}), {m['order']}->"
            f"{m['order_in']} matrices ({m['order'] ** 2}x{m['order_in'] ** 2}x3), {m['samples']} rays each, "
            f"{m['bounces']} bounce(s); {m['probes_invalid']} invalid, {m['probes_offset']} moved"
            + (f"; PCA {pca['components']} components, relative error {pca['rel_error']:.4f}" if pca else "")
            + f" in {tm['total_s']:.2f} s -> {out}")
    print(json.dumps({"out": str(out), "probes": m["probes"], "invalid": m["probes_invalid"],
                      "offset": m["probes_offset"], "pca": pca, "timings": tm}))
    return 0


def cmd_probe(args) -> int:
    from . import sh_rotate, volume_ops

    out = npzio.check_output(args.json, inputs=[args.volume, args.env], option="--json", npz=False) \
        if args.json else None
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
    if out is not None:
        out.parent.mkdir(parents=True, exist_ok=True)
        with fileio.atomic_write(out) as fh:
            fh.write(text)
        _stderr(f"prt: wrote {len(pts)} probe lookup(s), {vol.order ** 2} coefficients each, to {out}")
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
    q.add_argument("--rotate-z", type=cli_common.finite_float("--rotate-z"), default=0.0, help="turn the environment about +Z (degrees)")
    q.add_argument("--at", action="append", required=True, type=_numbers(3, "--at"), metavar="X,Y,Z",
                   help="a query point (world); repeatable")
    q.add_argument("--no-visibility", action="store_true",
                   help="skip the visibility test of the leak rule (plain validity-weighted trilinear)")
    q.add_argument("--json", default=None, help="output file (default: stdout)")


def build_parser() -> argparse.ArgumentParser:
    ap = cli_common.Parser(prog="python -m core.cli", description="PRT Baker core tools")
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
    r.add_argument("--rotate-z", type=cli_common.finite_float("--rotate-z"), default=0.0, help="turn the environment about +Z (degrees)")
    r.add_argument("--out", required=True)
    _add_volume_parsers(sub)
    from . import texel_cli

    texel_cli.add_parser(sub)
    from . import shadow_cli

    shadow_cli.add_parsers(sub)  # shadowfield, attenuate
    return ap


def main(argv=None) -> int:
    with cli_common.SignalGuard():
        try:
            ap = build_parser()
            args = ap.parse_args(_join_negative_values(sys.argv[1:] if argv is None else list(argv)))
            if getattr(args, "handler", None) is not None:  # sub-commands of their own modules
                return args.handler(args)
            if args.cmd == "texel":
                from . import texel_cli

                return texel_cli.cmd_texel(args)
            return {"bake": cmd_bake, "project": cmd_project, "relight": cmd_relight, "ldprt": cmd_ldprt,
                    "volume": cmd_volume, "probe": cmd_probe}[args.cmd](args)
        except cli_common.Interrupted as ex:
            _stderr("prt: interrupted; no output written (a previous output file is kept)"
                    if ex.exit_code == cli_common.EXIT_INTERRUPTED else "prt: terminated; no output written")
            return ex.exit_code
        except (ValueError, OSError) as ex:
            _stderr(f"prt: error: {ex}")
            return cli_common.EXIT_BAD_INPUT


if __name__ == "__main__":
    sys.exit(main())
