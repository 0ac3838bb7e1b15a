"""Flight prediction from the k best reference trajectories (thesis 2.2.7, 3.9), progressively.

Prediction from matches
-----------------------
With the observation's grid indices ``0 .. n-1`` and a match at shift ``s`` (observed index
``i`` <-> reference index ``i + s``), the future grid index ``f >= n`` maps to reference index
``f + s``.

- ``positions`` mode: ``y(f) = sum_i w_i r_i(f + s_i)``.
- ``deltas`` mode (launch-independent): ``y(f) = o_a + sum_i w_i (r_i(f + s_i) - r_i(a + s_i))``
  with ``a`` the last observed index that has a position.

Weights: the plain average ``w_i = 1/k`` (eq. 2.2.13) or, weighted by resemblance
(eq. 2.2.14/2.2.15), ``w_i = (1 / (d_i + eps)) / sum_j 1 / (d_j + eps)`` with ``d_i`` the match
distance and ``eps`` = :data:`throwcli.config.KNN_WEIGHT_EPS_M` (0.1 mm), so that an exact match
(d = 0) dominates but keeps every weight in (0, 1].

Beyond the end of a reference: each matched reference is extended past its last sample by a
ballistic-with-drag extrapolation (``a = g - kd |v| v``, kd = :data:`config.DRAG_KD_PER_M`, RK4 at
the frame step) from its last position and a second-order backward-difference velocity. Every
future frame therefore gets an answer from all k matches and the average stays continuous
(coverage 100%). When no reference admits any shift (all too short), the drag baseline fitted
to the observation is used instead (``fallback``).

Horizon: from frame ``n`` to the last frame of the longest aligned matched reference, the
input's last frame, and further while the prediction stays above
:data:`config.PREDICT_Z_FLOOR_M`, at most :data:`config.PREDICT_MAX_HORIZON_S` after the last
observation (whichever of the last two is first; the first two always hold).

Catching (eq. 2.2.1): ``t_estimate + t_move <= t_flight`` with ``t_estimate`` the time of the
n-th observed frame plus the measured wall time of that prediction (matching + prediction),
and ``t_flight`` the time the predicted path first enters the catch zone (a sphere), found on
the polyline from the last observed position through the predicted positions. If the last
observed position is already inside the zone, no entry lies ahead (no intercept).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from numba import njit

from throwcli import config
from throwcli.predict.baselines import drag_predict
from throwcli.errors import UsageError
from throwcli.io.database import ReferenceDB
from throwcli.io.tracks import Observation, Truth
from throwcli.stages.knn import MODES, KnnMatcher, Matches, knn_match  # noqa: F401 (knn_match re-exported)


@dataclass
class PredictParams:
    """Options of the prediction (defaults from :mod:`throwcli.config`)."""

    k: int = config.KNN_K
    mode: str = config.KNN_MODE
    out_of_range_pct: float = config.KNN_OUT_OF_RANGE_PCT
    weighted: bool = False
    min_observed: int = config.MIN_OBSERVED
    t_move: float = config.T_MOVE_S
    catch_centre: tuple[float, float, float] = config.CATCH_ZONE_CENTRE
    catch_radius: float = config.CATCH_ZONE_RADIUS
    z_floor: float = config.PREDICT_Z_FLOOR_M
    max_horizon_s: float = config.PREDICT_MAX_HORIZON_S
    include_compute_time: bool = True
    #: refine each match's alignment to a fraction of a frame before predicting
    subframe: bool = True
    #: weights fitted to the observed window (convex combination), instead of 1/k or 1/(d+eps)
    fit_weights: bool = False

    def validate(self) -> "PredictParams":
        if self.mode not in MODES:
            raise UsageError(f"--mode must be one of {', '.join(MODES)}; got '{self.mode}'")
        if self.k < 1:
            raise UsageError(f"--k must be at least 1; got {self.k}")
        if not 0.0 <= self.out_of_range_pct <= 100.0:
            raise UsageError(f"--out-of-range must be between 0 and 100; got {self.out_of_range_pct}")
        if self.min_observed < 2:
            raise UsageError(f"--min-observed must be at least 2; got {self.min_observed}")
        if self.t_move < 0:
            raise UsageError(f"--t-move must be >= 0; got {self.t_move}")
        if not self.catch_radius > 0:
            raise UsageError(f"--catch-radius must be positive; got {self.catch_radius}")
        if len(self.catch_centre) != 3 or not np.all(np.isfinite(self.catch_centre)):
            raise UsageError("--catch-centre needs three finite numbers X,Y,Z")
        return self


@dataclass
class Intercept:
    """Where and when the path enters the catch zone."""

    t: float
    position: np.ndarray


@dataclass
class Prediction:
    """One prediction after ``observed`` frames (grid indices ``0 .. observed-1``).

    ``index`` are grid indices of the predicted frames (``frame = frame0 + index``).
    """

    observed: int
    index: np.ndarray
    frames: np.ndarray
    t: np.ndarray
    positions: np.ndarray
    matches: Matches | None
    fallback: bool = False
    intercept: Intercept | None = None
    t_estimate: float = float("nan")
    compute_s: float = 0.0
    catchable: bool = False


@dataclass
class ProgressiveResult:
    """All predictions of a flight, in increasing ``observed``."""

    observation: Observation
    params: PredictParams
    predictions: list[Prediction] = field(default_factory=list)

    @property
    def first_catchable(self) -> Prediction | None:
        for p in self.predictions:
            if p.catchable:
                return p
        return None


def weights_for(distances: np.ndarray, weighted: bool) -> np.ndarray:
    """k-NN weights: 1/k, or proportional to 1 / (d + eps) and normalised to sum 1."""
    d = np.asarray(distances, dtype=np.float64)
    if not weighted:
        return np.full(len(d), 1.0 / len(d))
    w = 1.0 / (d + config.KNN_WEIGHT_EPS_M)
    return w / w.sum()


def fit_weights(window_paths: np.ndarray, observed: np.ndarray) -> np.ndarray:
    """Convex weights (w_i >= 0, sum 1; eq. 2.2.15 up to w_i = 0) that make the weighted
    neighbours reproduce the observed window best in least squares.

    ``window_paths`` (k, n, 3): each neighbour's aligned path over the observed frames (in
    deltas mode already translated to the last observation); ``observed`` (n, 3), NaN rows
    ignored. Solved by non-negative least squares with the sum-to-one row weighted heavily.
    """
    from scipy.optimize import nnls

    ok = np.all(np.isfinite(observed), axis=1)
    A = window_paths[:, ok].reshape(window_paths.shape[0], -1).T
    b = observed[ok].ravel()
    lam = 10.0 * max(1.0, float(np.abs(b).max()))
    w, _ = nnls(np.vstack([A, np.full((1, A.shape[1]), lam)]), np.concatenate([b, [lam]]))
    total = w.sum()
    return w / total if total > 0 else np.full(len(w), 1.0 / len(w))


@njit(cache=True, inline="always")
def _ext_accel(vx, vy, vz, g, kd):
    """Drag-and-gravity acceleration ``g - kd |v| v`` (thesis 2.2.3), in the same operation order
    as the vector form ``-kd * sqrt(sum(v * v)) * v`` with ``g`` taken off z."""
    f = -kd * np.sqrt(vx * vx + vy * vy + vz * vz)
    return f * vx, f * vy, f * vz - g


@njit(cache=True)
def _ext_start(db, t, L, fps, state):
    """Initial state (position, second-order backward-difference velocity) of the continuation of
    reference t past its last sample (thesis 2.2.3); written to state[0:6]."""
    for c in range(3):
        state[c] = db[t, L - 1, c]
        if L >= 3:
            state[3 + c] = (3.0 * db[t, L - 1, c] - 4.0 * db[t, L - 2, c] + db[t, L - 3, c]) * (0.5 * fps)
        else:
            state[3 + c] = (db[t, L - 1, c] - db[t, L - 2, c]) * fps


@njit(cache=True)
def _ext_step(state, h, g, kd, out_row):
    """One frame of the ballistic-with-drag continuation: two RK4 steps of h (thesis 2.2.3).

    Scalar form of the vector RK4 with the same association of every operation, so the numbers
    are bit-identical to it."""
    px, py, pz = state[0], state[1], state[2]
    vx, vy, vz = state[3], state[4], state[5]
    hh = 0.5 * h
    h6 = h / 6.0
    for _ in range(2):
        a1x, a1y, a1z = _ext_accel(vx, vy, vz, g, kd)
        v2x = vx + hh * a1x
        v2y = vy + hh * a1y
        v2z = vz + hh * a1z
        a2x, a2y, a2z = _ext_accel(v2x, v2y, v2z, g, kd)
        v3x = vx + hh * a2x
        v3y = vy + hh * a2y
        v3z = vz + hh * a2z
        a3x, a3y, a3z = _ext_accel(v3x, v3y, v3z, g, kd)
        v4x = vx + h * a3x
        v4y = vy + h * a3y
        v4z = vz + h * a3z
        a4x, a4y, a4z = _ext_accel(v4x, v4y, v4z, g, kd)
        px = px + h6 * (vx + 2.0 * v2x + 2.0 * v3x + v4x)
        py = py + h6 * (vy + 2.0 * v2y + 2.0 * v3y + v4y)
        pz = pz + h6 * (vz + 2.0 * v2z + 2.0 * v3z + v4z)
        vx = vx + h6 * (a1x + 2.0 * a2x + 2.0 * a3x + a4x)
        vy = vy + h6 * (a1y + 2.0 * a2y + 2.0 * a3y + a4y)
        vz = vz + h6 * (a1z + 2.0 * a2z + 2.0 * a3z + a4z)
    state[0], state[1], state[2] = px, py, pz
    state[3], state[4], state[5] = vx, vy, vz
    out_row[0], out_row[1], out_row[2] = px, py, pz


@njit(cache=True)
def _extension(db, t, length, n_ext, fps, g, kd):
    """Ballistic-with-drag continuation of reference t past its end, n_ext frames (thesis 2.2.3)."""
    out = np.empty((n_ext, 3))
    state = np.empty(6)
    _ext_start(db, t, length, fps, state)
    h = 1.0 / fps / 2.0
    for i in range(n_ext):
        _ext_step(state, h, g, kd, out[i])
    return out


@njit(cache=True, inline="always")
def _ref_at(db, t, L, ext, x, c):
    """Reference position at fractional index x (linear interpolation; ext continues it)."""
    j = int(np.floor(x))
    if j < 0:
        j = 0
    u = x - j
    a = db[t, j, c] if j < L else ext[j - L, c]
    b = db[t, j + 1, c] if j + 1 < L else ext[j + 1 - L, c]
    return a + u * (b - a)


@njit(cache=True, inline="always")
def _interp_in(db, t, L, j, u, c):
    """Linear interpolation inside reference t at j + u; past its last sample the (empty)
    continuation reads as 0, as an unextended :func:`_ref_at` does (u is 0 there)."""
    a = db[t, j, c]
    b = db[t, j + 1, c] if j + 1 < L else 0.0
    return a + u * (b - a)


@njit(cache=True)
def _subframe_distance(q, valid, db, t, L, s, delta, deltas, i0, i1):
    """Mean distance (eq. 3.9.5) at the fractional alignment s + delta against the linearly
    interpolated reference; the caller keeps every index inside the reference."""
    acc = 0.0
    n = 0
    for i in range(i0, i1):
        if valid[i] == 0:
            continue
        x = i + s + delta
        j = int(np.floor(x))
        if j < 0:
            j = 0
        u = x - j
        j2 = 0
        u2 = 0.0
        if deltas:
            x2 = x + 1.0
            j2 = int(np.floor(x2))
            if j2 < 0:
                j2 = 0
            u2 = x2 - j2
        d2 = 0.0
        for c in range(3):
            r = _interp_in(db, t, L, j, u, c)
            if deltas:
                r = _interp_in(db, t, L, j2, u2, c) - r
            e = q[i, c] - r
            d2 += e * e
        acc += np.sqrt(d2)
        n += 1
    return acc / n if n > 0 else np.inf


@njit(cache=True)
def _refine_kernel(q, valid, db, lengths, traj, shift, deltas, iters):
    """Sub-frame alignment of each match: the fractional offset in [-1, 1] around its integer
    shift that minimises the mean distance (eq. 3.9.5) against the linearly interpolated
    reference, by golden-section search. Compared: observed elements whose reference index
    stays inside the reference for every offset in [-1, 1]."""
    k = traj.shape[0]
    m = q.shape[0]
    off = 1 if deltas else 0
    delta = np.zeros(k)
    dist = np.full(k, np.inf)
    gr = (np.sqrt(5.0) - 1.0) / 2.0
    for r in range(k):
        t = traj[r]
        s = shift[r]
        L = lengths[t]
        i0 = 1 - s if 1 - s > 0 else 0
        i1 = L - 1 - off - s
        if i1 > m:
            i1 = m
        cnt = 0
        for i in range(i0, i1):
            cnt += valid[i]
        if cnt == 0:
            continue
        a = -1.0
        b = 1.0
        c1 = b - gr * (b - a)
        c2 = a + gr * (b - a)
        f1 = _subframe_distance(q, valid, db, t, L, s, c1, deltas, i0, i1)
        f2 = _subframe_distance(q, valid, db, t, L, s, c2, deltas, i0, i1)
        for _ in range(iters):
            if f1 <= f2:
                b = c2
                c2 = c1
                f2 = f1
                c1 = b - gr * (b - a)
                f1 = _subframe_distance(q, valid, db, t, L, s, c1, deltas, i0, i1)
            else:
                a = c1
                c1 = c2
                f1 = f2
                c2 = a + gr * (b - a)
                f2 = _subframe_distance(q, valid, db, t, L, s, c2, deltas, i0, i1)
        x = 0.5 * (a + b)
        fx = _subframe_distance(q, valid, db, t, L, s, x, deltas, i0, i1)
        f0 = _subframe_distance(q, valid, db, t, L, s, 0.0, deltas, i0, i1)
        # keep the integer alignment unless the fractional one is really better
        if fx < f0:
            delta[r] = x
            dist[r] = fx
        else:
            dist[r] = f0
    return delta, dist


@njit(cache=True)
def _window_paths(db, lengths, traj, shift, delta, deltas, anchor_idx, anchor_pos, n, fps, g, kd):
    """Each match's own aligned path over grid indices 0..n-1, (k, n, 3): what
    the weighted sum of :func:`_predict_rows` combines, kept apart for the weight fit."""
    k = traj.shape[0]
    out = np.zeros((k, n, 3))
    for i in range(k):
        t = traj[i]
        s = shift[i] + delta[i]
        L = lengths[t]
        j_max = int(np.floor(n - 1 + s)) + 1
        n_ext = j_max - L + 2
        if n_ext < 2:
            n_ext = 2
        ext = _extension(db, t, L, n_ext, fps, g, kd)
        base = np.zeros(3)
        if deltas:
            for c in range(3):
                base[c] = anchor_pos[c] - _ref_at(db, t, L, ext, anchor_idx + s, c)
        for f in range(n):
            x = f + s
            for c in range(3):
                out[i, f, c] = base[c] + _ref_at(db, t, L, ext, x, c)
    return out


@njit(cache=True, inline="always")
def _ref_lazy(db, t, L, ext, state, nxt, i, x, h, g, kd, c):
    """:func:`_ref_at` for match i, computing its continuation only as far as it is read."""
    j = int(np.floor(x))
    if j < 0:
        j = 0
    u = x - j
    while j + 1 >= L + nxt[i]:
        _ext_step(state[i], h, g, kd, ext[i, nxt[i]])
        nxt[i] += 1
    a = db[t, j, c] if j < L else ext[i, j - L, c]
    b = db[t, j + 1, c] if j + 1 < L else ext[i, j + 1 - L, c]
    return a + u * (b - a)


@njit(cache=True)
def _predict_rows(db, lengths, traj, shift, delta, w, deltas, anchor_idx, anchor_pos, f_first, f_last, mandatory, z_floor, fps, g, kd, out, ext, state, nxt, base):
    """Weighted k-NN prediction (eq. 2.2.13/2.2.14) for grid indices f_first.., row by row into
    ``out``, stopping at the first index past ``mandatory`` whose height is below ``z_floor`` (or
    after f_last). Returns the number of rows kept. The same numbers as summing every row to
    ``f_last`` (``tests/naive_predict.py``) and then cutting at the floor, without computing the rows or continuations the cut drops."""
    k = traj.shape[0]
    h = 1.0 / fps / 2.0
    for i in range(k):
        _ext_start(db, traj[i], lengths[traj[i]], fps, state[i])
        nxt[i] = 0
        s = shift[i] + delta[i]
        for c in range(3):
            base[i, c] = 0.0
            if deltas:
                base[i, c] = anchor_pos[c] - _ref_lazy(db, traj[i], lengths[traj[i]], ext, state, nxt, i, anchor_idx + s, h, g, kd, c)
    kept = 0
    for f in range(f_first, f_last + 1):
        ax = 0.0
        ay = 0.0
        az = 0.0
        for i in range(k):
            t = traj[i]
            L = lengths[t]
            x = f + (shift[i] + delta[i])
            ax += w[i] * (base[i, 0] + _ref_lazy(db, t, L, ext, state, nxt, i, x, h, g, kd, 0))
            ay += w[i] * (base[i, 1] + _ref_lazy(db, t, L, ext, state, nxt, i, x, h, g, kd, 1))
            az += w[i] * (base[i, 2] + _ref_lazy(db, t, L, ext, state, nxt, i, x, h, g, kd, 2))
        r = f - f_first
        out[r, 0] = ax
        out[r, 1] = ay
        out[r, 2] = az
        if f > mandatory and az < z_floor:
            break
        kept = r + 1
    return kept


def catch_zone_entry(t, positions, centre, radius) -> Intercept | None:
    """First entry of the polyline ``positions`` (times ``t``) into the sphere (centre, radius).

    Linear interpolation between samples; None when the polyline starts inside the sphere or
    never enters it.
    """
    p = np.asarray(positions, dtype=np.float64)
    tt = np.asarray(t, dtype=np.float64)
    c = np.asarray(centre, dtype=np.float64)
    r2 = float(radius) ** 2
    if len(p) == 0 or np.sum((p[0] - c) ** 2) <= r2:
        return None
    a = p[:-1] - c
    d = p[1:] - p[:-1]
    A = np.sum(d * d, axis=1)
    B = 2.0 * np.sum(a * d, axis=1)
    C = np.sum(a * a, axis=1) - r2
    disc = B * B - 4.0 * A * C
    with np.errstate(invalid="ignore", divide="ignore"):
        u = (-B - np.sqrt(np.maximum(disc, 0.0))) / (2.0 * A)
    hit = (disc >= 0) & (A > 0) & (u >= 0) & (u <= 1)
    idx = np.flatnonzero(hit)
    if len(idx) == 0:
        return None
    i = int(idx[0])
    ui = float(u[i])
    return Intercept(float(tt[i] + ui * (tt[i + 1] - tt[i])), p[i] + ui * d[i])


class Predictor:
    """Per-flight prediction workspace: the database's arrays, a :class:`KnnMatcher` and scratch
    buffers, created once; :meth:`predict` then runs the per-frame k-NN match and prediction
    without rebuilding them (results identical to :func:`knn_predict`).

    Parameters
    ----------
    db : ReferenceDB
    fps : float
    params : PredictParams, optional
    exclude : optional
        Trajectories to leave out (see :func:`knn_match`).
    max_observed : int
        Expected longest observation (buffers grow past it when needed).
    warm_start : bool
        Seed each search's upper bound with the previous call's matches (exact either way; it
        only saves work when consecutive calls extend the same track).
    """

    def __init__(self, db: ReferenceDB, fps: float, params: PredictParams | None = None, exclude=None,
                 max_observed: int = 128, warm_start: bool = True):
        self.params = params = (params or PredictParams()).validate()
        self.db = db
        self.fps = float(fps)
        self.deltas = params.mode == "deltas"
        self.exclude = exclude
        try:
            self.matcher = KnnMatcher(db, params.k, params.mode, params.out_of_range_pct, exclude, max_observed)
        except ValueError:
            self.matcher = None  # a bad exclude: knn_match would fail on every call
        self.warm_start = bool(warm_start)
        self._last = None
        self._seen = np.empty((max(int(max_observed), 2), 3))
        self._seen_n = 0
        self._cap = int(np.ceil(params.max_horizon_s * self.fps))
        k = params.k
        self._w_plain = {j: np.full(j, 1.0 / j) for j in range(1, k + 1)}
        self._state = np.empty((k, 6))
        self._nxt = np.zeros(k, dtype=np.int64)
        self._base = np.empty((k, 3))
        self._zero_delta = np.zeros(k)
        self._rows = np.empty((0, 3))
        self._ext = np.empty((k, 0, 3))
        self._g = float(config.GRAVITY_M_S2)
        self._kd = float(config.DRAG_KD_PER_M)

    def reset(self) -> None:
        """Forget the previous call's matches (a new flight)."""
        self._last = None
        self._seen_n = 0

    def _extends(self, obs, n) -> bool:
        """Whether the first rows of this observation are the previous call's observation."""
        s = self._seen_n
        return self._last is not None and 0 < s <= n and np.array_equal(obs[:s], self._seen[:s], equal_nan=True)

    def _remember(self, obs, n, m) -> None:
        if not self.warm_start:
            return
        if m is None or len(m) < self.matcher.k:
            self._last = None
            self._seen_n = 0
            return
        if self._seen.shape[0] < n:
            self._seen = np.empty((max(n, 2 * self._seen.shape[0]), 3))
        self._seen[:n] = obs[:n]
        self._seen_n = n
        self._last = m

    def _buffers(self, n_rows, n_ext):
        if self._rows.shape[0] < n_rows:
            self._rows = np.empty((max(n_rows, 2 * self._rows.shape[0]), 3))
        if self._ext.shape[1] < n_ext:
            self._ext = np.empty((self._ext.shape[0], max(n_ext, 2 * self._ext.shape[1]), 3))

    def predict(self, observed: np.ndarray, n: int | None = None, end_index: int = 0, copy: bool = True):
        """Predict the frames after the first ``n`` observed positions (all rows when None).

        Parameters
        ----------
        observed : ndarray (>= n, 3), float64
            The track on the grid, NaN rows for frames without a position; only rows < n are read.
        n : int, optional
        end_index : int
            The horizon reaches at least this grid index.
        copy : bool
            False returns ``positions`` as a view of the workspace, valid until the next call.

        Returns
        -------
        index, positions, matches, fallback
            As :func:`knn_predict`.
        """
        obs = observed if (isinstance(observed, np.ndarray) and observed.dtype == np.float64) else np.asarray(observed, dtype=np.float64)
        n = obs.shape[0] if n is None else int(n)
        params = self.params
        fps = self.fps
        cap = n - 1 + self._cap
        m = None
        if self.matcher is not None and n >= 1:
            hint = self._last if (self.warm_start and self._extends(obs, n)) else None
            n_valid = self.matcher.prepare(obs, n)
            if n_valid >= 1:
                m = self.matcher._search(n_valid, hint)
            self._remember(obs, n, m)
        if m is None or len(m) == 0:
            o = obs[:n]
            valid = np.all(np.isfinite(o), axis=1)
            idx = np.arange(n, max(cap, end_index) + 1, dtype=np.int64)
            ti = np.flatnonzero(valid)
            pos = drag_predict(ti / fps, o[valid], idx / fps)
            return _floor_cut(idx, pos, end_index, params.z_floor) + (m, True)
        a = n - 1
        while a >= 0 and not (np.isfinite(obs[a, 0]) and np.isfinite(obs[a, 1]) and np.isfinite(obs[a, 2])):
            a -= 1
        deltas = self.deltas
        mt = self.matcher
        dist = m.distance
        delta = self._zero_delta[: len(m)]
        if params.subframe:
            delta, dref = _refine_kernel(mt.q[: mt.m], mt.valid[: mt.m], mt.positions, mt.lengths, m.traj, m.shift, deltas, 40)
            dist = np.where(np.isfinite(dref), dref, m.distance)
        lengths = mt.lengths
        ref_end = int(np.max(lengths[m.traj] - 1 - m.shift))
        mandatory = max(ref_end, end_index)
        f_last = max(mandatory, cap, n)
        anchor = obs[a].copy()
        if params.fit_weights and len(m) > 1:
            # fit on the observed window only; the weighted future is the same linear
            # combination, computed row by row like the other weightings
            window = _window_paths(mt.positions, lengths, m.traj, m.shift, delta, deltas, a, anchor, n, fps, self._g, self._kd)
            w = fit_weights(window, obs[:n])
        else:
            w = weights_for(dist, True) if params.weighted else self._w_plain[len(m)]
        # the continuation reads at most index floor(f_last + s + delta) + 1 of each match
        n_ext = f_last + int(np.max(m.shift)) + 4 - int(np.min(lengths[m.traj]))
        self._buffers(f_last - n + 1, max(n_ext, 2))
        kept = _predict_rows(mt.positions, lengths, m.traj, m.shift, delta, w, deltas, a, anchor, n, f_last, mandatory,
                             float(params.z_floor), fps, self._g, self._kd, self._rows, self._ext, self._state, self._nxt, self._base)
        pos = self._rows[:kept]
        return np.arange(n, n + kept, dtype=np.int64), (pos.copy() if copy else pos), m, False


