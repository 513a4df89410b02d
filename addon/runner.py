"""One bake runner, two drivers (the ``bl_pkg`` pattern).

:class:`BakeRunner` bakes one product (a :class:`addon.products.base.BlenderProduct`, given by
the caller: this module knows no product): it gathers the inputs (:mod:`.extract`), builds the
product's core job (``product.make_job``) from settings validated by the product's settings
dataclass, owns the job's ``steps()`` generator and, only after the whole bake succeeded, hands
the result to the product's writer (:func:`write_result`). It never touches Blender data before
:meth:`BakeRunner.finish`. Product runners subclass it (``addon/products/<kind>/runner.py``).

Drivers (:mod:`.modal`, the ``bl_pkg`` pattern):

- *modal* (UI): the operator calls :meth:`BakeRunner.advance` on every TIMER event with a
  ~100 ms budget; ESC → :meth:`BakeRunner.cancel` between chunks;
- *blocking* (background, CLI, ``INVOKE_DEFAULT`` in background, plain ``execute``):
  :meth:`BakeRunner.run_blocking` loops the same generator under a SIGINT guard and prints
  progress lines on stderr.
"""
from __future__ import annotations

import threading
import time

import bpy

from .. import ADDON_ID
from ..core import frames
from ..core import scene as core_scene
from ..core.jobs import Progress
from ..core.log import Log
from ..core.settings import validated
from . import extract, settings_props
from .modal import StepsRunner
from .storage import metadata


def scene_values(scene, product, **overrides) -> dict:
    """The settings ``scene.prt`` holds (core spelling), with keyword overrides (None = keep),
    not validated: the scene's Bounces field only applies in Interreflected mode (the panel
    greys it out otherwise), so it is passed only then."""
    s = settings_props.values(scene.prt, product.fields)
    given = {k: v for k, v in overrides.items() if v is not None}
    if given.get("mode", s["mode"]) != "interreflected":
        s.pop("bounces", None)
    s.update(given)
    return s


def settings_from_scene(scene, product, **overrides) -> dict:
    """Bake settings (core spelling) from ``scene.prt``, with keyword overrides (None = keep),
    normalised (:func:`scene_values`, then the product's ``validate()`` derives the rest: the
    one mode ↔ bounces rule) for what shows them (the command line's summary, the panels).
    Values that do not validate are returned as given, for :class:`BakeRunner` to report. A
    bake does not need this: :class:`BakeRunner` validates :func:`scene_values` itself, once.
    """
    s = scene_values(scene, product, **overrides)
    try:
        valid = product.settings_type(**s).validate()
    except (TypeError, ValueError):
        return {"bounces": None, **s}
    return {k: getattr(valid, k) for k in s} | {"bounces": valid.bounces, "mode": valid.mode}


def _workers() -> int:
    try:
        return int(bpy.context.preferences.addons[ADDON_ID].preferences.workers)
    except (KeyError, AttributeError):
        return 0


# Progress-bar shares of the set-up: extraction fills [0, EXTRACT_SHARE], the scene preparation
# and BVH build end at SETUP_SHARE, the core's passes fill the rest.
EXTRACT_SHARE, SETUP_SHARE = 0.03, 0.05


PREPARE_POLL_S = 0.05   # how often the "prepare" step looks up from its worker thread


