"""The default predictor: a physical flight fit (drag, Magnus force, bounce) blended with the
k-NN prediction, with a calibrated 90 % uncertainty radius (beyond the thesis; chosen on real
recordings, see ``docs/prediction.md``).

- Physics (:class:`throwcli.predict.physics.PhysicsModel`): fitted to the observed positions at
  their own times, older samples weighted down (``exp(-age / forget_s)``); the fleet constants
  (drag coefficient, bounce map) are measured on the reference database.
- k-NN (:class:`throwcli.predict.predictor.Predictor` with the caller's k-NN options, by default
  deltas, k = 3, P_or = 20 %, sub-frame alignment): on the database's grid; the observation is put on that grid with gap-respecting
  interpolation (:func:`grid_observation`).
- Blend: ``y = b(tau) * physics + (1 - b(tau)) * knn`` with ``b`` chosen per horizon bin on the
  database (leave-one-out over its trajectories, :func:`fit_fleet`; by the one-standard-error
  rule of :func:`blend_by_bin`); where the k-NN has no answer, physics alone. The fit's Magnus
  prior and forgetting time minimise the geometric mean over horizon bins of the median error.
- Uncertainty: the disagreement ``s(tau) = |physics - knn| + S_FLOOR * tau`` (``tau``: seconds
  after the last observation) times a conformal scale ``q(tau)``: the 90 % quantile of
  ``error / s`` over the database's own leave-one-out predictions, per horizon bin
  (:data:`CAL_TAU_S`, interpolated between bins). ``radius = q(tau) * s(tau)`` is the radius of
  the 90 % region about the predicted position.
- Intercept: where the path crosses a catch plane the error along the path becomes a time
  error, so the point's 90 % radius has its own scale ``q_icpt(tau)``, the 90 % quantile of
  the intercept error over the same spread on the references' own time-to-go queries
  (leave-one-out, :func:`_intercept_scale`): :meth:`FleetConstants.intercept_radius`.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from throwcli import config
from throwcli.config import PredictParams
from throwcli.io.database import ReferenceDB
from throwcli.io.timebase import resample_trajectory
from throwcli.predict.catchzone import catch_plane, plane_crossing
from throwcli.predict.kernels import blend_rows, finite_rows, same_rows
from throwcli.predict.physics import PhysicsModel, default_bounce, fit_bounce_model, fit_state, initial_state, NO_CONTACT
from throwcli.predict.predictor import Predictor
from throwcli.predict.types import Forecast

#: Horizon bins (s ahead) of the conformal scale.
CAL_TAU_S = (0.025, 0.05, 0.075, 0.1, 0.15, 0.2, 0.25, 0.3, 0.4, 0.5)
#: Spread floor (m per s ahead): two predictors that agree still carry this much uncertainty.
S_FLOOR = 0.05
#: Candidates of the hyperparameters chosen on the database.
PRIOR_W_GRID = (0.5, 1.0, 2.0, 4.0)
FORGET_GRID = (0.05, 0.08, 0.15, 0.3)
#: Drag coefficients tried by prediction error, as factors of the fleet's fitted value (a
#: selection among 0.8-1.2 was measured noisier than the fitted value itself: 1 only).
KD_FACTORS = (1.0,)
BLEND_GRID = tuple(np.round(np.linspace(0.0, 1.0, 11), 2))
#: Horizon bins on each side that share a bin's blend decision.
BLEND_WINDOW = 1
#: Most references queried for the calibration, and their observed counts.
CAL_MAX_QUERIES = 80
#: Fewest calibration ratios a horizon bin needs for its own scale.
CAL_MIN_RATIOS = 10
CAL_OBSERVED = (15, 30, 45)
#: Time step (s) of the predicted path whose crossing of the catch plane calibrates the
#: intercept's scale (the evaluation's too).
CAL_ICPT_STEP_S = 0.001


@dataclass
class FleetConstants:
    """What :func:`fit_fleet` measured on a set of references."""

    kd: float
    contact: float | None
    bounce: np.ndarray
    prior_w: float = config.PHYSICS_PRIOR_W
    forget_s: float = config.PHYSICS_FORGET_S
    blend: float = 1.0
    #: the blend weight per horizon bin (s ahead); empty: ``blend`` everywhere
    blend_tau: tuple = ()
    blend_b: tuple = ()
    scale_tau: tuple = CAL_TAU_S
    scale_q: tuple = field(default_factory=lambda: tuple([np.nan] * len(CAL_TAU_S)))
    n_bounces: int = 0
    #: the intercept's conformal scale per horizon bin (empty: the position's scale)
    icpt_tau: tuple = ()
    icpt_q: tuple = ()

    def weight(self, tau: np.ndarray) -> np.ndarray:
        """Physics's blend weight at ``tau`` seconds ahead."""
        if len(self.blend_tau) == 0:
            return np.full(np.shape(tau), float(self.blend))
        return np.interp(tau, self.blend_tau, self.blend_b)

    def scale(self, tau: np.ndarray) -> np.ndarray:
        """The conformal scale at ``tau`` seconds ahead (NaN when nothing was calibrated)."""
        if len(self.scale_tau) == 0:
            return np.full(np.shape(tau), np.nan)
        return np.interp(tau, self.scale_tau, self.scale_q)

    def intercept_radius(self, radius, tau):
        """The 90 % radius of the intercept (where the path crosses a catch plane ``tau``
        seconds ahead) from the position's ``radius`` there: ``radius * q_icpt(tau) / q(tau)``
        (the same spread, the intercept's own scale); ``radius`` itself when no intercept
        scale was calibrated."""
        if len(self.icpt_tau) == 0:
            return np.asarray(radius, dtype=np.float64) * 1.0
        return np.asarray(radius, dtype=np.float64) * np.interp(tau, self.icpt_tau, self.icpt_q) / self.scale(tau)


