"""The CUDA frame detector behind :class:`throwcli.detect.frame.FrameDetector` (``--backend cuda``).

Built by :func:`throwcli.detect.backend.build_frame_impl`, which imports this module only
when the backend is cuda (so numba-cuda is never imported without a GPU). Same calls and
results as :class:`throwcli.detect.cpu.CpuImpl`. The full-frame backgrounds and the rig are
uploaded once per flight.

One stereo frame, RANSAC (the default detector), as ``tests/test_cuda_sim.py`` counts it
(``frame_counts``), in every background mode: one copy to the device (both images,
offsets, thresholds, radius windows, RANSAC stream keys, annulus gates: everything known
before the frame), the Canny kernels (blur, Sobel and NMS fused in one), the CPU detector's
edge gates as one device kernel (the foreground gate of ``gate``/``subtract-gate`` and the
track's annulus) that also counts for the compaction, dilation and trials, then
``stereo_cuda.k_finish_pair``: the winners' circles, their refinement and the pair's
triangulation (thesis 3.8, moved from the host to the device); one copy back (edge counts,
thresholds, winners, circles, the 3D point, edge maps), one synchronisation.
:meth:`CudaImpl.triangulate` and :meth:`CudaImpl.check_pair` use that point for the frame's
own pair and triangulate any other pair (an acquired candidate) on the host.

The edge points the host still needs (candidates, Hough) are the edge map's pixels in
raster order (Canny's point list), so they are taken from the host edge map instead of
fetched.
"""

from __future__ import annotations

import time
from types import SimpleNamespace

import numpy as np

from throwcli import config
from throwcli.detect.base import FrameImpl, FrameSetup, frame_seed
from throwcli.types import CIRCLE_BAD_WINDOW, CIRCLE_NO_EDGES, CIRCLE_TOO_FEW, CircleFit


def points_from_edges(edges: np.ndarray, n_points) -> np.ndarray:
    """Canny's point lists ``(m, N, 2)`` (``[x, y]`` in raster order) from host edge maps
    ``(m, h, w)``; ``n_points`` (the device's counts) sizes them."""
    m = edges.shape[0]
    pts = np.zeros((m, max(1, int(np.max(n_points[:m]))), 2), np.int32)
    for k in range(m):
        ys, xs = np.nonzero(edges[k])
        pts[k, : xs.shape[0], 0] = xs
        pts[k, : xs.shape[0], 1] = ys
    return pts


