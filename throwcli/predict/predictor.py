"""Flight prediction from the k best reference trajectories (thesis 2.2.7, 3.9).

A :class:`Predictor` is a search object in the manner of pynndescent's ``NNDescent``: built
once per database, frame rate and options (the k-NN matcher and every scratch buffer), made
ready with :meth:`Predictor.prepare` (compilation or the JIT cache, the database's prefix sums)
and then queried per observation with :meth:`Predictor.query`. Its owner (the progressive
loop, the evaluation, the benchmarks) keeps it for as long as it predicts from that database.

Prediction from matches (the kernels, :mod:`throwcli.predict.kernels`): each match's reference
continued past its end by a ballistic-with-drag extrapolation, the k of them combined with the
weights of :mod:`throwcli.predict.weights` (1/k, 1/(d + eps), or fitted), in ``positions`` mode
as they are, in ``deltas`` mode translated to the last observed position. When no reference
admits any shift (all too short), the drag baseline fitted to the observation answers instead
(``fallback``).

Horizon: from frame ``n`` to the last frame of the longest aligned matched reference, the
caller's ``end_index``, and further while the prediction stays above
:data:`config.PREDICT_Z_FLOOR_M`, at most :data:`config.PREDICT_MAX_HORIZON_S` after the last
observation (whichever of the last two is first; the first two always hold).
"""

from __future__ import annotations

import numpy as np

from throwcli import config
from throwcli.config import PredictParams
from throwcli.io.database import ReferenceDB
from throwcli.predict.baselines import drag_predict
from throwcli.predict.kernels import last_finite, match_extent, predict_rows, refine_alignment, same_rows, window_paths
from throwcli.predict.types import Forecast
from throwcli.predict.weights import fit_weights, weights_for
from throwcli.stages.knn import KnnMatcher, check_observed

#: Golden-section iterations of the sub-frame alignment (interval 2 * 0.618**40 ~ 1e-8 frames).
SUBFRAME_ITERS = 40
#: Kept reference continuations per neighbour (the k-NN's neighbours change little between frames).
SLOTS_PER_K = 4


def make_matcher(db: ReferenceDB, params: PredictParams, exclude=None, max_observed: int = 128,
                 backend: str = "cpu") -> KnnMatcher:
    """The k-NN matcher of a backend: :class:`~throwcli.stages.knn.KnnMatcher`, or for
    ``cuda`` its GPU twin :class:`throwcli.stages.knn_cuda.CudaKnnMatcher` (same interface
    and results; numba-cuda is imported only then)."""
    if backend == "cuda":
        from throwcli.stages.knn_cuda import CudaKnnMatcher

        return CudaKnnMatcher(db, params.k, params.mode, params.out_of_range_pct, exclude, max_observed)
    return KnnMatcher(db, params.k, params.mode, params.out_of_range_pct, exclude, max_observed)


