"""A physical flight model fitted to the observation: gravity, quadratic drag, a Magnus force
and a bounce on a known plane (thesis 2.2.3 extended; beyond the thesis for real flights).

Flight: ``dv/dt = -g e_z - kd |v| v + w x v`` with ``w`` the Magnus vector (the spin scaled by
the ball's lift coefficient, 1/s), integrated by RK4 with steps of at most ``h``. The state
``(p0, v0, w)`` at the first observed time is fitted by Levenberg-Marquardt (numerical Jacobian)
to the observed positions; ``kd`` is fixed (the fleet value measured on the reference
database, :func:`fleet_drag`) and ``w`` is pulled toward zero by a ridge term of weight
``1/prior_w^2`` (a 170 ms observation cannot pin a spin down by itself).

Bounce (when the contact height ``plane + ball radius`` is known): where the path crosses the
contact height downward, the velocity and the Magnus vector after contact are the linear map
``[v', w'] = B [v, w, 1]`` fitted on the bounces of the reference trajectories
(:func:`fit_bounce_model`, least squares with a small ridge); without a fitted map, the
coefficient of restitution ``e_n`` (vertical) and ``e_t`` (tangential) of
:data:`throwcli.config.BOUNCE_RESTITUTION` apply and the spin is kept.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from throwcli import config
from throwcli.predict.kernels import blend_rows

#: The contact height that means "no known plane".
NO_CONTACT = -1e30


def default_bounce(e_n: float | None = None, e_t: float | None = None) -> np.ndarray:
    """The bounce map ``B (6, 7)`` of plain coefficients of restitution: ``v_z' = -e_n v_z``,
    ``v_xy' = e_t v_xy``, ``w' = w``."""
    en, et = config.BOUNCE_RESTITUTION if e_n is None else (e_n, e_t)
    B = np.zeros((6, 7))
    B[0, 0] = et
    B[1, 1] = et
    B[2, 2] = -en
    for i in range(3):
        B[3 + i, 3 + i] = 1.0
    return B


@njit(cache=True, inline="always")
def _acc(vx, vy, vz, kd, wx, wy, wz, g):
    s = np.sqrt(vx * vx + vy * vy + vz * vz)
    return (-kd * s * vx + (wy * vz - wz * vy), -kd * s * vy + (wz * vx - wx * vz), -kd * s * vz + (wx * vy - wy * vx) - g)


@njit(cache=True)
def _rk4(st, hh, kd, g):
    """One RK4 step of the state [p, v, w] (w constant in flight)."""
    px, py, pz, vx, vy, vz, wx, wy, wz = st[0], st[1], st[2], st[3], st[4], st[5], st[6], st[7], st[8]
    a1 = _acc(vx, vy, vz, kd, wx, wy, wz, g)
    b = (vx + 0.5 * hh * a1[0], vy + 0.5 * hh * a1[1], vz + 0.5 * hh * a1[2])
    a2 = _acc(b[0], b[1], b[2], kd, wx, wy, wz, g)
    c = (vx + 0.5 * hh * a2[0], vy + 0.5 * hh * a2[1], vz + 0.5 * hh * a2[2])
    a3 = _acc(c[0], c[1], c[2], kd, wx, wy, wz, g)
    d = (vx + hh * a3[0], vy + hh * a3[1], vz + hh * a3[2])
    a4 = _acc(d[0], d[1], d[2], kd, wx, wy, wz, g)
    st[0] = px + hh / 6.0 * (vx + 2.0 * b[0] + 2.0 * c[0] + d[0])
    st[1] = py + hh / 6.0 * (vy + 2.0 * b[1] + 2.0 * c[1] + d[1])
    st[2] = pz + hh / 6.0 * (vz + 2.0 * b[2] + 2.0 * c[2] + d[2])
    st[3] = vx + hh / 6.0 * (a1[0] + 2.0 * a2[0] + 2.0 * a3[0] + a4[0])
    st[4] = vy + hh / 6.0 * (a1[1] + 2.0 * a2[1] + 2.0 * a3[1] + a4[1])
    st[5] = vz + hh / 6.0 * (a1[2] + 2.0 * a2[2] + 2.0 * a3[2] + a4[2])


@njit(cache=True)
def fly(state0, t0, times, kd, g, h, contact, B, out):
    """Integrate the flight (thesis 2.2.3 with Magnus force and bounce) from ``state0 (9,)`` =
    ``[p, v, w]`` at ``t0`` to every time of ``times`` (ascending, >= t0), into ``out (n, 3)``.

    ``contact``: the ball centre's height at contact (``-1e30``: no plane); a step that ends
    below it while descending is cut at the crossing (linear in the step), the bounce map ``B``
    applied there, and the rest of the step flown after the bounce. Returns the number of bounces.
    """
    st = state0.copy()
    return _fly_inplace(st, t0, times, kd, g, h, contact, B, out)


@njit(cache=True)
def _fly_inplace(st, t0, times, kd, g, h, contact, B, out):
    """:func:`fly` advancing ``st`` itself."""
    tc = t0
    nb = 0
    prev = st.copy()
    for i in range(times.shape[0]):
        span = times[i] - tc
        if span > 0.0:
            steps = int(np.ceil(span / h - 1e-9))
            hh = span / steps
            for _ in range(steps):
                prev[:] = st
                _rk4(st, hh, kd, g)
                if st[2] < contact and st[5] < 0.0 and prev[2] >= contact:
                    u = (prev[2] - contact) / (prev[2] - st[2])
                    st[:] = prev
                    _rk4(st, u * hh, kd, g)
                    x = np.empty(7)
                    for j in range(6):
                        x[j] = st[3 + j]
                    x[6] = 1.0
                    for j in range(6):
                        acc = 0.0
                        for m in range(7):
                            acc += B[j, m] * x[m]
                        st[3 + j] = acc
                    st[2] = contact
                    if st[5] < 0.0:
                        st[5] = -st[5]
                    _rk4(st, (1.0 - u) * hh, kd, g)
                    nb += 1
            tc = times[i]
        out[i, 0] = st[0]
        out[i, 1] = st[1]
        out[i, 2] = st[2]
    return nb


@njit(cache=True)
def fly_blend(state0, t0, idx, fps, t_last, kd, g, h, contact, B, kn, blend_tau, blend_b, scale_tau, scale_q, s_floor, ph, pos, radius):
    """The hybrid's rows in one call: the flight (:func:`fly`, thesis 2.2.3 extended) from
    ``state0`` at ``t0`` to the grid indices ``idx`` (times ``idx / fps``) into ``ph``, blended
    with the k-NN's rows ``kn`` (:func:`throwcli.predict.kernels.blend_rows`, horizons after
    ``t_last``) into ``pos`` and ``radius``."""
    nq = idx.shape[0]
    tq = np.empty(nq)
    tau = np.empty(nq)
    for i in range(nq):
        tq[i] = idx[i] / fps
        tau[i] = tq[i] - t_last
    fly(state0, t0, tq, kd, g, h, contact, B, ph)
    blend_rows(ph, kn, tau, blend_tau, blend_b, scale_tau, scale_q, s_floor, pos, radius)


@njit(cache=True)
def fly_state(state0, dt, kd, g, h, contact, B):
    """The state ``[p, v, w]`` after flying ``dt`` seconds from ``state0`` (as :func:`fly`)."""
    st = state0.copy()
    times = np.array([dt])
    out = np.empty((1, 3))
    _fly_inplace(st, 0.0, times, kd, g, h, contact, B, out)
    return st


@njit(cache=True)
def _residuals(x, t, p, valid, kd, g, h, lam_w, r, wt, out, st, B0):
    """The fit's residuals at ``x`` into ``r`` (``out``, ``st``, ``B0``: scratch of the flight)."""
    st[:] = x
    _fly_inplace(st, t[0], t, kd, g, h, NO_CONTACT, B0, out)
    k = 0
    for i in range(t.shape[0]):
        for c in range(3):
            r[k] = wt[i] * (out[i, c] - p[i, c]) if valid[i] else 0.0
            k += 1
    for c in range(3):
        r[k] = lam_w * x[6 + c]
        k += 1