class CudaImpl(FrameImpl):
    """numba-cuda stages for one flight; buffers sized for subimages of ``shape``.

    ``warm_up=True`` (the default) compiles or loads every kernel this detector launches
    and runs one synthetic frame, so the first real frame costs only its own work.
    """

    def __init__(self, setup: FrameSetup, warm_up: bool = True):
        super().__init__(setup)
        from throwcli.stages.canny_cuda import CudaCannyWorkspace

        h, w = self.shape
        self.ws = CudaCannyWorkspace(h, w, 2)
        self.ws.set_backgrounds(setup.backgrounds)
        self.stack = np.zeros((2, h, w), dtype=np.uint8)
        self.masks = np.zeros((2, h, w), dtype=np.uint8)
        # gate mode: the CPU's lower automatic thresholds (clutter is gated away afterwards),
        # built once per flight, not per frame
        self.gate_auto = config.gate_auto_params()
        self._host_edges = None
        self._last_n = None
        self._dev_point = None  # ((ul, vl, ur, vr), StereoPoint) of the last frame's device triangulation
        self.fin = None
        self.fit_out = np.zeros((2, 5), dtype=np.float64)
        self.points = [np.zeros((0, 2), np.int32), np.zeros((0, 2), np.int32)]
        p = self.params
        self._best = (self.ws.pout.h["best"], self.ws.pout.d["best"])
        if p.detector == "ransac":
            from throwcli.stages.ransac_cuda import CudaRansacWorkspace

            self.rws = CudaRansacWorkspace((h, w), p.trials, 2, stream=self.ws.stream, best=self._best)
            from throwcli.stages.stereo import method_code
            from throwcli.stages.stereo_cuda import DeviceFinish

            # the circles' refinement and the pair's triangulation on the device (the
            # counter-based generator: the xoroshiro circles are finished on the host)
            self.fin = DeviceFinish(setup.rig, (h, w), method_code(setup.method),
                                    setup.ball_radius if setup.sphere_bias else 0.0, p.refine, self.ws.stream)
        else:
            from throwcli.stages.hough_cuda import CudaHoughWorkspace

            self.hws = CudaHoughWorkspace((h, w), 11, None, stream=self.ws.stream)
        from throwcli.stages.cuda_common import SIM

        if warm_up and not SIM:  # the simulator compiles nothing: a warm-up would only cost
            self.warm_up()

    def warm_up(self) -> None:
        """Compile (or load from numba-cuda's cache) the kernels of this detector and run
        one synthetic frame (a bright disc on the backgrounds), then forget it."""
        from throwcli.stages import (
            canny_cuda,
            cuda_common,
            hough_cuda,
            ransac_cuda,
            stereo_cuda,
        )

        ks = [canny_cuda.k_canny_tile, canny_cuda.k_auto, canny_cuda.k_classify, canny_cuda.k_hysteresis,
              canny_cuda.k_gate, canny_cuda.k_emit]
        if self.params.detector == "ransac":
            ks += [ransac_cuda.k_dilate, ransac_cuda.k_ransac, stereo_cuda.k_finish_pair]
        else:
            ks += [hough_cuda.k_vote_straightforward, hough_cuda.k_vote_queue, hough_cuda.k_vote_inverse,
                   hough_cuda.k_max_global, hough_cuda.k_max_shared, cuda_common.k_fill_i32, cuda_common.k_fill_i64]
        cuda_common.precompile(ks)
        h, w = self.shape
        r = max(1.0, (min(h, w) - 1) / 4.0)
        yy, xx = np.mgrid[:h, :w]
        disc = (((xx - w / 2.0) ** 2 + (yy - h / 2.0) ** 2) < r * r).astype(np.uint8) * np.uint8(200)
        bgs = self.setup.backgrounds
        img = [disc, disc]
        if bgs is not None and all(b.shape[0] >= h and b.shape[1] >= w for b in bgs):
            img = [np.maximum(disc, bgs[k][:h, :w]) for k in range(2)]
        win = ((max(1.0, 0.5 * r), 1.5 * r), (max(1.0, 0.5 * r), 1.5 * r))
        self.circles(0, img[0], img[1], (0, 0), (0, 0), None, win, None, None)
        self._host_edges = None
        self._last_n = None
        self._dev_point = None

    def circles(self, frame: int, left, right, offl, offr, th, windows, gates, timings):
        """One circle per image of frame ``frame`` (see :class:`~throwcli.detect.base.FrameImpl`)."""
        from throwcli.stages import ransac_cuda as rc
        from throwcli.stages.canny_cuda import run_pair_device

        t0 = time.perf_counter_ns()
        auto, gate = self.stage_frame(left, right, offl, offr, th)
        p = self.params
        ws = self.ws
        self.rmins[0], self.rmaxs[0] = windows[0]
        self.rmins[1], self.rmaxs[1] = windows[1]
        seed = frame_seed(p.seed, frame)
        # known before the frame: they travel in the images' copy
        rc.fill_inputs(ws.h_rwin, ws.h_keys, self.rmins, self.rmaxs, seed, (0, 1))
        ws.pin.h["frame_offs"][:2] = self.offsets
        self._dev_point = None
        t1 = time.perf_counter_ns()
        bgs = self.setup.backgrounds
        mode = p.background_mode
        fg = None
        if gate:
            from throwcli.stages.background import ForegroundGate, check_gate

            # the CPU's own validation and threshold (tau9 = round(9 tau)), applied on the device
            fg = check_gate(ForegroundGate(bgs, self.offsets, config.GATE_TAU, config.GATE_BAND_PX, self.masks),
                            *self.shape)[3:5]
        run_pair_device(self.stack, "resident", self.offsets, self.lows, self.highs, auto, ws,
                        auto_params=self.gate_auto if mode == "gate" and bgs is not None else None,
                        subtract=mode != "gate", gate=fg, gates=gates)
        ransac = p.detector == "ransac"
        counter = config.CUDA_RANSAC_RNG == "counter"
        if ransac:
            # trials queued behind Canny (and the gates) on the device's own counts
            rc.launch_device(self.rws, ws.d_edges, ws.d_points, ws.d_npts, ws.d_rwin, ws.d_keys, 2, p.trials, seed,
                             p.inlier_tol, p.circle_draw, config.CUDA_RANSAC_RNG)
            if counter:
                self.fin.launch(ws.d_points, ws.d_npts, ws.d_rwin, ws.d_keys, self.rws.d_best, ws.pin.d["frame_offs"],
                                ws.pout.d["fits"], ws.pout.d["tri"])
        npts, used, edges = ws.fetch_frame(2)  # one copy back (with the winners), one synchronisation
        counts = np.array(npts[:2], dtype=np.int64)
        points = points_from_edges(edges, counts)
        self._host_edges = edges
        n = (int(counts[0]), int(counts[1]))
        self._last_n = n
        self.points = [points[k, : n[k]] for k in range(2)]
        used_t = ((float(used[0, 0]), float(used[0, 1])), (float(used[1, 0]), float(used[1, 1])))
        t2 = time.perf_counter_ns()
        if ransac and counter:
            from throwcli.stages.ransac import fits_from_out

            # circles and point finished on the device, fetched with the edge maps
            self.fit_out[:] = ws.pout.h["fits"][:2]
            fits = tuple(fits_from_out(self.fit_out))
            if fits[0].ok and fits[1].ok:
                self._dev_point = self._device_point(fits)
        elif ransac:
            from throwcli.stages.ransac import fits_from_out

            best = rc.decode_best(self.rws, 2)
            circ = self.rws.d_circ.copy_to_host(stream=ws.stream)
            ws.stream.synchronize()
            st = rc.statuses(n, self.rmins, self.rmaxs, self.shape)
            rc.finish_all(self.points, n, st, best, np.array(ws.h_keys[:2]), p.refine, self.fit_out,
                          config.CUDA_RANSAC_RNG, circ)
            fits = tuple(fits_from_out(self.fit_out))
        else:
            fits = self._hough(n, windows)
        t3 = time.perf_counter_ns()
        if timings is not None:
            timings["prepare"] = (t1 - t0) / 1e6
            timings["edges"] = (t2 - t1) / 1e6
            timings["circles"] = (t3 - t2) / 1e6
        return fits, used_t

    def _device_point(self, fits):
        """The device's triangulation of this frame's pair, keyed by the full-frame centres it
        used (the host's ``fit.x + offset``, the same double additions)."""
        from throwcli.stages.stereo import StereoPoint

        o = self.offsets
        key = (fits[0].x + o[0, 0], fits[0].y + o[0, 1], fits[1].x + o[1, 0], fits[1].y + o[1, 1])
        t = self.ws.pout.h["tri"]
        world = np.array(t[3:6]) if self.setup.rig.has_world else None
        return key, StereoPoint(X_left=np.array(t[0:3]), X_world=world, residual=float(t[6]))

    def triangulate(self, ul: float, vl: float, ur: float, vr: float):
        """The pair's point: the device's when these are the centres the frame's circles gave
        (it came back in the frame's one copy), else the host's (e.g. an acquired
        candidate pair)."""
        dp = self._dev_point
        if dp is not None and dp[0] == (ul, vl, ur, vr):
            pt = dp[1]  # a caller keeps the arrays: each call gets its own
            return pt._replace(X_left=pt.X_left.copy(), X_world=None if pt.X_world is None else pt.X_world.copy())
        return super().triangulate(ul, vl, ur, vr)

    def check_pair(self, ul, vl, rl, ur, vr, rr, limits, pred, out) -> int:
        """As :meth:`~throwcli.detect.base.FrameImpl.check_pair`; for the frame's own pair on
        the device's point (``base.check_pair_with``: that point, then the CPU's verdict
        kernel), for any other pair the host's fused check."""
        dp = self._dev_point
        if dp is not None and dp[0] == (ul, vl, ur, vr):
            from throwcli.detect.base import check_pair_with

            return check_pair_with(self, ul, vl, rl, ur, vr, rr, limits, pred, out)
        return super().check_pair(ul, vl, rl, ur, vr, rr, limits, pred, out)

    def _hough(self, n, windows):
        from throwcli.stages import hough as hc
        from throwcli.stages import hough_cuda as hg
        from throwcli.stages.circle_draw import draw_code

        p = self.params
        h, w = self.shape
        method = draw_code(p.circle_draw)
        d_e, d_p = self.ws.d_edges, self.ws.d_points
        out = []
        for i in range(2):
            win = hc.integer_radius_window(float(windows[i][0]), float(windows[i][1]), h, w)
            if win is None:
                out.append(CircleFit.failed(CIRCLE_BAD_WINDOW))
                continue
            if n[i] == 0:
                out.append(CircleFit.failed(CIRCLE_NO_EDGES))
                continue
            if n[i] < 3:
                out.append(CircleFit.failed(CIRCLE_TOO_FEW))
                continue
            lo, hi = win
            nr = hi - lo + 1
            self.hws.ensure((h, w), nr, hi)
            hg.vote_device(self.hws, d_e, i, d_p, n[i], lo, hi, p.hough_strategy, method)
            votes, k, y, x = hg.max_device(self.hws, nr, config.CUDA_HOUGH_MAX_SEARCH)
            out.append(hc.finish_fit(votes, k, y, x, lo, self.points[i], p.refine))
        return tuple(out)

    def candidates(self, frame: int, kmax: int):
        """Distinct candidate circles per image from the last frame's RANSAC trials (the
        CPU's ``ransac_candidates`` on the device trials' scores; trials are run here when
        the detector is Hough or the generator is not the counter-based one)."""
        from throwcli.stages import ransac_cuda as rc
        from throwcli.stages.ransac import ransac_candidates

        if self._last_n is None:
            return None
        p = self.params
        n = self._last_n
        ws = self.ws
        seed = frame_seed(p.seed, frame)
        if p.detector != "ransac" or config.CUDA_RANSAC_RNG != "counter":
            if not hasattr(self, "rws"):
                self.rws = rc.CudaRansacWorkspace(self.shape, p.trials, 2, stream=ws.stream, best=self._best)
            rc.launch_device(self.rws, ws.d_edges, ws.d_points, ws.d_npts, ws.d_rwin, ws.d_keys, 2, p.trials, seed, p.inlier_tol,
                             p.circle_draw, "counter")
        scores = self.rws.d_scores.copy_to_host(stream=ws.stream)
        ws.stream.synchronize()
        pts = np.zeros((2, max(1, n[0], n[1]), 2), np.int32)
        for i in range(2):
            pts[i, : n[i]] = self.points[i]
        return ransac_candidates(pts, np.array(n, np.int64), self.rmins, self.rmaxs, seed,
                                 SimpleNamespace(scores=np.ascontiguousarray(scores[:2, : p.trials]).reshape(-1),
                                                 pruned=None),  # the device counts every trial
                                 p.trials, kmax)

    def edge_maps(self) -> tuple[np.ndarray, np.ndarray]:
        """The last frame's edge maps (gated where gated): views of the host copy that came
        back with the frame's results (valid until the next frame)."""
        e = self._host_edges
        if e is None:
            raise RuntimeError("edge_maps() needs a detected frame first")
        return (e[0], e[1])

    def last_edges(self) -> tuple[np.ndarray, np.ndarray]:
        """Copies of the last frame's edge maps (left, right), gated ones where gated."""
        e = self.edge_maps()
        return (e[0].copy(), e[1].copy())
