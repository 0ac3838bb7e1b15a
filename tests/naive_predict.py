"""Plain-Python reference of the k-NN prediction's full-horizon sum (tests only)."""

from __future__ import annotations

import numpy as np

from throwcli.predict.kernels import extension, ref_at


def predict_full_horizon(db, lengths, traj, shift, delta, w, deltas, anchor_idx, anchor_pos, f_first, f_last, fps, g, kd):
    """Plain-Python weighted k-NN prediction (eq. 2.2.13/2.2.14) for every grid index
    f_first..f_last, the reference for the pipeline's row-by-row kernel (same operation order,
    so the same bits)."""
    h = f_last - f_first + 1
    out = np.zeros((h, 3))
    for i in range(traj.shape[0]):
        t = traj[i]
        s = shift[i] + delta[i]
        L = lengths[t]
        j_max = int(np.floor(f_last + s)) + 1
        n_ext = j_max - L + 2
        if n_ext < 2:
            n_ext = 2
        ext = extension(db, t, L, n_ext, fps, g, kd)
        base = np.zeros(3)
        if deltas:
            for c in range(3):
                base[c] = anchor_pos[c] - ref_at(db, t, L, ext, anchor_idx + s, c)
        for f in range(f_first, f_last + 1):
            x = f + s
            for c in range(3):
                out[f - f_first, c] += w[i] * (base[c] + ref_at(db, t, L, ext, x, c))
    return out
