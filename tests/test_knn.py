"""k-NN matcher (thesis 3.9) against the brute-force reference in tests/naive_knn.py."""

import numba
import numpy as np
import pytest
from naive_knn import naive_knn

from throwcli.errors import ParameterError
from throwcli.io.database import database_from_arrays
from throwcli.stages.knn import knn_match


def _random_db(rng, n_traj=25):
    return [np.cumsum(rng.normal(size=(int(rng.integers(4, 30)), 3)), axis=0) for _ in range(n_traj)]


def _queries(rng, trajs):
    out = []
    for trial in range(12):
        n = int(rng.integers(2, 25))
        if trial % 2:
            src = trajs[trial % len(trajs)]
            start = int(rng.integers(0, max(1, len(src) - 3)))
            obs = src[start:start + n] + rng.normal(scale=0.3, size=src[start:start + n].shape)
        else:
            obs = np.cumsum(rng.normal(size=(n, 3)), axis=0)
        if trial % 3 == 0 and len(obs) > 4:
            obs = obs.copy()
            obs[2] = np.nan  # a failed frame
        out.append(obs)
    return out


@pytest.mark.parametrize("mode", ["positions", "deltas"])
@pytest.mark.parametrize("pct", [0.0, 20.0])
def test_matches_naive(mode, pct):
    rng = np.random.default_rng(1 if mode == "positions" else 2)
    trajs = _random_db(rng)
    db = database_from_arrays(trajs)
    for obs in _queries(rng, trajs):
        got = knn_match(obs, db, k=3, mode=mode, out_of_range_pct=pct)
        ref = naive_knn(obs, trajs, 3, mode, pct)
        assert len(got) == len(ref)
        for r, (t, s, d, nc) in enumerate(ref):
            assert got.traj[r] == t and got.shift[r] == s and got.n_compared[r] == nc
            assert got.distance[r] == pytest.approx(d, rel=1e-12, abs=1e-14)


def test_exclude_matches_naive():
    rng = np.random.default_rng(5)
    trajs = _random_db(rng, 15)
    db = database_from_arrays(trajs)
    obs = trajs[4][3:15]
    got = knn_match(obs, db, k=2, mode="positions", out_of_range_pct=20.0, exclude=4)
    ref = naive_knn(obs, trajs, 2, "positions", 20.0, exclude=(4,))
    assert [(int(a), int(b)) for a, b in zip(got.traj, got.shift)] == [(t, s) for t, s, _, _ in ref]
    assert 4 not in got.traj


@pytest.mark.parametrize("mode", ["positions", "deltas"])
def test_same_at_one_and_two_threads(mode):
    rng = np.random.default_rng(3)
    trajs = _random_db(rng, 60)
    db = database_from_arrays(trajs)
    obs = trajs[7][2:20] + rng.normal(scale=0.1, size=trajs[7][2:20].shape)
    before = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        a = knn_match(obs, db, k=5, mode=mode)
        numba.set_num_threads(min(2, numba.config.NUMBA_NUM_THREADS))
        b = knn_match(obs, db, k=5, mode=mode)
    finally:
        numba.set_num_threads(before)
    assert np.array_equal(a.traj, b.traj) and np.array_equal(a.shift, b.shift)
    assert np.array_equal(a.distance, b.distance)


@pytest.mark.parametrize("mode", ["positions", "deltas"])
def test_exact_segment_recovery(mode):
    rng = np.random.default_rng(4)
    t = np.arange(80) / 110.0
    trajs = []
    for _ in range(30):
        p0, v0 = rng.uniform(-1, 1, 3), rng.uniform(2, 5, 3)
        trajs.append(p0 + v0 * t[:, None] - 0.5 * 9.81 * np.outer(t**2, [0, 0, 1]))
    db = database_from_arrays(trajs)
    obs = trajs[11][17:37]
    m = knn_match(obs, db, k=3, mode=mode, out_of_range_pct=20.0)
    assert m.traj[0] == 11 and m.shift[0] == 17
    assert m.distance[0] <= 1e-12
    assert m.n_compared[0] == (20 if mode == "positions" else 19)


