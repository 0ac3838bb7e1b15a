"""The prediction's Numba kernels (thesis 2.2.3, 2.2.7, 3.9): reference continuation,
sub-frame alignment and the weighted k-NN sum.

Prediction from matches
-----------------------
With the observation's grid indices ``0 .. n-1`` and a match at shift ``s`` (observed index
``i`` <-> reference index ``i + s``), the future grid index ``f >= n`` maps to reference index
``f + s`` (``f + s + delta`` with the sub-frame refinement, read by linear interpolation).

- ``positions`` mode: ``y(f) = sum_i w_i r_i(f + s_i)``.
- ``deltas`` mode (launch-independent): ``y(f) = o_a + sum_i w_i (r_i(f + s_i) - r_i(a + s_i))``
  with ``a`` the last observed index that has a position.

Beyond the end of a reference: each matched reference is extended past its last sample by a
ballistic-with-drag extrapolation (``a = g - kd |v| v``, kd = :data:`config.DRAG_KD_PER_M`, RK4 at
the frame step, two steps per frame) from its last position and a second-order backward-difference
velocity, so every future frame gets an answer from all k matches and the average stays
continuous. Where the database knows a plane (``table_z``/``floor_z``), the continuation
bounces at the contact height with the coefficients of restitution
:data:`config.BOUNCE_RESTITUTION` instead of flying through it.

The scalar forms keep the operation order of the vector forms they replaced, so the numbers are
bit-identical to them (``tests/naive_predict.py`` is the plain-Python reference of the sum).
"""

from __future__ import annotations

import numpy as np
from numba import njit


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
def _ext_step(state, h, g, kd, out_row, bounce):
    """One frame of the ballistic-with-drag continuation: two RK4 steps of h (thesis 2.2.3).

    Scalar form of the vector RK4 with the same association of every operation, so the numbers
    are bit-identical to it. ``bounce = [contact, e_n, e_t]``: where a step ends below the
    contact height while descending, the ball bounces there (the height mirrored about the
    contact, ``v_z -> -e_n v_z``, ``v_xy -> e_t v_xy``); ``contact = -1e30``: no plane."""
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
        if pz < bounce[0] and vz < 0.0:
            pz = 2.0 * bounce[0] - pz
            vz = -bounce[1] * vz
            vx = bounce[2] * vx
            vy = bounce[2] * vy
    state[0], state[1], state[2] = px, py, pz
    state[3], state[4], state[5] = vx, vy, vz
    out_row[0], out_row[1], out_row[2] = px, py, pz


@njit(cache=True)
def extension(db, t, length, n_ext, fps, g, kd, bounce=np.array([-1e30, 0.0, 0.0])):
    """Ballistic-with-drag continuation of reference t past its end (thesis 2.2.3).

    Parameters
    ----------
    db : ndarray (T, Lmax, 3)
        The database's positions.
    t, length : int
        The reference and its number of samples.
    n_ext : int
        Frames to continue.
    fps, g, kd : float
        Frame rate, gravity (m/s^2) and drag coefficient (1/m).
    bounce : ndarray (3,)
        ``[contact, e_n, e_t]`` (see :func:`_ext_step`); default: no plane.

    Returns
    -------
    ndarray (n_ext, 3)
        The positions one, two, ... frames after the reference's last sample.
    """
    out = np.empty((n_ext, 3))
    state = np.empty(6)
    _ext_start(db, t, length, fps, state)
    h = 1.0 / fps / 2.0
    for i in range(n_ext):
        _ext_step(state, h, g, kd, out[i], bounce)
    return out


@njit(cache=True, inline="always")
def ref_at(db, t, L, ext, x, c):
    """Coordinate c of reference t at fractional index x (thesis 2.2.7): linear interpolation
    between samples, ``ext`` (its :func:`extension`) continuing it past its L samples."""
    j = int(np.floor(x))
    if j < 0:
        j = 0
    u = x - j
    a = db[t, j, c] if j < L else ext[j - L, c]
    b = db[t, j + 1, c] if j + 1 < L else ext[j + 1 - L, c]
    return a + u * (b - a)


