"""Per-prediction cost of ``throwcli predict`` (issue 11/15 targets), from committed inputs.

    python scripts/bench_predict.py [--repeat 20] [--large 100000] [--large-repeat 5] [--out DIR]

1. **The shipped predictor on the bundled flights**: each bundled flight is detected, then
   ``predict_progressive`` (what ``throwcli predict`` runs) predicts after every observed count
   against the bundled database (188 reference throws) ``--repeat`` times; the figure is the
   median over every prediction of the compute time ``predict`` measures itself
   (``Prediction.compute_s``: the predictor's query, matching + prediction), per method
   (``hybrid``, the default; ``physics``; ``knn``).
2. **The k-NN at a large database** (``--large N``, 0 to skip): N dummy throws of the
   simulator's model (:func:`throwcli.bench.sweeps.dummy_trajectories`, as ``throwcli bench``'s
   ``knn_large`` sweep builds them), an observed throw with 2 mm noise, observed counts
   10/30/60, both k-NN modes; the k-NN's match + prediction (``Predictor.query``) timed
   ``--large-repeat`` times per count in two situations: **per frame** (the predictor has just
   answered the same track 3, 2 and 1 frames shorter, as in a live track that has been
   followed for a while: its warm start and kept bounds apply) and **first frame** (after
   ``reset()``: nothing kept). Medians per mode and count.

Numba's thread count is whatever the environment gives (``THROWCLI_THREADS``/``--threads``
semantics of the CLI are not applied here); the line printed first says how many.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

METHODS = ("hybrid", "physics", "knn")


def bundled_tracks():
    """(name, Observation) of every bundled flight, as ``throwcli predict FLIGHT`` builds it."""
    from throwcli.detect.flight import detect_flight
    from throwcli.io.flight import load_flight
    from throwcli.io.tracks import observation_from_frame

    out = []
    for d in sorted((ROOT / "flights").iterdir()):
        if not (d / "flight.toml").is_file():
            continue
        fl = load_flight(d)
        res = detect_flight(fl, params=None)
        out.append((d.name, observation_from_frame(res.tracks, d, fl.settings.fps, by_frame=True)))
    return out


def time_predict(tracks, repeat: int) -> list[tuple]:
    """Rows ``(flight, method, references, predictions, median_ms, p90_ms)``."""
    from throwcli.config import PredictParams
    from throwcli.io.database import load_database
    from throwcli.config import bundled_file
    from throwcli.predict.progressive import predict_progressive

    rows = []
    for name, obs in tracks:
        db = load_database(bundled_file(), fps=obs.fps)
        for method in METHODS:
            params = PredictParams(method=method)
            predict_progressive(obs, db, params)  # the fleet constants and the JIT, once
            c = []
            for _ in range(repeat):
                c += [p.compute_s for p in predict_progressive(obs, db, params).predictions]
            c = np.asarray(c) * 1e3
            rows.append((name, method, db.n_trajectories, len(c), float(np.median(c)), float(np.percentile(c, 90))))
    return rows


def time_large(n: int, repeat: int, seed: int = 0) -> list[tuple]:
    """Rows ``(mode, observed, situation, median_ms)`` of the large-database k-NN (module
    docstring, item 2)."""
    from dataclasses import replace

    from throwcli import config
    from throwcli.bench.sweeps import DUMMY_LENGTH, dummy_trajectories
    from throwcli.config import PredictParams
    from throwcli.io.database import ReferenceDB
    from throwcli.predict.predictor import Predictor

    fps = config.DEFAULT_FPS
    pos, L = dummy_trajectories(n + 1, DUMMY_LENGTH, fps, seed)
    rng = np.random.default_rng(seed + 2)
    obs = pos[n] + rng.normal(0, 0.002, pos[n].shape)
    db = ReferenceDB([str(j) for j in range(n)], pos[:n], L[:n], fps)
    del pos
    rows = []
    for mode in config.KNN_MODES:
        for m in (10, 30, 60):
            pr = Predictor(db, fps, replace(PredictParams(), mode=mode), max_observed=max(2, m))
            pr.query(obs[:m])  # compilation or the JIT cache, the database's prefix sums
            per_frame, first = [], []
            for _ in range(repeat):
                pr.reset()
                for j in (3, 2, 1):
                    pr.query(obs[: m - j])
                t0 = time.perf_counter()
                pr.query(obs[:m])
                per_frame.append(time.perf_counter() - t0)
                pr.reset()
                t0 = time.perf_counter()
                pr.query(obs[:m])
                first.append(time.perf_counter() - t0)
            rows.append((mode, m, "per frame", 1e3 * float(np.median(per_frame))))
            rows.append((mode, m, "first frame", 1e3 * float(np.median(first))))
    return rows


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=20, help="passes over each flight per method")
    ap.add_argument("--large", type=int, default=100_000, help="trajectories of the large k-NN database (0: skip)")
    ap.add_argument("--large-repeat", type=int, default=5)
    ap.add_argument("--out", type=Path, default=None, help="write predict_cost.csv (and knn_large.csv) here")
    a = ap.parse_args(argv)
    import numba

    print(f"{os.cpu_count()} cores, {numba.get_num_threads()} Numba threads")
    t0 = time.perf_counter()
    rows = time_predict(bundled_tracks(), a.repeat)
    print("per prediction (compute time `predict` measures; median / p90 over every prediction of every pass):")
    for name, method, refs, n, med, p90 in rows:
        print(f"  {name:16s} {method:8s} {refs} references, {n} predictions: {med:.3f} / {p90:.3f} ms")
    if a.out is not None:
        import pandas as pd

        a.out.mkdir(parents=True, exist_ok=True)
        pd.DataFrame(rows, columns=["flight", "method", "references", "predictions", "median_ms", "p90_ms"]).to_csv(a.out / "predict_cost.csv", index=False)
    if a.large > 0:
        large = time_large(a.large, a.large_repeat)
        print(f"k-NN match + prediction against {a.large} dummy throws (median ms per query; per frame: the track 3, 2 and 1 "
              "frames shorter answered just before; first frame: after reset):")
        for mode, m, situation, v in large:
            print(f"  {mode:9s} observed {m:3d} {situation:11s}: {v:.2f} ms")
        if a.out is not None:
            import pandas as pd

            pd.DataFrame(large, columns=["mode", "observed", "situation", "median_ms"]).to_csv(a.out / "knn_large.csv", index=False)
    print(f"({time.perf_counter() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
