"""The results page (``docs/results.md``) from the CSVs ``throwcli bench`` writes.

The page follows the thesis's chapter 4: the whole procedure per stereo frame (4.3, figure
75), per-stage times by backend (figure 76), Canny and background subtraction (4.1.1, 4.1.2),
the alternatives compared in 4.1.3-4.1.6, worst cases (4.2) and the real-time analysis
(2.4.1), each with the thesis's number beside ours where the thesis gives one. Targets are
recorded with their outcome and margin. Nothing here measures anything: it only reads CSVs.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd

from throwcli.bench import realtime as RT
from throwcli.errors import InputError
from throwcli.io.atomic import atomic_path, write_text

#: The thesis's numbers (GTX 560 Ti, CUDA; CPU: i7-4770S, one core).
THESIS = {
    "gpu": "NVIDIA GTX 560 Ti (CUDA)",
    "cpu": "Intel i7-4770S (one core)",
    "total_avg_ms": 7.69,  # the largest per-flight average, 4.3
    "total_max_ms": 11.7,
    "cpu_slowdown": (3.46, 7.17),  # CPU time / GPU time per frame, 4.3
    "canny_cuda_ms_per_image": 2.53,  # 4.1.1 (2.45 .. 2.58)
    "bg_canny_avg_ms": 2.1,  # 4.1.2, per pair (1.54 .. 3.42)
    "bg_canny_min_ms": 1.54,
    "bg_canny_max_ms": 3.42,
    "canny_nobg_avg_ms": 1.92,  # 4.1.2 (1.49 .. 4.02)
    "canny_nobg_max_ms": 4.02,
    "bg_avg_ms": 0.3,  # 4.1.2: "under 0.3 ms" per pair, max 0.35 .. 0.5
    "hough_inverse_r50_60_ms": 111.0,  # 4.2, normal frames
    "hough_inverse_worst_ms": 117.0,  # 4.2, image full of edges
    "fps_from_avg": 130,
}

TARGETS_DOC = {
    "total_median": "full pipeline per stereo frame, median <= 1.0 ms",
    "total_p99": "full pipeline per stereo frame, p99 <= 2.0 ms",
    "detect_ratio": "detection per stereo frame vs the OpenCV reference, ratio <= 1.0",
    "canny_ratio": "Canny per image within 1.5x of cv2.GaussianBlur + cv2.Canny",
    "predict_db": "prediction against the reference DB (188 throws) <= 0.2 ms",
    "predict_100k": "prediction against 100,000 trajectories <= 50 ms",
    "detect_cli": "`throwcli detect` on a bundled flight <= 3 s wall (warm JIT cache)",
}


def find_bench_dirs(root: Path) -> list[Path]:
    """Every folder under ``root`` (itself included) that holds a complete bench run: a
    ``timings.csv`` and the ``machine.json`` that ``throwcli bench`` writes last."""
    root = Path(root)
    if not root.is_dir():
        return []
    return sorted({p.parent for p in root.rglob("timings.csv") if (p.parent / "machine.json").is_file()})


class _Bench:
    """One bench folder's tables (each None when the file is absent)."""

    def __init__(self, d: Path):
        self.dir = Path(d)
        if not (self.dir / "summary.csv").is_file():
            raise InputError(self.dir / "summary.csv", "not found (is this a throwcli bench folder?)")

        def read(name):
            p = self.dir / name
            return pd.read_csv(p) if p.is_file() else None

        self.summary = read("summary.csv")
        self.ratios = read("ratios.csv")
        self.realtime = read("realtime.csv")
        self.rates = read("rates.csv")
        self.sweeps = read("sweeps.csv")
        self.sweep_summary = read("sweep_summary.csv")
        self.throughput = read("throughput.csv")
        self.cli = read("cli.csv")
        self.frames = read("frames.csv")
        mp = self.dir / "machine.json"
        self.meta = json.loads(mp.read_text()) if mp.is_file() else {}

    @property
    def primary(self) -> str:
        return self.meta.get("primary") or (self.summary.backend.iloc[0] if len(self.summary) else "cpu")

    @property
    def name(self) -> str:
        fr = self.meta.get("frames") or {}
        return ", ".join(fr) if fr else self.dir.name

    def stat(self, stage: str, col: str, backend: str | None = None) -> float:
        b = backend or self.primary
        s = self.summary[(self.summary.backend == b) & (self.summary.stage == stage)]
        return float(s[col].iloc[0]) if len(s) else float("nan")

    def ratio(self, stage: str, col: str = "median_ratio") -> float:
        if self.ratios is None:
            return float("nan")
        r = self.ratios[(self.ratios.stage == stage) & (self.ratios.backend == self.primary)]
        return float(r[col].iloc[0]) if len(r) else float("nan")


