"""Core bakes on a Dask cluster: :func:`run` drives a :class:`core.jobs.ChunkedJob` with its
chunks as Dask tasks (``docs/cluster.md``).

The job loop stays :meth:`ChunkedJob.steps` (same passes, same chunks, same ordered reduce on
this machine); only how a pass's chunks are worked changes (:class:`_Mapper`):

- **State once.** A pass whose ``work`` is a bound method of a job ships that job's state
  (:meth:`ChunkedJob.__getstate__`: the prepared scene's arrays and the job's tables, no Embree
  scene) to every worker once, with ``client.scatter(broadcast=True)``; each worker calls
  :meth:`ChunkedJob.worker_setup` once (rebuilds the ray engine from the arrays) and keeps it
  for every later chunk of the job. The arguments of a ``functools.partial`` ``work`` (a
  bounce's source transfer, a volume's probe offsets) are the round's data: broadcast once per
  pass.
- **Held data stays put.** An output part wrapped in :class:`core.jobs.Held` (hit records)
  stays in the memory of the worker that made it (the task's own Dask future); only its
  ``info`` travels. A later pass whose item names it runs where it is. If that worker dies,
  Dask recomputes the lost task from its inputs (lineage), which gives the same bytes: the
  chunk work is a pure function of (state, round data, chunk).
- **Lost for good, made again.** Scattered data has no lineage, and Dask's active memory
  manager drops broadcast copies down to one: when the last copy of the state or of a round's
  data dies with its worker, Dask forgets it and cancels every task built on it. Each group of
  chunks keeps its recipe (:class:`_Made`); a group whose result is cancelled has its lost
  scattered data sent again from this machine and is resubmitted, with the groups whose held
  hit records it reads if those were lost too (:meth:`_Mapper._result`, at most
  :data:`RETRIES` times, then one :class:`ClusterError` line).
- **Ordered, bounded.** At most ``2 × (worker threads) + 1`` chunk tasks in flight; outputs
  come back in chunk order, so the reduce on this machine — and the file — is the local one.
- **Progress and Ctrl-C** as for a local bake: :class:`core.jobs.Progress` after each chunk;
  ``job.cancel()``, closing the steps generator or KeyboardInterrupt cancel every future.
- **Memory** per worker is estimated before anything is sent (:func:`estimate`) and a job
  that cannot fit the smallest worker's memory limit is refused with the estimate.

Passes whose work is a closure (a texel bake's LDPRT fit, its assembly) run on this machine's
threads, as locally. Code on the workers: :func:`ship_code` uploads this ``core`` package as a
zip (``client.upload_file``; workers that join later get it too), so the workers need only
numpy, embreex and trimesh (and ``distributed``).
"""
from __future__ import annotations

import collections
import concurrent.futures as cf
import dataclasses
import functools
import hashlib
import inspect
import io
import math
import os
import pathlib
import tempfile
import threading
import time
import weakref
import zipfile

import numpy as np

from . import jobs

# Pinned in requirements.txt; named in the error when distributed is missing.
DISTRIBUTED_VERSION = "2026.8.0"
INSTALL_HINT = f"pip install distributed=={DISTRIBUTED_VERSION} dask=={DISTRIBUTED_VERSION}"
BYTES_PER_RAY = 96  # working memory of one traced ray in a chunk (origins, dirs, hits, gathers)
BYTES_PER_TRIANGLE = 160  # the workers' ray engine: Embree's BVH plus the tracer-frame copies
# Work units (rays; a bounce block counts a quarter per ray) per task: ~0.1-0.2 s of work.
TASK_COST = float(1 << 18)


class ClusterError(ValueError):
    """A cluster problem with its fix (``ValueError``: the CLI prints it as one line)."""


def import_distributed():
    """The ``distributed`` module, or :class:`ClusterError` naming the install command."""
    try:
        import distributed
    except ImportError:
        raise ClusterError("cluster bakes need Dask's 'distributed' package, which is not installed here: "
                           f"{INSTALL_HINT}") from None
    return distributed


