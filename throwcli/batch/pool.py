"""Worker processes of a local batch: ``forkserver``-started, one Numba thread each, JIT cache warmed first.

The OpenMP threading layer is not fork-safe, so workers are never forked from this process:
they are started with the ``forkserver`` method (``spawn`` where there is none, or where
another forkserver already runs in this process). The server is a fresh process that
imports what a flight needs and initialises Numba's CPU target once, starting no thread
(:mod:`throwcli.batch.preload`); each worker is forked from it with all of that in place
and starts its own single Numba thread. Server and workers get ``NUMBA_NUM_THREADS=1`` (and
one OpenMP/BLAS thread) in their environment before anything imports Numba, so that ``N``
workers use ``N`` cores (:func:`worker_environment`). Before they take work, one throwaway
subprocess compiles or loads every kernel a flight needs (:class:`Warmup`), so that the
workers do not all compile at once and race to write the same cache files; the server
imports meanwhile, and this process checks the inputs and the database.

The database this process loaded for its check travels to each worker once (a message
before its first flight), so no worker reads and repairs the file again.

Each worker takes one flight at a time over a pipe and writes it into a staging folder the
parent made; the parent moves it into place (:mod:`throwcli.batch.commit`). A worker that
dies (killed, out of memory) loses only the flight it held: that flight is reported as an
``error`` and a new worker takes its place.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import subprocess
import sys
import types
from collections import deque
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from multiprocessing.connection import wait
from pathlib import Path

from throwcli.batch.flight import FlightJob, FlightOutcome, preload_database, process_flight

#: Environment of every worker: one Numba, OpenMP and BLAS thread (the batch runs one flight per core).
WORKER_ENV = {"NUMBA_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
#: Seconds the warm-up subprocess may take (a cold cache compiles every kernel: about a minute).
WARM_TIMEOUT_S = 900.0
#: What the forkserver imports before it forks the first worker.
FORKSERVER_PRELOAD = ["throwcli.batch.forkserver_preload"]
#: The forkserver this module started (its pid), if any: one started by someone else has
#: another environment and other modules, and is not used.
_forkserver_pid: list[int | None] = [None]


@contextmanager
def worker_environment() -> Iterator[None]:
    """Set :data:`WORKER_ENV` in this process's environment while worker processes are started.

    A spawned process inherits the environment at its start, so the setting is in place
    before the worker imports anything; this process's own Numba (already configured, if
    imported) is not affected, and the environment is restored afterwards.
    """
    saved = {k: os.environ.get(k) for k in WORKER_ENV}
    os.environ.update(WORKER_ENV)
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def warm_command(job: FlightJob) -> list[str]:
    """The command line of the throwaway warm-up process for ``job``'s options."""
    import json

    from throwcli.io.provenance import json_safe

    spec = {"flight": job.flight, "db": job.db, "options": json_safe(job.options.record())}
    return [sys.executable, "-m", "throwcli.batch.warm", json.dumps(spec)]


def warm_marker(job: FlightJob) -> Path:
    """The file that says the JIT cache is warm for ``job``'s options, as the code and cache stand now.

    Its name is a digest of throwcli's version and source files (size, mtime), the
    interpreter, the Numba version and cache folder, the ``__pycache__`` folders' mtimes
    (a cleared or rewritten cache changes them) and the options, so any change of those
    makes the next batch warm again.
    """
    import hashlib
    import json
    from importlib import metadata

    import throwcli
    from throwcli.batch.kernels import source_digest, state_dir
    from throwcli.io.provenance import json_safe

    pkg = Path(throwcli.__file__).resolve().parent
    try:
        numba_version = metadata.version("numba")
    except metadata.PackageNotFoundError:
        numba_version = None
    h = hashlib.sha256(json.dumps([source_digest(), sys.executable, numba_version, os.environ.get("NUMBA_CACHE_DIR"),
                                   json_safe(job.options.record())]).encode())
    for d in sorted(pkg.rglob("__pycache__")):
        h.update(f"{d.relative_to(pkg)}:{d.stat().st_mtime_ns}\n".encode())
    return state_dir() / h.hexdigest()[:32]


