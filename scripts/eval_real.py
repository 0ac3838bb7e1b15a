"""Evaluate flight prediction on a set of recorded trajectories and regenerate the
[real-data] section of docs/prediction.md.

    python scripts/eval_real.py --data PATH --out DIR [--docs docs/prediction.md]
        [--table-z 0] [--ball-radius 0.02] [--observed 30] [--folds 5] [--methods a,b]

PATH is a database CSV (``trajectory,index,t,x,y,z``) or a folder of ``t,x,y,z`` CSVs (one
trajectory each). The protocol is :mod:`throwcli.predict.trajeval` (every trajectory a query,
grouped leave-one-out, fitted constants from grouped cross-validation). DIR receives the
tables of ``throwcli evaluate --recordings`` (evaluation_horizons.csv, evaluation_ttg.csv,
evaluation_constants.csv, the per-query CSVs) and ``timing.txt``; ``--docs`` rewrites only the
text between ``<!-- generated [real-data] ...`` and ``<!-- end generated [real-data] -->`` from
DIR's tables (``--docs-only`` rewrites it from an earlier DIR without evaluating again).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

BEGIN = "<!-- generated [real-data] by: python scripts/eval_real.py --data PATH --out docs/data/real --docs docs/prediction.md -->"
END = "<!-- end generated [real-data] -->"
PLACEHOLDER = "<!-- place of the [real-data] section"
ORDER = ["+10", "+20", "+40", "+100ms", "+200ms", "+300ms", "+400ms"]
LABEL = {
    "hybrid": "**hybrid** (`predict`'s default: physics fit blended with the k-NN)",
    "physics": "physics fit alone (`--method physics`)",
    "knn-thesis-positions": "thesis k-NN, coordinate comparison (k = 3, P_or = 20 %)",
    "knn-thesis-deltas": "thesis k-NN, deltas (k = 3, P_or = 20 %)",
    "knn-deltas-k12-fit": "k-NN deltas, k = 12, fitted weights",
    "ukf": "UKF: drag, Magnus, bounce (baseline)",
    "kalman": "Kalman, constant acceleration (2.2.5)",
    "drag": "drag fit (2.2.3)",
    "poly2": "quadratic fit (2.2.4)",
}


def _mm(v) -> str:
    return "" if pd.isna(v) else f"{1e3 * v:.1f}"


def section(out: Path, data_name: str, elapsed: str) -> str:
    """The generated markdown from the tables in ``out``."""
    h = pd.read_csv(out / "evaluation_horizons.csv")
    ttg = pd.read_csv(out / "evaluation_ttg.csv")
    consts = pd.read_csv(out / "evaluation_constants.csv")
    cols = [c for c in ORDER if c in set(h["horizon"])]
    med = h.pivot(index="method", columns="horizon", values="median")
    p95 = h.pivot(index="method", columns="horizon", values="p95")
    cov = h.pivot(index="method", columns="horizon", values="coverage")
    nq = h.pivot(index="method", columns="horizon", values="queries")
    c90 = h.pivot(index="method", columns="horizon", values="coverage90")
    methods = [m for m in LABEL if m in med.index] + [m for m in med.index if m not in LABEL]
    lines = [BEGIN, ""]
    lines.append(f"Data: {data_name}. Command: `python scripts/eval_real.py --data PATH --out docs/data/real --docs docs/prediction.md` "
                 f"(`throwcli evaluate --recordings PATH --table-z 0 --ball-radius 0.02` writes the same tables); {elapsed}. "
                 "Every trajectory is a query: its first 30 samples observed, predicted from all the others (leave-one-out; the "
                 "set names no sessions, so each trajectory is its own group); the constants the physics and the hybrid fit "
                 f"(drag, bounce map, Magnus prior, forgetting time, blend weight, the 90 % scales of the position and of the intercept) come from {len(consts)} grouped folds, "
                 "fitted on the folds that do not hold the query (the hyperparameters chosen by leave-one-out inside those folds): "
                 "no reported query tuned what predicts it. Horizons: `+h` the true sample h samples after the last observed one, "
                 "`+t ms` the true position t ms after it (interpolated, not inside a dropout).")
    lines.append("")
    lines.append("Median / 95th percentile of the position error, mm (queries with a truth at that horizon; coverage 100 % "
                 "for every method unless marked):")
    lines.append("")
    lines.append("| method | " + " | ".join(cols) + " |")
    lines.append("|---|" + "---|" * len(cols))
    for m in methods:
        cells = []
        for c in cols:
            s = f"{_mm(med.loc[m, c])} / {_mm(p95.loc[m, c])}"
            if cov.loc[m, c] < 0.9995:
                s += f" ({cov.loc[m, c]:.0%})"
            cells.append(s)
        lines.append(f"| {LABEL.get(m, m)} | " + " | ".join(cells) + " |")
    lines.append("| queries | " + " | ".join(f"{int(nq.iloc[0][c])}" for c in cols) + " |")
    lines.append("")
    if "hybrid" in c90.index:
        lines.append("Measured coverage of the hybrid's 90 % region (true position within `radius90` of the prediction): "
                     + ", ".join(f"{c} {c90.loc['hybrid', c]:.0%}" for c in cols) + ".")
        lines.append("")
    # targets
    base = [m for m in ("ukf", "kalman", "drag", "poly2", "knn-thesis-positions", "knn-thesis-deltas") if m in med.index]
    if "hybrid" in med.index:
        beats = [c for c in cols if all(med.loc["hybrid", c] < med.loc[b, c] for b in base)]
        lines.append(f"Against the targets: median at +40 samples {_mm(med.loc['hybrid', '+40'])} mm (target <= 50 mm: "
                     f"{'met' if med.loc['hybrid', '+40'] <= 0.05 else 'missed'}); better than every baseline and the thesis k-NN at "
                     f"{len(beats)} of {len(cols)} horizons ({', '.join(beats)})"
                     + ("" if len(beats) == len(cols) else f"; not at {', '.join(c for c in cols if c not in beats)}") + ".")
        lines.append("")
    # time to go
    lines.append("Time to go (the catch decision): the ball arrives at its last recorded sample; the catch plane is the vertical "
                 "plane through it across the ball's horizontal velocity there. Observed: every sample up to the time to go "
                 "before the arrival. Predicted intercept = where the predicted path first crosses that plane. Median point "
                 "error (mm) / median time error (ms); success = both within 15 mm and 5 ms (the criterion the thesis cites); "
                 "possible = share of queries with `t_estimate + t_move <= t_flight` (t_move 33.5 ms). Split by whether the "
                 "true path bounces between the last observed sample and the arrival.")
    lines.append("")
    show = [m for m in ("hybrid", "physics", "ukf", "knn-thesis-positions", "knn-thesis-deltas", "kalman", "poly2") if m in set(ttg["method"])]
    lines.append("| time to go | bounce between | queries | " + " | ".join(show) + " |")
    lines.append("|---|---|---|" + "---|" * len(show))
    for (tg, b), g in ttg.groupby(["ttg_s", "bounce"], sort=False):
        row = {r.method: r for r in g.itertuples()}
        q = int(g["queries"].iloc[0])
        cells = []
        for m in show:
            r = row.get(m)
            cells.append("" if r is None else f"{_mm(r.median_m)} / {1e3 * r.median_s:.1f}; {r.success:.0%} ok, {r.possible:.0%} possible")
        lines.append(f"| {int(round(tg * 1000))} ms | {'yes' if b else 'no'} | {q} | " + " | ".join(cells) + " |")
    lines.append("")
    all_path = out / "evaluation_ttg_all.csv"
    if all_path.is_file():
        ta = pd.read_csv(all_path)
        lines.append("The same, bounce or not (every query at that time to go):")
        lines.append("")
        lines.append("| time to go | queries | " + " | ".join(show) + " |")
        lines.append("|---|---|" + "---|" * len(show))
        for tg, g in ta.groupby("ttg_s", sort=False):
            row = {r.method: r for r in g.itertuples()}
            cells = []
            for m in show:
                r = row.get(m)
                cells.append("" if r is None else f"{_mm(r.median_m)} / {1e3 * r.median_s:.1f}; {r.success:.0%} ok")
            lines.append(f"| {int(round(tg * 1000))} ms | {int(g['queries'].iloc[0])} | " + " | ".join(cells) + " |")
        lines.append("")
        ttg_base = [m for m in ("ukf", "kalman", "drag", "poly2", "knn-thesis-positions", "knn-thesis-deltas") if m in set(ta["method"])]
        if "hybrid" in set(ta["method"]):
            def med_at(frame, m, tg, b=None):
                sel = (frame.method == m) & np.isclose(frame.ttg_s, tg)
                if b is not None:
                    sel &= frame.bounce == b
                v = frame.loc[sel, "median_m"]
                return float(v.iloc[0]) if len(v) else np.nan
            goals = [tg for tg in (0.1, 0.2, 0.3) if np.isclose(ta.ttg_s, tg).any()]
            wins = [tg for tg in goals if all(med_at(ta, "hybrid", tg) < med_at(ta, b, tg) for b in ttg_base)]
            losses = [(tg, bb, b) for tg in goals for bb in (False, True) for b in ttg_base
                      if med_at(ttg, "hybrid", tg, bb) >= med_at(ttg, b, tg, bb)]
            lines.append("Against the time-to-go targets: the hybrid's median intercept error is below every baseline's and the "
                         f"thesis k-NN's at {len(wins)} of {len(goals)} of the times to go 100/200/300 ms over all queries"
                         + ("" if len(wins) == len(goals) else f" (not at {', '.join(f'{int(round(1e3 * t))} ms' for t in goals if t not in wins)})")
                         + ("; split by a bounce between, every cell too." if not losses else
                            "; split by a bounce between, not in " + ", ".join(
                                f"{int(round(1e3 * tg))} ms {'bounce' if bb else 'no bounce'} ({b} {_mm(med_at(ttg, b, tg, bb))} mm against "
                                f"{_mm(med_at(ttg, 'hybrid', tg, bb))} mm)" for tg, bb, b in losses) + "."))
            lines.append("")
    if "coverage90" in ttg.columns:
        hy = ttg[ttg["method"] == "hybrid"]
        if len(hy):
            text = ("Measured coverage of the hybrid's 90 % intercept radius (`intercept.csv` `radius90`: the spread at the crossing "
                    "times the intercept's own scale, fitted on the training folds' time-to-go queries; true arrival point within it)")
            if all_path.is_file():
                ha = pd.read_csv(all_path)
                ha = ha[ha["method"] == "hybrid"]
                text += ", every query at that time to go: " + ", ".join(f"{int(round(r.ttg_s * 1000))} ms {r.coverage90:.0%} ({int(r.queries)})"
                                                                         for r in ha.itertuples())
            text += "; split by a bounce between (queries): " + ", ".join(
                f"{int(round(r.ttg_s * 1000))} ms {'bounce' if r.bounce else 'no bounce'} {r.coverage90:.0%} ({int(r.queries)})"
                for r in hy.itertuples()) + "."
            lines.append(text)
            lines.append("")
    c = consts.iloc[0]
    lines.append("Fitted on the training folds (per fold in `evaluation_constants.csv`): drag coefficient "
                 f"{consts['kd'].min():.3f}-{consts['kd'].max():.3f} 1/m, Magnus prior {', '.join(sorted({f'{v:g}' for v in consts['prior_w']}))} 1/s, "
                 f"forgetting time {', '.join(sorted({f'{v:g}' for v in consts['forget_s']}))} s, blend weight of physics per horizon bin "
                 f"(25 ms ... 500 ms ahead) {'; '.join(sorted(set(consts['blend_by_tau'].astype(str))))}; bounce map from {int(c['bounces'])} bounces, vertical "
                 f"restitution e_n {consts['e_n'].min():.2f}-{consts['e_n'].max():.2f}, tangential {consts['bxx'].min():.2f}-{consts['byy'].max():.2f}.")
    lines.append("")
    lines.append(END)
    return "\n".join(lines)


def write_docs(docs: Path, text: str) -> None:
    """Replace the [real-data] section (or its placeholder line) of ``docs`` with ``text``."""
    s = docs.read_text(encoding="utf-8")
    if BEGIN.split(" by:")[0] in s:
        i = s.index(BEGIN.split(" by:")[0])
        j = s.index(END, i) + len(END)
        s = s[:i] + text + s[j:]
    elif PLACEHOLDER in s:
        i = s.index(PLACEHOLDER)
        j = s.index("-->", i) + 3
        s = s[:i] + text + s[j:]
    else:
        s = s.rstrip("\n") + "\n\n" + text + "\n"
    docs.write_text(s, encoding="utf-8")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=Path, required=True)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--docs", type=Path, default=None)
    ap.add_argument("--docs-only", action="store_true")
    ap.add_argument("--table-z", type=float, default=0.0)
    ap.add_argument("--ball-radius", type=float, default=0.02)
    ap.add_argument("--observed", type=int, default=30)
    ap.add_argument("--folds", type=int, default=5)
    ap.add_argument("--methods", default=None)
    ap.add_argument("--name", default="a set of 139 real table-tennis trajectories (TT3D ground truth, not distributed)")
    a = ap.parse_args(argv)
    elapsed = ""
    if not a.docs_only:
        from throwcli.predict.evaluate import run_recordings_evaluation

        t0 = time.perf_counter()
        res, rec = run_recordings_evaluation(a.data, a.out, n_observed=a.observed, folds=a.folds,
                                             methods=a.methods.split(",") if a.methods else None, table_z=a.table_z,
                                             ball_radius=a.ball_radius, progress=lambda d, n: print(f"\r{d}/{n}", end="", file=sys.stderr))
        wall = time.perf_counter() - t0
        ms = ", ".join(f"{k} {v:.2f} ms" for k, v in res.per_prediction_ms.items())
        elapsed = f"{wall:.0f} s wall on {os.cpu_count()} cores"
        (a.out / "timing.txt").write_text(f"wall {wall:.1f} s on {os.cpu_count()} cores; median compute per prediction: {ms}\n")
        print(f"\n{len(rec.ids)} queries in {wall:.1f} s; per prediction: {ms}")
    elif (a.out / "timing.txt").is_file():
        elapsed = (a.out / "timing.txt").read_text().split(";")[0].replace("wall ", "").strip() + " wall"
    if a.docs is not None:
        write_docs(a.docs, section(a.out, a.name, elapsed or "time not recorded"))
        print(f"rewrote the [real-data] section of {a.docs}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