def wait_for_workers(client, timeout: float = 60.0) -> int:
    """Wait until the scheduler has a worker (:class:`ClusterError` after ``timeout`` s); the count."""
    try:
        client.wait_for_workers(1, timeout=timeout)
    except TimeoutError:
        raise ClusterError(f"no worker joined the Dask scheduler at {client.scheduler.address} within {timeout:g} s; "
                           "start some with `dask worker tcp://HOST:8786`") from None
    return len(client.scheduler_info(n_workers=-1)["workers"])


def connect(address: str, timeout: float = 20.0):
    """A ``distributed.Client`` for the scheduler at ``address`` (``tcp://HOST:PORT``)."""
    distributed = import_distributed()
    if "://" not in address:
        address = "tcp://" + address
    try:
        return distributed.Client(address, timeout=timeout, set_as_default=False)
    except (OSError, TimeoutError) as ex:
        raise ClusterError(f"cannot reach the Dask scheduler at {address} ({ex}); start one with "
                           "`dask scheduler` and workers with `dask worker tcp://HOST:8786`") from None


# -------------------------------------------------------------------------------- the code
def _sources() -> dict:
    """``{file name: bytes}`` of this ``core`` package's sources."""
    src = pathlib.Path(__file__).resolve().parent
    return {p.name: p.read_bytes() for p in sorted(src.glob("*.py"))}


def code_zip(directory: str | os.PathLike) -> pathlib.Path:
    """This ``core`` package as ``prt_core_<digest>.zip`` in ``directory`` (the digest of its
    sources: a worker can tell which code it runs)."""
    files = _sources()
    h = hashlib.sha256()
    for name, data in files.items():
        h.update(name.encode() + b"\0" + data + b"\0")
    digest = h.hexdigest()[:16]
    out = pathlib.Path(directory) / f"prt_core_{digest}.zip"
    if not out.exists():
        buf = io.BytesIO()
        with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
            for name, data in files.items():
                z.writestr(f"core/{name}", data)
        tmp = out.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_bytes(buf.getvalue())
        os.replace(tmp, out)
    return out


def _worker_core(hashes: dict):
    """On a worker: the ``core`` modules it has loaded whose source differs from the client's
    (``hashes``: file name -> sha256); a module loaded earlier from an identical file is fine."""
    import sys

    stale = []
    for name, mod in list(sys.modules.items()):
        if name != "core" and not name.startswith("core."):
            continue
        fname = (name.split(".", 1)[1] if "." in name else "__init__") + ".py"
        path = getattr(mod, "__file__", "") or ""
        if ".zip" in path:
            continue  # from an uploaded zip: checked by its name below
        try:
            same = hashlib.sha256(pathlib.Path(path).read_bytes()).hexdigest() == hashes.get(fname)
        except OSError:
            same = False
        if not same:
            stale.append(f"{name} ({path or 'unknown file'})")
    return stale


_SHIPPED: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def ship_code(client) -> str:
    """Upload this ``core`` package to the scheduler and every worker (also to workers that
    join later: ``client.upload_file`` registers a worker plugin), once per client, and check
    that no worker still runs other ``core`` code it loaded before. Returns the code's digest."""
    if client in _SHIPPED:
        return _SHIPPED[client]
    path = code_zip(tempfile.gettempdir())
    digest = path.stem.rsplit("_", 1)[1]
    client.upload_file(str(path), load=True)
    hashes = {n: hashlib.sha256(d).hexdigest() for n, d in _sources().items()}
    bad = {w: r for w, r in client.run(_worker_core, hashes).items() if r}
    if bad:
        w, r = next(iter(bad.items()))
        raise ClusterError(f"worker {w} already runs other PRT Baker code ({', '.join(r[:2])}); restart the "
                           "workers so they load this version")
    _SHIPPED[client] = digest
    return digest