class Warmup:
    """The throwaway warm-up process (:mod:`throwcli.batch.warm`) on the first flight's options.

    Skipped when :func:`warm_marker` says an earlier batch already warmed this code's cache;
    a warm-up that succeeds leaves that marker.

    Parameters
    ----------
    job : FlightJob or None
        The first flight (None: nothing to warm).
    """

    def __init__(self, job: FlightJob | None):
        self.job = job
        self.proc: subprocess.Popen | None = None

    def start(self) -> Warmup:
        """Start the process (unless the cache is known to be warm)."""
        if self.job is None:
            return self
        try:
            if warm_marker(self.job).exists():
                return self
        except OSError:
            pass
        env = dict(os.environ, **WORKER_ENV)
        self.proc = subprocess.Popen(warm_command(self.job), env=env, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                     stderr=subprocess.DEVNULL, start_new_session=True)
        return self

    def finish(self, timeout: float = WARM_TIMEOUT_S) -> None:
        """Wait for it; a failed or stuck one only costs the workers a compile of their own."""
        proc, self.proc = self.proc, None
        if proc is None:
            return
        try:
            rc = proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            rc = None
        finally:
            if proc.poll() is None:  # stuck, or we were interrupted while waiting: it is ours to end
                proc.kill()
                proc.wait()
        if rc == 0:
            try:
                from throwcli.batch.kernels import make_state_dir

                marker = warm_marker(self.job)  # after the warm-up wrote the cache
                make_state_dir()
                marker.touch()
            except OSError:
                pass


def _prepare_worker() -> None:
    """Imports and Numba's CPU target (done already in a worker forked from the server), one Numba thread."""
    from throwcli.batch.preload import prepare

    prepare()
    import numba

    numba.set_num_threads(1)  # starts this worker's threading layer (after the fork)


def _worker_main(conn) -> None:
    """A worker: take (job, stage) from the pipe, send the outcome back, until told to stop.

    A ``("databases", {key: ReferenceDB})`` message gives it the databases the batch's
    process loaded (:func:`throwcli.batch.flight.preload_database`).
    """
    # Ctrl-C reaches the whole process group: the parent alone handles it and ends the workers
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    _prepare_worker()
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            return  # the parent is gone
        if msg is None:
            _record_kernels()
            return
        if msg[0] == "databases":
            for key, db in msg[1].items():
                preload_database(key, db)
            continue
        job, stage = msg
        outcome = process_flight(job, Path(stage))
        try:
            conn.send(outcome)
        except (BrokenPipeError, OSError):
            return


def _record_kernels() -> None:
    """Add the kernels this worker used to the manifest the next batch's server loads (:mod:`throwcli.batch.kernels`)."""
    try:
        from throwcli.batch.kernels import save_manifest

        save_manifest()
    except Exception:  # noqa: BLE001 - a worker's last act must not fail its batch
        pass


@contextmanager
def _plain_main() -> Iterator[None]:
    """No main module for the workers to import while they are started.

    ``multiprocessing`` has each new process run the parent's main script again (as
    ``__mp_main__``) when the parent was started from a file, e.g. the ``throwcli`` console
    script, which imports the whole CLI (Typer, rich, every command) into every worker for
    nothing: a worker's code lives in this module. A main module started with ``-m`` is not
    re-run; nor is a stand-in without a file, which this puts in place for the moment of
    the start.
    """
    main = sys.modules.get("__main__")
    if main is None or getattr(main, "__spec__", None) is not None or getattr(main, "__file__", None) is None:
        yield
        return
    sys.modules["__main__"] = types.ModuleType("__main__")
    try:
        yield
    finally:
        sys.modules["__main__"] = main


