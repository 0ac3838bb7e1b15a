"""The flight's own trajectory as evidence (beyond the thesis): the last pass of
:func:`throwcli.detect.flight.detect_flight`.

A recorded flight is detected after the fact, so every frame has neighbours on both sides.
A thrown ball's path is smooth over a few frames (gravity and drag change its velocity by
centimetres per second per frame; a bounce is one frame's kink), so a quadratic in time
fitted to the ``ok`` positions around a frame, leaving the frame itself out, says where the
ball was to about a millimetre (:func:`predictions`: both sides, then each side alone, so
that a frame beside a bounce has a fit that does not straddle it). Two things follow:

- an ``ok`` frame further than :data:`~throwcli.config.TRAJ_DEMOTE_M` from every such fit
  (or, beside too few neighbours for a curve, :data:`~throwcli.config.TRAJ_DEMOTE_PAIR_M`
  from the line through its two nearest, :func:`pair_prediction`) was fitted to something
  else (a distractor beside the ball, a camouflaged rim's wrong arc): it is redone as below
  and reported ``low_confidence`` unless the redo agrees with the curve;
- a frame that is not ``ok`` (no consistent pair, weak evidence) within reach of the curve
  is redone: detected again with the curve's position as its prior (radius window, gate and
  track test), with the background and then without it at low thresholds
  (:data:`~throwcli.config.GUIDED_CANNY`), each followed, if it fails and the curve has
  points on both sides of the frame, by a fit at the curve's circles with the radius fixed
  (:meth:`~throwcli.detect.frame.FrameDetector.fit_at`). A redo becomes ``ok`` only when it
  is stereo-consistent with edge support and within :data:`~throwcli.config.TRAJ_ACCEPT_M`
  of a two-sided curve (:data:`~throwcli.config.TRAJ_ACCEPT_ONE_SIDED_M` of an
  extrapolation).

The curve vouches only where it is good: a frame is redone only where its ``ok`` neighbours
lie within :data:`~throwcli.config.TRAJ_MAX_SCALE_M` (median) of their own leave-one-out
curve (a far, small ball's depth noise makes the curve no better than the detections), and
redone frames never extend it (an extrapolation chained from redone frames drifts onto
whatever lies ahead of the ball). The thresholds were chosen on the randomized suite's
tuning seeds (docs/accuracy.md), never on its held-out seeds.
"""

from __future__ import annotations

import numpy as np

from throwcli import config
from throwcli.detect.frame import STATUS_LOW_CONFIDENCE

#: positions of the fit per side of the frame, frames
_SIDE = 4


def _quad(f: np.ndarray, X: np.ndarray, g: int) -> np.ndarray | None:
    """A quadratic (linear with 3 points or fewer) per coordinate in ``f - g``, at ``g``,
    with one robust refit without the worst point when it stands out."""
    n = f.size
    if n < 3:
        return None
    x = (f - g).astype(np.float64)
    deg = 2 if n >= 4 else 1
    A = np.vander(x, deg + 1)
    coef, *_ = np.linalg.lstsq(A, X, rcond=None)
    if n >= 6:
        res = np.linalg.norm(A @ coef - X, axis=1)
        worst = int(np.argmax(res))
        med = float(np.median(res))
        if res[worst] > max(3.0 * med, config.TRAJ_ROBUST_M):
            keep = np.arange(n) != worst
            coef, *_ = np.linalg.lstsq(A[keep], X[keep], rcond=None)
    return coef[-1].copy()


def predictions(f_ok: np.ndarray, X_ok: np.ndarray, g: int) -> list[np.ndarray]:
    """Where the trajectory of the ``ok`` positions ``X_ok`` (at frames ``f_ok``, increasing)
    puts the ball at frame ``g``, leaving ``g`` itself out: the two-sided fit, then the
    before-only and after-only fits (each only where its points lie close enough in time).

    Parameters
    ----------
    f_ok : (n,) int
    X_ok : (n, 3)
    g : int

    Returns
    -------
    list of (3,) arrays
        Empty when no fit reaches ``g`` (the frame is outside the trajectory or beside a gap).
    """
    before, after, near_b, near_a = _neighbours(f_ok, g)
    out = []
    if near_b and near_a and before.size + after.size >= 4:
        idx = np.concatenate([before, after])
        p = _quad(f_ok[idx], X_ok[idx], g)
        if p is not None:
            out.append(p)
    for idx, near in ((before, near_b), (after, near_a)):
        if near and idx.size >= _SIDE:
            p = _quad(f_ok[idx], X_ok[idx], g)
            if p is not None:
                out.append(p)
    return out


def _neighbours(f_ok: np.ndarray, g: int):
    """The fit's points before and after frame ``g`` (indices into ``f_ok``, at most
    ``_SIDE`` each, within ``TRAJ_MAX_GAP * _SIDE`` frames) and whether each side's nearest
    lies within :data:`~throwcli.config.TRAJ_MAX_GAP` frames."""
    max_gap = config.TRAJ_MAX_GAP
    lo = int(np.searchsorted(f_ok, g, side="left"))
    hi = int(np.searchsorted(f_ok, g, side="right"))
    before = np.arange(max(0, lo - _SIDE), lo)
    after = np.arange(hi, min(f_ok.size, hi + _SIDE))
    before = before[g - f_ok[before] <= max_gap * _SIDE]
    after = after[f_ok[after] - g <= max_gap * _SIDE]
    near_b = bool(before.size) and g - f_ok[before[-1]] <= max_gap
    near_a = bool(after.size) and f_ok[after[0]] - g <= max_gap
    return before, after, near_b, near_a


