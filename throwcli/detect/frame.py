"""The detection pipeline (thesis 3.3-3.8): for each frame of a flight, background
subtraction, Canny, RANSAC or Hough for both images, then triangulation and the world
transform. Returns plain dataclasses; the CLI prints and writes them.

Per-flight state (workspaces, packed calibration, the radius-window tracker) is built once by
:class:`FrameDetector`; the per-frame path allocates nothing large.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np
import pandas as pd

from throwcli import config
from throwcli.backends import resolve_backend
from throwcli.config import DetectParams
from throwcli.errors import InputError, UsageError
from throwcli.io.flight import Flight, load_flight
from throwcli.camera import _project_one
from throwcli.stages.stereo import METHODS, StereoRig
from throwcli.types import CircleFit

TRACK_COLUMNS = ["frame", "t", "status", "left_u", "left_v", "left_r", "right_u", "right_v", "right_r", "x", "y", "z"]
#: Statuses that mean the input data was bad (the command exits 3 after writing every row).
INPUT_STATUSES = {
    "no_left", "no_right", "no_offsets", "bad_offsets", "duplicate_offsets", "duplicate_frame",
    "unreadable", "outside_background",
}
#: --stereo-check: reject unconfirmed pairs, prefer confirmed candidates but report the rest,
#: or off; auto = prefer with the background images, reject without
STEREO_CHECKS = ("auto", "reject", "prefer", "off")
# verdicts of FrameDetector._consistent
_CONSISTENT, _OFF_TRACK, _INCONSISTENT = 0, 1, 2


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

    @property
    def ok(self) -> bool:
        return self.status == "ok"


@dataclass
class DetectSummary:
    frames: int
    ok: int
    failed: dict[str, int]
    median_residual_px: float
    error_median_mm: float | None = None
    error_p95_mm: float | None = None
    tracking_error_mm: float | None = None
    input_problems: list[str] = field(default_factory=list)


@dataclass
class DetectResult:
    flight: str
    backend: str
    params: DetectParams
    frames: list[FrameResult]
    tracks: pd.DataFrame
    summary: DetectSummary
    world: bool
    #: a few frames kept for plots: frame -> (left, right, edges_left, edges_right)
    samples: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = field(default_factory=dict)


# --- parameter resolution ------------------------------------------------------------------


def resolve_params(flight: Flight, params: DetectParams) -> DetectParams:
    """Fill what the options left open from flight.toml, and check the result."""
    s = flight.settings
    p = DetectParams(**{k: getattr(params, k) for k in params.__dataclass_fields__})
    if p.threshold_mode == "default":
        if p.light_profile or s.light_profile:
            p.threshold_mode = "profile"
        elif s.low is not None or s.high is not None:
            p.threshold_mode = "fixed"
        else:
            p.threshold_mode = "auto"
    if p.threshold_mode == "fixed":
        if s.low is not None and params.low == config.CANNY_LOW:
            p.low = s.low
        if s.high is not None and params.high == config.CANNY_HIGH:
            p.high = s.high
    if p.threshold_mode == "profile" and not p.light_profile:
        p.light_profile = list(s.light_profile)
        if not p.light_profile:
            raise UsageError("--thresholds profile needs a light profile (--light-profile or flight.toml [detection].light_profile)")
    if p.radius_range is None and not p.radius_profile:
        if s.radius_profile:
            p.radius_profile = list(s.radius_profile)
        elif s.radius_range is not None:
            p.radius_range = s.radius_range
    if p.low > p.high:
        raise UsageError(f"--low {p.low:g} is above --high {p.high:g}")
    return p


def _profile_lookup(profile, frame: int):
    for first, last, a, b in profile:
        if first <= frame <= last:
            return a, b
    return None


# --- per-flight detector -------------------------------------------------------------------


class FrameDetector:
    """Detect the ball in stereo frames of one flight, reusing buffers between frames.

    Parameters
    ----------
    flight : Flight
    params : DetectParams (resolved)
    backend : "cpu" | "opencv" | "cuda"
    """

    def __init__(self, flight: Flight, params: DetectParams, backend: str):
        self.flight = flight
        if backend == "opencv":
            # the reference stays a plain OpenCV pipeline: no gate, no stereo check
            params = DetectParams(**{**params.__dict__, "track_gate": False, "stereo_check": "off"})
        self.params = params
        self.backend = backend
        self.rig = StereoRig(flight.calibration)
        self.method = METHODS.index("dlt")
        self.ball_radius = flight.settings.ball_radius_m
        self.backgrounds = flight.backgrounds() if params.background else None
        if params.stereo_check not in STEREO_CHECKS:
            raise UsageError(f"--stereo-check must be one of {', '.join(STEREO_CHECKS)}; got '{params.stereo_check}'")
        # with the background the gated edges are reliable, so an unconfirmed pair is still
        # the best answer; without it clutter makes unconfirmed pairs mostly wrong
        self.check_mode = params.stereo_check if params.stereo_check != "auto" else (
            "prefer" if self.backgrounds is not None else "reject")
        self.history: list[tuple[int, np.ndarray]] = []  # (frame, X_left) of good frames
        self._impl = None  # built lazily at the first frame size
        self._pred = None  # this frame's track prediction (X_left, gap, points) or None
        self._off_track = 0  # consecutive frames whose consistent pair left the track
        self.current_frame = 0

    # radius window and track gate (thesis 3.6: a window around the expected radius) ------
    def expected_views(self, frame: int, offsets, shape):
        """Predicted (u, v, r, centre uncertainty, radius fraction) per full frame, or None.

        From the track when recent good frames exist; otherwise from the cropping unit,
        which centres each subimage roughly on the ball (thesis 3.1): triangulating the two
        subimage centres gives a rough 3D position, hence a radius window and a gate.
        """
        pred = self._predict_left(frame)
        self._pred = pred
        calib = self.flight.calibration
        if pred is not None:
            X, gap, _ = pred
            unc = None
            frac = config.RADIUS_WINDOW_FRACTION
        elif config.CROP_PRIOR_PX > 0:
            h, w = shape
            W, H = calib.image_size
            for x0, y0 in offsets:
                if x0 <= 0 or y0 <= 0 or x0 + w >= W or y0 + h >= H:
                    return None  # a crop clamped at the frame's edge is not centred on the ball
            cu = np.array([[offsets[0][0] + (w - 1) / 2, offsets[0][1] + (h - 1) / 2]])
            cv = np.array([[offsets[1][0] + (w - 1) / 2, offsets[1][1] + (h - 1) / 2]])
            out = self.rig.triangulate_one(cu[0, 0], cu[0, 1], cv[0, 0], cv[0, 1])
            X = out[0:3]
            if not np.all(np.isfinite(X)):
                return None
            unc = config.CROP_PRIOR_PX
            frac = config.CROP_RADIUS_FRACTION
        else:
            return None
        Xr = calib.left_to_right(X)[0]
        views = []
        for Xc, cam in ((X, calib.left), (Xr, calib.right)):
            if Xc[2] <= self.ball_radius:
                return None
            uv = _project_one(Xc[0], Xc[1], Xc[2], cam.K, cam.dist14, cam.tilt)
            r = 0.5 * (cam.K[0, 0] + cam.K[1, 1]) * self.ball_radius / Xc[2]
            g = unc if unc is not None else config.GATE_CENTRE_PX + config.GATE_CENTRE_FRACTION * r + config.GATE_GAP_PX * (gap - 1)
            views.append((float(uv[0]), float(uv[1]), float(r), float(g), float(frac)))
        return views

    def radius_windows(self, frame: int, views=None) -> tuple[tuple[float, float], tuple[float, float]]:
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
        for _, _, r, _, frac in views:
            half = frac * r + config.RADIUS_WINDOW_PAD_PX
            out.append((max(2.0, r - half), r + half))
        return (out[0], out[1])

    def gates(self, views, windows, offsets) -> np.ndarray | None:
        """Annulus per image (subimage px) where the ball's edge points can lie."""
        if views is None or not self.params.track_gate:
            return None
        g = np.zeros((2, 4))
        for i, ((u, v, _, unc, _), (rmin, rmax), off) in enumerate(zip(views, windows, offsets)):
            g[i] = (u - off[0], v - off[1], max(0.0, rmin - unc), rmax + unc)
        return g

    def _predict_left(self, frame: int):
        """Where the ball should be: quadratic (or linear) extrapolation of recent positions.

        Returns (X_left, frames since the last good one, positions used) or None without
        recent history.
        """
        last = self.history[-config.PREDICT_POINTS:]
        if not last or frame - last[-1][0] > config.GATE_MAX_GAP:
            return None
        h = [(f, X) for f, X in last if last[-1][0] - f < 2 * config.PREDICT_POINTS]
        if len(h) < 2:
            return None
        f = np.array([a for a, _ in h], dtype=np.float64)
        X = np.array([b for _, b in h])
        # a least-squares line: gravity bends the path by < 1 mm over a frame, while a
        # quadratic through few far (noisy-depth) points extrapolates noise by centimetres
        tm = f.mean()
        Xm = X.mean(axis=0)
        dt = f - tm
        slope = (dt @ (X - Xm)) / (dt @ dt)
        return Xm + slope * (frame - tm), int(frame - f[-1]), len(h)

    def thresholds(self, frame: int) -> tuple[float, float] | None:
        """Fixed or light-profile thresholds; None means automatic per image."""
        p = self.params
        if p.threshold_mode == "fixed":
            return (p.low, p.high)
        if p.threshold_mode == "profile":
            th = _profile_lookup(p.light_profile, frame)
            return th  # frames outside the profile fall back to automatic thresholds
        return None

    def detect(self, frame: int, left: np.ndarray, right: np.ndarray, timings: dict[str, float] | None = None) -> FrameResult:
        """Detect and localise the ball in one stereo frame (images already loaded)."""
        from throwcli.detect.cpu import build_impl

        e = self.flight.entries[frame]
        t = frame / self.flight.fps
        self.current_frame = frame
        if self._impl is None or self._impl.shape != left.shape:
            self._impl = build_impl(self, left.shape)
        t0 = time.perf_counter_ns()
        views = self.expected_views(frame, (e.left_offset, e.right_offset), left.shape)
        windows = self.radius_windows(frame, views)
        gates = self.gates(views, windows, (e.left_offset, e.right_offset))
        th = self.thresholds(frame)
        res = FrameResult(frame=frame, t=t, status="ok", windows=windows)
        fits, used_th = self._impl.circles(left, right, e.left_offset, e.right_offset, th, windows, gates, timings)
        res.left, res.right = fits
        res.thresholds = used_th
        t1 = time.perf_counter_ns()
        sol = self._solve(fits, e) if fits[0].ok and fits[1].ok else None
        if self.check_mode != "off" and (sol is None or sol[1] != _CONSISTENT):
            # inconsistent or missing: search the detectors' other candidates for a pair
            # that the stereo geometry and the ball's known size agree on
            alt = self._acquire(e)
            if alt is not None:
                fits, sol = alt
                res.left, res.right = fits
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
        if sol is None:
            res.status = "triangulation_failed"
            self._record_timing(timings, "total", t0)
            return res
        out, verdict = sol
        res.residual = float(out[6])
        check = self.check_mode
        if check != "off" and verdict == _OFF_TRACK:
            # geometry agrees but the track does not: after a few such frames the track,
            # not the detection, is what is wrong, so start it again from here
            self._off_track += 1
            if self._off_track >= config.TRACK_RESET_FRAMES:
                self.history.clear()
                verdict = _CONSISTENT
            elif check == "reject":
                res.status = "off_track"
                self._record_timing(timings, "total", t0)
                return res
        if check == "reject" and verdict != _CONSISTENT:
            res.status = "stereo_mismatch"
            self._record_timing(timings, "total", t0)
            return res
        res.X_left = out[0:3].copy()
        res.X_world = out[3:6].copy() if self.rig.has_world else res.X_left.copy()
        if check == "off" or verdict == _CONSISTENT:
            # only trusted frames steer the track ("prefer" still reports the others)
            self._off_track = 0
            self.history.append((frame, res.X_left))
        self._record_timing(timings, "total", t0)
        return res

    def _solve(self, fits, e):
        """Triangulate one pair of circles; returns (out[7], verdict) or None."""
        ul = fits[0].x + e.left_offset[0]
        vl = fits[0].y + e.left_offset[1]
        ur = fits[1].x + e.right_offset[0]
        vr = fits[1].y + e.right_offset[1]
        out = self._impl.triangulate(ul, vl, ur, vr)
        X = out[0:3]
        if not np.all(np.isfinite(X)) or X[2] <= self.ball_radius:
            return None
        return out.copy(), self._consistent(out, fits[0].r, fits[1].r)

    def _consistent(self, out, r_left: float, r_right: float) -> int:
        """_CONSISTENT when the stereo residual is small, both radii are what a ball of the
        known size shows at that depth, and the position is near the track's prediction;
        _OFF_TRACK when only the last fails; _INCONSISTENT otherwise."""
        if out[6] > config.STEREO_MAX_RESIDUAL_PX:
            return _INCONSISTENT
        calib = self.flight.calibration
        Xl = out[0:3]
        Xr = calib.left_to_right(Xl)[0]
        for Xc, cam, r in ((Xl, calib.left, r_left), (Xr, calib.right, r_right)):
            if Xc[2] <= self.ball_radius:
                return _INCONSISTENT
            r_exp = 0.5 * (cam.K[0, 0] + cam.K[1, 1]) * self.ball_radius / Xc[2]
            if abs(r - r_exp) > config.STEREO_RADIUS_TOL * r_exp + config.STEREO_RADIUS_PAD_PX:
                return _INCONSISTENT
        if self._pred is not None and self._pred[2] >= config.TRACK_MIN_POINTS:
            # a ball cannot jump: stay near where the track says it is (once the track rests
            # on enough frames that one bad early frame cannot steer it)
            X_pred, gap, _ = self._pred
            if np.linalg.norm(Xl - X_pred) > config.TRACK_MAX_JUMP_M * gap:
                return _OFF_TRACK
        return _CONSISTENT

    def _acquire(self, e):
        """The most consistent pair among each image's candidate circles, or None."""
        cands = self._impl.candidates(config.ACQUIRE_CANDIDATES)
        if cands is None or len(cands[0]) == 0 or len(cands[1]) == 0:
            return None
        best = None
        for a in cands[0]:
            for b in cands[1]:
                fa = CircleFit(float(a[0]), float(a[1]), float(a[2]), float(a[3]))
                fb = CircleFit(float(b[0]), float(b[1]), float(b[2]), float(b[3]))
                sol = self._solve((fa, fb), e)
                if sol is None or sol[1] != _CONSISTENT:
                    continue
                # prefer well-supported pairs, then small residuals
                cost = sol[0][6] - 0.02 * (a[3] + b[3])
                if best is None or cost < best[0]:
                    best = (cost, (fa, fb), sol)
        return None if best is None else (best[1], best[2])

    @staticmethod
    def _record_timing(timings, key, t0):
        if timings is not None:
            timings[key] = (time.perf_counter_ns() - t0) / 1e6


