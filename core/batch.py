"""Batches of .blend files as cluster jobs: one headless ``scripts/prt-bake`` per file, each a
Dask task (``scripts/prt-bake-batch``, ``docs/cluster.md``).

- A task runs ``prt-bake FILE.blend [options] --output TMP/NAME.blend`` as a subprocess on a
  worker that has the project's set-up (the checkout at ``root`` with its ``.venv``: bpy,
  embreex, ...), in a scratch folder of its own; it returns the exit status, the log (stdout
  and stderr) and, on success, every file the bake wrote there (the ``.blend`` and any external
  volume/texel files beside it). Input files are read by path: the workers must see them
  (shared storage, as on a render farm).
- The client writes a successful file's outputs into the output folder through
  :func:`core.fileio.staged_dir` (temporary names, renamed into place last); a failed file
  gets nothing there, only its log in the log folder.
- A failed file (non-zero exit, a timeout, or its worker dying) is retried up to ``retries``
  times; Ctrl-C cancels the tasks and stops their subprocesses (SIGTERM: prt-bake writes
  nothing). A summary (per file: status, exit code, attempts, worker, seconds, log) ends the run.
"""
from __future__ import annotations

import dataclasses
import json
import os
import pathlib
import shutil
import signal
import subprocess
import sys
import tempfile
import time

from . import fileio

# prt-bake options the batch sets itself (one output per file, in the output folder).
RESERVED = ("--output", "--in-place", "--render")
POLL_S = 0.5


@dataclasses.dataclass
class FileResult:
    file: str
    status: str  # "ok", "failed", "timeout", "lost" (its worker died every time), "cancelled"
    returncode: int | None
    attempts: int
    worker: str = ""
    seconds: float = 0.0
    outputs: list = dataclasses.field(default_factory=list)  # written paths (ok only)
    log: str = ""  # path of the log file
    message: str = ""  # the log's last error line


def bake_file(root: str, blend: str, argv: list, timeout: float | None = None, cancel_event: str | None = None):
    """On a worker: bake one file with ``root/scripts/prt-bake``. Returns a dict: ``returncode``
    (None: timed out or cancelled), ``status``, ``log`` (text), ``files`` (``{relative path:
    bytes}`` written by a successful bake), ``worker``, ``seconds``."""
    import socket

    t0 = time.monotonic()
    worker = socket.gethostname()
    try:
        from distributed import get_worker

        worker = get_worker().address
    except Exception:  # not on a Dask worker (tests call it directly)
        pass
    script = pathlib.Path(root) / "scripts" / "prt-bake"
    if not script.is_file():
        return {"returncode": 2, "status": "failed", "files": {}, "worker": worker, "seconds": 0.0,
                "log": f"prt-bake-batch: error: no project set-up on worker {worker}: {script} does not exist "
                       "(give --worker-root, the checkout's path on the workers)\n"}
    if not os.path.isfile(blend):
        return {"returncode": 2, "status": "failed", "files": {}, "worker": worker, "seconds": 0.0,
                "log": f"prt-bake-batch: error: {blend} is not readable on worker {worker} (the workers read "
                       "the input files by path: put them on storage every worker sees)\n"}
    event = None
    if cancel_event:
        try:
            from distributed import Event

            event = Event(cancel_event)
        except Exception:
            event = None
    work = tempfile.mkdtemp(prefix="prt_batch_")
    try:
        out = os.path.join(work, "out", pathlib.Path(blend).stem + ".blend")
        os.makedirs(os.path.dirname(out))
        home = os.path.join(work, "home")  # Blender's config per task: parallel bakes never clash
        os.makedirs(home)
        env = {**os.environ, "HOME": home}
        cmd = [sys.executable, str(script), blend, *argv, "--output", out]
        with open(os.path.join(work, "log.txt"), "wb") as logf:
            proc = subprocess.Popen(cmd, stdout=logf, stderr=subprocess.STDOUT, cwd=work, env=env,
                                    start_new_session=True)
            status = None
            while True:
                try:
                    rc = proc.wait(timeout=POLL_S)
                    break
                except subprocess.TimeoutExpired:
                    pass
                if timeout is not None and time.monotonic() - t0 > timeout:
                    status = "timeout"
                elif event is not None and _is_set(event):
                    status = "cancelled"
                if status:
                    _stop(proc)
                    rc = None
                    break
        log = pathlib.Path(work, "log.txt").read_text(errors="replace")
        if status == "timeout":
            log += f"prt-bake-batch: error: stopped after the --timeout of {timeout:g} s\n"
        files = {}
        if rc == 0:
            base = os.path.join(work, "out")
            for dirpath, _dirs, names in os.walk(base):
                for n in names:
                    p = os.path.join(dirpath, n)
                    files[os.path.relpath(p, base)] = pathlib.Path(p).read_bytes()
        return {"returncode": rc, "status": status or ("ok" if rc == 0 else "failed"), "files": files,
                "log": log, "worker": worker, "seconds": time.monotonic() - t0}
    finally:
        shutil.rmtree(work, ignore_errors=True)


def _is_set(event) -> bool:
    try:
        return bool(event.is_set())
    except Exception:  # the client is gone: nobody will collect the result
        return True