def _f(v, nd=3) -> str:
    if v is None or (isinstance(v, float) and not np.isfinite(v)):
        return "n/a"
    return f"{v:.{nd}f}"


def _table(header: list[str], rows: list[list]) -> str:
    out = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    out += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(out) + "\n"


def _outcome(value: float, limit: float, lower_is_better: bool = True) -> str:
    if not np.isfinite(value):
        return "not measured"
    if value <= limit:
        return f"met ({value / limit:.2f}x of the limit)"
    return f"**missed** by {value / limit:.2f}x ({_f(value - limit)} over)"


def _targets(b: _Bench, others=()) -> tuple[str, list[str]]:
    rows = []
    notes = []
    med, p99 = b.stat("total", "median"), b.stat("total", "p99")
    rows.append([TARGETS_DOC["total_median"], f"{_f(med)} ms (min {_f(b.stat('total', 'min'))} ms)", _outcome(med, 1.0)])
    rows.append([TARGETS_DOC["total_p99"], f"{_f(p99)} ms", _outcome(p99, 2.0)])
    dr = b.ratio("detect")
    rows.append([TARGETS_DOC["detect_ratio"], f"{_f(dr, 2)} (median; min/min {_f(b.ratio('detect', 'min_ratio'), 2)})", _outcome(dr, 1.0)])
    cr = b.ratio("canny")
    rows.append([TARGETS_DOC["canny_ratio"], f"{_f(cr, 2)} (median; min/min {_f(b.ratio('canny', 'min_ratio'), 2)})", _outcome(cr, 1.5)])
    n_db = (b.meta.get("database") or {}).get("trajectories")
    pm = b.stat("predict", "median")
    rows.append([TARGETS_DOC["predict_db"], f"{_f(pm)} ms median, p99 {_f(b.stat('predict', 'p99'))} ms" + (f" ({n_db} trajectories)" if n_db else ""), _outcome(pm, 0.2)])
    if n_db and n_db != 188:
        notes.append(f"The prediction target is stated for 188 trajectories; the database used has {n_db}.")
    big = float("nan")
    big_txt = "not run (`--sweep knn_large`)"
    for src in [b, *others]:
        if src.sweeps is None:
            continue
        k = src.sweeps[(src.sweeps.sweep == "knn_large") & (src.sweeps.group == "predict")]
        if len(k):
            per = k.groupby(["variant", "frame"]).ms.median()
            big = float(per.max())
            worst = per.idxmax()
            big_txt = (f"{_f(big, 2)} ms (median of the slowest case: {worst[0]}, {worst[1]} observed; {int(k.x.iloc[0])} trajectories"
                       + (f"; from `{src.dir.name}`)" if src is not b else ")"))
            break
    rows.append([TARGETS_DOC["predict_100k"], big_txt, _outcome(big, 50.0)])
    cli = float("nan")
    cli_txt = "not measured (`--cli-wall`)"
    if b.cli is not None and len(b.cli):
        warm = b.cli[b.cli.run > 0]
        if len(warm):
            cli = float(warm.wall_s.median())
            cli_txt = f"{_f(cli, 2)} s (median of {len(warm)} warm runs; cold {_f(float(b.cli[b.cli.run == 0].wall_s.iloc[0]), 2)} s)"
    rows.append([TARGETS_DOC["detect_cli"], cli_txt, _outcome(cli, 3.0)])
    return _table(["target", "measured", "outcome"], rows), notes


def _stage_table(b: _Bench) -> str:
    s = b.summary
    backends = list(dict.fromkeys(s.backend))
    stages = list(dict.fromkeys(s.stage))
    header = ["stage"]
    for be in backends:
        header += [f"{be} median", f"{be} mean", f"{be} p99", f"{be} max"]
    if "opencv" in backends and len(backends) > 1:
        header += [f"{b.primary} / opencv (median)", f"{b.primary} / opencv (min)"]
    rows = []
    for st in stages:
        r = [st]
        for be in backends:
            r += [_f(b.stat(st, c, be)) for c in ("median", "mean", "p99", "max")]
        if "opencv" in backends and len(backends) > 1:
            r += [_f(b.ratio(st), 2), _f(b.ratio(st, "min_ratio"), 2)]
        rows.append(r)
    return _table(header, rows)


