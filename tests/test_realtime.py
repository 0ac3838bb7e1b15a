"""Real-time replay (throwcli.bench.realtime) against hand-computed answers and a naive simulation."""

from __future__ import annotations

import numpy as np
import pytest

from throwcli.bench import realtime as RT


def naive_replay(lat, fps, deadline=None):
    """Event-by-event FIFO simulation written independently of realtime.schedule."""
    P = 1000.0 / fps
    D = P if deadline is None else deadline
    free_at = 0.0
    finishes = []
    misses = 0
    depth_max = 0
    wait_max = 0.0
    for i, c in enumerate(lat):
        a = i * P
        held = sum(1 for f in finishes if f > a + 1e-9)  # earlier frames not done at this arrival
        depth_max = max(depth_max, held + 1)
        start = max(a, free_at)
        wait_max = max(wait_max, start - a)
        free_at = start + c
        finishes.append(free_at)
        if free_at - a > D + 1e-9:
            misses += 1
    return misses, depth_max, wait_max


def test_all_under_budget_no_miss_depth_one():
    r = RT.replay([5.0] * 10, 100.0)
    assert (r.misses, r.max_depth, r.worst_wait_ms, r.worst_response_ms) == (0, 1, 0.0, 5.0)
    assert r.frames == 10 and r.period_ms == pytest.approx(10.0)
    assert RT.fps_no_miss([5.0] * 10) == pytest.approx(200.0)


def test_exactly_at_budget_counts_as_on_time():
    r = RT.replay([10.0] * 6, 100.0)
    assert r.misses == 0 and r.max_depth == 1 and r.worst_wait_ms == pytest.approx(0.0)


def test_one_long_frame_hand_computed():
    # P = 10 ms; arrivals 0,10,20,30,40,50.
    # f0 = 2; frame 1 starts 10, ends 35 (response 25: miss); frame 2 waits 15, ends 37 (response 17: miss);
    # frame 3 waits 7, ends 39 (response 9: on time); frames 4, 5 do not wait.
    # held at a2=20: {1} -> depth 2; at a3=30: {1, 2} -> depth 3; at a4=40: nothing -> 1.
    lat = [2.0, 25.0, 2.0, 2.0, 2.0, 2.0]
    r = RT.replay(lat, 100.0)
    assert r.misses == 2
    assert r.max_depth == 3
    assert r.worst_wait_ms == pytest.approx(15.0)
    assert r.worst_response_ms == pytest.approx(25.0)
    assert r.worst_lateness_ms == pytest.approx(15.0)
    assert r.drain_ms == pytest.approx(2.0)
    sch = RT.schedule(lat, 100.0)
    np.testing.assert_allclose(sch.finish, [2, 35, 37, 39, 42, 52])
    np.testing.assert_array_equal(sch.depth, [1, 1, 2, 3, 1, 1])
    # no miss needs P >= 25 ms
    assert RT.fps_no_miss(lat) == pytest.approx(40.0)
    # depth <= 2: windows ending at m <= 3, P >= max sum/(m - j + 2) = 25/2 -> 80 fps
    assert RT.fps_for_depth(lat, 2) == pytest.approx(80.0)
    # depth <= 3: m <= 2, P >= 25/3 -> 120 fps
    assert RT.fps_for_depth(lat, 3) == pytest.approx(120.0)
    assert RT.fps_mean(lat) == pytest.approx(1000.0 / (35.0 / 6.0))


def test_depth_rate_is_the_boundary():
    lat = [2.0, 25.0, 2.0, 2.0, 2.0, 2.0]
    f2 = RT.fps_for_depth(lat, 2)
    assert RT.replay(lat, f2).max_depth == 2
    assert RT.replay(lat, f2 * 1.01).max_depth == 3
    f1 = RT.fps_no_miss(lat)
    assert RT.replay(lat, f1).misses == 0 and RT.replay(lat, f1).max_depth == 1
    assert RT.replay(lat, f1 * 1.01).misses > 0


def test_constant_overload_every_frame_late():
    # c = 12 > P = 10: f_i = 12 (i + 1), response 12 + 2 i, wait 2 i
    r = RT.replay([12.0] * 5, 100.0)
    assert r.misses == 5
    assert r.worst_wait_ms == pytest.approx(8.0)
    assert r.worst_response_ms == pytest.approx(20.0)
    assert r.max_depth == 2


def test_custom_deadline():
    r = RT.replay([2.0, 25.0, 2.0, 2.0], 100.0, deadline_ms=30.0)
    assert r.misses == 0 and r.deadline_ms == 30.0


@pytest.mark.parametrize("seed", range(6))
def test_against_naive_simulation_and_bisection(seed):
    rng = np.random.default_rng(seed)
    lat = rng.gamma(2.0, 3.0, size=40)
    lat[rng.integers(0, 40, 3)] += rng.uniform(5, 30, 3)
    for fps in (60.0, 110.0, 130.0, 200.0):
        r = RT.replay(lat, fps)
        m, d, w = naive_replay(lat, fps)
        assert (r.misses, r.max_depth) == (m, d)
        assert r.worst_wait_ms == pytest.approx(w)
    # the closed forms equal the boundary found by bisection on the simulation
    for B in (1, 2, 3):
        lo, hi = 1.0, 5000.0
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            if naive_replay(lat, mid)[1] <= B:
                lo = mid
            else:
                hi = mid
        assert RT.fps_for_depth(lat, B) == pytest.approx(lo, rel=1e-6)
    lo, hi = 1.0, 5000.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        if naive_replay(lat, mid)[0] == 0:
            lo = mid
        else:
            hi = mid
    assert RT.fps_no_miss(lat) == pytest.approx(lo, rel=1e-6)


def test_replay_many_aggregates():
    seqs = [[5.0] * 4, [2.0, 25.0, 2.0, 2.0, 2.0, 2.0]]
    df = RT.replay_many(seqs, [100.0, 50.0])
    assert list(df.columns) == RT.REPLAY_COLUMNS
    r100 = df[df.fps == 100.0].iloc[0]
    assert (r100.frames, r100.misses, r100.sequences_with_miss, r100.max_depth) == (10, 2, 1, 3)
    r50 = df[df.fps == 50.0].iloc[0]  # P = 20: frame 1 (25 ms) misses, frame 2 waits 7 and ends at 37 < 60
    assert (r50.misses, r50.max_depth) == (1, 2)
    rates = RT.rates(seqs, depths=(2,))
    assert rates.fps_no_miss == pytest.approx(40.0)
    assert rates.fps_depth[2] == pytest.approx(80.0)
    assert list(RT.rates_frame(rates).metric) == ["fps_mean", "fps_no_miss", "fps_depth_2"]


def test_validation():
    with pytest.raises(ValueError):
        RT.replay([], 100)
    with pytest.raises(ValueError):
        RT.replay([1.0, -1.0], 100)
    with pytest.raises(ValueError):
        RT.replay([1.0, np.nan], 100)
    with pytest.raises(ValueError):
        RT.replay([1.0], 0)
    with pytest.raises(ValueError):
        RT.fps_for_depth([1.0], 0)
    assert RT.parse_fps("110, 130") == [110.0, 130.0]
    for bad in ("", "0", "-5", "abc", "nan"):
        with pytest.raises(ValueError):
            RT.parse_fps(bad)
