"""Pictures of a detection run: the 3D track (with truth where known) and a few frames with
their edge maps and the detected circles."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from throwcli.io.atomic import atomic_path  # noqa: E402


def _save(fig, path: Path) -> Path:
    # the format is named, so the temporary need not end in .png (no glob takes it for a figure)
    with atomic_path(path, keep_suffix=False) as tmp:
        fig.savefig(tmp, dpi=110, bbox_inches="tight", format="png")
    plt.close(fig)
    return path


def plot_detection(result, flight, out_dir: Path) -> list[Path]:
    """Write ``track_3d.png`` and ``frame_<n>.png`` for the kept sample frames."""
    out_dir = Path(out_dir)
    written = [_plot_track(result, flight, out_dir / "track_3d.png")]
    by_frame = {r.frame: r for r in result.frames}
    for fr, (left, right, el, er) in sorted(result.samples.items()):
        written.append(_plot_frame(by_frame[fr], flight, left, right, el, er, out_dir / f"frame_{fr:06d}.png"))
    return written


def _plot_track(result, flight, path: Path) -> Path:
    tr = result.tracks
    ok = tr[tr.status == "ok"]
    fig = plt.figure(figsize=(11, 4.8))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    ax.plot(ok.x, ok.y, ok.z, "o", ms=3, label=f"detected ({len(ok)} frames)")
    if flight.truth is not None:
        tp = flight.truth.positions
        ax.plot(tp[:, 0], tp[:, 1], tp[:, 2], "-", lw=1, color="k", label="truth")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.set_title(f"{result.flight}: 3D track ({'world' if result.world else 'left camera'} frame)")
    ax.legend(loc="upper left", fontsize=8)
    ax2 = fig.add_subplot(1, 2, 2)
    if flight.truth is not None and len(ok):
        err = np.linalg.norm(ok[["x", "y", "z"]].to_numpy() - flight.truth.lookup(ok.frame.to_numpy()), axis=1) * 1000
        found = np.isfinite(err)
        ax2.plot(ok.frame.to_numpy()[found], err[found], ".-")
        ax2.set_ylabel("3D error vs truth [mm]")
    else:
        ax2.plot(ok.frame, ok.z, ".-")
        ax2.set_ylabel("z [m]")
    ax2.set_xlabel("frame")
    ax2.grid(alpha=0.3)
    ax2.set_title("error per frame" if flight.truth is not None else "height per frame")
    return _save(fig, path)


def _plot_frame(res, flight, left, right, el, er, path: Path) -> Path:
    e = flight.entries[res.frame]
    fig, axes = plt.subplots(2, 2, figsize=(8, 8))
    for col, (img, edges, fit, side, off) in enumerate(
        ((left, el, res.left, "left", e.left_offset), (right, er, res.right, "right", e.right_offset))
    ):
        for row, (pic, title) in enumerate(((img, "subimage"), (edges, "edges"))):
            ax = axes[row, col]
            ax.imshow(pic, cmap="gray", vmin=0, vmax=255)
            if fit is not None and fit.ok:
                ax.add_patch(plt.Circle((fit.x, fit.y), fit.r, fill=False, color="r", lw=1))
                ax.plot(fit.x, fit.y, "r+", ms=8)
            if flight.truth is not None:
                t = flight.truth.table[flight.truth.table.frame == res.frame]
                if len(t) and f"{side}_u" in t:
                    ax.plot(t[f"{side}_u"].iloc[0] - off[0], t[f"{side}_v"].iloc[0] - off[1], "gx", ms=8)
            ax.set_title(f"frame {res.frame} {side} {title}", fontsize=9)
            ax.set_xticks([])
            ax.set_yticks([])
    fig.suptitle(f"status {res.status}" + (f", residual {res.residual:.2f} px" if res.ok else ""), fontsize=10)
    return _save(fig, path)
