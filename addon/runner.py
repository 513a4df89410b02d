"""One bake runner, two drivers (the ``bl_pkg`` pattern).

:class:`BakeRunner` gathers the inputs (:mod:`.extract`), builds the product's core job
(``core.transfer.TransferBake`` for ``sh_transfer``, through :mod:`.products`) from settings
validated by the product's settings dataclass, owns the job's ``steps()`` generator and, only
after the whole bake succeeded, hands the result to the product's writer
(:func:`addon.products.write_result`). It never touches Blender data before
:meth:`BakeRunner.finish`.

Drivers (:mod:`.modal`, the ``bl_pkg`` pattern):

- *modal* (UI): the operator calls :meth:`BakeRunner.advance` on every TIMER event with a
  ~100 ms budget; ESC → :meth:`BakeRunner.cancel` between chunks;
- *blocking* (background, CLI, ``INVOKE_DEFAULT`` in background, plain ``execute``):
  :meth:`BakeRunner.run_blocking` loops the same generator under a SIGINT guard and prints
  progress lines on stderr.
"""
from __future__ import annotations

import signal
import threading
import time

import bpy

from ..core.jobs import Progress
from . import extract, products, settings_props
from .modal import StepsRunner

def settings_from_scene(scene, kind: str = products.DEFAULT_KIND, **overrides) -> dict:
    """Bake settings (core spelling) from ``scene.prt``, with keyword overrides (None = keep).

    The scene's Bounces field only applies in Interreflected mode (the panel greys it out
    otherwise), so it is passed only then; the product's ``validate()`` derives the rest (the
    one mode ↔ bounces rule). Values that do not validate are returned as given, for
    :class:`BakeRunner` to report.
    """
    fields = products.get(kind).core.FIELDS
    s = settings_props.values(scene.prt, fields)
    given = {k: v for k, v in overrides.items() if v is not None}
    if given.get("mode", s["mode"]) != "interreflected":
        s.pop("bounces", None)
    s.update(given)
    try:
        valid = products.get(kind).settings_type(**s).validate()
    except (TypeError, ValueError):
        return {"bounces": None, **s}
    return {k: getattr(valid, k) for k in s} | {"bounces": valid.bounces, "mode": valid.mode}


def _workers() -> int:
    try:
        from .. import ADDON_ID

        return int(bpy.context.preferences.addons[ADDON_ID].preferences.workers)
    except (KeyError, AttributeError):
        return 0