@njit(cache=True)
def _residuals_many(X, t, p, valid, kd, g, h, lam_w, R, wt, out, S):
    """:func:`_residuals` at each row of ``X (K, 9)`` into ``R (K, n_r)``: the K flights flown
    in lockstep (thesis 2.2.3 extended, no plane: the fit's flight), each with the operations
    of :func:`_fly_inplace`, so each row's numbers are those of one :func:`_residuals` call;
    independent flights side by side keep the processor busy where one RK4 chain waits on
    its own square roots (``out (K, n, 3)``, ``S (K, 9)``: scratch)."""
    K = X.shape[0]
    for k in range(K):
        for c in range(9):
            S[k, c] = X[k, c]
    tc = t[0]
    for i in range(t.shape[0]):
        span = t[i] - tc
        if span > 0.0:
            steps = int(np.ceil(span / h - 1e-9))
            hh = span / steps
            for _ in range(steps):
                for k in range(K):
                    _rk4(S[k], hh, kd, g)
            tc = t[i]
        for k in range(K):
            out[k, i, 0] = S[k, 0]
            out[k, i, 1] = S[k, 1]
            out[k, i, 2] = S[k, 2]
    for k in range(K):
        j = 0
        for i in range(t.shape[0]):
            for c in range(3):
                R[k, j] = wt[i] * (out[k, i, c] - p[i, c]) if valid[i] else 0.0
                j += 1
        for c in range(3):
            R[k, j] = lam_w * X[k, 6 + c]
            j += 1