def prepared_job(make, fraction: float = None):
    """Build a core job (``make()``: scene preparation, ray-tracer build) and its contact grid
    on a worker thread, yielding ``Progress(fraction, "prepare: <what it is doing now>")`` every
    :data:`PREPARE_POLL_S` while it runs; returns the job (``job = yield from ...``) or raises
    what the build raised.

    The set-up of a big scene is seconds of numpy and Embree work (a 640 k-vertex bake: 3.3 s);
    run inline it froze the UI and Esc / Ctrl-C waited for it. Here the driver keeps stepping:
    the status says which part runs (``core.scene.STAGES``), and a cancel closes this generator
    at once; the abandoned thread touches no Blender data, finishes on its own and its job is
    dropped."""
    fraction = EXTRACT_SHARE if fraction is None else fraction
    box = {}

    def run():
        try:
            job = make()
            sc = getattr(job, "scene", None)
            if sc is not None and getattr(sc, "engine", None) is not None and hasattr(sc, "prepare_contact"):
                sc.prepare_contact()          # else the first traced chunk builds it, blocking the driver
            box["job"] = job
        except BaseException as ex:  # noqa: BLE001 - handed to the driving thread
            box["error"] = ex
        finally:
            core_scene.STAGES.pop(threading.get_ident(), None)

    worker = threading.Thread(target=run, name="prt-prepare", daemon=True)
    worker.start()
    yield Progress(fraction, "prepare: preparing the scene", 0, 0.0)   # announced before any wait
    while worker.is_alive():
        worker.join(PREPARE_POLL_S)
        stage = core_scene.STAGES.get(worker.ident) or "preparing the scene"
        yield Progress(fraction, f"prepare: {stage}", 0, 0.0)
    if "error" in box:
        raise box["error"]
    return box["job"]
def extract_steps(view_layer, log, pairs, **gather_kw):
    """The one extraction loop of every runner (a generator; its return value is the extracted
    inputs): one object per step, with :class:`Progress` fractions in ``[0, EXTRACT_SHARE]``.
    ``gather_kw`` go to :func:`addon.extract.gather_steps`, which is closed on any exit."""
    gather = extract.gather_steps(view_layer, log=log, pairs=pairs, **gather_kw)
    try:
        while True:
            try:
                done, total, _ = next(gather)
            except StopIteration as stop:
                return stop.value
            yield Progress(EXTRACT_SHARE * done / max(total, 1), f"extract {done}/{total}", 0, 0.0)
    finally:
        gather.close()


def job_steps(job, end: float = 1.0, stop_before_done: bool = False):
    """A core job's :class:`Progress` steps with their fractions moved into
    ``[SETUP_SHARE, end]`` of the whole operation; ``stop_before_done``: end before the job's
    final "done" step (a further pass follows). The job's generator is closed on any exit."""
    inner = job.steps()
    try:
        for p in inner:
            if stop_before_done and p.stage == "done":
                break
            yield p._replace(fraction=SETUP_SHARE + (end - SETUP_SHARE) * p.fraction)
    finally:
        inner.close()


class _NotStarted:
    """``BakeRunner.bake`` while the scene is still being extracted: no core job, no result."""

    result = None
    timings: dict = {}

    def cancel(self):
        pass


