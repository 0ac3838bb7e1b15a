"""Regenerate the generated sections of README.md and docs/ from the tables under docs/data/.

Every number in a table of the docs comes from a command; this script is that command for
the sections below (``scripts/check_docs.py`` checks that every table lies in a generated
section and that the section names its command). Each section sits between
``<!-- generated [ID] by: COMMAND -->`` and ``<!-- end generated [ID] -->``; everything
outside the sections (prose, other people's sections) is kept as it is.

Pages from the committed tables (seconds, no measurement)::

    python scripts/make_docs.py pages            # all of the below
    python scripts/make_docs.py results          # docs/results.md [report] + docs/results_figures/
    python scripts/make_docs.py prediction       # docs/prediction.md [knn-speed] [smoothing] [evaluation] + docs/prediction_evaluation.png
    python scripts/make_docs.py readme           # README.md [readme-accuracy] [readme-prediction] [readme-speed]

Whether the pages say what the tables say (every section as this script would write it;
figures aside)::

    python scripts/make_docs.py check

The tables themselves (minutes; they measure on this machine and replace docs/data/)::

    python scripts/make_docs.py bench-data       # throwcli bench on flights/sample_plain -> docs/data/bench/
    python scripts/make_docs.py evaluation-data  # throwcli simulate + detect + evaluate -> docs/data/evaluation/

``docs/accuracy.csv`` (read by [smoothing]) is written by ``python scripts/accuracy.py --write-docs``.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd

REPO = Path(__file__).resolve().parents[1]
DATA = REPO / "docs" / "data"
BENCH_DATA = DATA / "bench"
EVAL_DATA = DATA / "evaluation"
#: The throwcli of this interpreter's environment (the one that imports this checkout).
THROWCLI = [str(Path(sys.executable).with_name("throwcli")) if Path(sys.executable).with_name("throwcli").is_file() else "throwcli"]

#: The bench runs behind docs/results.md: folder name -> throwcli bench options (after the flight).
BENCH_RUNS = {
    "sample_plain": ["--repeat", "100", "--cli-wall", "3", "--throughput"],
    "sample_plain_sweeps": ["--repeat", "5", "--sweeps", "all", "--sweep-repeat", "3", "--sweep-stride", "4"],
}
BENCH_FLIGHT = "flights/sample_plain"
#: What a bench folder keeps under docs/data (the rest is large or derived).
BENCH_KEEP = ("summary.csv", "ratios.csv", "realtime.csv", "rates.csv", "frames.csv", "cli.csv", "throughput.csv",
              "sweeps.csv", "sweep_summary.csv", "machine.json")
#: The evaluation behind docs/prediction.md: new simulated flights (seeds the database never used).
EVAL_SIMULATE = ["--flights", "8", "--seed", "40", "--db-size", "0"]
EVAL_OPTIONS = ["--max-queries", "60"]
EVAL_N = 20  # the observed count the table shows
#: Thesis Table 4 (RTS tracking error, real flights, mm) by (detector, background use).
THESIS_TABLE4 = {("hough", "subtracted"): 2.73, ("hough", "untouched"): 25.81, ("ransac", "subtracted"): 2.78, ("ransac", "untouched"): 25.96}


def _cmd(name: str) -> str:
    return f"python scripts/make_docs.py {name}"


def _sys_path() -> None:
    if str(REPO) not in sys.path:
        sys.path.insert(0, str(REPO))


def _splice(page: Path, section: str, command: str, body: str) -> None:
    from throwcli.bench.report import splice_section

    page.write_text(splice_section(page.read_text(), section, command, body))


def _table(header, rows) -> str:
    out = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    out += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(out) + "\n"


def _outcome(v: float, limit: float) -> str:
    if not np.isfinite(v):
        return f"{limit:g} ms: not measured"
    return f"{limit:g} ms: met" if v <= limit else f"{limit:g} ms: **missed** by {v / limit:.2f}x"


# --- data (measured) ----------------------------------------------------------------------

def bench_data() -> None:
    """Run the bench behind docs/results.md and keep its small tables under docs/data/bench/."""
    with tempfile.TemporaryDirectory(prefix="throwcli-bench-") as tmp:
        for name, opts in BENCH_RUNS.items():
            out = Path(tmp) / name
            subprocess.run([*THROWCLI, "bench", BENCH_FLIGHT, *opts, "--no-plots", "--out", str(out)], cwd=REPO, check=True)
            keep_bench(out, BENCH_DATA / name)


def keep_bench(out: Path, dest: Path) -> None:
    """Copy a bench folder's small tables to ``dest`` (replaced), with ``frame_stats.csv``
    instead of the large ``timings.csv``."""
    _sys_path()
    from throwcli.bench.report import frame_stats

    if dest.exists():
        shutil.rmtree(dest)
    dest.mkdir(parents=True)
    for f in BENCH_KEEP:
        if (out / f).is_file():
            shutil.copyfile(out / f, dest / f)
    frame_stats(pd.read_csv(out / "timings.csv")).to_csv(dest / "frame_stats.csv", index=False, float_format="%.6g")
    print(f"wrote {dest}")


def evaluation_data() -> None:
    """Simulate new flights, detect them, evaluate every method; keep evaluation.csv."""
    with tempfile.TemporaryDirectory(prefix="throwcli-eval-") as tmp:
        tmp = Path(tmp)
        subprocess.run([*THROWCLI, "simulate", str(tmp / "sim"), *EVAL_SIMULATE], cwd=REPO, check=True)
        flights = sorted(p for p in (tmp / "sim").iterdir() if (p / "flight.toml").is_file())
        for fl in flights:
            subprocess.run([*THROWCLI, "detect", str(fl), "--out", str(tmp / "tracks" / fl.name)], cwd=REPO, check=True,
                           stdout=subprocess.DEVNULL)
        subprocess.run([*THROWCLI, "evaluate", "--db", "reference_db/reference_db.csv", "--flights", *map(str, flights),
                        "--tracks-dir", str(tmp / "tracks"), *EVAL_OPTIONS, "--out", str(tmp / "evaluation")], cwd=REPO, check=True)
        EVAL_DATA.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(tmp / "evaluation" / "evaluation.csv", EVAL_DATA / "evaluation.csv")
        meta = {"simulate": EVAL_SIMULATE, "evaluate": EVAL_OPTIONS, "database": "reference_db/reference_db.csv",
                "flights": len(flights)}
        (EVAL_DATA / "evaluation.json").write_text(json.dumps(meta, indent=2) + "\n")
        print(f"wrote {(EVAL_DATA / 'evaluation.csv').relative_to(REPO)}")


# --- pages (from docs/data) ---------------------------------------------------------------

def results_page() -> None:
    """docs/results.md's [report] section and docs/results_figures/ from docs/data/bench/."""
    _sys_path()
    from throwcli.bench.report import build_report
    from throwcli.plots.bench import write_bench_plots

    # relative to the repository (the current folder, see main): the page names its inputs so
    dirs = [(BENCH_DATA / n).relative_to(REPO) for n in BENCH_RUNS if (BENCH_DATA / n / "summary.csv").is_file()]
    page = REPO / "docs" / "results.md"
    figs = REPO / "docs" / "results_figures"
    for n in BENCH_RUNS:
        # figures of an earlier run that this one no longer has must not stay behind
        shutil.rmtree(figs / n, ignore_errors=True)
    _, n_fig = build_report(dirs, page, figs, base=page, command=_cmd("results"), plot=write_bench_plots)
    print(f"wrote docs/results.md ({n_fig} figures)")


