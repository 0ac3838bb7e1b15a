"""Plots of predictions and evaluations (matplotlib, Agg backend; PNGs written atomically)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from throwcli.io.atomic import atomic_path  # noqa: E402


def _save(fig, path: Path) -> Path:
    path = Path(path)
    # the format is named, so the temporary need not end in .png (no glob takes it for a figure)
    with atomic_path(path, keep_suffix=False) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    return path


def plot_predictions(result, db, path, counts=None) -> Path:
    """Observed track, the k matched references (aligned) and the prediction at a few counts.

    Two panels per observed count: side view (x, z) and top view (x, y).
    """
    preds = result.predictions
    if not preds:
        fig = plt.figure(figsize=(4, 2))
        fig.text(0.5, 0.5, "no predictions", ha="center")
        return _save(fig, path)
    if counts is None:
        cand = [preds[0].observed, 10, 20, 30]
        have = {p.observed: p for p in preds}
        counts = [c for c in dict.fromkeys(cand) if c in have][:4] or [preds[0].observed]
    have = {p.observed: p for p in preds}
    obs = result.observation
    fig, axes = plt.subplots(len(counts), 2, figsize=(11, 3.2 * len(counts)), squeeze=False)
    for row, n in enumerate(counts):
        p = have[n]
        for col, (a, b, lab) in enumerate(((0, 2, "z"), (0, 1, "y"))):
            ax = axes[row, col]
            ax.plot(obs.positions[:, a], obs.positions[:, b], ".", color="0.7", ms=3, label="whole track")
            ax.plot(obs.positions[:n, a], obs.positions[:n, b], "k.", ms=4, label=f"observed ({n})")
            if p.matches is not None:
                for r in range(len(p.matches)):
                    tr = db.trajectory(int(p.matches.traj[r]))
                    if p.matches.mode == "deltas":
                        # shown translated to the observation, as the deltas prediction uses it
                        j = min(max(n - 1 + int(p.matches.shift[r]), 0), len(tr) - 1)
                        tr = tr - tr[j] + obs.positions[n - 1]
                    ax.plot(tr[:, a], tr[:, b], "-", lw=0.8, alpha=0.7, label=f"match {r + 1}: {p.matches.ids[r]}")
            ax.plot(p.positions[:, a], p.positions[:, b], "r-", lw=1.5, label="prediction")
            if p.intercept is not None:
                ax.plot([p.intercept.position[a]], [p.intercept.position[b]], "r*", ms=10, label="intercept")
            ax.set_xlabel("x (m)")
            ax.set_ylabel(f"{lab} (m)")
            ax.set_title(f"after {n} frames: {'side' if col == 0 else 'top'} view", fontsize=9)
            if row == 0 and col == 0:
                ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    return _save(fig, path)


def plot_errors(errors: pd.DataFrame, path) -> Path:
    """Prediction error against truth vs the observed count."""
    fig, ax = plt.subplots(figsize=(6.5, 3.8))
    for col, lab in (("end_error", "end of flight"), ("intercept_error", "catch-zone entry"), ("mean_error", "mean over future frames")):
        if col in errors and np.isfinite(errors[col]).any():
            ax.plot(errors["observed"], errors[col] * 1e3, ".-", label=lab)
    ax.set_xlabel("observed frames n")
    ax.set_ylabel("error (mm)")
    ax.set_yscale("log")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return _save(fig, path)


def plot_evaluation(table: pd.DataFrame, path) -> Path:
    """Median end-point error vs n per method, one panel per query source."""
    end = table[table["metric"] == "end"]
    sources = list(end["source"].unique()) or ["none"]
    fig, axes = plt.subplots(1, len(sources), figsize=(6.5 * len(sources), 4.5), squeeze=False)
    for ax, src in zip(axes[0], sources):
        sub = end[end["source"] == src]
        for method, g in sub.groupby("method"):
            g = g.sort_values("n")
            style = "--" if not method.startswith("knn") else "-"
            ax.plot(g["n"], g["median"] * 1e3, style, marker=".", lw=1, label=method)
        ax.set_yscale("log")
        ax.set_xlabel("observed frames n")
        ax.set_ylabel("median end-point error (mm)")
        ax.set_title(src)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=6, ncol=2)
    fig.tight_layout()
    return _save(fig, path)