class Predictor:
    """k-NN prediction from one reference database, with its workspace kept between queries.

    Parameters
    ----------
    db : ReferenceDB
        The reference database at the flight's frame rate.
    fps : float
        The flight's frame rate.
    params : PredictParams, optional
        Validated here (:meth:`PredictParams.validate`).
    exclude : optional
        Trajectories to leave out (see :func:`throwcli.stages.knn.knn_match`).
    max_observed : int
        Expected longest observation (buffers grow past it when needed).
    warm_start : bool
        Seed each search's upper bound with the previous query's matches (exact either way; it
        only saves work when consecutive queries extend the same track).
    backend : {"cpu", "cuda"}
        Where the k-NN search runs (:func:`make_matcher`); a resolved backend name.

    Raises
    ------
    ParameterError
        A bad option (see :meth:`PredictParams.validate`,
        :func:`throwcli.stages.knn.validate_search`).
    """

    def __init__(self, db: ReferenceDB, fps: float, params: PredictParams | None = None, exclude=None,
                 max_observed: int = 128, warm_start: bool = True, backend: str = "cpu"):
        self.params = params = (params or PredictParams()).validate()
        self.db = db
        self.fps = float(fps)
        self.deltas = params.mode == "deltas"
        self.exclude = exclude
        self.matcher = make_matcher(db, params, exclude, max_observed, backend)
        self.warm_start = bool(warm_start)
        self._last = None
        #: the last grid index the last query's aligned references reach (-1: no matches)
        self.ref_end = -1
        self._seen = np.empty((max(int(max_observed), 2), 3))
        self._seen_n = 0
        self._cap = int(np.ceil(params.max_horizon_s * self.fps))
        k = params.k
        self._w_plain = {j: np.full(j, 1.0 / j) for j in range(1, k + 1)}
        # the references' continuations, kept between queries (each depends on its reference
        # alone): SLOTS_PER_K * k slots, the least recently used one taken for a new reference
        n_slots = SLOTS_PER_K * k
        self._state = np.empty((n_slots, 6))
        self._nxt = np.full(n_slots, -1, dtype=np.int64)
        self._ext = np.empty((n_slots, 0, 3))
        self._slot_of = {}
        self._slot_ref = [-1] * n_slots
        self._slot_age = [0] * n_slots
        self._tick = 0
        self._slots = np.empty(k, dtype=np.int64)
        self._base = np.empty((k, 3))
        self._zero_delta = np.zeros(k)
        self._rows = np.empty((0, 3))
        self._g = float(config.GRAVITY_M_S2)
        self._kd = float(config.DRAG_KD_PER_M)
        contact = db.contact_z() if hasattr(db, "contact_z") else None
        e_n, e_t = config.BOUNCE_RESTITUTION
        # the continuation bounces on a known plane rather than flying through it
        self._bounce = np.array([-1e30 if contact is None else contact, e_n, e_t])

    def prepare(self, observed: np.ndarray | None = None, n: int | None = None, end_index: int = 0) -> "Predictor":
        """Make the first real query cost only its own work: run one throwaway query (Numba
        compiles or loads its cache, the database's prefix sums are computed, buffers grow),
        then :meth:`reset`.

        A live system does this before the ball is thrown.

        Parameters
        ----------
        observed : ndarray (>= n, 3), optional
            A representative observation (default: the first ``params.min_observed``
            positions of the database's first trajectory).
        n, end_index : int, optional
            As :meth:`query`.

        Returns
        -------
        Predictor
            self.
        """
        if observed is None:
            observed = self.db.trajectory(0)[: self.params.min_observed]
        self.query(observed, n, end_index)
        self.reset()
        return self

    def reset(self) -> None:
        """Forget the previous query's matches and the search's kept bounds (a new flight)."""
        self._last = None
        self._seen_n = 0
        self.matcher.forget()

    def _extends(self, obs, n) -> bool:
        """Whether the first rows of this observation are the previous query's observation."""
        s = self._seen_n
        return self._last is not None and 0 < s <= n and same_rows(obs, self._seen, s)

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
            self._nxt[:] = -1  # the kept continuations went with the old buffer

    def _slots_for(self, traj) -> np.ndarray:
        """The continuation slot of each matched reference (its kept one, else the least
        recently used slot, restarted)."""
        self._tick += 1
        tick, slot_of, ref, age = self._tick, self._slot_of, self._slot_ref, self._slot_age
        out = self._slots[: len(traj)]
        for i, t in enumerate(traj.tolist()):
            sl = slot_of.get(t)
            if sl is None:
                sl = min(range(len(age)), key=age.__getitem__)  # never one of this query's: they are newest
                if ref[sl] >= 0:
                    del slot_of[ref[sl]]
                slot_of[t], ref[sl] = sl, t
                self._nxt[sl] = -1
            age[sl] = tick
            out[i] = sl
        return out

    def query(self, observed: np.ndarray, n: int | None = None, end_index: int = 0, copy: bool = True) -> Forecast:
        """Predict the frames after the first ``n`` observed positions (all rows when None).

        Parameters
        ----------
        observed : ndarray (>= n, 3), float64
            The track on the grid, NaN rows for frames without a position; only rows < n are read.
        n : int, optional
        end_index : int
            The horizon reaches at least this grid index (e.g. the input's last frame).
        copy : bool
            False returns ``positions`` as a view of the workspace, valid until the next query.

        Returns
        -------
        Forecast
            ``(index, positions, matches, fallback)``.
        """
        obs = observed if (isinstance(observed, np.ndarray) and observed.dtype == np.float64) else np.asarray(observed, dtype=np.float64)
        n = obs.shape[0] if n is None else int(n)
        params = self.params
        fps = self.fps
        cap = n - 1 + self._cap
        m = None
        if n >= 1:
            hint = self._last if (self.warm_start and self._extends(obs, n)) else None
            if self.matcher.load(obs, n) >= 1:
                m = self.matcher.search(hint)
            self._remember(obs, n, m)
        if m is None or len(m) == 0:
            self.ref_end = -1
            o = obs[:n]
            valid = np.all(np.isfinite(o), axis=1)
            idx = np.arange(n, max(cap, end_index) + 1, dtype=np.int64)
            ti = np.flatnonzero(valid)
            pos = drag_predict(ti / fps, o[valid], idx / fps)
            return Forecast(*_floor_cut(idx, pos, end_index, params.z_floor), m, True)
        a = last_finite(obs, n)
        deltas = self.deltas
        mt = self.matcher
        dist = m.distance
        delta = self._zero_delta[: len(m)]
        if params.subframe:
            q, valid = mt.compared()
            delta, dref = refine_alignment(q, valid, mt.positions, mt.lengths, m.traj, m.shift, deltas, SUBFRAME_ITERS)
            if params.weighted:  # the refined distances serve the weights alone
                dist = np.where(np.isfinite(dref), dref, m.distance)
        lengths = mt.lengths
        ref_end, s_max, l_min = match_extent(lengths, m.traj, m.shift)
        self.ref_end = ref_end
        mandatory = max(ref_end, end_index)
        f_last = max(mandatory, cap, n)
        anchor = obs[a].copy()
        if params.fit_weights and len(m) > 1:
            # fit on the observed window only; the weighted future is the same linear
            # combination, computed row by row like the other weightings
            window = window_paths(mt.positions, lengths, m.traj, m.shift, delta, deltas, a, anchor, n, fps, self._g, self._kd, self._bounce)
            w = fit_weights(window, obs[:n])
        else:
            w = weights_for(dist, True) if params.weighted else self._w_plain[len(m)]
        # the continuation reads at most index floor(f_last + s + delta) + 1 of each match
        n_ext = f_last + s_max + 4 - l_min
        self._buffers(f_last - n + 1, max(n_ext, 2))
        kept = predict_rows(mt.positions, lengths, m.traj, m.shift, delta, w, deltas, a, anchor, n, f_last, mandatory,
                            float(params.z_floor), fps, self._g, self._kd, self._rows, self._ext, self._state, self._nxt, self._base, self._bounce,
                            self._slots_for(m.traj))
        pos = self._rows[:kept]
        return Forecast(np.arange(n, n + kept, dtype=np.int64), (pos.copy() if copy else pos), m, False)


def _floor_cut(idx, pos, mandatory, z_floor):
    """Cut where the prediction falls below the floor, once the mandatory part is done."""
    below = np.flatnonzero((idx > mandatory) & (pos[:, 2] < z_floor))
    keep = len(idx) if len(below) == 0 else int(below[0])
    keep = max(keep, int(np.searchsorted(idx, mandatory, side="right")))
    return idx[:keep], pos[:keep]


def knn_predict(
    observed: np.ndarray,
    db: ReferenceDB,
    fps: float,
    params: PredictParams,
    end_index: int = 0,
    exclude=None,
) -> Forecast:
    """One prediction of the frames after an observation (grid indices ``n, n+1, ...``).

    A one-off :class:`Predictor` (built, queried once, dropped): callers that predict more
    than once from the same database keep a :class:`Predictor` and call :meth:`Predictor.query`.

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
        Trajectories to leave out (see :func:`throwcli.stages.knn.knn_match`).

    Returns
    -------
    Forecast
        ``(index, positions, matches, fallback)``, as :meth:`Predictor.query`.
    """
    obs = check_observed(observed)
    return Predictor(db, fps, params, exclude, max_observed=max(obs.shape[0], 2), warm_start=False).query(obs, obs.shape[0], end_index)