def _two_sided(f_ok: np.ndarray, g: int) -> bool:
    """Whether :func:`predictions`' first fit at ``g`` has points on both sides."""
    before, after, near_b, near_a = _neighbours(f_ok, g)
    return bool(near_b and near_a and before.size + after.size >= 4)


def _demote(r, why: str) -> None:
    r.status = STATUS_LOW_CONFIDENCE
    r.message = why


def pair_prediction(f_ok: np.ndarray, X_ok: np.ndarray, g: int) -> np.ndarray | None:
    """The straight line through the two ``ok`` positions nearest frame ``g`` (within
    :data:`~throwcli.config.TRAJ_PAIR_REACH` frames, ``g`` left out), at ``g``: the only
    test a frame beside too few neighbours for a curve gets (a run of detections of
    something else jumps by far more than a ball's curvature over a few frames)."""
    reach = config.TRAJ_PAIR_REACH
    near = np.flatnonzero((np.abs(f_ok - g) <= reach) & (f_ok != g))
    if near.size < 2:
        return None
    near = near[np.argsort(np.abs(f_ok[near] - g), kind="stable")[:2]]
    (fa, fb), (Xa, Xb) = f_ok[near], X_ok[near]
    return Xa + (Xb - Xa) * ((g - fa) / (fb - fa))


def trajectory_pass(det, results: list, flight, images: dict | None, input_statuses) -> int:
    """Judge and redo frames against the flight's trajectory (in place); see the module.

    Parameters
    ----------
    det : FrameDetector
        The flight's detector (its track is reset for every frame redone).
    results : list of FrameResult
        One per frame, in time order (after the forward and backward passes).
    flight : Flight
    images : dict or None
        The flight's loaded subimages (frame -> (left, right)); None: load them.
    input_statuses : set of str
        Statuses of frames with an input problem (never redone).

    Returns
    -------
    int
        How many frames changed.
    """
    ok = [i for i, r in enumerate(results) if r.ok and r.X_left is not None]
    if len(ok) < config.TRAJ_MIN_OK:
        return 0
    f_all = np.array([results[i].frame for i in ok], dtype=np.int64)
    X_all = np.array([results[i].X_left for i in ok], dtype=np.float64)
    # ok frames off the curve of the others
    suspect = set()
    dev = np.full(len(ok), np.nan)  # each ok frame's distance from its neighbours' curve
    for k, i in enumerate(ok):
        keep = np.arange(len(ok)) != k
        preds = predictions(f_all[keep], X_all[keep], int(f_all[k]))
        if preds:
            dev[k] = min(float(np.linalg.norm(X_all[k] - p)) for p in preds)
            if dev[k] > config.TRAJ_DEMOTE_M:
                suspect.add(i)
            continue
        p = pair_prediction(f_all[keep], X_all[keep], int(f_all[k]))
        if p is not None and float(np.linalg.norm(X_all[k] - p)) > config.TRAJ_DEMOTE_PAIR_M:
            suspect.add(i)
    clean = [k for k, i in enumerate(ok) if i not in suspect]
    f_ok, X_ok, dev_ok = f_all[clean], X_all[clean], dev[clean]
    if f_ok.size < config.TRAJ_MIN_OK:
        # too few trusted frames to redo anything from; the suspects stay suspect
        for i in suspect:
            _demote(results[i], "off the trajectory of the other ok frames")
        return len(suspect)
    changed = 0
    # the curve is the trusted frames' only: a redone frame never extends it (chained
    # extrapolation drifts onto whatever lies ahead of the ball)
    for idx, r in enumerate(results):
        fr = r.frame
        if r.ok and idx not in suspect:
            continue
        if r.problem is not None or r.status in input_statuses:
            continue
        preds = predictions(f_ok, X_ok, int(fr))
        if not preds:
            if idx in suspect:
                _demote(r, "its neighbours' positions disagree with it")
                changed += 1
            continue
        p = preds[0]
        # a curve from one side extrapolates: its error grows with the distance, so what
        # it alone vouches for must agree more closely, and it never sets the circles'
        # radius (a fit at an extrapolated depth's radius settles where that depth is)
        both = _two_sided(f_ok, int(fr))
        accept = config.TRAJ_ACCEPT_M if both else config.TRAJ_ACCEPT_ONE_SIDED_M
        # where the neighbours scatter about their own curve (a far, small ball: depth
        # noise of millimetres) the curve is no better than they are: it vouches for nothing
        near = np.abs(f_ok - fr) <= config.TRAJ_MAX_GAP * 2
        scale = np.nanmedian(dev_ok[near]) if np.any(near & np.isfinite(dev_ok)) else np.nan
        if not scale <= config.TRAJ_MAX_SCALE_M:
            if idx in suspect:
                _demote(r, "off the trajectory of the other ok frames")
                changed += 1
            continue
        left, right = images[fr] if images is not None else flight.load_pair(fr)
        new = None
        # with the background first (its gate), then without it at low thresholds around
        # the curve's circles (a ball as bright as what is behind it leaves no foreground)
        for background in (True, False) if det.backgrounds is not None else (False,):
            det.reset()
            b = det.detect_at(fr, left, right, p, background=background)
            if b.ok and float(np.linalg.norm(b.X_left - p)) <= accept:
                new = b
                break
            a = det.fit_at(fr, p) if both else None
            if a is not None and float(np.linalg.norm(a.X_left - p)) <= accept:
                new = a
                break
        if new is not None:
            results[idx] = new
            changed += 1
        elif idx in suspect:
            dist = min(float(np.linalg.norm(r.X_left - q)) for q in preds)
            _demote(r, f"{dist * 1000:.0f} mm off the flight's trajectory")
            changed += 1
    det.reset()
    return changed