def _replay_per_frame_stats(b: _Bench) -> str:
    """Replays of the per-frame median and minimum over the repeats (from timings.csv): what a
    quieter machine would see, since the repeats' worst stalls come from other jobs."""
    p = b.dir / "timings.csv"
    if not p.is_file():
        return ""
    t = pd.read_csv(p)
    t = t[(t.stage == "total") & (t.backend == b.primary)]
    if t.empty:
        return ""
    fps_list = b.meta.get("fps") or list(RT.REPLAY_FPS)
    rows = []
    for stat in ("median", "min"):
        seqs = [g.groupby("frame").ms.agg(stat).sort_index().to_numpy() for _, g in t.groupby("flight")]
        df = RT.replay_many(seqs, fps_list)
        rr = RT.rates(seqs, depths=(2,))
        for _, r in df.iterrows():
            rows.append([f"per-frame {stat}", f"{r.fps:g}", f"{int(r.misses)} / {int(r.frames)}", int(r.max_depth), _f(r.worst_wait_ms), _f(r.worst_response_ms)])
        rows.append([f"per-frame {stat}", "rates", f"no miss {_f(rr.fps_no_miss, 0)} fps", f"2-frame buffer {_f(rr.fps_depth[2], 0)} fps", f"mean {_f(rr.fps_mean, 0)} fps", ""])
    return ("\nThe same replay of one flight made of each frame's median (and minimum) over the repeats, a view of the "
            "latencies without the stalls other jobs caused:\n\n"
            + _table(["sequence", "fps", "deadline misses", "buffer depth", "worst queueing delay ms", "worst response ms"], rows))


def _realtime(b: _Bench) -> str:
    out = []
    if b.realtime is not None and len(b.realtime):
        rows = []
        for _, r in b.realtime.iterrows():
            rows.append([f"{r.fps:g}", _f(r.period_ms, 2), f"{int(r.misses)} / {int(r.frames)} ({_f(r.miss_pct, 2)} %)",
                         f"{int(r.sequences_with_miss)} / {int(r.sequences)}", int(r.max_depth), _f(r.worst_wait_ms), _f(r.worst_response_ms)])
        out.append(_table(["fps", "period ms", "deadline misses", "flights with a miss", "buffer depth", "worst queueing delay ms", "worst response ms"], rows))
    if b.rates is not None and len(b.rates):
        desc = {
            "fps_mean": "1000 / mean latency (long-run rate; frames may be late)",
            "fps_no_miss": "no deadline miss, no buffer (1000 / max latency)",
        }
        rows = []
        for _, r in b.rates.iterrows():
            d = desc.get(r.metric)
            if d is None and str(r.metric).startswith("fps_depth_"):
                d = f"a buffer of {str(r.metric).rsplit('_', 1)[1]} frames suffices"
            rows.append([r.metric, d or "", _f(r.fps, 0)])
        out.append(_table(["rate", "definition", "fps"], rows))
    return "\n".join(out)


