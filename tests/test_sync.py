"""Unsynchronised stereo (throwcli/detect/sync.py, throwcli/simulate/timing.py).

The fast tests project a known ballistic path through the bundled calibration with plain
numpy (the pinhole model with OpenCV's five distortion coefficients) at each camera's own
capture times and check that the clock offset is found; one end-to-end run renders a short
flight with a 1 ms offset and jitter and detects it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from throwcli.detect.sync import estimate_offset, synchronise, track_interpolator
from throwcli.io.flight import load_flight

ROOT = Path(__file__).resolve().parents[1]
FLIGHT = ROOT / "flights" / "sample_clutter"
FPS = 110.0
G = np.array([0.0, 0.0, -9.81])


def _project(cam, X_cam: np.ndarray) -> np.ndarray:
    # OpenCV's pinhole model, written out: k1, k2, p1, p2, k3 (the bundled calibration's)
    D = np.zeros(5)
    D[: min(5, cam.D.size)] = cam.D[:5]
    assert not np.any(cam.D[5:]), "the reference projection covers five coefficients"
    k1, k2, p1, p2, k3 = D
    x = X_cam[:, 0] / X_cam[:, 2]
    y = X_cam[:, 1] / X_cam[:, 2]
    r2 = x * x + y * y
    radial = 1 + k1 * r2 + k2 * r2**2 + k3 * r2**3
    xd = x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x)
    yd = y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y
    K = cam.K
    return np.column_stack([K[0, 0] * xd + K[0, 1] * yd + K[0, 2], K[1, 1] * yd + K[1, 2]])


@pytest.fixture(scope="module")
def rig():
    flight = load_flight(FLIGHT)
    calib = flight.calibration
    truth = flight.truth
    P = truth.lookup(np.array([0, 1]))
    p0, v0 = P[0], (P[1] - P[0]) * FPS - 0.5 * G / FPS
    return calib, p0, v0


def _views(rig, times: np.ndarray, side: str, noise_px: float, rng) -> np.ndarray:
    calib, p0, v0 = rig
    Xw = p0 + v0 * times[:, None] + 0.5 * G * times[:, None] ** 2
    Xh = np.column_stack([Xw, np.ones(len(Xw))])
    Xl = (np.linalg.inv(calib.T_world_left) @ Xh.T).T[:, :3]
    X = Xl if side == "left" else Xl @ calib.R.T + calib.T
    cam = calib.left if side == "left" else calib.right
    return _project(cam, X) + rng.normal(0.0, noise_px, (len(times), 2))


@pytest.mark.parametrize("offset", [-2e-3, -0.5e-3, 0.0, 1e-3, 2e-3])
def test_offset_recovered_from_projected_tracks(rig, offset):
    rng = np.random.default_rng(int(abs(offset) * 1e6) + 1)
    n = 45
    frames = np.arange(n)
    t_left = frames / FPS + rng.normal(0, 20e-6, n)  # jittered, stamped exactly
    t_right = frames / FPS + rng.normal(0, 20e-6, n)
    uvl = _views(rig, t_left, "left", 0.05, rng)
    uvr = _views(rig, t_right + offset, "right", 0.05, rng)  # the right clock runs `offset` behind
    est = estimate_offset(rig[0], t_left, uvl, frames, t_right, uvr, frames, 1 / FPS)
    assert est is not None
    assert abs(est.offset_s - offset) < 20e-6, (est.offset_s, offset)
    assert 0 < est.uncertainty_s < 20e-6
    assert abs(est.offset_s - offset) < 4 * est.uncertainty_s + 2e-6
    assert est.residual_px < 0.2


def test_offset_ignores_false_detections(rig):
    rng = np.random.default_rng(7)
    n = 45
    frames = np.arange(n)
    t = frames / FPS
    uvl = _views(rig, t, "left", 0.05, rng)
    uvr = _views(rig, t + 1.5e-3, "right", 0.05, rng)
    uvl[[10, 25]] += [[12.0, -9.0], [-7.0, 15.0]]  # two false circles
    est = estimate_offset(rig[0], t, uvl, frames, t, uvr, frames, 1 / FPS)
    assert abs(est.offset_s - 1.5e-3) < 20e-6


def test_too_few_frames_gives_none(rig):
    rng = np.random.default_rng(3)
    frames = np.arange(5)
    t = frames / FPS
    est = estimate_offset(rig[0], t, _views(rig, t, "left", 0, rng), frames, t, _views(rig, t, "right", 0, rng), frames, 1 / FPS)
    assert est is None


def test_interpolator_follows_a_cubic_and_stops_at_gaps():
    frames = np.array([0, 1, 2, 3, 4, 5, 7, 8])
    t = frames / FPS
    uv = np.column_stack([1 + 2 * t - 3 * t**2 + 50 * t**3, 5 - t**2])
    at = track_interpolator(t, uv, frames)
    q = np.array([0.3, 2.5, 4.9]) / FPS
    ref = np.column_stack([1 + 2 * q - 3 * q**2 + 50 * q**3, 5 - q**2])
    np.testing.assert_allclose(at(q), ref, atol=1e-12)
    gap = at(np.array([6.0 / FPS]))  # frame 6 is missing: nothing across the dropout
    assert np.isnan(gap).all()
    assert np.isnan(at(np.array([-0.1 / FPS]))).all()  # no reach: nothing before the first sample
    assert np.isfinite(track_interpolator(t, uv, frames, reach_s=0.5 / FPS)(np.array([-0.1 / FPS]))).all()


class _Result:
    def __init__(self, frame):
        self.frame, self.t, self.status, self.uv_left, self.uv_right = frame, frame / FPS, "ok", (1.0, 2.0), (3.0, 4.0)


def test_no_time_model_touches_nothing():
    # today's flights (no timestamps.csv, no sync key): the hook returns None and leaves
    # every frame as detection made it
    flight = load_flight(FLIGHT)
    assert not flight.settings.time.active
    results = [_Result(f) for f in flight.frames[:5]]
    before = [vars(r).copy() for r in results]
    assert synchronise(flight, results) is None
    assert [vars(r) for r in results] == before


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    from throwcli.simulate import build_scene_cache, flight_rng, plan_flight
    from throwcli.simulate.flight import write_flight
    from throwcli.simulate.rig import build_rig
    from throwcli.simulate.timing import write_unsynced_flight

    out = tmp_path_factory.mktemp("sync")
    rig_ = build_rig()
    cache = build_scene_cache(rig_, 0, False)
    plan = plan_flight(rig_, flight_rng(0, 0), 48)
    write_flight(cache, plan, out / "synced", {"seed": 0, "flight": 0})
    write_unsynced_flight(cache, plan, out / "offset", {"seed": 0, "flight": 0}, offset_s=1e-3, jitter_s=20e-6, seed=1)
    return out


def test_end_to_end_offset_and_error(rendered):
    from throwcli.detect.flight import detect_flight, detection_errors

    ref = detect_flight(rendered / "synced")
    assert ref.summary.sync is None
    flight = load_flight(rendered / "offset")
    stamps = np.loadtxt(rendered / "offset" / "timestamps.csv", delimiter=",", skiprows=1, usecols=(0, 2))
    got = detect_flight(flight)
    s = got.summary.sync
    assert s is not None and s.mode == "estimate"
    assert s.estimate.method == "joint fit" and "(joint fit)" in s.line(), s.line()
    # on rendered detections (centre noise ~0.1 px) the offset is known to ~20 us (1 sigma):
    # the reported uncertainty must cover the error
    assert abs(s.offset_s - 1e-3) < max(3 * s.uncertainty_s, 20e-6) and s.uncertainty_s < 40e-6, s.line()
    e_ref = detection_errors(ref.tracks, ref_truth := load_flight(rendered / "synced").truth)
    e_got = detection_errors(got.tracks, flight.truth)
    assert ref_truth is not None and got.summary.ok >= ref.summary.ok - 2
    assert np.mean(e_got) <= 1.2 * np.mean(e_ref), (np.mean(e_got), np.mean(e_ref))
    # t is the left camera's (jittered) exposure time from its first frame
    left = stamps[::2, 1]
    np.testing.assert_allclose(got.tracks.t.to_numpy(), left - left[0], atol=1e-9)
    # without the estimate (the stamps taken as one clock) the error is several times larger
    toml = rendered / "offset" / "flight.toml"
    toml.write_text(toml.read_text().replace('sync = "estimate"', 'sync = "hardware"'))
    raw = detect_flight(rendered / "offset")
    assert np.median(detection_errors(raw.tracks, flight.truth)) > 3 * np.median(e_got)


def test_track_outliers_finds_wrong_circles_near_each_other(rig):
    """Two wrong circles two frames apart (as a cluttered right image gives) are both found,
    no good centre is, and the cleaned track is back on the true one."""
    from throwcli.detect.sync import track_outliers

    rng = np.random.default_rng(11)
    n = 40
    frames = np.arange(n)
    t = frames / FPS + rng.normal(0, 20e-6, n)
    true = _views(rig, t, "right", 0.0, rng)
    uv = true + rng.normal(0, 0.1, (n, 2))
    uv[[6, 9]] += [[9.0, -4.0], [-8.0, -6.0]]
    uv[n - 1] += [6.0, 5.0]  # and one at the end of the track
    bad, clean = track_outliers(t, uv, frames)
    assert set(np.flatnonzero(bad)) == {6, 9, n - 1}
    np.testing.assert_allclose(clean[[6, 9]], true[[6, 9]], atol=0.6)
    # extrapolated at the end: the cubic's noise gain there is ~8 (0.1 px noise)
    np.testing.assert_allclose(clean[n - 1], true[n - 1], atol=2.0)
    np.testing.assert_array_equal(clean[~bad], uv[~bad])


def test_no_outliers_on_a_clean_track(rig):
    from throwcli.detect.sync import track_outliers

    rng = np.random.default_rng(12)
    frames = np.concatenate([np.arange(0, 20), np.arange(22, 45)])  # with a dropout
    t = frames / FPS
    bad, _ = track_outliers(t, _views(rig, t, "left", 0.15, rng), frames)
    assert not bad.any()


def test_offset_found_across_a_dropout_in_one_track(rig):
    """A missing left frame splits the left track: a right frame whose shifted time falls in
    the gap must leave the cost's frame set, not give a cost that jumps with the offset."""
    rng = np.random.default_rng(5)
    n = 45
    frames = np.arange(n)
    t = frames / FPS
    uvr = _views(rig, t + 2e-3, "right", 0.05, rng)
    keep = frames != 10
    uvl = _views(rig, t, "left", 0.05, rng)
    est = estimate_offset(rig[0], t[keep], uvl[keep], frames[keep], t, uvr, frames, 1 / FPS)
    assert est is not None
    assert abs(est.offset_s - 2e-3) < 20e-6