def _bench_tables():
    s = pd.read_csv(BENCH_DATA / "sample_plain" / "summary.csv")
    meta = json.loads((BENCH_DATA / "sample_plain" / "machine.json").read_text())
    sw_path = BENCH_DATA / "sample_plain_sweeps" / "sweeps.csv"
    sw = pd.read_csv(sw_path) if sw_path.is_file() else None
    return s, meta, sw


def _knn_speed() -> str:
    s, meta, sw = _bench_tables()

    def med(stage):
        r = s[(s.backend == meta.get("primary", "cpu")) & (s.stage == stage)]
        return float(r["median"].iloc[0]) if len(r) else float("nan")

    p = meta.get("predict") or {}
    n_db = (meta.get("database") or {}).get("trajectories", "?")
    frames = next(iter((meta.get("frames") or {"?": "?"}).values()))
    rows = [[f"{n_db} trajectories, per frame of the bundled flight ({p.get('mode')}, k = {p.get('k')}, n = {p.get('min_observed')}..{frames})",
             f"{med('knn'):.3f} ms", f"{med('predict'):.3f} ms", _outcome(med("predict"), 0.2)]]
    if sw is not None:
        k = sw[sw.sweep == "knn_large"]
        for mode in ("positions", "deltas"):
            km = k[(k.variant == mode) & (k.group == "knn_match")]
            kp = k[(k.variant == mode) & (k.group == "predict")]
            if not len(km):
                continue
            # the median over the observed counts of each count's median over the repeats
            a = float(km.groupby("frame").ms.median().median())
            b = float(kp.groupby("frame").ms.median().median()) if len(kp) else float("nan")
            ns = sorted(km.frame.unique())
            rows.append([f"{int(km.x.iloc[0]):,} trajectories, {mode} (median over n = {ns[0]}..{ns[-1]})", f"{a:.1f} ms", f"{b:.1f} ms", _outcome(b, 50.0)])
    m = meta.get("machine", {})
    head = (f"Measured by `throwcli bench {BENCH_FLIGHT} {' '.join(BENCH_RUNS['sample_plain'])}` and its `knn_large` sweep "
            f"(tables in `docs/data/bench/`, see [results](results.md)); {m.get('cores', '?')} cores, load average "
            f"{m.get('load_average', '?')} at the end, {m.get('date', '?')}; medians:\n\n")
    return head + _table(["case", "k-NN match", "match + prediction", "target"], rows)


