"""The one signal guard of the add-on: :class:`SignalGuard` turns SIGINT (and SIGTERM, for the
command line) into a flag that the blocking drivers check between chunks, so an interrupted bake
stops cleanly and writes nothing. :meth:`addon.modal.StepsRunner.run_blocking` uses
:class:`SigintGuard` (Ctrl-C only); the ``prt_bake`` command (:mod:`addon.cli`) guards SIGINT
and SIGTERM for the whole run and calls :meth:`SignalGuard.check` between its steps."""
from __future__ import annotations

import signal
import threading


class Interrupted(Exception):
    """Raised by :meth:`SignalGuard.check` after a guarded signal arrived."""

    def __init__(self, signum):
        super().__init__(signum)
        self.signum = signum


class SignalGuard:
    """The guarded signals become a flag (``signum``: the first that arrived, else None) while
    inside the ``with`` block (main thread only; elsewhere a no-op); handlers are put back on exit."""

    def __init__(self, signals=(signal.SIGINT,)):
        self.signals = tuple(signals)
        self.signum = None
        self._prev = {}

    @property
    def interrupted(self) -> bool:
        return self.signum is not None

    def _handler(self, signum, frame):
        if self.signum is None:
            self.signum = signum

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            for sig in self.signals:
                try:
                    self._prev[sig] = signal.signal(sig, self._handler)
                except (ValueError, OSError):
                    pass
        return self

    def __exit__(self, *exc):
        for sig, prev in self._prev.items():
            signal.signal(sig, prev)
        self._prev.clear()
        return False

    def check(self):
        if self.signum is not None:
            raise Interrupted(self.signum)


def SigintGuard() -> SignalGuard:
    """Ctrl-C as a flag (the blocking bake driver)."""
    return SignalGuard((signal.SIGINT,))