# --- the flight ------------------------------------------------------------------------------


def detect_flight(
    flight: Flight | str | Path,
    params: DetectParams | None = None,
    progress: Callable[[int, int], None] | None = None,
    keep_samples: int = 4,
) -> DetectResult:
    """Detect and localise the ball in every frame of a flight.

    Parameters
    ----------
    flight : Flight or path
    params : DetectParams, optional
    progress : callable(done, total), optional
    keep_samples : int
        How many frames (spread over the flight) to keep images and edge maps of, for plots.

    Returns
    -------
    DetectResult
        ``tracks`` has one row per frame in the contract's columns; bad frames carry their
        status and empty cells.
    """
    if not isinstance(flight, Flight):
        flight = load_flight(flight)
    params = resolve_params(flight, params or DetectParams(threshold_mode="default"))
    backend = resolve_backend(params.backend)
    det = FrameDetector(flight, params, backend)
    frames = flight.frames
    keep = set(frames[i] for i in np.linspace(0, len(frames) - 1, min(keep_samples, len(frames))).astype(int)) if frames else set()
    results: list[FrameResult] = []
    samples = {}
    for i, fr in enumerate(frames):
        e = flight.entries[fr]
        t = fr / flight.fps
        if e.status is not None:
            results.append(FrameResult(frame=fr, t=t, status=e.status, message=e.message))
        else:
            try:
                left, right = flight.load_pair(fr)
            except InputError as exc:
                status = "outside_background" if "outside" in exc.problem else "unreadable"
                results.append(FrameResult(frame=fr, t=t, status=status, message=str(exc)))
            else:
                r = det.detect(fr, left, right)
                results.append(r)
                if fr in keep:
                    samples[fr] = (left.copy(), right.copy(), *det._impl.last_edges())
        if progress is not None:
            progress(i + 1, len(frames))
    tracks = tracks_frame(results)
    summary = summarise(flight, results, tracks)
    return DetectResult(
        flight=flight.name, backend=backend, params=params, frames=results, tracks=tracks,
        summary=summary, world=flight.calibration.T_world_left is not None, samples=samples,
    )