def _smoothing() -> str:
    acc = pd.read_csv(LAB_CSV)
    by = {c: r for c, r in zip(acc.condition, acc.itertuples())}
    rows = []
    for det in ("hough", "ransac"):
        for use, cond, thesis_key in (("used (gate, default)", f"{det}, background (gate, default)", "subtracted"),
                                      ("subtracted (eq. 3.4.1)", f"{det}, background subtracted (eq. 3.4.1)", "subtracted"),
                                      ("untouched", f"{det}, background untouched", "untouched")):
            r = by.get(cond)
            th = THESIS_TABLE4[(det, thesis_key)]
            th_txt = f"{th} mm" + (" (subtracted)" if use.startswith("used") else "")
            if r is None:
                rows.append([det.replace("ransac", "RANSAC").replace("hough", "Hough"), use, th_txt, "n/a", "n/a"])
                continue
            ok = f" ({r.frames_ok_pct:.0f} % of frames)" if r.frames_ok_pct < 99.5 else ""
            rows.append([det.replace("ransac", "RANSAC").replace("hough", "Hough"), use, th_txt, f"{r.tracking_error_mm:.2f} mm",
                         f"{r.median_mm:.2f} / {r.p95_mm:.2f} mm{ok}"])
    n_fl = int(acc.flights.max()) if "flights" in acc else "?"
    n_fr = int(acc.frames.max()) if "frames" in acc else "?"
    return (_table(["detection algorithm", "background", "thesis Table 4 (RTS, real flights)",
                    f"throwcli (RTS, {n_fl} simulated cluttered flights)", "throwcli 3D error vs truth, median / p95"], rows)
            + f"\nFrom `docs/data/accuracy_lab.csv` ({n_fl} flights, {n_fr} stereo frames), written by "
              f"`python scripts/accuracy.py --lab-seeds 21 22 23 24 25 26 --write-docs`.\n")


LAB_CSV = REPO / "docs" / "data" / "accuracy_lab.csv"


EVAL_ROWS = [
    ("knn-deltas-k3-u-or20", "knn-deltas-k3-u-or20 (`--method knn`'s default; the thesis names no best variant)"),
    ("knn-deltas-k3-w-or20", None), ("knn-deltas-k5-w-or20", None), ("knn-deltas-k8-fit-or20", None),
    ("knn-deltas-k12-fit-or20", None), ("knn-positions-k3-u-or20", None), ("knn-deltas-k3-u-or0", None),
    ("drag", "drag (2.2.3)"), ("kalman", "kalman (2.2.5)"), ("poly2", "poly2 (2.2.4)"),
]


