"""One stereo frame at a time (thesis 3.3-3.8): the radius window and the track gate from
the ball's predicted position, circle detection in both images by the backend, then
triangulation, the stereo-consistency verdict and the track.

:class:`FrameDetector` keeps the per-flight state (the backend's buffers, built once at the
first frame's size; the track of recent 3D positions); the per-frame path allocates nothing
large. :func:`throwcli.detect.flight.detect_flight` runs it over a whole flight.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from enum import IntEnum
from typing import NamedTuple

import numpy as np

from throwcli import config
from throwcli.config import DetectParams
from throwcli.detect.backend import backend_params, build_frame_impl, check_backend
from throwcli.detect.base import FrameSetup
from throwcli.detect.params import check_params
from throwcli.detect.quality import FrameQuality, support_pair
from throwcli.io.flight import Flight, FrameProblem
from throwcli.stages.arcfit import ARC_OUT, arc_centre_kernel
from throwcli.stages.roi import track_predict, views_kernel
from throwcli.stages.stereo import (
    CHECK_CONSISTENT,
    CHECK_NONE,
    CHECK_OUT,
    StereoPoint,
    StereoRig,
    check_limits,
)
from throwcli.types import CircleFit

#: The triangulation method of the detector (DLT: the estimator with an OpenCV reference).
TRIANGULATION_METHOD = "dlt"

#: A frame whose position is written but whose evidence is too weak to trust: a circle with
#: little edge support, or a pair the stereo check did not confirm (``--stereo-check prefer``,
#: the default with a background). ``predict`` uses only ``ok`` rows.
STATUS_LOW_CONFIDENCE = "low_confidence"


class Verdict(IntEnum):
    """How a triangulated pair agrees with the stereo geometry, the ball's size and the track."""

    CONSISTENT = 0  # small residual, both radii as the depth says, near the track's prediction
    OFF_TRACK = 1  # geometry and size agree, but the position is far from the prediction
    INCONSISTENT = 2  # the residual or a radius disagrees

    @property
    def word(self) -> str:
        """The verdict's word in tracks.csv (:data:`throwcli.detect.quality.VERDICT_WORDS`)."""
        return self.name.lower()


class FramePlan(NamedTuple):
    """What one frame is searched with (:meth:`FrameDetector.plan`)."""

    frame: int
    entry: object  # the flight's offsets entry of the frame
    #: which background (recorded | estimated | none)
    source: str
    #: the stereo check mode (reject | prefer | off)
    check: str
    #: perf_counter_ns at the start of the frame's bookkeeping
    t0: int
    windows: tuple
    gates: np.ndarray | None
    thresholds: tuple[float, float] | None
    #: the frame's implementation (backend, with or without background, shape)
    impl: object


class ExpectedView(NamedTuple):
    """Where the ball should appear in one image (full-frame px)."""

    u: float
    v: float
    r: float
    #: how far (px) the centre may be from (u, v)
    uncertainty: float
    #: half-width of the radius window as a fraction of r
    radius_fraction: float


@dataclass
class FrameResult:
    """One frame's outcome. Pixel values are full-frame; positions world (or left-camera) metres."""

    frame: int
    t: float
    status: str
    message: str | None = None
    left: CircleFit | None = None
    right: CircleFit | None = None
    uv_left: tuple[float, float] | None = None
    uv_right: tuple[float, float] | None = None
    X_left: np.ndarray | None = None
    X_world: np.ndarray | None = None
    residual: float = float("nan")
    thresholds: tuple[tuple[float, float], tuple[float, float]] | None = None
    windows: tuple[tuple[float, float], tuple[float, float]] | None = None
    timings_ms: dict[str, float] = field(default_factory=dict)
    #: the input problem behind an input status (None for detection outcomes)
    problem: FrameProblem | None = None
    #: the evidence behind the position (None: no pair triangulated)
    quality: FrameQuality | None = None
    #: the stereo check's verdict on the reported pair (None: no pair triangulated)
    verdict: Verdict | None = None
    #: which background the frame was detected with (recorded | estimated | none; None: not detected)
    background: str | None = None

    @property
    def ok(self) -> bool:
        return self.status == "ok"


