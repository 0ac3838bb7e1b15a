"""Prediction on recorded flights (issue 11): the hybrid predictor, its uncertainty, the
real-data evaluation protocol, on data generated here (bouncing, spinning, irregularly sampled
table-tennis-like flights; the real set is not distributed)."""

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from throwcli.cli.app import app


def _flight(rng, n=90, contact=0.02):
    """A ball with drag, a Magnus force and a bounce on z = 0 (contact at 2 cm), sampled at
    ~180 Hz with jitter and one dropout; test-local small-step integration."""
    p = np.array([rng.uniform(-0.3, 0.3), 1.4, rng.uniform(0.25, 0.4)])
    v = np.array([rng.uniform(-0.5, 0.5), rng.uniform(-6.0, -4.5), rng.uniform(-0.5, 0.8)])
    w = np.array([rng.uniform(-2, 2), 0.0, 0.0])
    kd, g = 0.15, 9.81
    dt = 1e-4
    t_s = np.cumsum(np.concatenate([[0.0], rng.uniform(0.0050, 0.0062, n - 1)]))
    out, tt = [], 0.0
    for ts in t_s:
        while tt < ts - 1e-12:
            a = -kd * np.linalg.norm(v) * v + np.cross(w, v) - np.array([0.0, 0.0, g])
            v = v + dt * a
            p = p + dt * v
            if p[2] < contact and v[2] < 0:
                p[2] = 2 * contact - p[2]
                v = np.array([0.85 * v[0], 0.85 * v[1], -0.9 * v[2]])
            tt += dt
        out.append(p.copy())
    keep = np.ones(n, dtype=bool)
    keep[60:63] = False  # a dropout
    return t_s[keep], np.array(out)[keep]


@pytest.fixture(scope="module")
def flights():
    rng = np.random.default_rng(11)
    return [_flight(rng) for _ in range(16)]


def _write_folder(tmp_path, flights):
    folder = tmp_path / "rec"
    folder.mkdir()
    for i, (t, p) in enumerate(flights):
        pd.DataFrame({"t": t, "x": p[:, 0], "y": p[:, 1], "z": p[:, 2]}).to_csv(folder / f"{i:03d}.csv", index=False)
    (folder / "database.toml").write_text("table_z = 0.0\nball_radius = 0.02\n")
    return folder


def test_physics_fit_predicts_through_the_bounce(flights):
    from throwcli.predict.physics import PhysicsModel

    t, p = flights[0]
    free = PhysicsModel(0.15, None, prior_w=10.0)(t[:30], p[:30], t[30:80])
    bounced = PhysicsModel(0.15, 0.02, prior_w=10.0)(t[:30], p[:30], t[30:80])
    err_free = np.linalg.norm(free - p[30:80], axis=1).max()
    err_b = np.linalg.norm(bounced - p[30:80], axis=1).max()
    assert bounced[:, 2].min() >= 0.02 - 1e-9 and free[:, 2].min() < 0.0
    assert err_b < 0.03 < err_free


def test_grid_observation_keeps_a_dropout_a_gap():
    from throwcli.predict.hybrid import grid_observation

    t = np.concatenate([np.arange(20), np.arange(30, 40)]) / 180.0
    p = np.column_stack([t, 0 * t, 1 + t])
    g = grid_observation(t, p, 180.0)
    assert len(g) == 40 and np.isnan(g[21:29]).all() and np.isfinite(g[:20]).all() and np.isfinite(g[30:]).all()


def test_evaluate_recordings_cli(tmp_path, flights):
    folder = _write_folder(tmp_path, flights)
    out = tmp_path / "ev"
    res = CliRunner().invoke(app, ["evaluate", "--recordings", str(folder), "--out", str(out), "--folds", "2",
                                   "--methods", "hybrid,poly2,knn-thesis-positions"])
    assert res.exit_code == 0, res.output
    h = pd.read_csv(out / "evaluation_horizons.csv")
    assert set(h["method"]) == {"hybrid", "poly2", "knn-thesis-positions"}
    assert {"+10", "+20", "+40", "+100ms", "+200ms"} <= set(h["horizon"])
    med = h.pivot(index="method", columns="horizon", values="median")
    # a physics-aware predictor beats a quadratic fit across the bounce
    assert med.loc["hybrid", "+40"] < med.loc["poly2", "+40"]
    assert h.loc[h.method == "hybrid", "coverage90"].notna().all() and h.loc[h.method == "poly2", "coverage90"].isna().all()
    ttg = pd.read_csv(out / "evaluation_ttg.csv")
    assert set(ttg["ttg_s"]) <= {0.4, 0.3, 0.2, 0.1} and {"success", "possible", "bounce"} <= set(ttg.columns)
    # the pooled table holds every query of a time to go, bounce or not
    pooled = pd.read_csv(out / "evaluation_ttg_all.csv")
    assert "bounce" not in pooled.columns
    split_n = ttg.groupby(["method", "ttg_s"])["queries"].sum()
    assert (pooled.set_index(["method", "ttg_s"])["queries"] == split_n.reindex(pooled.set_index(["method", "ttg_s"]).index)).all()
    consts = pd.read_csv(out / "evaluation_constants.csv")
    assert len(consts) == 2 and (consts["kd"] > 0).all()


