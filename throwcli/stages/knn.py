"""k-nearest-neighbour matching of an observed flight against the reference database (thesis 3.9).

Alignment and shift
-------------------
The observed flight ``o_0 .. o_{n-1}`` is slid over every reference trajectory
``r_0 .. r_{L-1}``. At shift ``s`` observed index ``i`` is aligned with reference index
``i + s``; ``s`` may be negative (the observation starts before the reference) and the
observation's last position sits at reference index ``n - 1 + s``. Observed positions with
``0 <= i + s < L`` are *compared*; the others are *out of range*. At most
``floor(P_or / 100 * n_valid)`` may be out of range (``n_valid``: the finite observed
positions; NaN rows, i.e. frames where detection failed, are ignored entirely). A shift is
scored by the mean Euclidean distance over its compared positions (eq. 3.9.5), so shifts with
different overlaps are comparable. The shifts examined are ``-(n - 1) .. L - 1``, the thesis's
``l_traj - (l_af - 1) + 2 P_or l_af / 100`` alignments (eq. 3.9.8) once the out-of-range rule
is applied.

Deltas mode (eq. 3.9.11) compares the rates of change ``o_{i+1} - o_i`` with
``r_{i+1+s} - r_{i+s}``. The same shift convention holds (observed index ``i`` <-> reference
index ``i + s``). The compared elements are the ``n - 1`` observed deltas: a delta is in range
when both of its endpoints are (``0 <= i + s`` and ``i + 1 + s < L``), a delta with a NaN
endpoint is ignored, and at most ``floor(P_or / 100 * m_valid)`` of the ``m_valid`` finite
deltas may be out of range.

Result
------
The k matches are k *distinct* trajectories, each at its own best shift (the smallest
distance, the smallest shift among equal distances), ordered by (distance, trajectory
position in the database, shift). Trajectories with no admissible shift (too short for the
out-of-range allowance) are never matched, so fewer than k matches can come back.

Speed
-----
A Numba kernel parallel over trajectories (each ``prange`` iteration writes only its own
trajectory's slots; the merge is sequential and deterministic). Two exact prunings keep it fast
without changing the result: (1) by the convexity of the norm, the mean distance of a shift is
at least the distance between the centroids of the compared observed and reference elements,
which costs O(1) per shift with prefix sums (deltas telescope: a sum of reference deltas is a
difference of two positions); (2) a first pass scores each trajectory at its best-bound shift,
and the k-th smallest of those real distances bounds the final k-th best from above, so
shifts whose bound or running partial sum exceeds it (or the trajectory's own best so far) are
abandoned. Both comparisons carry a small slack so that rounding can only make them prune
less. The centroid bound is used only when every observed element is finite. (3) For a track
that grows frame by frame, the matcher keeps per trajectory a lower bound on every shift's
distance from the previous search; one more element can lower a mean over n elements by at
most the factor n / (n + 1), so trajectories whose kept bound stays above the upper bound are
skipped without scoring a shift (see :func:`_pass2`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import get_num_threads, njit, prange

from throwcli import config
from throwcli.errors import ParameterError
from throwcli.stages.jit import twins
from throwcli.stages.knn_bounds import (box_bounds, check_observed, element_boxes, extends_kept, kth_smallest, max_out_of_range,
                                       require_comparable, select_k)
from throwcli.io.database import ReferenceDB

#: The comparison modes (eq. 3.9.5 positions, eq. 3.9.11 deltas).
MODES = config.KNN_MODES

_REL_SLACK = 1e-9
_ABS_SLACK = 1e-9  # metres; bounds are compared with this much tolerance
_NO_EXCLUDE = np.zeros(0, dtype=np.int64)
_NO_PREFIX = np.zeros((1, 1, 3))
_NO_DIAM = np.zeros((1, 2))


@dataclass(frozen=True)
class Matches:
    """The k best trajectories for one observation, best first.

    Attributes
    ----------
    traj : ndarray (k,), int64
        Positions of the matched trajectories in the database's first axis.
    shift : ndarray (k,), int64
        Observed index ``i`` aligns with reference index ``i + shift``.
    distance : ndarray (k,), float64
        Mean Euclidean distance over the compared elements (metres; m/frame for deltas).
    n_compared : ndarray (k,), int64
        Number of compared elements.
    ids : list of str
        The database ids of ``traj``.
    mode : str
        ``positions`` or ``deltas``.
    """

    traj: np.ndarray
    shift: np.ndarray
    distance: np.ndarray
    n_compared: np.ndarray
    ids: list
    mode: str

    def __len__(self) -> int:
        return int(self.traj.shape[0])


@njit(cache=True, inline="always")
def _ref_elem(db, t, j, c, deltas):
    if deltas:
        return db[t, j + 1, c] - db[t, j, c]
    return db[t, j, c]


@njit(cache=True, inline="always")
def _shift_range(s, m, lr, cnt, max_out):
    """Compared index range [i0, i1) and count at shift s; n_cmp = 0 when inadmissible."""
    i0 = -s if s < 0 else 0
    i1 = lr - s if lr - s < m else m
    if i1 <= i0:
        return i0, i1, 0
    n_cmp = cnt[i1] - cnt[i0]
    if cnt[m] - n_cmp > max_out:
        return i0, i1, 0
    return i0, i1, n_cmp


@njit(cache=True, inline="always")
def _shift_limits(cnt, m, max_out):
    """(front, back): every admissible shift s has ``-front <= s`` and ``s <= lr - back`` (at
    most max_out valid elements before the reference's start: ``cnt[-s] <= max_out``; after
    its end: ``cnt[m] - cnt[lr - s] <= max_out``), so the shift loops skip the rest unvisited."""
    front = 0
    while front < m and cnt[front + 1] <= max_out:
        front += 1
    back = m
    while back > 0 and cnt[m] - cnt[back - 1] <= max_out:
        back -= 1
    return front, back


@njit(cache=True, inline="always")
def _lower_bound2(q_prefix, db, prefix, t, s, i0, i1, inv_n, deltas):
    """Squared centroid distance of shift s: a lower bound on its mean distance, squared."""
    acc = 0.0
    for c in range(3):
        if deltas:
            rsum = db[t, i1 + s, c] - db[t, i0 + s, c]
        else:
            rsum = prefix[t, i1 + s, c] - prefix[t, i0 + s, c]
        diff = q_prefix[i1, c] - q_prefix[i0, c] - rsum
        acc += diff * diff
    return acc * inv_n * inv_n


@njit(cache=True, inline="always")
def _lower_bound_split(q_prefix, cnt, db, prefix, t, s, i0, i1, n_cmp, deltas):
    """A tighter bound for shift s: convexity applied to the two halves of the compared range.

    Only used when every observed element is finite (so the counts are the index spans).
    """
    h = (i0 + i1) // 2
    total = 0.0
    for part in range(2):
        a = i0 if part == 0 else h
        b = h if part == 0 else i1
        if b <= a:
            continue
        acc = 0.0
        for c in range(3):
            if deltas:
                rsum = db[t, b + s, c] - db[t, a + s, c]
            else:
                rsum = prefix[t, b + s, c] - prefix[t, a + s, c]
            diff = q_prefix[b, c] - q_prefix[a, c] - rsum
            acc += diff * diff
        total += np.sqrt(acc)
    return total / n_cmp


@njit(cache=True, inline="always")
def _exact(q, valid, db, t, s, i0, i1, n_cmp, deltas, thr):
    """Mean distance at shift s (eq. 3.9.5); inf once the partial sum proves it exceeds thr."""
    limit = thr * n_cmp * (1.0 + _REL_SLACK) + _ABS_SLACK * n_cmp
    acc = 0.0
    for i in range(i0, i1):
        if valid[i]:
            j = i + s
            dx = q[i, 0] - _ref_elem(db, t, j, 0, deltas)
            dy = q[i, 1] - _ref_elem(db, t, j, 1, deltas)
            dz = q[i, 2] - _ref_elem(db, t, j, 2, deltas)
            acc += np.sqrt(dx * dx + dy * dy + dz * dz)
            if acc > limit:
                return np.inf
    return acc / n_cmp


@njit(cache=True)
def prepare_sequence(obs, n, deltas, q, valid, cnt, qp):
    """The compared sequence of the first n observed positions (thesis 3.9: the positions, or
    their differences, eq. 3.9.11) with NaN elements zeroed, its validity flags, valid-count
    prefix and prefix sums, written into preallocated buffers (q (>= m, 3), valid (>= m,),
    cnt (>= m + 1,), qp (>= m + 1, 3)). Returns its length m (n, or n - 1 for deltas; the
    caller keeps n >= 1 for deltas). Shared by the CPU search and its CUDA twin."""
    m = n - 1 if deltas else n
    cnt[0] = 0
    for c in range(3):
        qp[0, c] = 0.0
    for i in range(m):
        if deltas:
            e0 = obs[i + 1, 0] - obs[i, 0]
            e1 = obs[i + 1, 1] - obs[i, 1]
            e2 = obs[i + 1, 2] - obs[i, 2]
        else:
            e0 = obs[i, 0]
            e1 = obs[i, 1]
            e2 = obs[i, 2]
        ok = np.isfinite(e0) and np.isfinite(e1) and np.isfinite(e2)
        cnt[i + 1] = cnt[i] + (1 if ok else 0)
        valid[i] = 1 if ok else 0
        if not ok:
            e0 = 0.0
            e1 = 0.0
            e2 = 0.0
        q[i, 0] = e0
        q[i, 1] = e1
        q[i, 2] = e2
        qp[i + 1, 0] = qp[i, 0] + e0
        qp[i + 1, 1] = qp[i, 1] + e1
        qp[i + 1, 2] = qp[i, 2] + e2
    return m


@njit(cache=True, inline="always")
def _pass1_one(t, q, valid, cnt, q_prefix, db, lengths, prefix, deltas, max_out, inv, m, off, front, back, ub, lbmin):
    """Pass 1 for trajectory t: its smallest centroid bound over all shifts (lbmin[t]) and the
    real distance at that shift (ub[t]); both inf when no shift is admissible."""
    lr = lengths[t] - off
    lb_min = np.inf
    lb_s = 0
    b0 = 0
    b1 = 0
    bn = 0
    # shifts that keep the whole observation inside the reference: a tight loop
    for s in range(0, lr - m + 1):
        lb = 0.0
        for c in range(3):
            if deltas:
                rsum = db[t, m + s, c] - db[t, s, c]
            else:
                rsum = prefix[t, m + s, c] - prefix[t, s, c]
            diff = q_prefix[m, c] - rsum
            lb += diff * diff
        if lb < lb_min:
            lb_min = lb
            lb_s = s
    if lb_min < np.inf:
        lb_min *= inv[m] * inv[m]
        b0 = 0
        b1 = m
        bn = m
    # shifts with part of the observation outside (at most max_out elements)
    s_first = -front if -front > -(m - 1) else -(m - 1)
    s_end = lr - back + 1 if lr - back + 1 < lr else lr
    for s in range(s_first, s_end):
        if 0 <= s <= lr - m:
            continue
        i0, i1, n_cmp = _shift_range(s, m, lr, cnt, max_out)
        if n_cmp == 0:
            continue
        lb = _lower_bound2(q_prefix, db, prefix, t, s, i0, i1, inv[n_cmp], deltas)
        if lb < lb_min or (lb == lb_min and s < lb_s):
            lb_min = lb
            lb_s = s
            b0 = i0
            b1 = i1
            bn = n_cmp
    if bn > 0:
        lbmin[t] = np.sqrt(lb_min)
        ub[t] = _exact(q, valid, db, t, lb_s, b0, b1, bn, deltas, np.inf)
    else:
        lbmin[t] = np.inf
        ub[t] = np.inf


@njit(cache=True, inline="always")
def _pass2_one(t, q, valid, cnt, q_prefix, db, lengths, prefix, deltas, max_out, inv, m, off, use_lb, upper, diam, front, back, best_d, best_s, best_n,
               skip_a, skip_b):
    """Pass 2 for trajectory t: its exact best shift (smallest distance, then smallest shift),
    skipping shifts that provably cannot beat min(its best so far, upper), and the shifts
    ``skip_a .. skip_b`` the caller proved hopeless (none when ``skip_a > skip_b``).

    Among the shifts that keep the whole sequence inside the reference, the centroid bound
    moves by at most ``lip = min(diam[t, 0] / m, diam[t, 1])`` per shift: the centroid of shift
    s + 1 differs from that of s by ``(e_{s+m} - e_s) / m``, two elements of the trajectory's
    element box (diameter ``diam[t, 0]``) that are m steps apart (each step at most
    ``diam[t, 1]``). A bound that exceeds the cut by ``j * lip`` proves the next j shifts
    hopeless too: they are skipped unscored."""
    lr = lengths[t] - off
    bd = np.inf
    bs = 0
    bn = 0
    full_hi = lr - m  # shifts 0 .. full_hi compare the whole sequence
    lip = 0.0
    if use_lb:
        lip = diam[t, 0] * inv[m]
        if diam[t, 1] < lip:
            lip = diam[t, 1]
    s = -front if -front > -(m - 1) else -(m - 1)
    s_end = lr - back + 1 if lr - back + 1 < lr else lr
    inv_m = inv[m]
    while s < s_end:
        if s == skip_a and skip_a <= skip_b:
            s = skip_b + 1
            continue
        if use_lb and 0 <= s <= full_hi:
            # the shifts that compare the whole sequence: a tight loop (no range bookkeeping;
            # the cut changes only when this trajectory's best improves)
            thr = bd if bd < upper else upper
            cut = thr * (1.0 + _REL_SLACK) + _ABS_SLACK
            cut2 = cut * cut
            hi = skip_a - 1 if (skip_a <= skip_b and s < skip_a <= full_hi) else full_hi
            while s <= hi and s < s_end:
                acc = 0.0
                for c in range(3):
                    if deltas:
                        rsum = db[t, m + s, c] - db[t, s, c]
                    else:
                        rsum = prefix[t, m + s, c] - prefix[t, s, c]
                    diff = q_prefix[m, c] - q_prefix[0, c] - rsum
                    acc += diff * diff
                lb2 = acc * inv_m * inv_m
                if lb2 > cut2:
                    jump = 0
                    # (only for bounds over 8 times the cut: nearer, the jump is short and its
                    # square root and division cost more than they skip; measured on the
                    # bundled database, deltas mode: 41 -> 36 us per search)
                    if lip > 0.0 and s < hi and lb2 > 64.0 * cut2:
                        # margin: the skipped bounds stay above the cut by 1e-6 of the gap
                        g = (np.sqrt(lb2) - cut) / lip * (1.0 - 1e-6)
                        if g > 1.0:
                            jump = int(g) - 1 if g < hi - s + 1.0 else hi - s
                    s += 1 + jump
                    continue
                if thr < np.inf and _lower_bound_split(q_prefix, cnt, db, prefix, t, s, 0, m, m, deltas) > cut:
                    s += 1
                    continue
                d = _exact(q, valid, db, t, s, 0, m, m, deltas, thr)
                if d < bd:
                    bd = d
                    bs = s
                    bn = m
                    thr = bd if bd < upper else upper
                    cut = thr * (1.0 + _REL_SLACK) + _ABS_SLACK
                    cut2 = cut * cut
                s += 1
            continue
        i0, i1, n_cmp = _shift_range(s, m, lr, cnt, max_out)
        if n_cmp == 0:
            s += 1
            continue
        thr = bd if bd < upper else upper
        if use_lb and thr < np.inf:
            cut = thr * (1.0 + _REL_SLACK) + _ABS_SLACK
            if _lower_bound2(q_prefix, db, prefix, t, s, i0, i1, inv[n_cmp], deltas) > cut * cut:
                s += 1
                continue
            if _lower_bound_split(q_prefix, cnt, db, prefix, t, s, i0, i1, n_cmp, deltas) > cut:
                s += 1
                continue
        d = _exact(q, valid, db, t, s, i0, i1, n_cmp, deltas, thr)
        if d < bd:
            bd = d
            bs = s
            bn = n_cmp
        s += 1
    best_d[t] = bd
    best_s[t] = bs
    best_n[t] = bn


def _pass1(q, valid, cnt, q_prefix, db, lengths, prefix, active, deltas, max_out, inv, m, ub, lbmin):
    """Pass 1 of the k-NN search (thesis 3.9.1/3.9.2) over every trajectory: the bounds
    (each trajectory writes only its own slots, so the parallel twin has no race)."""
    off = 1 if deltas else 0
    front, back = _shift_limits(cnt, m, max_out)
    for t in prange(db.shape[0]):
        if active[t] == 0:
            ub[t] = np.inf
            lbmin[t] = np.inf
            continue
        _pass1_one(t, q, valid, cnt, q_prefix, db, lengths, prefix, deltas, max_out, inv, m, off, front, back, ub, lbmin)


def _pass2(q, valid, cnt, q_prefix, db, lengths, prefix, active, deltas, max_out, inv, m, use_lb, upper, lbmin, diam, best_d, best_s, best_n,
           keep, lkept, m_prev, max_out_prev, fac):
    """Pass 2 of the k-NN search (thesis 3.9.1/3.9.2): each trajectory's best shift, skipping
    trajectories whose lower bound cannot beat the upper bound (own slots only, as pass 1).

    Kept bounds (``m_prev > 0``: this sequence extends the one of the previous search, of
    ``m_prev`` elements and allowance ``max_out_prev``): ``lkept[t]`` bounds from below the mean
    distance of every shift admissible then. Such a shift compares now what it compared then
    (at least ``cnt[m_prev] - max_out_prev`` elements) plus at most the new valid elements, so
    its mean is at least ``lkept[t] * fac`` with ``fac`` = that count over that count plus the
    new ones: where this exceeds the upper bound, those shifts are skipped unscored. Every
    trajectory's ``lkept`` is then renewed for the next search: each shift is pruned only
    above ``min(its trajectory's best, keep)`` (``keep >= upper``: pruning a little less now
    keeps bounds that hold longer), so ``min(best, keep)`` (and for skipped shifts their
    ``lkept * fac``) bounds them all."""
    off = 1 if deltas else 0
    up_cut = upper * (1.0 + _REL_SLACK) + _ABS_SLACK
    front, back = _shift_limits(cnt, m, max_out)
    front_p, back_p = _shift_limits(cnt, m_prev, max_out_prev) if m_prev > 0 else (0, 0)
    for t in prange(db.shape[0]):
        if active[t] == 0 or lbmin[t] > up_cut:
            best_d[t] = np.inf
            best_s[t] = 0
            best_n[t] = 0
            lkept[t] = lbmin[t] if lbmin[t] < keep else keep
            continue
        lr = lengths[t] - off
        skip_a = 1
        skip_b = 0
        lk = np.inf
        if m_prev > 0 and lr >= m_prev:
            lk = lkept[t] * fac
            if lk > up_cut:
                # every shift admissible at m_prev (the observation inside the reference
                # there, so out of range on one side only): -front_p .. lr - back_p
                skip_a = -front_p if -front_p > -(m_prev - 1) else -(m_prev - 1)
                skip_b = lr - back_p if lr - back_p < lr - 1 else lr - 1
        _pass2_one(t, q, valid, cnt, q_prefix, db, lengths, prefix, deltas, max_out, inv, m, off, use_lb, keep, diam, front, back, best_d, best_s, best_n,
                   skip_a, skip_b)
        lo = best_d[t] if best_d[t] < keep else keep
        if skip_a <= skip_b and lk < lo:
            lo = lk
        lkept[t] = lo


#: While a track grows, shifts are pruned only above this factor times the upper bound (where
#: their trajectory's own best is not lower): the bounds kept for the next search then stay
#: above its upper bound for several frames, and whole trajectories are skipped unscored
#: (1.1-2 measured alike on the bundled database; 1: the bounds rarely outlast one frame).
KEEP_FACTOR = 1.25


_pass1_serial, _pass1_parallel = twins(_pass1, fastmath=config.FASTMATH)
_pass2_serial, _pass2_parallel = twins(_pass2, fastmath=config.FASTMATH)


@njit(cache=True)
def _hint_upper(q, valid, cnt, db, lengths, active, deltas, max_out, m, hint_t, hint_s, k, buf):
    """An upper bound on the final k-th best distance from k distinct candidate (trajectory,
    shift) pairs (e.g. the previous frame's matches): the k-th smallest of their real distances.
    inf when fewer than k candidates are admissible."""
    off = 1 if deltas else 0
    nb = 0
    for r in range(hint_t.shape[0]):
        t = hint_t[r]
        if t < 0 or active[t] == 0:
            continue
        _, _, n_cmp = _shift_range(hint_s[r], m, lengths[t] - off, cnt, max_out)
        if n_cmp == 0:
            continue
        lr = lengths[t] - off
        s = hint_s[r]
        i0 = -s if s < 0 else 0
        i1 = lr - s if lr - s < m else m
        buf[nb] = _exact(q, valid, db, t, s, i0, i1, n_cmp, deltas, np.inf)
        nb += 1
    if nb < k:
        return np.inf
    return kth_smallest(buf[:nb], k, buf[nb:nb + k])


#: Shift evaluations (trajectories x shifts) below which the serial search is used: a short
#: search finishes before a parallel region's threads would be woken, and a descheduled worker
#: stalls a parallel region for milliseconds on a busy machine. Measured on 2 cores with the
#: 188-throw database (~30,000 evaluations), warm-started searches of a growing track, median,
#: serial and parallel in one run on a loaded machine (load ~7): deltas 0.098 / 11.8 ms,
#: positions 0.052 / 0.026 ms. The same bound as the hybrid's HYBRID_SERIAL_MAX_REFS (2,000
#: references of ~200 shifts).
PARALLEL_MIN_WORK = 400_000


def _excluded_indices(exclude, n_traj):
    if exclude is None:
        return _NO_EXCLUDE
    ex = np.asarray(exclude)
    excluded = np.flatnonzero(ex) if ex.dtype == bool else np.unique(ex.astype(np.int64).ravel())
    if len(excluded) and (excluded.min() < 0 or excluded.max() >= n_traj):
        raise ParameterError("exclude", "names a trajectory outside the database")
    return excluded


def validate_search(db: ReferenceDB, k, mode: str, out_of_range_pct, exclude=None) -> tuple[int, np.ndarray]:
    """Check the options of a k-NN search (CPU and CUDA alike).

    Parameters
    ----------
    db : ReferenceDB
    k, mode, out_of_range_pct, exclude
        As :func:`knn_match`.

    Returns
    -------
    k : int
    excluded : ndarray of int64
        The positions of the excluded trajectories (sorted, unique).

    Raises
    ------
    ParameterError
        Naming ``mode``, ``out_of_range_pct``, ``exclude`` or ``k`` (k < 1, or larger than the
        number of trajectories left after the exclusion).
    """
    if mode not in MODES:
        raise ParameterError("mode", f"must be one of {', '.join(MODES)}; got '{mode}'")
    if not (0.0 <= float(out_of_range_pct) <= 100.0):
        raise ParameterError("out_of_range_pct", f"must be between 0 and 100; got {out_of_range_pct}")
    k = int(k)
    n_traj = db.n_trajectories
    excluded = _excluded_indices(exclude, n_traj)
    n_active = n_traj - len(excluded)
    if k < 1:
        raise ParameterError("k", f"must be at least 1; got {k}")
    if k > n_active:
        raise ParameterError("k", f"{k} is larger than the number of reference trajectories ({n_active})")
    return k, excluded


def compared_sequence(observed: np.ndarray, deltas: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The compared sequence of a whole observation (see :func:`prepare_sequence`).

    Parameters
    ----------
    observed : ndarray (n, 3), float64
    deltas : bool

    Returns
    -------
    q : ndarray (m, 3)
        The positions or deltas, NaN elements zeroed.
    valid : ndarray (m,), uint8
    cnt : ndarray (m + 1,), int64
        The running count of valid elements (``cnt[m]`` = the number compared at most).
    """
    n = observed.shape[0]
    cap = max(n, 1)
    q = np.zeros((cap, 3))
    valid = np.zeros(cap, dtype=np.uint8)
    cnt = np.zeros(cap + 1, dtype=np.int64)
    qp = np.zeros((cap + 1, 3))
    m = 0 if (deltas and n < 1) else prepare_sequence(observed, n, deltas, q, valid, cnt, qp)
    return q[:m], valid[:m], cnt[: m + 1]


class KnnMatcher:
    """The k-NN search of one database with preallocated buffers, for a match per frame.

    Results are those of :func:`knn_match` with the same arguments. Create it once per flight
    (it holds the database's arrays and O(trajectories) scratch) and call :meth:`match` with
    the observed track so far.

    Parameters
    ----------
    db : ReferenceDB
    k, mode, out_of_range_pct, exclude
        As :func:`knn_match`; validated here (:func:`validate_search`).
    max_observed : int
        Expected longest observation (buffers grow past it when needed).
    parallel : bool or None
        Force the parallel (True) or serial (False) search; None picks by the amount of work.
    """

    def __init__(self, db: ReferenceDB, k: int = config.KNN_K, mode: str = "positions",
                 out_of_range_pct: float = config.KNN_OUT_OF_RANGE_PCT, exclude=None,
                 max_observed: int = 128, parallel: bool | None = None):
        self.k, excluded = validate_search(db, k, mode, out_of_range_pct, exclude)
        self.db = db
        self.mode = mode
        self.deltas = mode == "deltas"
        self.pct = float(out_of_range_pct)
        self.positions = db.positions
        self.lengths = db.lengths
        T = db.n_trajectories
        self.active = np.ones(T, dtype=np.uint8)
        self.active[excluded] = 0
        self.parallel = parallel
        self._prefix = None
        self._boxes = None
        self.lbbox = np.empty(T)
        self.ub = np.empty(T)
        self.lbmin = np.empty(T)
        self.no_screen = np.full(T, -np.inf)
        self.best_d = np.empty(T)
        self.best_s = np.empty(T, dtype=np.int64)
        self.best_n = np.empty(T, dtype=np.int64)
        self.taken = np.empty(T, dtype=np.uint8)
        self.sel = np.empty(self.k, dtype=np.int64)
        self.kbuf = np.empty(3 * self.k)
        # the bounds kept from the previous search (see _pass2) and the sequence they hold for
        self.lkept = np.empty(T)
        self._kept_q = np.empty((0, 3))
        self._kept_valid = np.empty(0, dtype=np.uint8)
        self._kept_m = 0
        self._kept_out = 0
        self._alloc(max(int(max_observed), 2))
        #: the compared sequence of the last call (NaN elements zeroed), its flags and length
        self.m = 0

    def forget(self) -> None:
        """Drop the bounds kept from the previous search (a new flight; results never depend
        on them, only the work does)."""
        self._kept_m = 0

    def _keep_sequence(self, q, valid, m, max_out):
        """Remember the sequence whose per-trajectory bounds ``lkept`` now holds."""
        if self._kept_q.shape[0] < m:
            self._kept_q = np.empty((max(m, 2 * self._kept_q.shape[0]), 3))
            self._kept_valid = np.empty(self._kept_q.shape[0], dtype=np.uint8)
        self._kept_q[:m] = q
        self._kept_valid[:m] = valid
        self._kept_m = m
        self._kept_out = max_out

    def _alloc(self, n):
        self.cap = n
        self.q = np.zeros((n, 3))
        self.valid = np.zeros(n, dtype=np.uint8)
        self.cnt = np.zeros(n + 1, dtype=np.int64)
        self.q_prefix = np.zeros((n + 1, 3))
        self.inv = np.zeros(n + 1)
        self.inv[1:] = 1.0 / np.arange(1, n + 1)

    def _element_boxes(self):
        """(lo, hi, diam) of every trajectory's element box (:func:`element_boxes`), computed
        on first use."""
        if self._boxes is None:
            T = self.positions.shape[0]
            self._boxes = (np.empty((T, 3)), np.empty((T, 3)), np.empty((T, 2)))
            element_boxes(self.positions, self.lengths, self.deltas, *self._boxes)
        return self._boxes

    def _use_parallel(self, m):
        if self.parallel is not None:
            return bool(self.parallel)
        # one thread (``--threads 1``, a batch worker): the parallel region would only cost its start
        return get_num_threads() > 1 and self.positions.shape[0] * (self.positions.shape[1] + m) >= PARALLEL_MIN_WORK

    def load(self, observed: np.ndarray, n: int) -> int:
        """Fill the compared sequence from the first n rows of ``observed``.

        Parameters
        ----------
        observed : ndarray (>= n, 3), float64
        n : int

        Returns
        -------
        int
            The number of finite elements (0: nothing to compare, :meth:`search` would fail).
        """
        if self.deltas and n < 1:
            self.m = 0
            return 0
        if n > self.cap:
            self._alloc(max(n, 2 * self.cap))
        self.m = prepare_sequence(observed, n, self.deltas, self.q, self.valid, self.cnt, self.q_prefix)
        return int(self.cnt[self.m])

    def compared(self) -> tuple[np.ndarray, np.ndarray]:
        """The loaded compared sequence (NaN elements zeroed) and its validity flags (views)."""
        return self.q[: self.m], self.valid[: self.m]

    def match(self, observed, n: int | None = None, hint=None) -> Matches:
        """The k best trajectories for the first ``n`` observed positions (all when None).

        ``hint`` is an optional Matches (e.g. the previous frame's): its trajectories at its
        shifts give a starting upper bound that saves the first pass. The result does not depend
        on it.

        Raises ParameterError (a ValueError) when there is nothing to compare (as :func:`knn_match`).
        """
        obs = check_observed(observed)
        n = obs.shape[0] if n is None else int(n)
        if n > obs.shape[0]:
            raise ParameterError("n", f"= {n} is more than the {obs.shape[0]} observed rows")
        require_comparable(self.load(obs, n), self.deltas)
        return self.search(hint)

    def search(self, hint=None) -> Matches:
        """The k best trajectories for the sequence of the last :meth:`load` (which found at
        least one finite element); ``hint`` as in :meth:`match`."""
        m = self.m
        n_valid = int(self.cnt[m])
        q, valid, cnt, qp = self.q[:m], self.valid[:m], self.cnt[: m + 1], self.q_prefix[: m + 1]
        use_lb = n_valid == m
        if use_lb and not self.deltas:
            if self._prefix is None:
                self._prefix = self.db.prefix
            prefix = self._prefix
        else:
            prefix = _NO_PREFIX
        max_out = max_out_of_range(self.pct, n_valid)
        k = self.k
        db, lengths, active = self.positions, self.lengths, self.active
        par = self._use_parallel(m)
        upper = np.inf
        lbmin = self.no_screen
        if use_lb and hint is not None and len(hint) >= k:
            upper = _hint_upper(q, valid, cnt, db, lengths, active, self.deltas, max_out, m,
                                np.asarray(hint.traj, dtype=np.int64), np.asarray(hint.shift, dtype=np.int64), k, self.kbuf)
            if upper < np.inf:
                # no first pass: screen whole trajectories by their element boxes instead
                box_bounds(qp, m, max_out, *self._element_boxes()[:2], active, self.lbbox)
                lbmin = self.lbbox
        if use_lb and not upper < np.inf:
            (_pass1_parallel if par else _pass1_serial)(q, valid, cnt, qp, db, lengths, prefix, active, self.deltas, max_out, self.inv, m, self.ub, self.lbmin)
            upper = kth_smallest(self.ub, k, self.kbuf)
            lbmin = self.lbmin
        diam = self._element_boxes()[2] if use_lb else _NO_DIAM
        m_prev, fac = 0, 1.0
        if use_lb and upper < np.inf and self._kept_m > 0:
            m_prev = extends_kept(q, valid, cnt, m, self._kept_q, self._kept_valid, self._kept_m, self._kept_out)
            if m_prev > 0:
                n_min = int(cnt[m_prev]) - self._kept_out
                fac = n_min / (n_min + n_valid - int(cnt[m_prev]))
        # a search that starts a track (or repeats one) prunes at the upper bound itself; one
        # that grows a track also keeps bounds a little above it for the next
        keep = upper * KEEP_FACTOR if m_prev > 0 else upper
        (_pass2_parallel if par else _pass2_serial)(q, valid, cnt, qp, db, lengths, prefix, active, self.deltas, max_out, self.inv, m, use_lb, upper, lbmin, diam,
                                                    self.best_d, self.best_s, self.best_n, keep, self.lkept, m_prev, self._kept_out, fac)
        self._keep_sequence(q, valid, m, max_out)
        n_sel = select_k(self.best_d, k, self.taken, self.sel)
        sel = self.sel[:n_sel].copy()
        return Matches(
            traj=sel,
            shift=self.best_s[sel],
            distance=self.best_d[sel],
            n_compared=self.best_n[sel],
            ids=[self.db.ids[i] for i in sel.tolist()],
            mode=self.mode,
        )


def knn_match(
    observed,
    db: ReferenceDB,
    k: int = config.KNN_K,
    mode: str = "positions",
    out_of_range_pct: float = config.KNN_OUT_OF_RANGE_PCT,
    exclude=None,
) -> Matches:
    """Find the k reference trajectories closest to an observed flight (thesis 3.9).

    Parameters
    ----------
    observed : array_like, shape (n, 3)
        Observed world positions on the flight's frame grid, oldest first; NaN rows are frames
        without a position (ignored).
    db : ReferenceDB
        The reference database at the flight's frame rate.
    k : int
        Number of neighbours (distinct trajectories).
    mode : {'positions', 'deltas'}
        Compare positions (eq. 3.9.5) or rates of change (eq. 3.9.11).
    out_of_range_pct : float
        P_or in [0, 100]: the percentage of observed elements allowed outside a reference.
    exclude : int or array_like of int or bool mask, optional
        Trajectories to leave out (leave-one-out evaluation).

    Returns
    -------
    Matches
        Best first; see the module docstring for the shift convention.

    Raises
    ------
    ParameterError
        (a ValueError) k < 1, k larger than the number of (non-excluded) trajectories, a bad
        mode, P_or or exclude; an observed array of the wrong shape or with nothing to compare.

    See Also
    --------
    KnnMatcher : the same search with buffers kept between calls (one per flight).
    """
    obs = np.asarray(observed, dtype=np.float64)
    matcher = KnnMatcher(db, k, mode, out_of_range_pct, exclude, max_observed=max(obs.shape[0], 2) if obs.ndim == 2 else 2)
    return matcher.match(obs)