def _weak_side(q: FrameQuality, fits, side: int) -> bool:
    """Whether one camera's circle (expected radius at most
    :data:`~throwcli.config.ARC_REFIT_MAX_RADIUS_PX`) is weak enough to refit at the depth's
    radius: part of its rim unconfirmed (:data:`~throwcli.config.ARC_REFIT_SUPPORT`) or its radius off the
    depth's by more than :data:`~throwcli.config.ARC_REFIT_RADIUS_TOL` of it plus
    :data:`~throwcli.config.ARC_REFIT_RADIUS_PX`."""
    r_exp = q.expected_r[side]
    if not r_exp <= config.ARC_REFIT_MAX_RADIUS_PX:
        return False  # a large ball's outline is an ellipse to a px or more: its free fit is better
    return not (q.support[side] >= config.ARC_REFIT_SUPPORT) or not (
        abs(fits[side].r - r_exp) <= config.ARC_REFIT_RADIUS_TOL * r_exp + config.ARC_REFIT_RADIUS_PX)


def _needs_refit(q: FrameQuality, fits) -> bool:
    return _weak_side(q, fits, 0) or _weak_side(q, fits, 1)


def _profile_lookup(profile, frame: int) -> tuple[float, float] | None:
    # the (a, b) of the profile entry (first, last, a, b) that covers frame, or None
    for first, last, a, b in profile:
        if first <= frame <= last:
            return a, b
    return None