def _floor_cut(idx, pos, mandatory, z_floor):
    """Cut where the prediction falls below the floor, once the mandatory part is done."""
    below = np.flatnonzero((idx > mandatory) & (pos[:, 2] < z_floor))
    keep = len(idx) if len(below) == 0 else int(below[0])
    keep = max(keep, int(np.searchsorted(idx, mandatory, side="right")))
    return idx[:keep], pos[:keep]


_CACHE: dict = {}


def _predictor_for(db, fps, params, exclude) -> Predictor:
    """The Predictor of the last knn_predict call with the same database object and options
    (a one-entry cache, so that per-frame callers of knn_predict do not rebuild it)."""
    ex = None if exclude is None else np.asarray(exclude)
    key = (id(db), id(db.positions), id(db.lengths), float(fps), repr(params),
           None if ex is None else (ex.dtype.str, ex.shape, ex.tobytes()))
    hit = _CACHE.get("p")
    if hit is not None and hit[0] == key and hit[1].db is db and hit[1].matcher is not None and hit[1].matcher.positions is db.positions:
        return hit[1]
    pr = Predictor(db, fps, params, exclude)
    _CACHE["p"] = (key, pr)
    return pr


def knn_predict(
    observed: np.ndarray,
    db: ReferenceDB,
    fps: float,
    params: PredictParams,
    end_index: int = 0,
    exclude=None,
) -> tuple[np.ndarray, np.ndarray, Matches | None, bool]:
    """Predict the frames after an observation (grid indices ``n, n+1, ...``).

    Parameters
    ----------
    observed : ndarray (n, 3)
        Observed positions on the grid, NaN rows for frames without a position.
    db : ReferenceDB
    fps : float
    params : PredictParams
    end_index : int
        The horizon reaches at least this grid index (e.g. the input's last frame).
    exclude : optional
        Trajectories to leave out (see :func:`knn_match`).

    Returns
    -------
    index : ndarray (h,), int64
        Predicted grid indices.
    positions : ndarray (h, 3)
    matches : Matches or None
    fallback : bool
        True when no reference admitted a shift and the drag baseline answered.

    See Also
    --------
    Predictor : the same with its workspace kept by the caller (one per flight).
    """
    obs = np.asarray(observed, dtype=np.float64)
    if obs.ndim != 2 or obs.shape[1] != 3:
        raise ValueError(f"observed must have shape (n, 3); got {obs.shape}")
    return _predictor_for(db, fps, params, exclude).predict(obs, obs.shape[0], end_index)