@dataclass
class HybridResult:
    """Positions, 90 % radius and the two components at the query times."""

    positions: np.ndarray
    radius: np.ndarray
    physics: np.ndarray
    knn: np.ndarray
    knn_answered: np.ndarray  # bool per time: the k-NN (and not physics alone) contributed


def grid_observation(t_obs, p_obs, fps: float) -> np.ndarray:
    """Observed positions at their times onto ``t_obs[0] + j / fps`` (linear; NaN inside a
    dropout: a gap stays a gap)."""
    t = np.asarray(t_obs, dtype=np.float64)
    p = np.asarray(p_obs, dtype=np.float64)
    ok = np.all(np.isfinite(p), axis=1)
    t, p = t[ok], p[ok]
    if len(t) < 2:
        return p.copy()
    return resample_trajectory(t, p, fps, "linear", bridge=False)


#: Drag coefficients (1/m) tried per reference (a tennis ball ~0.02, a table-tennis ball ~0.15).
KD_GRID = np.array([0.0, 0.005, 0.01, 0.015, 0.02, 0.025, 0.03, 0.04, 0.05, 0.06, 0.08, 0.1, 0.12, 0.14, 0.16, 0.18, 0.2, 0.25, 0.3, 0.4])


def fleet_drag_fast(times, positions, g: float = config.GRAVITY_M_S2, grid=KD_GRID) -> float:
    """The fleet drag coefficient (1/m): the median over references of the ``kd`` whose
    drag-and-Magnus fit to the free flight before the lowest point fits best (on
    :data:`KD_GRID`)."""
    best = []
    for t, p in zip(times, positions):
        ib = int(np.argmin(p[:, 2]))
        n = min(ib - 2, 40)
        if n < 12:
            continue
        tt = np.ascontiguousarray(t[:n])
        pp = np.ascontiguousarray(p[:n])
        valid = np.ones(n, dtype=np.bool_)
        x0 = initial_state(tt, pp)
        costs = []
        for kd in grid:
            x = fit_state(tt, pp, valid, x0, float(kd), g, config.PHYSICS_STEP_S, 1e-6, config.PHYSICS_ITERS, np.ones(n))
            pred = PhysicsModel(float(kd), None).predict(x, tt[0], tt)
            costs.append(float(np.sum((pred - pp) ** 2)))
        best.append(float(grid[int(np.argmin(costs))]))
    return float(np.median(best)) if best else float(config.DRAG_KD_PER_M)


