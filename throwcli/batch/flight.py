"""One flight of a batch: detect, then predict, into a staging folder, with its ``run.json``.

:func:`process_flight` is what every worker runs (a local process, a Dask worker): it
writes exactly what ``throwcli detect FLIGHT --out D`` and then ``throwcli predict
D/tracks.csv --db DB --out D`` write (the same library calls and table writers; the flight's
own ``flight.toml`` gives the frame rate and catch zone, its ``truth.csv`` the errors), plus
``run.json`` last. The caller moves the folder into place (:mod:`throwcli.batch.commit`), so a
flight folder under the batch's output is either complete or absent.

A flight whose input is invalid becomes a :class:`FlightOutcome` with a status and one line
of reason; it never raises (only an interruption does).
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from pathlib import Path

from throwcli import config
from throwcli.config import DetectParams
from throwcli.errors import InputError, ParameterError
from throwcli.io.atomic import write_csv
from throwcli.io.provenance import file_digest, run_record, same_run, write_run_json
from throwcli.predict.inputs import flight_fps, predict_params

#: The verb recorded in every flight's run.json.
COMMAND = "batch"
#: Status of a flight in ``batch_summary.csv``: ``ok`` (every output written, exit 0),
#: ``input_problems`` (every output written, some frames had bad input data: exit 3, as
#: ``detect``), ``physics_off`` (``--strict`` and the track fails the physics check: exit 3),
#: ``failed`` (the flight could not be analysed: its flight.toml, calibration or track is
#: invalid; exit 3, or 2 for a parameter its flight.toml cannot satisfy), ``error`` (an
#: internal error or a worker process that died: exit 1), ``pending`` (not analysed yet:
#: an interrupted batch).
FLIGHT_STATUSES: tuple[str, ...] = ("ok", "input_problems", "physics_off", "failed", "error", "pending")
#: Statuses whose outputs are complete and reproducible: run.json says ``finished`` and
#: ``--resume`` skips them.
FINISHED_STATUSES = ("ok", "input_problems", "physics_off")
#: The prediction's options a batch takes (catch zone: None = the flight's own, else the default).
PREDICT_OPTIONS = ("k", "mode", "out_of_range_pct", "weighted", "fit_weights", "subframe", "min_observed", "t_move",
                   "catch_centre", "catch_radius", "method")


def predict_defaults() -> dict:
    """The prediction options of a batch as ``throwcli predict`` defaults them (:data:`PREDICT_OPTIONS`)."""
    return {"k": config.KNN_K, "mode": config.KNN_MODE, "out_of_range_pct": config.KNN_OUT_OF_RANGE_PCT,
            "weighted": False, "fit_weights": False, "subframe": True, "min_observed": config.MIN_OBSERVED,
            "t_move": config.T_MOVE_S, "catch_centre": None, "catch_radius": None, "method": config.PREDICT_METHOD}


@dataclass(frozen=True)
class BatchOptions:
    """What every flight of a batch is analysed with.

    Attributes
    ----------
    detect : DetectParams
        Detection parameters as given (resolved against each flight's flight.toml).
    predict : dict or None
        The prediction's options (:data:`PREDICT_OPTIONS`; ``catch_centre``/``catch_radius``
        None: the flight's catch zone, else the default); None: no prediction.
    resample : str
        Resampling of database trajectories recorded at another rate.
    strict : bool
        A track that fails the physics check fails its flight (exit 3).
    """

    detect: DetectParams = field(default_factory=lambda: DetectParams(threshold_mode="default"))
    predict: dict | None = field(default_factory=lambda: predict_defaults())
    resample: str = config.DB_RESAMPLE
    strict: bool = False

    def record(self) -> dict:
        """The options as run.json records them (and ``--resume`` compares them)."""
        return {"detect": dataclasses.asdict(self.detect), "predict": None if self.predict is None else dict(self.predict),
                "resample": self.resample, "strict": self.strict}


@dataclass
class FlightJob:
    """One flight to analyse.

    Attributes
    ----------
    flight : str
        The flight folder.
    name : str
        Its output folder's name under the batch's output.
    options : BatchOptions
    db : str or None
        The reference database (None with no prediction).
    db_digest : dict or None
        :func:`throwcli.io.provenance.file_digest` of ``db``, made once for the batch.
    final_dir : str
        Where the flight's folder will be (named in messages instead of the staging folder).
    previous : dict or None
        The run.json already in ``final_dir`` (``--resume``): the flight is skipped when it
        finished with the same options and input bytes.
    """

    flight: str
    name: str
    options: BatchOptions
    db: str | None
    db_digest: dict | None
    final_dir: str
    previous: dict | None = None


@dataclass
class FlightOutcome:
    """What became of one flight (one row of ``batch_summary.csv``, see :func:`summary_row`).

    Attributes
    ----------
    name, flight : str
        Output name and the flight folder.
    status : str
        One of :data:`FLIGHT_STATUSES`.
    exit_code : int
        What ``detect`` / ``predict`` would have exited with for this flight.
    reason : str
        One line (empty for ``ok``).
    row : dict
        The flight's figures (frames, counts, errors, verdict, seconds).
    resumed : bool
        Skipped by ``--resume``: the outputs in place are from an earlier run.
    files : list of str
        The files written into the staging folder.
    warnings : list of str
        Lines ``detect``/``predict`` would have printed as warnings.
    """

    name: str
    flight: str
    status: str
    exit_code: int
    reason: str = ""
    row: dict = field(default_factory=dict)
    resumed: bool = False
    files: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    #: file name -> bytes, filled only where the folder travels (a Dask worker to its client)
    payload: dict[str, bytes] | None = None
    #: digests of the flight folder (and the database), as its run.json records them
    inputs: list[dict] = field(default_factory=list)


#: A worker's databases already loaded: :func:`database_key` -> ReferenceDB.
_DB_CACHE: dict = {}


def database_key(db: str | None, digest: dict | None, fps: float, resample: str) -> tuple:
    """What identifies a loaded database: its path, the bytes it had (size, SHA-256), the rate and resampling."""
    d = digest or {}
    return (db, d.get("size"), d.get("sha256"), float(fps), resample)


def preload_database(key: tuple, db) -> None:
    """Give this process a database already loaded elsewhere (the batch's own process, which
    checked it), so that its flights do not read and repair the file again.

    Parameters
    ----------
    key : tuple
        :func:`database_key` of what ``db`` was loaded from and at.
    db : ReferenceDB
        Exactly what ``load_database(path, fps, resample)`` returns for that key.
    """
    _DB_CACHE[key] = db


def _database(job: FlightJob, fps: float):
    from throwcli.io.database import load_database

    key = database_key(job.db, job.db_digest, fps, job.options.resample)
    db = _DB_CACHE.get(key)
    if db is None:
        if len(_DB_CACHE) >= 8:  # flights at many frame rates: keep a few
            _DB_CACHE.pop(next(iter(_DB_CACHE)))
        db = _DB_CACHE[key] = load_database(job.db, fps=fps, resample=job.options.resample)
    return db


def _summary_figures(result) -> dict:
    s = result.summary
    inputs = s.input_problem_frames
    return {
        "frames": s.frames, "frames_ok": s.ok, "frames_input_problem": inputs,
        "frames_not_found": s.frames - s.ok - inputs,
        "statuses": ";".join(f"{k}={v}" for k, v in sorted(s.failed.items())),
        "median_residual_px": s.median_residual_px, "tracking_error_mm": s.tracking_error_mm,
        "error_median_mm": s.error_median_mm, "error_p95_mm": s.error_p95_mm,
        "physics": s.gravity.verdict if s.gravity is not None else "",
    }


def _prediction_figures(res, errs) -> dict:
    import numpy as np

    out = {"predictions": len(res.predictions),
           "first_catchable": res.first_catchable.observed if res.first_catchable is not None else None}
    if errs is not None and len(errs):
        end = errs["end_error"].to_numpy(dtype=float)
        end = end[np.isfinite(end)]
        out["pred_end_error_median_mm"] = float(np.median(end) * 1e3) if end.size else None
        last = errs.dropna(subset=["end_error"])
        out["pred_end_error_last_mm"] = float(last["end_error"].iloc[-1] * 1e3) if len(last) else None
    return out


def process_flight(job: FlightJob, stage: Path, progress=None) -> FlightOutcome:
    """Analyse one flight into ``stage`` (an empty folder): tracks, predictions, run.json.

    Parameters
    ----------
    job : FlightJob
    stage : Path
        The folder to write into; its path is replaced by ``job.final_dir`` in messages.
    progress : callable(done, total), optional
        Frames detected so far.

    Returns
    -------
    FlightOutcome
        ``resumed`` when ``job.previous`` is a finished run with the same options and input
        bytes (nothing is written then).
    """
    from throwcli.io.flight import load_flight

    started = time.time()
    t0 = time.perf_counter()
    flight = Path(job.flight)
    options = job.options.record()
    warnings: list[str] = []
    row: dict = {}
    try:
        digests = [file_digest(flight)] + ([dict(job.db_digest)] if job.db_digest is not None else [])
    except OSError as exc:
        reason = f"{flight}: " + ("no such flight folder" if isinstance(exc, FileNotFoundError) else f"cannot read ({exc.strerror or exc})")
        return FlightOutcome(job.name, job.flight, "failed", InputError.exit_code, reason, {"seconds": time.perf_counter() - t0})
    if job.previous is not None and same_run(job.previous, COMMAND, options, digests):
        prev = job.previous.get("extra") or {}
        return FlightOutcome(job.name, job.flight, prev.get("status", "ok"), int(job.previous.get("exit_code", 0)),
                             prev.get("reason", ""), dict(prev.get("row") or {}), resumed=True, inputs=digests)

    status, code, reason = "ok", 0, ""
    try:
        fl = load_flight(flight)
        warnings += list(fl.warnings)
        if job.options.detect.background and not fl.has_background:
            warnings.append(f"{fl.path}: no background images; detecting without background subtraction")
        result = _detect(fl, job.options.detect, progress)
        write_csv(result.tracks, stage / "tracks.csv")
        row.update(_summary_figures(result))
        g = result.summary.gravity
        if not result.world:
            warnings.append(f"{fl.path / fl.settings.calibration}: no world transform (T_world_left): positions are in the left camera's frame")
        if g is not None and g.verdict == "off" and not job.options.strict:
            warnings.append(f"{fl.path}: physics check: {g.reason}")
        if result.summary.input_problems:
            status, code, reason = "input_problems", InputError.exit_code, "; ".join(result.summary.input_problems)
        elif job.options.strict and g is not None and g.verdict == "off":
            status, code, reason = "physics_off", InputError.exit_code, f"{fl.path}: physics check: {g.reason}"
        if job.options.predict is not None:
            row.update(_predict(job, fl, stage, warnings))
    except InputError as exc:
        status, code, reason = "failed", exc.exit_code, str(exc)
    except ParameterError as exc:
        # the options were checked before the batch: what fails now is what a flight.toml asks for
        status, code, reason = "failed", 2, f"{flight}: {exc.param} {exc.problem}"
    except (KeyboardInterrupt, SystemExit):
        raise
    except MemoryError:
        status, code, reason = "error", 1, f"{flight}: out of memory"
    except Exception as exc:  # one flight's bug must not stop the batch; reported as an internal error
        status, code, reason = "error", 1, f"internal error: {type(exc).__name__}: {exc}"
    reason = " ".join(reason.replace(str(stage), job.final_dir).split())
    warnings = [w.replace(str(stage), job.final_dir) for w in warnings]
    row["seconds"] = time.perf_counter() - t0
    files = sorted(p.name for p in stage.iterdir() if p.is_file())
    extra = {"status": status, "reason": reason, "row": row, "flight": job.flight, "db": job.db,
             "outputs": files, "warnings": warnings, **_threads()}
    record = run_record(COMMAND, options, digests, started=started, ended=time.time(),
                        status="finished" if status in FINISHED_STATUSES else "failed", exit_code=code, extra=extra)
    write_run_json(stage, record)
    return FlightOutcome(job.name, job.flight, status, code, reason, row, files=files + ["run.json"], warnings=warnings,
                         inputs=digests)


def _threads() -> dict:
    """The Numba threads this flight ran with, and the pool size the process started with."""
    import sys

    numba = sys.modules.get("numba")
    if numba is None:
        return {}
    return {"numba_threads": int(numba.get_num_threads()), "numba_pool_threads": int(numba.config.NUMBA_NUM_THREADS)}


def _detect(fl, params: DetectParams, progress):
    from throwcli.detect.flight import detect_flight

    return detect_flight(fl, params, progress=progress)


def _predict(job: FlightJob, fl, stage: Path, warnings: list[str]) -> dict:
    """``throwcli predict D/tracks.csv --db DB --out D`` with the flight's settings and truth."""
    from throwcli.io.tracks import load_observation, load_truth
    from throwcli.predict.progressive import predict_progressive
    from throwcli.predict.tables import prediction_errors, result_tables

    toml = fl.path / "flight.toml"
    rate = flight_fps(fl.settings, toml)
    params = predict_params(job.options.predict, fl.settings, toml)
    obs = load_observation(stage / "tracks.csv", rate)
    warnings += list(obs.warnings)
    ref = _database(job, obs.fps)
    if len(obs) < params.min_observed:
        raise InputError(obs.source, f"only {len(obs)} frames with a position span; --min-observed is {params.min_observed}")
    truth_path = fl.path / "truth.csv"
    true = load_truth(truth_path) if truth_path.is_file() else None
    res = predict_progressive(obs, ref, params)
    pred_df, match_df, icpt_df = result_tables(res)
    write_csv(pred_df, stage / "predictions.csv")
    write_csv(match_df, stage / "matches.csv")
    write_csv(icpt_df, stage / "intercept.csv")
    errs = None
    if true is not None:
        errs = prediction_errors(res, true)
        write_csv(errs, stage / "prediction_errors.csv")
    return _prediction_figures(res, errs)


def read_payload(stage: Path, outcome: FlightOutcome) -> FlightOutcome:
    """``outcome`` with the bytes of its files, for a folder written far from its destination."""
    outcome.payload = {name: (stage / name).read_bytes() for name in outcome.files if (stage / name).is_file()}
    return outcome

