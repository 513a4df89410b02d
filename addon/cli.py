"""Headless bake: ``blender -c prt_bake SCENE.blend [options]`` (and ``scripts/prt-bake``).

Exit codes: 0 success · 1 the bake or a follow-up step failed (bad scene input, save or render
error; the message says why) · 2 usage error (bad option, missing or unreadable file, an output
or render folder that cannot be written, no save target) · 130 interrupted with Ctrl-C (SIGINT)
· 143 terminated (SIGTERM). Interrupted or failed runs write nothing: the ``.blend`` and the PNG
are written to temporary files beside their targets, checked, and renamed over the targets as
the very last step. Progress goes to stderr.
"""
from __future__ import annotations

import argparse
import contextlib
import errno
import os
import shutil
import signal
import sys
import time

import bpy

from ..core import fileio
from ..core.log import Log
from . import engine_export, engines, extract, products, signals
from .preview import objects as preview_objects

PROG = "blender -c prt_bake"
EXIT_OK, EXIT_FAIL, EXIT_USAGE, EXIT_CANCELLED = 0, 1, 2, 130
EXIT_TERMINATED = 143  # 128 + SIGTERM
EEVEE_IDS = engines.EEVEE_ENGINES  # 5.x, 4.2–4.5

_handles = []


class _UsageError(Exception):
    pass


class _Parser(argparse.ArgumentParser):
    def error(self, message):  # never sys.exit() inside Blender
        raise _UsageError(f"{self.prog}: error: {message}")

    def exit(self, status=0, message=None):
        if message:
            print(message, file=sys.stderr, end="")
        raise _HelpExit(status)


class _HelpExit(Exception):
    def __init__(self, status):
        self.status = status


_Interrupted = signals.Interrupted   # SIGINT / SIGTERM during the run (addon/signals.py)


def _Signals():
    """SIGINT and SIGTERM become a flag for the whole command: checked between steps, so an
    interrupt at any moment — opening the file, extracting, building the BVH, tracing,
    rendering, saving — ends the run with nothing written."""
    return signals.SignalGuard((signal.SIGINT, signal.SIGTERM))


def _stages() -> list:
    """The products' command-line stages (``BlenderProduct.cli``), in registry order. A stage
    may define ``add_arguments(parser)``, ``check(args) -> usage problem``, ``problem(args) ->
    settings problem`` (both before the file opens), ``prepare(args, context) -> plan``,
    ``excluded(plan)``, ``TARGET`` + ``make_runner(args, context, receivers, settings)`` (it
    makes the surface bake for ``--target TARGET``), ``settings(args, scene, product)`` +
    ``describe(settings)`` (the surface bake's settings: the default product's stage),
    ``after_bake(plan, context, job, run, info)`` and ``after_preview(plan, context, log,
    clear_preview)`` (further bakes and previews; they return the object names written)."""
    return [p for p in products.PRODUCTS.values() if p.cli is not None]


def _hook(product, name):
    return getattr(product.cli, name, None)


def _targets() -> dict:
    """``{--target value: product}``: which stage makes the surface bake."""
    return {p.cli.TARGET: p for p in _stages() if getattr(p.cli, "TARGET", None)}


def build_parser() -> argparse.ArgumentParser:
    p = _Parser(prog=PROG, description="Bake PRT transfer (per-vertex SH) into a .blend file.",
                epilog="Exit codes: 0 ok, 1 bake/save/render failed, 2 usage error, 130 interrupted "
                       "(Ctrl-C), 143 terminated. Nothing is written unless the whole run succeeds.")
    p.add_argument("scene", metavar="SCENE.blend", help="the .blend file to bake")
    p.add_argument("--objects", metavar="A,B", default=None,
                   help="comma-separated receiver object names (default: the file's selected "
                        "meshes, else every mesh that renders)")
    targets = list(_targets())
    p.add_argument("--target", choices=targets, default=targets[0],
                   help=f"where the surface bake goes: {' or '.join(targets)} (default {targets[0]}; "
                        "image: float images over a UV map)")
    p.add_argument("--preview", action="store_true",
                   help="set up the EEVEE PRT preview on the baked objects with the file's world lighting")
    where = p.add_mutually_exclusive_group()
    where.add_argument("--output", metavar="OUT.blend", default=None,
                       help="save the baked file here (the input file is left untouched)")
    where.add_argument("--in-place", action="store_true",
                       help="overwrite the input .blend (the previous version is kept as NAME.blend1)")
    p.add_argument("--render", metavar="PNG", default=None,
                   help="render the preview with EEVEE from the scene camera to exactly this PNG "
                        "(implies --preview; the file's render settings are left as they were)")
    for product in _stages():
        add = _hook(product, "add_arguments")
        if add is not None:
            add(p)
    engine_export.add_arguments(p)  # --export DIR --engine E (addon/engine_export.py)
    return p