def fit_fleet(times, positions, fps: float, contact: float | None, groups=None) -> FleetConstants:
    """Measure the constants of the hybrid predictor on references at their own times: drag
    (the median of per-reference fits), bounce map, then (by leave-one-out over the references,
    leaving out each one's group) the Magnus prior and the forgetting time of the fit, the drag
    factor (:data:`KD_FACTORS`) that predicts best, the blend weight and the conformal scale.

    Parameters
    ----------
    times, positions : lists of ndarray
        The references (seconds, metres).
    fps : float
        The k-NN grid's rate.
    contact : float or None
        Ball-centre height at contact with the known plane.
    groups : array_like, optional
        Group (session) of each reference; default: each its own.
    """
    times = [np.asarray(t, dtype=np.float64) for t in times]
    positions = [np.asarray(p, dtype=np.float64) for p in positions]
    cal_refs = np.unique(np.linspace(0, len(times) - 1, min(len(times), CAL_MAX_QUERIES)).round().astype(int))
    kd = fleet_drag_fast([times[i] for i in cal_refs], [positions[i] for i in cal_refs])
    if contact is not None:
        B, nb = fit_bounce_model(positions, times, contact, kd)
    else:
        B, nb = default_bounce(), 0
    consts = FleetConstants(kd, contact, B, n_bounces=nb)
    groups = np.arange(len(times)) if groups is None else np.asarray(groups)
    # the calibration queries: at most CAL_MAX_QUERIES references, evenly spread
    cal = np.unique(np.linspace(0, len(times) - 1, min(len(times), CAL_MAX_QUERIES)).round().astype(int))
    from throwcli.io.database import database_from_arrays

    db = database_from_arrays([resample_trajectory(t, p, fps) for t, p in zip(times, positions)], fps=fps)
    # leave-one-out predictions of the references: physics per prior, k-NN once
    taus = np.asarray(CAL_TAU_S)
    recs = []  # (tau, truth, knn, {prior: physics})
    for q in cal:
        t, p = times[q], positions[q]
        excl = [int(j) for j in np.flatnonzero(groups == groups[q])]
        for n in CAL_OBSERVED:
            if len(t) < n + 5:
                continue
            t_obs, p_obs = t[:n], p[:n]
            tq = t_obs[-1] + taus
            inside = tq <= t[-1]
            if not inside.any():
                continue
            tq = tq[inside]
            truth = np.column_stack([np.interp(tq, t, p[:, a]) for a in range(3)])
            hp = HybridPredictor(db, fps, consts, exclude=excl)
            kn, answered = hp.knn_times(t_obs, p_obs, tq)
            ph = {(w, fg, 1.0): PhysicsModel(kd, contact, B, prior_w=w, forget_s=fg)(t_obs, p_obs, tq) for w in PRIOR_W_GRID for fg in FORGET_GRID}
            recs.append((taus[inside], truth, kn, answered, ph, t_obs, p_obs, tq))
    if not recs:
        return consts

    def med_err(get):
        # the geometric mean over horizon bins of the median error (what the evaluation reports
        # per horizon): every horizon counts alike, where an arithmetic mean would let the
        # longest horizons, whose errors are largest, decide alone
        e = np.concatenate([np.linalg.norm(get(r) - r[1], axis=1) for r in recs])
        tau = np.concatenate([r[0] for r in recs])
        meds = [np.median(e[(tau == tb) & np.isfinite(e)]) for tb in np.unique(tau) if np.any((tau == tb) & np.isfinite(e))]
        return float(np.exp(np.mean(np.log(np.maximum(meds, 1e-12))))) if meds else np.inf

    # the prior, forgetting time and blend that minimise the median errors over the horizons
    w = min(((a, b, 1.0) for a in PRIOR_W_GRID for b in FORGET_GRID), key=lambda key: med_err(lambda r: r[4][key]))
    # then the drag coefficient that predicts best, around the fleet's fitted value
    for r in recs:
        for f in KD_FACTORS:
            if f != 1.0:
                r[4][(w[0], w[1], f)] = PhysicsModel(kd * f, contact, B, prior_w=w[0], forget_s=w[1])(r[5], r[6], r[7])
    f_best = min(KD_FACTORS, key=lambda f: med_err(lambda r: r[4][(w[0], w[1], f)]))
    consts.prior_w, consts.forget_s = w[0], w[1]
    consts.kd = kd * f_best
    w = (w[0], w[1], f_best)

    def blended(r, b):
        kn = np.where(r[3][:, None], r[2], r[4][w])
        bb = b if np.isscalar(b) else b(r[0])[:, None]
        return bb * r[4][w] + (1.0 - bb) * kn

    consts.blend = float(min(BLEND_GRID, key=lambda b: med_err(lambda r: blended(r, b))))
    # the blend weight per horizon bin (physics wins short, the k-NN may help long)
    errs = {b: (np.concatenate([np.linalg.norm(blended(r, b) - r[1], axis=1) for r in recs]), np.concatenate([r[0] for r in recs]))
            for b in BLEND_GRID}
    bt = blend_by_bin(errs, CAL_TAU_S, consts.blend)
    consts.blend_tau, consts.blend_b = tuple(CAL_TAU_S), tuple(float(b) for b in bt)
    # conformal scale per horizon bin
    ratios = {tb: [] for tb in CAL_TAU_S}
    for r in recs:
        pos = blended(r, consts.weight)
        s = disagreement(r[4][w], np.where(r[3][:, None], r[2], r[4][w]), r[0])
        e = np.linalg.norm(pos - r[1], axis=1)
        for j, tau in enumerate(r[0]):
            tb = CAL_TAU_S[int(np.argmin(np.abs(np.asarray(CAL_TAU_S) - tau)))]
            if np.isfinite(e[j]):
                ratios[tb].append(e[j] / s[j])
    pooled = np.concatenate([np.asarray(v, dtype=float) for v in ratios.values()])
    q_all = float(np.quantile(pooled, 0.9)) if len(pooled) >= CAL_MIN_RATIOS else np.nan
    qs = []
    for tb in CAL_TAU_S:
        v = np.asarray(ratios[tb])
        # a bin with too few queries takes the pooled scale (none at all: no radius)
        qs.append(float(np.quantile(v, 0.9)) if len(v) >= CAL_MIN_RATIOS else q_all)
    qs = np.asarray(qs)
    ok = np.isfinite(qs)
    consts.scale_tau = tuple(np.asarray(CAL_TAU_S)[ok])
    consts.scale_q = tuple(qs[ok])
    consts.icpt_tau, consts.icpt_q = _intercept_scale(times, positions, cal, groups, db, fps, consts)
    return consts


