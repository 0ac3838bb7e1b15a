"""Reading an observed track (``tracks.csv`` or any CSV with ``t,x,y,z``) and ground truth.

An :class:`Observation` is the track on the flight's frame grid: one row per frame from the
first frame with a position to the last, NaN where the frame has no position (detection
failed, or the frame is missing from the file). The k-NN matcher works on that grid, so a
failed frame keeps its slot and the alignment (thesis 3.9) stays right.

Times: ``t[i] = t0 + (frame[i] - frame0) / fps``, ``t0`` the time of the first frame with a
position (the file's own ``t`` there). Line numbers in errors are file lines (header = 1).

Files are read by the project's one strict CSV reader, :func:`throwcli.io.table.read_numeric_csv`
(ground truth entirely; a track's cells are judged here, since a track may also come as the
detector's table, and an empty position cell is a frame without a position).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from throwcli import config
from throwcli.errors import InputError, ParameterError
from throwcli.io.table import read_numeric_csv

#: Optional columns of ``truth.csv`` besides the position (checked as numbers when present).
TRUTH_OPTIONAL = ("t", "left_u", "left_v", "right_u", "right_v", "left_r", "right_r")


@dataclass
class Observation:
    """An observed track on a uniform frame grid.

    Attributes
    ----------
    frames : ndarray (N,), int64
        ``frame0, frame0 + 1, ...`` (contiguous).
    t : ndarray (N,)
        Seconds, ``t0 + (frames - frame0) / fps``.
    positions : ndarray (N, 3)
        World metres; NaN rows: no position for that frame.
    fps : float
    source : Path or None
    """

    frames: np.ndarray
    t: np.ndarray
    positions: np.ndarray
    fps: float
    source: Path | None = None

    @property
    def valid(self) -> np.ndarray:
        """Which frames have a position, (N,) bool."""
        return np.all(np.isfinite(self.positions), axis=1)

    def __len__(self) -> int:
        return int(self.frames.shape[0])


def _column(df: pd.DataFrame, col: str, path: Path, allow_empty: bool, lines: np.ndarray) -> np.ndarray:
    raw = df[col].astype(str).str.strip()
    vals = pd.to_numeric(raw, errors="coerce").to_numpy(dtype=np.float64, copy=True)
    empty = (raw == "").to_numpy()
    bad = ~np.isfinite(vals) & ~(empty & allow_empty)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        cell = raw.iloc[i]
        what = f"{col} is empty" if cell == "" else f"{col} is not a finite number: '{cell}'"
        raise InputError(path, what, where=f"line {lines[i]}")
    vals[empty] = np.nan
    return vals


def observation_from_frame(df: pd.DataFrame, source: str | Path | None = None, fps: float | None = None) -> Observation:
    """Build an :class:`Observation` from a tracks/positions table (see :func:`load_observation`).

    Parameters
    ----------
    df : DataFrame
        Columns ``x, y, z`` and ``t`` or ``frame`` (any case), optional ``status``; cells as
        strings or numbers (NaN or an empty cell: no position).
    source : path-like, optional
        Named in error messages (and kept on the observation).
    fps : float, optional
        As :func:`load_observation`.
    """
    return _observation(df, Path(source) if source is not None else None, fps, np.arange(len(df)) + 2)


def _observation(df: pd.DataFrame, source: Path | None, fps: float | None, lines: np.ndarray) -> Observation:
    """:func:`observation_from_frame` with the file line of every row (for messages)."""
    path = source if source is not None else Path("<table>")
    df = df.copy()
    df.columns = [str(c).strip().lower() for c in df.columns]
    # a table from the pipeline holds NaN floats where a value is unknown: empty cells
    df = df.astype(object).where(df.notna(), "").astype(str)
    need = ["x", "y", "z"] + ([] if "frame" in df.columns else ["t"])
    missing = [c for c in need if c not in df.columns]
    if missing:
        raise InputError(path, f"missing column(s) {', '.join(missing)} (need t,x,y,z or frame,x,y,z)", where="line 1")
    if len(df) == 0:
        raise InputError(path, "no data rows")
    xyz = np.column_stack([_column(df, c, path, allow_empty=True, lines=lines) for c in ("x", "y", "z")])
    ok = np.all(np.isfinite(xyz), axis=1)
    if "status" in df.columns:
        ok &= (df["status"].str.strip().str.lower() == "ok").to_numpy()
    has_t = "t" in df.columns
    t = _column(df, "t", path, allow_empty="frame" in df.columns, lines=lines) if has_t else np.full(len(df), np.nan)
    if "frame" in df.columns:
        fr = _column(df, "frame", path, allow_empty=False, lines=lines)
        if np.any(fr != np.round(fr)):
            i = int(np.flatnonzero(fr != np.round(fr))[0])
            raise InputError(path, f"frame is not an integer: '{df['frame'].iloc[i]}'", where=f"line {lines[i]}")
        frames = fr.astype(np.int64)
    else:
        frames = None
    # frame rate: option, else inferred, else the default
    if fps is None:
        tt = t[np.isfinite(t)]
        if frames is not None and np.isfinite(t).sum() >= 2:
            sel = np.isfinite(t)
            f_s, t_s = frames[sel], t[sel]
            if t_s[-1] != t_s[0] and f_s[-1] != f_s[0]:
                fps = float((f_s[-1] - f_s[0]) / (t_s[-1] - t_s[0]))
        elif frames is None and len(tt) >= 2:
            steps = np.diff(tt)
            if np.all(steps > 0):
                fps = float(1.0 / np.median(steps))
        if fps is None or not np.isfinite(fps) or fps <= 0:
            fps = config.DEFAULT_FPS
    if fps <= 0 or not np.isfinite(fps):
        raise ParameterError("fps", f"must be positive; got {fps}")
    if frames is None:
        frames = np.round(t * fps).astype(np.int64)
    order = np.argsort(frames, kind="stable")
    fs = frames[order]
    dup = np.flatnonzero(fs[1:] == fs[:-1])
    if len(dup):
        j = order[dup[0] + 1]
        raise InputError(path, f"frame {frames[j]} appears twice" + ("" if "frame" in df.columns else f" (t * fps at {fps:g} fps)"), where=f"line {lines[j]}")
    if has_t:
        ts = t[order]
        fin = np.isfinite(ts)
        tf = ts[fin]
        bad = np.flatnonzero(np.diff(tf) <= 0)
        if len(bad):
            j = order[np.flatnonzero(fin)[bad[0] + 1]]
            raise InputError(path, "t is not increasing with the frame number", where=f"line {lines[j]}")
    if not ok.any():
        raise InputError(path, "no row with a position (status ok and finite x, y, z)")
    vf = frames[ok]
    f0, f1 = int(vf.min()), int(vf.max())
    grid = np.arange(f0, f1 + 1, dtype=np.int64)
    pos = np.full((len(grid), 3), np.nan)
    pos[vf - f0] = xyz[ok]
    first = np.flatnonzero(ok & (frames == f0))[0]
    t0 = t[first] if np.isfinite(t[first]) else f0 / fps
    return Observation(grid, t0 + (grid - f0) / fps, pos, float(fps), source)


def load_observation(path: str | Path, fps: float | None = None) -> Observation:
    """Read a ``tracks.csv`` (rows with status ``ok`` and finite x, y, z are used) or any CSV
    with ``t,x,y,z`` and optional ``frame``.

    Without ``frame``, frames are ``round(t * fps)``. The frame rate is ``fps`` if given, else
    inferred (from frame and t, or from the median step of t), else
    :data:`throwcli.config.DEFAULT_FPS`. Empty x, y, z cells are frames without a
    position; text that is not a number, duplicate frames or a decreasing t are an InputError.
    """
    path = Path(path)
    # the reader checks the file and the header; the cells are judged as a track's
    df = read_numeric_csv(path, required=[])
    # the file lines leave the table's attrs: pandas compares attrs in later operations
    lines = np.asarray(df.attrs.pop("lines"), dtype=np.int64)
    df.columns = [str(c).lower() for c in df.columns]
    return _observation(df, path, fps, lines)


@dataclass
class Truth:
    """Ground truth of a flight, in increasing frame.

    Attributes
    ----------
    frames : ndarray (N,), int64
    t : ndarray (N,)
        Seconds (NaN when the file has no ``t``).
    positions : ndarray (N, 3)
        The true ball centre, world metres.
    source : Path or None
    table : DataFrame or None
        The checked table in the same order (``frame`` as int64, the numeric columns as
        float64, any others as strings), for callers that join on ``frame`` or read the
        optional pixel columns.
    """

    frames: np.ndarray
    t: np.ndarray
    positions: np.ndarray
    source: Path | None = None
    table: pd.DataFrame | None = field(default=None, repr=False)

    def lookup(self, frames) -> np.ndarray:
        """True positions at ``frames`` (any order): (n, 3), NaN where truth has no such frame."""
        frames = np.asarray(frames, dtype=np.int64).ravel()
        out = np.full((frames.size, 3), np.nan)
        if self.frames.size and frames.size:
            i = np.clip(np.searchsorted(self.frames, frames), 0, self.frames.size - 1)
            hit = self.frames[i] == frames
            out[hit] = self.positions[i[hit]]
        return out


def load_truth(path: str | Path) -> Truth:
    """Read a ``truth.csv``: ``frame,x,y,z`` and optionally ``t`` and the pixel columns
    (:data:`TRUTH_OPTIONAL`).

    Raises
    ------
    InputError
        (exit 3) by file, line and column: a missing column, an empty, non-numeric or
        non-finite cell, a frame that is not an integer or appears twice.
    """
    path = Path(path)
    df = read_numeric_csv(path, required=["frame", "x", "y", "z"], optional=list(TRUTH_OPTIONAL), integer=["frame"], unique="frame")
    df.attrs.pop("lines", None)  # line numbers serve the messages above only
    order = np.argsort(df["frame"].to_numpy(), kind="stable")
    df = df.iloc[order].reset_index(drop=True)
    t = df["t"].to_numpy(dtype=np.float64) if "t" in df.columns else np.full(len(df), np.nan)
    return Truth(df["frame"].to_numpy(dtype=np.int64), t, df[["x", "y", "z"]].to_numpy(dtype=np.float64), path, df)
