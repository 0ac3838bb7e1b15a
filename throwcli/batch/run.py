"""``throwcli batch``: many flights, each detected and predicted, in parallel, resumable.

:func:`run_batch` expands the inputs (:mod:`throwcli.batch.inputs`), checks the reference
database once, and hands one :class:`~throwcli.batch.flight.FlightJob` per flight to the
local worker processes (:mod:`throwcli.batch.pool`) or to Dask (:mod:`throwcli.batch.dask_run`).
As each flight finishes, this process moves its folder into place whole
(:mod:`throwcli.batch.commit`) and rewrites ``batch_summary.csv``; an interruption leaves
the finished flights complete, removes the unfinished ones' staging folders and writes the
summary with the rest ``pending``.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from contextlib import nullcontext
from dataclasses import dataclass, field
from pathlib import Path

from throwcli import config
from throwcli.batch.commit import Stages, write_payload
from throwcli.batch.flight import BatchOptions, FlightJob, FlightOutcome
from throwcli.batch.inputs import expand_inputs, flight_name
from throwcli.batch.summary import SUMMARY_NAME, pending, write_summary
from throwcli.errors import InputError, ParameterError
from throwcli.io.atomic import clean_stale
from throwcli.io.provenance import RUN_JSON, file_digest, read_run_json

#: Shortest interval (s) between two rewrites of batch_summary.csv while flights finish.
SUMMARY_INTERVAL_S = 1.0
#: Name of the overview figure (``--plots``).
OVERVIEW_NAME = "batch_overview.png"


@dataclass
class BatchRequest:
    """One ``throwcli batch`` run.

    Attributes
    ----------
    inputs : list of str
        Flight folders, folders of flights, glob patterns.
    out : Path
        The output folder: ``<out>/<flight>/`` per flight and ``batch_summary.csv``.
    from_list : Path, optional
        A file with one flight (or pattern) a line.
    db : Path, optional
        The reference database (default: the bundled one, :func:`throwcli.config.bundled_file`).
    options : BatchOptions
        ``options.predict`` None: detection only.
    jobs : int, optional
        Worker processes (default: the number of cores).
    resume : bool
        Skip flights whose run.json says they finished with the same options and inputs.
    dask : bool
        Run on ``dask.distributed`` (``dask_address`` None: an embedded LocalCluster).
    dask_address : str, optional
        The scheduler, e.g. ``tcp://head:8786``.
    plots : bool
        Write the overview figure.
    warm : bool
        Warm the JIT cache in a throwaway process before the workers start.
    """

    inputs: list[str]
    out: Path
    from_list: Path | None = None
    db: Path | None = None
    options: BatchOptions = field(default_factory=BatchOptions)
    jobs: int | None = None
    resume: bool = False
    dask: bool = False
    dask_address: str | None = None
    plots: bool = False
    warm: bool = True


@dataclass
class BatchResult:
    """What :func:`run_batch` did: every flight's outcome (input order) and the files written."""

    outcomes: list[FlightOutcome]
    summary: Path
    plots: list[Path]
    wall_s: float
    warnings: list[str]
    startup_s: float = 0.0

    @property
    def exit_code(self) -> int:
        """1 if a flight met an internal error, else 3 if any failed, else 0."""
        codes = [o.exit_code for o in self.outcomes]
        if 1 in codes:
            return 1
        return 3 if any(c != 0 for c in codes) else 0

    @property
    def frames(self) -> int:
        """Frames analysed by this run (resumed flights not counted)."""
        return sum(int(o.row.get("frames") or 0) for o in self.outcomes if not o.resumed)

    def count(self, status: str) -> int:
        """How many flights ended with ``status``."""
        return sum(1 for o in self.outcomes if o.status == status)