def _intercept_scale(times, positions, cal, groups, db, fps, consts) -> tuple:
    """``(tau bins, 90 % scales)`` of the intercept radius, by leave-one-out over the
    calibration references' own time-to-go queries (observed up to :data:`CAL_TAU_S` before
    their last sample, the catch plane through it, :func:`throwcli.predict.catchzone.catch_plane`).

    At a catch plane the error along the path turns into a time error, so the point's error is
    smaller than the position's at a fixed time, and the observation is longer than the fixed
    horizons' :data:`CAL_OBSERVED`: the position's scale would over-cover. The ratio is the
    intercept point's error over the spread (:func:`disagreement`) at the crossing, binned by
    the crossing's time ahead."""
    ratios = {tb: [] for tb in CAL_TAU_S}
    bins = np.asarray(CAL_TAU_S)
    for q in cal:
        t, p = times[q], positions[q]
        _, normal = catch_plane(t, p)
        if normal is None:
            continue
        hp = HybridPredictor(db, fps, consts, exclude=[int(j) for j in np.flatnonzero(groups == groups[q])])
        for ttg in CAL_TAU_S:
            n = int(np.searchsorted(t, t[-1] - ttg, side="right"))
            if n < CAL_OBSERVED[0]:
                continue
            t_obs, p_obs = t[:n], p[:n]
            tq = t_obs[-1] + np.arange(1, int((t[-1] - t_obs[-1] + 0.3) / CAL_ICPT_STEP_S) + 1) * CAL_ICPT_STEP_S
            res = hp.predict_times(t_obs, p_obs, tq)
            hit = plane_crossing(tq, res.positions, p[-1], normal)
            if hit is None:
                continue
            j = min(hit[2], len(tq) - 1)
            tau = tq[j] - t_obs[-1]
            kn = res.knn[j] if res.knn_answered[j] else res.physics[j]
            s = float(disagreement(res.physics[j][None], kn[None], np.array([tau]))[0])
            e = float(np.linalg.norm(hit[1] - p[-1]))
            if np.isfinite(e) and s > 0:
                ratios[CAL_TAU_S[int(np.argmin(np.abs(bins - tau)))]].append(e / s)
    pooled = np.concatenate([np.asarray(v, dtype=float) for v in ratios.values()])
    if len(pooled) < CAL_MIN_RATIOS:
        return (), ()
    q_all = float(np.quantile(pooled, 0.9))
    qs = [float(np.quantile(ratios[tb], 0.9)) if len(ratios[tb]) >= CAL_MIN_RATIOS else q_all for tb in CAL_TAU_S]
    return tuple(float(x) for x in CAL_TAU_S), tuple(qs)


