"""``python -m core.cli shadowfield`` and ``attenuate``: shadow fields without Blender.

    python -m core.cli shadowfield MESH --order 4 --shells 8 --pca 16 [--resolution 16] \
        [--samples 256] [--name NAME] --out S.npz
    python -m core.cli attenuate S.npz --env IMAGE [--mapping equirect|angular|cross] \
        [--rotate-z DEG] --caster-at X,Y,Z [--caster-at X,Y,Z ...] [--caster-rotate-z DEG] \
        [--caster-scale S] --points P.npy [--normals N.npy] [--mode ratio|max] \
        [--normal-mode linear|facing|cosine|sphere] [--json OUT]

``shadowfield`` bakes the field of every mesh in ``MESH`` taken as one caster, in the file's
frame (the caster's object frame), and writes the npz of :meth:`core.shadow_field.ShadowField.save`
(the product's arrays and a ``metadata`` JSON string). ``attenuate`` places the caster once per
``--caster-at`` (its object origin at that world point, turned by ``--caster-rotate-z`` about +Z,
scaled by ``--caster-scale``), projects the environment at the field's order and writes, per
receiver point, the RGB factor that multiplies its irradiance (the product over the casters):
``{"attenuation": [[r, g, b], ...], ...}``. ``P.npy`` and ``N.npy`` are ``(M, 3)`` float arrays
(world frame); without ``--normals`` every receiver faces each caster. Outputs are written
atomically (:mod:`core.fileio`); bad input exits with status 2 and one line naming the option
or file.
"""
from __future__ import annotations

import json
import math
import pathlib
import sys

import numpy as np

from . import fileio
from . import settings as settings_mod
from .log import Log

# Own small helpers rather than core.cli's: core.cli imports this module (no import cycle).


def _stderr(msg: str):
    print(msg, file=sys.stderr, flush=True)


def _numbers(count: int, what: str):
    """argparse type: ``count`` comma-separated finite numbers."""
    import argparse

    def parse(text: str):
        try:
            vals = tuple(float(p) for p in str(text).split(","))
        except ValueError:
            raise argparse.ArgumentTypeError(f"{what} takes {count} comma-separated numbers, got {text!r}") from None
        if len(vals) != count or not all(math.isfinite(v) for v in vals):
            raise argparse.ArgumentTypeError(f"{what} takes {count} comma-separated finite numbers, got {text!r}")
        return vals

    return parse


def _rotation_z(deg: float) -> np.ndarray:
    a = math.radians(deg)
    return np.array([[math.cos(a), -math.sin(a), 0.0], [math.sin(a), math.cos(a), 0.0], [0.0, 0.0, 1.0]])


def _load_mesh(path: str) -> tuple[np.ndarray, np.ndarray]:
    """Every triangle of a mesh file (OBJ/PLY/glTF/STL/OFF via trimesh, a scene's transforms
    applied) as one caster: ``(positions (V, 3) float64, faces (F, 3) int64)``."""
    import trimesh

    if not pathlib.Path(path).is_file():
        raise ValueError(f"mesh file not found: {path}")
    try:
        m = trimesh.load(str(path), force="mesh", process=False)
    except Exception as ex:  # trimesh raises many types for bad files
        raise ValueError(f"could not read {path}: {ex}") from None
    if not hasattr(m, "faces") or len(m.faces) == 0:
        raise ValueError(f"{path} contains no triangle mesh")
    return np.asarray(m.vertices, dtype=np.float64), np.asarray(m.faces, dtype=np.int64)


def _progress():
    import time

    last = [0.0]

    def show(p):
        now = time.perf_counter()
        if now - last[0] >= 0.5 or p.stage == "done":
            last[0] = now
            _stderr(f"prt: {100.0 * p.fraction:5.1f}% {p.stage} {p.rays_per_s / 1e6:.2f} Mrays/s")

    return show


def add_parsers(sub) -> None:
    """Add the ``shadowfield`` and ``attenuate`` sub-commands (each sets ``handler``)."""
    from . import shadow_field

    s = sub.add_parser("shadowfield", help="bake the shadow / AO field of a moving caster (one mesh file)")
    s.add_argument("mesh", metavar="MESH", help="the caster (all meshes of the file, in its object frame)")
    settings_mod.add_arguments(s, shadow_field.FIELDS)
    s.add_argument("--name", default=None, help="the caster's name in the metadata (default: the file stem)")
    s.add_argument("--no-shells", action="store_true", help="leave the traced shells out of the file (smaller)")
    s.add_argument("--out", required=True, metavar="S.npz")
    s.set_defaults(handler=cmd_shadowfield)

    a = sub.add_parser("attenuate", help="how much a placed caster leaves of each receiver's irradiance (JSON)")
    a.add_argument("field", metavar="S.npz")
    a.add_argument("--env", required=True, help="environment image (projected at the field's order)")
    a.add_argument("--mapping", choices=("equirect", "angular", "cross"), default="equirect")
    a.add_argument("--rotate-z", type=float, default=0.0, help="turn the environment about +Z (degrees)")
    a.add_argument("--caster-at", action="append", required=True, type=_numbers(3, "--caster-at"),
                   metavar="X,Y,Z", help="the caster's object origin (world); repeatable: one caster each")
    a.add_argument("--caster-rotate-z", type=float, default=0.0, help="the casters' turn about +Z (degrees)")
    a.add_argument("--caster-scale", type=float, default=1.0, help="the casters' uniform scale")
    a.add_argument("--points", required=True, metavar="P.npy", help="(M, 3) receiver points (world)")
    a.add_argument("--normals", default=None, metavar="N.npy", help="(M, 3) receiver normals (world)")
    a.add_argument("--mode", choices=shadow_field.MODES, default="ratio",
                   help="ratio: shadowed / unshadowed irradiance; max: 1 - occluded / max unshadowed")
    a.add_argument("--normal-mode", choices=shadow_field.NORMAL_MODES, default="linear",
                   help="how the receiver's normal enters (default: linear, the moment vectors; "
                        "docs/shadows.md)")
    a.add_argument("--json", default=None, help="output file (default: stdout)")
    a.set_defaults(handler=cmd_attenuate)


