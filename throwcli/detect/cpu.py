"""Per-backend frame detectors behind :class:`throwcli.detect.frame.FrameDetector`.

Each implementation owns the buffers of one flight (built at the first frame's size) and
offers the same three calls: ``circles`` (background subtraction, Canny and circle detection
for the left and right image), ``triangulate`` and ``last_edges`` (for plots).
"""

from __future__ import annotations

import time

import numpy as np

from throwcli import config



def build_impl(det, shape: tuple[int, int]):
    """The implementation for ``det.backend`` sized for subimages of ``shape``."""
    if det.backend == "opencv":
        return OpencvImpl(det, shape)
    if det.backend == "cuda":
        from throwcli.detect.cuda import CudaImpl

        return CudaImpl(det, shape)
    return CpuImpl(det, shape)


def frame_seed(seed: int, frame: int) -> int:
    """A distinct, reproducible RANSAC stream per frame (independent of thread count)."""
    return (int(seed) * 1_000_003 + int(frame)) & 0x7FFFFFFFFFFFFFFF


class _Base:
    def __init__(self, det, shape):
        self.det = det
        self.shape = tuple(shape)
        self.params = det.params
        self.offsets = np.zeros((2, 2), dtype=np.int64)
        self.lows = np.zeros(2)
        self.highs = np.zeros(2)
        self.rmins = np.zeros(2)
        self.rmaxs = np.zeros(2)
        self.frame = 0
        self.tri_out = np.empty(7)

    def candidates(self, kmax: int):
        """Alternative circles per image for stereo-consistent acquisition (None: not offered)."""
        return None

    def triangulate(self, ul, vl, ur, vr) -> np.ndarray:
        rig = self.det.rig
        from throwcli.stages.stereo import _triangulate_one_kernel

        _triangulate_one_kernel(
            ul, vl, ur, vr, rig.K1, rig.d1, rig.t1, rig.ti1, rig.K2, rig.d2, rig.t2, rig.ti2,
            rig.R, rig.T, rig.W, self.det.method, self.det.ball_radius if self.params.sphere_bias else 0.0, self.tri_out,
        )
        return self.tri_out


