"""Unsynchronised stereo (beyond the thesis): the offset between the cameras' clocks, from the
tracks themselves, and triangulation at common times.

Model
-----
The left camera's clock is the reference. Frame ``k`` of the left camera is exposed at
``tL[k]`` (mid-exposure, :meth:`throwcli.io.timestamps.FlightTime.exposure_times`), of the
right camera at ``tR[k] + offset``. A ball seen at ``tL[k]`` by the left camera is seen by
the right camera where the right track is at ``tR = tL[k] - offset``: the right camera's 2D
centres are interpolated there (a cubic spline through each run of consecutive detected
frames, :func:`track_interpolator`) and triangulated with the left centre measured at
``tL[k]``.

Estimate
--------
With a wrong offset the right centre lies off the epipolar line of the left one wherever the
ball moves across the epipolar lines (a throw's vertical motion, for side-by-side cameras),
so the stereo reprojection residual grows with the offset error. The cost

    C(d) = mean_k  huber_c(r_k(d))^2,   r_k: RMS reprojection residual of frame k (px)

over a fixed set of frames (those whose right centre can be interpolated over the whole
search range; and symmetrically, the left track interpolated to the right camera's times)
is searched on a grid over ``±SYNC_SEARCH_PERIODS`` frame periods, refined on a
fine grid about the best point, and its minimum located by a least-squares parabola through
the fine points about it. The Huber scale ``c`` is ``SYNC_HUBER_K`` times the robust spread
(1.4826 MAD) of the residuals at the coarse minimum (at least ``SYNC_HUBER_MIN_PX``): a false
detection cannot pull the minimum. Uncertainty: the curvature of the cost
(``var = C_min / ((N - 1) a)`` for ``C ~ a d^2``: one degree of freedom per frame, four pixel
coordinates against three unknowns; N the frames, not the terms) and a bootstrap over the frames (``SYNC_BOOTSTRAP``
resamples of the per-frame cost matrix); the larger is reported.

That search's minimum starts the joint fit (:mod:`throwcli.detect.sync_fit`): one cubic
B-spline 3D path and the offset fitted to every measured centre of both cameras (Huber
reprojection least squares), whose Gauss-Newton sigma is the model's Cramér-Rao bound. Its
offset is reported where it applies (:attr:`OffsetEstimate.method` says which was used);
the positions are triangulated from the interpolated right track at that offset either way.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from throwcli import config
from throwcli.camera import StereoCalibration
from throwcli.detect.frame import STATUS_LOW_CONFIDENCE, Verdict
from throwcli.detect.sync_fit import OffsetFit, fit_offset
from throwcli.stages.stereo import triangulate


@dataclass
class OffsetEstimate:
    """The estimated offset of the right camera's clock (s) and how well it is known."""

    offset_s: float
    #: one standard deviation, s (the larger of the curvature's and the bootstrap's)
    uncertainty_s: float
    curvature_sigma_s: float
    bootstrap_sigma_s: float
    #: frames in the cost (each with a term per camera where both can be interpolated)
    frames: int
    #: median RMS reprojection residual at the offset, px
    residual_px: float
    #: median residual without shifting (offset 0), px
    residual_zero_px: float
    #: the searched offsets and their cost (for plots)
    grid_s: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0))
    cost: np.ndarray = field(repr=False, default_factory=lambda: np.zeros(0))
    #: which estimate ``offset_s`` is: "joint fit" (:mod:`throwcli.detect.sync_fit`, one 3D
    #: path fitted to both tracks) or "interpolation" (the residual search below alone, where
    #: the fit was not asked for or not applicable)
    method: str = "interpolation"
    #: the interpolation search's own offset and sigma, s (the fit's start)
    interpolation_offset_s: float = float("nan")
    interpolation_sigma_s: float = float("nan")
    #: the joint fit, where it was used
    fit: OffsetFit | None = None