class BakeRunner(StepsRunner):
    """One bake of ``product`` from scene to storage. Construction raises ``ValueError``
    on bad input (settings, named receivers).

    Subclasses add what follows the traced job (:meth:`_post_steps`) and what a finished bake
    writes (:meth:`finish`); a runner whose set-up differs altogether (the probe volume's)
    writes its own ``__init__`` from :meth:`_begin` and :meth:`_checked`."""

    def __init__(self, context, product, receivers=None, settings: dict | None = None, log=None):
        self._begin(context, log, product.kind, product.writer)
        self.product = product
        given = dict(settings) if settings is not None else scene_values(self.scene, product)
        # cheap checks (the one validate() of this bake) before the (possibly slow) extraction
        self._checked(given, product.fields,
                      lambda s: validated(product.settings_type(**{"workers": _workers(), **s})))
        # Only the cheap checks run here (roles, named receivers: ValueError as before). Reading
        # the meshes and building the BVH (seconds in big scenes) are the generator's first
        # steps, so both drivers show progress and can cancel from the first moment.
        self._pairs = extract.plan(self.view_layer, receivers)
        self.receivers = [o.name for o, r in self._pairs if r == "receiver"]
        self._steps = self._all_steps(self.core_settings)   # a generator: nothing runs before step()

    def _begin(self, context, log, kind: str, writer):
        """What every runner starts from: the clock, the log, the scene, what is baked
        (``kind``) and where it goes (``writer``), nothing extracted, baked or written yet."""
        self.t0 = time.perf_counter()
        self.log = log if log is not None else Log()
        self.scene = context.scene
        self.view_layer = context.view_layer
        self.kind, self.writer = kind, writer
        self.receivers, self.inputs, self.written = [], [], []
        self.bake = _NotStarted()  # the core job, once the scene is extracted
        self.progress = None
        self.done = False
        self.cancelled = False
        self.reused = False        # reuse_trace(): the rays of a previous run were reused

    def _checked(self, given: dict, fields, validate):
        """``given`` settings checked against the table ``fields`` (unknown names) and by
        ``validate(given) -> core settings``: sets :attr:`core_settings` and :attr:`settings`.

        This is the bake's one validation (``validate`` builds the core settings and passes them
        through :func:`core.settings.validated`): the validated :attr:`core_settings` go down to
        the core job as they are, whose constructor does not check them again."""
        names = {f.name for f in fields}
        unknown = sorted(set(given) - names)
        if unknown:
            raise ValueError(f"unknown {self.kind} setting(s): {', '.join(unknown)}")
        self.core_settings = validate(given)
        self.settings = {name: getattr(self.core_settings, name) for name in sorted(names)}

    def _all_steps(self, core_settings):
        """Extraction (one object per step), then scene preparation and BVH build (one step,
        announced first so the status says what is running), then the core's chunks. Fractions
        run over the whole: the set-up takes the first :data:`SETUP_SHARE`."""
        self.inputs = yield from extract_steps(self.view_layer, self.log, self._pairs,
                                               need_reflector_albedo=core_settings.mode == "interreflected")
        meshes = [i.mesh_input() for i in self.inputs]   # read here, on the driving thread
        self.bake = yield from prepared_job(lambda: self.make_job(meshes))
        end = 1.0 - self.post_share()
        # with a post-pass the job's "done" is not the end
        yield from job_steps(self.bake, end, stop_before_done=end < 1.0)
        yield from self._post_steps(end)

    def make_job(self, meshes):
        """The core job over the extracted ``meshes`` (the product's ``make_job``; called on
        :func:`prepared_job`'s worker thread: it must touch no Blender data)."""
        return self.product.make_job(meshes, self.core_settings, self.log)

    def post_share(self) -> float:
        """The progress share of what follows the traced job (0: nothing follows)."""
        return 0.0

    def _post_steps(self, end):
        """What follows the traced job (nothing here; e.g. the LDPRT fit)."""
        return iter(())

    # ---- a redo that reuses the rays
    def trace_key(self) -> tuple:
        """What the traced transfer depends on: the product, its settings, the objects and
        their roles, and each object's matrix and vertex count (cheap: no mesh is read)."""
        objs = []
        for obj, role in self._pairs:
            data = getattr(obj, "data", None)
            verts = len(data.vertices) if getattr(obj, "type", None) == "MESH" and data is not None else -1
            objs.append((obj.name, role, verts, tuple(round(v, 6) for row in obj.matrix_world for v in row)))
        return (self.kind, tuple(sorted((k, repr(v)) for k, v in self.settings.items()
                                                if k != "workers")), tuple(objs))

    def reuse_trace(self, prev) -> None:
        """Take the finished trace of ``prev`` (a runner with the same :meth:`trace_key`, e.g. the
        run an Adjust Last Operation redo repeats): only what follows it (the LDPRT fit) runs."""
        if not prev.done or prev.bake.result is None:
            raise ValueError("the previous bake did not complete")
        self.inputs = prev.inputs
        self.bake = prev.bake
        self.reused = True

        def steps():
            yield Progress(SETUP_SHARE, "reusing the previous bake's rays", 0, 0.0)
            yield from self._post_steps(SETUP_SHARE)
            if self.post_share() == 0.0:
                yield Progress(1.0, "done", 0, 0.0)

        self._steps.close()
        self._steps = steps()

    # ---- driving: step / advance / fraction / status_text from modal.StepsRunner
    def cancel(self):
        """Abandon the bake between chunks; nothing is written."""
        if self.done and self.written:
            return
        self.cancelled = True
        self.bake.cancel()
        self._steps.close()  # shuts the core's worker pool down

    # ---- results
    def finish(self):
        """Write every receiver's result (call once, after the bake completed)."""
        if not self.done or self.bake.result is None:
            raise RuntimeError("the bake has not completed")
        self.written = write_result(self.product, self.inputs, self.bake.result, self.settings, self.log)
        return self.written