def _check_out(path: str, option: str):
    problem = fileio.writable_dir_problem(path)
    if problem:
        raise ValueError(f"{option} {path}: {problem}")


def cmd_shadowfield(args) -> int:
    from . import shadow_field

    _check_out(args.out, "--out")
    given = settings_mod.from_namespace(args, shadow_field.FIELDS)
    settings = shadow_field.ShadowFieldSettings(**given).validate()
    positions, faces = _load_mesh(args.mesh)
    name = args.name or pathlib.Path(args.mesh).stem
    log = Log()
    job = shadow_field.ShadowFieldBake(positions, faces, settings, log, name=name)
    printer = _progress()
    for pr in job.steps():
        printer(pr)
    for lvl, msg in log.messages():
        _stderr(f"prt: {lvl.lower()}: {msg}")
    field = shadow_field.ShadowField.from_result(job.result)
    field.save(args.out, with_shells=not args.no_shells)
    m = job.result.metadata
    _stderr(f"prt: shadow field of {name!r} ({m['triangles']} triangles, radius {m['radius']:.4g}): order "
            f"{m['order']}, {m['shells']} shells, {m['directions']} directions, PCA {m['pca']}; fit error "
            f"{m['fit_error']:.4f}, PCA error {m['pca_error']:.4f} in {m['timings']['total_s']:.2f} s -> {args.out}")
    print(json.dumps({"out": str(args.out), "name": name, "radius": m["radius"], "center": m["center"],
                      "fit_error": m["fit_error"], "pca_error": m["pca_error"], "timings": m["timings"]}))
    return 0


def _load_points(path: str, option: str, rows: int | None = None) -> np.ndarray:
    p = pathlib.Path(path)
    if not p.is_file():
        raise ValueError(f"{option}: file not found: {path}")
    try:
        a = np.load(p, allow_pickle=False)
    except (OSError, ValueError) as ex:
        raise ValueError(f"{option} {path}: not a .npy array ({ex})") from None
    if not isinstance(a, np.ndarray) or a.ndim != 2 or a.shape[1] != 3 or not np.issubdtype(a.dtype, np.number):
        raise ValueError(f"{option} {path}: needs an (M, 3) number array, got "
                         f"{getattr(a, 'shape', '?')} {getattr(a, 'dtype', '')}")
    a = a.astype(np.float64)
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{option} {path}: contains NaN or infinite values")
    if rows is not None and len(a) != rows:
        raise ValueError(f"{option} {path}: {len(a)} rows, but --points has {rows}")
    return a


def cmd_attenuate(args) -> int:
    from . import envmap, imageio, sh_rotate, shadow_field

    if args.json:
        _check_out(args.json, "--json")
    if not (math.isfinite(args.caster_scale) and args.caster_scale > 0):
        raise ValueError(f"--caster-scale must be a positive number, got {args.caster_scale}")
    if not pathlib.Path(args.field).is_file():
        raise ValueError(f"shadow field file not found: {args.field}")
    if not pathlib.Path(args.env).is_file():
        raise ValueError(f"--env: image not found: {args.env}")
    field = shadow_field.ShadowField.load(args.field)
    points = _load_points(args.points, "--points")
    normals = None
    if args.normals:
        normals = _load_points(args.normals, "--normals", len(points))
        length = np.linalg.norm(normals, axis=1)
        if np.any(length < 1e-12):
            raise ValueError(f"--normals {args.normals}: row {int(np.argmax(length < 1e-12))} is a zero vector")
        normals = normals / length[:, None]
    try:
        light = envmap.project(imageio.read_image(args.env), field.order, mapping=args.mapping)
    except ValueError as ex:
        raise ValueError(f"--env {args.env}: {ex}") from None
    if args.rotate_z:
        light = sh_rotate.rotate(light, _rotation_z(args.rotate_z))
    R = _rotation_z(args.caster_rotate_z)
    casters = [shadow_field.Caster(field, np.array(at, dtype=np.float64), R, args.caster_scale)
               for at in args.caster_at]
    att = shadow_field.attenuation(casters, light, points, normals, mode=args.mode, normal_mode=args.normal_mode)
    doc = {"field": str(args.field), "env": str(args.env), "mode": args.mode, "normal_mode": args.normal_mode,
           "casters": [{"at": [float(x) for x in at], "rotate_z_deg": args.caster_rotate_z,
                        "scale": args.caster_scale} for at in args.caster_at],
           "points": len(points), "quantity": "irradiance factor per RGB channel (product over the casters)",
           "attenuation": [[float(c) for c in row] for row in att]}
    text = json.dumps(doc, indent=1)
    if args.json:
        with fileio.atomic_write(args.json) as fh:
            fh.write(text)
        _stderr(f"prt: attenuation of {len(points)} point(s) under {len(casters)} caster(s) -> {args.json}")
    else:
        print(text)
    return 0
