"""Plain result types shared by the stages, the detector and the CLI."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Status words a circle detector returns (also written to tracks.csv, prefixed by the side).
CIRCLE_OK = "ok"
CIRCLE_NO_EDGES = "no_edges"  # empty edge map
CIRCLE_TOO_FEW = "too_few_edges"  # fewer than three edge points
CIRCLE_NONE = "no_circle"  # no valid trial / no vote above the minimum
CIRCLE_BAD_WINDOW = "bad_radius_window"  # window empty or larger than the image allows


@dataclass(frozen=True)
class CircleFit:
    """A detected circle in subimage pixel coordinates.

    ``x`` is the column, ``y`` the row, (0, 0) the centre of the top-left pixel; ``r`` in px.
    ``score`` is the detector's support (RANSAC inliers, Hough votes); ``status`` is
    ``"ok"`` or one of the ``CIRCLE_*`` words, in which case x, y, r are NaN.
    """

    x: float
    y: float
    r: float
    score: float
    status: str = CIRCLE_OK

    @property
    def ok(self) -> bool:
        return self.status == CIRCLE_OK

    @staticmethod
    def failed(status: str) -> "CircleFit":
        return CircleFit(np.nan, np.nan, np.nan, 0.0, status)