@njit(cache=True, inline="always")
def _interp_in(db, t, L, j, u, c):
    """Linear interpolation inside reference t at j + u (thesis 3.9); past its last sample the (empty)
    continuation reads as 0, as an unextended :func:`ref_at` does (u is 0 there)."""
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
def refine_alignment(q, valid, db, lengths, traj, shift, deltas, iters):
    """Sub-frame alignment of each match (thesis 3.9, eq. 3.9.5): the fractional offset in
    [-1, 1] around its integer shift that minimises the mean distance against the linearly
    interpolated reference, by golden-section search. Compared: observed elements whose
    reference index stays inside the reference for every offset in [-1, 1].

    Parameters
    ----------
    q : ndarray (m, 3)
        The compared sequence (positions or deltas), NaN elements zeroed.
    valid : ndarray (m,), uint8
        Its validity flags.
    db, lengths : ndarray
        The database's positions (T, Lmax, 3) and lengths (T,).
    traj, shift : ndarray (k,), int64
        The matches.
    deltas : bool
        Compare rates of change (eq. 3.9.11).
    iters : int
        Golden-section iterations.

    Returns
    -------
    delta : ndarray (k,)
        The fractional offsets (0 where the integer alignment is at least as good).
    dist : ndarray (k,)
        The mean distance at ``shift + delta`` (inf where nothing could be compared).
    """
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
def window_paths(db, lengths, traj, shift, delta, deltas, anchor_idx, anchor_pos, n, fps, g, kd, bounce):
    """Each match's own aligned path over grid indices 0..n-1 (thesis 2.2.7, eq. 2.2.15): what
    the weighted sum of :func:`predict_rows` combines, kept apart for the weight fit.

    Arguments as :func:`predict_rows`; returns an ndarray (k, n, 3) (in deltas mode each path
    translated so that it passes through the anchor ``anchor_pos`` at ``anchor_idx``).
    """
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
        ext = extension(db, t, L, n_ext, fps, g, kd, bounce)
        base = np.zeros(3)
        if deltas:
            for c in range(3):
                base[c] = anchor_pos[c] - ref_at(db, t, L, ext, anchor_idx + s, c)
        for f in range(n):
            x = f + s
            for c in range(3):
                out[i, f, c] = base[c] + ref_at(db, t, L, ext, x, c)
    return out


@njit(cache=True, inline="always")
def _ref3(db, t, L, ext, state, nxt, sl, x, fps, h, g, kd, bounce):
    """:func:`ref_at` of all three coordinates for the match whose continuation (thesis 2.2.3)
    lives in slot ``sl`` of ``ext``/``state``/``nxt``, computing it only as far as it is read
    (``nxt[sl] < 0``: not started)."""
    j = int(np.floor(x))
    if j < 0:
        j = 0
    u = x - j
    if nxt[sl] < 0:
        _ext_start(db, t, L, fps, state[sl])
        nxt[sl] = 0
    while j + 1 >= L + nxt[sl]:
        _ext_step(state[sl], h, g, kd, ext[sl, nxt[sl]], bounce)
        nxt[sl] += 1
    a0, a1, a2 = (db[t, j, 0], db[t, j, 1], db[t, j, 2]) if j < L else (ext[sl, j - L, 0], ext[sl, j - L, 1], ext[sl, j - L, 2])
    if j + 1 < L:
        b0, b1, b2 = db[t, j + 1, 0], db[t, j + 1, 1], db[t, j + 1, 2]
    else:
        b0, b1, b2 = ext[sl, j + 1 - L, 0], ext[sl, j + 1 - L, 1], ext[sl, j + 1 - L, 2]
    return a0 + u * (b0 - a0), a1 + u * (b1 - a1), a2 + u * (b2 - a2)


@njit(cache=True)
def predict_rows(db, lengths, traj, shift, delta, w, deltas, anchor_idx, anchor_pos, f_first, f_last, mandatory, z_floor, fps, g, kd, out, ext, state, nxt, base, bounce, slots):
    """Weighted k-NN prediction (thesis 2.2.7, eq. 2.2.13/2.2.14) for grid indices f_first..,
    row by row into ``out``, stopping at the first index past ``mandatory`` whose height is below
    ``z_floor`` (or after f_last). The same numbers as summing every row to ``f_last``
    (``tests/naive_predict.py``) and then cutting at the floor, without computing the rows or
    continuations the cut drops.

    Parameters
    ----------
    db, lengths : ndarray
        The database's positions (T, Lmax, 3) and lengths (T,).
    traj, shift : ndarray (k,), int64
        The matches; ``delta`` (k,) their sub-frame offsets, ``w`` (k,) their weights.
    deltas : bool
        Deltas mode: each match translated to pass through ``anchor_pos`` at ``anchor_idx``.
    f_first, f_last, mandatory : int
        The first and the last grid index to predict, and the last one kept whatever its height.
    z_floor, fps, g, kd : float
        The floor (m), frame rate, gravity and drag coefficient of the continuation.
    out : ndarray (>= f_last - f_first + 1, 3)
        Receives the rows.
    ext, state, nxt : ndarray
        The continuations (C, >= needed, 3), their states (C, 6) and lengths (C,; -1: not
        started), one slot per reference: a reference's continuation depends on nothing else,
        so a caller may keep a slot between calls for as long as it holds the same reference.
    base : ndarray (k, 3)
        Scratch: the deltas offsets.
    bounce : ndarray (3,)
        ``[contact, e_n, e_t]`` of the continuation (:func:`_ext_step`).
    slots : ndarray (k,), int64
        Each match's slot.

    Returns
    -------
    int
        The number of rows kept.
    """
    k = traj.shape[0]
    h = 1.0 / fps / 2.0
    for i in range(k):
        s = shift[i] + delta[i]
        for c in range(3):
            base[i, c] = 0.0
        if deltas:
            r0, r1, r2 = _ref3(db, traj[i], lengths[traj[i]], ext, state, nxt, slots[i], anchor_idx + s, fps, h, g, kd, bounce)
            base[i, 0] = anchor_pos[0] - r0
            base[i, 1] = anchor_pos[1] - r1
            base[i, 2] = anchor_pos[2] - r2
    kept = 0
    for f in range(f_first, f_last + 1):
        ax = 0.0
        ay = 0.0
        az = 0.0
        for i in range(k):
            t = traj[i]
            x = f + (shift[i] + delta[i])
            r0, r1, r2 = _ref3(db, t, lengths[t], ext, state, nxt, slots[i], x, fps, h, g, kd, bounce)
            ax += w[i] * (base[i, 0] + r0)
            ay += w[i] * (base[i, 1] + r1)
            az += w[i] * (base[i, 2] + r2)
        r = f - f_first
        out[r, 0] = ax
        out[r, 1] = ay
        out[r, 2] = az
        if f > mandatory and az < z_floor:
            break
        kept = r + 1
    return kept