def test_negative_shift_out_of_range_start():
    """An observation that starts 2 frames before its reference: shift -2 is admissible at P_or 20."""
    t = np.arange(40) / 100.0
    ref = np.column_stack([t, 2 * t, 1 - t**2])
    other = ref + np.array([0.5, 0.0, 0.0])
    db = database_from_arrays([other, ref[2:]])
    obs = ref[:10]
    m = knn_match(obs, db, k=1, mode="positions", out_of_range_pct=20.0)
    assert m.traj[0] == 1 and m.shift[0] == -2 and m.n_compared[0] == 8 and m.distance[0] < 1e-12
    m0 = knn_match(obs, db, k=1, mode="positions", out_of_range_pct=0.0)
    assert m0.distance[0] > 1e-3  # no overhang allowed: the exact alignment is out


def test_k_too_large_is_parameter_error():
    db = database_from_arrays([np.zeros((5, 3)) + i for i in range(3)])
    with pytest.raises(ParameterError) as exc:
        knn_match(np.zeros((3, 3)), db, k=4)
    assert exc.value.param == "k" and "larger than the number of reference trajectories (3)" in exc.value.problem


@pytest.mark.parametrize("kw,param", [({"k": 0}, "k"), ({"mode": "nope"}, "mode"), ({"out_of_range_pct": -1.0}, "out_of_range_pct"),
                                      ({"exclude": [9]}, "exclude"), ({"k": 3, "exclude": [0]}, "k")])
def test_bad_options_name_the_parameter(kw, param):
    db = database_from_arrays([np.zeros((5, 3)) + i for i in range(3)])
    with pytest.raises(ParameterError) as exc:
        knn_match(np.zeros((3, 3)), db, **kw)
    assert exc.value.param == param and "--" not in str(exc.value)


def test_compared_sequence_is_the_matchers():
    """The compared sequence the CUDA twin uploads is the one the CPU search loads."""
    from throwcli.stages.knn import KnnMatcher, compared_sequence

    rng = np.random.default_rng(4)
    db = database_from_arrays(_random_db(rng, 5))
    obs = np.cumsum(rng.normal(size=(9, 3)), axis=0)
    obs[3] = np.nan
    for mode in ("positions", "deltas"):
        q, valid, cnt = compared_sequence(obs, mode == "deltas")
        ref = obs if mode == "positions" else obs[1:] - obs[:-1]
        ok = np.all(np.isfinite(ref), axis=1)
        assert np.array_equal(valid, ok.astype(np.uint8)) and np.array_equal(cnt, np.concatenate([[0], np.cumsum(ok)]))
        assert np.array_equal(q, np.where(ok[:, None], ref, 0.0))
        mt = KnnMatcher(db, k=2, mode=mode)
        assert mt.load(obs, len(obs)) == cnt[-1]
        mq, mv = mt.compared()
        assert np.array_equal(mq, q) and np.array_equal(mv, valid)
    assert len(compared_sequence(obs[:0], True)[0]) == 0


@pytest.mark.parametrize("mode", ["positions", "deltas"])
def test_matcher_serial_parallel_and_hints_match_naive(mode):
    """KnnMatcher: the serial and parallel searches and any warm-start hint give the brute-force result."""
    from throwcli.stages.knn import KnnMatcher

    rng = np.random.default_rng(11)
    trajs = _random_db(rng, 40)
    db = database_from_arrays(trajs)
    ser = KnnMatcher(db, k=3, mode=mode, out_of_range_pct=20.0, parallel=False, max_observed=4)
    par = KnnMatcher(db, k=3, mode=mode, out_of_range_pct=20.0, parallel=True, max_observed=4)
    src = trajs[9]
    track = src[1:] + rng.normal(scale=0.2, size=src[1:].shape)
    prev = None
    for n in range(3, len(track) + 1):
        ref = naive_knn(track[:n], trajs, 3, mode, 20.0)
        bad_hint = knn_match(track[:3] * 5.0 + 7.0, db, k=3, mode=mode, out_of_range_pct=20.0)
        for got in (ser.match(track, n), par.match(track, n), ser.match(track, n, hint=prev), par.match(track[:n], hint=bad_hint)):
            assert [(int(t), int(s), int(c)) for t, s, c in zip(got.traj, got.shift, got.n_compared)] == [(t, s, c) for t, s, _, c in ref]
            np.testing.assert_allclose(got.distance, [d for _, _, d, _ in ref], rtol=1e-12, atol=1e-14)
        prev = got


def test_matcher_nothing_to_compare():
    from throwcli.stages.knn import KnnMatcher

    db = database_from_arrays([np.arange(15.0).reshape(5, 3) + i for i in range(3)])
    m = KnnMatcher(db, k=1, mode="deltas")
    with pytest.raises(ValueError):
        m.match(np.full((4, 3), np.nan))
    with pytest.raises(ValueError):
        m.match(np.zeros((1, 3)))


