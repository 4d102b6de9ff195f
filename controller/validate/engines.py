"""Where the cases run: in this process one after another, or as independent jobs on Dask
(`dask.distributed`) — local worker processes started for the run, or a running cluster — with
retries when a worker dies and cancellation on Ctrl-C. Every engine runs the same
controller.validate.run.run_case, so the figures are the same on each.

    with open_engine(jobs=2) as engine:               # or scheduler="tcp://10.0.0.5:8786" / "local"
        for run in engine.run(cases, timeout_s=600, artifacts=False):
            print(run.case.id, run.figures)

Reliability on Dask: a worker that dies while it runs a case (killed, out of memory: the nanny
restarts it) costs that case a retry on another worker; after MAX_TRIES workers died running it
(the scheduler's `allowed-failures` + 1; on a cluster of your own, its setting) the case is
reported as an error. A worker process runs one case at a time (one thread: the stream is pure
Python, and two in one process would share its lock).
"""
from __future__ import annotations

import contextlib
import importlib.util
import os
import shlex
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
import uuid
import warnings

from controller.validate.cases import ValidateError
from controller.validate.run import CaseRun, run_case, warm_up

__all__ = ["open_engine", "local_jobs", "InProcess", "DaskEngine", "MAX_TRIES", "LOCAL", "WORKERS_PER_CPU"]

# How many workers may die running one case before it is an error (clusters started here).
MAX_TRIES = 3
# The `scheduler` value that starts a Dask LocalCluster for the run.
LOCAL = "local"
# local worker processes per CPU at most (a case is one CPU-bound Python loop): more only thrash
# the machine; a corpus that needs more workers runs on a Dask cluster (--scheduler ADDR)
WORKERS_PER_CPU = 8
# [s] how often a Dask run's wait checks for Ctrl-C
POLL_S = 0.05


class InProcess:
    """The cases one after another in this process (`jobs=1`): no start-up, the simplest to debug;
    Ctrl-C stops the running case safely and the rest are not run."""

    name = "this process"
    workers = 1

    # Ctrl-C may raise KeyboardInterrupt inside a case here (the stream stops the rig safely on it)
    polls_for_stop = False

    def run(self, cases, *, timeout_s=None, artifacts=False, stop=None):
        for case in cases:
            if stop is not None and stop():
                raise KeyboardInterrupt
            yield run_case(case, timeout_s=timeout_s, artifacts=artifacts)

    def memory_per_worker(self) -> dict:
        import psutil
        return {"in-process": psutil.Process().memory_info().rss}

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