def _err(msg):
    print(f"prt_bake: error: {msg}", file=sys.stderr, flush=True)


def _info(msg):
    print(f"prt_bake: {msg}", file=sys.stderr, flush=True)


def cli_bake(argv) -> int:
    """The ``prt_bake`` command. ``argv``: the arguments after ``-c prt_bake``. Returns the exit code."""
    temps = []  # temporary files of this run: removed unless renamed into place
    with _Signals() as stop:
        try:
            return _bake(argv, stop, temps)
        except _Interrupted as ex:
            what = "interrupted" if ex.signum == signal.SIGINT else "terminated"
            _err(f"{what}: nothing was written or saved")
            return EXIT_CANCELLED if ex.signum == signal.SIGINT else EXIT_TERMINATED
        finally:
            for tmp in temps:
                with contextlib.suppress(OSError):
                    os.remove(tmp)


class _Fail(Exception):
    """End the run with exit ``code`` after printing ``message`` (``prt_bake: error: …``)."""

    def __init__(self, code: int, message: str):
        super().__init__(message)
        self.code = code


def _bake(argv, stop, temps) -> int:
    try:
        args = build_parser().parse_args(list(argv))
    except _UsageError as ex:
        print(str(ex), file=sys.stderr, flush=True)
        return EXIT_USAGE
    except _HelpExit as ex:
        return EXIT_OK if ex.status == 0 else EXIT_USAGE
    try:
        path, out, png = _check_paths(args)
        _check_stages(args)
        stop.check()
        context = _open(args, path, stop)
        plans, receivers = _prepare(args, context)
        job, written = _surface_bake(args, context, path, receivers, stop)
        extra = _after_bake(args, context, plans, job, written, stop)
        _export(args, context, out, written + extra, stop)
        _render_and_save(context.scene, out, png, written + extra, temps, stop)
    except _Fail as ex:
        _err(str(ex))
        return ex.code
    return EXIT_OK


def _check_paths(args):
    """The scene, the save target and the render target, checked before anything runs (every
    file this run will write must be writable: up front, not after a long bake)."""
    path = os.path.abspath(args.scene)
    if not os.path.isfile(path):
        raise _Fail(EXIT_USAGE, f"no such file: {args.scene}")
    if not os.access(path, os.R_OK):
        raise _Fail(EXIT_USAGE, f"cannot read {args.scene}")
    if args.output is None and not args.in_place:
        raise _Fail(EXIT_USAGE, f"say where to save the bake: --output OUT.blend, or --in-place to overwrite "
                                f"{args.scene}")
    out = os.path.abspath(args.output) if args.output is not None else path
    problem = fileio.writable_dir_problem(out)
    if problem:
        raise _Fail(EXIT_USAGE, f"cannot save to {out}: {problem}")
    png = os.path.abspath(args.render) if args.render is not None else None
    if png is not None:
        problem = fileio.writable_dir_problem(png)
        if problem:
            raise _Fail(EXIT_USAGE, f"cannot write the render to {png}: {problem}")
    return path, out, png


def _check_stages(args):
    """Every stage's usage problems (exit 2), then the core's own checks (exit 1), before the
    file is opened."""
    for kind, code in (("check", EXIT_USAGE), ("problem", EXIT_FAIL)):
        for product in _stages():
            hook = _hook(product, kind)
            problem = hook(args) if hook is not None else ""
            if problem:
                raise _Fail(code, problem)


def _open(args, path, stop):
    try:
        bpy.ops.wm.open_mainfile(filepath=path)
    except RuntimeError as ex:
        raise _Fail(EXIT_USAGE, f"cannot open {args.scene}: {ex}") from None
    extract.test_pause("open")
    stop.check()
    context = bpy.context
    if context.mode != "OBJECT":  # a file saved in Edit Mode: its edit mesh would win on save
        try:
            bpy.ops.object.mode_set(mode="OBJECT")
        except RuntimeError as ex:
            raise _Fail(EXIT_FAIL, f"cannot leave {context.mode} mode: {ex}") from None
    return context


