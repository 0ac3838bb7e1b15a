"""Progressive prediction of a flight: a prediction after every observed frame count, each
judged against the catch zone (thesis 2.2.1, 2.2.7).

Catching (eq. 2.2.1): ``t_estimate + t_move <= t_flight`` with ``t_estimate`` the time of the
n-th observed frame plus the measured wall time of that prediction (matching + prediction),
and ``t_flight`` the time the predicted path first enters the catch zone, found on the
polyline from the last observed position through the predicted positions
(:func:`throwcli.predict.catchzone.catch_zone_entry`). If the last observed position is
already inside the zone, no entry lies ahead (no intercept).
"""

from __future__ import annotations

import time

import numpy as np

from throwcli import config
from throwcli.config import PredictParams
from throwcli.io.database import ReferenceDB
from throwcli.io.tracks import Observation
from throwcli.predict.catchzone import catch_zone_entry
from throwcli.predict.fleet import fleet_constants
from throwcli.predict.hybrid import HybridPredictor
from throwcli.predict.predictor import Predictor
from throwcli.predict.types import Prediction, ProgressiveResult


def predict_progressive(obs: Observation, db: ReferenceDB, params: PredictParams | None = None, progress=None) -> ProgressiveResult:
    """Predict after every observed count from ``params.min_observed`` to the last frame.

    Parameters
    ----------
    obs : Observation
        The observed track on its frame grid.
    db : ReferenceDB
        The reference database at the observation's frame rate.
    params : PredictParams, optional
    progress : callable(done, total), optional

    Returns
    -------
    ProgressiveResult
        One :class:`~throwcli.predict.types.Prediction` per count with at least two observed
        positions.
    """
    params = (params or PredictParams()).validate()
    fps = obs.fps
    N = len(obs)
    result = ProgressiveResult(obs, params)
    valid = obs.valid
    cnt = np.cumsum(valid)
    counts = list(range(params.min_observed, N + 1))
    predictor = make_predictor(db, fps, params, max_observed=N)
    # a live system compiles (or loads its JIT cache) before the ball is thrown: warm up on
    # the first usable count so that the measured compute times are per-frame costs only
    n_warm = next((n for n in counts if cnt[n - 1] >= 2), None)
    if n_warm is not None:
        _query(predictor, obs.positions, n_warm, N - 1)
        predictor.reset()
    for j, n in enumerate(counts):
        if progress is not None:
            progress(j, len(counts))
        if cnt[n - 1] < 2:
            continue
        t_start = time.perf_counter()
        (idx, pos, m, fb), radius, source = _query(predictor, obs.positions, n, N - 1)
        compute = time.perf_counter() - t_start
        t_idx = obs.t[0] + idx / fps
        a = int(np.flatnonzero(valid[:n])[-1])
        path_t = np.concatenate([[obs.t[a]], t_idx])
        path_p = np.vstack([obs.positions[a][None], pos])
        icpt = catch_zone_entry(path_t, path_p, params.catch_centre, params.catch_radius)
        t_est = float(obs.t[n - 1]) + (compute if params.include_compute_time else config.PREDICT_LATENCY_BUDGET_S)
        catchable = icpt is not None and t_est + params.t_move <= icpt.t
        r_icpt = np.nan
        if icpt is not None and isinstance(predictor, HybridPredictor) and len(idx) and np.all(np.isfinite(radius)):
            # the intercept's own scale: at the zone the along-track error is a time error
            r_icpt = float(predictor.consts.intercept_radius(np.interp(icpt.t, t_idx, radius), icpt.t - path_t[0]))
        result.predictions.append(
            Prediction(n, idx, obs.frames[0] + idx, t_idx, pos, m, fb, icpt, t_est, compute, catchable, radius, source, r_icpt)
        )
    if progress is not None:
        progress(len(counts), len(counts))
    return result


def make_predictor(db: ReferenceDB, fps: float, params: PredictParams, max_observed: int = 128):
    """The predictor ``params.method`` names: a :class:`Predictor` (``knn``), or a
    :class:`~throwcli.predict.hybrid.HybridPredictor` whose constants are measured on ``db``
    (``hybrid``; ``physics``: the same with the blend weight 1)."""
    if params.method == "knn":
        return Predictor(db, fps, params, max_observed=max_observed)
    # measured once per (database, rate, code) and cached: seconds of leave-one-out fitting
    consts = fleet_constants(db, fps)
    if params.method == "physics":
        consts.blend, consts.blend_tau, consts.blend_b = 1.0, (), ()
    return HybridPredictor(db, fps, consts, params=params)


def _query(predictor, observed, n, end_index):
    """``(Forecast, radius or None, source)`` from either kind of predictor."""
    if isinstance(predictor, HybridPredictor):
        return predictor.query(observed, n, end_index)
    fc = predictor.query(observed, n, end_index=end_index)
    ref_end = -1
    if fc.matches is not None and len(fc.matches):
        ref_end = int(np.max(predictor.matcher.lengths[fc.matches.traj] - 1 - fc.matches.shift))
    source = np.full(len(fc.index), "fallback", dtype=object) if fc.fallback else np.where(fc.index <= ref_end, "knn", "extrapolated").astype(object)
    return fc, np.full(len(fc.index), np.nan), source