class DaskEngine:
    """The cases as Dask tasks on `client` (a distributed.Client), results as they finish;
    `cluster`: a cluster started for the run, closed with the engine."""

    def __init__(self, client, cluster=None, name: str = "dask", launcher=None):
        self.client = client
        self.cluster = cluster
        self.name = name
        # Task key -> Case of the batch now running and not yet finished (to watch it on the
        # cluster: Client.processing() names the keys each worker has).
        self.running: dict = {}
        self.dashboard: str | None = None        # the Dask dashboard's link, where one is served
        # Worker process ids of a cluster started here, read while its event loop is free: after
        # Ctrl-C the workers are killed before closing (a nanny otherwise waits 4 s for a busy one).
        self._pids = list(client.run(os.getpid).values()) if cluster is not None else []
        self._cut_short = False
        self._launcher = launcher           # the _QuietLauncher its workers were started with (closed here)
        client.run(warm_up)               # each worker's imports now, not in its first case

    @property
    def workers(self) -> int:
        return len(self.client.scheduler_info(n_workers=-1)["workers"])

    # Ctrl-C must not raise inside Dask's code in this process: a KeyboardInterrupt there (a lock of
    # as_completed held, its garbage-collection callback) once printed a traceback and can leave its
    # event loop blocked, so that cancelling hung. The wait polls `stop` instead.
    polls_for_stop = True

    def run(self, cases, *, timeout_s=None, artifacts=False, stop=None):
        """Yield a CaseRun per case as each finishes (any order). When `stop()` turns true (Ctrl-C,
        checked every POLL_S while waiting: KeyboardInterrupt is raised here, not inside Dask), on
        a KeyboardInterrupt while waiting or when the caller stops early, the cases not yet finished
        are cancelled."""
        from distributed import as_completed

        cases = list(cases)
        if not cases:
            return
        token = uuid.uuid4().hex[:12]
        # The key prefix groups a run's tasks (the scheduler queues them as one group).
        keys = [f"gimbal_validate-{token}-{i}" for i in range(len(cases))]
        futures = self.client.map(run_case, cases, key=keys, pure=False, timeout_s=timeout_s, artifacts=artifacts)
        by_key = {f.key: (f, c) for f, c in zip(futures, cases)}
        self.running = {k: c for k, (_, c) in by_key.items()}
        tries = self._tries()
        try:
            pending = as_completed(futures)
            while True:
                if stop is not None and stop():
                    raise KeyboardInterrupt
                if not pending.has_ready():
                    if pending.is_empty():
                        break
                    time.sleep(POLL_S)
                    continue
                future = next(pending)
                _, case = by_key.pop(future.key)
                outcome = self._outcome(future, case, tries)
                self.running.pop(future.key, None)
                yield outcome
                future.release()
        finally:
            self.running = {}
            if by_key:
                self.client.cancel([f for f, _ in by_key.values()], force=True)
                self._cut_short = True

    def _outcome(self, future, case, tries) -> CaseRun:
        from distributed import KilledWorker

        try:
            return future.result()
        except KilledWorker:
            return CaseRun(case, error=f"every worker that ran it died (killed, or out of memory?): "
                                       f"gave up after {tries} tries", error_kind="worker", attempts=tries)
        except Exception as exc:         # the task itself failed on the worker (e.g. cannot import us)
            text = " ".join(str(exc).split()) or type(exc).__name__
            return CaseRun(case, error=f"internal error on the worker: {type(exc).__name__}: {text}",
                           error_kind="internal")

    def _tries(self) -> int:
        if self.cluster is not None:
            return MAX_TRIES
        try:
            return 1 + int(self.client.run_on_scheduler(lambda dask_scheduler: dask_scheduler.allowed_failures))
        except Exception:
            return 1 + 3                 # Dask's default allowed-failures

    def memory_per_worker(self) -> dict:
        """Resident memory [bytes] of each worker process, by worker address."""
        def rss():
            import psutil
            return psutil.Process().memory_info().rss
        return self.client.run(rss)

    def close(self) -> None:
        # Ctrl-C and SIGTERM are ignored while closing (main thread), and so by any process started
        # meanwhile: a worker process a nanny started as the cluster closed once took a Ctrl-C
        # while Python loaded and printed a fatal error with its traceback
        main = threading.current_thread() is threading.main_thread()
        old = {n: signal.signal(n, signal.SIG_IGN) for n in (signal.SIGINT, signal.SIGTERM)} if main else {}
        try:
            if self.cluster is not None and self._cut_short:
                for nanny in getattr(self.cluster, "workers", {}).values():
                    with contextlib.suppress(Exception):
                        nanny.close_gracefully()    # not to start another worker when this one dies
                for pid in self._pids:
                    with contextlib.suppress(OSError):
                        os.kill(pid, signal.SIGKILL)
            with contextlib.suppress(Exception):
                self.client.close()
            if self.cluster is not None:
                with contextlib.suppress(Exception):
                    self.cluster.close()
            if self._launcher is not None:
                self._launcher.close()
                self._launcher = None
        finally:
            for n, handler in old.items():
                signal.signal(n, handler)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def local_jobs(jobs: int, cases: int) -> int:
    """The local worker processes to start for `cases` cases when `jobs` are asked for: no more
    than cases; ValidateError past WORKERS_PER_CPU per CPU of this machine."""
    cpus = os.cpu_count() or 1
    if jobs > WORKERS_PER_CPU * cpus:
        raise ValidateError(f"--jobs {jobs}: at most {WORKERS_PER_CPU * cpus} local worker processes here "
                            f"({WORKERS_PER_CPU} per CPU, {cpus} CPUs); more run on a Dask cluster (--scheduler ADDR)")
    return max(1, min(jobs, cases))