def _sweep_tables(b: _Bench) -> str:
    if b.sweep_summary is None:
        return "No sweeps in this run (`throwcli bench FLIGHT --sweeps all`).\n"
    s = b.sweep_summary
    out = []
    d = s[s.sweep == "db_size"]
    if len(d):
        out.append("#### Prediction vs database size (thesis figure 71; dummy trajectories of length 92, P_or = 0)\n")
        xs = sorted(d.x.unique())
        pick = [x for x in xs if x in (1, 10, 50, 100, 150, 200)] or xs
        rows = []
        for x in pick:
            r = [int(x)]
            for mode in ("positions", "deltas"):
                q = d[(d.x == x) & (d.variant == mode)]
                r += [_f(float(q["min"].iloc[0])) if len(q) else "n/a", _f(float(q["mean"].iloc[0])) if len(q) else "n/a", _f(float(q["max"].iloc[0])) if len(q) else "n/a"]
            rows.append(r)
        out.append(_table(["trajectories", "positions min", "positions mean", "positions max", "deltas min", "deltas mean", "deltas max"], rows))
        out.append("Times are per prediction (k-NN match + prediction), over every observed count of one throw and all repeats (ms).\n")
    d = s[s.sweep == "out_of_range"]
    if len(d):
        out.append("#### Prediction vs out-of-range positions (thesis figure 72)\n")
        rows = []
        for x in sorted(d.x.unique()):
            r = [f"{x:g}"]
            for mode in ("positions", "deltas"):
                q = d[(d.x == x) & (d.variant == mode)]
                r += [_f(float(q["mean"].iloc[0])) if len(q) else "n/a", _f(float(q["max"].iloc[0])) if len(q) else "n/a"]
            rows.append(r)
        out.append(_table(["P_or %", "positions mean", "positions max", "deltas mean", "deltas max"], rows))
    d = s[s.sweep == "worst_case"]
    if len(d):
        out.append("#### Worst cases (thesis 4.2, figure 74; both images, ms)\n")
        rows = [[r.group, r.variant, _f(r["mean"], 2), _f(r["max"], 2)] for _, r in d.iterrows()]
        out.append(_table(["case", "variant", "mean", "max"], rows))
        out.append(f"Thesis (GPU): Hough inverse-checking at radius 50-60 about {THESIS['hough_inverse_r50_60_ms']:g} ms on real frames, "
                   f"{THESIS['hough_inverse_worst_ms']:g} ms on the image full of edges.\n")
    d = s[s.sweep == "variants"]
    if len(d):
        out.append("#### Alternatives over the flight (thesis 4.1.2-4.1.6; mean over frames of the per-frame mean, both images, ms)\n")
        g = d.groupby(["group", "variant"], sort=False).agg(mean=("mean", "mean"), max=("max", "max")).reset_index()
        rows = [[r.group, r.variant, _f(r["mean"]), _f(r["max"])] for _, r in g.iterrows()]
        out.append(_table(["comparison", "variant", "mean", "max"], rows))
    d = s[s.sweep == "knn_large"]
    if len(d):
        out.append("#### k-NN against a large database\n")
        rows = [[r.group, r.variant, int(r.x), _f(r["mean"], 2), _f(r["median"], 2), _f(r["max"], 2)] for _, r in d.groupby(["group", "variant", "x"], sort=False).agg({"mean": "mean", "median": "median", "max": "max"}).reset_index().iterrows()]
        out.append(_table(["call", "mode", "trajectories", "mean", "median", "max"], rows))
    return "\n".join(out)


def _thesis_comparison(b: _Bench) -> str:
    """The thesis's averages beside our median and mean (the median is the fairer comparison on a
    shared machine: the mean carries the stalls other jobs cause)."""
    T = THESIS

    def row(label, stage, thesis_val, thesis_txt, scale=1.0):
        med, mean = b.stat(stage, "median") * scale, b.stat(stage, "mean") * scale
        ratio = _f(thesis_val / med, 1) + "x" if np.isfinite(med) and med > 0 else "n/a"
        return [label, f"{_f(med)} ms (mean {_f(mean)})", thesis_txt, ratio]

    rows = [
        row("whole procedure per stereo frame", "total", T["total_avg_ms"], f"{T['total_avg_ms']} ms average (largest flight average)"),
    ]
    tmax = b.stat("total", "max")
    rows.append(["whole procedure per stereo frame, maximum", f"{_f(tmax)} ms (p99 {_f(b.stat('total', 'p99'))})", f"{T['total_max_ms']} ms",
                 _f(T["total_max_ms"] / tmax, 2) + "x" if tmax > 0 else "n/a"])
    rows.append(row("background subtraction + Canny, both images", "edges", T["bg_canny_avg_ms"], f"{T['bg_canny_avg_ms']} ms average ({T['bg_canny_min_ms']} .. {T['bg_canny_max_ms']})"))
    rows.append(row("background subtraction alone, both images", "background", T["bg_avg_ms"], f"< {T['bg_avg_ms']} ms average"))
    rows.append(row("Canny per image", "canny", T["canny_cuda_ms_per_image"], f"{T['canny_cuda_ms_per_image']} ms average (CUDA, 4.1.1)", 0.5))
    rows.append(row("Canny without background, both images", "canny_raw", T["canny_nobg_avg_ms"], f"{T['canny_nobg_avg_ms']} ms average (max {T['canny_nobg_max_ms']})"))
    return _table(["quantity", f"throwcli ({b.primary}): median", f"thesis ({T['gpu']})", "thesis / our median"], rows)