class CpuImpl(_Base):
    """Numba CPU stages: both images in one parallel region per stage."""

    def __init__(self, det, shape):
        super().__init__(det, shape)
        from throwcli.stages.canny import CannyWorkspace

        h, w = self.shape
        self.stack = np.zeros((2, h, w), dtype=np.uint8)
        self.masks = np.zeros((2, h, w), dtype=np.uint8)
        # the gate removes clutter edges, so weak ball edges can be kept: lower automatic
        # thresholds than for an ungated frame
        self.gate_auto = config.gate_auto_params()
        self.ws = CannyWorkspace(h, w, 2)
        self.fit_out = np.zeros((2, 5), dtype=np.float64)
        self.edges = None
        self._last = None
        if self.params.detector == "ransac":
            from throwcli.stages.ransac import RansacWorkspace

            self.ransac_ws = RansacWorkspace((h, w), trials=self.params.trials, images=2)
        else:
            from throwcli.stages.hough import HoughWorkspace

            self.hough_ws = HoughWorkspace((h, w))

    def circles(self, left, right, offl, offr, th, windows, gates, timings):
        from throwcli.stages.canny import edges_pair

        t0 = time.perf_counter_ns()
        self.stack[0] = left
        self.stack[1] = right
        self.offsets[0] = offl
        self.offsets[1] = offr
        auto = th is None
        if not auto:
            self.lows[:] = th[0]
            self.highs[:] = th[1]
        t1 = time.perf_counter_ns()
        bgs = self.det.backgrounds
        mode = self.params.background_mode
        gate = bgs is not None and mode in ("gate", "subtract-gate")
        # the foreground gate and the annulus run per image inside Canny's parallel region
        # (the same kernels, in the same order, as gate_edges_pair then annulus_gate_pair)
        edges, points, npts = edges_pair(
            self.stack, None if mode == "gate" else bgs, self.offsets, self.lows, self.highs, auto, self.ws,
            auto_params=self.gate_auto if mode == "gate" and bgs is not None else None,
            gate=(bgs, self.offsets, config.GATE_TAU, config.GATE_BAND_PX, self.masks) if gate else None,
            annulus=gates,
        )
        lows, highs = self.ws.used[:2, 0], self.ws.used[:2, 1]
        t2 = time.perf_counter_ns()
        self.edges = edges
        self._last = (points, npts)
        self.rmins[0], self.rmaxs[0] = windows[0]
        self.rmins[1], self.rmaxs[1] = windows[1]
        fits = self._fit(edges, points, npts, windows)
        t3 = time.perf_counter_ns()
        if timings is not None:
            timings["prepare"] = (t1 - t0) / 1e6
            timings["edges"] = (t2 - t1) / 1e6
            timings["circles"] = (t3 - t2) / 1e6
        used = ((float(lows[0]), float(highs[0])), (float(lows[1]), float(highs[1])))
        return fits, used

    def _fit(self, edges, points, npts, windows):
        p = self.params
        if p.detector == "ransac":
            from throwcli.stages.ransac import fits_from_out, ransac_pair_prepared

            # the Canny workspace's arrays are valid by construction: skip ransac_pair's checks
            ransac_pair_prepared(
                points, npts, self.shape, self.rmins, self.rmaxs, p.trials,
                frame_seed(p.seed, self.det.current_frame), p.inlier_tol, p.circle_draw, p.refine,
                self.fit_out, self.ransac_ws,
            )
            return tuple(fits_from_out(self.fit_out))
        from throwcli.stages.hough import hough_circle

        return tuple(
            hough_circle(
                edges[i], windows[i][0], windows[i][1], strategy=p.hough_strategy, draw=p.circle_draw,
                points=points[i, : npts[i]], refine=p.refine, workspace=self.hough_ws,
            )
            for i in range(2)
        )

    def last_edges(self):
        return (self.edges[0].copy(), self.edges[1].copy())

    def candidates(self, kmax: int):
        """Distinct candidate circles per image from RANSAC trials on the last frame's edges
        (run here when the detector is Hough)."""
        from throwcli.stages.ransac import RansacWorkspace, ransac_candidates, ransac_pair

        p = self.params
        if self._last is None:
            return None
        points, npts = self._last
        seed = frame_seed(p.seed, self.det.current_frame)
        if p.detector != "ransac":
            if not hasattr(self, "ransac_ws"):
                self.ransac_ws = RansacWorkspace(self.shape, trials=p.trials, images=2)
            ransac_pair(points, npts, self.edges, self.rmins, self.rmaxs, trials=p.trials, seed=seed,
                        inlier_tol=p.inlier_tol, draw=p.circle_draw, refine=False, out=np.zeros((2, 5)),
                        workspace=self.ransac_ws)
        return ransac_candidates(points, npts, self.rmins, self.rmaxs, seed, self.ransac_ws, p.trials, kmax)


class OpencvImpl(_Base):
    """The OpenCV reference: cv2.subtract, GaussianBlur + Canny, HoughCircles."""

    def __init__(self, det, shape):
        super().__init__(det, shape)
        self._edges = (np.zeros(shape, np.uint8), np.zeros(shape, np.uint8))

    def circles(self, left, right, offl, offr, th, windows, gates, timings):
        import cv2

        from throwcli.stages import opencv_ref

        t0 = time.perf_counter_ns()
        subs = []
        for i, (img, off) in enumerate(((left, offl), (right, offr))):
            if self.det.backgrounds is not None:
                img = opencv_ref.subtract_background(img, self.det.backgrounds[i], off[0], off[1])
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

    def triangulate(self, ul, vl, ur, vr) -> np.ndarray:
        from throwcli.stages.opencv_ref import triangulate

        calib = self.det.flight.calibration
        tr = triangulate(calib, np.array([[ul, vl]]), np.array([[ur, vr]]))
        self.tri_out[0:3] = tr.X_left[0]
        self.tri_out[3:6] = tr.X_world[0] if tr.X_world is not None else tr.X_left[0]
        self.tri_out[6] = tr.residual[0]
        return self.tri_out

    def last_edges(self):
        return (self._edges[0].copy(), self._edges[1].copy())

