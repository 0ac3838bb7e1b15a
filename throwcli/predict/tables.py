"""A progressive prediction as tables: the result CSVs (``predictions.csv``, ``matches.csv``,
``intercept.csv``) and its errors against ground truth (``prediction_errors.csv``); see
``docs/formats.md`` for the columns.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from throwcli.io.tracks import Observation, Truth
from throwcli.predict.catchzone import catch_zone_entry, interpolate_path
from throwcli.predict.types import Prediction, ProgressiveResult

PREDICTION_COLUMNS = ("observed", "frame", "t", "x", "y", "z", "source", "radius90")
INTERCEPT_COLUMNS = ("observed", "t", "x", "y", "z", "t_estimate", "t_move", "t_flight", "catch_possible", "radius90")


def result_tables(result: ProgressiveResult) -> tuple[pd.DataFrame, pd.DataFrame, pd.DataFrame]:
    """``predictions.csv``, ``matches.csv`` and ``intercept.csv`` as DataFrames (contract columns).

    Parameters
    ----------
    result : ProgressiveResult

    Returns
    -------
    predictions : DataFrame
        ``observed, frame, t, x, y, z`` (the contract), then ``source`` (``knn``: inside the
        matched references, ``extrapolated``: past all of them, ``fallback``: no reference
        matched) and ``radius90`` (m, the 90 % region about the position; empty for ``--method knn``).
    matches : DataFrame
        ``observed, rank, trajectory, shift, distance``: the k matches of each prediction.
    intercept : DataFrame
        ``observed, t, x, y, z`` (the contract: where each prediction enters the catch zone, if
        it does), then ``t_estimate, t_move, t_flight, catch_possible`` (eq. 2.2.1) and
        ``radius90`` (m, the 90 % region about the intercept point: its own calibrated scale,
        :meth:`~throwcli.predict.hybrid.FleetConstants.intercept_radius`; empty for ``--method knn``).
    """
    pr, mr, ir = [], [], []
    t_move = result.params.t_move
    for p in result.predictions:
        h = len(p.frames)
        radius = p.radius if p.radius is not None else np.full(h, np.nan)
        source = p.source if p.source is not None else np.full(h, "fallback" if p.fallback else "knn", dtype=object)
        pr.append(pd.DataFrame({"observed": p.observed, "frame": p.frames, "t": p.t, "x": p.positions[:, 0], "y": p.positions[:, 1],
                                "z": p.positions[:, 2], "source": source, "radius90": radius}))
        if p.matches is not None:
            for r in range(len(p.matches)):
                mr.append((p.observed, r + 1, p.matches.ids[r], int(p.matches.shift[r]), float(p.matches.distance[r])))
        if p.intercept is not None:
            r90 = float(p.intercept_radius)
            ir.append((p.observed, p.intercept.t, *p.intercept.position, p.t_estimate, t_move, p.intercept.t, bool(p.catchable), r90))
    pred = pd.concat(pr, ignore_index=True) if pr else pd.DataFrame(columns=list(PREDICTION_COLUMNS))
    match = pd.DataFrame(mr, columns=["observed", "rank", "trajectory", "shift", "distance"])
    icpt = pd.DataFrame(ir, columns=list(INTERCEPT_COLUMNS))
    return pred, match, icpt


def prediction_errors(result: ProgressiveResult, truth: Truth) -> pd.DataFrame:
    """Each prediction's error against ground truth (``prediction_errors.csv``).

    Parameters
    ----------
    result : ProgressiveResult
    truth : Truth
        The true positions (:func:`throwcli.io.tracks.load_truth`), on the observation's frames.

    Returns
    -------
    DataFrame
        One row per observed count: ``observed``, ``end_error`` (the prediction at the truth's
        last frame, m), ``intercept_error`` (the predicted position at the time the true path
        enters the catch zone vs the true entry point, m; NaN when that entry is not in the
        predicted future), ``mean_error`` (mean over all predicted frames that have truth).
    """
    obs = result.observation
    params = result.params
    tf = truth.frames
    tpos = truth.positions
    t_truth = obs.t[0] + (tf - obs.frames[0]) / obs.fps
    entry = catch_zone_entry(t_truth, tpos, params.catch_centre, params.catch_radius)
    rows = []
    for p in result.predictions:
        common, ip, it = np.intersect1d(p.frames, tf, return_indices=True)
        mean_err = float(np.mean(np.linalg.norm(p.positions[ip] - tpos[it], axis=1))) if len(common) else np.nan
        last = int(tf[-1])
        k = np.flatnonzero(p.frames == last)
        end_err = float(np.linalg.norm(p.positions[k[0]] - tpos[-1])) if len(k) else np.nan
        ie = np.nan
        if entry is not None and len(p.t) and entry.t > obs.t[p.observed - 1]:
            path_t = np.concatenate([[obs.t[p.observed - 1]], p.t])
            path_p = np.vstack([_anchor(obs, p)[None], p.positions])
            q = interpolate_path(path_t, path_p, [entry.t])[0]
            ie = float(np.linalg.norm(q - entry.position))
        rows.append((p.observed, end_err, ie, mean_err))
    return pd.DataFrame(rows, columns=["observed", "end_error", "intercept_error", "mean_error"])


def _anchor(obs: Observation, p: Prediction) -> np.ndarray:
    """The last observed position (or the first predicted one where that frame failed)."""
    last = obs.positions[p.observed - 1]
    return last if np.all(np.isfinite(last)) else p.positions[0]
