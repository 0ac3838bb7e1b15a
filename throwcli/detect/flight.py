"""A whole flight through the detector (thesis 3.3-3.8): parameters resolved against the
flight's ``flight.toml``, every frame through :class:`~throwcli.detect.frame.FrameDetector`,
the contract's ``tracks.csv`` table and the run's summary (truth errors, RTS tracking error).

Returns plain dataclasses; the CLI prints and writes them.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Callable

import numpy as np
import pandas as pd

from throwcli import config
from throwcli.backends import resolve_backend
from throwcli.config import DetectParams
from throwcli.detect.background import estimate_flight_background
from throwcli.detect.consistency import trajectory_pass
from throwcli.detect.frame import STATUS_LOW_CONFIDENCE, FrameDetector, FrameResult
from throwcli.detect.params import check_params
from throwcli.detect.quality import QUALITY_COLUMNS
from throwcli.errors import ParameterError
from throwcli.io.flight import INPUT_STATUSES as FRAME_INPUT_STATUSES
from throwcli.io.flight import Flight, FrameProblem, load_flight, summarise_problems
from throwcli.io.tracks import Truth
from throwcli.stages.gravity import GravityCheck, check_gravity
from throwcli.stages.smoothing import tracking_error

if TYPE_CHECKING:
    from throwcli.detect.sync import SyncResult

#: The contract's columns of tracks.csv, then the quality columns (detect/quality.py)
CONTRACT_COLUMNS = ["frame", "t", "status", "left_u", "left_v", "left_r", "right_u", "right_v", "right_r", "x", "y", "z"]
TRACK_COLUMNS = CONTRACT_COLUMNS + QUALITY_COLUMNS
#: Statuses that mean the input data was bad (the command exits 3 after writing every row).
INPUT_STATUSES = set(FRAME_INPUT_STATUSES)


@dataclass
class DetectSummary:
    """Counts and errors of one detection run (what ``throwcli detect`` prints)."""

    frames: int
    ok: int
    failed: dict[str, int]
    median_residual_px: float
    error_median_mm: float | None = None
    error_p95_mm: float | None = None
    tracking_error_mm: float | None = None
    #: the input problems, one line per kind (:func:`throwcli.io.flight.summarise_problems`)
    input_problems: list[str] = field(default_factory=list)
    #: how many frames have an input status
    input_problem_frames: int = 0
    #: the physics check: the track's fitted acceleration against gravity (None: no ok frame)
    gravity: GravityCheck | None = None
    #: the flight's background: recorded (images), estimated (from its frames) or none
    background: str = "none"
    #: frames detected with a background (the rest, without: see tracks.csv ``background``)
    background_frames: int = 0
    #: frames whose position is written but not trusted (status low_confidence)
    low_confidence: int = 0
    #: the camera offset estimated or applied (flight.toml ``sync``; None: synchronised)
    sync: "SyncResult | None" = None


@dataclass
class DetectResult:
    """One flight's detection: every frame's result, the tracks table and the summary."""

    flight: str
    backend: str
    params: DetectParams
    frames: list[FrameResult]
    tracks: pd.DataFrame
    summary: DetectSummary
    world: bool
    #: a few frames kept for plots: frame -> (left, right, edges_left, edges_right)
    samples: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = field(default_factory=dict)


def resolve_params(flight: Flight, params: DetectParams) -> DetectParams:
    """Fill what the options left open from flight.toml, and check the result.

    Parameters
    ----------
    flight : Flight
    params : DetectParams
        ``threshold_mode="default"`` takes fixed thresholds or a light profile from
        flight.toml when it has them, else automatic thresholds; an unset radius window
        takes flight.toml's radius profile or range.

    Returns
    -------
    DetectParams
        A new object; ``params`` is left as it was.

    Raises
    ------
    ParameterError
        For threshold_mode ``profile`` without a light profile anywhere, or parameters out
        of range (see :func:`~throwcli.detect.params.check_params`).
    """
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
            raise ParameterError(
                "light_profile", "must be given when threshold_mode is 'profile' (or set [detection].light_profile in flight.toml)")
    if p.radius_range is None and not p.radius_profile:
        if s.radius_profile:
            p.radius_profile = list(s.radius_profile)
        elif s.radius_range is not None:
            p.radius_range = s.radius_range
    check_params(p)
    return p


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
    frames = flight.frames
    estimate = None
    images = None
    if params.background and params.estimate_background and not flight.has_background:
        # the background from the recording itself: every frame is needed first, so they
        # are loaded once and kept (a flight's crops are a few MB)
        images, problems = _load_all(flight)
        estimate = estimate_flight_background(flight, images)
        if estimate is not None:
            first = FrameDetector(flight, params, backend, estimate)
            balls = {}
            for fr in sorted(images):
                r = first.detect(fr, *images[fr])
                if r.left is not None and r.right is not None and r.left.ok and r.right.ok and r.uv_left is not None:
                    balls[fr] = ((r.left.x, r.left.y, r.left.r), (r.right.x, r.right.y, r.right.r))
            estimate = estimate_flight_background(flight, images, balls)
    from throwcli.detect.sync import needs_alignment, right_shifts, synchronise

    # unsynchronised cameras: a first pass finds the right track (and the offset), a second
    # compares the cameras at aligned times (the stereo check, the candidate search and the
    # right expected view; FrameDetector.set_right_shifts)
    passes = 2 if needs_alignment(flight) else 1
    keep = {frames[i] for i in np.linspace(0, len(frames) - 1, min(keep_samples, len(frames))).astype(int)} if frames else set()
    samples: dict = {}
    shifts = None
    for n in range(passes):
        det = FrameDetector(flight, params, backend, estimate)
        if shifts is not None:
            det.set_right_shifts(shifts)
        step = (lambda done, total, n=n: progress(n * total + done, passes * total)) if progress is not None else None
        results = _forward_pass(det, flight, images, problems if images is not None else {}, keep, samples, step)
        _backward_pass(det, results, flight, images)
        if det.params.trajectory_check and det.params.stereo_check != "off":
            # the trajectory is a check too: "off" (and the plain OpenCV pipeline, whose
            # backend parameters say so) reports every pair as found
            trajectory_pass(det, results, flight, images, INPUT_STATUSES)
        sync = synchronise(flight, results)  # per-camera time; None (nothing touched) without it
        if n + 1 < passes:
            shifts = right_shifts(flight, results, sync.offset_s if sync is not None else 0.0)
            if not any(du or dv for du, dv in shifts.values()):
                # the cameras' times agree (or no right track): a second pass would repeat the first
                if progress is not None:
                    progress(passes * len(frames), passes * len(frames))
                break
        if sync is not None:
            sync.passes = n + 1
    tracks = tracks_frame(results)
    summary = summarise(flight, results, tracks)
    summary.background = det.background_source
    summary.sync = sync
    return DetectResult(
        flight=flight.name, backend=backend, params=params, frames=results, tracks=tracks,
        summary=summary, world=flight.calibration.T_world_left is not None, samples=samples,
    )


def _forward_pass(det: FrameDetector, flight: Flight, images: dict | None, problems: dict, keep: set, samples: dict,
                  progress: Callable[[int, int], None] | None) -> list[FrameResult]:
    """Every frame through ``det`` in time order: one result per frame (input problems as
    their own rows); the images and edge maps of the frames in ``keep`` into ``samples``."""
    frames = flight.frames
    results: list[FrameResult] = []
    for i, fr in enumerate(frames):
        e = flight.entries[fr]
        t = fr / flight.fps
        if e.status is not None:
            results.append(FrameResult(frame=fr, t=t, status=e.status, message=e.message, problem=e.problem))
        else:
            try:
                if images is None:
                    left, right = flight.load_pair(fr)
                elif fr in images:
                    left, right = images[fr]
                else:
                    raise problems[fr]
            except FrameProblem as exc:
                # one bad frame is its own row; the rest of the flight goes on
                results.append(FrameResult(frame=fr, t=t, status=exc.status, message=str(exc), problem=exc))
            else:
                r = det.detect(fr, left, right)
                results.append(r)
                if fr in keep:
                    samples[fr] = (left.copy(), right.copy(), *det.last_edges())
        if progress is not None:
            progress(i + 1, len(frames))
    return results


def _backward_pass(det: FrameDetector, results: list[FrameResult], flight: Flight, images: dict | None) -> None:
    """Detect the frames that were not ``ok`` again, tracking backwards in time from the
    ``ok`` frames after them (in place).

    A flight is recorded before it is detected, so the frames before the track formed
    (the ball still in the thrower's hand, a distractor beside it) and after a gap can be
    searched where the later frames say the ball was. Only frames that are not ``ok``
    and that the backward track predicts are detected again; a result replaces the
    forward one only when it is ``ok``.
    """
    det.reset()
    for idx in range(len(results) - 1, -1, -1):
        r = results[idx]
        if r.ok:
            det.seed_track(r.frame, r.X_left)
            continue
        if r.problem is not None or r.status in INPUT_STATUSES or not det.has_track(r.frame):
            continue
        left, right = images[r.frame] if images is not None else flight.load_pair(r.frame)
        b = det.detect(r.frame, left, right)
        if b.ok:
            results[idx] = b


def _load_all(flight: Flight) -> tuple[dict, dict]:
    """Every loadable frame's subimages, and the problem of each frame that failed to load."""
    images, problems = {}, {}
    for fr in flight.frames:
        if flight.entries[fr].status is not None:
            continue
        try:
            images[fr] = flight.load_pair(fr)
        except FrameProblem as exc:
            problems[fr] = exc
    return images, problems


def tracks_frame(results: list[FrameResult]) -> pd.DataFrame:
    """The tracks.csv table: one row per frame, empty cells where unknown.

    Parameters
    ----------
    results : list of FrameResult

    Returns
    -------
    DataFrame
        Columns :data:`TRACK_COLUMNS`: the contract's, then the quality columns
        (:data:`throwcli.detect.quality.QUALITY_COLUMNS`; empty where no pair was
        triangulated, ``background`` empty for frames with an input problem).
    """
    nan = np.nan
    rows = []
    for r in results:
        lu = r.uv_left if r.uv_left is not None else (nan, nan)
        ru = r.uv_right if r.uv_right is not None else (nan, nan)
        X = r.X_world if r.X_world is not None else (nan, nan, nan)
        q = r.quality
        qual = (nan,) * 6 if q is None else (*q.support, *q.residual_px, *q.radius_ratio)
        rows.append((
            r.frame, r.t, r.status, lu[0], lu[1], r.left.r if r.left is not None and r.uv_left else nan,
            ru[0], ru[1], r.right.r if r.right is not None and r.uv_right else nan, X[0], X[1], X[2],
            *qual, r.verdict.word if r.verdict is not None else "", r.background or "",
        ))
    return pd.DataFrame(rows, columns=TRACK_COLUMNS)


def summarise(flight: Flight, results: list[FrameResult], tracks: pd.DataFrame) -> DetectSummary:
    """Counts per status, the median residual, errors against truth.csv (where the flight
    has one) and the RTS tracking error (thesis Table 4; with at least 5 good frames).

    Parameters
    ----------
    flight : Flight
    results : list of FrameResult
    tracks : DataFrame
        :func:`tracks_frame` of ``results``.

    Returns
    -------
    DetectSummary
    """
    ok = [r for r in results if r.ok]
    failed: dict[str, int] = {}
    for r in results:
        if not r.ok:
            failed[r.status] = failed.get(r.status, 0) + 1
    s = DetectSummary(
        frames=len(results), ok=len(ok), failed=failed,
        median_residual_px=float(np.median([r.residual for r in ok])) if ok else float("nan"),
        input_problems=summarise_problems([r.problem for r in results if r.problem is not None])
        + [r.message or r.status for r in results if r.problem is None and r.status in INPUT_STATUSES],
        input_problem_frames=sum(1 for r in results if r.status in INPUT_STATUSES),
        background_frames=sum(1 for r in results if r.background not in (None, "none")),
        low_confidence=sum(1 for r in results if r.status == STATUS_LOW_CONFIDENCE),
    )
    if flight.truth is not None and ok:
        err = detection_errors(tracks, flight.truth)
        if err.size:
            s.error_median_mm = float(np.median(err) * 1000)
            s.error_p95_mm = float(np.percentile(err, 95) * 1000)
    if len(ok) >= 5:
        good = tracks[tracks.status == "ok"]
        s.tracking_error_mm = float(tracking_error(good.t.to_numpy(), good[["x", "y", "z"]].to_numpy()) * 1000)
    if ok:
        good = tracks[tracks.status == "ok"]
        # a free flight falls at g along -z of the world frame: units, a wrong fps or a garbled
        # world transform show up here (positions in the left camera's frame: magnitude only)
        s.gravity = check_gravity(good.t.to_numpy(), good[["x", "y", "z"]].to_numpy(),
                                  world=flight.calibration.T_world_left is not None, fps=flight.fps)
    return s


def detection_errors(tracks: pd.DataFrame, truth: Truth) -> np.ndarray:
    """Euclidean 3D errors (metres) of the ok frames that truth.csv has, in track order.

    Parameters
    ----------
    tracks : DataFrame
        The contract's tracks table (:func:`tracks_frame`).
    truth : Truth
        :func:`throwcli.io.tracks.load_truth`'s positions by frame.

    Returns
    -------
    ndarray (n,)
        One error per ok frame that truth.csv has.
    """
    ok = tracks[tracks.status == "ok"]
    true = truth.lookup(ok["frame"].to_numpy())
    found = np.isfinite(true[:, 0])
    return np.linalg.norm(ok[["x", "y", "z"]].to_numpy()[found] - true[found], axis=1)