# Progress-bar shares of the set-up: extraction fills [0, EXTRACT_SHARE], the scene preparation
# and BVH build end at SETUP_SHARE, the core's passes fill the rest.
EXTRACT_SHARE, SETUP_SHARE = 0.03, 0.05
LDPRT_SHARE = 0.05   # the LDPRT fit after the transfer (when asked for) fills the last 5 %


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
    from ..core import scene as core_scene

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
    """One bake of product ``kind`` from scene to storage. Construction raises ``ValueError``
    on bad input (settings, named receivers)."""

    def __init__(self, context, receivers=None, settings: dict | None = None, log=None,
                 kind: str = products.DEFAULT_KIND, ldprt_lobes: int = 0):
        from ..core.log import Log

        self.t0 = time.perf_counter()
        self.log = log if log is not None else Log()
        self.scene = context.scene
        self.view_layer = context.view_layer
        self.product = products.get(kind)
        given = dict(settings) if settings is not None else settings_from_scene(self.scene, kind)
        fields = {f.name for f in self.product.core.FIELDS}
        unknown = sorted(set(given) - fields)
        if unknown:
            raise ValueError(f"unknown {kind} setting(s): {', '.join(unknown)}")
        # cheap checks (the one validate()) before the (possibly slow) extraction
        core_settings = self.product.settings_type(**{"workers": _workers(), **given}).validate()
        self.settings = {name: getattr(core_settings, name) for name in sorted(fields)}
        # LDPRT lobes fitted to the fresh transfer before anything is written (0 = off)
        self.ldprt_settings = None
        self.fit_job = None
        if ldprt_lobes:
            from . import ldprt

            self.ldprt_settings = ldprt.check_lobes(ldprt_lobes)
            if int(self.settings.get("order", 0)) < 2:
                raise ValueError(f"LDPRT needs a transfer of order >= 2 (order {self.settings.get('order')} "
                                 "has no direction to fit a lobe axis to): bake order 2 or more")
        # Only the cheap checks run here (roles, named receivers: ValueError as before). Reading
        # the meshes and building the BVH (seconds in big scenes) are the generator's first
        # steps, so both drivers show progress and can cancel from the first moment.
        self._pairs = extract.plan(self.view_layer, receivers)
        self.receivers = [o.name for o, r in self._pairs if r == "receiver"]
        self.inputs = []
        self.bake = _NotStarted()  # the core job, once the scene is extracted
        self._steps = self._all_steps(core_settings)
        self.progress = None
        self.done = False
        self.cancelled = False
        self.written = []
        self.reused = False        # reuse_trace(): the rays of a previous run were reused

    def _all_steps(self, core_settings):
        """Extraction (one object per step), then scene preparation and BVH build (one step,
        announced first so the status says what is running), then the core's chunks. Fractions
        run over the whole: the set-up takes the first :data:`SETUP_SHARE`."""
        gather = extract.gather_steps(self.view_layer, log=self.log, pairs=self._pairs,
                                      need_reflector_albedo=core_settings.mode == "interreflected")
        try:
            while True:
                try:
                    done, total, _ = next(gather)
                except StopIteration as stop:
                    self.inputs = stop.value
                    break
                yield Progress(EXTRACT_SHARE * done / max(total, 1), f"extract {done}/{total}", 0, 0.0)
        finally:
            gather.close()
        meshes = [i.mesh_input() for i in self.inputs]
        self.bake = yield from prepared_job(lambda: self.product.make_job(meshes, core_settings, self.log))
        end = 1.0 - (LDPRT_SHARE if self.ldprt_settings is not None else 0.0)
        # with LDPRT the fit follows: the transfer's "done" is not the end
        yield from job_steps(self.bake, end, stop_before_done=self.ldprt_settings is not None)
        yield from self._post_steps(end)

    def _post_steps(self, end):
        """What follows the traced transfer: the LDPRT fit (when asked for)."""
        if self.ldprt_settings is None or self.bake.result is None:
            return
        from . import ldprt

        self.ldprt_fits = ldprt.bake_fit_inputs(self.inputs, self.bake.result)
        self.fit_job, fit = ldprt.fit_steps(self.ldprt_fits, self.ldprt_settings)
        try:
            for p in fit:
                stage = "done" if p.stage == "done" else "ldprt fit"
                yield p._replace(fraction=end + (1.0 - end) * p.fraction, stage=stage, rays_per_s=0.0)
        finally:
            fit.close()

    # ---- a redo that reuses the rays
    def trace_key(self) -> tuple:
        """What the traced transfer depends on: the product, its settings, the objects and
        their roles, and each object's matrix and vertex count (cheap: no mesh is read)."""
        objs = []
        for obj, role in self._pairs:
            data = getattr(obj, "data", None)
            verts = len(data.vertices) if getattr(obj, "type", None) == "MESH" and data is not None else -1
            objs.append((obj.name, role, verts, tuple(round(v, 6) for row in obj.matrix_world for v in row)))
        return (self.product.kind, tuple(sorted((k, repr(v)) for k, v in self.settings.items()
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
            if self.ldprt_settings is None:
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
        if self.fit_job is not None:
            self.fit_job.cancel()
        self._steps.close()  # shuts the core's worker pool down

    # ---- results
    def finish(self):
        """Write every receiver's result (call once, after the bake completed)."""
        if not self.done or self.bake.result is None:
            raise RuntimeError("the bake has not completed")
        if self.ldprt_settings is None:
            self.written = products.write_result(self.product, self.inputs, self.bake.result, self.settings, self.log)
            self._drop_outdated_ldprt()
            return self.written
        from . import ldprt

        if self.fit_job is None or self.fit_job.result is None:
            raise RuntimeError("the LDPRT fit has not completed")
        # UV maps and tangent frames first: a failure there writes nothing at all
        prepared = ldprt.prepare(self.ldprt_fits, self.log)
        self.written = products.write_result(self.product, self.inputs, self.bake.result, self.settings, self.log)
        ldprt.commit([p for p in prepared if p.obj.name in self.written], self.fit_job.result,
                     self.ldprt_settings, self.log)
        return self.written


    def _drop_outdated_ldprt(self):
        """A transfer baked again without LDPRT: the objects' old lobes fit the previous
        transfer, so they go (the preview falls back to the transfer)."""
        if self.product.kind != "sh_transfer":
            return
        ldprt = products.PRODUCTS.get("ldprt")
        for name in self.written:
            obj = bpy.data.objects.get(name)
            if obj is not None and ldprt is not None and ldprt.writer.metadata(obj) is not None:
                ldprt.writer.clear(obj)
                self.log.info(f"{name}: its LDPRT lobes were fitted to the previous transfer and were "
                              "removed (Fit LDPRT Lobes fits the new one)")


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


class SigintGuard:
    """Turn Ctrl-C into a flag checked between chunks (main thread only; else a no-op)."""

    def __init__(self):
        self.interrupted = False
        self._prev = None

    def _handler(self, signum, frame):
        self.interrupted = True

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            try:
                self._prev = signal.signal(signal.SIGINT, self._handler)
            except (ValueError, OSError):
                self._prev = None
        return self

    def __exit__(self, *exc):
        if self._prev is not None:
            signal.signal(signal.SIGINT, self._prev)
        return False


def settings_problem(scene, kind: str = products.DEFAULT_KIND) -> str:
    """What the product's ``validate()`` says about the scene's settings ('' when they are
    fine); the panels show it under the fields."""
    try:
        products.get(kind).settings_type(**settings_from_scene(scene, kind)).validate()
    except (TypeError, ValueError) as ex:
        return str(ex)
    return ""
