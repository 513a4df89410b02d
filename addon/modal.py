"""One driver for every long-running operator (``bl_pkg``'s ``_ExtCmdMixIn`` pattern).

An operator class mixes in :class:`BakeModalMixin` and writes two methods:

- ``make_runner(self, context)``: build the runner (raise ``ValueError`` with a message for
  the user on bad input); a runner has ``advance(budget_s) -> bool`` (True when done),
  ``run_blocking() -> bool`` (False when cancelled), ``cancel()``, ``fraction``,
  ``status_text()`` and ``log`` (a :class:`core.log.Log`), like :class:`addon.runner.BakeRunner`;
- ``finish(self, context, runner)``: write the results and report; returns the operator's
  result set (``ValueError`` is reported as an error).

The mixin's :meth:`~BakeModalMixin.execute` chooses the driver: *modal* in the UI
(``not bpy.app.background and options.is_invoke`` with a window: a TIMER every
:data:`TIMER_STEP` s advances the runner for :data:`BUDGET` s, ESC cancels between chunks, a
progress bar in ``window_manager.prt_progress`` and the status bar) or *blocking* (background,
CLI, scripts: ``runner.run_blocking()`` under its SIGINT guard). Results are written only by
``finish`` after the whole job succeeded, in Object Mode. One job runs at a time
(:func:`active_runner`, checked by the operators' polls).
"""
from __future__ import annotations

import sys
import time

import bpy

from .signals import SigintGuard

TIMER_STEP = 0.1     # seconds between TIMER events
BUDGET = 0.1         # seconds of work per TIMER event
CANCELLED_MESSAGE = "PRT bake cancelled; nothing was changed"

# The one job running in this session (runtime only, never saved): guards against two at once.
_active = None


def active_runner():
    return _active


def _redraw(context):
    wm = context.window_manager
    for win in getattr(wm, "windows", ()):
        for area in win.screen.areas:
            if area.type in {"PROPERTIES", "VIEW_3D"}:
                area.tag_redraw()


class StepsRunner:
    """The stepping half of the runner interface, shared by every runner (step, advance,
    fraction, status_text, run_blocking): a runner sets ``self._steps`` (a generator of
    :class:`core.jobs.Progress`), ``progress``, ``done``, ``cancelled``, defines ``cancel()``
    and a :attr:`LABEL` for its messages."""

    LABEL = "PRT bake"

    def step(self):
        """Advance one chunk. Returns the Progress, or None when the job finished."""
        if self.done or self.cancelled:
            return None
        try:
            self.progress = next(self._steps)
        except StopIteration:
            self.done = True
            return None
        if self.progress.stage == "done":
            self.done = True
        return self.progress

    def advance(self, budget_s=0.1) -> bool:
        """Advance chunks for about ``budget_s`` seconds; True when the job is complete."""
        t_end = time.perf_counter() + budget_s
        while not (self.done or self.cancelled):
            self.step()
            if time.perf_counter() >= t_end:
                break
        return self.done

    @property
    def fraction(self) -> float:
        return 1.0 if self.done else (self.progress.fraction if self.progress else 0.0)

    def status_text(self) -> str:
        p = self.progress
        if p is None:
            return f"{self.LABEL}: starting"
        rate = f", {p.rays_per_s / 1e6:.2f} Mrays/s" if p.rays_per_s else ""
        return f"{self.LABEL} {100 * p.fraction:5.1f}% ({p.stage}{rate})"

    def run_blocking(self, stream=None, interval=1.0) -> bool:
        """Blocking driver: run to the end, printing the status every ``interval`` s. Returns
        False if cancelled (Ctrl-C, turned into a flag by :class:`.signals.SigintGuard`)."""
        stream = sys.stderr if stream is None else stream
        last = 0.0
        with SigintGuard() as guard:
            while not self.done:
                if guard.interrupted:
                    self.cancel()
                    print(f"{self.LABEL}: interrupted, nothing was written", file=stream, flush=True)
                    return False
                p = self.step()
                now = time.perf_counter()
                if p is not None and (now - last >= interval or self.done):
                    print(self.status_text(), file=stream, flush=True)
                    last = now
                if self.cancelled:
                    return False
        return True


def report_log(op, log):
    """Replay a :class:`core.log.Log` into an operator's reports (the one replay: every
    operator calls it, through ``operators.common.report_log``)."""
    for level, msg in log.messages():
        op.report({level}, msg)