_ZERO = np.zeros(1)
_ONE = np.ones(1)


def _bins(consts: FleetConstants) -> tuple:
    """``(blend_tau, blend_b, scale_tau, scale_q)`` as arrays for :func:`blend_rows` (one bin
    where none were fitted: the constant blend, a NaN scale), as
    :meth:`FleetConstants.weight` and :meth:`FleetConstants.scale` interpolate them."""
    bt, bb = (np.asarray(consts.blend_tau, dtype=np.float64), np.asarray(consts.blend_b, dtype=np.float64)) if len(consts.blend_tau) \
        else (_ZERO, np.array([float(consts.blend)]))
    st, sq = (np.asarray(consts.scale_tau, dtype=np.float64), np.asarray(consts.scale_q, dtype=np.float64)) if len(consts.scale_tau) \
        else (_ZERO, np.array([np.nan]))
    return bt, bb, st, sq


def blend_by_bin(errs: dict, bins=CAL_TAU_S, fallback: float = 1.0, window: int = BLEND_WINDOW, min_n: int = CAL_MIN_RATIOS) -> list:
    """Physics's blend weight per horizon bin from held-out errors.

    For bin i the score of a weight is the geometric mean of its median errors over bins
    ``i - window .. i + window`` (so that one bin's few queries do not decide alone); by the
    one-standard-error rule the most physics-heavy weight whose score lies within one standard
    error of the best score is chosen: the k-NN's share must be earned, not won by noise.

    Parameters
    ----------
    errs : dict
        ``{weight: (errors (N,), tau (N,))}`` over the same queries for every weight; ``tau``
        holds each error's horizon bin (a value of ``bins``).
    bins : sequence of float
    fallback : float
        The weight of a bin with fewer than ``min_n`` errors.

    Returns
    -------
    list of float
    """
    grid = sorted(errs)
    log_med, log_se = {}, {}
    for b in grid:
        e, tau = errs[b]
        for i, tb in enumerate(bins):
            v = e[(tau == tb) & np.isfinite(e)]
            if len(v) >= min_n:
                med = max(float(np.median(v)), 1e-12)
                log_med[b, i] = np.log(med)
                # the standard error of a median (1.2533 sigma / sqrt(n)), relative: of its log
                log_se[b, i] = 1.2533 * float(np.std(v)) / (med * np.sqrt(len(v)))
            else:
                log_med[b, i] = log_se[b, i] = np.nan
    out = []
    for i in range(len(bins)):
        win = range(max(i - window, 0), min(i + window + 1, len(bins)))
        score = {b: np.mean([log_med[b, j] for j in win]) for b in grid}
        if not (all(np.isfinite(log_med[b, i]) for b in grid) and all(np.isfinite(v) for v in score.values())):
            out.append(float(fallback))
            continue
        best = min(grid, key=lambda b: score[b])
        se = np.sqrt(np.mean([log_se[best, j] ** 2 for j in win]) / len(win))
        out.append(float(max(b for b in grid if score[b] <= score[best] + se)))
    return out