def _machine(b: _Bench) -> str:
    m = b.meta.get("machine", {})
    keys = [("cpu", "CPU"), ("cores", "cores"), ("numba_threads", "Numba threads"), ("threading_layer", "threading layer"), ("gpu", "GPU"),
            ("platform", "platform"), ("python", "python"), ("numpy", "numpy"), ("numba", "numba"), ("opencv", "opencv"), ("pandas", "pandas"),
            ("load_average", "load average at the end"), ("date", "measured")]
    rows = [[label, m[k]] for k, label in keys if k in m]
    rows.append(["repeats", b.meta.get("repeat", "?")])
    rows.append(["detector", f"{b.meta.get('detector', '?')} ({b.meta.get('trials', '?')} trials), background subtraction {'on' if b.meta.get('background', True) else 'off'}"])
    db = b.meta.get("database")
    rows.append(["reference database", f"{db['path']} ({db['trajectories']} trajectories)" if db else "none (prediction not timed)"])
    p = b.meta.get("predict") or {}
    if p:
        rows.append(["prediction", f"k = {p.get('k')}, mode {p.get('mode')}, P_or = {p.get('out_of_range_pct')} %, from {p.get('min_observed')} observed frames"])
    return _table(["", ""], rows)


def _copy_figures(b: _Bench, fig_dir: Path, page_dir: Path) -> list[tuple[str, str]]:
    """Copy the bench folder's PNGs under ``fig_dir/<bench name>/``; return (name, relative link)."""
    out = []
    pngs = sorted(b.dir.glob("*.png"))
    if not pngs:
        return out
    dest = fig_dir / b.dir.name
    dest.mkdir(parents=True, exist_ok=True)
    for p in pngs:
        target = dest / p.name
        with atomic_path(target) as tmp:
            shutil.copyfile(p, tmp)
        try:
            rel = target.resolve().relative_to(page_dir.resolve())
        except ValueError:
            rel = target.resolve()
        out.append((p.stem, str(rel).replace("\\", "/")))
    return out


_FIG_CAPTIONS = {
    "frames_total": "Whole procedure per stereo frame, min/avg/max over the repeats (cf. thesis figure 75)",
    "frames_detect": "Detection per stereo frame",
    "frames_background": "Background subtraction, both images (cf. figure 61)",
    "frames_edges": "Background subtraction + Canny (fused), both images",
    "frames_canny": "Canny after background subtraction, both images (cf. figure 62)",
    "frames_canny_raw": "Canny without background subtraction, both images (cf. figure 62)",
    "frames_circles": "Circle detection, both images (cf. figures 66-68)",
    "frames_predict": "k-NN match + prediction per frame",
    "stages_by_backend": "Average and maximum per stage by backend (cf. figure 76)",
    "sweep_db_size": "Prediction vs database size (cf. figure 71)",
    "sweep_out_of_range": "Prediction vs out-of-range positions (cf. figure 72)",
    "variants_background": "Fused subtraction + Canny with / without background (cf. figure 62)",
    "variants_background_ratio": "Ratio with / without background (cf. figure 63)",
    "variants_hough_draw": "Hough: Pythagoras vs trigonometry (cf. figure 65)",
    "variants_ransac_draw": "RANSAC: Pythagoras vs trigonometry (cf. figure 66)",
    "variants_hough_strategy": "Hough voting strategies (cf. figure 67)",
    "variants_hough_background": "Hough after / without background subtraction (cf. figure 68)",
    "variants_ransac_background": "RANSAC after / without background subtraction",
    "variants_detector": "Hough vs RANSAC",
    "variants_predict_mode": "Prediction: positions vs deltas",
    "worst_case": "Worst cases (cf. figure 74)",
}


