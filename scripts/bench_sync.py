"""Clock-offset estimation on rendered simulated flights (docs/time.md, "Measured").

For each seed and each offset of the right camera (default 0, +-0.5, +-1, +-2 ms, with 20 us
trigger jitter on both cameras), render the same flight twice -- hardware-synchronised and
unsynchronised (``sync = "estimate"``) -- detect both, and compare: the offset's error
against its stated uncertainty, and the 3D error against truth of the estimated flight
against the synchronised one (same throw, same scene; cluttered by default). The
unsynchronised flight is detected a second time with the true offset (``sync = OFFSET_S``):
the difference between that and the synchronised flight is the detector seeing other right
images (the ball elsewhere against the clutter), not the estimate.

The seeds default to 400..403: neither the tests' seed 0 nor the seeds the estimator and its
outlier rule were developed and diagnosed on (0, 1, 21, 22, 300..303; the joint fit of
:mod:`throwcli.detect.sync_fit` on the tuning range ``--tuning``, seeds 500..503). Writes
``docs/data/sync.csv`` (one row per flight) and, with ``--docs``, the table between the
generated markers of docs/time.md. Each row also carries the interpolation search's own
offset (the joint fit's start) and the Cramer-Rao bound of the offset at the detected
centres' measured noise (the path model's information at the true centres times that noise).

Run: ``python scripts/bench_sync.py --docs docs/time.md`` (4 seeds x 9 offsets, 48 frames;
4 to 7 minutes on the 2-core development machine, depending on its load: every
unsynchronised flight is detected twice, :mod:`throwcli.detect.sync`); the tuning range:
``python scripts/bench_sync.py --tuning --csv /tmp/sync_tuning.csv``.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
OFFSETS_MS = (0.0, 0.1, -0.1, 0.5, -0.5, 1.0, -1.0, 2.0, -2.0)
#: the seeds the joint fit was developed and checked on (never the held-out default)
TUNING_SEEDS = (500, 501, 502, 503)
#: the project's generated-section markers (scripts/check_docs.py); the command is filled in
BEGIN = "<!-- generated [sync] by: {cmd} -->"
END = "<!-- end generated [sync] -->"


def run(seeds, offsets_ms, frames: int, jitter_s: float, clutter: bool) -> pd.DataFrame:
    """One row per (seed, offset): the estimate, its error and sigma, and the 3D errors."""
    from throwcli.detect.flight import detect_flight, detection_errors
    from throwcli.detect.sync import estimate_offset
    from throwcli.io.flight import load_flight
    from throwcli.simulate import build_scene_cache, flight_rng, plan_flight
    from throwcli.simulate.flight import write_flight
    from throwcli.simulate.rig import build_rig
    from throwcli.simulate.timing import write_unsynced_flight

    rows = []
    rig = build_rig()
    with tempfile.TemporaryDirectory(prefix="bench_sync_") as tmp:
        tmp = Path(tmp)
        for seed in seeds:
            cache = build_scene_cache(rig, seed, clutter)
            plan = plan_flight(rig, flight_rng(seed, 0), frames)
            ref_dir = write_flight(cache, plan, tmp / f"s{seed}_synced", {"seed": seed, "flight": 0})
            ref = detect_flight(ref_dir)
            e_ref = detection_errors(ref.tracks, load_flight(ref_dir).truth)
            for off_ms in offsets_ms:
                folder = tmp / f"s{seed}_{off_ms:+g}"
                write_unsynced_flight(cache, plan, folder, {"seed": seed, "flight": 0}, offset_s=off_ms * 1e-3,
                                      jitter_s=jitter_s, seed=seed + 1)
                flight = load_flight(folder)
                got = detect_flight(flight)
                s = got.summary.sync
                e = detection_errors(got.tracks, flight.truth)
                # the estimator fed the true 2D centres (truth.csv): what is left without the
                # detector's noise; and that noise (RMS of detected - true centre, px)
                tracks = got.tracks.set_index("frame")
                truth = pd.read_csv(folder / "truth.csv").set_index("frame").loc[tracks.index]
                stamps = pd.read_csv(folder / "timestamps.csv")
                tl = stamps[stamps.camera == "left"].set_index("frame").t.loc[tracks.index].to_numpy()
                tr = stamps[stamps.camera == "right"].set_index("frame").t.loc[tracks.index].to_numpy()
                fr = tracks.index.to_numpy()
                cols_l, cols_r = ["left_u", "left_v"], ["right_u", "right_v"]
                ideal = estimate_offset(flight.calibration, tl, truth[cols_l].to_numpy(), fr, tr, truth[cols_r].to_numpy(), fr,
                                        1.0 / flight.fps)
                okm = (tracks.status == "ok").to_numpy()
                miss = tracks[cols_l + cols_r].to_numpy()[okm] - truth[cols_l + cols_r].to_numpy()[okm]
                # the same detections aligned with the true offset: what a perfect estimate gives
                toml = folder / "flight.toml"
                toml.write_text(toml.read_text().replace('sync = "estimate"', f"sync = {off_ms * 1e-3!r}"))
                e_true = detection_errors(detect_flight(folder).tracks, flight.truth)
                est = s.offset_s if s is not None and s.uncertainty_s is not None else float("nan")
                interp = s.estimate.interpolation_offset_s if s is not None and s.estimate is not None else float("nan")
                noise = float(np.sqrt(np.mean(miss ** 2)))
                # the ball's image speed in the right camera (true centres against the right stamps)
                tru = truth[cols_r].to_numpy()
                speed = float(np.median(np.hypot(*np.gradient(tru, tr, axis=0).T)))
                # the Cramer-Rao bound of the offset for white centre noise of the detected
                # centres' RMS: the path model's information at the true centres
                bound = ideal.fit.sigma_per_px_s * noise if ideal is not None and ideal.fit is not None else float("nan")
                rows.append({
                    "seed": seed, "offset_us": off_ms * 1e3, "estimate_us": est * 1e6,
                    "error_us": (est - off_ms * 1e-3) * 1e6,
                    "method": s.estimate.method if s is not None and s.estimate is not None else "none",
                    "error_interpolation_us": (interp - off_ms * 1e-3) * 1e6, "bound_us": bound * 1e6,
                    "error_true_centres_us": ((ideal.offset_s if ideal is not None else float("nan")) - off_ms * 1e-3) * 1e6,
                    "centre_noise_px": noise, "right_speed_px_s": speed, "sigma_us": (s.uncertainty_s or float("nan")) * 1e6 if s else float("nan"),
                    "frames": len(got.tracks), "ok": int((got.tracks.status == "ok").sum()),
                    "ok_synced": int((ref.tracks.status == "ok").sum()),
                    "mean_mm": float(np.mean(e)) * 1e3, "mean_synced_mm": float(np.mean(e_ref)) * 1e3,
                    "mean_true_offset_mm": float(np.mean(e_true)) * 1e3,
                    "median_mm": float(np.median(e)) * 1e3, "median_synced_mm": float(np.median(e_ref)) * 1e3,
                })
                r = rows[-1]
                print(f"seed {seed} offset {off_ms:+.1f} ms: estimate {r['estimate_us']:+.1f} us "
                      f"(error {r['error_us']:+.1f} ± {r['sigma_us']:.1f}, {r['method']}; interpolation {r['error_interpolation_us']:+.1f}; "
                      f"bound {r['bound_us']:.1f}), ok {r['ok']}/{r['frames']} (synced {r['ok_synced']}), "
                      f"mean 3D {r['mean_mm']:.3f} mm (true offset {r['mean_true_offset_mm']:.3f}) vs {r['mean_synced_mm']:.3f} synced",
                      flush=True)
    return pd.DataFrame(rows)


def table(df: pd.DataFrame, command: str) -> str:
    """The markdown table (between the generated markers) of :func:`run`'s rows."""
    lines = [BEGIN.format(cmd=command), (f"Regenerate: `{command}` ({df.seed.nunique()} seeds, {int(df.frames.max())} frames per flight, "
                     f"20 µs jitter per frame and camera, {'cluttered' if 'plain' not in command else 'plain'} scene)."), "",
             ("| offset | flights | offset error, median / worst | stated σ, median | bound at the centres' noise, median | "
              "within 20 µs | within 3σ | joint fit used | interpolation alone: error median / worst | "
              "error from the true centres, worst | detected centres' noise (RMS) | right image speed, median | "
             "3D error mean: estimated / true offset / synchronised | ratio to synchronised (all flights) | worst flight | "
             "ok frames / synchronised |"),
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for off, g in df.groupby("offset_us", sort=False):
        err = g.error_us.abs()
        # pooled over the flights: one flight's ratio mixes the sync with the detection noise of
        # its differently rendered right images (see the true-offset column)
        pooled = g.mean_mm.mean() / g.mean_synced_mm.mean()
        worst = (g.mean_mm / g.mean_synced_mm).max()
        ei = g.error_interpolation_us.abs()
        lines.append(f"| {off / 1e3:+.1f} ms | {len(g)} | {err.median():.1f} / {err.max():.1f} µs | {g.sigma_us.median():.1f} µs | "
                     f"{g.bound_us.median():.1f} µs | "
                     f"{int((err <= 20).sum())} of {len(g)} | {int((err <= 3 * g.sigma_us).sum())} of {len(g)} | "
                     f"{int((g.method == 'joint fit').sum())} of {len(g)} | {ei.median():.1f} / {ei.max():.1f} µs | "
                     f"{g.error_true_centres_us.abs().max():.1f} µs | {g.centre_noise_px.median():.2f} px | "
                     f"{g.right_speed_px_s.median() / 1e3:.2f} px/ms | "
                     f"{g.mean_mm.mean():.3f} / {g.mean_true_offset_mm.mean():.3f} / {g.mean_synced_mm.mean():.3f} mm | "
                     f"{pooled:.2f}x | {worst:.2f}x | {int(g.ok.sum())} / {int(g.ok_synced.sum())} |")
    # the flights of one seed share its left images (and so most of the offset's error): one
    # sample per seed, its mean error over the offsets in units of its bound
    z = (df.error_us / df.bound_us).groupby(df.seed).mean()
    lines += ["", ("Offset error in units of the Cramér-Rao bound, one sample per seed (the mean over its offsets): "
                   + ", ".join(f"{v:+.2f}" for v in z) + f"; RMS {np.sqrt(np.mean(z ** 2)):.2f} "
                   "(about 1 for an estimator at the bound).")]
    lines.append(END)
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, nargs="+", default=[400, 401, 402, 403])
    ap.add_argument("--tuning", action="store_true", help=f"the tuning seeds {TUNING_SEEDS} instead of --seeds")
    ap.add_argument("--offsets-ms", type=float, nargs="+", default=list(OFFSETS_MS))
    ap.add_argument("--frames", type=int, default=48)
    ap.add_argument("--jitter-us", type=float, default=20.0)
    ap.add_argument("--plain", action="store_true", help="the plain scene (default: the cluttered one)")
    ap.add_argument("--csv", type=Path, default=ROOT / "docs" / "data" / "sync.csv")
    ap.add_argument("--docs", type=Path, help="rewrite the generated table in this markdown file (docs/time.md)")
    ap.add_argument("--from-csv", type=Path, help="make the table from this earlier run's CSV instead of running")
    a = ap.parse_args(argv)
    if a.tuning:
        a.seeds = list(TUNING_SEEDS)
    t0 = time.perf_counter()
    if a.from_csv:
        df = pd.read_csv(a.from_csv)
    else:
        df = run(a.seeds, a.offsets_ms, a.frames, a.jitter_us * 1e-6, not a.plain)
        a.csv.parent.mkdir(parents=True, exist_ok=True)
        df.to_csv(a.csv, index=False, float_format="%.6g")
    cmd = "python scripts/bench_sync.py" + ("" if a.seeds == [400, 401, 402, 403] else " --tuning" if a.tuning
                                             else " --seeds " + " ".join(map(str, a.seeds))) \
        + (" --plain" if a.plain else "") + (f" --docs {a.docs}" if a.docs else "")
    text = table(df, cmd)
    print(text)
    if a.docs:
        doc = a.docs.read_text()
        start = doc.find(BEGIN.split("{cmd}")[0])
        if start >= 0 and END in doc:
            doc = doc[:start] + text + doc[doc.index(END) + len(END):]
        else:
            doc = doc.rstrip("\n") + "\n\n" + text + "\n"
        a.docs.write_text(doc)
    print(f"{time.perf_counter() - t0:.0f} s", file=sys.stderr)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