def _evaluation() -> str:
    t = pd.read_csv(EVAL_DATA / "evaluation.csv")
    meta = json.loads((EVAL_DATA / "evaluation.json").read_text()) if (EVAL_DATA / "evaluation.json").is_file() else {}
    t = t[t.n == EVAL_N]
    cols = [(src, m) for src in ("truth", "tracks", "loo") for m in ("end", "intercept")]
    rows = []
    for name, label in EVAL_ROWS:
        cells = [label or name]
        cov = []
        for src, metric in cols:
            r = t[(t.method == name) & (t.source == src) & (t.metric == metric)]
            if len(r):
                cells.append(f"{r['median'].iloc[0] * 1e3:.1f} / {r['p95'].iloc[0] * 1e3:.1f}")
                cov.append(float(r["coverage"].iloc[0]))
            else:
                cells.append("n/a")
        cells.append(f"{min(cov) * 100:.0f} %" if cov else "n/a")
        rows.append(cells)
    q = t.groupby("source")["queries"].max().to_dict() if "queries" in t else {}
    sim = " ".join(meta.get("simulate", EVAL_SIMULATE))
    head = (f"Bundled database `reference_db/reference_db.csv`; {meta.get('flights', '?')} new flights from "
            f"`throwcli simulate DIR {sim}` (seeds the database never used), each also run through `throwcli detect` so that "
            f"`tracks` scores the prediction from detect's own track against truth; {q.get('loo', '?')} leave-one-out (`loo`) "
            f"queries. n = {EVAL_N} observed frames. Median / 95th percentile, mm; `end` = the query's last frame, "
            "`intercept` = where the true path enters the default catch zone. All methods at every n: "
            "`docs/data/evaluation/evaluation.csv`.\n\n")
    return (head + _table(["method", "truth end", "truth intercept", "tracks end", "tracks intercept", "loo end", "loo intercept", "coverage"], rows)
            + "\n" + _goals(t))


def _goals(t: pd.DataFrame) -> str:
    """The goals at n = EVAL_N, judged from the table (every method, not only the rows shown)."""
    from throwcli.predict.baselines import BASELINES

    end = t[t.metric == "end"]

    def med(src):
        return end[end.source == src].set_index("method")["median"] * 1e3

    truth, tracks = med("truth"), med("tracks")
    default = "knn-deltas-k3-u-or20"

    def who(series, limit):
        ok = series[series <= limit].sort_values()
        return ", ".join(f"{m} ({v:.1f} mm)" for m, v in ok.head(3).items()) if len(ok) else "none"

    lines = [f"Against the goals (n = {EVAL_N}, median end-point error):"]
    lines.append(f"- **<= 5 mm from true positions**: met by {who(truth, 5.0)}"
                 + (f"; the k-NN default, deltas, k = 3 ({default}): {truth.get(default, float('nan')):.1f} mm." if default in truth else "."))
    if len(tracks):
        lines.append(f"- **<= 10 mm from detect's own tracks**: met by {who(tracks, 10.0)}"
                     + (f"; {default}: {tracks.get(default, float('nan')):.1f} mm." if default in tracks else "."))
    cov = t.groupby("method")["coverage"].min()
    lines.append(f"- **coverage 100 %**: {'met by every method' if (cov >= 1.0).all() else 'missed by ' + ', '.join(cov[cov < 1.0].index)}.")
    cells = t.pivot_table(index="method", columns=["source", "metric"], values="median")
    base = cells.loc[[b for b in BASELINES if b in cells.index]]
    knn = cells.drop(index=base.index)
    beat = [m for m in knn.index if (knn.loc[m] < base.min()).all()]
    lines.append(f"- **k-NN better than every baseline on every column**: {len(beat)} of {len(knn)} k-NN variants "
                 f"({', '.join(sorted(beat)[:4])}{', ...' if len(beat) > 4 else ''}).")
    return "\n".join(lines) + "\n"


