"""The one chunked job loop every bake product runs on.

A product job (a subclass of :class:`ChunkedJob`) describes its work as a sequence of
:class:`Pass` es: each pass is a list of chunk items, a function that works one chunk (run on
the worker pool, so it must not touch shared state), and a ``reduce`` that stores a chunk's
output (run on the driving thread, in chunk order). Later passes may be built from earlier
passes' results (``passes()`` is a generator). The loop owns everything else:

- the worker pool (threads: Embree and numpy release the GIL; measured 1.6× faster than
  processes here), at most ``workers + 1`` chunks in flight (bounded memory);
- ordered results (with exact or fixed-order sums in the products, docs/conventions.md), so a
  bake is bit-identical whatever the thread count or chunking;
- progress (:class:`Progress` after every chunk), cancel (:meth:`ChunkedJob.cancel`, or closing
  the :meth:`ChunkedJob.steps` generator) with nothing kept, timings per pass;
- BLAS capped at one thread while it runs (:mod:`core.threads`).

Drivers: :meth:`ChunkedJob.steps` (a generator the Blender modal operator advances a few chunks
per timer tick) and :func:`run` (blocking, with a progress callback). :func:`core.cluster.run`
drives the same loop with the chunks on a Dask cluster; for that a pass's ``work`` is written
as a pure function of the job's state and the chunk (``docs/cluster.md``): a bound method of
the job, or a module-level function, optionally wrapped in ``functools.partial`` whose
arguments are the round's data (a previous bounce); output parts only later passes read are
wrapped in :class:`Held`.
"""
from __future__ import annotations

import abc
import concurrent.futures as cf
import dataclasses
import os
import time
from typing import Any, Callable, Iterator, NamedTuple, Sequence

from . import memory, threads


class Progress(NamedTuple):
    fraction: float  # 0..1 over the whole job
    stage: str  # the pass's stage name ("trace", "bounce k/B", ...), "done" at the end
    rays_done: int
    rays_per_s: float


@dataclasses.dataclass
class Pass:
    """One pass over chunks.

    stage : name shown in progress. items : the chunks. work : ``(item) -> chunk fn's output``
    (pool thread). reduce : ``(item, output) -> None`` (driving thread, chunk order).
    cost : ``(item) -> float`` work units of an item (for the progress fraction).
    rays : ``(item) -> int`` rays traced by an item (for rays/s; 0 for passes without rays).
    parallel : run on the pool (False for cheap passes).
    """

    stage: str
    items: Sequence
    work: Callable[[Any], Any]
    reduce: Callable[[Any, Any], None]
    cost: Callable[[Any], float] = lambda item: 1.0
    rays: Callable[[Any], int] = lambda item: 0
    parallel: bool = True


class Held:
    """Part of a chunk's output that later passes read but the driving thread does not (hit
    records). Here a plain box (``value``; ``info``: the small part the driver does read); a
    cluster run (:mod:`core.cluster`) leaves ``value`` in the memory of the worker that made it
    and recomputes it from the chunk's inputs if that worker dies."""

    __slots__ = ("value", "info")

    def __init__(self, value, info=None):
        self.value = value
        self.info = info


class Cancelled(Exception):
    """Raised by :func:`run` when the job was cancelled."""


