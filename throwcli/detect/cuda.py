"""The CUDA frame detector behind :class:`throwcli.detect.frame.FrameDetector` (``--backend cuda``).

Built by :func:`throwcli.detect.backend.build_frame_impl`, which imports this module only
when the backend is cuda (so numba-cuda is never imported without a GPU). Same calls and
results as :class:`throwcli.detect.cpu.CpuImpl`: ``circles`` runs background subtraction and Canny for both images in one launch per kernel, then RANSAC
(both images in one launch, one block each) or Hough on the device; the small results
come back through page-locked buffers and the least-squares refinement runs on the host
with the CPU code. ``triangulate`` is the shared host one of
:class:`~throwcli.detect.base.FrameImpl` (one point per frame: thesis 3.8 places
triangulation on the host). The full-frame backgrounds are uploaded once per flight.
"""

from __future__ import annotations

import time
from types import SimpleNamespace

import numpy as np

from throwcli import config
from throwcli.detect.base import FrameImpl, FrameSetup, frame_seed
from throwcli.types import CIRCLE_BAD_WINDOW, CIRCLE_NO_EDGES, CIRCLE_TOO_FEW, CircleFit


class CudaImpl(FrameImpl):
    """numba-cuda stages for one flight; buffers sized for subimages of ``shape``."""

    def __init__(self, setup: FrameSetup):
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
        self.fit_out = np.zeros((2, 5), dtype=np.float64)
        self.points = [np.zeros((0, 2), np.int32), np.zeros((0, 2), np.int32)]
        p = self.params
        if p.detector == "ransac":
            from throwcli.stages.ransac_cuda import CudaRansacWorkspace

            self.rws = CudaRansacWorkspace((h, w), p.trials, 2, stream=self.ws.stream)
        else:
            from throwcli.stages.hough_cuda import CudaHoughWorkspace

            self.hws = CudaHoughWorkspace((h, w), 11, None, stream=self.ws.stream)

    def circles(self, frame: int, left, right, offl, offr, th, windows, gates, timings):
        """One circle per image of frame ``frame`` (see :class:`~throwcli.detect.base.FrameImpl`)."""
        from throwcli.stages.canny_cuda import run_pair_device

        t0 = time.perf_counter_ns()
        auto, gate = self.stage_frame(left, right, offl, offr, th)
        t1 = time.perf_counter_ns()
        bgs = self.setup.backgrounds
        mode = self.params.background_mode
        run_pair_device(self.stack, "resident", self.offsets, self.lows, self.highs, auto, self.ws,
                        auto_params=self.gate_auto if mode == "gate" and bgs is not None else None,
                        subtract=mode != "gate")
        npts, used = self.ws.fetch_counts()
        self._host_edges = None
        if gate or gates is not None:
            self._gate_on_host(bgs, gate, gates, npts)
        n = (int(npts[0]), int(npts[1]))
        self._last_n = n
        used_t = ((float(used[0, 0]), float(used[0, 1])), (float(used[1, 0]), float(used[1, 1])))
        t2 = time.perf_counter_ns()
        fits = self._fit(frame, n, windows)
        t3 = time.perf_counter_ns()
        if timings is not None:
            timings["prepare"] = (t1 - t0) / 1e6
            timings["edges"] = (t2 - t1) / 1e6
            timings["circles"] = (t3 - t2) / 1e6
        return fits, used_t

    def _gate_on_host(self, bgs, gate, gates, npts):
        """The CPU's edge gates (background-change boundary, predicted annulus) applied to
        the device results on the host with the CPU code, then the gated edges go back."""
        ws = self.ws
        edges = ws.fetch_edges(2)
        nmax = max(1, int(npts[:2].max()))
        points = np.zeros((2, nmax, 2), np.int32)
        for k in range(2):
            points[k, : int(npts[k])] = ws.fetch_points(k, int(npts[k]))
        counts = np.array(npts[:2], dtype=np.int64)
        if gate:
            from throwcli.stages.background import gate_edges_pair

            gate_edges_pair(self.stack, bgs, self.offsets, edges, points, counts, config.GATE_TAU,
                            config.GATE_BAND_PX, self.masks)
        if gates is not None:
            from throwcli.stages.roi import annulus_gate_pair

            annulus_gate_pair(points, counts, edges, gates)
        ws.replace_results(edges, points, counts)
        npts[:2] = counts
        self._host_edges = edges

    def _fit(self, frame, n, windows):
        p = self.params
        ws = self.ws
        if p.detector == "ransac":
            from throwcli.stages import ransac_cuda as rc
            from throwcli.stages.ransac import fits_from_out

            self.rmins[0], self.rmaxs[0] = windows[0]
            self.rmins[1], self.rmaxs[1] = windows[1]
            rng = config.CUDA_RANSAC_RNG
            seed = frame_seed(p.seed, frame)
            st, _ = rc.launch_device(
                self.rws, ws.d_edges, ws.d_points, n, self.rmins, self.rmaxs, p.trials, seed, p.inlier_tol,
                p.circle_draw, (0, 1), ws.d_npts, rng,
            )
            # queued behind the trials on the same stream: the points for the refinement
            self.points = [ws.fetch_points(i, n[i]) for i in range(2)]
            best = rc.fetch_best(self.rws, 2)
            circ = self.rws.d_circ.copy_to_host() if rng != "counter" else None
            keys = np.array(self.rws.h_keys[:2])
            for i in range(2):
                score, t = best[i]
                rc.finish(self.points[i], n[i], int(st[i]), score, t, keys[i], p.refine, self.fit_out[i], rng,
                          None if circ is None else tuple(circ[i]))
            return tuple(fits_from_out(self.fit_out))
        from throwcli.stages import hough as hc
        from throwcli.stages import hough_cuda as hg
        from throwcli.stages.circle_draw import draw_code

        h, w = self.shape
        method = draw_code(p.circle_draw)
        self.points = [ws.fetch_points(i, n[i]) for i in range(2)]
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
            hg.vote_device(self.hws, ws.d_edges, i, ws.d_points, n[i], lo, hi, p.hough_strategy, method)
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
                self.rws = rc.CudaRansacWorkspace(self.shape, p.trials, 2, stream=ws.stream)
            rc.launch_device(self.rws, ws.d_edges, ws.d_points, n, self.rmins, self.rmaxs, p.trials, seed,
                             p.inlier_tol, p.circle_draw, (0, 1), ws.d_npts, "counter")
            rc.fetch_best(self.rws, 2)
        scores = self.rws.d_scores.copy_to_host()[:2, : p.trials]
        pts = np.zeros((2, max(1, n[0], n[1]), 2), np.int32)
        for i in range(2):
            pts[i, : n[i]] = self.points[i]
        return ransac_candidates(pts, np.array(n, np.int64), self.rmins, self.rmaxs, seed,
                                 SimpleNamespace(scores=np.ascontiguousarray(scores).reshape(-1)), p.trials, kmax)

    def last_edges(self) -> tuple[np.ndarray, np.ndarray]:
        """Copies of the last frame's edge maps (left, right), gated ones where gated."""
        e = self._host_edges if self._host_edges is not None else self.ws.fetch_edges(2)
        return (e[0].copy(), e[1].copy())