def test_predict_default_hybrid_writes_radius_and_catch_columns(tmp_path, flights):
    from throwcli.io.database import load_database

    folder = _write_folder(tmp_path, flights[1:])
    t, p = flights[0]
    inp = tmp_path / "obs.csv"
    pd.DataFrame({"t": t[:40], "x": p[:40, 0], "y": p[:40, 1], "z": p[:40, 2]}).to_csv(inp, index=False)
    out = tmp_path / "out"
    res = CliRunner().invoke(app, ["predict", str(inp), "--db", str(folder), "--out", str(out), "--min-observed", "20",
                                   "--catch-centre", "0,-0.5,0.2", "--catch-radius", "0.3"])
    assert res.exit_code == 0, res.output
    pred = pd.read_csv(out / "predictions.csv")
    last = pred[pred.observed == pred.observed.max()]
    assert (last["radius90"] > 0).all() and last["z"].min() >= 0.02 - 1e-9  # never through the table
    assert set(pred["source"]) <= {"knn", "extrapolated", "fallback"}
    icpt = pd.read_csv(out / "intercept.csv")
    assert list(icpt.columns)[5:] == ["t_estimate", "t_move", "t_flight", "catch_possible", "radius90"]
    assert len(icpt) and (icpt["t_flight"] == icpt["t"]).all()
    np.testing.assert_allclose(icpt["catch_possible"].astype(bool), icpt["t_estimate"] + icpt["t_move"] <= icpt["t_flight"])
    # the database at the flight's rate (the observation's ~180 Hz) serves the query
    assert load_database(folder, fps=180.0).n_trajectories == 15


def _window_reference(t, p, contact, dvz, detect, min_samples):
    """The physics fit's window from its definition, in plain numpy: a bounce is a jump of the
    finite-difference vertical velocity by more than dvz at a sample near the contact height."""
    def last(tt, pp):
        if len(tt) < 4:
            return None
        vz = np.diff(pp[:, 2]) / np.diff(tt)
        j = np.flatnonzero(np.diff(vz) > dvz) + 1
        if contact is not None:
            j = j[pp[j, 2] <= contact + detect]
        return None if len(j) == 0 else int(j[-1]) + 1

    n = len(t)
    b = last(t, p)
    if b is None:
        return 0, n
    if n - b >= min_samples:
        return b, n
    start = last(t[:b], p[:b]) or 0
    if b - start >= min_samples:
        return start, b
    return (b, n) if n - b >= 3 else (0, n)


def test_physics_window_kernel_is_the_definition(flights):
    from throwcli import config
    from throwcli.predict.physics import NO_CONTACT, fit_window

    rng = np.random.default_rng(3)
    for t, p in flights:
        for n in (5, 20, 45, 60, len(t)):
            pp = p[:n] + rng.normal(scale=0.002, size=(n, 3))
            for contact in (None, 0.02):
                ref = _window_reference(t[:n], pp, contact, config.BOUNCE_DVZ_M_S, config.BOUNCE_DETECT_M, config.PHYSICS_MIN_SAMPLES)
                got = fit_window(t[:n], pp, NO_CONTACT if contact is None else contact, config.BOUNCE_DVZ_M_S,
                                 config.BOUNCE_DETECT_M, config.PHYSICS_MIN_SAMPLES)
                assert tuple(got) == ref