class ChunkedJob(abc.ABC):
    """Base of every product job. Subclasses implement :meth:`passes`, :meth:`total_cost`
    and :meth:`finish` (abstract: a job missing one cannot be created); they set
    ``self.workers`` (0 = all cores)."""

    workers: int = 0
    result = None
    # Attributes a cluster run does not ship to the workers (driver-side state, or what
    # worker_setup() rebuilds there): see __getstate__.
    local_only: tuple = ("log",)

    def __init__(self):
        self._cancelled = False
        self.timings: dict[str, float] = {}

    # -- to implement --------------------------------------------------------------------
    @abc.abstractmethod
    def passes(self) -> Iterator[Pass]:
        """The job's passes, in order (a generator: later passes may use earlier results)."""

    @abc.abstractmethod
    def total_cost(self) -> float:
        """Sum of ``cost(item)`` over every pass (known up front, for the progress bar)."""

    @abc.abstractmethod
    def finish(self, rays: int):
        """Build and return the product's result once every pass has run."""

    # -- memory (estimate before allocating, core/memory.py) ----------------------------
    def estimate_bytes(self) -> int | None:
        """Bytes of the arrays this job will hold at its peak (``None``: not estimated).
        Checked against the machine before any pass (:meth:`check_memory`); products whose
        constructors already allocate call :meth:`check_memory` there first."""
        return None

    def memory_request(self) -> tuple[str, str]:
        """``(what, hint)`` for the refusal message: what is being baked and what to lower."""
        return type(self).__name__, "lower the resolution, order or samples"

    def check_memory(self):
        """:class:`core.memory.MemoryRefused` (a ``ValueError``) when the estimate does not fit."""
        what, hint = self.memory_request()
        memory.check(self.estimate_bytes(), what, hint)
    # -- cluster workers (core.cluster) --------------------------------------------------
    def __getstate__(self):
        """What a cluster run ships to its workers: the job's state less :attr:`local_only`."""
        names = set(self.local_only) | set(ChunkedJob.local_only)
        return {k: v for k, v in self.__dict__.items() if k not in names}

    def worker_setup(self):
        """Rebuild on a cluster worker what was not shipped (a ray engine); called once per
        worker process before the first chunk there."""

    # -- driving -------------------------------------------------------------------------
    def cancel(self):
        """Stop at the next chunk boundary; :attr:`result` stays ``None``."""
        self._cancelled = True

    @property
    def cancelled(self) -> bool:
        return self._cancelled

    def steps(self, mapper=None) -> Iterator[Progress]:
        """Run the job; yields :class:`Progress` after each chunk. Closing the generator early
        (or :meth:`cancel`) abandons the job without a result. ``mapper(pass, local_outputs)``
        may replace how a pass's chunks are worked (a generator of outputs in chunk order;
        :mod:`core.cluster`); ``local_outputs(pass)`` is this loop's own way."""
        with threads.single_threaded_blas():
            yield from self._loop(mapper)

    def _loop(self, mapper=None) -> Iterator[Progress]:
        self.check_memory()  # before any work: the same refusal for every driver
        workers = self.workers or cpu_count()
        total = max(float(self.total_cost()), 1e-12)
        pool = cf.ThreadPoolExecutor(max_workers=workers) if workers > 1 else None

        def local_outputs(ps):
            if pool is not None and ps.parallel and len(ps.items) > 1:
                return _ordered_map(pool, ps.work, ps.items, workers + 1)
            return (ps.work(x) for x in ps.items)
        done = 0.0
        rays = 0
        t0 = time.perf_counter()
        t_rays = 0.0  # time spent in passes that trace rays (rays/s is over those)
        outputs = None
        try:
            for ps in self.passes():
                t_pass = time.perf_counter()
                outputs = local_outputs(ps) if mapper is None else mapper(ps, local_outputs)
                traced = 0
                for item, out in zip(ps.items, outputs):
                    if self._cancelled:
                        return
                    ps.reduce(item, out)
                    done += ps.cost(item)
                    traced += ps.rays(item)
                    rate_t = t_rays + (time.perf_counter() - t_pass if traced else 0.0)
                    yield Progress(min(1.0, done / total), ps.stage, rays + traced,
                                   (rays + traced) / max(rate_t, 1e-9) if rays + traced else 0.0)
                if self._cancelled:
                    return
                dt = time.perf_counter() - t_pass
                if traced:
                    t_rays += dt
                rays += traced
                key = ps.stage.split(" ")[0] + "_s"
                self.timings[key] = self.timings.get(key, 0.0) + dt
        finally:
            if outputs is not None:
                outputs.close()  # stop a mapper's work (cancel, error, closed generator)
            if pool is not None:
                pool.shutdown(wait=True, cancel_futures=True)
        self.timings["loop_s"] = time.perf_counter() - t0
        self.result = self.finish(rays)
        yield Progress(1.0, "done", rays, rays / max(t_rays, 1e-9) if rays else 0.0)


def cpu_count() -> int:
    """Threads a job with ``workers = 0`` runs on: every core."""
    return os.cpu_count() or 1


def tapered_ranges(count: int, per_chunk: int, workers: int, taper: int = 4) -> list:
    """``[(start, stop), ...]`` cutting ``count`` items into chunks of ``per_chunk``, except
    the last ``2 · workers`` chunks' worth, which are cut ``taper`` times finer: the pool's
    threads then run out of work together instead of one idling through the other's last
    full chunk (guided scheduling; results never depend on the chunking)."""
    per_chunk = max(1, int(per_chunk))
    tail = min(count, 2 * max(1, workers) * per_chunk) if count > 2 * per_chunk else 0
    head = count - tail
    out = [(a, min(head, a + per_chunk)) for a in range(0, head, per_chunk)]
    fine = max(1, per_chunk // taper)
    out += [(a, min(count, a + fine)) for a in range(head, count, fine)]
    return out


def _ordered_map(pool, fn, items, depth):
    """Like ``pool.map`` but keeps at most ``depth`` tasks in flight (bounded memory) and
    yields in order, so the consumer can stop at any point."""
    futures = []
    it = iter(items)
    for item in it:
        futures.append(pool.submit(fn, item))
        if len(futures) >= depth:
            break
    while futures:
        fut = futures.pop(0)
        res = fut.result()
        nxt = next(it, _END)
        if nxt is not _END:
            futures.append(pool.submit(fn, nxt))
        yield res


_END = object()


def run(job: ChunkedJob, progress: Callable[[Progress], None] | None = None):
    """Blocking driver: run ``job`` to the end and return its result (``Cancelled`` if it was)."""
    for pr in job.steps():
        if progress is not None:
            progress(pr)
    if job.result is None:
        raise Cancelled("the job was cancelled")
    return job.result