@njit(cache=True)
def last_finite(obs, n):
    """The last of the first ``n`` rows of ``obs`` whose coordinates are all finite (the
    deltas mode's anchor, thesis 2.2.7), -1 when none."""
    a = n - 1
    while a >= 0 and not (np.isfinite(obs[a, 0]) and np.isfinite(obs[a, 1]) and np.isfinite(obs[a, 2])):
        a -= 1
    return a


@njit(cache=True)
def finite_rows(obs, n, fps, t_out, p_out):
    """The rows among the first ``n`` of ``obs`` (n, 3) whose three coordinates are finite, with
    their times ``index / fps`` (the observation on its grid, thesis 2.2.7), into ``t_out`` and
    ``p_out``; returns how many."""
    k = 0
    for i in range(n):
        x, y, z = obs[i, 0], obs[i, 1], obs[i, 2]
        if np.isfinite(x) and np.isfinite(y) and np.isfinite(z):
            t_out[k] = i / fps
            p_out[k, 0] = x
            p_out[k, 1] = y
            p_out[k, 2] = z
            k += 1
    return k


@njit(cache=True)
def same_rows(a, b, n):
    """Whether the first ``n`` rows of ``a`` and ``b`` (n, 3) are equal, NaN equal to NaN (the
    warm start's test that an observation extends the previous one, thesis 3.9)."""
    for i in range(n):
        for c in range(3):
            x = a[i, c]
            y = b[i, c]
            if x != y and not (x != x and y != y):
                return False
    return True


@njit(cache=True, inline="always")
def _interp1(x, xp, fp):
    """``np.interp(x, xp, fp)`` for one finite x (ends held; the same formula)."""
    n = xp.shape[0]
    if x <= xp[0]:
        return fp[0]
    if x >= xp[n - 1]:
        return fp[n - 1]
    j = 0
    while xp[j + 1] <= x:
        j += 1
    if x == xp[j]:
        return fp[j]
    slope = (fp[j + 1] - fp[j]) / (xp[j + 1] - xp[j])
    return slope * (x - xp[j]) + fp[j]


@njit(cache=True)
def blend_rows(ph, kn, tau, blend_tau, blend_b, scale_tau, scale_q, s_floor, pos, radius):
    """The hybrid's rows (beyond the thesis, see :mod:`throwcli.predict.hybrid`): positions
    ``b(tau) ph + (1 - b(tau)) kn`` and the 90 % radius ``q(tau) (|ph - kn| + s_floor tau)``,
    ``b`` and ``q`` interpolated in their horizon bins, into ``pos`` (h, 3) and ``radius`` (h,)."""
    for i in range(ph.shape[0]):
        b = _interp1(tau[i], blend_tau, blend_b)
        d2 = 0.0
        for c in range(3):
            pos[i, c] = b * ph[i, c] + (1.0 - b) * kn[i, c]
            e = ph[i, c] - kn[i, c]
            d2 += e * e
        radius[i] = _interp1(tau[i], scale_tau, scale_q) * (np.sqrt(d2) + s_floor * tau[i])


@njit(cache=True)
def match_extent(lengths, traj, shift):
    """``(ref_end, max_shift, min_length)`` of k matches (thesis 2.2.7): the last grid index an
    aligned reference reaches (``max(L - 1 - s)``), the largest shift and the shortest length."""
    ref_end = lengths[traj[0]] - 1 - shift[0]
    s_max = shift[0]
    l_min = lengths[traj[0]]
    for i in range(1, traj.shape[0]):
        e = lengths[traj[i]] - 1 - shift[i]
        if e > ref_end:
            ref_end = e
        if shift[i] > s_max:
            s_max = shift[i]
        if lengths[traj[i]] < l_min:
            l_min = lengths[traj[i]]
    return ref_end, s_max, l_min
