"""Evaluation of the flight prediction: leave-one-out over the database and flights with truth.

Queries
-------
- ``loo``: each database trajectory (evenly subsampled to ``max_queries``) is observed for its
  first n positions and predicted from all the *other* trajectories; its own remaining
  positions are the truth.
- ``truth``: each flight's ``truth.csv`` positions as the observation (the ideal detector).
- ``tracks``: where ``<tracks_dir>/<flight>/tracks.csv`` exists (from ``throwcli detect``;
  ``tracks_dir`` defaults to ``results``, relative to the current directory), the detected
  positions on the truth's frame grid (NaN where detection failed), scored against the
  truth; a flight without one gets a warning that its ``tracks`` source is skipped.

Metrics (metres)
----------------
- ``end``: distance between the predicted and the true position at the query's last frame.
- ``intercept``: distance between the predicted position at the time the *true* path enters
  the catch zone and the true entry point; only for queries whose true entry lies after the
  n-th frame (others are not counted).

For every (method, n, metric): the median and 95th percentile over queries, ``coverage`` =
answered queries / applicable queries (an answer is a finite predicted position), ``queries``
= applicable queries.

Methods: k-NN (positions and deltas, k = 1, 3, 5, unweighted and weighted, P_or 0 and 20),
named ``knn-<mode>-k<k>-<u|w>-or<P>``; deltas with weights fitted to the observed window
(``knn-deltas-k<k>-fit-or20``, k = 5, 8, 12, see :func:`throwcli.predict.weights.fit_weights`);
and the baselines ``poly2``, ``drag``, ``kalman`` (:mod:`throwcli.predict.baselines`).
Each query keeps one :class:`~throwcli.predict.predictor.Predictor` per k-NN method (its own
exclusion) for all its counts n.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from throwcli import config
from throwcli.config import PredictParams
from throwcli.errors import InputError, ParameterError
from throwcli.io.atomic import write_csv
from throwcli.io.database import ReferenceDB, load_database
from throwcli.io.flight import load_settings
from throwcli.io.tracks import check_fps, load_observation, load_truth
from throwcli.predict.baselines import BASELINES, baseline_predict
from throwcli.predict.catchzone import catch_zone_entry, interpolate_path
from throwcli.predict.predictor import Predictor


@dataclass(frozen=True)
class Method:
    """A predictor: k-NN with ``params`` or a baseline by name."""

    name: str
    kind: str  # "knn" | "baseline"
    params: PredictParams | None = None


def default_methods() -> dict[str, Method]:
    """The evaluated methods by name (see the module docstring)."""
    out: dict[str, Method] = {}
    for mode in config.KNN_MODES:
        for k in (1, 3, 5):
            for weighted in (False, True):
                if k == 1 and weighted:
                    continue  # identical to unweighted
                for p in (0.0, 20.0):
                    name = f"knn-{mode}-k{k}-{'w' if weighted else 'u'}-or{p:g}"
                    out[name] = Method(name, "knn", PredictParams(k=k, mode=mode, weighted=weighted, out_of_range_pct=p))
    for k in (5, 8, 12):
        name = f"knn-deltas-k{k}-fit-or20"
        out[name] = Method(name, "knn", PredictParams(k=k, mode="deltas", out_of_range_pct=20.0, fit_weights=True))
    for b in BASELINES:
        out[b] = Method(b, "baseline")
    return out


@dataclass
class Query:
    """One flight to predict: observed and true positions on the same frame grid."""

    source: str
    name: str
    observed: np.ndarray  # (N, 3), NaN rows allowed
    truth: np.ndarray  # (N, 3) finite
    fps: float
    exclude: int | None = None


@dataclass
class EvaluationResult:
    """What :func:`run_evaluation` wrote (``table``: evaluation.csv, ``raw``: per query)."""

    table: pd.DataFrame
    raw: pd.DataFrame
    n_loo: int
    n_flights: int
    elapsed_s: float


def query_predictors(q: Query, methods: dict[str, Method], db: ReferenceDB) -> dict[str, Predictor | None]:
    """One :class:`Predictor` per k-NN method for a query (with its exclusion), kept for all
    its counts n; None where k exceeds the trajectories left (no answer)."""
    out: dict[str, Predictor | None] = {}
    for m in methods.values():
        if m.kind != "knn":
            continue
        if m.params.k > db.n_trajectories - (1 if q.exclude is not None else 0):
            out[m.name] = None
        else:
            out[m.name] = Predictor(db, q.fps, m.params, exclude=q.exclude, max_observed=len(q.truth))
    return out


def predict_with(method: Method, q: Query, n: int, predictor: Predictor | None, centre, radius) -> tuple[float, float]:
    """(end error, intercept error) for one method on the first n frames of a query.

    Parameters
    ----------
    method : Method
    q : Query
    n : int
    predictor : Predictor or None
        For a k-NN method, the query's :class:`Predictor` (from :func:`query_predictors`;
        None: no answer); unused for a baseline.
    centre, radius
        The catch zone.

    Returns
    -------
    (float, float)
        NaN where the method gives no answer or the metric does not apply.
    """
    N = len(q.truth)
    fps = q.fps
    obs = q.observed[:n]
    valid = np.all(np.isfinite(obs), axis=1)
    if valid.sum() < 2:
        return np.nan, np.nan
    a = int(np.flatnonzero(valid)[-1])
    grid_t = np.arange(N) / fps
    entry = catch_zone_entry(grid_t, q.truth, centre, radius)
    try:
        if method.kind == "knn":
            if predictor is None:
                return np.nan, np.nan
            idx, pos, _, _ = predictor.query(obs, end_index=N - 1)
        else:
            idx = np.arange(n, N, dtype=np.int64)
            ti = np.flatnonzero(valid)
            pos = baseline_predict(method.name, ti / fps, obs[valid], idx / fps)
    except (np.linalg.LinAlgError, ValueError, FloatingPointError):
        return np.nan, np.nan
    k_end = np.flatnonzero(idx == N - 1)
    end = float(np.linalg.norm(pos[k_end[0]] - q.truth[N - 1])) if len(k_end) else np.nan
    icpt = np.nan
    if entry is not None and entry.t > (n - 1) / fps:
        path_t = np.concatenate([[a / fps], idx / fps])
        path_p = np.vstack([obs[a][None], pos])
        p = interpolate_path(path_t, path_p, [entry.t])[0]
        icpt = float(np.linalg.norm(p - entry.position))
    return end, icpt


def _flight_queries(folder: Path, warn=None, tracks_dir: str | Path | None = "results") -> tuple[list[Query], float]:
    """The truth query of a flight folder (and its detected tracks, where ``<tracks_dir>/<flight>/``
    has them), at the flight's frame rate."""
    folder = Path(folder)
    fps = load_settings(folder / "flight.toml").fps
    lo, hi = config.PREDICT_FPS_RANGE
    if not lo <= fps <= hi:
        raise InputError(folder / "flight.toml", f"fps = {fps:g} is outside the rates prediction works at ({lo:g} to {hi:g} fps, "
                         "config.PREDICT_FPS_RANGE)", where="key fps")
    tpath = folder / "truth.csv"
    if not tpath.is_file():
        raise InputError(folder, "no truth.csv to evaluate against")
    truth = load_truth(tpath)
    f0, f1 = int(truth.frames[0]), int(truth.frames[-1])
    if np.any(np.diff(truth.frames) != 1):
        raise InputError(tpath, "truth frames must be consecutive")
    queries = [Query("truth", folder.name, truth.positions.copy(), truth.positions, fps)]
    tracks = Path(tracks_dir) / folder.name / "tracks.csv" if tracks_dir is not None else None
    if tracks is not None and not tracks.is_file():
        if warn is not None:
            warn(f"warning: {folder.name}: no {tracks} (run throwcli detect {folder} --out {tracks.parent}): "
                 "its 'tracks' source is skipped, only 'truth' is evaluated")
    elif tracks is not None:
        ob = load_observation(tracks, fps)
        for w in ob.warnings:
            if warn is not None:
                warn(f"warning: {w}")
        grid = np.full((f1 - f0 + 1, 3), np.nan)
        inside = (ob.frames >= f0) & (ob.frames <= f1)
        grid[ob.frames[inside] - f0] = ob.positions[inside]
        queries.append(Query("tracks", folder.name, grid, truth.positions, fps))
    return queries, fps