def test_serial_and_parallel_twins_have_separate_cache_entries():
    """One body, two kernels: distinct function objects and names, so Numba's cache index
    (keyed by name and line, not by compile options, numba issue 6845) cannot mix them up."""
    from throwcli.stages import knn as K

    for ser, par in ((K._pass1_serial, K._pass1_parallel), (K._pass2_serial, K._pass2_parallel)):
        assert ser.py_func.__code__ is par.py_func.__code__  # one body
        assert ser.py_func is not par.py_func
        assert ser.py_func.__qualname__ != par.py_func.__qualname__
        assert not ser.targetoptions.get("parallel") and par.targetoptions.get("parallel")


def _ballistic(rng, n, fps=110.0):
    """A smooth throw sampled at fps (the shape the skips of the exact pruning meet in use)."""
    t = np.arange(n) / fps
    p0 = rng.normal(scale=0.5, size=3)
    v0 = rng.normal(scale=3.0, size=3) + np.array([0.0, 0.0, 4.0])
    return p0 + v0 * t[:, None] - 0.5 * np.array([0.0, 0.0, 9.81]) * t[:, None] ** 2


@pytest.mark.parametrize("mode", ["positions", "deltas"])
def test_pruning_skips_never_pass_the_best_shift(mode):
    """Smooth references whose centroid bounds are far above the cut let the search skip runs of
    shifts (and the shifts no out-of-range allowance admits); the match hidden deep inside a
    long reference, and every other result, stay those of the brute force, with and without a
    warm-start hint, at P_or 0 and 20 %."""
    from throwcli.stages.knn import KnnMatcher

    rng = np.random.default_rng(5)
    trajs = [_ballistic(rng, int(rng.integers(20, 120))) for _ in range(30)]
    # the observation: samples 70..109 of a long throw, so its best shift is 70
    long = _ballistic(rng, 130)
    trajs[7] = long
    track = long[70:110] + rng.normal(scale=1e-4, size=(40, 3))
    db = database_from_arrays(trajs)
    for pct in (0.0, 20.0):
        m = KnnMatcher(db, k=4, mode=mode, out_of_range_pct=pct, parallel=False, max_observed=4)
        prev = None
        for n in (5, 12, 25, 40):
            ref = naive_knn(track[:n], trajs, 4, mode, pct)
            for got in (m.match(track, n), m.match(track, n, hint=prev)):
                assert [(int(t), int(s), int(c)) for t, s, c in zip(got.traj, got.shift, got.n_compared)] == [(t, s, c) for t, s, _, c in ref]
                np.testing.assert_allclose(got.distance, [d for _, _, d, _ in ref], rtol=1e-12, atol=1e-14)
            prev = got
        assert (int(prev.traj[0]), int(prev.shift[0])) == (7, 70)


def test_box_bounds_are_lower_bounds():
    """The per-trajectory box bound never exceeds the best mean distance of any admissible shift
    (brute force), in both modes."""
    from throwcli.stages.knn import max_out_of_range
    from throwcli.stages.knn_bounds import box_bounds, element_boxes

    rng = np.random.default_rng(8)
    trajs = [_ballistic(rng, int(rng.integers(15, 60))) for _ in range(20)]
    db = database_from_arrays(trajs)
    obs = _ballistic(rng, 30) + rng.normal(scale=0.01, size=(30, 3))
    for deltas in (False, True):
        q = np.diff(obs, axis=0) if deltas else obs
        qp = np.vstack([np.zeros(3), np.cumsum(q, axis=0)])
        T = db.n_trajectories
        lo, hi, diam, out = np.empty((T, 3)), np.empty((T, 3)), np.empty((T, 2)), np.empty(T)
        element_boxes(db.positions, db.lengths, deltas, lo, hi, diam)
        max_out = max_out_of_range(20.0, len(q))
        box_bounds(qp, len(q), max_out, lo, hi, np.ones(T, dtype=np.uint8), out)
        ref = {t: d for t, _, d, _ in naive_knn(obs, trajs, T, "deltas" if deltas else "positions", 20.0)}
        for t, d in ref.items():
            assert out[t] <= d * (1 + 1e-12) + 1e-15