def _context():
    """``forkserver`` (started here, with :data:`FORKSERVER_PRELOAD`, the first time), else ``spawn``."""
    if "forkserver" not in mp.get_all_start_methods():
        return mp.get_context("spawn")
    from multiprocessing import forkserver

    server = getattr(forkserver, "_forkserver", None)
    if server is None or not hasattr(server, "_forkserver_pid"):  # pragma: no cover - another multiprocessing
        return mp.get_context("spawn")
    running = server._forkserver_pid
    if running is not None and running != _forkserver_pid[0]:
        return mp.get_context("spawn")  # someone else's server: other modules, another environment
    ctx = mp.get_context("forkserver")
    if running is None:
        ctx.set_forkserver_preload(FORKSERVER_PRELOAD)
        with worker_environment(), _plain_main():
            server.ensure_running()  # starts the server; it imports while this process goes on
        _forkserver_pid[0] = server._forkserver_pid
    return ctx


def start_server() -> None:
    """Start the forkserver now, so that it imports while this process is still starting.

    Called by the ``throwcli`` command as soon as it sees a ``batch`` that will use worker
    processes, before it imports its own modules: the server's imports (the longest part of
    a batch's start-up) then overlap the command's. The pool uses the running server.
    """
    try:
        _context()
    except (OSError, ValueError, RuntimeError):  # pragma: no cover - the pool tries again (or spawns)
        pass


class _Worker:
    def __init__(self, ctx, databases: dict | None = None):
        self.conn, child = ctx.Pipe(duplex=True)
        self.proc = ctx.Process(target=_worker_main, args=(child,), daemon=True, name="throwcli-batch-worker")
        with worker_environment(), _plain_main():
            self.proc.start()
        if ctx.get_start_method() == "forkserver":  # (re)started by this module, in the workers' environment
            from multiprocessing import forkserver

            _forkserver_pid[0] = getattr(getattr(forkserver, "_forkserver", None), "_forkserver_pid", None)
        child.close()
        self.job: tuple[FlightJob, Path] | None = None
        if databases:
            try:
                self.conn.send(("databases", databases))
            except OSError:  # it died at once: the first job's wait reports it
                pass

    def stop(self, timeout: float = 2.0) -> None:
        if self.conn.closed:
            return
        if self.proc.is_alive():
            try:
                self.conn.send(None)
            except OSError:
                pass
            self.proc.join(timeout)
        if self.proc.is_alive():
            self.proc.terminate()
            self.proc.join(timeout)
        if self.proc.is_alive():
            self.proc.kill()
            self.proc.join()
        self.conn.close()


def _died(job: FlightJob, proc) -> FlightOutcome:
    code = proc.exitcode
    how = f"killed by signal {-code}" if code is not None and code < 0 else f"exit code {code}"
    return FlightOutcome(job.name, job.flight, "error", 1, f"{job.flight}: the worker process died ({how}) while analysing it")


def run_inline(jobs: list[FlightJob], new_stage: Callable[[FlightJob], Path],
               done: Callable[[FlightJob, Path, FlightOutcome], None], databases: dict | None = None) -> None:
    """``--jobs 1``: the flights one after another in this process, with one Numba thread.

    No worker to start and no cache to share, so no warm-up; the outputs are the same as a
    pool's (the same :func:`~throwcli.batch.flight.process_flight`). ``databases``: as
    :meth:`LocalPool.run`.
    """
    import numba

    for key, db in (databases or {}).items():
        preload_database(key, db)
    threads = numba.get_num_threads()
    numba.set_num_threads(1)
    try:
        for job in jobs:
            stage = new_stage(job)
            done(job, stage, process_flight(job, stage))
    finally:
        numba.set_num_threads(threads)