def run_evaluation(
    db_path: str | Path,
    flights: list[Path],
    ns: list[int],
    out: str | Path,
    max_queries: int = config.EVAL_MAX_QUERIES,
    fps: float | None = None,
    centre=config.CATCH_ZONE_CENTRE,
    radius: float = config.CATCH_ZONE_RADIUS,
    methods: dict[str, Method] | None = None,
    progress=None,
    warn=None,
    tracks_dir: str | Path | None = "results",
) -> EvaluationResult:
    """Run the evaluation and write ``evaluation.csv`` and ``evaluation_queries.csv``.

    Parameters
    ----------
    db_path : path-like
        The reference database CSV.
    flights : list of path-like
        Flight folders with ``truth.csv`` (their ``flight.toml`` gives their frame rate).
    ns : list of int
        The observed counts n.
    out : path-like
        Output folder.
    max_queries : int
        Leave-one-out queries, evenly subsampled (0: all trajectories).
    fps : float, optional
        The database's rate (default: the first flight's, else the database's, else
        :data:`config.DEFAULT_FPS`).
    centre, radius
        The catch zone.
    methods : dict of Method, optional
        Default :func:`default_methods`.
    progress : callable(done, total), optional
        Called once per query.
    warn : callable(str), optional
        Receives one line per warning about an input (e.g. rows of a tracks.csv not used, a
        flight without detected tracks).
    tracks_dir : path-like or None
        Where each flight's detected ``<flight name>/tracks.csv`` is looked for (the
        ``tracks`` source; a relative path is relative to the current directory); None: no
        ``tracks`` source.

    Returns
    -------
    EvaluationResult

    Raises
    ------
    ParameterError
        ``fps`` (not finite or outside :data:`config.PREDICT_FPS_RANGE`), ``catch_centre`` or
        ``catch_radius`` (as :meth:`PredictParams.validate`), ``max_queries`` (negative) or
        ``ns`` (empty, or a count below 2).
    InputError
        A flight or the database (exit 3).
    """
    t_start = time.perf_counter()
    # the options first, before any file is read: every number finite and in range
    if fps is not None:
        fps = check_fps(fps)
    centre = PredictParams(catch_centre=centre, catch_radius=radius).validate().catch_centre
    if isinstance(max_queries, bool) or not isinstance(max_queries, (int, np.integer)) or max_queries < 0:
        raise ParameterError("max_queries", f"must be an integer >= 0; got {max_queries!r}")
    if not len(ns) or any(isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 2 for n in ns):
        raise ParameterError("ns", f"must be observed counts, integers >= 2; got {list(ns)}")
    methods = methods or default_methods()
    flight_q: list[Query] = []
    flight_fps = None
    for f in flights:
        qs, ffps = _flight_queries(f, warn, tracks_dir)
        flight_fps = flight_fps or ffps
        flight_q.extend(qs)
    rate = fps if fps is not None else flight_fps
    db = load_database(db_path, fps=rate)
    dfps = float(rate if rate is not None else (db.fps or config.DEFAULT_FPS))
    T = db.n_trajectories
    pick = np.arange(T) if max_queries == 0 or max_queries >= T else np.unique(np.linspace(0, T - 1, max_queries).round().astype(int))
    queries = [Query("loo", db.ids[i], db.trajectory(i).copy(), db.trajectory(i), dfps, exclude=int(i)) for i in pick]
    queries += flight_q
    rows = []
    for j, q in enumerate(queries):
        if progress is not None:
            progress(j, len(queries))
        predictors = query_predictors(q, methods, db)
        for n in ns:
            if n >= len(q.truth) - 1:
                continue
            for m in methods.values():
                end, icpt = predict_with(m, q, n, predictors.get(m.name), centre, radius)
                rows.append((q.source, q.name, m.name, n, end, icpt))
    if progress is not None:
        progress(len(queries), len(queries))
    raw = pd.DataFrame(rows, columns=["source", "query", "method", "n", "end", "intercept"])
    # applicable intercept queries: those whose true entry is after frame n
    app_rows = []
    for q in queries:
        entry = catch_zone_entry(np.arange(len(q.truth)) / q.fps, q.truth, centre, radius)
        for n in ns:
            app_rows.append((q.source, q.name, n, entry is not None and entry.t > (n - 1) / q.fps))
    applicable = pd.DataFrame(app_rows, columns=["source", "query", "n", "icpt_ok"])
    raw = raw.merge(applicable, on=["source", "query", "n"], how="left")
    table_rows = []
    for (source, method, n), g in raw.groupby(["source", "method", "n"], sort=True):
        for metric in ("end", "intercept"):
            sub = g if metric == "end" else g[g["icpt_ok"]]
            vals = sub[metric].to_numpy(dtype=float)
            fin = vals[np.isfinite(vals)]
            nq = len(vals)
            table_rows.append(
                (
                    method,
                    int(n),
                    metric,
                    float(np.median(fin)) if len(fin) else np.nan,
                    float(np.percentile(fin, 95)) if len(fin) else np.nan,
                    len(fin) / nq if nq else np.nan,
                    source,
                    nq,
                )
            )
    table = pd.DataFrame(table_rows, columns=["method", "n", "metric", "median", "p95", "coverage", "source", "queries"])
    out = Path(out)
    write_csv(table, out / "evaluation.csv")
    write_csv(raw.drop(columns=["icpt_ok"]), out / "evaluation_queries.csv")
    return EvaluationResult(table, raw, len(pick), len(flight_q), time.perf_counter() - t_start)