def _prepare(args, context):
    """Every stage's options checked against the open file before any bake (``{kind: plan}``),
    and the receivers (None: the file's selection)."""
    plans = {}
    try:
        for product in _stages():
            prepare = _hook(product, "prepare")
            plans[product.kind] = prepare(args, context) if prepare is not None else None
    except ValueError as ex:
        raise _Fail(EXIT_FAIL, str(ex)) from None
    excluded = {o for product in _stages() if _hook(product, "excluded") is not None
                for o in product.cli.excluded(plans[product.kind])}
    receivers = None
    if args.objects is not None:
        receivers = [n.strip() for n in args.objects.split(",") if n.strip()]
        if not receivers:
            raise _Fail(EXIT_USAGE, "--objects needs at least one object name")
    else:
        sel = [o.name for o in context.view_layer.objects
               if o.type == "MESH" and o.select_get() and o.visible_get()]
        if not sel:
            receivers = [o.name for o in extract_visible(context.view_layer) if o not in excluded]
            _info("nothing selected in the file: baking every mesh that renders")
    return plans, receivers


def _surface_bake(args, context, path, receivers, stop):
    """The surface bake of ``--target`` (the stage whose TARGET it is) with the default
    product's settings: run and written. Returns ``(runner, written names)``."""
    base = products.get(products.DEFAULT_KIND)        # the surface bake's settings are its
    settings = base.cli.settings(args, context.scene, base)
    problem = engine_export.check(args, settings["order"])  # before the bake: folder, engine capacity
    if problem:
        raise _Fail(EXIT_USAGE, problem)
    surface = _targets()[args.target]
    more = "".join(product.cli.describe(args) for product in _stages()
                   if product is not base and _hook(product, "describe") is not None)
    _info(f"baking {os.path.basename(path)}: {base.cli.describe(settings)}{more}")
    try:
        job = surface.cli.make_runner(args, context, receivers, settings)
        _info("receivers: " + ", ".join(job.receivers))
        _run(job, stop)
        stop.check()
        written = job.finish()
    except ValueError as ex:
        raise _Fail(EXIT_FAIL, str(ex)) from None
    for level, msg in job.log.messages():
        print(f"prt_bake: {level.lower()}: {msg}", file=sys.stderr)
    if not written:
        raise _Fail(EXIT_FAIL, "the bake finished but no object could be written")
    _info(f"baked {len(written)} object(s): {', '.join(written)}")
    stop.check()
    return job, written


def _after_bake(args, context, plans, job, written, stop) -> list:
    """The stages' further bakes (the volume), the preview (``--preview`` / ``--render``), the
    stages' further previews (probe-lit objects). Returns the further objects the saved file
    must list."""
    extra = []
    for product in _stages():
        after = _hook(product, "after_bake")
        if after is None:
            continue
        try:
            extra += after(plans[product.kind], context, job, lambda r: _run(r, stop), _info)
        except ValueError as ex:
            raise _Fail(EXIT_FAIL, str(ex)) from None
        stop.check()
    if args.preview or args.render:
        try:
            with _kept_selection(context.view_layer):
                _setup_preview(context, written)
        except Exception as ex:  # noqa: BLE001 - another module's code: report, never a traceback
            raise _Fail(EXIT_FAIL, f"preview set-up failed: {ex}") from None
        _info("preview set up")
    stop.check()
    for product in _stages():
        after = _hook(product, "after_preview")
        if after is None:
            continue
        log = Log()
        try:
            extra += after(plans[product.kind], context, log, preview_objects.remove)
        except ValueError as ex:
            raise _Fail(EXIT_FAIL, str(ex)) from None
        for _level, msg in log.messages():
            _info(msg)
    stop.check()
    return extra


def _export(args, context, out, names, stop):
    """``--export DIR --engine E``: every product baked on the written objects and volumes, in
    the engine's frame (:mod:`addon.engine_export`), before the save."""
    if args.export is None:
        return
    try:
        objs = [bpy.data.objects[n] for n in dict.fromkeys(names) if n in bpy.data.objects]
        done = engine_export.export(context, objs, os.path.abspath(args.export),
                                    os.path.splitext(os.path.basename(out))[0], args.engine, args.transfer_layout)
    except (ValueError, OSError, RuntimeError) as ex:
        raise _Fail(EXIT_FAIL, f"export to {args.export} failed: {ex}") from None
    _info(f"exported for {args.engine}: " + ", ".join(os.path.basename(f) for f in done["files"]))
    stop.check()


