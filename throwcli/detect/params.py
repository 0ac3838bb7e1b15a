"""The detection parameters' check (before anything is loaded): every word in its
vocabulary, thresholds, trials, tolerances and windows in range (:func:`check_params`)."""

from __future__ import annotations

import math

import numpy as np

from throwcli import config
from throwcli.config import DetectParams
from throwcli.errors import ParameterError

#: DetectParams fields whose value must be one of a vocabulary of :mod:`throwcli.config`
_VOCABULARIES = (
    ("detector", config.DETECTORS),
    ("hough_strategy", config.HOUGH_STRATEGIES),
    ("circle_draw", config.CIRCLE_DRAWS),
    ("background_mode", config.BACKGROUND_MODES),
    ("threshold_mode", config.THRESHOLD_MODES),
    ("stereo_check", config.STEREO_CHECKS),
)


def _is_number(v) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_))


def _check_profile(name: str, profile) -> None:
    for entry in profile:
        ok = len(entry) == 4 and all(_is_number(v) and math.isfinite(v) for v in entry)
        if not ok or entry[1] < entry[0] or entry[2] < 0 or entry[3] < entry[2]:
            raise ParameterError(name, f"entries need finite FIRST <= LAST and 0 <= A <= B; got {tuple(entry)}")


def check_params(params: DetectParams) -> None:
    """Check the detection parameters' words, thresholds, trials and windows.

    Runs before anything is loaded (the CLI calls it on the options as given).

    Parameters
    ----------
    params : DetectParams

    Raises
    ------
    ParameterError
        Naming the first parameter that is not one of its vocabulary's words; thresholds
        that are not finite numbers with ``0 <= low <= high`` and ``high > 0``; ``trials``
        not an integer from 1 to :data:`throwcli.config.RANSAC_MAX_TRIALS`; ``inlier_tol``
        not finite and positive; ``seed`` not an integer; a radius range or a light or
        radius profile with non-finite or unordered entries.
    """
    for name, allowed in _VOCABULARIES:
        value = getattr(params, name)
        if value not in allowed:
            raise ParameterError(name, f"must be one of {', '.join(allowed)}; got '{value}'")
    for name in ("low", "high"):
        v = getattr(params, name)
        if not _is_number(v) or not math.isfinite(v):
            raise ParameterError(name, f"must be a finite number; got {v!r}")
    t = params.trials
    if not isinstance(t, (int, np.integer)) or isinstance(t, bool) or not 1 <= t <= config.RANSAC_MAX_TRIALS:
        raise ParameterError("trials", f"must be an integer from 1 to {config.RANSAC_MAX_TRIALS}; got {t!r}")
    if not _is_number(params.inlier_tol) or not math.isfinite(params.inlier_tol) or params.inlier_tol <= 0:
        raise ParameterError("inlier_tol", f"must be a finite number > 0; got {params.inlier_tol!r}")
    if not isinstance(params.seed, (int, np.integer)) or isinstance(params.seed, bool):
        raise ParameterError("seed", f"must be an integer; got {params.seed!r}")
    if params.radius_range is not None:
        rr = params.radius_range
        if len(rr) != 2 or not all(_is_number(v) and math.isfinite(v) for v in rr) or not 0 < rr[0] <= rr[1]:
            raise ParameterError("radius_range", f"must be finite 0 < MIN <= MAX; got {tuple(rr)}")
    _check_profile("light_profile", params.light_profile)
    _check_profile("radius_profile", params.radius_profile)
    if params.low < 0:
        raise ParameterError("low", f"must be >= 0; got {params.low:g}")
    if params.high <= 0:
        raise ParameterError("high", f"must be > 0; got {params.high:g}")
    if params.low > params.high:
        raise ParameterError("low", f"must not exceed high ({params.high:g}); got {params.low:g}")