def default_jobs() -> int:
    """The number of cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def check_database(db: Path, resample: str | None = None) -> dict:
    """Read the database once before the work (a bad one would fail every flight); its digest.

    See :func:`load_checked_database` (this is its first half).
    """
    return load_checked_database(db, resample)[0]


def load_checked_database(db: Path, resample: str | None = None):
    """The database's digest and the database, loaded at its own rate, as a check before the work.

    Parameters
    ----------
    db : Path
    resample : str, optional
        The batch's resampling of trajectories recorded at another rate.

    Returns
    -------
    digest : dict
        :func:`throwcli.io.provenance.file_digest` of the file, taken before it is read.
    ref : ReferenceDB
        ``load_database(db, resample=resample)``: at the database's own (median) rate, which is
        what ``load_database(db, fps=ref.fps, resample=resample)`` gives for flights at that rate.

    Raises
    ------
    InputError
        The database is missing or invalid (one line naming the file and the problem).
    """
    from throwcli.io.database import load_database

    if not db.is_file():
        raise InputError(db, "no such file" if not db.exists() else "is not a file")
    digest = file_digest(db)
    return digest, load_database(db, resample=resample)


def shipped_databases(request: BatchRequest, db: Path | None, digest: dict | None, ref) -> dict:
    """The databases the workers get from this process instead of reading the file again.

    One entry, keyed as :func:`throwcli.batch.flight.database_key` for flights at the
    database's own rate (a flight at another rate loads its resampled copy itself).
    """
    if db is None or ref is None or ref.fps is None:
        return {}
    from throwcli.batch.flight import database_key

    return {database_key(str(db), digest, ref.fps, request.options.resample): ref}


def resolve_inputs(request: BatchRequest) -> tuple[list[Path], list[str], Path | None]:
    """The flights of a request (expanded, each once), the warnings, and the database path (None: no prediction)."""
    if request.jobs is not None and int(request.jobs) < 1:
        raise ParameterError("jobs", f"must be at least 1; got {request.jobs}")
    flights, warnings = expand_inputs(request.inputs, request.from_list)
    db = None
    if request.options.predict is not None:
        db = Path(request.db) if request.db is not None else config.bundled_file(config.BUNDLED_DB)
        if db is None:
            raise ParameterError("db", f"is needed: this installation has no bundled {config.BUNDLED_DB}")
    return flights, warnings, db


def make_jobs(request: BatchRequest, flights: list[Path], db: Path | None, db_digest: dict | None) -> list[FlightJob]:
    """One job per flight (with its earlier run.json under ``--resume``)."""
    out = Path(request.out)
    jobs = []
    for p in flights:
        name = flight_name(p)
        final = out / name
        prev = read_run_json(final) if request.resume else None
        jobs.append(FlightJob(str(p), name, request.options, None if db is None else str(db), db_digest, str(final), prev))
    return jobs


def plan(request: BatchRequest) -> tuple[list[FlightJob], list[str]]:
    """The jobs of a request (inputs expanded, database checked, earlier run.json read for resume).

    Returns
    -------
    jobs : list of FlightJob
    warnings : list of str
    """
    flights, warnings, db = resolve_inputs(request)
    return make_jobs(request, flights, db, check_database(db, request.options.resample) if db is not None else None), warnings


def run_batch(request: BatchRequest, on_outcome: Callable[[FlightOutcome], None] | None = None,
              on_start: Callable[[int], None] | None = None) -> BatchResult:
    """Analyse every flight of ``request``; see the module's docstring.

    Parameters
    ----------
    request : BatchRequest
    on_outcome : callable(FlightOutcome), optional
        Called in this process as each flight finishes (progress, one line per failure).
    on_start : callable(int), optional
        Called with the number of flights once the inputs are expanded and checked.

    Returns
    -------
    BatchResult

    Raises
    ------
    InputError
        Nothing to analyse, an unreadable list or database, an unusable output folder.
    ParameterError
        ``jobs`` below 1, two flights with one name (``flights``).
        (``dask``) Dask requested without ``dask.distributed`` installed.
    """
    t0 = time.perf_counter()
    flights, warnings, db = resolve_inputs(request)
    workers = min(default_jobs() if request.jobs is None else int(request.jobs), len(flights))
    out = Path(request.out)
    pool = None
    if not request.dask and workers > 1:
        from throwcli.batch.pool import LocalPool

        # the workers start (and import, and the warm-up compiles) while the database is checked
        first = make_jobs(request, flights[:1], db, None)[0]
        pool = LocalPool(workers, first if request.warm else None)
    with pool if pool is not None else nullcontext():
        digest, ref = load_checked_database(db, request.options.resample) if db is not None else (None, None)
        jobs = make_jobs(request, flights, db, digest)
        databases = shipped_databases(request, db, digest, ref)
        out.mkdir(parents=True, exist_ok=True)
        clean_stale(out)
        outcomes = {j.name: pending(j.name, j.flight) for j in jobs}
        order = [j.name for j in jobs]
        stages = Stages(out)
        last_write = [0.0]
        first_done = [None]

        def rows() -> list[FlightOutcome]:
            return [outcomes[n] for n in order]

        def done(job: FlightJob, stage: Path, outcome: FlightOutcome) -> None:
            if first_done[0] is None:
                first_done[0] = time.perf_counter()
            if outcome.payload is not None:
                write_payload(stage, outcome.payload)
                outcome.payload = None
            if not outcome.resumed and (stage / RUN_JSON).is_file():
                stages.commit(stage, Path(job.final_dir))
            else:  # skipped, or its worker died mid-write: whatever it wrote is not a flight folder
                stages.discard(stage)
            outcomes[job.name] = outcome
            now = time.perf_counter()
            if now - last_write[0] >= SUMMARY_INTERVAL_S:
                write_summary(rows(), out)
                last_write[0] = now
            if on_outcome is not None:
                on_outcome(outcome)

        def new_stage(job: FlightJob) -> Path:
            return stages.new(job.name)

        if on_start is not None:
            on_start(len(jobs))
        try:
            write_summary(rows(), out)
            if request.dask:
                from throwcli.batch.dask_run import run_dask

                run_dask(jobs, request.dask_address, workers, new_stage, done, warm=request.warm, databases=databases)
            elif pool is not None:
                pool.run(jobs, new_stage, done, databases=databases)
            else:
                from throwcli.batch.pool import run_inline

                run_inline(jobs, new_stage, done, databases=databases)
        except BaseException:
            if pool is not None:
                pool.close(hurry=True)  # no worker may write into a staging folder any more
            raise
        finally:
            stages.discard_all()
            clean_stale(out)  # staging folders of workers that were ended
            write_summary(rows(), out)
    plots = []
    if request.plots:
        from throwcli.batch.plots import plot_overview

        plots.append(plot_overview(rows(), out / OVERVIEW_NAME))
    wall = time.perf_counter() - t0
    return BatchResult(rows(), out / SUMMARY_NAME, plots, wall, warnings,
                       startup_s=(first_done[0] - t0) if first_done[0] is not None else wall)