def disagreement(physics: np.ndarray, knn: np.ndarray, tau: np.ndarray) -> np.ndarray:
    """``|physics - knn| + S_FLOOR * tau`` (m): the spread the conformal scale multiplies."""
    return np.linalg.norm(physics - knn, axis=1) + S_FLOOR * np.asarray(tau, dtype=np.float64)


class HybridPredictor:
    """Physics blended with the k-NN, with a 90 % radius (see the module docstring).

    Parameters
    ----------
    db : ReferenceDB
        The references on the grid (``db.fps``).
    fps : float
        The grid's rate.
    consts : FleetConstants
    exclude : optional
        References to leave out of the k-NN (leave-one-out).
    params : PredictParams, optional
        The caller's options (k-NN options, horizon, floor; default :class:`PredictParams`).
    """

    def __init__(self, db: ReferenceDB, fps: float, consts: FleetConstants, exclude=None, params: PredictParams | None = None):
        self.db = db
        self.fps = float(fps)
        self.consts = consts
        self.physics = PhysicsModel(consts.kd, consts.contact, consts.bounce, prior_w=consts.prior_w, forget_s=consts.forget_s)
        self.exclude = exclude
        self._prev = None
        base = params if params is not None else PredictParams()
        # a k beyond the references is the caller's error (Predictor says so), except where the
        # leave-one-out exclusion took them
        k = base.k if exclude is None else min(base.k, db.n_trajectories - len(exclude))
        kp = replace(base, k=max(k, 1), method="knn")
        self.knn = Predictor(db, self.fps, kp, exclude=exclude) if k >= 1 else None
        if self.knn is not None and db.n_trajectories <= config.HYBRID_SERIAL_MAX_REFS:
            self.knn.matcher.parallel = False  # a parallel region costs more than it saves here
        self._bins = _bins(consts)
        # per-query workspaces: the finite observed rows and their times, the physics rows
        self._t, self._p, self._ph = np.empty(128), np.empty((128, 3)), np.empty((0, 3))

    def knn_times(self, t_obs, p_obs, tq):
        """The k-NN's positions at ``tq`` and whether it answered there."""
        t_obs = np.asarray(t_obs, dtype=np.float64)
        out = np.full((len(tq), 3), np.nan)
        if self.knn is None:
            return out, np.zeros(len(tq), dtype=bool)
        obs = grid_observation(t_obs, p_obs, self.fps)
        self.knn.reset()
        end = len(obs) + int(np.ceil((float(np.max(tq)) - t_obs[-1]) * self.fps)) + 2
        fc = self.knn.query(obs, len(obs), end_index=end)
        if fc.fallback or len(fc.index) == 0:
            return out, np.zeros(len(tq), dtype=bool)
        tg = t_obs[0] + fc.index / self.fps
        for a in range(3):
            out[:, a] = np.interp(tq, tg, fc.positions[:, a], left=np.nan, right=np.nan)
        return out, np.all(np.isfinite(out), axis=1)

    def predict_times(self, t_obs, p_obs, tq, blend: float | None = None) -> HybridResult:
        """Predict at times ``tq`` (after the last observation) from positions at ``t_obs``.

        ``blend`` overrides the fitted weight of physics (1: physics alone)."""
        t_obs = np.asarray(t_obs, dtype=np.float64)
        p_obs = np.asarray(p_obs, dtype=np.float64)
        tq = np.asarray(tq, dtype=np.float64)
        ok = np.all(np.isfinite(p_obs), axis=1)
        ph = self.physics(t_obs[ok], p_obs[ok], tq)
        tau = tq - t_obs[ok][-1]
        bins = self._bins if blend is None else (_ZERO, np.array([float(blend)])) + self._bins[2:]
        if blend is None or blend < 1.0:
            # the k-NN answers even at blend weight 1: its disagreement is the spread
            kn, answered = self.knn_times(t_obs, p_obs, tq)
        else:
            kn, answered = np.full_like(ph, np.nan), np.zeros(len(tq), dtype=bool)
        kn_or = np.where(answered[:, None], kn, ph)
        pos, radius = np.empty_like(ph), np.empty(len(tq))
        blend_rows(ph, kn_or, tau, *bins, S_FLOOR, pos, radius)
        return HybridResult(pos, radius, ph, kn, answered)


    def query(self, observed: np.ndarray, n: int, end_index: int = 0):
        """Predict the grid indices after the first ``n`` rows of ``observed`` (on the grid at
        ``fps``, NaN rows for frames without a position), as :meth:`Predictor.query` does.

        Returns
        -------
        (Forecast, radius (h,), source (h,) of str)
            The k-NN's horizon and matches with the blended positions; ``source`` is ``knn``
            where the matched references reach, ``extrapolated`` beyond them, ``fallback``
            where no reference matched (physics alone).
        """
        obs = observed if (type(observed) is np.ndarray and observed.dtype == np.float64) else np.asarray(observed, dtype=np.float64)
        # the k-NN's rows are read once, right here: a view of its workspace will do
        fc = self.knn.query(obs, n, end_index, copy=False) if self.knn is not None else None
        if self._t.shape[0] < n:
            self._t, self._p = np.empty(2 * n), np.empty((2 * n, 3))
        nv = finite_rows(obs, n, self.fps, self._t, self._p)
        t_obs, p_obs = self._t[:nv], self._p[:nv]
        if fc is None:
            idx = np.arange(n, max(end_index, n - 1 + int(np.ceil(config.PREDICT_MAX_HORIZON_S * self.fps))) + 1)
            fb = True
            matches = None
        else:
            idx, fb, matches = fc.index, fc.fallback, fc.matches
        h = len(idx)
        bins = self._bins if not (fc is None or fb) else (_ZERO, _ONE) + self._bins[2:]
        pos, radius = np.empty((h, 3)), np.empty(h)
        if nv >= 3:
            w = self.physics.window(t_obs, p_obs)
            tw = t_obs[w]
            x = self._warm_fit(tw, p_obs[w])
            if self._ph.shape[0] < h:
                self._ph = np.empty((2 * h, 3))
            ph = self._ph[:h]
            # physics alone where the k-NN has no answer: blend weight 1, the spread its floor
            kn = ph if (fc is None or fb) else fc.positions
            self.physics.predict_blend(x, tw[0], idx, self.fps, t_obs[-1], kn, bins, S_FLOOR, ph, pos, radius)
        else:
            ph = fc.positions if fc is not None else np.repeat(p_obs[-1][None], h, axis=0)
            kn = ph if (fc is None or fb) else fc.positions
            blend_rows(ph, kn, idx / self.fps - t_obs[-1], *bins, S_FLOOR, pos, radius)
        source = np.empty(len(idx), dtype=object)
        if fb:
            source[:] = "fallback"
        else:
            ref_end = self.knn.ref_end
            # idx ascends: the grid indices the matched references reach come first
            cut = int(np.searchsorted(idx, ref_end, side="right"))
            source[:cut] = "knn"
            source[cut:] = "extrapolated"
        return Forecast(idx, pos, matches, bool(fb)), radius, source

    def _warm_fit(self, t_obs, p_obs):
        """The physics fit, started from the previous query's state when this observation
        extends it (a few iterations then suffice)."""
        prev = self._prev
        if prev is not None and len(t_obs) >= prev[0] and t_obs[0] == prev[3] and same_rows(p_obs, prev[1], prev[0]):
            x = self.physics.fit_finite(np.ascontiguousarray(t_obs), np.ascontiguousarray(p_obs), prev[2], int(config.PHYSICS_WARM_ITERS))
        else:
            x = self.physics.fit(t_obs, p_obs)
        self._prev = (len(t_obs), p_obs.copy(), x, t_obs[0])
        return x

    def reset(self) -> None:
        """Forget the previous query (a new flight)."""
        self._prev = None
        if self.knn is not None:
            self.knn.reset()


__all__ = ["FleetConstants", "HybridPredictor", "HybridResult", "blend_by_bin", "disagreement", "fit_fleet", "grid_observation",
           "NO_CONTACT"]