def _render_and_save(scene, out, png, names, temps, stop):
    """Render (``--render``) and save to temporary files beside the targets, check both, and
    rename them into place as the very last step."""
    png_tmp = None
    if png is not None:
        png_tmp = fileio.temp_name(png)
        temps.append(png_tmp)
        try:
            _render(scene, png_tmp)
            extract.test_pause("render")
            stop.check()
            _verify_png(png_tmp)
        except (_Interrupted, KeyboardInterrupt):
            raise
        except Exception as ex:  # noqa: BLE001
            raise _Fail(EXIT_FAIL, f"render failed: {ex}") from None
    stop.check()
    blend_tmp = fileio.temp_name(out)
    temps.append(blend_tmp)
    try:
        _blender_save(blend_tmp)
        extract.test_pause("save")
        stop.check()
        fileio.fsync_file(blend_tmp)
        verify_blend(blend_tmp, names)
    except _Interrupted:
        raise
    except (RuntimeError, OSError) as ex:
        raise _Fail(EXIT_FAIL, f"cannot save {out}: {ex}") from None
    stop.check()
    # The last step: both files complete and checked; rename them into place.
    try:
        if os.path.exists(out):
            _keep_previous_version(out)
        os.replace(blend_tmp, out)
        if png_tmp is not None:
            os.replace(png_tmp, png)
        fileio.fsync_dir(os.path.dirname(out))
    except OSError as ex:
        raise _Fail(EXIT_FAIL, f"cannot save {out}: {ex}") from None
    if png is not None:
        _info(f"rendered {png}")
    _info(f"saved {out}")


def _run(job, stop, interval=1.0):
    """The blocking driver with this command's signal flag (also SIGTERM): progress on stderr."""
    last = 0.0
    while not job.done:
        if stop.signum is not None:
            job.cancel()
            stop.check()
        p = job.step()
        now = time.perf_counter()
        if p is not None and (now - last >= interval or job.done):
            print(job.status_text(), file=sys.stderr, flush=True)
            last = now
        if job.cancelled:
            stop.check()
            raise ValueError("the bake was cancelled")


def _blender_save(path):
    """Blender's save of the open file to ``path`` as a copy (the session keeps its file path)."""
    res = bpy.ops.wm.save_as_mainfile(filepath=path, check_existing=False, copy=True)
    if "FINISHED" not in res:
        raise RuntimeError(f"Blender's save returned {sorted(res)}")


def verify_blend(path, object_names=()):
    """Raise :class:`core.fileio.IncompleteWrite` unless ``path`` is a complete ``.blend`` that
    lists ``object_names``. Blender's save can report success on a full disk: the file must end
    with its end block (uncompressed) or zstd seek table (compressed), and Blender must read it."""
    size = os.path.getsize(path)
    with open(path, "rb") as fh:
        head = fh.read(16)
        fh.seek(max(0, size - 64))
        tail = fh.read()

    def bad(why):
        return fileio.IncompleteWrite(errno.EIO, f"the saved file is incomplete ({why}; is the disk full?)", path)

    if head.startswith(b"BLENDER"):
        # the end block's header after its code: 28 bytes (5.x header '17-01'), 20 (64-bit
        # legacy '-'), 16 (32-bit legacy '_')
        need = 28 if head[7:9] == b"17" else (20 if head[7:8] == b"-" else 16)
        i = tail.rfind(b"ENDB")
        if i < 0 or len(tail) - i - 4 < need:
            raise bad("no end block")
    elif head.startswith(b"\x28\xb5\x2f\xfd"):
        if tail[-4:] != b"\xb1\xea\x92\x8f":
            raise bad("no zstd seek table")
    else:
        raise bad(f"{size} bytes, not a .blend file")
    try:
        with bpy.data.libraries.load(path) as (src, _dst):
            names = set(src.objects)
    except (OSError, RuntimeError, ValueError) as ex:
        raise bad(f"Blender cannot read it back: {ex}") from None
    missing = sorted(set(object_names) - names)
    if missing:
        raise bad("objects missing: " + ", ".join(missing))


def _verify_png(path):
    size = os.path.getsize(path) if os.path.isfile(path) else 0
    if size == 0:
        raise RuntimeError("no image was written")
    with open(path, "rb") as fh:
        head = fh.read(8)
        fh.seek(max(0, size - 12))
        tail = fh.read()
    if head != b"\x89PNG\r\n\x1a\n" or not tail.endswith(b"IEND\xaeB`\x82"):
        raise fileio.IncompleteWrite(errno.EIO, f"the PNG is incomplete ({size} bytes; is the disk full?)", path)