def _stop(proc):
    """SIGTERM (prt-bake then writes nothing and exits 143), SIGKILL after 20 s."""
    try:
        os.killpg(proc.pid, signal.SIGTERM)
        proc.wait(timeout=20)
    except (ProcessLookupError, subprocess.TimeoutExpired):
        try:
            os.killpg(proc.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        proc.wait()


def check_inputs(files, output_dir, log_dir, argv) -> list[str]:
    """Problems with a batch, each one line (empty: fine)."""
    problems = []
    for opt in argv:
        if opt.split("=", 1)[0] in RESERVED:
            problems.append(f"{opt.split('=', 1)[0]} is set by the batch (outputs go to --output-dir); remove it")
    if not files:
        problems.append("no .blend files given (files come first, then prt-bake's options)")
    stems = {}
    for f in files:
        if not f.lower().endswith(".blend"):
            problems.append(f"{f}: not a .blend file (files come first, then prt-bake's options)")
        elif not os.path.isfile(f):
            problems.append(f"{f}: file not found")
        stems.setdefault(pathlib.Path(f).stem, []).append(f)
    for stem, fs in stems.items():
        if len(fs) > 1:
            problems.append(f"{', '.join(fs)}: the same name {stem}.blend in the output folder; rename one")
    for folder in (output_dir, log_dir):
        p = fileio.folder_problem(folder)
        if p:
            problems.append(p)
    return problems


def _last_error(log: str) -> str:
    lines = [ln for ln in log.strip().splitlines() if ln.strip()]
    for ln in reversed(lines):
        if "error" in ln.lower():
            return ln.strip()
    return lines[-1].strip() if lines else ""


def run_batch(client, files, argv, output_dir, log_dir=None, root=None, retries: int = 1,
              timeout: float | None = None, report=None) -> list[FileResult]:
    """Bake ``files`` on the cluster of ``client``; write outputs and logs; return the results
    (input order). ``report(text)`` gets a line per finished attempt."""
    import distributed

    report = report or (lambda text: None)
    root = str(pathlib.Path(root or pathlib.Path(__file__).resolve().parents[1]))
    output_dir = os.path.abspath(output_dir)
    log_dir = os.path.abspath(log_dir or os.path.join(output_dir, "logs"))
    os.makedirs(output_dir, exist_ok=True)
    os.makedirs(log_dir, exist_ok=True)
    files = [os.path.abspath(f) for f in files]
    event_name = f"prt-batch-cancel-{os.getpid()}-{os.urandom(4).hex()}"
    event = distributed.Event(event_name, client=client)
    attempts = {f: 0 for f in files}
    results: dict[str, FileResult] = {}
    futures = {}

    def submit(f):
        attempts[f] += 1
        fut = client.submit(bake_file, root, f, list(argv), timeout, event_name, pure=False,
                            key=f"prt-batch-{pathlib.Path(f).stem}-{attempts[f]}-{os.urandom(3).hex()}")
        futures[fut] = f

    for f in files:
        submit(f)
    ac = distributed.as_completed(list(futures), loop=client.loop)
    try:
        for fut in ac:
            f = futures.pop(fut)
            try:
                r = fut.result()
            except Exception as ex:  # the worker died (KilledWorker) or the task broke
                r = {"returncode": None, "status": "lost", "files": {}, "worker": "",
                     "seconds": 0.0, "log": f"prt-bake-batch: error: the task failed on the cluster: {ex!r}\n"}
            name = pathlib.Path(f).stem
            log_path = os.path.join(log_dir, f"{name}.log")
            with fileio.atomic_write(log_path) as fh:
                fh.write(f"# prt-bake-batch: {f}, attempt {attempts[f]}, worker {r['worker']}, exit "
                         f"{r['returncode']}, {r['seconds']:.1f} s\n")
                fh.write(r["log"])
            res = FileResult(f, r["status"], r["returncode"], attempts[f], r["worker"], r["seconds"],
                             log=log_path, message="" if r["status"] == "ok" else _last_error(r["log"]))
            if r["status"] == "ok":
                try:
                    with fileio.staged_dir(output_dir) as tmp:
                        for rel, data in r["files"].items():
                            p = os.path.join(tmp, rel)
                            os.makedirs(os.path.dirname(p), exist_ok=True)
                            pathlib.Path(p).write_bytes(data)
                    res.outputs = [os.path.join(output_dir, rel) for rel in r["files"]]
                except OSError as ex:
                    res.status, res.message = "failed", f"could not write the outputs to {output_dir}: {ex}"
            report(f"{name}: {res.status}" + (f" (exit {res.returncode})" if res.status != "ok" else "")
                   + f", attempt {attempts[f]}, {res.seconds:.1f} s" + (f": {res.message}" if res.message else ""))
            if res.status not in ("ok", "cancelled") and attempts[f] <= retries:
                submit(f)
                ac.add(next(k for k, v in futures.items() if v == f))
                continue
            results[f] = res
    except BaseException:
        event.set()  # running subprocesses stop (SIGTERM), nothing is written for them
        client.cancel(list(futures), force=True)
        raise
    return [results[f] for f in files]


def summary(results, log_dir) -> dict:
    ok = [r for r in results if r.status == "ok"]
    return {"files": len(results), "ok": len(ok), "failed": len(results) - len(ok),
            "results": [dataclasses.asdict(r) for r in results], "log_dir": log_dir}


def write_summary(doc: dict, path: str):
    with fileio.atomic_write(path) as fh:
        json.dump(doc, fh, indent=1)
