"""Evaluation of flight prediction over a set of recorded trajectories (real data): every
trajectory is a query, predicted from the others, at fixed horizons and at fixed times-to-go.

Protocol
--------
- Queries: every trajectory; observed: its first ``n_observed`` samples, at their own times.
- References: the k-NN methods match against every *other* trajectory, resampled onto the
  database's grid (its median rate); where the file names sessions, the query's whole session
  is left out (grouped leave-one-out).
- Fitted constants (the fleet drag coefficient, the bounce map, the Magnus prior, the blend
  weight, the uncertainty scale) come from grouped K-fold cross-validation: for the queries of
  fold f they are fitted on the other folds only (the hyperparameters chosen on those folds'
  own leave-one-out predictions), so no reported query was used to tune what predicts it.
- Fixed horizons: the true sample ``+h`` samples after the last observed one
  (:data:`HORIZON_SAMPLES`), and the true position ``tau`` seconds after it
  (:data:`HORIZON_S`; linear interpolation between samples, not counted inside a dropout).
- Time to go (:data:`TTG_S`): the ball "arrives" at its last recorded sample; the catch plane is
  the vertical plane through that sample perpendicular to the ball's horizontal velocity there.
  The observation is every sample up to ``ttg`` before the arrival; the predicted intercept is
  where the predicted path first crosses the plane. Errors of the point and the time; a catch
  succeeds within :data:`CATCH_TOL_M` and :data:`CATCH_TOL_S` (the criterion the thesis cites);
  a catch is possible when ``t_estimate + t_move <= t_flight`` (eq. 2.2.1: the time of the last
  observed sample plus the measured compute time, against the predicted arrival time).
  Split by whether the true path bounces between the last observed sample and the arrival.
- Uncertainty: the hybrid's 90 % radius is the conformal scale fitted on the training folds
  times the query's disagreement (:func:`throwcli.predict.hybrid.disagreement`); at the catch
  plane, the intercept's own scale (:meth:`throwcli.predict.hybrid.FleetConstants.intercept_radius`,
  fitted on the training folds' time-to-go queries). Coverage is the share of held-out queries
  whose true position (true arrival point) lies within it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import pandas as pd

from throwcli import config
from throwcli.config import PredictParams
from throwcli.io.database import Recordings, database_from_arrays
from throwcli.io.timebase import resample_trajectory
from throwcli.predict.baselines import baseline_predict
from throwcli.predict.catchzone import catch_plane, plane_crossing
from throwcli.predict.hybrid import CAL_ICPT_STEP_S, FleetConstants, HybridPredictor, fit_fleet, grid_observation
from throwcli.predict.predictor import Predictor

HORIZON_SAMPLES = (10, 20, 40)
HORIZON_S = (0.1, 0.2, 0.3, 0.4)
TTG_S = (0.4, 0.3, 0.2, 0.1)
CATCH_TOL_M = 0.015
CATCH_TOL_S = 0.005
#: k-NN variants evaluated beside the shipped predictor ("thesis": coordinate comparison, the
#: variant the thesis measured; k = 3, P_or = 20 %, the plain average).
KNN_VARIANTS = {
    "knn-thesis-positions": PredictParams(k=3, mode="positions", out_of_range_pct=20.0, subframe=False),
    "knn-thesis-deltas": PredictParams(k=3, mode="deltas", out_of_range_pct=20.0, subframe=False),
    "knn-deltas-k12-fit": PredictParams(k=12, mode="deltas", out_of_range_pct=20.0, fit_weights=True),
}
BASELINE_METHODS = ("poly2", "drag", "kalman", "ukf")


@dataclass
class TrajEvalResult:
    """The tables of :func:`evaluate_recordings` (see :func:`write_tables` for the files)."""

    horizons: pd.DataFrame  # method, horizon, unit, median, p95, coverage, queries, coverage90
    ttg: pd.DataFrame  # method, ttg_s, bounce, median_m, p95_m, median_s, success, possible, queries
    ttg_all: pd.DataFrame  # the same per (method, ttg_s), bounce or not
    raw: pd.DataFrame  # one row per query, method and horizon
    raw_ttg: pd.DataFrame
    folds: int
    elapsed_s: float
    per_prediction_ms: dict
    constants: pd.DataFrame  # per fold: what was fitted on the other folds


def _groups(rec: Recordings) -> np.ndarray:
    """Group label per trajectory: its session, else itself."""
    if rec.sessions is not None:
        _, g = np.unique(np.asarray(rec.sessions, dtype=object).astype(str), return_inverse=True)
        return g
    return np.arange(len(rec.ids))


def _folds(groups: np.ndarray, k: int) -> np.ndarray:
    """Fold of each trajectory: whole groups, dealt round-robin in a fixed order."""
    ug = np.unique(groups)
    fold_of_group = {g: i % k for i, g in enumerate(ug)}
    return np.array([fold_of_group[g] for g in groups])


def _truth_at(t, p, tq):
    """True positions at times ``tq`` (linear between samples; NaN outside or inside a dropout)."""
    out = np.full((len(tq), 3), np.nan)
    med = float(np.median(np.diff(t)))
    for i, x in enumerate(tq):
        if x < t[0] or x > t[-1]:
            continue
        j = int(np.clip(np.searchsorted(t, x, side="right") - 1, 0, len(t) - 2))
        if t[j + 1] - t[j] > config.GAP_FACTOR * med:
            continue
        u = (x - t[j]) / (t[j + 1] - t[j])
        out[i] = p[j] + u * (p[j + 1] - p[j])
    return out


class _Methods:
    """Every evaluated method for the queries of one fold (constants fitted on the others)."""

    def __init__(self, rec: Recordings, train: np.ndarray, fps: float, groups: np.ndarray, consts: FleetConstants):
        self.rec = rec
        self.fps = fps
        self.groups = groups
        self.consts = consts
        grid = [resample_trajectory(t, p, fps) for t, p in zip(rec.times, rec.positions)]
        self.db = database_from_arrays(grid, ids=rec.ids, fps=fps)
        self.db.table_z, self.db.floor_z, self.db.ball_radius = rec.table_z, rec.floor_z, rec.ball_radius
        self.train = train

    def exclude_for(self, q: int) -> list[int]:
        return [int(j) for j in np.flatnonzero(self.groups == self.groups[q])]

    def knn(self, params: PredictParams, q: int, t_obs, p_obs, tq):
        obs = grid_observation(t_obs, p_obs, self.fps)
        pr = Predictor(self.db, self.fps, params, exclude=self.exclude_for(q), max_observed=len(obs))
        pr.matcher.parallel = False  # a few hundred references: a parallel region costs more than it saves
        fc = pr.query(obs, len(obs), end_index=len(obs) + int(np.ceil((tq[-1] - t_obs[-1]) * self.fps)) + 2)
        tg = t_obs[0] + fc.index / self.fps
        return np.column_stack([np.interp(tq, tg, fc.positions[:, a], right=np.nan) for a in range(3)])

    def hybrid(self, q: int) -> HybridPredictor:
        return HybridPredictor(self.db, self.fps, self.consts, exclude=self.exclude_for(q))


def _predict_all(m: _Methods, q: int, t_obs, p_obs, tq, want):
    """{method: (positions (len(tq), 3), radius (len(tq),) or None, compute s)}."""
    out = {}
    c = m.consts
    order = np.argsort(tq, kind="stable")
    tq_sorted = tq[order]
    back = np.empty_like(order)
    back[order] = np.arange(len(order))
    for name in want:
        t0 = time.perf_counter()
        rad = None
        if name in KNN_VARIANTS:
            pos = m.knn(KNN_VARIANTS[name], q, t_obs, p_obs, tq_sorted)
        elif name in BASELINE_METHODS:
            kw = {"kd": c.kd, "contact": c.contact, "bounce": c.bounce} if name == "ukf" else {}
            pos = baseline_predict(name, t_obs, p_obs, tq_sorted, **kw)
        elif name in ("physics", "hybrid"):
            res = m.hybrid(q).predict_times(t_obs, p_obs, tq_sorted, blend=(1.0 if name == "physics" else None))
            pos, rad = res.positions, (None if name == "physics" else res.radius)
        else:
            raise ValueError(f"unknown method {name}")
        out[name] = (pos[back], None if rad is None else rad[back], time.perf_counter() - t0)
    return out


def evaluate_recordings(rec: Recordings, n_observed: int = 30, folds: int = 5, methods=None, t_move: float = config.T_MOVE_S,
                        progress=None) -> TrajEvalResult:
    """Run the protocol of the module docstring over ``rec``.

    Parameters
    ----------
    rec : Recordings
    n_observed : int
        Observed samples per query at the fixed horizons.
    folds : int
        Grouped folds for the fitted constants (at most the number of groups).
    methods : list of str, optional
        Default: every k-NN variant, every baseline, ``physics`` and ``hybrid`` (the default predictor).
    t_move : float
        The robot's move time of eq. 2.2.1 (s).
    progress : callable(done, total), optional
    """
    t_start = time.perf_counter()
    methods = list(methods or (list(KNN_VARIANTS) + list(BASELINE_METHODS) + ["physics", "hybrid"]))
    groups = _groups(rec)
    k = int(min(folds, len(np.unique(groups))))
    fold = _folds(groups, k)
    steps = np.concatenate([np.diff(t) for t in rec.times])
    fps = float(1.0 / np.median(steps))
    contact = rec.contact_z()
    rows, trows = [], []
    fold_consts = []
    compute: dict[str, list] = {m: [] for m in methods}
    done = 0
    total = len(rec.ids)
    for f in range(k):
        train = np.flatnonzero(fold != f)
        consts = fit_fleet([rec.times[i] for i in train], [rec.positions[i] for i in train], fps, contact, groups[train])
        m = _Methods(rec, train, fps, groups, consts)
        fold_consts.append((f, consts))
        for q in np.flatnonzero(fold == f):
            t, p = rec.times[q], rec.positions[q]
            if progress is not None:
                progress(done, total)
            done += 1
            bounces = _bounce_times(t, p, contact)
            if len(t) > n_observed + 1:
                n = n_observed
                t_obs, p_obs = t[:n], p[:n]
                hs = [h for h in HORIZON_SAMPLES if n - 1 + h < len(t)]
                tq = np.array([t[n - 1 + h] for h in hs] + [t[n - 1] + s for s in HORIZON_S])
                truth = np.vstack([p[[n - 1 + h for h in hs]], _truth_at(t, p, tq[len(hs):])]) if hs else _truth_at(t, p, tq)
                labels = [(f"+{h}", "samples") for h in hs] + [(f"+{int(s * 1000)}ms", "seconds") for s in HORIZON_S]
                preds = _predict_all(m, q, t_obs, p_obs, tq, methods)
                for name, (pos, rad, cs) in preds.items():
                    compute[name].append(cs)
                    for j, (lab, unit) in enumerate(labels):
                        if not np.all(np.isfinite(truth[j])):
                            continue
                        err = float(np.linalg.norm(pos[j] - truth[j])) if np.all(np.isfinite(pos[j])) else np.nan
                        inside = (err <= rad[j]) if (rad is not None and np.isfinite(err)) else np.nan
                        rows.append((rec.ids[q], f, name, lab, unit, tq[j] - t_obs[-1], err, np.nan if rad is None else rad[j], inside))
            # time to go
            arrive, plane_n = catch_plane(t, p)
            if plane_n is None:
                continue
            for ttg in TTG_S:
                n = int(np.searchsorted(t, t[-1] - ttg, side="right"))
                if n < 10:
                    continue
                t_obs, p_obs = t[:n], p[:n]
                tq = t_obs[-1] + np.arange(1, int((t[-1] - t_obs[-1] + 0.3) / CAL_ICPT_STEP_S) + 1) * CAL_ICPT_STEP_S
                bounce_between = bool(np.any((bounces > t_obs[-1]) & (bounces <= t[-1])))
                preds = _predict_all(m, q, t_obs, p_obs, tq, methods)
                for name, (pos, rad, cs) in preds.items():
                    hit = plane_crossing(tq, pos, p[-1], plane_n)
                    if hit is None:
                        trows.append((rec.ids[q], name, ttg, bounce_between, np.nan, np.nan, np.nan, False, np.nan))
                        continue
                    th, ph, jh = hit
                    e_m = float(np.linalg.norm(ph - p[-1]))
                    e_s = float(abs(th - t[-1]))
                    possible = bool(t_obs[-1] + cs + t_move <= th)
                    jr = min(jh, len(tq) - 1)
                    # the intercept's own scale (fitted on the training folds' time-to-go queries)
                    r90 = np.nan if rad is None else float(m.consts.intercept_radius(rad[jr], tq[jr] - t_obs[-1]))
                    trows.append((rec.ids[q], name, ttg, bounce_between, e_m, e_s, r90, possible, e_m <= r90 if rad is not None else np.nan))
    if progress is not None:
        progress(total, total)
    raw = pd.DataFrame(rows, columns=["query", "fold", "method", "horizon", "unit", "ahead_s", "error", "radius90", "inside90"])
    raw_ttg = pd.DataFrame(trows, columns=["query", "method", "ttg_s", "bounce", "error_m", "error_s", "radius90", "possible", "inside90"])
    consts = pd.DataFrame([(f, c.kd, c.prior_w, c.forget_s, c.blend, " ".join(f"{b:g}" for b in c.blend_b), c.n_bounces, -c.bounce[2, 2],
                            c.bounce[0, 0], c.bounce[1, 1], " ".join(f"{q:.2f}" for q in c.scale_q), " ".join(f"{q:.2f}" for q in c.icpt_q))
                           for f, c in fold_consts],
                          columns=["fold", "kd", "prior_w", "forget_s", "blend", "blend_by_tau", "bounces", "e_n", "bxx", "byy", "scale_q",
                                   "intercept_q"])
    return TrajEvalResult(_horizon_table(raw), _ttg_table(raw_ttg), _ttg_table(raw_ttg, pooled=True), raw, raw_ttg, k, time.perf_counter() - t_start,
                          {mth: 1e3 * float(np.median(v)) if v else np.nan for mth, v in compute.items()}, consts)


def _horizon_table(raw: pd.DataFrame) -> pd.DataFrame:
    out = []
    order = {lab: i for i, lab in enumerate([f"+{h}" for h in HORIZON_SAMPLES] + [f"+{int(s * 1000)}ms" for s in HORIZON_S])}
    for (method, lab, unit), g in raw.groupby(["method", "horizon", "unit"], sort=False):
        e = g["error"].to_numpy(dtype=float)
        fin = e[np.isfinite(e)]
        ins = g["inside90"].dropna()
        out.append((method, lab, unit, float(np.median(fin)) if len(fin) else np.nan, float(np.percentile(fin, 95)) if len(fin) else np.nan,
                    len(fin) / len(e) if len(e) else np.nan, len(e), float(ins.astype(float).mean()) if len(ins) else np.nan, order.get(lab, 99)))
    t = pd.DataFrame(out, columns=["method", "horizon", "unit", "median", "p95", "coverage", "queries", "coverage90", "_o"])
    return t.sort_values(["_o", "median"]).drop(columns="_o").reset_index(drop=True)


def _ttg_table(raw: pd.DataFrame, pooled: bool = False) -> pd.DataFrame:
    """Per (method, time to go, bounce between) or, ``pooled``, per (method, time to go)."""
    out = []
    keys = ["method", "ttg_s"] if pooled else ["method", "ttg_s", "bounce"]
    for key, g in raw.groupby(keys, sort=False):
        method, ttg, bounce = key if not pooled else (*key, None)
        e = g["error_m"].to_numpy(dtype=float)
        es = g["error_s"].to_numpy(dtype=float)
        fin = np.isfinite(e)
        ok = fin & (e <= CATCH_TOL_M) & (es <= CATCH_TOL_S)
        ins = g["inside90"].dropna()
        out.append((method, float(ttg), bounce if pooled else bool(bounce), float(np.median(e[fin])) if fin.any() else np.nan,
                    float(np.percentile(e[fin], 95)) if fin.any() else np.nan, float(np.median(es[fin])) if fin.any() else np.nan,
                    float(ok.mean()), float(g["possible"].astype(float).mean()), len(g), fin.mean(),
                    float(ins.astype(float).mean()) if len(ins) else np.nan))
    t = pd.DataFrame(out, columns=["method", "ttg_s", "bounce", "median_m", "p95_m", "median_s", "success", "possible", "queries", "coverage",
                                   "coverage90"])
    if pooled:
        return t.drop(columns="bounce").sort_values(["ttg_s", "median_m"], ascending=[False, True]).reset_index(drop=True)
    return t.sort_values(["ttg_s", "bounce", "median_m"], ascending=[False, True, True]).reset_index(drop=True)


def _bounce_times(t, p, contact):
    """Times of the true path's bounces: local minima of z within BOUNCE_DETECT_M of contact."""
    if contact is None or len(t) < 3:
        return np.zeros(0)
    z = p[:, 2]
    i = np.flatnonzero((z[1:-1] <= z[:-2]) & (z[1:-1] < z[2:]) & (np.abs(z[1:-1] - contact) <= config.BOUNCE_DETECT_M)) + 1
    return t[i]