class BakeModalMixin:
    """Modal (UI) and blocking drivers for an operator; see the module docstring."""

    # the methods a driver calls on the operator (tests drive them on a stand-in object)
    DRIVER_METHODS = ("modal", "cancel", "_finish", "_set_progress", "_end_modal",
                      "make_runner", "finish")

    def __init_subclass__(cls, **kw):
        super().__init_subclass__(**kw)
        for name in ("make_runner", "finish"):
            if getattr(cls, name, None) is getattr(BakeModalMixin, name):
                raise TypeError(f"{cls.__name__} must define {name}()")

    # ---- to write
    def make_runner(self, context):
        raise NotImplementedError

    def finish(self, context, runner):
        raise NotImplementedError

    # ---- execute: pick the driver
    def execute(self, context):
        try:
            self._runner = self.make_runner(context)
        except ValueError as ex:
            self.report({"ERROR"}, str(ex))
            return {"CANCELLED"}
        if not bpy.app.background and self.options.is_invoke and context.window is not None:
            return self._start_modal(context)
        try:
            ok = self._runner.run_blocking()
        except ValueError as ex:  # bad scene input found while running (e.g. during extraction)
            self.report({"ERROR"}, str(ex))
            return {"CANCELLED"}
        if not ok:
            self.report({"WARNING"}, CANCELLED_MESSAGE)
            return {"CANCELLED"}
        return self._finish(context)

    def _finish(self, context):
        if context.mode != "OBJECT":
            # Edit Mode would overwrite written attributes from its own copy of the mesh.
            self.report({"ERROR"}, "Left Object Mode during the PRT bake: nothing was written, bake again")
            return {"CANCELLED"}
        try:
            return self.finish(context, self._runner)
        except ValueError as ex:
            self.report({"ERROR"}, str(ex))
            return {"CANCELLED"}

    # ---- modal driver
    def _start_modal(self, context):
        global _active
        wm = context.window_manager
        _active = self._runner
        self._timer = wm.event_timer_add(TIMER_STEP, window=context.window)
        wm.modal_handler_add(self)
        wm.progress_begin(0, 100)
        self._set_progress(context, 0.0, "PRT bake: starting (Esc to cancel)")
        return {"RUNNING_MODAL"}

    def _set_progress(self, context, fraction, text):
        wm = context.window_manager
        prog = wm.prt_progress
        prog.running = True
        prog.fraction = fraction
        prog.text = text
        wm.progress_update(int(100 * fraction))
        if context.workspace is not None:
            context.workspace.status_text_set(text)
        _redraw(context)

    def _end_modal(self, context):
        global _active
        wm = context.window_manager
        if getattr(self, "_timer", None) is not None:
            wm.event_timer_remove(self._timer)
            self._timer = None
        wm.progress_end()
        prog = wm.prt_progress
        prog.running = False
        prog.fraction = 0.0
        prog.text = ""
        if context.workspace is not None:
            context.workspace.status_text_set(None)
        if _active is self._runner:
            _active = None
        _redraw(context)

    def modal(self, context, event):
        r = self._runner
        if event.type == "ESC" and event.value == "PRESS":
            r.cancel()
            self._end_modal(context)
            self.report({"WARNING"}, CANCELLED_MESSAGE)
            return {"CANCELLED"}
        if event.type != "TIMER" or event.timer != self._timer:  # RNA wrappers: compare, not `is`
            return {"PASS_THROUGH"}
        try:
            finished = r.advance(BUDGET)
        except Exception as ex:  # noqa: BLE001 - always release the timer and the job guard
            r.cancel()
            self._end_modal(context)
            msg = str(ex) if isinstance(ex, ValueError) else f"PRT bake failed: {type(ex).__name__}: {ex}"
            self.report({"ERROR"}, msg)
            return {"CANCELLED"}
        if not finished:
            self._set_progress(context, r.fraction, r.status_text() + " — Esc to cancel")
            return {"RUNNING_MODAL"}
        self._end_modal(context)
        return self._finish(context)

    def cancel(self, context):
        # Blender cancels modal operators e.g. when a file is loaded or the window closes.
        r = getattr(self, "_runner", None)
        if r is not None:
            r.cancel()
        self._end_modal(context)