def _readme_accuracy() -> str | None:
    """The accuracy bullet from the held-out randomized suite in ``docs/accuracy.csv`` (None when a row is missing)."""
    acc = pd.read_csv(REPO / "docs" / "accuracy.csv")
    acc = acc[acc.condition == "all frames"].set_index(["background", "pipeline"])
    keys = [("yes", "default"), ("no", "default"), ("yes", "opencv"), ("no", "opencv")]
    if not all(k in acc.index for k in keys):
        return None
    bg, nb, obg, onb = (acc.loc[k] for k in keys)
    return (f"- **Accuracy** ([accuracy](docs/accuracy.md)), {int(bg.flights)} held-out randomized flights "
            f"({int(bg.frames)} stereo frames, each also run without its background images): with background, median 3D error\n"
            f"  {bg.median_mm:.2f} mm, p95 {bg.p95_mm:.1f} mm, {bg.ok_pct:.1f} % of frames ok, {bg.false_ok_pct:.1f} % false ok "
            f"(ok but > 10 mm off);\n"
            f"  without, {nb.median_mm:.2f} mm median on the {nb.ok_pct:.1f} % of frames reported ok ({nb.false_ok_pct:.1f} % false ok). "
            f"`--backend opencv` on the same frames:\n"
            f"  {obg.median_mm:.1f} mm / {onb.median_mm:.1f} mm median, {obg.false_ok_pct:.0f} % / {onb.false_ok_pct:.0f} % false ok.\n")


def _readme_speed() -> str:
    _sys_path()
    from throwcli.bench.report import THESIS

    s, meta, _ = _bench_tables()
    prim = meta.get("primary", "cpu")
    r = s[(s.backend == prim) & (s.stage == "total")]
    tot = float(r["median"].iloc[0]) if len(r) else float("nan")
    ratios = pd.read_csv(BENCH_DATA / "sample_plain" / "ratios.csv")

    def ratio(stage):
        q = ratios[(ratios.stage == stage) & (ratios.backend == prim)]
        return float(q["median_ratio"].iloc[0]) if len(q) else float("nan")

    thesis = THESIS["total_avg_ms"]
    miss = f"missed by {tot:.2f}x" if tot > 1.0 else "met"
    return (f"- **Speed** ([results](docs/results.md)), this {meta.get('machine', {}).get('cores', '?')}-core CPU, one `throwcli bench` run:\n"
            f"  {tot:.2f} ms median per stereo frame for detection and prediction together (the target was\n"
            f"  1.0 ms: {miss}), {thesis / tot:.1f}x faster than the thesis's GPU ({thesis} ms); detection takes {ratio('detect'):.2f}x\n"
            f"  the time of the OpenCV reference doing the same; Canny {ratio('canny'):.2f}x OpenCV's.\n")


def _readme_prediction() -> str:
    t = pd.read_csv(EVAL_DATA / "evaluation.csv")
    t = t[(t.n == EVAL_N) & (t.metric == "end")]

    def e(m, src):
        q = t[(t.method == m) & (t.source == src)]
        return float(q["median"].iloc[0]) * 1e3 if len(q) else float("nan")

    base = [e(b, "truth") for b in ("drag", "kalman", "poly2")]
    cov = float(t.coverage.min()) * 100
    meta_e = json.loads((EVAL_DATA / "evaluation.json").read_text()) if (EVAL_DATA / "evaluation.json").is_file() else {}
    return (f"- **Prediction** ([prediction](docs/prediction.md)), {meta_e.get('flights', '?')} simulated flights, {EVAL_N} observed\n"
            f"  frames: k-NN with fitted convex weights (k = 12) {e('knn-deltas-k12-fit-or20', 'truth'):.1f} mm median end-point error from true positions,\n"
            f"  {e('knn-deltas-k12-fit-or20', 'tracks'):.1f} mm from detect's own tracks; the k-NN default (deltas, k = 3) "
            f"{e('knn-deltas-k3-u-or20', 'truth'):.1f} mm; physics\n"
            f"  baselines {min(base):.0f}-{max(base):.0f} mm; coverage {cov:.0f} %.\n")