# The last finished bake of this session, kept for an Adjust Last Operation redo with the same
# inputs (:meth:`BakeRunner.reuse_trace`); memory only, dropped on file loads, and not kept
# when its arrays are large.
_last: dict = {}
KEEP_LAST_BYTES = 512 << 20


def _result_bytes(r) -> int:
    arrays = getattr(getattr(r.bake, "result", None), "arrays", None) or {}
    return sum(getattr(a, "nbytes", 0) for target in arrays.values() for a in target.values()) + \
        sum(getattr(getattr(i, "positions", None), "nbytes", 0) * 4 for i in r.inputs)


def remember_finished(r):
    _last.clear()
    if r.done and r.bake.result is not None and _result_bytes(r) <= KEEP_LAST_BYTES:
        _last.update(key=r.trace_key(), runner=r)


def last_finished(key):
    """The remembered runner when its :meth:`BakeRunner.trace_key` is ``key``, else None."""
    return _last.get("runner") if _last.get("key") == key else None


def forget_finished():
    _last.clear()


def settings_problem(scene, product) -> str:
    """What the product's ``validate()`` says about the scene's settings ('' when they are
    fine); the panels show it under the fields."""
    try:
        product.settings_type(**scene_values(scene, product)).validate()
    except (TypeError, ValueError) as ex:
        return str(ex)
    return ""


# ---------------------------------------------------------------- writing a result
def write_result(product, inputs, result, settings: dict, log) -> list[str]:
    """Store each receiver's arrays (object space) + metadata with ``product``'s writer.
    Returns the object names written.

    Every object is checked before the first write (a vanished or edited object is skipped
    with a warning)."""
    plan = []
    writer = product.writer
    arrays = result.array(writer.array)
    for inp in inputs:
        if inp.role != "receiver":
            continue
        obj = bpy.data.objects.get(inp.name)
        if obj is None or obj.type != "MESH":
            log.warning(f"Object {inp.name!r} was removed during the bake; skipped")
            continue
        a = arrays.get(inp.name)
        if a is None:
            log.warning(f"No {writer.array} computed for {inp.name!r}")
            continue
        if a.shape[0] != inp.vertex_count:
            raise ValueError(f"{inp.name!r}: {writer.array} has {a.shape[0]} rows for "
                             f"{inp.vertex_count} vertices")
        if inp.store_on_mesh and len(obj.data.vertices) != inp.vertex_count:
            log.warning(f"Object {inp.name!r} changed during the bake; skipped (bake it again)")
            continue
        plan.append((obj, inp, a))
    written = []
    for obj, inp, a in plan:
        if writer.metadata(obj) is not None:
            reason = writer.stale_reason(obj, topology=inp.topology_hash)
            if reason:
                log.info(f"Object {obj.name!r}: the previous bake was stale ({reason}); replaced")
        R = frames.world_rotation(inp.matrix_world)
        local = product.core.to_object_space({writer.array: a}, R)[writer.array]
        writer.write(obj, inp, local, product.entry(inp, result, settings))
        written.append(obj.name)
    metadata.changed()
    return written