class _Time:
    """A flight's time model as right_shifts reads it: per-camera capture times by frame."""

    active, sync = True, "estimate"

    def __init__(self, stamps):
        self.stamps = stamps

    def exposure_times(self, camera, frames, fps):
        return np.array([self.stamps[camera][int(f)] for f in frames])


def test_right_shifts_move_the_right_centre_to_the_left_time(rig):
    """The second pass's shift of each right centre is the right track's motion from its own
    exposure to the left one's (reference: the path projected at both times), also for the
    frames the first pass lost and at the flight's ends."""
    from types import SimpleNamespace

    from throwcli.detect.sync import right_shifts

    rng = np.random.default_rng(21)
    n, offset = 40, 1.7e-3
    frames = np.arange(n)
    tl = frames / FPS + rng.normal(0, 20e-6, n)
    tr = frames / FPS + rng.normal(0, 20e-6, n)  # right clock: exposed at tr + offset on the left's
    uvr = _views(rig, tr + offset, "right", 0.0, rng)  # what the right images show
    lost = {3, 4, 17, 30}
    results = [SimpleNamespace(frame=int(f), status="ok" if f not in lost else "stereo_mismatch" if f == 17 else "left_no_circle",
                               uv_right=tuple(uvr[f]) if f not in lost - {17} else None) for f in frames]
    results[25].uv_right = tuple(uvr[25] + [12.0, -9.0])  # a wrong circle: off the track, not used
    flight = SimpleNamespace(fps=FPS, settings=SimpleNamespace(time=_Time({"left": dict(zip(frames, tl)), "right": dict(zip(frames, tr))})))
    got = right_shifts(flight, results, offset)
    assert sorted(got) == list(frames)
    want = _views(rig, tl, "right", 0.0, rng) - uvr  # the right view at the left time, minus the image's
    shift = np.array([got[f] for f in frames])
    assert np.abs(want).max() > 2.0  # a shift the stereo check notices (1.7 ms of this throw)
    np.testing.assert_allclose(shift, want, atol=0.05)


