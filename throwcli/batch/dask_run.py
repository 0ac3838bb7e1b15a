"""``throwcli batch --dask``: the same flights on ``dask.distributed`` (optional extra ``throwcli[dask]``).

Without an address an embedded ``LocalCluster`` is started (one single-threaded worker
process per job, spawned, with :data:`~throwcli.batch.pool.WORKER_ENV` in its environment);
with one, the flights go to that scheduler's workers. Each task analyses one flight into a
temporary folder on its worker's local disk and returns the files' bytes with its outcome;
this process (the client) writes them and moves the flight into place, as the local pool
does, so a lost worker loses no finished flight (Dask reruns the lost task elsewhere).

Numba on the workers: Dask's nanny limits OpenMP/MKL/OpenBLAS threads but not Numba's, so
:class:`ThrowcliWorkerPlugin` sets ``NUMBA_NUM_THREADS=1`` before any task imports Numba (and
each task also calls ``numba.set_num_threads(1)``); on a remote cluster it points
``NUMBA_CACHE_DIR`` at the node's local temporary folder (concurrent writers to one cache
are safe only where file replacement is atomic, which shared cluster filesystems may not
give) and warms that cache once per node, under a file lock, with the batch's first flight.
"""

from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path

from throwcli.batch.flight import FlightJob, FlightOutcome, preload_database, process_flight, read_payload
from throwcli.batch.pool import WORKER_ENV, Warmup, warm_command
from throwcli.errors import ParameterError

#: The extra that installs Dask.
EXTRA = "throwcli[dask]"


#: Dask settings of the embedded LocalCluster (an existing cluster keeps its own).
LOCAL_CLUSTER_CONFIG = {"distributed.worker.profile.enabled": False}
#: seconds to wait for a given scheduler before the batch gives up (exit 2)
DASK_CONNECT_TIMEOUT_S = 10


def require_dask():
    """``dask.distributed``, or a ParameterError (``dask``) naming the extra to install.

    Raises
    ------
    ParameterError
        ``dask.distributed`` cannot be imported.
    """
    try:
        import distributed
    except ImportError:
        raise ParameterError("dask", f"needs dask.distributed, which is not installed: pip install '{EXTRA}'") from None
    return distributed


def node_cache_dir() -> Path:
    """The Numba cache folder of a remote Dask worker: on this node's local temporary disk."""
    return Path(tempfile.gettempdir()) / f"throwcli-numba-cache-{os.getuid() if hasattr(os, 'getuid') else 'user'}"


def _warm_once_per_node(job: FlightJob) -> None:
    """Warm this node's Numba cache with ``job``'s options, once per node (a lock and a marker)."""
    import fcntl

    cache = Path(os.environ.get("NUMBA_CACHE_DIR") or node_cache_dir())
    cache.mkdir(parents=True, exist_ok=True)
    from throwcli import __version__
    from throwcli.io.provenance import git_revision, json_safe, library_versions

    key = hashlib.sha256(json.dumps([__version__, git_revision(), library_versions(), sys.executable,
                                     json_safe(job.options.record())], sort_keys=True).encode()).hexdigest()[:16]
    marker = cache / f".throwcli-warm-{key}"
    if marker.exists():
        return
    with open(cache / ".throwcli-warm.lock", "a+") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)  # the node's other workers wait here for the one warming
        if marker.exists():
            return
        env = dict(os.environ, **WORKER_ENV, NUMBA_CACHE_DIR=str(cache))
        rc = subprocess.run(warm_command(job), env=env, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL).returncode
        if rc == 0:
            marker.touch()


def _make_plugin(job: FlightJob | None, remote: bool):
    from distributed.diagnostics.plugin import WorkerPlugin

    class ThrowcliWorkerPlugin(WorkerPlugin):
        """One Numba thread per worker; on a remote cluster a node-local, pre-warmed Numba cache."""

        name = "throwcli-batch"

        def __init__(self, job, remote):
            self.job = job
            self.remote = remote

        def setup(self, worker):
            os.environ.update(WORKER_ENV)
            if self.remote and "NUMBA_CACHE_DIR" not in os.environ and "numba" not in sys.modules:
                os.environ["NUMBA_CACHE_DIR"] = str(node_cache_dir())
            if self.remote and self.job is not None:
                try:
                    _warm_once_per_node(self.job)
                except Exception:  # a failed warm-up only means this worker compiles itself
                    pass

    return ThrowcliWorkerPlugin(job, remote)