@dataclass
class SyncResult:
    """What :func:`synchronise` did to a flight's positions."""

    #: "hardware" (nothing moved), "fixed" (flight.toml's offset) or "estimate"
    mode: str
    offset_s: float
    uncertainty_s: float | None = None
    #: frames triangulated from a time-interpolated right centre
    frames: int = 0
    #: ok frames whose right centre could not be interpolated (status triangulation_failed)
    dropped: int = 0
    #: low-confidence frames (stereo check inconsistent) that are consistent once aligned: ok
    recovered: int = 0
    #: frames with a 2D centre off its camera's track (:func:`track_outliers`)
    outliers: int = 0
    #: detection passes: 2 when the frames were detected again with the cameras compared at
    #: the left camera's times (:func:`right_shifts`)
    passes: int = 1
    estimate: OffsetEstimate | None = None
    warnings: list[str] = field(default_factory=list)

    def line(self) -> str:
        """One summary line."""
        if self.mode == "hardware":
            return "sync: hardware (frames of both cameras taken as simultaneous)"
        unc = f" ± {self.uncertainty_s * 1e6:.1f} µs" if self.uncertainty_s is not None else ""
        if self.estimate is not None:
            unc += f" ({self.estimate.method})"
        return (f"sync: {self.mode}, right camera offset {self.offset_s * 1e6:+.1f} µs{unc}; "
                f"{self.frames} frames triangulated at the left camera's times" + (f", {self.recovered} recovered" if self.recovered else "")
                + (f", {self.dropped} dropped" if self.dropped else "")
                + (f", {self.outliers} centres off their track replaced" if self.outliers else "")
                + ("; detected twice, the second time at aligned times" if self.passes > 1 else ""))


def track_interpolator(t: np.ndarray, uv: np.ndarray, frames: np.ndarray, reach_s: float = 0.0) -> Callable[[np.ndarray], np.ndarray]:
    """A function ``tq -> (m, 2)`` of a camera's 2D centres at times ``tq`` (NaN where unknown).

    Parameters
    ----------
    t : ndarray (n,)
        Increasing times of the detected centres, s.
    uv : ndarray (n, 2)
        The centres, px.
    frames : ndarray (n,)
        Their frame numbers: a run of consecutive frame numbers is one piece (a not-a-knot
        cubic spline from four samples, a line from two or three); a missing frame splits
        runs, so nothing is interpolated across a dropout.
    reach_s : float
        How far beyond a run's first and last sample its piece extends, s.
    """
    from scipy.interpolate import CubicSpline

    t = np.asarray(t, dtype=np.float64)
    uv = np.asarray(uv, dtype=np.float64)
    frames = np.asarray(frames, dtype=np.int64)
    cuts = np.flatnonzero(np.diff(frames) != 1) + 1
    pieces = []
    for idx in np.split(np.arange(len(t)), cuts):
        if len(idx) < 2:
            continue
        tt, pp = t[idx], uv[idx]
        if len(idx) >= 4:
            fn = CubicSpline(tt, pp, axis=0, extrapolate=True)
        else:
            def fn(q, tt=tt, pp=pp):
                # a line through the first and last sample (extrapolates)
                s = ((q - tt[0]) / (tt[-1] - tt[0]))[:, None]
                return pp[0] + s * (pp[-1] - pp[0])
        pieces.append((tt[0] - reach_s, tt[-1] + reach_s, fn))

    def at(tq: np.ndarray) -> np.ndarray:
        tq = np.asarray(tq, dtype=np.float64)
        out = np.full((len(tq), 2), np.nan)
        for lo, hi, fn in pieces:
            m = (tq >= lo) & (tq <= hi) & np.isnan(out[:, 0])
            if m.any():
                out[m] = fn(tq[m])
        return out

    return at


