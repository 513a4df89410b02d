"""What every ``core.cli`` subcommand shares: mesh reading, option parsing, progress, output
checks and the one signal guard. Subcommand modules (:mod:`core.cli`, :mod:`core.texel_cli`)
import from here and never from each other, so there is no import cycle.

Exit codes of the core CLI: 0 done, 2 bad input or a refused request (one line on stderr,
``prt: error: …``, naming the file or option and what would be right), 130 interrupted
(SIGINT), 143 terminated (SIGTERM). An interrupted or failed write leaves the previous output
file as it was (:mod:`core.fileio`).
"""
from __future__ import annotations

import argparse
import contextlib
import math
import pathlib
import re
import signal
import sys
import threading
import time

import numpy as np

EXIT_BAD_INPUT = 2
EXIT_INTERRUPTED = 130  # 128 + SIGINT
EXIT_TERMINATED = 143  # 128 + SIGTERM


def stderr(msg: str):
    print(msg, file=sys.stderr, flush=True)


# -- parsing ---------------------------------------------------------------------------------
class Parser(argparse.ArgumentParser):
    """argparse with the project's error form: one line ``prt: error: …`` and exit 2 (argparse
    prints the whole usage first, which buries the reason)."""

    def error(self, message):
        self.exit(EXIT_BAD_INPUT, f"prt: error: {self.prog.split()[-1]}: {message} (see --help)\n")


_NEGATIVE = re.compile(r"-(\d|\.\d)")


def join_negative_values(argv: list[str]) -> list[str]:
    """``--opt -3,3,3`` → ``--opt=-3,3,3`` for every long option followed by a value that starts
    like a negative number: argparse takes ``-3,3,3`` (or ``-1e3``) for an unknown option."""
    out, i = [], 0
    while i < len(argv):
        a = argv[i]
        if a.startswith("--") and "=" not in a and len(a) > 2 and i + 1 < len(argv) and _NEGATIVE.match(argv[i + 1]):
            out.append(f"{a}={argv[i + 1]}")
            i += 2
            continue
        out.append(a)
        i += 1
    return out


def finite_float(option: str):
    """argparse type: a finite number (``inf``/``nan`` refused with the option's name)."""

    def parse(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{option} takes a number, got {text!r}") from None
        if not math.isfinite(v):
            raise argparse.ArgumentTypeError(f"{option} must be a finite number, got {text!r}")
        return v

    return parse


def parse_albedo(text: str, option: str = "--albedo"):
    """``R,G,B`` or one value, each in [0, 1] → a list of three floats (``ValueError`` naming
    the option otherwise)."""
    parts = [p.strip() for p in str(text).split(",")]
    try:
        vals = [float(p) for p in parts]
    except ValueError:
        raise ValueError(f"{option} takes R,G,B or one value in [0, 1], e.g. 0.8 or 0.8,0.5,0.2; got {text!r}") from None
    if len(vals) == 1:
        vals *= 3
    if len(vals) != 3:
        raise ValueError(f"{option} takes R,G,B or one value in [0, 1], got {len(vals)} values in {text!r}")
    if not all(math.isfinite(v) and 0.0 <= v <= 1.0 for v in vals):
        raise ValueError(f"{option} values must lie in [0, 1] (a surface reflects at most what it receives), got {text!r}")
    return vals


# -- meshes ----------------------------------------------------------------------------------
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


def unique(names):
    """Names made unique in order: a repeated ``n`` becomes ``n.1``, ``n.2``, …"""
    seen = {}
    res = []
    for n in names:
        k = seen.get(n, 0)
        seen[n] = k + 1
        res.append(n if k == 0 else f"{n}.{k}")
    return res


# -- progress --------------------------------------------------------------------------------
class ProgressPrinter:
    """``jobs.Progress`` → a ``prt: 42.0% trace 5.1 Mrays/s`` line at most every ``every_s``."""

    def __init__(self, every_s: float = 0.5):
        self.every = every_s
        self.last = 0.0

    def __call__(self, p):
        now = time.perf_counter()
        if now - self.last >= self.every or p.stage == "done":
            self.last = now
            stderr(f"prt: {100.0 * p.fraction:5.1f}% {p.stage} {p.rays_per_s / 1e6:.2f} Mrays/s")


# -- signals ---------------------------------------------------------------------------------
class Interrupted(BaseException):
    """Raised in the main thread by :class:`SignalGuard` on SIGINT/SIGTERM (a BaseException, so
    no ``except Exception`` swallows it; atomic writes it passes through leave the old file)."""

    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum

    @property
    def exit_code(self) -> int:
        return EXIT_INTERRUPTED if self.signum == signal.SIGINT else EXIT_TERMINATED


class SignalGuard(contextlib.AbstractContextManager):
    """The core CLI's one signal guard: SIGINT and SIGTERM raise :class:`Interrupted` in the
    main thread (the job loop's ``finally`` then winds the worker pool down; an atomic write
    in progress removes its temporary file). Handlers are restored on exit; a no-op off the
    main thread (signals can only be caught there)."""

    def __init__(self):
        self._prev = {}

    def _handler(self, signum, frame):
        raise Interrupted(signum)

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._prev[sig] = signal.signal(sig, self._handler)
        return self

    def __exit__(self, *exc):
        for sig, prev in self._prev.items():
            signal.signal(sig, prev)
        self._prev.clear()
        return False