def test_one_fit_iteration_removes_a_translation():
    """The fit's residuals move one for one with the initial position (a flight without a plane
    is translation invariant), so one Levenberg-Marquardt step from a start that is off only in
    position lands on it (up to the damping's 0.1 %)."""
    from throwcli.predict.physics import fit_state, fly, NO_CONTACT

    t = np.arange(40) / 180.0
    x_true = np.array([0.1, 1.2, 0.3, 0.4, -5.0, 1.0, 2.0, 0.0, -1.0])
    p = np.empty((40, 3))
    fly(x_true, 0.0, t, 0.15, 9.81, 0.001, NO_CONTACT, np.zeros((6, 7)), p)
    x0 = x_true.copy()
    x0[:3] += np.array([0.05, -0.03, 0.04])
    x = fit_state(t, p, np.ones(40, dtype=np.bool_), x0, 0.15, 9.81, 0.001, 0.0, 1, np.ones(40))
    assert np.abs(x[:3] - x_true[:3]).max() < 2e-3
    assert np.abs(x[3:6] - x_true[3:6]).max() < 2e-2


def test_blend_rows_is_the_numpy_formula():
    from throwcli.predict.kernels import blend_rows

    rng = np.random.default_rng(4)
    ph, kn = rng.normal(size=(50, 3)), rng.normal(size=(50, 3))
    tau = np.sort(rng.uniform(-0.1, 0.7, 50))
    tau[5] = 0.1  # on a bin edge
    bt, bb = np.array([0.05, 0.1, 0.3, 0.5]), np.array([1.0, 0.9, 0.6, 0.8])
    st, sq = np.array([0.025, 0.2, 0.5]), np.array([0.7, 0.9, 1.3])
    pos, rad = np.empty((50, 3)), np.empty(50)
    blend_rows(ph, kn, tau, bt, bb, st, sq, 0.05, pos, rad)
    b = np.interp(tau, bt, bb)[:, None]
    np.testing.assert_allclose(pos, b * ph + (1 - b) * kn, rtol=0, atol=1e-15)
    np.testing.assert_allclose(rad, np.interp(tau, st, sq) * (np.sqrt(((ph - kn) ** 2).sum(axis=1)) + 0.05 * tau), rtol=1e-15, atol=0)


def test_blend_by_bin_one_standard_error_rule():
    """A k-NN share that wins by less than a standard error is not taken; one that wins clearly is."""
    from throwcli.predict.hybrid import blend_by_bin

    rng = np.random.default_rng(6)
    bins = (0.1, 0.2, 0.3)
    n = 200
    tau = np.repeat(bins, n)
    base = np.abs(rng.normal(0.02, 0.01, 3 * n))
    errs = {1.0: (base, tau), 0.9: (base * 0.995, tau), 0.5: (base * np.where(tau == 0.3, 0.5, 1.1), tau)}
    out = blend_by_bin(errs, bins, fallback=1.0, window=0, min_n=10)
    assert out == [1.0, 1.0, 0.5]
    # too few errors in a bin: the fallback
    assert blend_by_bin({1.0: (base[:5], tau[:5]), 0.5: (base[:5], tau[:5])}, bins, fallback=0.7, window=0, min_n=10) == [0.7, 0.7, 0.7]


def _numpy_flight(x, t, kd, g, h):
    """Positions at times t of the flight ``dv/dt = -g e_z - kd |v| v + w x v`` from state
    ``x = [p, v, w]`` at t[0]: RK4 with the steps of at most h between samples, plain numpy."""
    p, v, w = x[:3].astype(float), x[3:6].astype(float), x[6:9].astype(float)

    def acc(v):
        return -kd * np.linalg.norm(v) * v + np.cross(w, v) - np.array([0.0, 0.0, g])

    out, tc = [p.copy()], t[0]
    for ti in t[1:]:
        steps = int(np.ceil((ti - tc) / h - 1e-9))
        hh = (ti - tc) / steps
        for _ in range(steps):
            k1v = acc(v)
            k2v = acc(v + 0.5 * hh * k1v)
            k3v = acc(v + 0.5 * hh * k2v)
            k4v = acc(v + hh * k3v)
            p = p + hh / 6.0 * (v + 2 * (v + 0.5 * hh * k1v) + 2 * (v + 0.5 * hh * k2v) + (v + hh * k3v))
            v = v + hh / 6.0 * (k1v + 2 * k2v + 2 * k3v + k4v)
        out.append(p.copy())
        tc = ti
    return np.array(out)