def track_outliers(t: np.ndarray, uv: np.ndarray, frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """2D centres off their camera's track, and the track with them replaced.

    Each centre is compared with the least-squares cubic (a quadratic with three) in time
    through its nearest four neighbours of the same run (at most four frames away, not
    themselves flagged). A miss's noise is the centre noise ``sigma`` times the prediction's
    gain ``sqrt(1 + |w|^2)`` (``w`` the prediction's weights on the neighbours: small inside
    a run, large where the cubic extrapolates at a run's end); ``sigma`` is the robust
    spread of the misses divided by their gains. The centre whose miss most exceeds
    ``max(SYNC_OUTLIER_MADS sigma gain, SYNC_OUTLIER_PX)`` is flagged, at most a third of the
    centres, and the misses are recomputed without it (one wrong circle spoils its
    neighbours' predictions, not only its own).

    Parameters
    ----------
    t : ndarray (n,)
        Increasing times, s.
    uv : ndarray (n, 2)
        The centres, px.
    frames : ndarray (n,)
        Frame numbers (a missing frame ends a run).

    Returns
    -------
    outlier : ndarray (n,) bool
    uv_clean : ndarray (n, 2)
        ``uv`` with each outlier replaced by its prediction from the kept neighbours (so that
        :func:`track_interpolator` bridges it as it would a good centre).
    """
    t = np.asarray(t, dtype=np.float64)
    uv = np.asarray(uv, dtype=np.float64)
    frames = np.asarray(frames, dtype=np.int64)
    n = len(t)
    run = np.concatenate([[0], np.cumsum(np.diff(frames) != 1)]) if n else np.zeros(0, dtype=np.int64)
    scale = float(np.median(np.diff(t))) if n > 1 else 1.0
    flagged = np.zeros(n, dtype=bool)
    clean = uv.copy()

    def predict(k: int) -> tuple[np.ndarray, float] | None:
        near = np.flatnonzero((run == run[k]) & ~flagged & (np.abs(frames - frames[k]) <= 4))
        near = near[near != k]
        if len(near) < 3:
            return None
        near = near[np.argsort(np.abs(frames[near] - frames[k]), kind="stable")[:4]]
        x = (t[near] - t[k]) / scale
        A = np.vander(x, min(len(near), 4), increasing=True)
        w = np.linalg.pinv(A)[0]  # the fit's value at x = 0, as weights on the neighbours
        return w @ uv[near], float(np.sqrt(1.0 + w @ w))

    for _ in range(n // 3):
        miss, gain = np.full(n, np.nan), np.full(n, np.nan)
        for k in np.flatnonzero(~flagged):
            got = predict(int(k))
            if got is not None:
                miss[k], gain[k] = float(np.hypot(*(uv[k] - got[0]))), got[1]
        if np.count_nonzero(np.isfinite(miss)) < 5:
            break
        # the noise of a centre, from the misses divided by their gains (the median length of
        # a 2D Gaussian miss is 1.1774 sigma); each miss is held against its own noise
        sigma = float(np.nanmedian(miss / gain)) / 1.1774
        score = miss / np.maximum(config.SYNC_OUTLIER_MADS * sigma * gain, config.SYNC_OUTLIER_PX)
        k = int(np.nanargmax(score))
        if not score[k] > 1.0:
            break
        flagged[k] = True
    for k in np.flatnonzero(flagged):
        got = predict(int(k))
        if got is not None:
            clean[k] = got[0]
    return flagged, clean


def _huber_sq(r: np.ndarray, c: float) -> np.ndarray:
    # r^2 inside c, linear beyond (C1: the cost stays smooth for the parabola)
    a = np.abs(r)
    return np.where(a <= c, a * a, 2 * c * a - c * c)


def _parabola_vertex(x: np.ndarray, y: np.ndarray) -> tuple[float, float, float] | None:
    """Least-squares parabola ``y = a x^2 + b x + c``: (vertex, a, value at vertex), or None if
    it does not open upwards."""
    A = np.column_stack([x * x, x, np.ones_like(x)])
    a, b, c = np.linalg.lstsq(A, y, rcond=None)[0]
    if not a > 0:
        return None
    v = -b / (2 * a)
    return float(v), float(a), float(c - b * b / (4 * a))


def estimate_offset(
    calib: StereoCalibration,
    t_left: np.ndarray, uv_left: np.ndarray, frames_left: np.ndarray,
    t_right: np.ndarray, uv_right: np.ndarray, frames_right: np.ndarray,
    period_s: float, search_s: float | None = None, seed: int = 0,
    measured_left: np.ndarray | None = None, measured_right: np.ndarray | None = None,
    joint: bool = True,
) -> OffsetEstimate | None:
    """Estimate the right camera's clock offset from the two cameras' 2D tracks.

    Parameters
    ----------
    calib : StereoCalibration
    t_left, uv_left, frames_left : ndarray
        The left camera's detected centres (distorted full-frame px), their mid-exposure times
        (s, left clock) and frame numbers.
    t_right, uv_right, frames_right : ndarray
        The same for the right camera (its own clock).
    period_s : float
        The frame period, s (the grid's scale).
    search_s : float, optional
        Half-width of the search, s (default ``SYNC_SEARCH_PERIODS`` periods).
    seed : int
        Seed of the bootstrap.
    measured_left, measured_right : ndarray of bool, optional
        Which centres are measurements (default all): the others (centres replaced by
        :func:`track_outliers`) shape the interpolated tracks but are no term of the cost.
    joint : bool
        Refine the offset by the joint fit of one 3D path to both cameras' measured centres
        (:func:`throwcli.detect.sync_fit.fit_offset`), started from the search's minimum;
        where it is not applicable the search's offset is returned (``method`` says which).

    Returns
    -------
    OffsetEstimate or None
        None with fewer than ``SYNC_MIN_FRAMES`` frames usable over the whole search range,
        or a cost without a minimum inside the range.
    """
    search = float(search_s) if search_s is not None else config.SYNC_SEARCH_PERIODS * period_s
    interp = track_interpolator(t_right, uv_right, frames_right)
    t_left = np.asarray(t_left, dtype=np.float64)
    uv_left = np.asarray(uv_left, dtype=np.float64)
    coarse = np.linspace(-search, search, 2 * config.SYNC_COARSE_STEPS + 1)

    def everywhere(fn, tq: np.ndarray) -> np.ndarray:
        # defined at every offset searched (both ends alone would let a shift cross a gap
        # between two runs); the coarse step is far below a missing frame's gap
        return np.all([np.isfinite(fn(tq + d)[:, 0]) for d in coarse], axis=0)

    # frames whose right centre exists at every offset searched: the cost's frame set is fixed
    ok = everywhere(interp, t_left)
    # and the other way round: the left track interpolated to the right camera's times
    interp_l = track_interpolator(t_left, uv_left, frames_left)
    t_right = np.asarray(t_right, dtype=np.float64)
    uv_right = np.asarray(uv_right, dtype=np.float64)
    ok_r = everywhere(interp_l, t_right)
    if measured_left is not None:
        ok &= np.asarray(measured_left, dtype=bool)
    if measured_right is not None:
        ok_r &= np.asarray(measured_right, dtype=bool)
    if np.count_nonzero(ok) < config.SYNC_MIN_FRAMES or np.count_nonzero(ok_r) < config.SYNC_MIN_FRAMES:
        return None
    tl, uvl = t_left[ok], uv_left[ok]
    tr, uvr = t_right[ok_r], uv_right[ok_r]
    # a frame's two terms share its noise: the frames, not the terms, are the samples
    labels = np.concatenate([np.asarray(frames_left)[ok], np.asarray(frames_right)[ok_r]])
    uniq, inverse = np.unique(labels, return_inverse=True)
    n = len(uniq)

    def residuals(d: float) -> np.ndarray:
        return np.concatenate([triangulate(calib, uvl, interp(tl - d)).residual,
                               triangulate(calib, interp_l(tr + d), uvr).residual])

    R = np.array([residuals(d) for d in coarse])  # (grid, frames)
    med = np.nanmedian(R, axis=1)
    j = int(np.nanargmin(med))
    r0 = R[j]
    c = max(config.SYNC_HUBER_K * 1.4826 * float(np.median(np.abs(r0 - np.median(r0)))), config.SYNC_HUBER_MIN_PX)
    step = coarse[1] - coarse[0]
    fine = np.linspace(coarse[j] - 2 * step, coarse[j] + 2 * step, 4 * config.SYNC_FINE_STEPS + 1)
    Rf = np.array([residuals(d) for d in fine])
    Hf = _huber_sq(np.nan_to_num(Rf, nan=1e6), c)  # (fine, frames)

    def vertex(cost: np.ndarray) -> tuple[float, float, float] | None:
        k = int(np.argmin(cost))
        if k == 0 or k == len(cost) - 1:
            return None
        w = config.SYNC_FINE_STEPS // 2
        sl = slice(max(k - w, 0), min(k + w + 1, len(cost)))
        got = _parabola_vertex(fine[sl] - fine[k], cost[sl])
        if got is None:
            return None
        return fine[k] + got[0], got[1], got[2]

    cost = Hf.mean(axis=1)
    best = vertex(cost)
    if best is None:
        return None
    d0, a, cmin = best
    sigma_curv = float(np.sqrt(max(cmin, 1e-30) / ((n - 1) * a)))
    rng = np.random.default_rng(seed)
    boots = []
    for _ in range(config.SYNC_BOOTSTRAP):
        w = np.bincount(rng.integers(0, n, n), minlength=n)[inverse].astype(np.float64)
        b = vertex(Hf @ w / w.sum())
        if b is not None:
            boots.append(b[0])
    sigma_boot = float(np.std(boots, ddof=1)) if len(boots) >= 10 else float("inf")
    sigma = max(sigma_curv, sigma_boot)
    out = OffsetEstimate(
        offset_s=float(d0), uncertainty_s=sigma, curvature_sigma_s=sigma_curv,
        bootstrap_sigma_s=sigma_boot, frames=n, residual_px=float("nan"),
        residual_zero_px=float(np.nanmedian(residuals(0.0))),
        grid_s=np.concatenate([coarse, fine]), cost=np.concatenate([_huber_sq(np.nan_to_num(R, nan=1e6), c).mean(axis=1), cost]),
        interpolation_offset_s=float(d0), interpolation_sigma_s=sigma,
    )
    if joint and np.isfinite(sigma):
        # the path starts from the interpolation's triangulation at its offset
        start = triangulate(calib, uvl, interp(tl - d0)).X_left
        keep = np.all(np.isfinite(start), axis=1)
        ml = np.ones(len(t_left), bool) if measured_left is None else np.asarray(measured_left, dtype=bool)
        mr = np.ones(len(t_right), bool) if measured_right is None else np.asarray(measured_right, dtype=bool)
        fit = fit_offset(calib, t_left[ml], uv_left[ml], t_right[mr], uv_right[mr], (tl[keep], start[keep]),
                         float(d0), sigma, period_s, search_s=search)
        if fit is not None:
            out.offset_s, out.uncertainty_s, out.method, out.fit = fit.offset_s, fit.sigma_s, "joint fit", fit
    out.residual_px = float(np.nanmedian(residuals(out.offset_s)))
    return out


def needs_alignment(flight) -> bool:
    """Whether the flight's cameras are compared at aligned times (``sync`` is ``"estimate"``
    or an offset): then :func:`throwcli.detect.flight.detect_flight` detects twice, the
    second time with :func:`right_shifts`."""
    time = getattr(flight.settings, "time", None)
    return time is not None and time.active and time.sync != "hardware"


def right_shifts(flight, results: list, offset_s: float) -> dict[int, tuple[float, float]]:
    """How far each frame's right centre moves between the right camera's exposure and the
    left camera's, from a first detection's right track.

    The right image of frame ``k`` shows the ball at right-clock time ``tR[k]``; the left
    image at ``tL[k]``, which is right-clock ``tL[k] - offset``. The shift is the right track's
    value at ``tL[k] - offset`` minus its value at ``tR[k]``, the track being a least-squares
    quadratic in time through the first pass's right centres within ``SYNC_SHIFT_FRAMES``
    frames (at least three; else through all of them). The centres are those of frames with
    a pair (ok, low confidence, or rejected by the stereo check: a clock offset is what makes
    a good pair fail it), without those off their track (:func:`track_outliers`).

    Parameters
    ----------
    flight : throwcli.io.flight.Flight
    results : list of FrameResult
        The first detection, in frame order.
    offset_s : float
        The right camera's clock offset, s.

    Returns
    -------
    dict
        frame -> ``(du, dv)`` px for every frame of ``results`` (empty with fewer than three
        right centres), for :meth:`throwcli.detect.frame.FrameDetector.set_right_shifts`.
    """
    time = flight.settings.time
    frames = np.array([r.frame for r in results], dtype=np.int64)
    if not len(frames):
        return {}
    tL = time.exposure_times("left", frames, flight.fps)
    tR = time.exposure_times("right", frames, flight.fps)
    paired = ("ok", STATUS_LOW_CONFIDENCE, "stereo_mismatch", "off_track")
    has = np.array([r.status in paired and r.uv_right is not None for r in results])
    if np.count_nonzero(has) < 3:
        return {}
    f, t = frames[has], tR[has]
    uv = np.array([r.uv_right for r, h in zip(results, has) if h], dtype=np.float64)
    bad, _ = track_outliers(t, uv, f)
    f, t, uv = f[~bad], t[~bad], uv[~bad]
    if len(f) < 3:
        return {}
    scale = 1.0 / flight.fps
    reach = config.SYNC_SHIFT_FRAMES

    def fit(near: np.ndarray, t0: float):
        # quadratic (a line with two points) about t0, in frame periods for conditioning
        x = (t[near] - t0) / scale
        A = np.vander(x, min(len(near), 3), increasing=True)
        return np.linalg.lstsq(A, uv[near], rcond=None)[0]

    every = np.arange(len(f))
    out = {}
    for k in range(len(frames)):
        near = np.flatnonzero(np.abs(f - frames[k]) <= reach)
        if len(near) < 3:
            near = every
        c = fit(near, tR[k])
        x = (tL[k] - offset_s - tR[k]) / scale
        d = c[1] * x + (c[2] * x * x if len(c) > 2 else 0.0)
        out[int(frames[k])] = (float(d[0]), float(d[1]))
    return out


def synchronise(flight, results: list) -> SyncResult | None:
    """Apply the flight's time model to detected frames (in place): ``t`` from the left
    camera's timestamps, and, unless ``sync = "hardware"``, every ok frame's position
    triangulated from its left centre and the right centre interpolated to the left
    camera's time (the offset from flight.toml, or estimated: :func:`estimate_offset`).

    Parameters
    ----------
    flight : throwcli.io.flight.Flight
    results : list of FrameResult
        In frame order (``detect_flight``'s).

    Returns
    -------
    SyncResult or None
        None when the flight has no time model beyond ``t = frame / fps`` with simultaneous
        cameras: then nothing is touched.
    """
    time = getattr(flight.settings, "time", None)
    if time is None or not time.active or not results:
        return None
    from throwcli.detect.quality import FrameQuality, geometry
    from throwcli.stages.stereo import StereoRig

    frames = np.array([r.frame for r in results], dtype=np.int64)
    tL = time.exposure_times("left", frames, flight.fps)
    tR = time.exposure_times("right", frames, flight.fps)
    for r, t in zip(results, tL - tL[0]):
        r.t = float(t)
    sync = time.sync
    if sync == "hardware":
        return SyncResult("hardware", 0.0)
    # ok frames, and those the stereo check found inconsistent before the cameras were aligned
    # (a clock offset is exactly what makes a right pair miss the epipolar line)
    retry = f"stereo check: {Verdict.INCONSISTENT.word}"
    ok = np.array([(r.ok or (r.status == STATUS_LOW_CONFIDENCE and r.message == retry))
                   and r.uv_left is not None and r.uv_right is not None and r.left is not None and r.right is not None
                   for r in results])
    out = SyncResult("fixed" if sync != "estimate" else "estimate", 0.0 if sync == "estimate" else float(sync))
    if not ok.any():
        return out
    uvl = np.array([r.uv_left for r, o in zip(results, ok) if o], dtype=np.float64)
    uvr = np.array([r.uv_right for r, o in zip(results, ok) if o], dtype=np.float64)
    fr, tl, tr = frames[ok], tL[ok], tR[ok]
    period = 1.0 / flight.fps
    calib = flight.calibration
    # a wrong circle in one camera would bend that camera's interpolated track, and so the
    # positions of its neighbours too: such centres are replaced by their track's value
    bad_l, uvl_clean = track_outliers(tl, uvl, fr)
    bad_r, uvr_clean = track_outliers(tr, uvr, fr)
    out.outliers = int(np.count_nonzero(bad_l | bad_r))
    if sync == "estimate":
        est = estimate_offset(calib, tl, uvl_clean, fr, tr, uvr_clean, fr, period, measured_left=~bad_l, measured_right=~bad_r)
        if est is None:
            out.warnings.append(f"{flight.path}: sync = 'estimate' found no clock offset ({int(ok.sum())} ok frames; "
                                f"at least {config.SYNC_MIN_FRAMES} with neighbours are needed); the stamps are used as they are")
        else:
            out.offset_s, out.uncertainty_s, out.estimate = est.offset_s, est.uncertainty_s, est
            if abs(est.offset_s) > 0.9 * config.SYNC_SEARCH_PERIODS * period:
                out.warnings.append(f"{flight.path}: the estimated offset {est.offset_s * 1e3:+.3f} ms lies at the edge of the search "
                                    f"(±{config.SYNC_SEARCH_PERIODS:g} frame periods): the stamps may be off by whole frames")
    interp = track_interpolator(tr, uvr_clean, fr, reach_s=0.5 * period)
    uvr_at = interp(tl - out.offset_s)
    rig = StereoRig(calib)
    ball = flight.settings.ball_radius_m
    for i, r in enumerate(r for r, o in zip(results, ok) if o):
        if bad_l[i]:
            # the left centre is this frame's position: one off its track is not trusted
            r.status, r.message = STATUS_LOW_CONFIDENCE, "left centre off the left camera's track (sync)"
        u = uvr_at[i]
        if not np.isfinite(u[0]):
            r.status, r.message = "triangulation_failed", "no right centre at the left camera's time (sync)"
            r.X_left = r.X_world = None
            out.dropped += 1
            continue
        p = rig.triangulate_one(float(uvl[i, 0]), float(uvl[i, 1]), float(u[0]), float(u[1]), "dlt", ball)
        r.X_left, r.X_world, r.residual = p.X_left, (p.X_world if p.X_world is not None else p.X_left), p.residual
        if r.quality is not None:
            res, ratio, expected = geometry(calib, p.X_left, (tuple(uvl[i]), (float(u[0]), float(u[1]))),
                                            (r.left.r, r.right.r), ball, True)
            r.quality = FrameQuality(r.quality.support, res, ratio, expected)
            if not r.ok and not bad_l[i] and p.residual <= config.STEREO_MAX_RESIDUAL_PX and r.quality.weak() is None:
                # consistent once aligned in time: the evidence earns ok after all
                r.status, r.message, r.verdict = "ok", None, Verdict.CONSISTENT
                out.recovered += 1
        out.frames += 1
    return out
