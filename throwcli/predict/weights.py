"""Weights of the k matches in the prediction (thesis 2.2.7, eqs. 2.2.13-2.2.15).

- the plain average ``w_i = 1/k`` (eq. 2.2.13);
- weighted by resemblance (eq. 2.2.14/2.2.15): ``w_i = (1 / (d_i + eps)) / sum_j 1 / (d_j + eps)``
  with ``d_i`` the match distance and ``eps`` = :data:`throwcli.config.KNN_WEIGHT_EPS_M`
  (0.1 mm), so that an exact match (d = 0) dominates but keeps every weight in (0, 1];
- fitted: convex weights that make the weighted neighbours reproduce the observed window best
  (an extension of "weighted by resemblance", ``--fit-weights``).
"""

from __future__ import annotations

import numpy as np

from throwcli import config


def weights_for(distances: np.ndarray, weighted: bool) -> np.ndarray:
    """k-NN weights: 1/k (eq. 2.2.13), or proportional to 1 / (d + eps) and normalised to sum 1
    (eq. 2.2.14/2.2.15).

    Parameters
    ----------
    distances : ndarray (k,)
        The matches' distances (metres; m/frame in deltas mode).
    weighted : bool
        Weight by resemblance instead of the plain average.

    Returns
    -------
    ndarray (k,)
        Weights summing to 1.
    """
    d = np.asarray(distances, dtype=np.float64)
    if not weighted:
        return np.full(len(d), 1.0 / len(d))
    w = 1.0 / (d + config.KNN_WEIGHT_EPS_M)
    return w / w.sum()


def fit_weights(window_paths: np.ndarray, observed: np.ndarray) -> np.ndarray:
    """Convex weights (w_i >= 0, sum 1; eq. 2.2.15 up to w_i = 0) that make the weighted
    neighbours reproduce the observed window best in least squares.

    Solved by non-negative least squares with the sum-to-one row weighted heavily.

    Parameters
    ----------
    window_paths : ndarray (k, n, 3)
        Each neighbour's aligned path over the observed frames (in deltas mode already
        translated to the last observation), see :func:`throwcli.predict.kernels.window_paths`.
    observed : ndarray (n, 3)
        The observed positions; NaN rows are ignored.

    Returns
    -------
    ndarray (k,)
        Weights summing to 1 (1/k when the fit gives all zeros).
    """
    from scipy.optimize import nnls

    ok = np.all(np.isfinite(observed), axis=1)
    A = window_paths[:, ok].reshape(window_paths.shape[0], -1).T
    b = observed[ok].ravel()
    lam = 10.0 * max(1.0, float(np.abs(b).max()))
    w, _ = nnls(np.vstack([A, np.full((1, A.shape[1]), lam)]), np.concatenate([b, [lam]]))
    total = w.sum()
    return w / total if total > 0 else np.full(len(w), 1.0 / len(w))