def test_lockstep_flights_of_the_fit_are_its_residuals():
    """The fit flies its difference states side by side (``_residuals_many``): each row is the
    residual vector of one flight (plain-numpy RK4 above, weighted, NaN rows zero, the spin
    ridge last), and bit for bit what the single-flight ``_residuals`` gives for that state."""
    from throwcli.predict import physics as P

    rng = np.random.default_rng(3)
    t = np.sort(rng.uniform(0.0, 0.25, 30))
    t[0] = 0.0
    p = rng.normal(scale=0.5, size=(30, 3))
    valid = rng.random(30) > 0.2
    wt = np.exp(-(t[-1] - t) / 0.08)
    X = np.array([[0.1, 1.2, 0.3, 0.4, -5.0, 1.0, 2.0, 0.0, -1.0]]) + rng.normal(scale=0.1, size=(7, 9))
    R = np.empty((7, 93))
    P._residuals_many(X, t, p, valid, 0.15, 9.81, 0.008, 0.2, R, wt, np.empty((7, 30, 3)), np.empty((7, 9)))
    for k in range(7):
        ref = np.where(valid[:, None], wt[:, None] * (_numpy_flight(X[k], t, 0.15, 9.81, 0.008) - p), 0.0)
        np.testing.assert_allclose(R[k, :90], ref.ravel(), rtol=0, atol=1e-12)
        np.testing.assert_allclose(R[k, 90:], 0.2 * X[k, 6:9], rtol=0, atol=0)
        r1 = np.empty(93)
        P._residuals(X[k], t, p, valid, 0.15, 9.81, 0.008, 0.2, r1, wt, np.empty((30, 3)), np.zeros(9), np.zeros((6, 7)))
        assert np.array_equal(r1, R[k])


def _crossing_reference(tq, pos, point, normal):
    """Where the polyline ``pos`` first reaches the plane (point, normal), in plain numpy:
    (position, index of the first row on or past it) or None."""
    d = (pos - point) @ normal
    on = np.flatnonzero(np.isfinite(d) & (d >= 0))
    if len(on) == 0:
        return None
    j = int(on[0])
    if j == 0:
        return pos[0], 0
    u = d[j - 1] / (d[j - 1] - d[j])
    return pos[j - 1] + u * (pos[j] - pos[j - 1]), j


def test_plane_crossing_and_catch_plane_against_numpy():
    from throwcli.predict.catchzone import catch_plane, plane_crossing

    t = np.linspace(0.0, 0.3, 31)
    p = np.column_stack([0.1 * t, -5.0 * t, 0.3 - 4.9 * t ** 2])
    arrive, n = catch_plane(t, p)
    np.testing.assert_allclose(n, np.array([0.1, -5.0, 0.0]) / np.hypot(0.1, 5.0), atol=1e-12)
    assert arrive == t[-1]
    pos = p + 0.01
    pos[3] = np.nan  # a non-finite row never crosses
    want = _crossing_reference(t, pos, p[17], n)
    th, ph, j = plane_crossing(t, pos, p[17], n)
    np.testing.assert_allclose(ph, want[0], atol=1e-12)
    assert j == want[1] and t[j - 1] <= th <= t[j]
    assert plane_crossing(t, pos, p[-1] + 10 * n, n) is None
    assert catch_plane(t, np.column_stack([0 * t, 0 * t, t]))[1] is None  # no horizontal motion


def test_intercept_radius_is_the_position_radius_rescaled():
    from throwcli.predict.hybrid import FleetConstants
    from throwcli.predict.physics import default_bounce

    c = FleetConstants(0.15, 0.02, default_bounce(), scale_tau=(0.1, 0.3), scale_q=(2.0, 4.0))
    np.testing.assert_allclose(c.intercept_radius(np.array([0.02, 0.04]), np.array([0.1, 0.3])), [0.02, 0.04])
    c.icpt_tau, c.icpt_q = (0.1, 0.3), (1.0, 1.0)
    # radius * q_icpt(tau) / q(tau), both interpolated in tau
    np.testing.assert_allclose(c.intercept_radius(np.array([0.02, 0.03, 0.04]), np.array([0.1, 0.2, 0.3])),
                               [0.02 / 2.0, 0.03 / 3.0, 0.04 / 4.0])