def _keep_previous_version(path):
    """Keep ``path`` as ``path + '1'`` before it is replaced, as Blender's own save does when
    Preferences ▸ Save & Load ▸ Save Versions is at least 1 (only one version is kept)."""
    try:
        versions = int(bpy.context.preferences.filepaths.save_version)
    except AttributeError:
        versions = 1
    if versions < 1:
        return
    backup = path + "1"
    with contextlib.suppress(FileNotFoundError):
        os.remove(backup)
    try:
        os.link(path, backup)  # the old file's data stays as the backup: no copy, atomic
    except OSError:
        shutil.copy2(path, backup)


@contextlib.contextmanager
def _kept_selection(view_layer):
    """The preview set-up selects the baked objects: put the file's selection back afterwards."""
    selected = [o.name for o in view_layer.objects if o.select_get()]
    active = view_layer.objects.active
    active_name = active.name if active is not None else None
    try:
        yield
    finally:
        for o in view_layer.objects:
            o.select_set(o.name in selected)
        view_layer.objects.active = view_layer.objects.get(active_name) if active_name else None


def extract_visible(view_layer):
    return extract.candidate_objects(view_layer)


def _setup_preview(context, names):
    """Run ``prt.setup_preview`` (it also projects the world lighting) on the baked objects
    as the selection."""
    objects = [bpy.data.objects[n] for n in names]
    vl = context.view_layer
    for o in vl.objects:
        o.select_set(o.name in names)
    vl.objects.active = objects[0]
    res = bpy.ops.prt.setup_preview()
    if "FINISHED" not in res:
        raise RuntimeError(f"prt.setup_preview returned {sorted(res)}")


RENDER_KEYS = ("engine", "filepath", "use_file_extension")
# image_settings properties to restore first: the others' valid values depend on them
IMAGE_KEYS_FIRST = ("media_type", "file_format", "color_mode", "color_depth")


def _rna_values(struct, first=()):
    """``[(name, value)]`` of ``struct``'s writable plain properties, ``first`` ones first."""
    out = []
    for prop in struct.bl_rna.properties:
        if prop.is_readonly or prop.type in {"POINTER", "COLLECTION"} or prop.identifier == "rna_type":
            continue
        val = getattr(struct, prop.identifier)
        if getattr(prop, "is_array", False) or (prop.type == "ENUM" and getattr(prop, "is_enum_flag", False)):
            val = set(val) if isinstance(val, set) else tuple(val)
        out.append((prop.identifier, val))
    order = {k: i for i, k in enumerate(first)}
    return sorted(out, key=lambda kv: order.get(kv[0], len(order)))


@contextlib.contextmanager
def temporary_render_settings(scene):
    """Restore ``scene.render``'s engine, output path and image format settings on exit: the
    ``--render`` preview renders with EEVEE to a PNG and must not leave the user's file set to
    EEVEE / PNG / the preview's path (the file is saved afterwards)."""
    r, ims = scene.render, scene.render.image_settings
    saved_r = [(k, getattr(r, k)) for k in RENDER_KEYS]
    saved_ims = _rna_values(ims, IMAGE_KEYS_FIRST)
    try:
        yield
    finally:
        failed = []
        for struct, saved in ((ims, saved_ims), (r, saved_r)):
            for key, val in saved:
                try:
                    if getattr(struct, key) != val:
                        setattr(struct, key, val)
                except (AttributeError, TypeError, ValueError):
                    failed.append(key)
        if failed:
            _info("warning: could not restore render setting(s): " + ", ".join(failed))


def _render(scene, png):
    """Render the scene camera with EEVEE to exactly ``png`` (no extension added), with
    temporary render settings."""
    if scene.camera is None:
        raise ValueError("the scene has no camera")
    items = {i.identifier for i in scene.render.bl_rna.properties["engine"].enum_items}
    engine = next((e for e in EEVEE_IDS if e in items), None)
    if engine is None:
        raise RuntimeError("EEVEE is not available in this Blender")
    with temporary_render_settings(scene):
        r, ims = scene.render, scene.render.image_settings
        r.engine = engine
        if hasattr(ims, "media_type"):  # 5.x: multilayer EXR / video would not take PNG
            ims.media_type = "IMAGE"
        ims.file_format = "PNG"
        r.filepath = png
        r.use_file_extension = False
        bpy.ops.render.render(write_still=True)
    if not os.path.isfile(png):
        raise RuntimeError(f"no image was written to {png}")


def register():
    if hasattr(bpy.utils, "register_cli_command"):
        _handles.append(bpy.utils.register_cli_command("prt_bake", cli_bake))


def unregister():
    while _handles:
        bpy.utils.unregister_cli_command(_handles.pop())