def run_recordings_evaluation(path: str | Path, out: str | Path, n_observed: int = 30, folds: int = 5, methods=None,
                              table_z: float | None = None, floor_z: float | None = None, ball_radius: float | None = None,
                              strict: bool = False, t_move: float = config.T_MOVE_S, progress=None):
    """Evaluate every trajectory of a recorded set (a database CSV or a folder of ``t,x,y,z``
    CSVs) as a query (:mod:`throwcli.predict.trajeval`) and write the tables.

    Writes ``evaluation_horizons.csv`` (method, horizon, unit, median, p95 (m), coverage,
    queries, coverage90), ``evaluation_ttg.csv`` (the time-to-go table, split by a bounce
    between), ``evaluation_ttg_all.csv`` (the same, bounce or not), ``evaluation_constants.csv``
    (what each fold fitted), ``evaluation_recordings_queries.csv`` and ``..._ttg_queries.csv``
    (every query's errors) and, where the loader repaired or skipped anything,
    ``database_report.csv``.

    Parameters
    ----------
    path : path-like
    out : path-like
        Output folder.
    n_observed, folds, methods, t_move
        As :func:`throwcli.predict.trajeval.evaluate_recordings`.
    table_z, floor_z, ball_radius : float, optional
        The known planes and the ball's radius where the data's own TOML gives none.
    strict : bool
        Any repair or skip of the loader is an InputError.

    Returns
    -------
    (TrajEvalResult, Recordings)

    Raises
    ------
    ParameterError
        ``n_observed`` below 3, ``folds`` below 2, an unknown method, a plane or radius not finite.
    InputError
        The recordings (exit 3).
    """
    from throwcli.io.database import load_recordings, report_table
    from throwcli.predict.trajeval import BASELINE_METHODS, KNN_VARIANTS, evaluate_recordings

    if isinstance(n_observed, bool) or not isinstance(n_observed, (int, np.integer)) or n_observed < 3:
        raise ParameterError("n_observed", f"must be an integer >= 3; got {n_observed!r}")
    if isinstance(folds, bool) or not isinstance(folds, (int, np.integer)) or folds < 2:
        raise ParameterError("folds", f"must be an integer >= 2; got {folds!r}")
    known = list(KNN_VARIANTS) + list(BASELINE_METHODS) + ["physics", "hybrid"]
    if methods is not None:
        bad = [m for m in methods if m not in known]
        if bad:
            raise ParameterError("methods", f"unknown method(s) {', '.join(bad)}; known: {', '.join(known)}")
    for name, v in (("table_z", table_z), ("floor_z", floor_z), ("ball_radius", ball_radius)):
        if v is not None and not (np.isfinite(v) and abs(v) <= config.MAX_POSITION_M):
            raise ParameterError(name, f"must be a finite number within {config.MAX_POSITION_M:g} m; got {v!r}")
    if ball_radius is not None and not 0 < ball_radius < 1:
        raise ParameterError("ball_radius", f"must be between 0 and 1 m; got {ball_radius!r}")
    rec = load_recordings(path, strict=strict)
    rec.table_z = rec.table_z if rec.table_z is not None else table_z
    rec.floor_z = rec.floor_z if rec.floor_z is not None else floor_z
    rec.ball_radius = rec.ball_radius if rec.ball_radius is not None else ball_radius
    res = evaluate_recordings(rec, n_observed=n_observed, folds=folds, methods=methods, t_move=t_move, progress=progress)
    out = Path(out)
    write_csv(res.horizons, out / "evaluation_horizons.csv")
    write_csv(res.ttg, out / "evaluation_ttg.csv")
    write_csv(res.ttg_all, out / "evaluation_ttg_all.csv")
    write_csv(res.constants, out / "evaluation_constants.csv")
    write_csv(res.raw, out / "evaluation_recordings_queries.csv")
    write_csv(res.raw_ttg, out / "evaluation_recordings_ttg_queries.csv")
    if rec.report:
        write_csv(report_table(rec), out / "database_report.csv")
    return res, rec