def predict_progressive(obs: Observation, db: ReferenceDB, params: PredictParams | None = None, progress=None) -> ProgressiveResult:
    """Predict after every observed count from ``params.min_observed`` to the last frame.

    ``progress`` is an optional callable(done, total).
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
        predictor.predict(obs.positions, n_warm, end_index=N - 1)
        predictor.reset()
    for j, n in enumerate(counts):
        if progress is not None:
            progress(j, len(counts))
        if cnt[n - 1] < 2:
            continue
        t_start = time.perf_counter()
        idx, pos, m, fb = predictor.predict(obs.positions, n, end_index=N - 1)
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


def result_tables(result: ProgressiveResult, db: ReferenceDB) -> tuple[pd.DataFrame, pd.DataFrame, pd.DataFrame]:
    """``predictions.csv``, ``matches.csv`` and ``intercept.csv`` as DataFrames (contract columns)."""
    pr, mr, ir = [], [], []
    for p in result.predictions:
        pr.append(pd.DataFrame({"observed": p.observed, "frame": p.frames, "t": p.t, "x": p.positions[:, 0], "y": p.positions[:, 1], "z": p.positions[:, 2]}))
        if p.matches is not None:
            for r in range(len(p.matches)):
                mr.append((p.observed, r + 1, p.matches.ids[r], int(p.matches.shift[r]), float(p.matches.distance[r])))
        if p.intercept is not None:
            ir.append((p.observed, p.intercept.t, *p.intercept.position))
    pred = pd.concat(pr, ignore_index=True) if pr else pd.DataFrame(columns=["observed", "frame", "t", "x", "y", "z"])
    match = pd.DataFrame(mr, columns=["observed", "rank", "trajectory", "shift", "distance"])
    icpt = pd.DataFrame(ir, columns=["observed", "t", "x", "y", "z"])
    return pred, match, icpt


def interpolate_path(t_path, p_path, t_query) -> np.ndarray:
    """Linear interpolation of a path (t ascending) at t_query; NaN outside its span."""
    out = np.full((len(np.atleast_1d(t_query)), 3), np.nan)
    tq = np.atleast_1d(np.asarray(t_query, dtype=np.float64))
    if len(t_path) == 0:
        return out
    inside = (tq >= t_path[0] - 1e-12) & (tq <= t_path[-1] + 1e-12)
    for c in range(3):
        out[inside, c] = np.interp(tq[inside], t_path, p_path[:, c])
    return out


def truth_errors(result: ProgressiveResult, truth: Truth) -> pd.DataFrame:
    """Prediction error against ground truth for every observed count.

    Columns: ``observed, end_error`` (the prediction at the truth's last frame, m),
    ``intercept_error`` (the predicted position at the time the true path enters the catch
    zone vs the true entry point, m; NaN when that entry is not in the predicted future),
    ``mean_error`` (mean over all predicted frames that have truth).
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