@pytest.fixture(scope="module")
def cluttered(tmp_path_factory):
    from throwcli.simulate import build_scene_cache, flight_rng, plan_flight
    from throwcli.simulate.flight import write_flight
    from throwcli.simulate.rig import build_rig
    from throwcli.simulate.timing import write_unsynced_flight

    out = tmp_path_factory.mktemp("sync_clutter")
    rig_ = build_rig()
    cache = build_scene_cache(rig_, 300, True)
    plan = plan_flight(rig_, flight_rng(300, 0), 48)
    write_flight(cache, plan, out / "synced", {"seed": 300, "flight": 0})
    write_unsynced_flight(cache, plan, out / "offset", {"seed": 300, "flight": 0}, offset_s=2e-3, jitter_s=20e-6, seed=301)
    return out


def _errors_mm(folder: Path, tracks) -> np.ndarray:
    # 3D error of the ok rows against truth.csv, joined by frame (plain numpy)
    truth = np.loadtxt(folder / "truth.csv", delimiter=",", skiprows=1, usecols=(0, 2, 3, 4))
    ok = tracks[tracks.status == "ok"]
    at = {int(f): p for f, *p in truth}
    true = np.array([at[int(f)] for f in ok.frame])
    return np.linalg.norm(ok[["x", "y", "z"]].to_numpy() - true, axis=1) * 1e3