# ------------------------------------------------------------------------------ the memory
def _nbytes(obj, seen=None, depth=0) -> int:
    """Bytes of the numpy arrays reachable from ``obj`` (what pickling it ships)."""
    seen = set() if seen is None else seen
    if id(obj) in seen or depth > 6:
        return 0
    seen.add(id(obj))
    if isinstance(obj, np.ndarray):
        return int(obj.nbytes)
    if isinstance(obj, dict):
        return sum(_nbytes(v, seen, depth + 1) for v in obj.values())
    if isinstance(obj, (list, tuple)):
        return sum(_nbytes(v, seen, depth + 1) for v in obj)
    if isinstance(obj, jobs.ChunkedJob):
        return _nbytes(obj.__getstate__(), seen, depth + 1)
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return _nbytes(obj.__getstate__() if hasattr(obj, "__getstate__") else vars(obj), seen, depth + 1)
    return 0


def _jobs_of(job) -> list:
    """``job`` and the jobs it runs passes of (a volume's surface bake, a texel bake's inner one)."""
    out = [job]
    for v in vars(job).values():
        if isinstance(v, jobs.ChunkedJob):
            out += _jobs_of(v)
    return out


@dataclasses.dataclass
class Estimate:
    """Bytes per worker of a cluster run (the upper bound of each part)."""

    state: int  # the shipped job states (scene arrays, tables), every worker holds all of them
    engine: int  # each worker's rebuilt ray engine
    chunks: int  # the chunks in flight on one worker (its threads + one queued each)
    held: int  # held outputs (hit records), spread over the workers, at most
    workers: int

    @property
    def fixed(self) -> int:
        return self.state + self.engine + self.chunks

    @property
    def total(self) -> int:
        return self.fixed + self.held

    def text(self) -> str:
        g = 2.0 ** 30
        return (f"{self.total / g:.2f} GiB per worker at most ({self.state / g:.2f} scene and tables, "
                f"{self.engine / g:.2f} ray engine, {self.chunks / g:.2f} chunks in flight, "
                f"{self.held / g:.2f} hit records over {self.workers} workers)")


def estimate(job, workers: int, threads: int) -> Estimate:
    """Memory per worker of running ``job`` on ``workers`` workers of ``threads`` threads."""
    js = _jobs_of(job)
    state = sum(_nbytes(j) for j in js)
    tris = max((len(j.scene.faces) for j in js if getattr(j, "scene", None) is not None), default=0)
    verts = max((j.scene.vertex_count for j in js if getattr(j, "scene", None) is not None), default=0)
    chunk_rays = max((getattr(getattr(j, "settings", None), "chunk_rays", 0) for j in js), default=0)
    per_chunk = max([chunk_rays * BYTES_PER_RAY] + [j.chunk_bytes() for j in js if hasattr(j, "chunk_bytes")])
    held = sum(j.held_bytes() for j in js if hasattr(j, "held_bytes"))
    return Estimate(state, tris * BYTES_PER_TRIANGLE + verts * 16, 2 * max(1, threads) * per_chunk,
                    math.ceil(held / max(1, workers)), workers)


def check_memory(job, client, log=None) -> Estimate:
    """Refuse (:class:`ClusterError`, with the estimate) a job whose fixed part cannot fit the
    smallest worker's memory limit; warn when the held hit records might not."""
    info = client.scheduler_info(n_workers=-1)["workers"]
    if not info:
        raise ClusterError("the Dask cluster has no workers; start some with `dask worker tcp://HOST:8786`")
    threads = max(w.get("nthreads", 1) for w in info.values())
    est = estimate(job, len(info), threads)
    limits = [w.get("memory_limit") or 0 for w in info.values()]
    limit = min(limits) if all(limits) else 0
    if limit and est.fixed > 0.9 * limit:
        raise ClusterError(f"the bake needs {est.text()}, more than the smallest worker's memory limit of "
                           f"{limit / 2.0 ** 30:.2f} GiB: give the workers more memory (dask worker --memory-limit), "
                           "or bake fewer points or samples per run")
    if log is not None:
        if limit and est.total > 0.9 * limit:
            log.warning(f"the cluster bake may need {est.text()}; the smallest worker has "
                        f"{limit / 2.0 ** 30:.2f} GiB (Dask spills to disk beyond its memory target)")
        else:
            log.info(f"cluster bake on {len(info)} workers: {est.text()}")
    return est