class FrameDetector:
    """Detect the ball in stereo frames of one flight, reusing buffers between frames.

    Parameters
    ----------
    flight : Flight
    params : DetectParams
        Resolved (:func:`throwcli.detect.flight.resolve_params`).
    backend : {"cpu", "opencv", "cuda"}
        A resolved backend (:func:`throwcli.backends.resolve_backend`).
    estimate : (BackgroundEstimate, BackgroundEstimate), optional
        Backgrounds estimated from the recording (:mod:`throwcli.stages.bgmodel`), used when
        the flight has no background images (and ``params.background``): a frame whose
        crops they cover is detected with them, any other without background.

    Raises
    ------
    ParameterError
        For a parameter out of its range or vocabulary, or an unknown backend.
    """

    def __init__(self, flight: Flight, params: DetectParams, backend: str, estimate=None):
        check_params(params)
        self.flight = flight
        self.backend = check_backend(backend)
        self.params = params = backend_params(backend, params)
        self.rig = StereoRig(flight.calibration)
        self.ball_radius = flight.settings.ball_radius_m
        self.estimate = None
        if params.background and flight.has_background:
            self.background_source = "recorded"
            self.backgrounds = flight.backgrounds()
        elif params.background and estimate is not None:
            self.background_source = "estimated"
            self.estimate = tuple(estimate)
            self.backgrounds = (estimate[0].image, estimate[1].image)
        else:
            self.background_source = "none"
            self.backgrounds = None
        # with the background the gated edges are reliable, so an unconfirmed pair is still
        # the best answer; without it clutter makes unconfirmed pairs mostly wrong
        self.check_mode = self._check_mode(self.backgrounds is not None)
        self._impls = {}  # (with background, shape) -> implementation, built at first use
        self._impl = None  # the last frame's
        # the per-frame bookkeeping's arrays, made once per flight: the stereo check's rows
        # (the first pair, the acquired one), the track's prediction, the expected views
        self._limits = check_limits(config.STEREO_MAX_RESIDUAL_PX, config.STEREO_RADIUS_TOL,
                                    config.STEREO_RADIUS_PAD_PX, config.TRACK_MAX_JUMP_M)
        self._check_out = np.empty(CHECK_OUT)
        self._acq_out = np.empty(CHECK_OUT)
        self._pred_arr = np.zeros(5)
        self._views_out = np.empty((2, 4))
        self._refit_out = np.empty(CHECK_OUT)
        self._arc_out = np.empty(ARC_OUT)
        self._track_f = np.empty(max(16, len(flight.frames)), np.int64)
        self._track_X = np.empty((self._track_f.size, 3))
        #: frame -> (du, dv): the right centre's motion from the right camera's exposure to
        #: the left camera's (unsynchronised cameras, :meth:`set_right_shifts`); empty: none
        self.right_shifts: dict[int, tuple[float, float]] = {}
        self._last_source = self.background_source  # the last planned frame's background
        self.reset()

    def _check_mode(self, with_background: bool) -> str:
        p = self.params.stereo_check
        return p if p != "auto" else ("prefer" if with_background else "reject")

    def frame_background(self, frame: int, shape) -> str:
        """Which background frame ``frame`` (subimages of ``shape``) is detected with:
        ``recorded``, ``estimated`` (both crops covered by the estimate,
        :meth:`~throwcli.stages.bgmodel.BackgroundEstimate.covers`) or ``none``."""
        if self.background_source != "estimated":
            return self.background_source
        e = self.flight.entries[frame]
        ok = all(est.covers(off, shape) for est, off in zip(self.estimate, (e.left_offset, e.right_offset)))
        return "estimated" if ok else "none"

    def reset(self) -> None:
        """Forget the track (history, prediction, off-track count): the next frame starts a
        new one, as at the start of a flight. The backend's buffers are kept."""
        self.history: list[tuple[int, np.ndarray]] = []  # (frame, X_left) of good frames
        self._n_track = 0  # history's entries mirrored in _track_f / _track_X for the kernels
        self._pred = None  # this frame's track prediction (X_left, gap, points) or None
        self._off_track = 0  # consecutive frames whose consistent pair left the track
        self._guide = None  # (frame, X_left): a trusted prediction for one frame (detect_at)
        self._plain = False  # detect_at without the background

    def _track_add(self, frame: int, X: np.ndarray) -> None:
        """Append a good position to the history and to its kernel mirror."""
        self.history.append((frame, X))
        n = self._n_track
        if n == self._track_f.size:
            self._track_f = np.concatenate([self._track_f, np.empty_like(self._track_f)])
            self._track_X = np.concatenate([self._track_X, np.empty_like(self._track_X)])
        self._track_f[n] = frame
        self._track_X[n] = X
        self._n_track = n + 1

    def _track_clear(self) -> None:
        self.history.clear()
        self._n_track = 0

    def last_edges(self) -> tuple[np.ndarray, np.ndarray]:
        """Copies of the edge maps (left, right subimage) of the last detected frame."""
        if self._impl is None:
            raise RuntimeError("last_edges() needs a detected frame first")
        return self._impl.last_edges()

    def _setup(self, shape: tuple[int, int], with_background: bool = True) -> FrameSetup:
        return FrameSetup(
            params=self.params, rig=self.rig, method=TRIANGULATION_METHOD, ball_radius=self.ball_radius,
            sphere_bias=self.params.sphere_bias, backgrounds=self.backgrounds if with_background else None,
            calibration=self.flight.calibration, shape=tuple(shape),
        )

    def _impl_for(self, with_background: bool, shape):
        key = (bool(with_background and self.backgrounds is not None), tuple(shape))
        impl = self._impls.get(key)
        if impl is None:
            impl = self._impls[key] = build_frame_impl(self.backend, self._setup(shape, key[0]))
        return impl

    # radius window and track gate (thesis 3.6: a window around the expected radius) ------
    def expected_views(self, frame: int, offsets, shape, with_background: bool = False) -> tuple[ExpectedView, ExpectedView] | None:
        """Where the ball should appear in the left and right image, or None.

        From the track when recent good frames exist. Otherwise, with a background, None:
        the whole subimage is searched (the foreground gate keeps only the edges of what
        differs from the background, so the crop's centre adds nothing but its error).
        Without a background, from the cropping unit, which centres each subimage roughly on
        the ball (thesis 3.1): triangulating the two subimage centres gives a rough 3D
        position, hence a radius window and a wide gate (:data:`~throwcli.config.CROP_PRIOR_PX`;
        a whole-crop search in clutter finds the ball in too few frames, see docs/circles.md).

        Parameters
        ----------
        frame : int
        offsets : ((x, y), (x, y))
            The left and right subimage's offset in the full frame.
        shape : (height, width)
            The subimages' size.
        with_background : bool
            Whether the frame is detected with a background (recorded or estimated).

        Returns
        -------
        (ExpectedView, ExpectedView) or None
            None without a track and without a usable crop prior.
        """
        pred = self._predict_left(frame)
        self._pred = pred
        calib = self.flight.calibration
        if pred is not None:
            X, gap, _ = pred
            unc = -1.0
            frac = config.RADIUS_WINDOW_FRACTION
        elif config.CROP_PRIOR_PX > 0 and not with_background:
            h, w = shape
            W, H = calib.image_size
            for x0, y0 in offsets:
                if x0 <= 0 or y0 <= 0 or x0 + w >= W or y0 + h >= H:
                    return None  # a crop clamped at the frame's edge is not centred on the ball
            cu = np.array([[offsets[0][0] + (w - 1) / 2, offsets[0][1] + (h - 1) / 2]])
            cv = np.array([[offsets[1][0] + (w - 1) / 2, offsets[1][1] + (h - 1) / 2]])
            X = self.rig.triangulate_one(cu[0, 0], cu[0, 1], cv[0, 0], cv[0, 1]).X_left
            if not np.all(np.isfinite(X)):
                return None
            unc = float(config.CROP_PRIOR_PX)
            frac = config.CROP_RADIUS_FRACTION
            gap = 1
        else:
            return None
        rig = self.rig
        o = self._views_out
        if not views_kernel(float(X[0]), float(X[1]), float(X[2]), rig.K1, rig.d1, rig.t1, rig.K2, rig.d2, rig.t2,
                            rig.R, rig.T, float(self.ball_radius), unc, int(gap), float(config.GATE_CENTRE_PX),
                            float(config.GATE_CENTRE_FRACTION), float(config.GATE_GAP_PX), o):
            return None
        frac = float(frac)
        # the right image shows the ball at its own exposure time (no shift: synchronised)
        du, dv = self._shift(frame)
        return (ExpectedView(float(o[0, 0]), float(o[0, 1]), float(o[0, 2]), float(o[0, 3]), frac),
                ExpectedView(float(o[1, 0]) - du, float(o[1, 1]) - dv, float(o[1, 2]), float(o[1, 3]), frac))

    def radius_windows(self, frame: int, views=None) -> tuple[tuple[float, float], tuple[float, float]]:
        """The (rmin, rmax) radius window per image, px.

        Parameters
        ----------
        frame : int
        views : (ExpectedView, ExpectedView), optional
            From :meth:`expected_views`.

        Returns
        -------
        ((rmin, rmax), (rmin, rmax))
            The fixed window or the radius profile's when the parameters give one, else a
            window around each view's expected radius (the initial window without views).
        """
        p = self.params
        if p.radius_range is not None:
            return (p.radius_range, p.radius_range)
        if p.radius_profile:
            w = _profile_lookup(p.radius_profile, frame)
            if w is not None:
                return (w, w)
        if views is None:
            return (config.RADIUS_INITIAL, config.RADIUS_INITIAL)
        out = []
        for view in views:
            half = view.radius_fraction * view.r + config.RADIUS_WINDOW_PAD_PX
            out.append((max(2.0, view.r - half), view.r + half))
        return (out[0], out[1])

    def gates(self, views, windows, offsets) -> np.ndarray | None:
        """Annulus per image (subimage px) where the ball's edge points can lie.

        Parameters
        ----------
        views : (ExpectedView, ExpectedView) or None
        windows : ((rmin, rmax), (rmin, rmax))
        offsets : ((x, y), (x, y))

        Returns
        -------
        (2, 4) float64 or None
            ``(u, v, inner radius, outer radius)`` per image; None without views or with
            the track gate off.
        """
        if views is None or not self.params.track_gate:
            return None
        g = np.zeros((2, 4))
        for i, (view, (rmin, rmax), off) in enumerate(zip(views, windows, offsets)):
            unc = view.uncertainty
            g[i] = (view.u - off[0], view.v - off[1], max(0.0, rmin - unc), rmax + unc)
        return g

    def _predict_left(self, frame: int):
        """Where the ball should be: quadratic (or linear) extrapolation of recent positions.

        Returns (X_left, frames since the last good one, positions used) or None without
        recent history. The history may run backwards in time (:meth:`seed_track`, the
        backward pass of :func:`~throwcli.detect.flight.detect_flight`): gaps are distances.
        """
        if self._guide is not None and self._guide[0] == frame:
            return self._guide[1].copy(), 1, int(config.PREDICT_POINTS)
        X = np.empty(3)
        gap, used = track_predict(self._track_f, self._track_X, self._n_track, int(frame),
                                  int(config.PREDICT_POINTS), int(config.GATE_MAX_GAP), X)
        if used == 0:
            return None
        return X, int(gap), int(used)

    def set_right_shifts(self, shifts: dict[int, tuple[float, float]]) -> None:
        """Compare the cameras at the left camera's exposure times (unsynchronised stereo).

        With a clock offset the right image of a frame shows the ball where it was at another
        time than the left image: the pair misses the epipolar line by the ball's motion in
        between, and the track (left-camera times) predicts the right view off the ball. With
        ``shifts`` each right centre is moved by its frame's shift before the stereo check,
        the candidate search and the quality, and the right expected view is moved back by
        it; the reported ``uv_right`` stays the measured centre (the sync module
        interpolates the right track itself, :func:`throwcli.detect.sync.synchronise`).

        Parameters
        ----------
        shifts : dict
            frame -> ``(du, dv)`` px: the right track at the left frame's time minus the right
            track at the right frame's own time (:func:`throwcli.detect.sync.right_shifts`).
        """
        self.right_shifts = {int(k): (float(v[0]), float(v[1])) for k, v in shifts.items()}

    def _shift(self, frame: int) -> tuple[float, float]:
        return self.right_shifts.get(frame, (0.0, 0.0)) if self.right_shifts else (0.0, 0.0)

    def has_track(self, frame: int) -> bool:
        """Whether the track predicts frame ``frame`` (recent good frames on either side)."""
        return self._predict_left(frame) is not None

    def seed_track(self, frame: int, X_left: np.ndarray) -> None:
        """Add a trusted position (left camera frame) to the track, as a good frame would."""
        self._off_track = 0
        self._track_add(int(frame), np.asarray(X_left, dtype=np.float64))

    def thresholds(self, frame: int) -> tuple[float, float] | None:
        """Fixed or light-profile thresholds; None means automatic per image."""
        p = self.params
        if self._plain and p.threshold_mode == "auto" and config.GUIDED_CANNY is not None:
            return config.GUIDED_CANNY
        if p.threshold_mode == "fixed":
            return (p.low, p.high)
        if p.threshold_mode == "profile":
            th = _profile_lookup(p.light_profile, frame)
            return th  # frames outside the profile fall back to automatic thresholds
        return None

    def detect(self, frame: int, left: np.ndarray, right: np.ndarray, timings: dict[str, float] | None = None) -> FrameResult:
        """Detect and localise the ball in one stereo frame (images already loaded).

        Parameters
        ----------
        frame : int
            The frame number (an entry of the flight's offsets).
        left, right : (h, w) uint8
            The frame's subimages.
        timings : dict, optional
            Filled with per-stage milliseconds.

        Returns
        -------
        FrameResult
        """
        plan = self.plan(frame, left.shape)
        e = plan.entry
        fits, used_th = self._impl.circles(frame, left, right, e.left_offset, e.right_offset, plan.thresholds,
                                           plan.windows, plan.gates, timings)
        return self.finish(plan, fits, used_th, timings)

    def detect_at(self, frame: int, left: np.ndarray, right: np.ndarray, X_left: np.ndarray,
                  background: bool = True) -> FrameResult:
        """:meth:`detect` with the track's prediction replaced by ``X_left`` (left camera
        frame): its radius window, gate and track test come from that position, as from a
        track one frame old (:mod:`throwcli.detect.consistency`).

        ``background=False`` detects the frame without its background even where one exists:
        a ball in front of something as bright as itself leaves no foreground, while its
        edges are there (the track gate, narrow around a trusted position, does the
        foreground's work of keeping clutter out)."""
        self._guide = (int(frame), np.asarray(X_left, dtype=np.float64))
        self._plain = not background
        try:
            return self.detect(frame, left, right)
        finally:
            self._guide = None
            self._plain = False

    def plan(self, frame: int, shape) -> FramePlan:
        """What frame ``frame`` (subimages of ``shape``) is searched with: the first half of
        :meth:`detect`, before the circles (a caller that finds the circles of many frames in
        one kernel call, :mod:`throwcli.detect.batch`, runs :meth:`finish` after it).

        Selects the frame's implementation (``self._impl``) and predicts the track.
        """
        e = self.flight.entries[frame]
        source = "none" if self._plain else self.frame_background(frame, shape)
        with_bg = source != "none"
        self._last_source = source
        self._impl = self._impl_for(with_bg, shape)
        t0 = time.perf_counter_ns()
        offsets = (e.left_offset, e.right_offset)
        views = self.expected_views(frame, offsets, shape, with_bg)
        windows = self.radius_windows(frame, views)
        gates = self.gates(views, windows, offsets)
        return FramePlan(frame, e, source, self._check_mode(with_bg), t0, windows, gates, self.thresholds(frame),
                         self._impl)

    def finish(self, plan: FramePlan, fits, used_th, timings: dict[str, float] | None = None,
               impl=None) -> FrameResult:
        """The second half of :meth:`detect`: the stereo check of the circles ``fits`` found
        as ``plan`` says (with thresholds ``used_th``), candidates searched if needed, the
        track updated.

        ``impl`` holds the frame's edge maps and candidates (default: the plan's
        implementation, which found the circles); it becomes the detector's last one."""
        if impl is not None:
            self._impl = impl
        frame, e, check, t0 = plan.frame, plan.entry, plan.check, plan.t0
        res = FrameResult(frame=frame, t=frame / self.flight.fps, status="ok", windows=plan.windows,
                          background=plan.source)
        res.left, res.right = fits
        res.thresholds = used_th
        t1 = time.perf_counter_ns()
        pred = self._pred_row()
        out = self._check_out
        code = self._check(fits, e, pred, out, frame) if fits[0].ok and fits[1].ok else CHECK_NONE
        if check != "off" and code != CHECK_CONSISTENT:
            # inconsistent or missing: search the detectors' other candidates for a pair
            # that the stereo geometry and the ball's known size agree on
            alt = self._acquire(frame, e, pred, self._acq_out)
            if alt is not None:
                fits = alt
                res.left, res.right = fits
                out = self._acq_out
                code = CHECK_CONSISTENT
        if timings is not None:
            timings["triangulate"] = (time.perf_counter_ns() - t1) / 1e6
        bad = [(side, f) for side, f in (("left", fits[0]), ("right", fits[1])) if not f.ok]
        if bad:
            side, f = bad[0]
            res.status = f"{side}_{f.status}"
            self._record_timing(timings, "total", t0)
            return res
        res.uv_left = (fits[0].x + e.left_offset[0], fits[0].y + e.left_offset[1])
        res.uv_right = (fits[1].x + e.right_offset[0], fits[1].y + e.right_offset[1])
        if code == CHECK_NONE:
            res.status = "triangulation_failed"
            self._record_timing(timings, "total", t0)
            return res
        verdict = Verdict(code)
        res.residual = float(out[6])
        res.verdict = verdict
        du, dv = self._shift(frame)
        res.quality = self._quality_from(fits, (res.uv_left, (res.uv_right[0] + du, res.uv_right[1] + dv)), out)
        if check != "off" and config.ARC_REFIT and _needs_refit(res.quality, fits):
            alt = self._refit(fits, e, pred, frame, res.quality, out, code)
            if alt is not None:
                fits, out, code, res.quality = alt
                res.left, res.right = fits
                res.uv_left = (fits[0].x + e.left_offset[0], fits[0].y + e.left_offset[1])
                res.uv_right = (fits[1].x + e.right_offset[0], fits[1].y + e.right_offset[1])
                res.residual = float(out[6])
                verdict = res.verdict = Verdict(code)
        if check != "off" and verdict == Verdict.OFF_TRACK:
            # geometry agrees but the track does not: after a few such frames the track,
            # not the detection, is what is wrong, so start it again from here
            self._off_track += 1
            if self._off_track >= config.TRACK_RESET_FRAMES:
                self._track_clear()
                verdict = Verdict.CONSISTENT
            elif check == "reject":
                res.status = "off_track"
                self._record_timing(timings, "total", t0)
                return res
        if check == "reject" and verdict != Verdict.CONSISTENT:
            res.status = "stereo_mismatch"
            self._record_timing(timings, "total", t0)
            return res
        # the result's arrays are its own (copied out of the check's row)
        res.X_left = out[0:3].copy()
        res.X_world = out[3:6].copy() if self.rig.has_world else res.X_left.copy()
        weak = res.quality.weak() if check != "off" else None
        if check != "off" and (verdict != Verdict.CONSISTENT or weak is not None):
            # the position is written, but the evidence does not earn "ok" (and such a
            # frame never steers the track)
            res.status = STATUS_LOW_CONFIDENCE
            res.message = weak or f"stereo check: {verdict.word}"
        elif check == "off" or verdict == Verdict.CONSISTENT:
            self._off_track = 0
            self._track_add(frame, res.X_left)
        self._record_timing(timings, "total", t0)
        return res

    def _refit(self, fits, e, pred: np.ndarray, frame: int, quality: FrameQuality, out: np.ndarray, code: int):
        """The pair with each weak circle refitted at the radius the depth says, or None when
        that is not better.

        A partly hidden rim gives a free fit that is too small and off-centre; the stereo
        geometry and the ball's size fix its radius at ``f R / Z``, so the centre is fitted
        to the visible arc alone (:meth:`_arc_pair`). The refit replaces the pair only when
        it is stereo-consistent with support and its residual is no worse than the free
        pair's (when that one was consistent).
        """
        sides = (_weak_side(quality, fits, 0), _weak_side(quality, fits, 1))
        bands = tuple(abs(f.r - r) + config.ARC_BAND_PX for f, r in zip(fits, quality.expected_r))
        got = self._arc_pair(fits, quality.expected_r, sides, bands, e, pred, frame)
        if got is None:
            return None
        if code == CHECK_CONSISTENT and got[1][6] > out[6] + config.ARC_RESIDUAL_SLACK_PX:
            return None
        return got

    def _arc_pair(self, guess, radii, sides, bands, e, pred: np.ndarray, frame: int):
        """Fixed-radius fits (:func:`throwcli.stages.arcfit.arc_centre`) of the circles of
        ``sides`` from ``guess`` at ``radii``, on the last frame's edge maps, then the pair
        triangulated; a second round at the radii its depth says.

        Returns ``(fits, check row, verdict code, quality)`` for a stereo-consistent pair
        whose every refitted arc pins its centre (:data:`~throwcli.config.ARC_MIN_CONDITIONING`)
        and whose circles reach :data:`~throwcli.config.QUALITY_MIN_SUPPORT`; else None.
        """
        edges = self._impl.edge_maps()
        cur = list(guess)
        row = self._refit_out
        c = CHECK_NONE
        q = None
        for rnd in range(2):
            new = []
            for side in (0, 1):
                f = cur[side]
                r_exp = radii[side] if rnd == 0 else q.expected_r[side]
                if not sides[side]:
                    new.append(f)
                    continue
                if not (math.isfinite(r_exp) and r_exp > 2.0 and math.isfinite(f.x) and math.isfinite(f.y)):
                    return None
                band0 = bands[side] if rnd == 0 else config.ARC_BAND_PX
                got = arc_centre_kernel(edges[side], float(f.x), float(f.y), float(r_exp), float(band0),
                                        float(config.ARC_MIN_BAND_PX), int(config.ARC_ITERS), self._arc_out)
                if not got or self._arc_out[4] < config.ARC_MIN_CONDITIONING:
                    return None
                new.append(CircleFit(float(self._arc_out[0]), float(self._arc_out[1]), float(r_exp), f.score))
            cur = new
            c = self._check(cur, e, pred, row, frame)
            if c == CHECK_NONE:
                return None
            du, dv = self._shift(frame)
            uv = ((cur[0].x + e.left_offset[0], cur[0].y + e.left_offset[1]),
                  (cur[1].x + e.right_offset[0] + du, cur[1].y + e.right_offset[1] + dv))
            q = self._quality_from(cur, uv, row)
        if c != CHECK_CONSISTENT or not min(q.support) >= config.QUALITY_MIN_SUPPORT:
            return None
        return (cur[0], cur[1]), row.copy(), c, q

    def fit_at(self, frame: int, X_left: np.ndarray) -> FrameResult | None:
        """The ball fitted where a trusted position says it is, on the edge maps of frame
        ``frame`` (the last one :meth:`detect` saw), or None.

        Both circles are fitted at the radius and around the centre that ``X_left`` (left
        camera frame, e.g. the flight's trajectory at this frame's time,
        :mod:`throwcli.detect.consistency`) projects to (:meth:`_arc_pair`); the pair must be
        stereo-consistent with support. The result's status is ``ok``; the caller judges
        its distance from ``X_left``.
        """
        e = self.flight.entries[frame]
        rig = self.rig
        o = self._views_out
        X = np.asarray(X_left, dtype=np.float64)
        if not views_kernel(float(X[0]), float(X[1]), float(X[2]), rig.K1, rig.d1, rig.t1, rig.K2, rig.d2, rig.t2,
                            rig.R, rig.T, float(self.ball_radius), -1.0, 1, float(config.GATE_CENTRE_PX),
                            float(config.GATE_CENTRE_FRACTION), float(config.GATE_GAP_PX), o):
            return None
        du, dv = self._shift(frame)
        guess = (CircleFit(float(o[0, 0]) - e.left_offset[0], float(o[0, 1]) - e.left_offset[1], float(o[0, 2]), 0.0),
                 CircleFit(float(o[1, 0]) - du - e.right_offset[0], float(o[1, 1]) - dv - e.right_offset[1],
                           float(o[1, 2]), 0.0))
        pred = self._pred_arr
        pred[4] = 0.0  # the caller tests the position against its trajectory
        bands = (float(config.ARC_GUIDED_BAND_PX),) * 2
        got = self._arc_pair(guess, (guess[0].r, guess[1].r), (True, True), bands, e, pred, frame)
        if got is None:
            return None
        fits, row, code, q = got
        res = FrameResult(frame=frame, t=frame / self.flight.fps, status="ok", left=fits[0], right=fits[1],
                          background=self._last_source)
        res.uv_left = (fits[0].x + e.left_offset[0], fits[0].y + e.left_offset[1])
        res.uv_right = (fits[1].x + e.right_offset[0], fits[1].y + e.right_offset[1])
        res.residual = float(row[6])
        res.verdict = Verdict(code)
        res.quality = q
        res.X_left = row[0:3].copy()
        res.X_world = row[3:6].copy() if self.rig.has_world else res.X_left.copy()
        res.message = "fitted at the flight's trajectory"
        return res

    def _pred_row(self) -> np.ndarray:
        """This frame's track prediction as the stereo check's (5,) row ``X, Y, Z, gap, use``:
        the track test runs once the track rests on enough frames
        (:data:`~throwcli.config.TRACK_MIN_POINTS`) that one bad early frame cannot steer it."""
        p = self._pred_arr
        if self._pred is not None and self._pred[2] >= config.TRACK_MIN_POINTS:
            X_pred, gap, _ = self._pred
            p[0:3] = X_pred
            p[3] = gap
            p[4] = 1.0
        else:
            p[4] = 0.0
        return p

    def _quality_from(self, fits, uv, out: np.ndarray) -> FrameQuality:
        """The evidence behind the reported pair (full-frame centres ``uv``): the circles'
        edge support on the last frame's edge maps and the geometry of the check row ``out``
        (written into ``out[7:13]``)."""
        support = support_pair(self._impl.edge_maps(), fits)
        self.rig.quality_into(uv[0][0], uv[0][1], fits[0].r, uv[1][0], uv[1][1], fits[1].r, self.ball_radius,
                              self.params.sphere_bias, out)
        return FrameQuality(support, (float(out[7]), float(out[8])), (float(out[9]), float(out[10])),
                            (float(out[11]), float(out[12])))

    def quality(self, fits, point: StereoPoint, uv) -> FrameQuality:
        """The evidence behind a triangulated pair (:class:`~throwcli.detect.quality.FrameQuality`).

        Parameters
        ----------
        fits : (CircleFit, CircleFit)
            The reported circles (subimage px), on the last frame's edge maps.
        point : StereoPoint
        uv : ((u, v), (u, v))
            Their full-frame centres.
        """
        from throwcli.detect.quality import geometry

        support = support_pair(self._impl.edge_maps(), fits)
        res, ratio, expected = geometry(self.flight.calibration, point.X_left, uv, (fits[0].r, fits[1].r),
                                        self.ball_radius, self.params.sphere_bias)
        return FrameQuality(support, res, ratio, expected)

    def _check(self, fits, e, pred: np.ndarray, out: np.ndarray, frame: int = -1) -> int:
        """Triangulate and judge one pair of circles into ``out`` (a stereo check row,
        :data:`~throwcli.stages.stereo.CHECK_OUT`, quality still NaN); the verdict code.
        The right centre is taken at the left camera's time (:meth:`set_right_shifts`)."""
        du, dv = self._shift(frame)
        return self._impl.check_pair(
            fits[0].x + e.left_offset[0], fits[0].y + e.left_offset[1], fits[0].r,
            fits[1].x + e.right_offset[0] + du, fits[1].y + e.right_offset[1] + dv, fits[1].r,
            self._limits, pred, out,
        )

    def _acquire(self, frame: int, e, pred: np.ndarray, out: np.ndarray):
        """The most consistent pair among each image's candidate circles (its check row in
        ``out``), or None."""
        cands = self._impl.candidates(frame, config.ACQUIRE_CANDIDATES)
        if cands is None or len(cands[0]) == 0 or len(cands[1]) == 0:
            return None
        full = []
        for c, off in zip(cands, (e.left_offset, e.right_offset)):
            f = np.array(c, dtype=np.float64)
            f[:, 0] += off[0]
            f[:, 1] += off[1]
            full.append(f)
        du, dv = self._shift(frame)
        full[1][:, 0] += du
        full[1][:, 1] += dv
        # prefer well-supported pairs, then small residuals
        i, j = self._impl.best_pair(full[0], full[1], self._limits, pred, 0.02, out)
        if i < 0:
            return None
        a, b = cands[0][i], cands[1][j]
        return (CircleFit(float(a[0]), float(a[1]), float(a[2]), float(a[3])),
                CircleFit(float(b[0]), float(b[1]), float(b[2]), float(b[3])))

    @staticmethod
    def _record_timing(timings, key, t0):
        if timings is not None:
            timings[key] = (time.perf_counter_ns() - t0) / 1e6
