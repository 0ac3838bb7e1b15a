"""Detection accuracy study behind docs/accuracy.md and the tracking-error report.

For each seed it simulates one cluttered flight (``throwcli simulate``), runs detection in
every condition (RANSAC and Hough, with and without background subtraction, and the OpenCV
reference pipeline) and measures against truth: the median and 95th percentile of the 3D
error, the fraction of frames ok, and the thesis's tracking error (the deviation from an
RTS-smoothed track, Table 4).

    python scripts/accuracy.py --seeds 11 12 13 14 15 --out results/accuracy

writes ``accuracy_frames.csv`` (every frame of every run), ``accuracy.csv`` (one row per
condition) and ``accuracy_table.md`` (the table pasted into docs/accuracy.md).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

from throwcli.config import DetectParams
from throwcli.detect.flight import detect_flight
from throwcli.io.atomic import write_csv, write_text
from throwcli.io.flight import load_flight
from throwcli.simulate import simulate
from throwcli.stages.smoothing import tracking_error

CONDITIONS = {
    "ransac, background (gate, default)": dict(detector="ransac", background=True, background_mode="gate"),
    "hough, background (gate, default)": dict(detector="hough", background=True, background_mode="gate"),
    "ransac, background subtracted (eq. 3.4.1)": dict(detector="ransac", background=True, background_mode="subtract"),
    "hough, background subtracted (eq. 3.4.1)": dict(detector="hough", background=True, background_mode="subtract"),
    "ransac, background (gate), stereo check reject": dict(detector="ransac", background=True, background_mode="gate", stereo_check="reject"),
    "ransac, background (gate), stereo check off": dict(detector="ransac", background=True, background_mode="gate", stereo_check="off"),
    "ransac, background untouched": dict(detector="ransac", background=False),
    "ransac, background untouched, stereo check off": dict(detector="ransac", background=False, stereo_check="off"),
    "hough, background untouched": dict(detector="hough", background=False),
    "opencv (blur+HoughCircles), background subtracted": dict(backend="opencv", background=True, background_mode="subtract"),
    "opencv (blur+HoughCircles), background untouched": dict(backend="opencv", background=False),
}


def run(seeds: list[int], out: Path, clutter: bool = True) -> pd.DataFrame:
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for seed in seeds:
            sim = simulate(Path(tmp) / f"s{seed}", flights=1, seed=seed, db_size=0, clutter=clutter)
            fl = load_flight(sim.flights[0])
            truth = fl.truth
            for name, opts in CONDITIONS.items():
                t0 = time.perf_counter()
                res = detect_flight(fl, DetectParams(threshold_mode="default", **opts))
                wall = time.perf_counter() - t0
                tr = res.tracks
                ok = tr.status == "ok"
                te = np.nan
                if ok.sum() >= 5:
                    te = tracking_error(tr.t[ok].to_numpy(), tr.loc[ok, ["x", "y", "z"]].to_numpy())
                true = truth.lookup(tr.frame.to_numpy())
                for i, r in enumerate(tr.itertuples(index=False)):
                    err = np.nan
                    if r.status == "ok" and np.isfinite(true[i, 0]):
                        err = float(np.sqrt((r.x - true[i, 0]) ** 2 + (r.y - true[i, 1]) ** 2 + (r.z - true[i, 2]) ** 2))
                    rows.append(dict(seed=seed, condition=name, frame=int(r.frame), status=r.status,
                                     error_m=err, tracking_error_m=te, wall_s=wall))
                print(f"seed {seed} {name}: ok {ok.mean():.3f}, median {np.nanmedian([x['error_m'] for x in rows[-len(tr):]]) * 1000:.2f} mm", flush=True)
    frames = pd.DataFrame(rows)
    out.mkdir(parents=True, exist_ok=True)
    write_csv(frames, out / "accuracy_frames.csv")
    return frames


def summarise(frames: pd.DataFrame) -> pd.DataFrame:
    out = []
    for name in CONDITIONS:
        f = frames[frames.condition == name]
        e = f.error_m.dropna().to_numpy() * 1000
        per_seed = f.groupby("seed").tracking_error_m.first().to_numpy() * 1000
        out.append(dict(
            condition=name,
            flights=f.seed.nunique(),
            frames=len(f),
            frames_ok_pct=100.0 * (f.status == "ok").mean(),
            median_mm=float(np.median(e)) if e.size else np.nan,
            p95_mm=float(np.percentile(e, 95)) if e.size else np.nan,
            max_mm=float(e.max()) if e.size else np.nan,
            tracking_error_mm=float(np.nanmean(per_seed)) if per_seed.size else np.nan,
        ))
    return pd.DataFrame(out)


def markdown(summary: pd.DataFrame) -> str:
    lines = [
        "| Condition | Median 3D error vs truth | 95th percentile | Frames ok | Tracking error (RTS, Table 4 style) |",
        "|---|---|---|---|---|",
    ]
    for _, r in summary.iterrows():
        lines.append(f"| {r.condition} | {r.median_mm:.2f} mm | {r.p95_mm:.2f} mm | {r.frames_ok_pct:.1f} % ({int(round(r.frames * r.frames_ok_pct / 100))}/{r.frames}) | {r.tracking_error_mm:.2f} mm |")
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[11, 12, 13, 14, 15])
    ap.add_argument("--out", type=Path, default=Path("results/accuracy"))
    ap.add_argument("--plain", action="store_true", help="uncluttered backgrounds")
    a = ap.parse_args()
    frames = run(a.seeds, a.out, clutter=not a.plain)
    summary = summarise(frames)
    write_csv(summary, a.out / "accuracy.csv")
    table = markdown(summary)
    write_text(table, a.out / "accuracy_table.md")
    print(table)


if __name__ == "__main__":
    main()
