"""Physics check of a 3-D track: does the ball fall with gravity?

A free ball accelerates at g = 9.81 m/s^2 along -z of the world frame, plus the air's drag
and Magnus lift. A track whose fitted acceleration is far from that was measured or labelled
wrongly, and the way it is off names the likely cause:

- ``|a| ~ 1000 g`` (or ``100 g``): positions in millimetres (centimetres), not metres;
- direction far from -z: a garbled world transform, or positions in left-camera coordinates;
- magnitude ``r g`` along -z: a wrong frame rate. Times are ``frame / fps``, so an fps that is
  ``f`` times the true one scales every time by ``1/f`` and the acceleration by ``f^2``:
  ``f = sqrt(r)``;
- a large residual or many outliers about the best parabola: a noisy track, false
  detections, or a camera sync offset (the two cameras seeing the ball at different times).

The fit is a quadratic per world axis over time, made robust to false detections by a
least-median-of-squares start over point triples (the residual of a point is its 3-D
distance from the curve, since a false detection is off in every axis) and least-squares
refits on the inliers.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from throwcli import config
from throwcli.errors import ParameterError

#: Fewer finite positions than this cannot give an acceleration worth checking.
MIN_POINTS = 8
#: Bound on the air's acceleration per squared speed, 1/m: rho A (Cd_max + CL_max) / (2 m)
#: for the tennis ball of :mod:`throwcli.config`, with Cd up to 0.8 (0.55 nominal; worn or
#: fluffy balls reach 0.7) and the Magnus lift coefficient's ceiling C_L <= 0.5 of the
#: simulator's model (C_L = 1 / (2 + v / (r w))). Drag and lift are perpendicular, so adding
#: them is a safe over-estimate: at the thesis's 5.3 m/s that is 1.3 m/s^2 (13 % of g).
AERO_PER_V2 = (config.AIR_DENSITY_KG_M3 * math.pi * config.BALL_RADIUS_M**2
               / (2.0 * config.BALL_MASS_KG) * (0.8 + 0.5))
#: Always-allowed deviation, m/s^2: a 110 fps track's per-frame rounding and the quadratic
#: model's error for a drag that changes along the flight.
FLOOR_M_S2 = 0.3
#: The fit's own uncertainty is allowed at this many standard deviations.
SIGMA_K = 3.0
#: An acceleration known worse than this fraction of g (at SIGMA_K) is not a check.
MAX_UNCERTAINTY_G = 0.5
#: Residual RMS about the robust fit above which a track is noisy, metres. Detection's own
#: 3-D error is ~1 mm (5 mm in clutter); 20 mm means jumps between wrong candidates.
MAX_RESIDUAL_M = 0.020
#: Per-axis noise assumed at least, metres: residuals within 3.6 times this are never outliers.
NOISE_FLOOR_M = 0.001
#: Fraction of points that may be outliers of the fit before the track counts as noisy.
MAX_OUTLIER_FRACTION = 0.25
#: Unit scales tried (metres, centimetres, millimetres) and their names.
UNIT_SCALES = ((1.0, "metres"), (100.0, "centimetres"), (1000.0, "millimetres"))
_SYMBOL = {"metres": "m", "centimetres": "cm", "millimetres": "mm"}
#: Coordinates beyond this (any unit) or tracks longer than this are absurd, not fitted.
MAX_COORDINATE = 1e9
MAX_DURATION_S = 3600.0
MIN_DURATION_S = 1e-4  # a hundredth of a 110 fps frame: times this close are a corrupt clock
_TRIPLES = 300  # LMedS start: enough random triples to hit an all-inlier one at 50 % outliers


@dataclass(frozen=True)
class GravityCheck:
    """The outcome of :func:`check_gravity`.

    Attributes
    ----------
    acceleration : tuple of float
        Fitted acceleration (ax, ay, az) in the input's units per s^2.
    magnitude : float
        Its norm.
    angle_deg : float
        Angle between it and -z, degrees (NaN when it is zero or not fitted).
    sigma : float
        Standard deviation of the fitted acceleration (norm of the per-axis ones).
    tolerance : float
        Allowed deviation from g (air + fit uncertainty + floor), m/s^2.
    residual_rms : float
        RMS 3-D distance of the inliers from the fitted parabola, input units.
    n_points : int
        Finite positions used.
    n_inliers : int
        Positions the robust fit kept.
    verdict : str
        ``ok`` (consistent with gravity), ``off`` (far from it: see ``reason``) or
        ``too_few`` (too few points, or too short or noisy a track to tell).
    reason : str
        One line: the fitted numbers and, when off, the likely cause.
    fps_factor : float or None
        When the cause is the frame rate: how many times too high the fps is (< 1: too low).
    """

    acceleration: tuple[float, float, float]
    magnitude: float
    angle_deg: float
    sigma: float
    tolerance: float
    residual_rms: float
    n_points: int
    n_inliers: int
    verdict: str
    reason: str
    fps_factor: float | None = None


def _design(t: np.ndarray) -> np.ndarray:
    return np.stack([np.ones_like(t), t, t * t], axis=1)


def _lstsq(X: np.ndarray, P: np.ndarray) -> np.ndarray:
    return np.linalg.lstsq(X, P, rcond=None)[0]


def _lmeds(X: np.ndarray, P: np.ndarray) -> np.ndarray:
    """Least-median-of-squares start: the exact parabola through the best of random triples."""
    n = len(X)
    rng = np.random.default_rng(0)  # deterministic: the same track always gets the same check
    best, best_med = None, np.inf
    for _ in range(_TRIPLES):
        idx = rng.choice(n, 3, replace=False)
        Xs = X[idx]
        if abs(np.linalg.det(Xs)) < 1e-9:  # times nearly coincide (t is scaled to [-0.5, 0.5])
            continue
        C = np.linalg.solve(Xs, P[idx])
        med = np.median(np.linalg.norm(P - X @ C, axis=1))
        if med < best_med:
            best, best_med = C, med
    return _lstsq(X, P) if best is None else best


def _refine(X: np.ndarray, P: np.ndarray, C: np.ndarray, floor: float) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares refits on the inliers of ``C``; (coefficients, inlier mask)."""
    inl = np.ones(len(X), bool)
    for _ in range(5):
        r = np.linalg.norm(P - X @ C, axis=1)
        # the 3-D distance of Gaussian noise of sigma per axis has median 1.54 sigma and a
        # 99.5 % quantile of 3.6 sigma; the floor (a detection's own noise) keeps a smooth
        # track, whose residuals are the quadratic model's error for drag, whole
        sigma = max(np.median(r[inl]) / 1.54, floor)
        new = r <= 3.6 * sigma
        if new.sum() < 4:
            break
        C = _lstsq(X[new], P[new])
        if np.array_equal(new, inl):
            break
        inl = new
    return C, inl


