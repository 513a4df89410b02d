"""A real Dask cluster on 127.0.0.1 for tests: ``dask scheduler`` and ``dask worker`` processes,
started exactly as docs/cluster.md says, in a scratch directory where the checkout is NOT
importable (so the workers get the code the documented way: the client uploads it)."""
import contextlib
import json
import os
import pathlib
import signal
import subprocess
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
BIN = pathlib.Path(sys.executable).parent


class Cluster:
    def __init__(self, directory: pathlib.Path, workers: int = 2, threads: int = 1, memory: str = "3GiB"):
        self.dir = pathlib.Path(directory)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.procs = []
        env = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}
        # A gather or copy from a just-killed worker waits this long before Dask gives up on it
        # (default 30 s): the kill tests stay short; 10 s is ample for 127.0.0.1 under load.
        env.setdefault("DASK_DISTRIBUTED__COMM__TIMEOUTS__CONNECT", "10s")
        self.env = env
        sched_file = self.dir / "scheduler.json"
        self._start([str(BIN / "dask"), "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                     "--scheduler-file", str(sched_file)], "scheduler")
        deadline = time.monotonic() + 60
        while not sched_file.exists():
            if time.monotonic() > deadline or self.procs[0].poll() is not None:
                raise RuntimeError("dask scheduler did not start: " + self.log("scheduler"))
            time.sleep(0.1)
        time.sleep(0.2)
        self.address = json.loads(sched_file.read_text())["address"]
        for i in range(workers):
            self._start([str(BIN / "dask"), "worker", self.address, "--host", "127.0.0.1", "--nthreads", str(threads),
                         "--nworkers", "1", "--no-dashboard", "--memory-limit", memory,
                         "--local-directory", str(self.dir / f"w{i}")], f"worker{i}")
        self.workers = workers

    def _start(self, cmd, name):
        log = open(self.dir / f"{name}.log", "wb")
        self.procs.append(subprocess.Popen(cmd, cwd=self.dir, env=self.env, stdout=log, stderr=subprocess.STDOUT,
                                           start_new_session=True))

    def log(self, name) -> str:
        p = self.dir / f"{name}.log"
        return p.read_text(errors="replace")[-3000:] if p.exists() else ""

    def client(self, timeout=60):
        import distributed

        c = distributed.Client(self.address, timeout=timeout, set_as_default=False)
        c.wait_for_workers(self.workers, timeout=timeout)
        return c

    def stop(self):
        for p in self.procs[::-1]:  # workers first, then the scheduler; each is its own group
            with contextlib.suppress(ProcessLookupError):
                os.killpg(p.pid, signal.SIGTERM)
        for p in self.procs:
            try:
                p.wait(timeout=15)
            except subprocess.TimeoutExpired:
                with contextlib.suppress(ProcessLookupError):
                    os.killpg(p.pid, signal.SIGKILL)
                p.wait()
