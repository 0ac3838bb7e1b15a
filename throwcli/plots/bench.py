"""PNG plots of ``throwcli bench`` results, mirroring the thesis's chapter 4 figures.

* :func:`plot_per_frame`: min / average / max over the repeats for every frame of a flight
  (figures 61, 62, 65-68, 75), one colour per backend or variant;
* :func:`plot_stage_bars`: average and maximum per stage, by backend (figure 76);
* :func:`plot_sweep`: min / average / max against a swept parameter (figures 71, 72);
* :func:`plot_variants_per_frame`, :func:`plot_ratio_per_frame`: the variants sweep frame by
  frame (figures 62, 63, 65-68);
* :func:`plot_worst_case`: bars of the worst-case measurements (figure 74);
* :func:`write_bench_plots`: all of them for one bench folder.

All functions take DataFrames from :mod:`throwcli.bench` and write through
:func:`throwcli.io.atomic.atomic_path`.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from throwcli.io.atomic import atomic_path  # noqa: E402

_COLOURS = ["tab:blue", "tab:green", "tab:orange", "tab:red", "tab:purple", "tab:brown", "tab:pink", "tab:grey"]


def _save(fig, path: Path) -> Path:
    path = Path(path)
    # the format is named, so the temporary need not end in .png (no glob takes it for a figure)
    with atomic_path(path, keep_suffix=False) as tmp:
        fig.savefig(tmp, dpi=110, bbox_inches="tight", format="png")
    plt.close(fig)
    return path


def _scale(ax, values) -> None:
    """Linear from 0 as in the thesis, unless the maxima dwarf the rest (stalls on a shared
    machine): then log, so that min and average stay readable."""
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v) & (v > 0)]
    if v.size and v.max() > 20 * np.median(v):
        ax.set_yscale("log")
    else:
        ax.set_ylim(bottom=0)


def _min_avg_max(ax, x, g, label, colour):
    ax.plot(x, g["mean"], color=colour, lw=1.6, label=f"{label} avg")
    ax.plot(x, g["min"], color=colour, lw=0.8, ls="--", label=f"{label} min")
    ax.plot(x, g["max"], color=colour, lw=0.8, ls=":", label=f"{label} max")


def plot_per_frame(timings: pd.DataFrame, stage: str, path: Path, title: str | None = None, flight: str | None = None) -> Path | None:
    """Figure 61-style per-frame min/avg/max of one stage over the repeats, per backend."""
    t = timings[timings.stage == stage]
    if flight is not None:
        t = t[t.flight == flight]
    if t.empty:
        return None
    fig, ax = plt.subplots(figsize=(8, 4))
    for i, ((fl, b), g) in enumerate(t.groupby(["flight", "backend"], sort=False)):
        s = g.groupby("frame").ms.agg(["min", "mean", "max"])
        label = b if t.flight.nunique() == 1 else f"{fl} {b}"
        _min_avg_max(ax, s.index.to_numpy(), s, label, _COLOURS[i % len(_COLOURS)])
    ax.set_xlabel("frame")
    ax.set_ylabel("ms per stereo frame")
    ax.set_title(title or f"{stage}: min / avg / max over {int(t.repeat.nunique())} repeats")
    ax.grid(alpha=0.3)
    _scale(ax, t.groupby(["flight", "backend", "frame"]).ms.agg(["min", "mean", "max"]).to_numpy().ravel())
    ax.legend(fontsize=7, ncol=3)
    return _save(fig, path)


def plot_stage_bars(summary: pd.DataFrame, path: Path, stages=None) -> Path | None:
    """Figure 76: average (solid) and maximum (hatched) per stage, side by side per backend."""
    s = summary if stages is None else summary[summary.stage.isin(stages)]
    if s.empty:
        return None
    stage_list = list(dict.fromkeys(s.stage))
    backends = list(dict.fromkeys(s.backend))
    x = np.arange(len(stage_list))
    wbar = 0.8 / max(1, len(backends))
    fig, ax = plt.subplots(figsize=(max(6, 0.9 * len(stage_list) + 2), 4))
    for i, b in enumerate(backends):
        sb = s[s.backend == b].set_index("stage").reindex(stage_list)
        pos = x - 0.4 + wbar * (i + 0.5)
        c = _COLOURS[i % len(_COLOURS)]
        ax.bar(pos, sb["max"], wbar, color=c, alpha=0.35, hatch="//", label=f"{b} max")
        ax.bar(pos, sb["mean"], wbar, color=c, label=f"{b} avg")
    ax.set_xticks(x)
    ax.set_xticklabels(stage_list, rotation=30, ha="right")
    ax.set_ylabel("ms per stereo frame")
    ax.set_yscale("log")
    ax.set_title("per-stage average and maximum by backend")
    ax.grid(alpha=0.3, axis="y")
    ax.legend(fontsize=8)
    return _save(fig, path)


def plot_sweep(df: pd.DataFrame, path: Path, xlabel: str, title: str, group: str | None = None) -> Path | None:
    """Figures 71/72: min / avg / max of every variant against the swept value ``x``."""
    d = df if group is None else df[df.group == group]
    if d.empty:
        return None
    fig, ax = plt.subplots(figsize=(8, 4))
    for i, (v, g) in enumerate(d.groupby("variant", sort=False)):
        s = g.groupby("x").ms.agg(["min", "mean", "max"])
        _min_avg_max(ax, s.index.to_numpy(), s, v, _COLOURS[i % len(_COLOURS)])
    ax.set_xlabel(xlabel)
    ax.set_ylabel("ms")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    _scale(ax, d.groupby(["variant", "x"]).ms.agg(["min", "mean", "max"]).to_numpy().ravel())
    ax.legend(fontsize=7, ncol=2)
    return _save(fig, path)


def plot_variants_per_frame(df: pd.DataFrame, group: str, path: Path, title: str) -> Path | None:
    """Per-frame min/avg/max of each variant of one group of the variants sweep."""
    d = df[(df.sweep == "variants") & (df.group == group)]
    if d.empty:
        return None
    fig, ax = plt.subplots(figsize=(8, 4))
    for i, (v, g) in enumerate(d.groupby("variant", sort=False)):
        s = g.groupby("frame").ms.agg(["min", "mean", "max"])
        _min_avg_max(ax, s.index.to_numpy(), s, v, _COLOURS[i % len(_COLOURS)])
    ax.set_xlabel("frame")
    ax.set_ylabel("ms per stereo frame (both images)")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    _scale(ax, d.groupby(["variant", "frame"]).ms.agg(["min", "mean", "max"]).to_numpy().ravel())
    ax.legend(fontsize=7, ncol=3)
    return _save(fig, path)


def plot_ratio_per_frame(df: pd.DataFrame, group: str, num: str, den: str, path: Path, title: str) -> Path | None:
    """Figure 63: per-frame ratio of the mean times of two variants of one group."""
    d = df[(df.sweep == "variants") & (df.group == group)]
    a = d[d.variant == num].groupby("frame").ms.mean()
    b = d[d.variant == den].groupby("frame").ms.mean()
    r = (a / b).dropna()
    if r.empty:
        return None
    fig, ax = plt.subplots(figsize=(8, 3.5))
    ax.plot(r.index.to_numpy(), r.to_numpy(), color="tab:blue")
    ax.axhline(1.0, color="k", lw=0.6)
    ax.set_xlabel("frame")
    ax.set_ylabel(f"{num} / {den}")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    return _save(fig, path)


def plot_worst_case(df: pd.DataFrame, path: Path) -> Path | None:
    """Figure 74: average and maximum of each worst-case measurement (both images)."""
    d = df[df.sweep == "worst_case"]
    if d.empty:
        return None
    s = d.groupby(["group", "variant"], sort=False).ms.agg(["mean", "max"]).reset_index()
    labels = [f"{g}\n{v}" for g, v in zip(s.group, s.variant)]
    x = np.arange(len(s))
    fig, ax = plt.subplots(figsize=(max(6, 1.1 * len(s) + 2), 4))
    ax.bar(x - 0.2, s["mean"], 0.4, label="avg", color="tab:blue")
    ax.bar(x + 0.2, s["max"], 0.4, label="max", color="tab:orange")
    ax.set_xticks(x)
    ax.set_xticklabels(labels, fontsize=7)
    ax.set_ylabel("ms (both images)")
    ax.set_yscale("log")
    ax.set_title("worst-case execution times")
    ax.grid(alpha=0.3, axis="y")
    ax.legend()
    return _save(fig, path)


#: Per-frame figures of the latency run: stage -> title.
PER_FRAME_TITLES = {
    "total": "figure 75: whole procedure per stereo frame (detection + prediction)",
    "detect": "detection per stereo frame",
    "background": "figure 61: background subtraction (both images)",
    "edges": "background subtraction + Canny (both images)",
    "canny": "figure 62: Canny after background subtraction (both images)",
    "canny_raw": "figure 62: Canny without background subtraction (both images)",
    "circles": "figures 66-68: circle detection (both images)",
    "predict": "k-NN match + prediction per frame",
}
#: Sweeps against a swept value: sweep -> (x label, title).
SWEEP_TITLES = {
    "db_size": ("reference trajectories", "figure 71: prediction time vs database size (P_or = 0)"),
    "out_of_range": ("out-of-range positions allowed (%)", "figure 72: prediction time vs P_or"),
}
#: Groups of the variants sweep, frame by frame: group -> title.
VARIANT_TITLES = {
    "background": "figure 62: fused background subtraction + Canny, with / without background",
    "hough_draw": "figure 65: Hough, Pythagoras vs trigonometry",
    "ransac_draw": "figure 66: RANSAC, Pythagoras vs trigonometry",
    "hough_strategy": "figure 67: Hough voting strategies",
    "hough_background": "figure 68: Hough after / without background subtraction",
    "ransac_background": "RANSAC after / without background subtraction",
    "detector": "Hough vs RANSAC",
    "predict_mode": "prediction: positions vs deltas",
}


def write_bench_plots(out_dir: Path, timings: pd.DataFrame, summary: pd.DataFrame, sweeps: pd.DataFrame | None = None) -> list[Path]:
    """Every figure of one bench folder: ``frames_<stage>.png``, ``stages_by_backend.png`` and,
    with sweeps, ``sweep_<name>.png``, ``variants_<group>.png``, ``variants_background_ratio.png``
    and ``worst_case.png``.

    Parameters
    ----------
    out_dir : Path
    timings, summary : DataFrame
        ``timings.csv`` and ``summary.csv`` of the run.
    sweeps : DataFrame, optional
        ``sweeps.csv`` of the run.

    Returns
    -------
    list of Path
        The figures written (a figure without data is left out).
    """
    out_dir = Path(out_dir)
    made = [plot_per_frame(timings, stage, out_dir / f"frames_{stage}.png", title) for stage, title in PER_FRAME_TITLES.items()]
    made.append(plot_stage_bars(summary, out_dir / "stages_by_backend.png"))
    if sweeps is not None:
        for name, (xl, title) in SWEEP_TITLES.items():
            made.append(plot_sweep(sweeps[sweeps.sweep == name], out_dir / f"sweep_{name}.png", xl, title))
        for grp, title in VARIANT_TITLES.items():
            made.append(plot_variants_per_frame(sweeps, grp, out_dir / f"variants_{grp}.png", title))
        made.append(plot_ratio_per_frame(sweeps, "background", "with", "without", out_dir / "variants_background_ratio.png",
                                         "figure 63: (background subtraction + Canny) / Canny without background"))
        made.append(plot_worst_case(sweeps, out_dir / "worst_case.png"))
    return [p for p in made if p]