def text_sections(which: str) -> list[tuple[Path, str, str]]:
    """(page, section id, body) of every text-only section of ``which`` (prediction, readme)."""
    out = []
    if which == "prediction":
        page = REPO / "docs" / "prediction.md"
        out.append((page, "knn-speed", _knn_speed()))
        if LAB_CSV.is_file():
            out.append((page, "smoothing", _smoothing()))
        if (EVAL_DATA / "evaluation.csv").is_file():
            out.append((page, "evaluation", _evaluation()))
    elif which == "readme":
        page = REPO / "README.md"
        acc = _readme_accuracy() if (REPO / "docs" / "accuracy.csv").is_file() else None
        if acc is not None:
            out.append((page, "readme-accuracy", acc))
        if (EVAL_DATA / "evaluation.csv").is_file():
            out.append((page, "readme-prediction", _readme_prediction()))
        out.append((page, "readme-speed", _readme_speed()))
    return out


def prediction_page() -> None:
    """docs/prediction.md's sections and docs/prediction_evaluation.png."""
    _sys_path()
    from throwcli.plots.predict import plot_evaluation

    for page, section, body in text_sections("prediction"):
        _splice(page, section, _cmd("prediction"), body)
    if (EVAL_DATA / "evaluation.csv").is_file():
        plot_evaluation(pd.read_csv(EVAL_DATA / "evaluation.csv"), REPO / "docs" / "prediction_evaluation.png")
    print("wrote docs/prediction.md, docs/prediction_evaluation.png")


def readme_page() -> None:
    """README.md's measured bullets (accuracy, prediction, speed) from the same tables."""
    for page, section, body in text_sections("readme"):
        _splice(page, section, _cmd("readme"), body)
    print("wrote README.md")


def _section_text(page: Path, section: str) -> str | None:
    _sys_path()
    from throwcli.bench.report import SECTION_BEGIN, SECTION_END

    text = page.read_text()
    for m in SECTION_BEGIN.finditer(text):
        if m.group("id") == section:
            e = next((x for x in SECTION_END.finditer(text, m.end()) if x.group("id") == section), None)
            return text[m.end():e.start()] if e else None
    return None


def _strip_figures(text: str) -> str:
    """The text without its figure lists (figures are compared as files, not here) and with
    runs of blank lines as one."""
    text = re.sub(r"\n### Figures\n.*?(?=\n## |\Z)", "\n", text, flags=re.DOTALL)
    return re.sub(r"\n{3,}", "\n\n", text).strip()


def check_pages() -> list[str]:
    """Sections that differ from what this script writes from docs/data (hand edits, stale tables)."""
    _sys_path()
    from throwcli.bench.report import build_report

    problems = []
    for which in ("prediction", "readme"):
        for page, section, body in text_sections(which):
            got = _section_text(page, section)
            if got is None:
                problems.append(f"{page.relative_to(REPO)}: no section [{section}]")
            elif got.strip() != body.strip():
                problems.append(f"{page.relative_to(REPO)}: section [{section}] differs from what `{_cmd(which)}` writes")
    page = REPO / "docs" / "results.md"
    dirs = [(BENCH_DATA / n).relative_to(REPO) for n in BENCH_RUNS if (BENCH_DATA / n / "summary.csv").is_file()]
    # the page names its inputs relative to the repository
    with tempfile.TemporaryDirectory(prefix="throwcli-docs-") as tmp, contextlib.chdir(REPO):
        out, _ = build_report(dirs, Path(tmp) / "results.md", Path(tmp) / "results_figures", base=page, command=_cmd("results"))
        want = _section_text(out, "report")
    got = _section_text(page, "report")
    if got is None or _strip_figures(got).strip() != _strip_figures(want).strip():
        problems.append(f"docs/results.md: section [report] differs from what `{_cmd('results')}` writes")
    return problems


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("what", choices=["pages", "results", "prediction", "readme", "bench-data", "evaluation-data", "check"])
    a = ap.parse_args(argv)
    os.chdir(REPO)
    if a.what == "check":
        problems = check_pages()
        for p in problems:
            print(p)
        return 1 if problems else 0
    if a.what == "bench-data":
        bench_data()
    elif a.what == "evaluation-data":
        evaluation_data()
    if a.what in ("pages", "results"):
        results_page()
    if a.what in ("pages", "prediction"):
        prediction_page()
    if a.what in ("pages", "readme"):
        readme_page()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