@pytest.mark.parametrize("mode", ["positions", "deltas"])
def test_kept_bounds_of_a_growing_track_match_naive(mode):
    """A track searched frame by frame (each search growing the previous one) skips the
    trajectories its kept bounds rule out; every result stays the brute force's and a fresh
    matcher's. A decoy matches the track's first 12 samples and then drifts away, the
    reference the track follows after them starts behind and overtakes it as the track grows:
    a kept bound that forgot how much one more element can lower a mean (the factor
    n / (n + 1)) would keep it skipped."""
    from throwcli.stages.knn import KnnMatcher

    rng = np.random.default_rng(11)
    trajs = [_ballistic(rng, int(rng.integers(40, 90))) for _ in range(40)]
    target = _ballistic(rng, 80)
    early = np.linspace(0.2, 0.0, 12)[:, None] * np.array([1.0, -1.0, 0.5])
    track = target[10:70] + rng.normal(scale=1e-3, size=(60, 3))
    track[:12] += early
    decoy = target.copy()
    decoy[10:22] += early
    decoy[22:] += np.arange(1, 59)[:, None] * np.array([0.0, 0.004, 0.0])
    trajs[3], trajs[5] = target, decoy
    db = database_from_arrays(trajs)
    for pct in (0.0, 20.0):
        grow = KnnMatcher(db, k=3, mode=mode, out_of_range_pct=pct, parallel=False, max_observed=4)
        fresh = KnnMatcher(db, k=3, mode=mode, out_of_range_pct=pct, parallel=False, max_observed=4)
        prev, ranks = None, []
        for n in range(4, 61):
            got = grow.match(track, n, hint=prev)
            ref = naive_knn(track[:n], trajs, 3, mode, pct)
            assert [(int(t), int(s), int(c)) for t, s, c in zip(got.traj, got.shift, got.n_compared)] == [(t, s, c) for t, s, _, c in ref], n
            np.testing.assert_allclose(got.distance, [d for _, _, d, _ in ref], rtol=1e-12, atol=1e-14)
            fresh.forget()
            cold = fresh.match(track, n)
            assert np.array_equal(cold.traj, got.traj) and np.array_equal(cold.shift, got.shift) and np.array_equal(cold.distance, got.distance)
            ranks.append(got.traj.tolist().index(3) if 3 in got.traj else None)
            prev = got
        # the target moves up the ranking as the track grows
        assert ranks[0] != ranks[-1] and ranks[-1] is not None, ranks


def test_kept_bounds_leave_newly_admitted_shifts_to_the_search():
    """The track starts 4 samples before its reference does: that shift (-4) becomes admissible
    only once P_or = 20 % of the track allows 4 elements out of range, and then it is the best
    one. The kept bounds cover only the shifts admissible at the previous search, so the
    growing search finds it when the brute force does (coordinate comparison: in deltas mode
    the decoys' constant offsets vanish)."""
    from throwcli.stages.knn import KnnMatcher

    mode = "positions"
    rng = np.random.default_rng(12)
    trajs = [_ballistic(rng, int(rng.integers(40, 90))) for _ in range(30)]
    target = _ballistic(rng, 70)
    trajs[4] = target
    before = target[0] + np.array([-0.3, 0.2, 0.1]) * np.arange(4, 0, -1)[:, None] / 4.0
    track = np.vstack([before, target[:50]]) + rng.normal(scale=1e-3, size=(54, 3))
    # decoys that hold the whole track a few mm off (shift 0): until shift -4 is admitted, the
    # target (a sample off at every other shift) is far behind them, its trajectory skipped
    for j, off in enumerate(([0.005, 0.0, 0.0], [0.0, 0.007, 0.0], [0.0, 0.0, 0.009])):
        trajs[10 + j] = np.vstack([before, target]) + np.array(off) * np.linspace(1.0, 2.0, 74)[:, None]
    db = database_from_arrays(trajs)
    grow = KnnMatcher(db, k=3, mode=mode, out_of_range_pct=20.0, parallel=False, max_observed=4)
    prev, found = None, None
    for n in range(4, 55):
        got = grow.match(track, n, hint=prev)
        ref = naive_knn(track[:n], trajs, 3, mode, 20.0)
        assert [(int(t), int(s)) for t, s in zip(got.traj, got.shift)] == [(t, s) for t, s, _, _ in ref], n
        if found is None and (int(got.traj[0]), int(got.shift[0])) == (4, -4):
            found = n
        prev = got
    assert found is not None and found > 15
