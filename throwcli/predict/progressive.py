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

from throwcli.config import PredictParams
from throwcli.io.database import ReferenceDB
from throwcli.io.tracks import Observation
from throwcli.predict.catchzone import catch_zone_entry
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
    predictor = Predictor(db, fps, params, max_observed=N)
    # a live system compiles (or loads its JIT cache) before the ball is thrown: warm up on
    # the first usable count so that the measured compute times are per-frame costs only
    n_warm = next((n for n in counts if cnt[n - 1] >= 2), None)
    if n_warm is not None:
        predictor.prepare(obs.positions, n_warm, end_index=N - 1)
    for j, n in enumerate(counts):
        if progress is not None:
            progress(j, len(counts))
        if cnt[n - 1] < 2:
            continue
        t_start = time.perf_counter()
        idx, pos, m, fb = predictor.query(obs.positions, n, end_index=N - 1)
        compute = time.perf_counter() - t_start
        t_idx = obs.t[0] + idx / fps
        a = int(np.flatnonzero(valid[:n])[-1])
        path_t = np.concatenate([[obs.t[a]], t_idx])
        path_p = np.vstack([obs.positions[a][None], pos])
        icpt = catch_zone_entry(path_t, path_p, params.catch_centre, params.catch_radius)
        t_est = float(obs.t[n - 1]) + (compute if params.include_compute_time else 0.0)
        catchable = icpt is not None and t_est + params.t_move <= icpt.t
        result.predictions.append(
            Prediction(n, idx, obs.frames[0] + idx, t_idx, pos, m, fb, icpt, t_est, compute, catchable)
        )
    if progress is not None:
        progress(len(counts), len(counts))
    return result