@njit(cache=True)
def fit_state(t, p, valid, x0, kd, g, h, lam_w, iters, wt):
    """Levenberg-Marquardt fit of ``[p0, v0, w]`` (9,) to the observed positions (NaN-free
    rows flagged by ``valid``, each residual weighted by ``wt``), with the ridge ``lam_w * w`` as
    three extra residuals (thesis 2.2.3 extended). The Jacobian's velocity and spin columns are
    forward differences; its position columns are exact."""
    n_r = 3 * t.shape[0] + 3
    x = x0.copy()
    r = np.empty(n_r)
    out = np.empty((t.shape[0], 3))
    st = np.zeros(9)
    B0 = np.zeros((6, 7))
    cost = 0.0
    J = np.empty((n_r, 9))
    rp = np.empty(n_r)
    mu = 1e-3
    # the flight without a plane is translation invariant: the residuals move one for one with
    # the initial position, so its three Jacobian columns are exact (no flight needed)
    J[:, :3] = 0.0
    for i in range(t.shape[0]):
        if valid[i]:
            for c in range(3):
                J[3 * i + c, c] = wt[i]
    # the six difference flights side by side; the first iteration flies x itself with them
    X = np.empty((7, 9))
    steps = np.empty(6)
    RP = np.empty((7, n_r))
    outs = np.empty((7, t.shape[0], 3))
    S = np.empty((7, 9))
    for it in range(iters):
        for j in range(3, 9):
            steps[j - 3] = 1e-6 * max(1.0, abs(x[j]))
            X[j - 3] = x
            X[j - 3, j] += steps[j - 3]
        if it == 0:
            X[6] = x
            _residuals_many(X, t, p, valid, kd, g, h, lam_w, RP, wt, outs, S)
            r[:] = RP[6]
            cost = np.sum(r * r)
        else:
            _residuals_many(X[:6], t, p, valid, kd, g, h, lam_w, RP[:6], wt, outs[:6], S[:6])
        for j in range(3, 9):
            J[:, j] = (RP[j - 3] - r) / steps[j - 3]
        A = J.T @ J
        b = J.T @ r
        improved = False
        for _ in range(8):
            M = A.copy()
            for j in range(9):
                M[j, j] += mu * (A[j, j] + 1e-12)
            dx = np.linalg.solve(M, -b)
            xn = x + dx
            _residuals(xn, t, p, valid, kd, g, h, lam_w, rp, wt, out, st, B0)
            cn = np.sum(rp * rp)
            if cn < cost:
                x = xn
                r[:] = rp
                done = cost - cn < 1e-12 * (cost + 1e-30)
                cost = cn
                mu = max(mu * 0.3, 1e-9)
                improved = True
                break
            mu *= 10.0
        if not improved or done:
            break
    return x


