"""The OpenCV reference frame detector (``--backend opencv``): ``cv2.subtract``,
GaussianBlur + Canny and HoughCircles per image, ``cv2.undistortPoints`` +
``cv2.triangulatePoints`` for the pair (the stages of :mod:`throwcli.stages.opencv_ref`).

The reference stays a plain OpenCV pipeline: :mod:`throwcli.detect.backend` turns the track
gate and the stereo check off for it.
"""

from __future__ import annotations

import time

import numpy as np

from throwcli.detect.base import FrameImpl, FrameSetup, check_pair_with
from throwcli.stages.stereo import StereoPoint


class OpencvImpl(FrameImpl):
    """The OpenCV reference: cv2.subtract, GaussianBlur + Canny, HoughCircles."""

    def __init__(self, setup: FrameSetup):
        super().__init__(setup)
        self._edges = (np.zeros(self.shape, np.uint8), np.zeros(self.shape, np.uint8))

    def circles(self, frame: int, left, right, offl, offr, th, windows, gates, timings):
        """One circle per image (no gate: the reference ignores ``gates``; ``frame`` unused)."""
        from throwcli.stages import opencv_ref

        t0 = time.perf_counter_ns()
        subs = []
        for i, (img, off) in enumerate(((left, offl), (right, offr))):
            if self.setup.backgrounds is not None:
                img = opencv_ref.subtract_background(img, self.setup.backgrounds[i], off[0], off[1])
            subs.append(img)
        t1 = time.perf_counter_ns()
        used = []
        edges = []
        for img in subs:
            if th is None:
                from throwcli.stages.canny import auto_thresholds

                lo, hi = auto_thresholds(img)
            else:
                lo, hi = th
            used.append((float(lo), float(hi)))
            edges.append(opencv_ref.canny(img, lo, hi))
        t2 = time.perf_counter_ns()
        self._edges = tuple(edges)
        fits = tuple(opencv_ref.hough_circle(img, w[0], w[1], high=u[1]) for img, w, u in zip(subs, windows, used))
        t3 = time.perf_counter_ns()
        if timings is not None:
            timings["prepare"] = 0.0
            timings["background"] = (t1 - t0) / 1e6
            timings["edges"] = (t2 - t1) / 1e6
            timings["circles"] = (t3 - t2) / 1e6
        return fits, tuple(used)

    def triangulate(self, ul: float, vl: float, ur: float, vr: float) -> StereoPoint:
        """cv2.undistortPoints + cv2.triangulatePoints for one pair (no sphere-bias correction)."""
        from throwcli.stages.opencv_ref import triangulate

        tr = triangulate(self.setup.calibration, np.array([[ul, vl]]), np.array([[ur, vr]]))
        return StereoPoint(
            X_left=np.array(tr.X_left[0], dtype=np.float64),
            X_world=None if tr.X_world is None else np.array(tr.X_world[0], dtype=np.float64),
            residual=float(tr.residual[0]),
        )

    def check_pair(self, ul, vl, rl, ur, vr, rr, limits, pred, out) -> int:
        """The stereo check on this backend's own triangulation (:func:`~throwcli.detect.base.check_pair_with`)."""
        return check_pair_with(self, ul, vl, rl, ur, vr, rr, limits, pred, out)

    def edge_maps(self) -> tuple[np.ndarray, np.ndarray]:
        """The last frame's edge maps (valid until the next frame)."""
        return self._edges

    def last_edges(self) -> tuple[np.ndarray, np.ndarray]:
        """Copies of the last frame's edge maps (left, right)."""
        return (self._edges[0].copy(), self._edges[1].copy())
