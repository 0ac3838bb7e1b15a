"""Whole-trajectory bounds of the k-NN search (thesis 3.9, exact pruning beyond the thesis).

:func:`element_boxes` summarises each reference once (the bounding box of its compared
elements, positions or deltas, its diameter and its largest step between consecutive
elements); :func:`box_bounds` turns an observation into a lower bound per reference on the
mean distance of every admissible shift, so that the search (:mod:`throwcli.stages.knn`) can
skip a reference unvisited when its bound exceeds the k-th best distance known, and skip
runs of shifts whose centroid bounds cannot come down to it fast enough. Also the search's
small helpers that need nothing of it: the k-th smallest distance, the deterministic merge,
the test that a sequence grows the one whose bounds are kept, and the option checks.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from throwcli.errors import ParameterError


@njit(cache=True, inline="always")
def _elem(db, t, j, c, deltas):
    return db[t, j + 1, c] - db[t, j, c] if deltas else db[t, j, c]


@njit(cache=True)
def element_boxes(db, lengths, deltas, lo, hi, diam):
    """Per trajectory the bounding box of its compared elements (positions, or deltas, eq.
    3.9.11) into ``lo``/``hi`` (T, 3), and into ``diam`` (T, 2) the box's diameter and the
    largest distance between consecutive elements (both enlarged by 1e-9 of themselves, so
    that rounding can only make the pruning they serve prune less)."""
    off = 1 if deltas else 0
    for t in range(db.shape[0]):
        for c in range(3):
            lo[t, c] = np.inf
            hi[t, c] = -np.inf
        step = 0.0
        for j in range(lengths[t] - off):
            d2 = 0.0
            for c in range(3):
                v = _elem(db, t, j, c, deltas)
                if v < lo[t, c]:
                    lo[t, c] = v
                if v > hi[t, c]:
                    hi[t, c] = v
                if j > 0:
                    e = v - _elem(db, t, j - 1, c, deltas)
                    d2 += e * e
            if d2 > step:
                step = d2
        span = 0.0
        for c in range(3):
            if hi[t, c] > lo[t, c]:
                span += (hi[t, c] - lo[t, c]) ** 2
        diam[t, 0] = np.sqrt(span) * (1.0 + 1e-9)
        diam[t, 1] = np.sqrt(step) * (1.0 + 1e-9)


@njit(cache=True)
def box_bounds(q_prefix, m, max_out, lo, hi, active, out):
    """A lower bound per trajectory on the mean distance of every admissible shift (thesis 3.9,
    exact pruning), for a sequence whose elements are all finite: the distance between the box
    of the observed centroids of every compared run (length >= m - max_out) and the box of the
    trajectory's elements (:func:`element_boxes`). By convexity a shift's mean distance is at
    least the distance between the two centroids, and each centroid lies in its box."""
    qlo = np.full(3, np.inf)
    qhi = np.full(3, -np.inf)
    need = m - max_out
    if need < 1:
        need = 1
    for i0 in range(0, m - need + 1):
        for i1 in range(i0 + need, m + 1):
            inv = 1.0 / (i1 - i0)
            for c in range(3):
                v = (q_prefix[i1, c] - q_prefix[i0, c]) * inv
                if v < qlo[c]:
                    qlo[c] = v
                if v > qhi[c]:
                    qhi[c] = v
    for t in range(lo.shape[0]):
        if active[t] == 0:
            out[t] = np.inf
            continue
        acc = 0.0
        for c in range(3):
            g = lo[t, c] - qhi[c]
            if g < 0.0:
                g = qlo[c] - hi[t, c]
            if g > 0.0:
                acc += g * g
        out[t] = np.sqrt(acc)



__all__ = ["box_bounds", "element_boxes"]


@njit(cache=True)
def kth_smallest(x, k, buf):
    """The k-th smallest finite value of x (inf when fewer than k are finite); buf has k slots."""
    nb = 0
    for t in range(x.shape[0]):
        v = x[t]
        if not v < np.inf:
            continue
        if nb < k:
            j = nb
            nb += 1
        elif v < buf[k - 1]:
            j = k - 1
        else:
            continue
        while j > 0 and buf[j - 1] > v:
            buf[j] = buf[j - 1]
            j -= 1
        buf[j] = v
    return buf[k - 1] if nb >= k else np.inf


@njit(cache=True)
def select_k(best_d, k, taken, sel):
    """Deterministic merge: the k smallest (distance, trajectory); one shift per trajectory."""
    n_traj = best_d.shape[0]
    for t in range(n_traj):
        taken[t] = 0
    for r in range(k):
        sel[r] = -1
    n_sel = 0
    for r in range(k):
        bt = -1
        bdist = np.inf
        for t in range(n_traj):
            if taken[t] == 0 and best_d[t] < bdist:
                bdist = best_d[t]
                bt = t
        if bt < 0:
            break
        taken[bt] = 1
        sel[r] = bt
        n_sel += 1
    return n_sel


@njit(cache=True)
def extends_kept(q, valid, cnt, m, kq, kvalid, km, kout):
    """``km`` when the sequence ``q[:m]`` grows the kept one ``kq[:km]`` (longer, equal elements
    and flags; NaN elements are zeroed, so equality is exact), its allowance ``kout`` left at
    least one compared element, and every element is valid; else 0. (A repeated sequence is
    searched as before: the bounds serve a track that grows.)"""
    if km >= m or cnt[km] - kout < 1 or cnt[m] != m:
        return 0
    for i in range(km):
        if valid[i] != kvalid[i] or q[i, 0] != kq[i, 0] or q[i, 1] != kq[i, 1] or q[i, 2] != kq[i, 2]:
            return 0
    return km


def check_observed(observed) -> np.ndarray:
    """The observation as a float64 ``(n, 3)`` array.

    Raises
    ------
    ParameterError
        ``observed`` of another shape.
    """
    obs = np.asarray(observed, dtype=np.float64)
    if obs.ndim != 2 or obs.shape[1] != 3:
        raise ParameterError("observed", f"must have shape (n, 3); got {obs.shape}")
    return obs


def require_comparable(n_valid: int, deltas: bool) -> None:
    """Raise :class:`ParameterError` (``observed``) when no element can be compared."""
    if n_valid < 1:
        raise ParameterError("observed", f"has nothing to compare: no finite observed {'delta' if deltas else 'position'}")


def max_out_of_range(out_of_range_pct: float, n_valid: int) -> int:
    """How many of the ``n_valid`` compared elements may lie outside a reference:
    ``floor(P_or / 100 * n_valid)`` (thesis 3.9, eq. 3.9.8), robust to rounding."""
    return int(math.floor(float(out_of_range_pct) / 100.0 * n_valid + 1e-9))