class LocalPool:
    """The worker processes of a local batch, started early (while the caller still checks its inputs).

    Parameters
    ----------
    workers : int
        Worker processes to start.
    first : FlightJob or None
        The first flight, whose options the warm-up runs (None: no warm-up).

    Notes
    -----
    Use as a context manager: leaving it (normally, or by an interruption) ends the warm-up
    and every worker.
    """

    def __init__(self, workers: int, first: FlightJob | None):
        self.ctx = None
        self.n = max(1, int(workers))
        self.warmup = Warmup(first)
        self.pool: list[_Worker] = []
        self.databases: dict = {}

    def __enter__(self) -> LocalPool:
        self.warmup.start()
        # the forkserver imports while the warm-up compiles and the caller checks its inputs;
        # without one, the spawned workers start (and import) now, for the same reason
        self.ctx = _context()
        if self.ctx.get_start_method() != "forkserver":
            self.pool = [_Worker(self.ctx) for _ in range(self.n)]
        return self

    def __exit__(self, exc_type, *exc) -> None:
        self.close(hurry=exc_type is not None)

    def close(self, hurry: bool = False) -> None:
        """End the warm-up and every worker (``hurry``: without waiting for a flight they hold)."""
        self.warmup.finish(timeout=0)  # interrupted during the warm-up: ended, and no marker
        for w in self.pool:
            # after an error or an interruption the workers' work is not wanted: no waiting
            w.stop(timeout=0.2 if hurry else 2.0)
        self.pool = []

    def _replace(self, i: int) -> _Worker:
        self.pool[i].stop()
        self.pool[i] = _Worker(self.ctx, self.databases)
        return self.pool[i]

    def run(self, jobs: list[FlightJob], new_stage: Callable[[FlightJob], Path],
            done: Callable[[FlightJob, Path, FlightOutcome], None], databases: dict | None = None) -> None:
        """Analyse ``jobs``, one at a time per worker; ``done`` is called per flight as it finishes.

        A worker that dies loses the flight it held (reported through ``done`` as an
        ``error``) and is replaced.

        Parameters
        ----------
        jobs, new_stage, done
            As :func:`run_local`.
        databases : dict, optional
            :func:`throwcli.batch.flight.database_key` -> ReferenceDB loaded by this process:
            sent to every worker once, before its first flight.
        """
        self.databases = dict(databases or {})
        self.warmup.finish()
        if not self.pool:  # forked from the server now that it has imported (and the cache is warm)
            self.pool = [_Worker(self.ctx, self.databases) for _ in range(self.n)]
        elif self.databases:
            for w in self.pool:
                try:
                    w.conn.send(("databases", self.databases))
                except OSError:
                    pass
        pool = self.pool
        queue = deque(jobs)
        while queue or any(w.job is not None for w in pool):
            for i, w in enumerate(pool):
                if w.job is None and queue:
                    if not w.proc.is_alive():  # died while idle: nothing lost, a new one takes its place
                        w = self._replace(i)
                    job = queue.popleft()
                    stage = new_stage(job)
                    w.job = (job, stage)
                    try:
                        w.conn.send((job, str(stage)))
                    except OSError:  # it died just now: the wait below reports the flight as lost with it
                        pass
            busy = [w for w in pool if w.job is not None]
            ready = wait([w.conn for w in busy] + [w.proc.sentinel for w in busy])
            for w in busy:
                if w.job is None or (w.conn not in ready and w.proc.sentinel not in ready):
                    continue
                job, stage = w.job
                outcome = None
                if w.conn in ready:
                    try:
                        outcome = w.conn.recv()
                    except (EOFError, OSError):
                        outcome = None
                w.job = None
                if outcome is None:  # the worker died with the flight
                    w.proc.join(5)
                    outcome = _died(job, w.proc)
                    self._replace(pool.index(w))
                done(job, stage, outcome)


def run_local(jobs: list[FlightJob], workers: int, new_stage: Callable[[FlightJob], Path],
              done: Callable[[FlightJob, Path, FlightOutcome], None], warm: bool = True) -> None:
    """Analyse ``jobs`` in ``workers`` spawned processes; ``done`` is called in this process per flight.

    Parameters
    ----------
    jobs : list of FlightJob
    workers : int
        Worker processes (at most one per job); 1 runs the flights in this process
        (:func:`run_inline`).
    new_stage : callable(job) -> Path
        Makes the staging folder a flight is written into.
    done : callable(job, stage, outcome)
        Called as each flight finishes, in the order they finish (commits the folder).
    warm : bool
        Warm the JIT cache in a throwaway subprocess first.

    Notes
    -----
    An interruption (``KeyboardInterrupt``) ends every worker before it propagates; the
    flights already passed to ``done`` are complete, the others are not written.
    """
    if not jobs:
        return
    if int(workers) == 1:
        run_inline(jobs, new_stage, done)
        return
    with LocalPool(min(int(workers), len(jobs)), jobs[0] if warm else None) as pool:
        pool.run(jobs, new_stage, done)