def build_report(dirs, out: Path, figures: Path | None = None) -> tuple[Path, int]:
    """Write the results page from one or more bench folders; returns (path, figures copied)."""
    out = Path(out)
    fig_dir = Path(figures) if figures is not None else out.parent / f"{out.stem}_figures"
    benches = [_Bench(d) for d in dirs]
    parts = ["# throwcli results\n",
             "Generated by `throwcli report` from the CSVs written by `throwcli bench` "
             f"({', '.join(f'`{b.dir}`' for b in benches)}). Re-run both to refresh; do not edit by hand.\n",
             "All times are milliseconds per **stereo frame** (left and right image together) unless a row says "
             "\"per image\". The OpenCV reference runs in the same process, on the same frames, interleaved frame by frame "
             "with throwcli, so the ratios (throwcli / OpenCV) are the numbers to trust: the absolute times come from a "
             "machine that was shared with other jobs while measuring (see its load average below) and are noisy, "
             "especially the maxima.\n"]
    n_fig = 0
    for i, b in enumerate(benches):
        sweeps_only = i > 0 and b.sweeps is not None
        parts.append(f"\n## {b.name} (`{b.dir.name}`, {b.meta.get('repeat', '?')} repeats{', sweeps' if sweeps_only else ''})\n")
        parts.append("### Machine and versions\n")
        parts.append(_machine(b))
        for note in b.meta.get("notes", []):
            parts.append(f"\nNote: {note}.\n")
        if sweeps_only:
            # a run made for its sweeps: its few repeats say little about the stages
            parts.append(f"\n### Sweeps (repeats per point: {b.meta.get('sweep_repeat', '?')}, every {b.meta.get('sweep_stride', 1)}th frame / observed count)\n")
            parts.append(_sweep_tables(b))
            figs = [f for f in _copy_figures(b, fig_dir, out.parent) if f[0].startswith(("sweep_", "variants_", "worst_case"))]
            if figs:
                parts.append("\n### Figures\n")
                for stem, rel in figs:
                    parts.append(f"\n**{_FIG_CAPTIONS.get(stem, stem)}**\n\n![{stem}]({rel})\n")
            n_fig += len(figs)
            continue
        parts.append("\n### Targets\n")
        tt, notes = _targets(b, [o for o in benches if o is not b])
        parts.append(tt)
        for n in notes:
            parts.append(f"\n{n}\n")
        parts.append("\n### Against the thesis (4.1.1, 4.1.2, 4.3)\n")
        parts.append(_thesis_comparison(b))
        lo, hi = THESIS["cpu_slowdown"]
        parts.append(f"\nThe thesis's CPU version ({THESIS['cpu']}) was {lo} to {hi} times slower per frame than its GPU version, "
                     f"i.e. about {THESIS['total_avg_ms'] * lo:.1f} to {THESIS['total_avg_ms'] * hi:.1f} ms for the 7.69 ms frame. "
                     "The thesis's GPU figures include clearing the GPU storage and transfers; ours include buffer preparation.\n")
        parts.append("\n### Per stage (cf. figure 76)\n")
        parts.append("Pipeline stages (`prepare`, `edges`, `circles`, `triangulate`, `detect`, `predict`, `total`) are timed inside "
                     "one frame's processing; `background`, `canny`, `canny_raw`, `knn` and the Canny sub-steps are the stage "
                     "functions timed alone on the same frames (not part of `total`). `edges` is background subtraction + Canny "
                     "(fused in throwcli; `cv2.subtract` + `cv2.GaussianBlur` + `cv2.Canny` for OpenCV); OpenCV's `circles` is "
                     "`cv2.HoughCircles`, its `triangulate` `cv2.undistortPoints` + `cv2.triangulatePoints`.\n\n")
        parts.append(_stage_table(b))
        parts.append("\n### Real-time analysis (thesis 2.4.1, 4.3)\n")
        parts.append("Each repeat's per-frame `total` latencies are replayed as frames arriving every 1/fps; a frame misses when it "
                     "is not done one period after its arrival; the buffer depth is the most frames held at an arrival "
                     "(1: no frame ever waits). Definitions in `throwcli/bench/realtime.py`.\n\n")
        parts.append(_realtime(b))
        parts.append(_replay_per_frame_stats(b))
        parts.append(f"\nThesis: the largest average of {THESIS['total_avg_ms']} ms allows {THESIS['fps_from_avg']} fps by eq. 2.4.1; "
                     "110 fps needs a small buffer for the rare frames over 10 ms.\n")
        if b.throughput is not None and len(b.throughput):
            r = b.throughput.iloc[0]
            parts.append("\n### Throughput\n")
            parts.append(_table(["workers", "frames", "wall s", "frames / s", "latency mode frames / s (1000 / mean)"],
                                [[int(r.workers), int(r.frames), _f(r.wall_s, 2), _f(r.fps, 0), _f(r.latency_mode_fps, 0)]]))
        parts.append("\n### Sweeps\n")
        parts.append(_sweep_tables(b))
        figs = _copy_figures(b, fig_dir, out.parent)
        if figs:
            parts.append("\n### Figures\n")
            for stem, rel in figs:
                parts.append(f"\n**{_FIG_CAPTIONS.get(stem, stem)}**\n\n![{stem}]({rel})\n")
        n_fig += len(figs)
    return write_text("\n".join(parts), out), n_fig