def test_second_pass_gets_back_the_frames_a_2ms_offset_loses(cluttered, monkeypatch):
    """With a 2 ms offset on the cluttered scene the first pass (cameras compared at their own
    times) loses frames to the stereo check; the second (compared at the left camera's times)
    gets them back: as many ok frames as the synchronised flight, about its 3D error."""
    from throwcli.detect import sync
    from throwcli.detect.flight import detect_flight

    ref = detect_flight(cluttered / "synced")
    got = detect_flight(cluttered / "offset")
    s = got.summary.sync
    assert s is not None and abs(s.offset_s - 2e-3) < max(3 * s.uncertainty_s, 20e-6), s.line()
    assert s.passes == 2 and "aligned times" in s.line()
    monkeypatch.setattr(sync, "needs_alignment", lambda flight: False)
    one = detect_flight(cluttered / "offset")  # the first pass alone
    assert one.summary.ok <= ref.summary.ok - 3, (one.summary.ok, ref.summary.ok)
    assert got.summary.ok >= ref.summary.ok - 1, (got.summary.ok, ref.summary.ok)
    e_ref, e_got = _errors_mm(cluttered / "synced", ref.tracks), _errors_mm(cluttered / "offset", got.tracks)
    assert np.mean(e_got) <= 1.2 * np.mean(e_ref), (np.mean(e_got), np.mean(e_ref))


# --- the joint fit (throwcli/detect/sync_fit.py) -------------------------------------------


def _path_left(rig, times: np.ndarray) -> np.ndarray:
    # the ballistic path in the left camera's frame (plain numpy)
    calib, p0, v0 = rig
    Xw = p0 + v0 * times[:, None] + 0.5 * G * times[:, None] ** 2
    M = np.linalg.inv(calib.T_world_left)
    return Xw @ M[:3, :3].T + M[:3, 3]


def _offset_bound(rig, t_left: np.ndarray, t_right: np.ndarray, offset: float, noise_px: float) -> float:
    """Cramér-Rao bound of the offset (s) for white pixel noise: the Fisher information of
    (start, velocity, offset) of a ballistic path seen by both cameras, numerical Jacobian of
    the plain-numpy projection."""
    calib, p0, v0 = rig

    def views(p):
        rig_p = (calib, p[:3], p[3:6])
        quiet = np.random.default_rng(0)  # noise 0: the path alone
        return np.concatenate([_views(rig_p, t_left, "left", 0.0, quiet).ravel(),
                               _views(rig_p, t_right + p[6], "right", 0.0, quiet).ravel()])

    p = np.concatenate([p0, v0, [offset]])
    h = np.array([1e-6] * 6 + [1e-7])
    J = np.column_stack([(views(p + h[i] * e) - views(p - h[i] * e)) / (2 * h[i]) for i, e in enumerate(np.eye(7))])
    return float(noise_px * np.sqrt(np.linalg.inv(J.T @ J)[6, 6]))