def open_engine(jobs: int | None = None, scheduler=None):
    """The engine for `jobs` / `scheduler`: scheduler None with jobs 1 runs in this process; with
    jobs N > 1 (default: the number of CPUs) on N local worker processes (a private Dask
    LocalCluster on 127.0.0.1). scheduler "local": a Dask LocalCluster with its dashboard on
    127.0.0.1 (jobs workers, default the CPUs); an address ("tcp://HOST:PORT"): the running
    cluster there; a distributed.Client: that client's cluster (left open). ValidateError (one
    line) for bad usage or a scheduler that cannot be reached."""
    if jobs is not None and (not isinstance(jobs, int) or jobs < 1):
        raise ValidateError(f"--jobs {jobs}: expected a whole number >= 1")
    if jobs is not None and scheduler in (None, LOCAL):
        local_jobs(jobs, jobs)
    if scheduler is None:
        n = jobs or os.cpu_count() or 1
        return InProcess() if n == 1 else _local_cluster(n, dashboard=False)
    if jobs is not None and scheduler != LOCAL:
        raise ValidateError("--jobs and --scheduler ADDR exclude each other (the cluster's workers do the jobs)")
    if scheduler == LOCAL:
        return _local_cluster(jobs or os.cpu_count() or 1, dashboard=True)
    if isinstance(scheduler, str):
        return _connect(scheduler)
    return _Borrowed(scheduler)


class _Borrowed(DaskEngine):
    """A client the caller owns: runs on it, never closes it."""

    def __init__(self, client):
        super().__init__(client, name=f"dask {client.scheduler.address}")

    def close(self) -> None:
        pass


class _QuietLauncher:
    """Worker processes started through a launcher that ignores SIGINT before it runs Python
    (multiprocessing's executable, for as long as the cluster is open): the terminal's Ctrl-C
    reaches the whole process group, and it is this process that cancels the cases and closes the
    workers. (This process ignored SIGINT while the cluster started instead, for the workers to
    inherit it: a Ctrl-C then was lost, and the run went on to its end; and a worker a nanny
    restarted later took the next Ctrl-C itself.) `available()`: one, or None where a launcher
    cannot run (a temporary folder that does not allow programs)."""

    def __init__(self):
        from multiprocessing import spawn

        self.folder = tempfile.mkdtemp(prefix="gimbal-workers-")
        self.path = os.path.join(self.folder, "python")
        with open(self.path, "w") as f:
            f.write(f"#!/bin/sh\ntrap '' INT\nexec {shlex.quote(sys.executable)} \"$@\"\n")
        os.chmod(self.path, 0o700)
        self.previous = spawn.get_executable()

    @classmethod
    def available(cls):
        try:
            launcher = cls()
        except OSError:
            return None
        try:
            subprocess.run([launcher.path, "-c", "pass"], check=True, capture_output=True, timeout=60)
        except (OSError, subprocess.SubprocessError):
            launcher.close()
            return None
        return launcher

    def install(self) -> None:
        """Start every spawned process through the launcher from now on, until close()."""
        from multiprocessing import spawn

        spawn.set_executable(self.path)

    def close(self) -> None:
        from multiprocessing import spawn

        if spawn.get_executable() == self.path:
            spawn.set_executable(self.previous)
        shutil.rmtree(self.folder, ignore_errors=True)


class _HeldSignals:
    """Ctrl-C and SIGTERM (main thread) recorded, not raised, while a cluster starts (a
    KeyboardInterrupt must not be raised inside Dask's code here; see DaskEngine.run): `signum`, the
    first one, is delivered again by `deliver()` once the handlers are back."""

    def __init__(self):
        self.signum = None
        main = threading.current_thread() is threading.main_thread()
        self.old = {}
        for n in (signal.SIGINT, signal.SIGTERM) if main else ():
            if signal.getsignal(n) is not signal.SIG_IGN:          # (one ignored stays ignored)
                self.old[n] = signal.signal(n, self._record)

    def _record(self, signum, frame):
        if self.signum is None:
            self.signum = signum

    def restore(self) -> None:
        for n, handler in self.old.items():
            signal.signal(n, handler)
        self.old = {}

    def deliver(self, engine) -> None:
        """Raise the recorded signal now (through the handler it would have met); the engine is
        closed when that raises."""
        if self.signum is None:
            return
        try:
            signal.raise_signal(self.signum)
        except BaseException:
            if engine is not None:
                engine.close()
            raise