def initial_state(t, p) -> np.ndarray:
    """``[p0, v0, 0]`` from a second-order polynomial fit at the first time (eq. 2.2.12)."""
    t0 = t[0]
    deg = min(2, len(t) - 1)
    c = [np.concatenate([np.zeros(2 - deg), np.polyfit(t - t0, p[:, a], deg)]) for a in range(3)]
    return np.array([c[0][2], c[1][2], c[2][2], c[0][1], c[1][1], c[2][1], 0.0, 0.0, 0.0])


class PhysicsModel:
    """The fitted-flight predictor: drag fixed, Magnus vector ridge-regularised, bounce map.

    Parameters
    ----------
    kd : float
        Drag coefficient (1/m).
    contact : float or None
        Ball-centre height at contact with the known plane (None: no bounce).
    bounce : ndarray (6, 7), optional
        The bounce map (default: :func:`default_bounce`).
    prior_w : float
        Scale of the Magnus vector's ridge prior (1/s).
    """

    def __init__(self, kd: float, contact: float | None, bounce: np.ndarray | None = None, prior_w: float | None = None,
                 g: float = config.GRAVITY_M_S2, forget_s: float | None = None):
        self.kd = float(kd)
        self.forget_s = float(config.PHYSICS_FORGET_S if forget_s is None else forget_s)
        self.contact = NO_CONTACT if contact is None else float(contact)
        self.B = np.ascontiguousarray(default_bounce() if bounce is None else bounce, dtype=np.float64)
        self.prior_w = float(config.PHYSICS_PRIOR_W if prior_w is None else prior_w)
        self.g = float(g)
        self.h = float(config.PHYSICS_STEP_S)
        self._forgets = bool(np.isfinite(self.forget_s) and self.forget_s > 0)
        self._dvz, self._detect, self._min_samples = float(config.BOUNCE_DVZ_M_S), float(config.BOUNCE_DETECT_M), int(config.PHYSICS_MIN_SAMPLES)
        self._lam = config.PHYSICS_SIGMA_M / self.prior_w
        self._all_valid = np.ones(128, dtype=np.bool_)

    def fit(self, t: np.ndarray, p: np.ndarray, x0: np.ndarray | None = None, iters: int | None = None) -> np.ndarray:
        """The state ``[p, v, w]`` at ``t[0]`` fitted to positions ``p`` at times ``t`` (NaN rows
        ignored), from ``x0`` (default: the polynomial fit's state) in at most ``iters``
        iterations (default :data:`config.PHYSICS_ITERS`)."""
        t = np.ascontiguousarray(t, dtype=np.float64)
        p = np.ascontiguousarray(p, dtype=np.float64)
        valid = np.isfinite(p).all(axis=1)
        if valid.all():
            pv = p
        else:
            pv = np.where(valid[:, None], p, 0.0)
        if x0 is None:
            x0 = initial_state(t[valid], p[valid])
        # sigma of the positions ~ PHYSICS_SIGMA_M: the prior's weight relative to the residuals
        lam = config.PHYSICS_SIGMA_M / self.prior_w
        # older samples weigh less (a flight model is only ever nearly right)
        wt = np.exp(-(t[valid][-1] - t) / self.forget_s) if self._forgets else np.ones(len(t))
        return fit_state(t, pv, valid, np.asarray(x0, dtype=np.float64), self.kd, self.g, self.h, lam,
                         int(config.PHYSICS_ITERS if iters is None else iters), wt)

    def fit_finite(self, t: np.ndarray, p: np.ndarray, x0: np.ndarray, iters: int) -> np.ndarray:
        """:meth:`fit` for C-contiguous float64 rows that are all finite, from a given ``x0``
        (the per-frame path: none of the checks)."""
        wt = np.exp(-(t[-1] - t) / self.forget_s) if self._forgets else np.ones(len(t))
        if self._all_valid.shape[0] < len(t):
            self._all_valid = np.ones(max(len(t), 2 * self._all_valid.shape[0]), dtype=np.bool_)
        return fit_state(t, p, self._all_valid[: len(t)], x0, self.kd, self.g, self.h, self._lam, iters, wt)

    def predict(self, state: np.ndarray, t0: float, times: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Positions at ``times`` (ascending, >= t0) of the flight from ``state`` at ``t0``
        (into ``out`` (len(times), 3) when given)."""
        times = np.ascontiguousarray(times, dtype=np.float64)
        if out is None:
            out = np.empty((len(times), 3))
        fly(np.ascontiguousarray(state, dtype=np.float64), float(t0), times, self.kd, self.g, self.h, self.contact, self.B, out)
        return out

    def predict_blend(self, state, t0, idx, fps, t_last, kn, bins, s_floor, ph, pos, radius) -> None:
        """:func:`fly_blend` with this model's constants (``bins``: the four arrays of
        :func:`throwcli.predict.kernels.blend_rows`; ``kn`` may be ``ph`` itself)."""
        fly_blend(state, float(t0), idx, float(fps), float(t_last), self.kd, self.g, self.h, self.contact, self.B, kn, *bins, s_floor, ph, pos, radius)

    def window(self, t: np.ndarray, p: np.ndarray) -> slice:
        """The observed samples one free flight explains: after the last observed bounce
        (:func:`last_bounce`) when at least :data:`config.PHYSICS_MIN_SAMPLES` follow it, else up
        to it (the fitted flight then crosses the contact and bounces by the model)."""
        if not (type(t) is np.ndarray and type(p) is np.ndarray and t.dtype == p.dtype == np.float64):
            t, p = np.asarray(t, dtype=np.float64), np.asarray(p, dtype=np.float64)
        a, b = fit_window(t, p, self.contact, self._dvz, self._detect, self._min_samples)
        return slice(a, b)

    def __call__(self, t_obs, p_obs, t_future) -> np.ndarray:
        t = np.asarray(t_obs, dtype=np.float64)
        p = np.asarray(p_obs, dtype=np.float64)
        ok = np.all(np.isfinite(p), axis=1)
        t, p = t[ok], p[ok]
        w = self.window(t, p)
        x = self.fit(t[w], p[w])
        return self.predict(x, t[w][0], np.asarray(t_future, dtype=np.float64))


@njit(cache=True)
def _last_bounce(t, p, lo, hi, contact, dvz, detect):
    """:func:`last_bounce` of samples ``lo .. hi - 1`` (``contact`` NO_CONTACT: none known):
    the index (from ``lo``) of the first sample after the last bounce, -1 when none. The same
    operations as the array form, so the same decisions."""
    if hi - lo < 4:
        return -1
    last = -1
    v0 = (p[lo + 1, 2] - p[lo, 2]) / (t[lo + 1] - t[lo])
    for j in range(1, hi - lo - 1):
        v1 = (p[lo + j + 1, 2] - p[lo + j, 2]) / (t[lo + j + 1] - t[lo + j])
        if v1 - v0 > dvz and (contact == NO_CONTACT or p[lo + j, 2] <= contact + detect):
            last = j
        v0 = v1
    return -1 if last < 0 else last + 1


@njit(cache=True)
def fit_window(t, p, contact, dvz, detect, min_samples):
    """``(start, stop)`` of the samples one free flight explains (:meth:`PhysicsModel.window`,
    thesis 2.2.3 with bounces): after the last observed bounce when at least ``min_samples``
    follow it, else the flight before it, else what is left."""
    n = t.shape[0]
    b = _last_bounce(t, p, 0, n, contact, dvz, detect)
    if b < 0:
        return 0, n
    if n - b >= min_samples:
        return b, n
    start = _last_bounce(t, p, 0, b, contact, dvz, detect)
    if start < 0:
        start = 0
    if b - start >= min_samples:
        return start, b
    if n - b >= 3:
        return b, n
    return 0, n


def last_bounce(t: np.ndarray, p: np.ndarray, contact: float | None) -> int | None:
    """Index of the first sample after the last bounce in an observation, or None: a jump of the
    vertical velocity by more than :data:`config.BOUNCE_DVZ_M_S` between consecutive
    finite-difference velocities, at a sample below ``contact + BOUNCE_DETECT_M`` when the
    contact height is known."""
    if len(t) < 4:
        return None
    vz = np.diff(p[:, 2]) / np.diff(t)
    jump = np.flatnonzero(np.diff(vz) > config.BOUNCE_DVZ_M_S) + 1  # sample j: vz[j-1] -> vz[j]
    if contact is not None:
        jump = jump[p[jump, 2] <= contact + config.BOUNCE_DETECT_M]
    if len(jump) == 0:
        return None
    return int(jump[-1]) + 1


def fleet_drag(trajectories, times, g: float = config.GRAVITY_M_S2) -> float:
    """The median drag coefficient (1/m) of drag-and-Magnus fits to the free flights of the
    reference trajectories (each before its lowest point; ``times`` per trajectory)."""
    from scipy.optimize import least_squares

    kds = []
    for p, t in zip(trajectories, times):
        ib = int(np.argmin(p[:, 2]))
        n = min(ib - 2, 40)
        if n < 12:
            continue
        tt, pp = t[:n], p[:n]
        x0 = initial_state(tt, pp)

        def res(x):
            out = np.empty((n, 3))
            st = np.concatenate([x[:6], x[7:10]])
            fly(st, tt[0], tt, x[6], g, config.PHYSICS_STEP_S, NO_CONTACT, np.zeros((6, 7)), out)
            return (out - pp).ravel()

        s = least_squares(res, np.concatenate([x0[:6], [config.DRAG_KD_PER_M], x0[6:]]), bounds=(np.r_[[-np.inf] * 6, 0.0, [-60] * 3], np.r_[[np.inf] * 6, 1.0, [60] * 3]), max_nfev=50)
        kds.append(s.x[6])
    return float(np.median(kds)) if kds else float(config.DRAG_KD_PER_M)


def fit_bounce_model(trajectories, times, contact: float, kd: float, prior_w: float | None = None, ridge: float = 1e-2) -> tuple[np.ndarray, int]:
    """The bounce map ``B (6, 7)`` fitted on the references' bounces, and the number used.

    For every reference whose lowest point is within :data:`config.BOUNCE_DETECT_M` of the
    contact height with enough samples on both sides, a :class:`PhysicsModel` fit before the
    bounce gives ``[v, w]`` at contact and one after it ``[v', w']``; ``B`` solves the least
    squares ``[v', w'] ~ B [v, w, 1]`` with a ridge toward :func:`default_bounce`.
    Falls back to :func:`default_bounce` with fewer than 12 bounces.
    """
    free = PhysicsModel(kd, None, prior_w=prior_w)
    X, Y = [], []
    for p, t in zip(trajectories, times):
        ib = int(np.argmin(p[:, 2]))
        if abs(p[ib, 2] - contact) > config.BOUNCE_DETECT_M or ib < 12 or len(p) - ib < 12:
            continue
        a0 = max(ib - 30, 0)
        xb = free.fit(t[a0:ib - 1], p[a0:ib - 1])
        # flight before: integrate to the contact crossing
        tb = t[a0] + np.linspace(0.0, t[ib] - t[a0] + 0.02, 200)
        path = free.predict(xb, t[a0], tb)
        cross = np.flatnonzero(path[:, 2] < contact)
        tc = tb[cross[0]] if len(cross) else t[ib]
        # velocity at contact: finite difference of the flown path
        e = free.predict(xb, t[a0], np.array([tc - 1e-4, tc]))
        v_in = (e[1] - e[0]) / 1e-4
        xa = free.fit(t[ib + 2:ib + 32], p[ib + 2:ib + 32])
        # fly the after-fit backward in time is not available: take its state at t[ib+2]
        # and extrapolate to the contact time with its own velocity (a short interval)
        v_out = xa[3:6] + np.array([0.0, 0.0, config.GRAVITY_M_S2 * (t[ib + 2] - tc)])
        X.append(np.concatenate([v_in, xb[6:9], [1.0]]))
        Y.append(np.concatenate([v_out, xa[6:9]]))
    if len(X) < 12:
        return default_bounce(), len(X)
    X = np.array(X)
    Y = np.array(Y)
    B0 = default_bounce()
    # ridge toward the plain restitution map: minimise |X B^T - Y|^2 + ridge n |B - B0|^2
    lam = ridge * len(X)
    A = X.T @ X + lam * np.eye(7)
    Bt = np.linalg.solve(A, X.T @ Y + lam * B0.T)
    return Bt.T.copy(), len(X)