def _noisy_tracks(rig, n: int, offset: float, noise_px: float, seed: int):
    rng = np.random.default_rng(seed)
    frames = np.arange(n)
    tl = frames / FPS + rng.normal(0, 20e-6, n)
    tr = frames / FPS + rng.normal(0, 20e-6, n)
    return frames, tl, tr, _views(rig, tl, "left", noise_px, rng), _views(rig, tr + offset, "right", noise_px, rng)


@pytest.mark.parametrize("offset", [-2e-3, -0.1e-3, 0.5e-3, 2e-3])
def test_joint_fit_recovers_the_offset(rig, offset):
    frames, tl, tr, uvl, uvr = _noisy_tracks(rig, 45, offset, 0.05, int(abs(offset) * 1e7) + 3)
    est = estimate_offset(rig[0], tl, uvl, frames, tr, uvr, frames, 1 / FPS)
    assert est is not None and est.method == "joint fit" and est.fit is not None
    bound = _offset_bound(rig, tl, tr, offset, 0.05)
    assert abs(est.offset_s - offset) < min(4 * bound, 20e-6), (est.offset_s - offset, bound)
    # its sigma is the bound (the path's spline is not less rigid than needed)
    assert 0.9 * bound < est.uncertainty_s < 1.15 * bound, (est.uncertainty_s, bound)
    assert np.isfinite(est.interpolation_offset_s) and est.interpolation_offset_s != est.offset_s


def test_joint_fit_is_unbiased_at_the_cramer_rao_bound(rig):
    """Over repeated noise draws (0.2 px, as detected centres) the fit's offsets scatter as
    the Cramér-Rao bound says, about the true offset, and each stated sigma is the bound."""
    from throwcli.detect.sync_fit import fit_offset

    offset, noise, n = 1e-3, 0.2, 45
    errors, sigmas = [], []
    for k in range(24):
        _, tl, tr, uvl, uvr = _noisy_tracks(rig, n, offset, noise, 100 + k)
        got = fit_offset(rig[0], tl, uvl, tr, uvr, (tl, _path_left(rig, tl)), offset + 15e-6, 30e-6, 1 / FPS)
        assert got is not None
        errors.append(got.offset_s - offset)
        sigmas.append(got.sigma_s)
    bound = _offset_bound(rig, tl, tr, offset, noise)
    errors = np.array(errors)
    assert 0.65 * bound < np.std(errors, ddof=1) < 1.4 * bound, (np.std(errors, ddof=1), bound)
    assert abs(np.mean(errors)) < 3 * bound / np.sqrt(len(errors)), (np.mean(errors), bound)
    assert 0.8 * bound < np.median(sigmas) < 1.25 * bound, (np.median(sigmas), bound)


def test_joint_fit_ignores_wrong_circles(rig):
    # wrong circles left in both tracks (not removed as off-track): the Huber loss holds them
    frames, tl, tr, uvl, uvr = _noisy_tracks(rig, 45, -1.2e-3, 0.05, 9)
    uvr[[8, 20, 33]] += [[6.0, -5.0], [-4.0, 7.0], [3.0, 6.0]]
    uvl[15] += [-5.0, -6.0]
    est = estimate_offset(rig[0], tl, uvl, frames, tr, uvr, frames, 1 / FPS)
    assert est is not None and est.method == "joint fit"
    assert abs(est.offset_s + 1.2e-3) < 20e-6, est.offset_s


def test_joint_fit_not_applicable_keeps_the_interpolation(rig):
    from throwcli.detect.sync_fit import fit_offset

    frames, tl, tr, uvl, uvr = _noisy_tracks(rig, 45, 0.7e-3, 0.05, 4)
    start = (tl, _path_left(rig, tl))
    assert fit_offset(rig[0], tl, uvl, tr, uvr, start, 0.7e-3, 20e-6, 1 / FPS) is not None
    # too few right centres
    assert fit_offset(rig[0], tl, uvl, tr[:5], uvr[:5], start, 0.7e-3, 20e-6, 1 / FPS) is None
    # the fit would move far beyond the start's stated sigma: a path model that does not hold
    assert fit_offset(rig[0], tl, uvl, tr, uvr, start, 0.7e-3 + 200e-6, 5e-6, 1 / FPS) is None
    # asked not to fit: the interpolation search's offset, said so
    est = estimate_offset(rig[0], tl, uvl, frames, tr, uvr, frames, 1 / FPS, joint=False)
    assert est.method == "interpolation" and est.fit is None and est.offset_s == est.interpolation_offset_s
