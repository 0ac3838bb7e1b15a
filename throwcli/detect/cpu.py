"""The Numba CPU frame detector (``--backend cpu``): background subtraction or gating,
Canny, and RANSAC or Hough for both images of a stereo frame, one parallel region per stage.

Built by :func:`throwcli.detect.backend.build_frame_impl` from a
:class:`~throwcli.detect.base.FrameSetup`; the calls are those of
:class:`~throwcli.detect.base.FrameImpl`.
"""

from __future__ import annotations

import time

import numpy as np

from throwcli import config
from throwcli.detect.base import FrameImpl, FrameSetup, frame_seed
from throwcli.errors import ParameterError
from throwcli.stages.background import ForegroundGate


class CpuImpl(FrameImpl):
    """Numba CPU stages: both images in one parallel region per stage."""

    def __init__(self, setup: FrameSetup):
        super().__init__(setup)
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
            # the same circles, fewer pixels counted; candidates() completes the scores
            self.ransac_ws.prune = True
        else:
            from throwcli.stages.hough import HoughWorkspace

            self.hough_ws = HoughWorkspace((h, w))

    def circles(self, frame: int, left, right, offl, offr, th, windows, gates, timings):
        """One circle per image of frame ``frame`` (see :class:`~throwcli.detect.base.FrameImpl`)."""
        from throwcli.stages.canny import edges_pair

        t0 = time.perf_counter_ns()
        auto, gate = self.stage_frame(left, right, offl, offr, th)
        t1 = time.perf_counter_ns()
        bgs = self.setup.backgrounds
        mode = self.params.background_mode
        # the foreground gate and the annulus run per image inside Canny's parallel region
        # (the same kernels, in the same order, as gate_edges_pair then annulus_gate_pair)
        edges, points, npts = edges_pair(
            self.stack, None if mode == "gate" else bgs, self.offsets, self.lows, self.highs, auto, self.ws,
            auto_params=self.gate_auto if mode == "gate" and bgs is not None else None,
            gate=ForegroundGate(bgs, self.offsets, config.GATE_TAU, config.GATE_BAND_PX, self.masks) if gate else None,
            annulus=gates,
        )
        lows, highs = self.ws.used[:2, 0], self.ws.used[:2, 1]
        t2 = time.perf_counter_ns()
        self.edges = edges
        self._last = (points, npts)
        self.rmins[0], self.rmaxs[0] = windows[0]
        self.rmins[1], self.rmaxs[1] = windows[1]
        fits = self._fit(frame, edges, points, npts, windows)
        t3 = time.perf_counter_ns()
        if timings is not None:
            timings["prepare"] = (t1 - t0) / 1e6
            timings["edges"] = (t2 - t1) / 1e6
            timings["circles"] = (t3 - t2) / 1e6
        used = ((float(lows[0]), float(highs[0])), (float(lows[1]), float(highs[1])))
        return fits, used

    def _fit(self, frame, edges, points, npts, windows):
        p = self.params
        if p.detector == "ransac":
            from throwcli.stages.ransac import fits_from_out, ransac_pair_prepared

            # the Canny workspace's arrays are valid by construction: skip ransac_pair's checks
            ransac_pair_prepared(
                points, npts, self.shape, self.rmins, self.rmaxs, p.trials,
                frame_seed(p.seed, frame), p.inlier_tol, p.circle_draw, p.refine,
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

    def last_edges(self) -> tuple[np.ndarray, np.ndarray]:
        """Copies of the last frame's edge maps (left, right)."""
        return (self.edges[0].copy(), self.edges[1].copy())

    def edge_maps(self) -> tuple[np.ndarray, np.ndarray]:
        """The last frame's edge maps (views of the workspace, valid until the next frame)."""
        return (self.edges[0], self.edges[1])

    def candidates(self, frame: int, kmax: int):
        """Distinct candidate circles per image from RANSAC trials on the last frame's edges
        (run here when the detector is Hough)."""
        from throwcli.stages.ransac import RansacWorkspace, ransac_candidates, ransac_pair

        p = self.params
        if self._last is None:
            return None
        points, npts = self._last
        seed = frame_seed(p.seed, frame)
        if p.detector != "ransac":
            if not hasattr(self, "ransac_ws"):
                self.ransac_ws = RansacWorkspace(self.shape, trials=p.trials, images=2)
            ransac_pair(points, npts, self.edges, self.rmins, self.rmaxs, trials=p.trials, seed=seed,
                        inlier_tol=p.inlier_tol, draw=p.circle_draw, refine=False, out=np.zeros((2, 5)),
                        workspace=self.ransac_ws)
        return ransac_candidates(points, npts, self.rmins, self.rmaxs, seed, self.ransac_ws, p.trials, kmax)


class _Scores:
    """One frame's slice of a many-frame RANSAC workspace (what :func:`ransac_candidates` reads:
    the scores, and the stamp masks that complete pruned ones)."""

    def __init__(self, ws, images: slice, trials: int):
        self.scores = ws.scores[images.start * trials: images.stop * trials]
        self.mask = ws.mask[images]
        self.stamp = ws.stamp
        self.prune = ws.prune


class FrameSlot(FrameImpl):
    """Frame ``s`` of a :class:`CpuFrames` call, as the frame's implementation for
    :meth:`throwcli.detect.frame.FrameDetector.finish`: its edge maps and candidates are
    that frame's slice of the many-frame buffers; the stereo check is the host one."""

    def __init__(self, setup: FrameSetup, frames: CpuFrames, s: int):
        super().__init__(setup)
        self.frames = frames
        self.s = s

    def edge_maps(self) -> tuple[np.ndarray, np.ndarray]:
        """The frame's edge maps (views, valid until the next many-frame call)."""
        e = self.frames.edges
        return (e[2 * self.s], e[2 * self.s + 1])

    def last_edges(self) -> tuple[np.ndarray, np.ndarray]:
        """Copies of the frame's edge maps."""
        a, b = self.edge_maps()
        return (a.copy(), b.copy())

    def candidates(self, frame: int, kmax: int):
        """The frame's distinct candidate circles from its RANSAC trials."""
        from throwcli.stages.ransac import ransac_candidates

        f = self.frames
        i = slice(2 * self.s, 2 * self.s + 2)
        t = f.trials
        return ransac_candidates(f.points[i], f.n_points[i], f.rmins[i], f.rmaxs[i], frame_seed(f.params.seed, frame),
                                 _Scores(f.ransac_ws, i, t), t, kmax)


class CpuFrames:
    """The circles of up to ``n_frames`` stereo frames of one flight (one set-up) per kernel
    call of each stage (the throughput mode): background subtraction or gating, Canny and
    RANSAC over all ``2 n`` images in one pass each, parallel over the images.

    Each frame's circles, thresholds, edge maps and candidates are exactly those
    :class:`CpuImpl` finds for it alone (the kernels treat every image on its own: images
    ``2 s`` and ``2 s + 1`` are frame ``s``'s left and right).

    Parameters
    ----------
    setup : FrameSetup
        The flight's (every frame of a call must be detected with it); RANSAC only.
    n_frames : int
        Most frames per call.
    """

    def __init__(self, setup: FrameSetup, n_frames: int):
        from throwcli.stages.canny import CannyWorkspace
        from throwcli.stages.ransac import RansacWorkspace

        if setup.params.detector != "ransac":
            raise ParameterError("detector", f"the many-frame path runs RANSAC only; got '{setup.params.detector}'")
        self.setup = setup
        self.params = p = setup.params
        self.n = n = int(n_frames)
        if n < 1:
            raise ParameterError("n_frames", f"must be at least 1; got {n_frames}")
        h, w = self.shape = tuple(setup.shape)
        m = 2 * n
        self.stack = np.zeros((m, h, w), np.uint8)
        self.masks = np.zeros((m, h, w), np.uint8)
        self.offsets = np.zeros((m, 2), np.int64)
        self.lows = np.zeros(m)
        self.highs = np.zeros(m)
        self.rmins = np.zeros(m)
        self.rmaxs = np.zeros(m)
        self.annulus = np.zeros((m, 4))
        self.seeds = np.zeros(n, np.uint64)
        self.fit_out = np.zeros((m, 5))
        self.trials = int(p.trials)
        self.gate_auto = config.gate_auto_params()
        self.ws = CannyWorkspace(h, w, m)
        self.ransac_ws = RansacWorkspace((h, w), trials=self.trials, images=m)
        self.ransac_ws.prune = True  # as CpuImpl's: FrameSlot.candidates completes the scores
        self.slots = [FrameSlot(setup, self, s) for s in range(n)]
        self.edges = self.points = self.n_points = None

    def circles(self, jobs, auto: bool):
        """One circle per image of each frame.

        Parameters
        ----------
        jobs : list of (frame, left, right, offl, offr, th, windows, gates)
            At most ``n_frames``, the arguments of :meth:`CpuImpl.circles`.
        auto : bool
            Whether every job's thresholds are automatic (``th`` None); fixed otherwise.

        Returns
        -------
        list of (fits, used thresholds)
            Per job, as :meth:`CpuImpl.circles` returns them.
        """
        from throwcli.stages.canny import edges_frames
        from throwcli.stages.ransac import fits_from_out, ransac_frames_prepared
        from throwcli.stages.rng import seed_to_u64

        k = len(jobs)
        m = 2 * k
        p = self.params
        ann = False
        for s, (frame, left, right, offl, offr, th, windows, gates) in enumerate(jobs):
            self.stack[2 * s] = left
            self.stack[2 * s + 1] = right
            self.offsets[2 * s] = offl
            self.offsets[2 * s + 1] = offr
            if not auto:
                self.lows[2 * s: 2 * s + 2] = th[0]
                self.highs[2 * s: 2 * s + 2] = th[1]
            self.rmins[2 * s], self.rmaxs[2 * s] = windows[0]
            self.rmins[2 * s + 1], self.rmaxs[2 * s + 1] = windows[1]
            if gates is None:
                self.annulus[2 * s: 2 * s + 2] = 0.0
            else:
                self.annulus[2 * s: 2 * s + 2] = gates
                ann = True
            self.seeds[s] = seed_to_u64(frame_seed(p.seed, frame))
        bgs = self.setup.backgrounds
        mode = p.background_mode
        gate = bgs is not None and mode in ("gate", "subtract-gate")
        edges, points, npts = edges_frames(
            self.stack[:m], None if mode == "gate" else bgs, self.offsets[:m], self.lows[:m], self.highs[:m], auto,
            self.ws, auto_params=self.gate_auto if mode == "gate" and bgs is not None else None,
            gate=(bgs, config.GATE_TAU, config.GATE_BAND_PX, self.masks) if gate else None,
            annulus=self.annulus[:m] if ann else None,
        )
        self.edges, self.points, self.n_points = edges, points, npts
        out = self.fit_out[:m]
        ransac_frames_prepared(points, npts, self.shape, self.rmins[:m], self.rmaxs[:m], p.trials, self.seeds[:k],
                               p.inlier_tol, p.circle_draw, p.refine, out, self.ransac_ws)
        fits = fits_from_out(out)
        used = self.ws.used
        return [((fits[2 * s], fits[2 * s + 1]),
                 ((float(used[2 * s, 0]), float(used[2 * s, 1])), (float(used[2 * s + 1, 0]), float(used[2 * s + 1, 1]))))
                for s in range(k)]
