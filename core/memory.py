"""Estimate before allocating: refuse a bake that cannot fit, with the estimate.

Every product job says how many bytes its largest arrays will take
(:meth:`core.jobs.ChunkedJob.estimate_bytes`); the job checks it (:func:`check`) in its
constructor before the expensive set-up, and the job loop checks it again before any pass, so
``core.cli``, ``scripts/prt-bake`` and the Blender operators meet the same refusal, raised as
:class:`MemoryRefused` (a ``ValueError``: the CLI exits 2 with its one line, operators report
it). The estimates count the arrays that grow with the request (transfer per point and
coefficient, hit records per ray, image and matrix sizes), not Python's or Embree's overhead.

``PRT_BAKER_MEMORY_BYTES`` in the environment overrides the memory available (tests, or a
pipeline that shares a machine and wants a budget).
"""
from __future__ import annotations

import os
import sys

ENV_LIMIT = "PRT_BAKER_MEMORY_BYTES"
# Refuse above this share of the available memory: the estimate leaves out interpreter,
# scene and tracer overhead, and the machine runs other things.
USABLE_FRACTION = 0.9


class MemoryRefused(ValueError):
    """A request whose estimated memory exceeds what the machine has."""

    def __init__(self, message: str, need: int, available: int):
        super().__init__(message)
        self.need = need
        self.available = available


def gib(n: float) -> str:
    return f"{n / 2**30:.1f} GiB"


def _meminfo() -> dict:
    out = {}
    try:
        with open("/proc/meminfo") as fh:
            for line in fh:
                k, _, v = line.partition(":")
                parts = v.split()
                if parts and parts[0].isdigit():
                    out[k] = int(parts[0]) * 1024
    except OSError:
        pass
    return out


def _cgroup_limit() -> int | None:
    for path in ("/sys/fs/cgroup/memory.max", "/sys/fs/cgroup/memory/memory.limit_in_bytes"):
        try:
            with open(path) as fh:
                text = fh.read().strip()
        except OSError:
            continue
        if text.isdigit() and int(text) < 1 << 60:
            return int(text)
    return None


def _windows_memory():
    import ctypes

    class MemStatus(ctypes.Structure):
        _fields_ = [("dwLength", ctypes.c_ulong), ("dwMemoryLoad", ctypes.c_ulong),
                    ("ullTotalPhys", ctypes.c_ulonglong), ("ullAvailPhys", ctypes.c_ulonglong),
                    ("ullTotalPageFile", ctypes.c_ulonglong), ("ullAvailPageFile", ctypes.c_ulonglong),
                    ("ullTotalVirtual", ctypes.c_ulonglong), ("ullAvailVirtual", ctypes.c_ulonglong),
                    ("ullAvailExtendedVirtual", ctypes.c_ulonglong)]

    st = MemStatus()
    st.dwLength = ctypes.sizeof(MemStatus)
    ctypes.windll.kernel32.GlobalMemoryStatusEx(ctypes.byref(st))  # type: ignore[attr-defined]
    return int(st.ullAvailPhys), int(st.ullTotalPhys)


def machine_memory() -> tuple[int, int]:
    """``(available, total)`` bytes of memory for this process (``ENV_LIMIT`` overrides both)."""
    env = os.environ.get(ENV_LIMIT)
    if env:
        try:
            v = int(float(env))
            return v, v
        except ValueError:
            pass
    if sys.platform == "win32":
        try:
            return _windows_memory()
        except Exception:  # pragma: no cover - no ctypes/windll: fall through
            pass
    info = _meminfo()
    total = info.get("MemTotal")
    if total is None:
        try:
            total = os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
        except (ValueError, OSError, AttributeError):
            total = 0
    avail = info.get("MemAvailable", total)
    cg = _cgroup_limit()
    if cg is not None:
        total, avail = min(total, cg), min(avail, cg)
    return int(avail), int(total)


def check(need: int | None, what: str, hint: str = ""):
    """``MemoryRefused`` when ``need`` bytes (``None``: not estimated) exceed the usable
    memory: ``"<what> needs about X GiB, but this machine has Y GiB (Z GiB available)<; hint>"``."""
    if not need:
        return
    avail, total = machine_memory()
    if avail <= 0:  # unknown: do not refuse on a guess
        return
    if need > USABLE_FRACTION * avail:
        msg = (f"{what} needs about {gib(need)} of memory, but this machine has {gib(total)} "
               f"({gib(avail)} available)")
        raise MemoryRefused(msg + (f"; {hint}" if hint else ""), int(need), int(avail))
