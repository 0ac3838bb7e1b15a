"""What the per-backend frame detectors share: their read-only set-up, the RANSAC seed per
frame, the buffers every backend fills, and the host triangulation (thesis 3.8 places the
one point per frame on the host, whichever backend found the circles).

An implementation is built by :func:`throwcli.detect.backend.build_frame_impl` from a
:class:`FrameSetup` and never sees the :class:`~throwcli.detect.frame.FrameDetector` that
owns it: everything per flight comes in the set-up, everything per frame (the frame number
included) comes in the call.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from throwcli.camera import StereoCalibration
from throwcli.config import DetectParams
from throwcli.stages.stereo import StereoPoint, StereoRig, method_code, verdict_code


@dataclass(frozen=True)
class FrameSetup:
    """Everything a frame detector needs for one flight, fixed when it is built.

    Attributes
    ----------
    params : DetectParams
        Resolved detection parameters (after the backend's own adjustments).
    rig : StereoRig
        The calibration packed for the triangulation kernels.
    method : str
        Triangulation method, one of :data:`throwcli.config.TRIANGULATION_METHODS`.
    ball_radius : float
        The ball's radius, calibration units (metres).
    sphere_bias : bool
        Correct the sphere-image centre bias before the final triangulation.
    backgrounds : (left, right) full-frame uint8 images, or None
        None when the flight has none or the options turned background use off.
    calibration : StereoCalibration
    shape : (height, width)
        Size of every subimage of the flight; the buffers are made for it.
    """

    params: DetectParams
    rig: StereoRig
    method: str
    ball_radius: float
    sphere_bias: bool
    backgrounds: tuple[np.ndarray, np.ndarray] | None
    calibration: StereoCalibration
    shape: tuple[int, int]


def frame_seed(seed: int, frame: int) -> int:
    """A distinct, reproducible RANSAC stream per frame (independent of thread count).

    Parameters
    ----------
    seed : int
        The run's seed (``DetectParams.seed``).
    frame : int
        The frame number.

    Returns
    -------
    int
        A non-negative 63-bit seed.
    """
    return (int(seed) * 1_000_003 + int(frame)) & 0x7FFFFFFFFFFFFFFF


class FrameImpl:
    """The calls every backend offers, and the buffers they share.

    ``circles(frame, left, right, offl, offr, th, windows, gates, timings)`` finds one circle
    per image and returns ``(fits, used_thresholds)``; ``candidates(frame, kmax)`` offers
    alternative circles per image (None: not offered); ``triangulate`` turns one pair of
    full-frame centres into a :class:`~throwcli.stages.stereo.StereoPoint`; ``check_pair``
    triangulates and judges one pair of circles into a stereo check row and ``best_pair`` picks
    the most consistent of two images' candidates (both in one kernel call here, on top of
    ``triangulate`` for a backend that triangulates its own way); ``last_edges``
    copies the last frame's edge maps (for plots); ``edge_maps`` gives them without a copy
    where the backend can (for the edge support).
    """

    def __init__(self, setup: FrameSetup):
        self.setup = setup
        self.params = setup.params
        self.shape = tuple(setup.shape)
        self.offsets = np.zeros((2, 2), dtype=np.int64)
        self.lows = np.zeros(2)
        self.highs = np.zeros(2)
        self.rmins = np.zeros(2)
        self.rmaxs = np.zeros(2)
        # the kernel's output buffer, reused every call; StereoPoint copies out of it
        self.tri_out = np.empty(7)
        self.method_id = method_code(setup.method)
        self.bias_radius = float(setup.ball_radius) if setup.sphere_bias else 0.0

    def candidates(self, frame: int, kmax: int):
        """Alternative circles per image for stereo-consistent acquisition (None: not offered)."""
        return None

    def edge_maps(self) -> tuple[np.ndarray, np.ndarray]:
        """The last frame's edge maps (left, right) on the host, read-only use (the quality
        columns' edge support). Backends whose maps live on the host return views; the
        default copies through :meth:`last_edges`."""
        return self.last_edges()

    def stage_frame(self, left, right, offl, offr, th) -> tuple[bool, bool]:
        """Copy one frame's images, offsets and fixed thresholds into the stereo buffers
        (``self.stack``, which each backend allocates in its own memory).

        Returns
        -------
        auto : bool
            True when the thresholds are automatic (``th`` is None).
        gate : bool
            True when the foreground gate runs (backgrounds known, mode gate or subtract-gate).
        """
        self.stack[0] = left
        self.stack[1] = right
        self.offsets[0] = offl
        self.offsets[1] = offr
        auto = th is None
        if not auto:
            self.lows[:] = th[0]
            self.highs[:] = th[1]
        gate = self.setup.backgrounds is not None and self.params.background_mode in ("gate", "subtract-gate")
        return auto, gate

    def triangulate(self, ul: float, vl: float, ur: float, vr: float) -> StereoPoint:
        """Triangulate one pair of distorted full-frame pixels with the flight's rig."""
        s = self.setup
        return s.rig.triangulate_one(ul, vl, ur, vr, s.method, s.ball_radius if s.sphere_bias else 0.0, scratch=self.tri_out)

    def check_pair(self, ul: float, vl: float, rl: float, ur: float, vr: float, rr: float,
                   limits: np.ndarray, pred: np.ndarray, out: np.ndarray) -> int:
        """Triangulate one pair of circles (distorted full-frame centres and radii, px) and
        judge it: the stereo check row in ``out`` and its verdict code
        (:func:`throwcli.stages.stereo.stereo_check_kernel`; ``limits`` from
        :func:`~throwcli.stages.stereo.check_limits`, ``pred`` the track's ``X, Y, Z, gap, use``)."""
        s = self.setup
        return s.rig.check_pair(ul, vl, rl, ur, vr, rr, self.method_id, self.bias_radius, s.ball_radius,
                                limits, pred, out)

    def best_pair(self, cands_left: np.ndarray, cands_right: np.ndarray, limits: np.ndarray, pred: np.ndarray,
                  support_weight: float, out: np.ndarray) -> tuple[int, int]:
        """The most consistent pair of candidate circles (rows ``x, y, r, score``, full-frame
        px): its rows ``(i, j)`` (``(-1, -1)``: none) and its check row in ``out`` (:func:`throwcli.stages.stereo.best_pair_kernel`)."""
        s = self.setup
        return s.rig.best_pair(cands_left, cands_right, self.method_id, self.bias_radius, s.ball_radius,
                               limits, pred, support_weight, out)


def check_pair_with(impl: FrameImpl, ul, vl, rl, ur, vr, rr, limits, pred, out) -> int:
    """:meth:`FrameImpl.check_pair` for a backend with its own ``triangulate``: its point,
    then the same verdict kernel as the fused check."""
    s = impl.setup
    p = impl.triangulate(ul, vl, ur, vr)
    out[0:3] = p.X_left
    out[3:6] = p.X_world if p.X_world is not None else np.nan
    out[6] = p.residual
    out[7:] = np.nan
    rig = s.rig
    return int(verdict_code(out, out[6], rl, rr, rig.K1, rig.K2, rig.R, rig.T, s.ball_radius, limits, pred))