def _tolerance(v_rms: float, sigma: float, scale: float) -> float:
    # the air's share scales with v^2 in metres, i.e. v_rms^2 / scale in the input's units
    return AERO_PER_V2 * (v_rms / scale) ** 2 + SIGMA_K * sigma / scale + FLOOR_M_S2


def check_gravity(t, positions, world: bool = True, fps: float | None = None) -> GravityCheck:
    """Fit the acceleration of a track and compare it with gravity (9.81 m/s^2 along -z).

    Parameters
    ----------
    t : array_like (n,)
        Times in seconds (``frame / fps``).
    positions : array_like (n, 3)
        Positions (x, y, z); rows with a NaN (frames without a detection) are skipped.
    world : bool
        True when the positions are in the world frame (z up): the direction is checked.
        False (left-camera coordinates): only the magnitude is.
    fps : float, optional
        The frame rate the times came from; a frame-rate verdict then names the implied one.

    Returns
    -------
    GravityCheck
        Verdict ``ok``, ``off`` (with the likely cause in ``reason``) or ``too_few``.

    Raises
    ------
    ParameterError
        When ``t`` and ``positions`` do not have matching shapes (n,) and (n, 3), or ``fps``
        is not a positive finite number.
    """
    t = np.asarray(t, dtype=np.float64).ravel()
    P = np.asarray(positions, dtype=np.float64)
    if P.ndim != 2 or P.shape[1] != 3 or P.shape[0] != t.size:
        raise ParameterError("positions", f"must be (n, 3) with n = len(t) = {t.size}; got shape {P.shape}")
    if fps is not None and not (math.isfinite(fps) and fps > 0):
        raise ParameterError("fps", f"must be a positive finite number; got {fps}")
    g = config.GRAVITY_M_S2
    keep = np.isfinite(t) & np.isfinite(P).all(axis=1)
    t, P = t[keep], P[keep]
    n = int(t.size)
    nan3 = (math.nan, math.nan, math.nan)
    if n < MIN_POINTS or np.ptp(t) <= MIN_DURATION_S:
        why = f"too few to check gravity (need {MIN_POINTS})" if n < MIN_POINTS else f"spanning {np.ptp(t):.3g} s: too short to check gravity"
        return GravityCheck(nan3, math.nan, math.nan, math.nan, math.nan, math.nan, n, 0, "too_few",
                            f"{n} positions: {why}")
    big = float(np.abs(P).max())
    if big > MAX_COORDINATE or np.ptp(t) > MAX_DURATION_S:
        # squares of such values overflow; no flight in a room is 1e9 m (or mm) wide or a day long
        return GravityCheck(nan3, math.nan, math.nan, math.nan, math.nan, math.nan, n, 0, "off",
                            f"positions up to {big:.3g} over {np.ptp(t):.3g} s: not a ball flight "
                            "(units, or a corrupt track)")
    # centre and scale time and positions for a well-conditioned fit
    t0, ts = t.mean(), np.ptp(t)
    p0 = P.mean(axis=0)
    tn = (t - t0) / ts
    X = _design(tn)
    C = _lmeds(X, P - p0)
    # the unit scale (metres, cm, mm): the one that brings the start's |a| nearest g
    mag0 = float(np.linalg.norm(2.0 * C[2] / ts**2))
    scale, unit = UNIT_SCALES[0]
    if mag0 > 0:
        scale, unit = min(UNIT_SCALES, key=lambda su: abs(math.log(mag0 / (su[0] * g))))
    C, inl = _refine(X, P - p0, C, NOISE_FLOOR_M * scale)
    X = X[inl]
    m = int(inl.sum())
    res = (P - p0)[inl] - X @ C
    a = 2.0 * C[2] / ts**2
    dof = max(m - 3, 1)
    cov = np.linalg.pinv(X.T @ X)
    sig_axis = np.sqrt((res**2).sum(axis=0) / dof * cov[2, 2]) * 2.0 / ts**2
    sigma = float(np.linalg.norm(sig_axis))
    resid = float(np.sqrt((res**2).sum(axis=1).mean()))
    v = (C[1][None, :] + 2.0 * C[2][None, :] * tn[inl, None]) / ts
    v_rms = float(np.sqrt((v**2).sum(axis=1).mean()))
    mag = float(np.linalg.norm(a))
    angle = float(np.degrees(np.arccos(np.clip(-a[2] / mag, -1.0, 1.0)))) if mag > 0 else math.nan
    acc = (float(a[0]), float(a[1]), float(a[2]))

    tol = _tolerance(v_rms, sigma, scale)

    def result(verdict: str, reason: str, factor: float | None = None) -> GravityCheck:
        return GravityCheck(acc, mag, angle, sigma, tol, resid, n, m, verdict, reason, factor)

    head = f"|a| = {mag / scale:.2f} m/s^2" + (f" ({mag:.4g} {_SYMBOL[unit]}/s^2)" if scale != 1.0 else "")
    head += f", {angle:.0f} deg from -z" if world and math.isfinite(angle) else ""
    out_frac = 1.0 - m / n
    # an acceleration this uncertain says nothing (a short track: sigma_a ~ noise / T^2);
    # checked before the residuals, which a few points cannot tell from a bent parabola
    if SIGMA_K * sigma / scale > MAX_UNCERTAINTY_G * g:
        return result("too_few", f"{head} +- {sigma / scale:.1f} m/s^2: too short or noisy a track to check gravity")
    if resid / scale > MAX_RESIDUAL_M or out_frac > MAX_OUTLIER_FRACTION:
        return result("off", f"{head}; residual {1000 * resid / scale:.1f} mm RMS, {n - m} of {n} points off the "
                             "parabola: noisy track, false detections or a camera sync offset")
    a_s = a / scale
    dev_vec = float(np.linalg.norm(a_s - np.array([0.0, 0.0, -g]))) if world else abs(mag / scale - g)
    dev_mag = abs(mag / scale - g)
    if scale != 1.0 and dev_mag <= tol:
        extra = " (and not along -z: check the world transform too)" if world and dev_vec > tol else ""
        return result("off", f"{head}: about {scale:.0f} g, positions are likely in {unit}, not metres{extra}")
    if dev_vec <= tol:
        return result("ok", f"{head}, within {tol:.1f} m/s^2 of g")
    ratio = mag / scale / g
    if ratio < 0.05:
        return result("off", f"{head}: no measurable fall: not a free flight, or times far too long (fps?)")
    if world and dev_vec > tol and (dev_mag <= tol or angle > 30.0):
        d = a_s / max(np.linalg.norm(a_s), 1e-300)
        return result("off", f"{head}: gravity points along ({d[0]:+.2f}, {d[1]:+.2f}, {d[2]:+.2f}), not -z: "
                             "a wrong world transform, or positions in left-camera coordinates")
    f = math.sqrt(ratio)
    implied = f" (the data fit {fps / f:.4g} fps, not {fps:.4g})" if fps is not None else ""
    way = "high" if f > 1 else "low"
    units = f", positions likely in {unit}" if scale != 1.0 else ""
    return result("off", f"{head} = {ratio:.2f} g: the frame rate is likely {max(f, 1 / f):.2f}x too {way}{implied}"
                         f"{units}",
                  factor=f)