def dask_task(job: FlightJob, databases: dict | None = None) -> FlightOutcome:
    """One flight on a Dask worker: analysed into a local temporary folder, files returned as bytes.

    ``databases``: loaded by the client (:func:`throwcli.batch.flight.preload_database`),
    scattered to every worker once.
    """
    import numba

    for key, db in (databases or {}).items():
        preload_database(key, db)
    numba.set_num_threads(1)  # per thread: the task runs in the worker's executor thread
    with tempfile.TemporaryDirectory(prefix="throwcli-batch-") as tmp:
        outcome = process_flight(job, Path(tmp))
        return read_payload(Path(tmp), outcome) if not outcome.resumed else outcome


def run_dask(jobs: list[FlightJob], address: str | None, workers: int, new_stage: Callable[[FlightJob], Path],
             done: Callable[[FlightJob, Path, FlightOutcome], None], warm: bool = True, databases: dict | None = None) -> None:
    """Analyse ``jobs`` on Dask; ``done`` is called in this process per flight, as they finish.

    Parameters
    ----------
    jobs : list of FlightJob
    address : str or None
        Scheduler address; None starts an embedded LocalCluster of ``workers`` processes.
    workers : int
        Worker processes of the embedded cluster.
    new_stage, done : callable
        As :func:`throwcli.batch.pool.run_local`.
    warm : bool
        Warm the JIT cache first (locally before the embedded cluster starts; once per node
        of a remote cluster).
    databases : dict, optional
        As :meth:`throwcli.batch.pool.LocalPool.run`: scattered to every worker once.
    """
    require_dask()
    import logging

    import dask
    from distributed import Client, LocalCluster, as_completed

    if not jobs:
        return
    cluster = None
    warmup = Warmup(jobs[0] if (warm and address is None) else None).start()
    futures = []
    try:
        if address is None:
            # no dashboard, so no use for the workers' statistical profiler (a thread sampling
            # every task's stack every 10 ms): off, on the cluster this process starts only
            with dask.config.set(LOCAL_CLUSTER_CONFIG):
                cluster = LocalCluster(n_workers=max(1, min(int(workers), len(jobs))), threads_per_worker=1, processes=True,
                                       dashboard_address=None, silence_logs=logging.ERROR,
                                       env=dict(WORKER_ENV, DASK_DISTRIBUTED__WORKER__PROFILE__ENABLED="False"))
            client = Client(cluster)
        else:
            try:
                client = Client(address, timeout=DASK_CONNECT_TIMEOUT_S)
            except (OSError, TimeoutError) as exc:  # nothing listens there: the option's fault, not a bug
                raise ParameterError("dask_address", f"cannot reach a Dask scheduler at {address} ({' '.join(str(exc).split())})") from None
        with client:
            warmup.finish()
            client.register_plugin(_make_plugin(jobs[0] if warm else None, remote=address is not None))
            by_key = {}
            shipped = client.scatter([databases], broadcast=True)[0] if databases else None
            for job in jobs:
                fut = client.submit(dask_task, job, shipped, pure=False, key=f"throwcli-batch-{job.name}-{os.urandom(4).hex()}")
                by_key[fut.key] = job
                futures.append(fut)
            for fut in as_completed(futures):
                job = by_key[fut.key]
                try:
                    outcome = fut.result()
                except Exception as exc:  # the task was lost with its workers (KilledWorker) or raised
                    outcome = FlightOutcome(job.name, job.flight, "error", 1,
                                            f"{job.flight}: the Dask task failed ({type(exc).__name__}: {exc})")
                done(job, new_stage(job), outcome)
    finally:
        warmup.finish(timeout=0)
        for f in futures:
            f.release()
        if cluster is not None:
            cluster.close()