# ------------------------------------------------------------------------------ the tasks
_READY: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()
_READY_LOCK = threading.Lock()


def _ready(state):
    """On a worker: ``state.worker_setup()`` once per shipped state object (a state spilled to
    disk and read back is a new object and is set up again)."""
    if state is None or state in _READY:
        return state
    with _READY_LOCK:
        if state not in _READY:
            _blas_one_thread()
            state.worker_setup()
            _READY[state] = True
    return state


def _blas_one_thread():
    """BLAS at one thread in this worker process for good, as a local bake caps it while it runs
    (:mod:`core.threads`): the worker's threads are the parallelism."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # pragma: no cover - optional, as in core.threads
        return
    threadpool_limits(limits=1, user_api="blas")


class _Slot(tuple):
    """Placeholder in a submitted item: "field ``f`` of the ``i``-th output of dependency ``d``"
    (a Held), as ``(d, i, f)``."""


def _task(state, func, shared, items, *deps):
    """A group of chunks on a worker: ``[func([state,] *shared, item) for item in items]`` with
    held inputs filled in (each chunk's work is separate: grouping changes no byte)."""
    args = (_ready(state),) if state is not None else ()
    out = []
    for item in items:
        if isinstance(item, tuple) and any(isinstance(x, _Slot) for x in item):
            item = tuple(jobs.Held(deps[x[0]][x[1]][x[2]].value) if isinstance(x, _Slot) else x for x in item)
        out.append(func(*args, *shared, item))
    return out


def _strip(out):
    """A chunk output with its held parts reduced to their ``info``."""
    if isinstance(out, tuple) and any(isinstance(x, jobs.Held) for x in out):
        fields = [jobs.Held(None, x.info) if isinstance(x, jobs.Held) else x for x in out]
        return type(out)._make(fields) if hasattr(type(out), "_make") else tuple(fields)
    return out


def _light(outs):
    """What travels back of a group's outputs."""
    return [_strip(o) for o in outs]


class _Remote(jobs.Held):
    """A held output part on the cluster: field ``field`` of output ``index`` of the task
    ``made`` (its current future: :attr:`future`, which changes when the task is resubmitted)."""

    __slots__ = ("made", "index", "field")

    def __init__(self, info, made, index, field):
        super().__init__(None, info)
        self.made, self.index, self.field = made, index, field

    @property
    def future(self):
        return self.made.full


# Future states after which Dask will not bring a task's result back by itself: its scattered
# inputs were lost with every worker holding them (Dask forgets the data and cancels every
# task built on it), or a gather of a dead worker's key ended in a cancel.
_GONE = ("cancelled", "lost")
RETRIES = 4  # resubmissions of one group of chunks after Dask lost it, before giving up


class _Shared:
    """Data this client scattered (a job's state, a pass's round data): its value stays here, so
    it can be scattered again when Dask lost every copy (scattered data has no lineage)."""

    __slots__ = ("value", "future")

    def __init__(self, value, future):
        self.value, self.future = value, future


class _Made:
    """A submitted group of chunks and how to make it again: every input is a pure function of
    the shipped state, the round data and the chunks (``items``), so a resubmission gives the
    same bytes. ``deps`` are the groups whose held outputs (hit records) it reads."""

    __slots__ = ("stage", "state", "func", "args", "items", "deps", "full", "light")

    def __init__(self, stage, state, func, args, items, deps):
        self.stage, self.state, self.func, self.args, self.items, self.deps = stage, state, func, args, items, deps
        self.full = self.light = None


def remote_form(work):
    """``(job or None, function, shared args)`` of a pass's work if it can run on a worker (a
    bound method of a job, or a module-level function, optionally in a ``functools.partial``
    without keywords); None for a closure (run on this machine)."""
    shared = ()
    if isinstance(work, functools.partial):
        if work.keywords:
            return None
        shared, work = work.args, work.func
    if inspect.ismethod(work) and isinstance(work.__self__, jobs.ChunkedJob):
        return work.__self__, work.__func__, shared
    if inspect.isfunction(work) and work.__closure__ is None and "<" not in work.__qualname__:
        return None, work, shared
    return None


class _Mapper:
    """How :func:`run` works a pass: its chunks as Dask tasks (see the module docstring)."""

    def __init__(self, client, depth: int, threads: int):
        self.client = client
        self.depth = depth
        self.threads = max(1, threads)
        self.states = {}  # id(job) -> (job, its scattered state)
        self.futures = []  # everything this run made, cancelled/released at the end
        self.remote_passes = 0
        self.closed = False
        # Serial parts of a cluster run (seconds, bytes), for job.timings and the bench model.
        self.stats = {"ship_state_s": 0.0, "ship_state_bytes": 0, "broadcast_s": 0.0, "broadcast_bytes": 0,
                      "tasks": 0, "resubmitted": 0, "rescattered": 0}

    def __call__(self, ps: jobs.Pass, local_outputs):
        form = remote_form(ps.work) if ps.parallel else None
        if form is None:
            if any(isinstance(x, _Remote) for it in ps.items if isinstance(it, tuple) for x in it):
                raise RuntimeError(f"pass {ps.stage!r} reads held cluster data but its work is a closure")
            return local_outputs(ps)
        self.remote_passes += 1
        return self._outputs(ps, *form)

    def _state(self, job):
        if job is None:
            return None
        got = self.states.get(id(job))
        if got is None:
            t0 = time.perf_counter()
            fut = self._scatter(job)
            self.stats["ship_state_s"] += time.perf_counter() - t0
            self.stats["ship_state_bytes"] += _nbytes(job)
            got = self.states[id(job)] = (job, _Shared(job, fut))
        return got[1]

    def _scatter(self, value):
        fut = self.client.scatter(value, broadcast=True, hash=False, direct=True)
        self.futures.append(fut)
        return fut

    def _alive(self, shared: _Shared):
        """``shared`` scattered again if Dask lost every copy of it (its workers died)."""
        if shared.future.status not in _GONE:
            return
        for attempt in range(RETRIES + 1):
            # Let the scheduler see the deaths first: a scatter to a worker it still lists waits
            # for the connect timeout (measured: 60 s) or fails with CommClosedError.
            time.sleep(0.25 * (attempt + 1))
            try:
                shared.future = self._scatter(shared.value)
                break
            except TimeoutError:  # no running worker within the client's timeout
                raise ClusterError("the bake's data was lost with its workers and no worker came back to take "
                                   "it: start workers (`dask worker tcp://HOST:8786`)") from None
            except OSError as ex:  # a worker it was sent to died meanwhile
                if attempt == RETRIES:
                    raise ClusterError(f"cannot send the bake's data to the workers again ({type(ex).__name__}: "
                                       f"{ex}); the workers may be crashing or unreachable: see their logs") from None
        self.stats["rescattered"] += 1

    def _submit(self, made: _Made, light: bool = True):
        c = self.client
        state = None if made.state is None else made.state.future
        args = [a.future if isinstance(a, _Shared) else a for a in made.args]
        deps = [d.full for d in made.deps]
        made.full = c.submit(_task, state, made.func, args, made.items, *deps, pure=False,
                             key=f"prt-{made.stage}-{_uid()}")
        self.futures.append(made.full)
        if light:
            made.light = c.submit(_light, made.full, pure=False, key=f"prt-{made.stage}-out-{_uid()}")
            self.futures.append(made.light)
        self.stats["tasks"] += 1

    def _revive(self, made: _Made, light: bool, seen: set):
        """Submit ``made`` again after Dask lost it, and before it what it reads that was lost
        too: scattered state or round data (scattered again from this machine's copy) and the
        groups whose held hit records it reads (recomputed from their own inputs: the records
        are never assumed to survive their worker)."""
        if id(made) in seen:
            return
        seen.add(id(made))
        self._inputs(made, seen)
        self._submit(made, light)
        self.stats["resubmitted"] += 1

    def _inputs(self, made: _Made, seen: set):
        """What ``made`` reads, alive: scattered data sent again, lost groups resubmitted (also
        before a group's first submission: its trace groups may have been lost meanwhile)."""
        for shared in [made.state] + list(made.args):
            if isinstance(shared, _Shared):
                self._alive(shared)
        for d in made.deps:
            if d.full.status in _GONE:
                self._revive(d, False, seen)

    def _result(self, made: _Made):
        """The light outputs of ``made``; when Dask gave the group up (a cancel after its inputs
        or result were lost with a worker), it is resubmitted, at most :data:`RETRIES` times.
        A task's own error (and Dask's ``KilledWorker``) is raised as it is."""
        for attempt in range(RETRIES + 1):
            try:
                return made.light.result()
            except Exception as ex:
                lost = made.light.status in _GONE or (
                    made.light.status != "error" and isinstance(ex, (cf.CancelledError, OSError)))
                if not lost or self.closed:
                    raise
                if attempt == RETRIES:
                    n = RETRIES + 1
                    raise ClusterError(f"chunks of the {made.stage!r} pass were lost with their workers {n} "
                                       f"time{'s' if n > 1 else ''} ({type(ex).__name__}: {ex}); the workers "
                                       "may be crashing or unreachable: see their logs") from None
            time.sleep(0.1 * attempt)  # let the scheduler see the death before resubmitting
            self._revive(made, True, set())

    def _outputs(self, ps, job, func, shared):
        state = self._state(job)
        args, sent = [], []
        for a in shared:  # the round's data: sent once, every chunk of the pass reads it
            if isinstance(a, np.ndarray) or (a is not None and not isinstance(a, (int, float, str, bool))):
                t0 = time.perf_counter()
                self.stats["broadcast_bytes"] += _nbytes(a)
                a = _Shared(a, self._scatter(a))
                self.stats["broadcast_s"] += time.perf_counter() - t0
                sent.append(a)
            args.append(a)
        stage = ps.stage.replace(" ", "-").replace("/", "of")

        groups = self._groups(ps)

        def submit(group):
            deps, index, plain_items = [], {}, []
            for item in group:
                if isinstance(item, tuple) and any(isinstance(x, _Remote) for x in item):
                    plain = []
                    for x in item:
                        if isinstance(x, _Remote):
                            d = index.setdefault(id(x.made), len(deps))
                            if d == len(deps):
                                deps.append(x.made)
                            plain.append(_Slot((d, x.index, x.field)))
                        else:
                            plain.append(x)
                    item = tuple(plain)
                plain_items.append(item)
            made = _Made(stage, state, func, args, plain_items, deps)
            self._inputs(made, set())
            self._submit(made)
            return made

        queue = collections.deque()
        it = iter(groups)
        any_held = False
        try:
            for group in it:
                queue.append(submit(group))
                if len(queue) >= self.depth:
                    break
            while queue:
                made = queue[0]
                outs = self._result(made)
                queue.popleft()
                made.light.release()
                nxt = next(it, _END)
                if nxt is not _END:
                    queue.append(submit(nxt))
                held = False
                for i, out in enumerate(outs):
                    if isinstance(out, tuple) and any(isinstance(x, jobs.Held) for x in out):
                        held = True
                        fields = [_Remote(x.info, made, i, k) if isinstance(x, jobs.Held) else x
                                  for k, x in enumerate(out)]
                        out = type(out)._make(fields) if hasattr(type(out), "_make") else tuple(fields)
                    yield out
                if not held:
                    made.full.release()  # nothing of it is read later
                any_held |= held
            if not any_held:  # no output of the pass needs the round data to be recomputed
                for a in sent:
                    a.future.release()
        finally:
            if queue:  # cancelled, interrupted or failed: stop the rest of the pass
                self.client.cancel([f for m in queue for f in (m.full, m.light) if f is not None], force=True)

    def _groups(self, ps) -> list:
        """The pass's items cut into runs of consecutive chunks, one task each: about
        :data:`TASK_COST` work units per task (a bounce block is a few milliseconds of work, and
        a task's round trip through the scheduler costs more than that on a busy machine), at
        least two tasks per worker thread, and a run never spans held data on two workers."""
        items = list(ps.items)
        if not items:
            return []
        costs = [float(ps.cost(x)) for x in items]
        cap = max(min(TASK_COST, sum(costs) / (2 * self.threads)), 1e-9)
        where = {}
        remote = [x.future for it in items if isinstance(it, tuple) for x in it if isinstance(x, _Remote)]
        if remote:
            try:
                where = {k: tuple(sorted(v)) for k, v in self.client.who_has(remote).items()}
            except Exception:  # placement is an optimisation only
                where = {}

        def home(item):
            if isinstance(item, tuple):
                for x in item:
                    if isinstance(x, _Remote):
                        return where.get(x.future.key)
            return None

        groups, cur, acc, cur_home = [], [], 0.0, None
        for item, cost in zip(items, costs):
            h = home(item)
            if cur and (acc + cost > cap or h != cur_home):
                groups.append(cur)
                cur, acc = [], 0.0
            if not cur:
                cur_home = h
            cur.append(item)
            acc += cost
        groups.append(cur)
        return groups

    def close(self):
        self.closed = True  # from here a cancelled future is ours: never resubmitted
        if self.futures:
            try:
                self.client.cancel(self.futures, force=True)
            except Exception:  # the client may already be gone (Ctrl-C during shutdown)
                pass
        self.futures = []
        self.states = {}


_END = object()
_COUNTER = [0]


def _uid() -> str:
    _COUNTER[0] += 1
    return f"{os.getpid()}-{_COUNTER[0]}-{os.urandom(3).hex()}"


def steps(job: jobs.ChunkedJob, client, log=None, ship: bool = True):
    """:meth:`ChunkedJob.steps` with the chunks on the cluster of ``client``: yields
    :class:`core.jobs.Progress` after each chunk; closing it (or ``job.cancel()``, or Ctrl-C)
    cancels every task of the job on the cluster."""
    wait_for_workers(client)
    if ship:
        ship_code(client)
    check_memory(job, client, log)
    threads = sum(w.get("nthreads", 1) for w in client.scheduler_info(n_workers=-1)["workers"].values())
    mapper = _Mapper(client, depth=2 * max(1, threads) + 1, threads=threads)
    distributed = import_distributed()
    try:
        for pr in job.steps(mapper):
            if pr.stage == "done":  # the serial cluster parts, beside the job's own timings
                job.timings.update({f"cluster_{k}": round(v, 4) if isinstance(v, float) else v
                                    for k, v in mapper.stats.items()})
                if job.result is not None and isinstance(job.result.metadata.get("timings"), dict):
                    job.result.metadata["timings"].update(
                        {f"cluster_{k}": v for k, v in mapper.stats.items() if k.endswith("_s")})
            yield pr
    except distributed.KilledWorker as ex:
        raise ClusterError(f"a task of the bake was lost with its worker again and again ({ex}); the workers may be "
                           "running out of memory or crashing: see their logs") from None
    finally:
        mapper.close()


def run(job: jobs.ChunkedJob, client, progress=None, log=None, ship: bool = True):
    """Blocking cluster bake of ``job`` (as :func:`core.jobs.run`): its result, bit-identical to
    the local bake with the same chunking; ``Cancelled`` if it was cancelled."""
    for pr in steps(job, client, log, ship):
        if progress is not None:
            progress(pr)
    if job.result is None:
        raise jobs.Cancelled("the job was cancelled")
    return job.result
