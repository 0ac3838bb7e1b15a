"""Whole-trajectory bounds of the k-NN search (thesis 3.9, exact pruning beyond the thesis).

:func:`element_boxes` summarises each reference once (the bounding box of its compared
elements, positions or deltas, its diameter and its largest step between consecutive
elements); :func:`box_bounds` turns an observation into a lower bound per reference on the
mean distance of every admissible shift, so that the search (:mod:`throwcli.stages.knn`) can
skip a reference unvisited when its bound exceeds the k-th best distance known, and skip
runs of shifts whose centroid bounds cannot come down to it fast enough.
"""

from __future__ import annotations

import numpy as np
from numba import njit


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
