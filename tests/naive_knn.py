"""Brute-force numpy reference for the k-NN matcher (thesis 3.9), for tests only.

Every shift of every trajectory is scored with vectorised numpy, no pruning.
Conventions as in :mod:`throwcli.stages.knn`: observed index i <-> reference index i + shift.
"""

from __future__ import annotations

import numpy as np


def naive_knn(observed, trajectories, k, mode="positions", out_of_range_pct=20.0, exclude=()):
    """Return a list of (trajectory, shift, distance, n_compared), best first.

    ``trajectories`` is a list of (L_i, 3) arrays.
    """
    obs = np.asarray(observed, dtype=float)
    q = obs if mode == "positions" else np.diff(obs, axis=0)
    valid = np.all(np.isfinite(q), axis=1)
    n_valid = int(valid.sum())
    max_out = int(np.floor(out_of_range_pct / 100.0 * n_valid + 1e-9))
    m = len(q)
    best = []
    for t, traj in enumerate(trajectories):
        if t in exclude:
            continue
        r = np.asarray(traj, float)
        r = r if mode == "positions" else np.diff(r, axis=0)
        lr = len(r)
        cand = None
        for s in range(-(m - 1), lr):
            idx = np.arange(m)
            inside = (idx + s >= 0) & (idx + s < lr)
            cmp_ = inside & valid
            n_cmp = int(cmp_.sum())
            if n_cmp == 0 or n_valid - n_cmp > max_out:
                continue
            ii = idx[cmp_]
            d = np.sqrt(((q[ii] - r[ii + s]) ** 2).sum(axis=1)).mean()
            if cand is None or d < cand[2]:
                cand = (t, s, d, n_cmp)
        if cand is not None:
            best.append(cand)
    best.sort(key=lambda c: (c[2], c[0], c[1]))
    return best[:k]