def tracks_frame(results: list[FrameResult]) -> pd.DataFrame:
    """The contract's tracks.csv table: one row per frame, empty cells where unknown."""
    nan = np.nan
    rows = []
    for r in results:
        lu = r.uv_left if r.uv_left is not None else (nan, nan)
        ru = r.uv_right if r.uv_right is not None else (nan, nan)
        X = r.X_world if r.X_world is not None else (nan, nan, nan)
        rows.append((
            r.frame, r.t, r.status, lu[0], lu[1], r.left.r if r.left is not None and r.uv_left else nan,
            ru[0], ru[1], r.right.r if r.right is not None and r.uv_right else nan, X[0], X[1], X[2],
        ))
    return pd.DataFrame(rows, columns=TRACK_COLUMNS)


def summarise(flight: Flight, results: list[FrameResult], tracks: pd.DataFrame) -> DetectSummary:
    ok = [r for r in results if r.ok]
    failed: dict[str, int] = {}
    for r in results:
        if not r.ok:
            failed[r.status] = failed.get(r.status, 0) + 1
    s = DetectSummary(
        frames=len(results), ok=len(ok), failed=failed,
        median_residual_px=float(np.median([r.residual for r in ok])) if ok else float("nan"),
        input_problems=[r.message or r.status for r in results if r.status in INPUT_STATUSES],
    )
    if flight.truth is not None and ok:
        err = truth_errors(tracks, flight.truth)
        if err.size:
            s.error_median_mm = float(np.median(err) * 1000)
            s.error_p95_mm = float(np.percentile(err, 95) * 1000)
    if len(ok) >= 5:
        try:
            from throwcli.stages.smoothing import tracking_error
        except ImportError:  # the smoothing stage is optional for detection
            tracking_error = None
        if tracking_error is not None:
            good = tracks[tracks.status == "ok"]
            s.tracking_error_mm = float(tracking_error(good.t.to_numpy(), good[["x", "y", "z"]].to_numpy()) * 1000)
    return s


def truth_errors(tracks: pd.DataFrame, truth: pd.DataFrame) -> np.ndarray:
    """Euclidean 3D errors (metres) of ok frames against truth.csv, matched by frame."""
    m = tracks[tracks.status == "ok"].merge(truth[["frame", "x", "y", "z"]], on="frame", suffixes=("", "_true"))
    d = m[["x", "y", "z"]].to_numpy() - m[["x_true", "y_true", "z_true"]].to_numpy()
    return np.linalg.norm(d, axis=1)
