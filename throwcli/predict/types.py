"""The prediction's options and results (thesis 2.2.1, 2.2.7, 3.9).

:class:`~throwcli.config.PredictParams` (in config, beside ``DetectParams``) is what a caller
chooses; :class:`Forecast` is one k-NN prediction
(:meth:`throwcli.predict.predictor.Predictor.query`); :class:`Prediction` and
:class:`ProgressiveResult` are the progressive loop's record of a flight
(:func:`throwcli.predict.progressive.predict_progressive`), with the catch-zone
:class:`Intercept` (eq. 2.2.1).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from throwcli.config import PredictParams
from throwcli.io.tracks import Observation
from throwcli.stages.knn import Matches


class Forecast(NamedTuple):
    """One k-NN prediction of the frames after an observation (grid indices ``n, n+1, ...``).

    Attributes
    ----------
    index : ndarray (h,), int64
        Predicted grid indices.
    positions : ndarray (h, 3)
        Predicted positions (world metres).
    matches : Matches or None
        The k matches it was built from (None or empty when nothing could be compared).
    fallback : bool
        True when no reference admitted a shift and the drag baseline answered.
    """

    index: np.ndarray
    positions: np.ndarray
    matches: Matches | None
    fallback: bool


@dataclass
class Intercept:
    """Where and when the path enters the catch zone (eq. 2.2.1's ``t_flight``)."""

    t: float
    position: np.ndarray


@dataclass
class Prediction:
    """One prediction after ``observed`` frames (grid indices ``0 .. observed-1``).

    ``index`` are grid indices of the predicted frames (``frame = frame0 + index``).
    """

    observed: int
    index: np.ndarray
    frames: np.ndarray
    t: np.ndarray
    positions: np.ndarray
    matches: Matches | None
    fallback: bool = False
    intercept: Intercept | None = None
    t_estimate: float = float("nan")
    compute_s: float = 0.0
    catchable: bool = False
    #: radius (m) of the 90 % region about each predicted position (NaN: none calibrated)
    radius: np.ndarray | None = None
    #: per predicted frame: "knn", "extrapolated" (past every matched reference) or "fallback"
    source: np.ndarray | None = None
    #: radius (m) of the 90 % region about the intercept point (NaN: none calibrated)
    intercept_radius: float = float("nan")


@dataclass
class ProgressiveResult:
    """All predictions of a flight, in increasing ``observed``."""

    observation: Observation
    params: PredictParams
    predictions: list[Prediction] = field(default_factory=list)

    @property
    def first_catchable(self) -> Prediction | None:
        """The first prediction with ``t_estimate + t_move <= t_flight`` (eq. 2.2.1), or None."""
        for p in self.predictions:
            if p.catchable:
                return p
        return None