def _local_cluster(n: int, dashboard: bool) -> DaskEngine:
    launcher = _QuietLauncher.available()
    held = _HeldSignals()
    try:
        engine = _start_local_cluster(n, dashboard, launcher, held)
    except BaseException:
        if launcher is not None:
            launcher.close()
        raise
    finally:
        held.restore()
    if engine is None and launcher is not None:
        launcher.close()
    held.deliver(engine)
    if engine is None:                # a signal handler that did not raise: the start was given up
        raise KeyboardInterrupt
    return engine


def _start_local_cluster(n: int, dashboard: bool, launcher, held) -> DaskEngine | None:
    """The engine, or None when a signal held by `held` came before the workers had joined."""
    import dask
    from distributed import Client, LocalCluster

    # Without a launcher, the workers inherit SIGINT ignored from this process while they start
    # (a spawned Python keeps it).
    main = threading.current_thread() is threading.main_thread()
    ignore = launcher is None and main
    old = signal.signal(signal.SIGINT, signal.SIG_IGN) if ignore else None
    config = {"distributed.scheduler.worker-saturation": 1.0,
              "distributed.worker.multiprocessing-method": "spawn"}     # (the launcher starts spawned workers)
    try:
        with contextlib.ExitStack() as stack:
            stack.enter_context(dask.config.set(config))
            stack.enter_context(warnings.catch_warnings())
            warnings.simplefilter("ignore")          # "port in use, serving the dashboard on another"
            if launcher is not None:
                launcher.install()
            cluster = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1",
                                   dashboard_address="127.0.0.1:8787" if dashboard else "127.0.0.1:0",
                                   silence_logs=50, scheduler_kwargs={"allowed_failures": MAX_TRIES - 1})
    finally:
        if ignore:
            signal.signal(signal.SIGINT, old)
    try:
        client = Client(cluster)
        while held.signum is None:       # (a signal held while the workers start ends the wait)
            with contextlib.suppress(TimeoutError):
                client.wait_for_workers(n, timeout=10 * POLL_S)
                break
        if held.signum is not None:
            client.close()
            cluster.close()
            return None
        name = f"{n} local worker processes" if not dashboard else f"Dask LocalCluster {cluster.scheduler_address}"
        engine = DaskEngine(client, cluster, name=name, launcher=launcher)
    except BaseException:
        with contextlib.suppress(Exception):
            cluster.close()
        raise
    if dashboard and importlib.util.find_spec("bokeh") is not None:     # without bokeh it serves no page
        engine.dashboard = cluster.dashboard_link
    return engine


def _connect(address: str) -> DaskEngine:
    """A client of the scheduler at `address`, once a worker has joined; how long to wait for
    each is Dask's `distributed.comm.timeouts.connect` (default 30 s; DASK_DISTRIBUTED__COMM__TIMEOUTS__CONNECT)."""
    import dask
    from dask.utils import parse_timedelta
    from distributed import Client

    if "://" not in address and ":" not in address:
        raise ValidateError(f"--scheduler {address}: expected tcp://HOST:PORT (or 'local')")
    wait_s = parse_timedelta(dask.config.get("distributed.comm.timeouts.connect"), default="s")
    try:
        client = Client(address, timeout=wait_s)
    except (OSError, TimeoutError, ValueError) as exc:
        text = " ".join(str(exc).split())
        raise ValidateError(f"--scheduler {address}: cannot connect to a Dask scheduler there ({text})") from None
    try:
        client.wait_for_workers(1, timeout=wait_s)
    except (TimeoutError, OSError):
        client.close()
        raise ValidateError(f"--scheduler {address}: no worker joined the cluster within {wait_s:g} s "
                            "(start some with `dask worker ADDRESS`)") from None
    return DaskEngine(client, name=f"Dask cluster {address}")