def test_intercept_scale_is_the_quantile_of_the_references_crossing_ratios(flights, monkeypatch):
    """The intercept's scale, recomputed from its definition: leave-one-out time-to-go queries
    of the references, the error at the catch plane through each one's last sample over the
    spread ``|physics - knn| + S_FLOOR tau`` at the crossing, its 90 % quantile per bin."""
    from throwcli.io.database import database_from_arrays
    from throwcli.io.timebase import resample_trajectory
    from throwcli.predict import hybrid
    from throwcli.predict.hybrid import HybridPredictor, fit_fleet

    # few flights: a bin's own scale from 3 ratios, so that both the per-bin and the pooled
    # quantile are checked
    monkeypatch.setattr(hybrid, "CAL_MIN_RATIOS", 3)
    fl = flights[:8]
    times, positions = [f[0] for f in fl], [f[1] for f in fl]
    fps = 180.0
    c = fit_fleet(times, positions, fps, 0.02)
    bins = np.array([0.025, 0.05, 0.075, 0.1, 0.15, 0.2, 0.25, 0.3, 0.4, 0.5])
    assert len(c.icpt_q) == len(bins)
    db = database_from_arrays([resample_trajectory(t, p, fps) for t, p in fl], fps=fps)
    ratios = {b: [] for b in bins}
    for q, (t, p) in enumerate(fl):
        v = (p[-1] - p[-4]) / (t[-1] - t[-4])
        n_plane = np.array([v[0], v[1], 0.0]) / np.hypot(v[0], v[1])
        hp = HybridPredictor(db, fps, c, exclude=[q])
        for ttg in bins:
            n = int(np.searchsorted(t, t[-1] - ttg, side="right"))
            if n < 15:
                continue
            tq = t[n - 1] + np.arange(1, int((t[-1] - t[n - 1] + 0.3) / 0.001) + 1) * 0.001
            r = hp.predict_times(t[:n], p[:n], tq)
            hit = _crossing_reference(tq, r.positions, p[-1], n_plane)
            if hit is None:
                continue
            j = min(hit[1], len(tq) - 1)
            kn = r.knn[j] if r.knn_answered[j] else r.physics[j]
            tau = tq[j] - t[n - 1]
            s = np.linalg.norm(r.physics[j] - kn) + 0.05 * tau
            ratios[bins[np.argmin(np.abs(bins - tau))]].append(np.linalg.norm(hit[0] - p[-1]) / s)
    pooled = np.concatenate([np.asarray(v) for v in ratios.values()])
    assert any(len(v) >= 3 for v in ratios.values()) and any(len(v) < 3 for v in ratios.values())
    want = [np.quantile(ratios[b], 0.9) if len(ratios[b]) >= 3 else np.quantile(pooled, 0.9) for b in bins]
    np.testing.assert_allclose(c.icpt_q, want, rtol=1e-9)


def test_progressive_intercept_radius_uses_the_intercept_scale(tmp_path, flights):
    """``intercept.csv``'s radius90: the position radius at the entry time times
    ``q_icpt(tau) / q(tau)`` (tau: the entry's time after the last observed sample)."""
    from throwcli.config import PredictParams
    from throwcli.io.database import load_database
    from throwcli.io.tracks import observation_from_frame
    from throwcli.predict.fleet import fleet_constants
    from throwcli.predict.progressive import predict_progressive
    from throwcli.predict.tables import result_tables

    folder = _write_folder(tmp_path, flights[1:])
    t, p = flights[0]
    obs = observation_from_frame(pd.DataFrame({"t": t[:40], "x": p[:40, 0], "y": p[:40, 1], "z": p[:40, 2]}))
    db = load_database(folder, fps=obs.fps)
    params = PredictParams(min_observed=20, catch_centre=(0.0, -0.5, 0.2), catch_radius=0.3)
    res = predict_progressive(obs, db, params)
    c = fleet_constants(db, obs.fps)
    assert len(c.icpt_q) and not np.allclose(c.icpt_q, np.interp(c.icpt_tau, c.scale_tau, c.scale_q))
    icpt = result_tables(res)[2]
    got = []
    for pr in res.predictions:
        if pr.intercept is None:
            continue
        last = obs.t[np.flatnonzero(obs.valid[:pr.observed])[-1]]
        tau = pr.intercept.t - last
        r = np.interp(pr.intercept.t, pr.t, pr.radius)
        got.append(r * np.interp(tau, c.icpt_tau, c.icpt_q) / np.interp(tau, c.scale_tau, c.scale_q))
    assert len(got) == len(icpt) > 0
    np.testing.assert_allclose(icpt["radius90"], got, rtol=1e-12)
