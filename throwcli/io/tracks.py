"""Reading an observed track (``tracks.csv`` or any CSV with ``t,x,y,z``) and ground truth.

An :class:`Observation` is the track on the flight's frame grid: one row per frame from the
first frame with a position to the last, NaN where the frame has no position (detection
failed, or the frame is missing from the file). The k-NN matcher works on that grid, so a
failed frame keeps its slot and the alignment (thesis 3.9) stays right.

Times: ``t[i] = t0 + (frame[i] - frame0) / fps``, ``t0`` the time of the first frame with a
position (the file's own ``t`` there). Line numbers in errors are file lines (header = 1).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from throwcli import config
from throwcli.errors import InputError, UsageError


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
        return np.all(np.isfinite(self.positions), axis=1)

    def __len__(self) -> int:
        return int(self.frames.shape[0])


def _read(path: Path) -> pd.DataFrame:
    if not path.is_file():
        raise InputError(path, "no such file")
    try:
        df = pd.read_csv(path, dtype=str, keep_default_na=False, skipinitialspace=True)
    except (pd.errors.ParserError, UnicodeDecodeError, pd.errors.EmptyDataError) as exc:
        raise InputError(path, f"not a readable CSV ({type(exc).__name__})") from None
    df.columns = [str(c).strip().lower() for c in df.columns]
    return df


def _column(df: pd.DataFrame, col: str, path: Path, allow_empty: bool) -> np.ndarray:
    raw = df[col].astype(str).str.strip()
    vals = pd.to_numeric(raw, errors="coerce").to_numpy(dtype=np.float64, copy=True)
    empty = (raw == "").to_numpy()
    bad = ~np.isfinite(vals) & ~(empty & allow_empty)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        cell = raw.iloc[i]
        what = f"{col} is empty" if cell == "" else f"{col} is not a finite number: '{cell}'"
        raise InputError(path, what, where=f"line {i + 2}")
    vals[empty] = np.nan
    return vals


def observation_from_frame(df: pd.DataFrame, source: str | Path | None = None, fps: float | None = None) -> Observation:
    """Build an :class:`Observation` from a tracks/positions table (see :func:`load_observation`)."""
    path = Path(source) if source is not None else Path("<table>")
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
    lines = np.arange(len(df)) + 2
    xyz = np.column_stack([_column(df, c, path, allow_empty=True) for c in ("x", "y", "z")])
    ok = np.all(np.isfinite(xyz), axis=1)
    if "status" in df.columns:
        ok &= (df["status"].str.strip().str.lower() == "ok").to_numpy()
    has_t = "t" in df.columns
    t = _column(df, "t", path, allow_empty="frame" in df.columns) if has_t else np.full(len(df), np.nan)
    if "frame" in df.columns:
        fr = _column(df, "frame", path, allow_empty=False)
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
        raise UsageError(f"--fps must be positive; got {fps}")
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
    return Observation(grid, t0 + (grid - f0) / fps, pos, float(fps), Path(source) if source is not None else None)


def load_observation(path: str | Path, fps: float | None = None) -> Observation:
    """Read a ``tracks.csv`` (rows with status ``ok`` and finite x, y, z are used) or any CSV
    with ``t,x,y,z`` and optional ``frame``.

    Without ``frame``, frames are ``round(t * fps)``. The frame rate is ``fps`` if given, else
    inferred (from frame and t, or from the median step of t), else
    :data:`throwcli.config.DEFAULT_FPS`. Empty x, y, z cells are frames without a
    position; text that is not a number, duplicate frames or a decreasing t are an InputError.
    """
    path = Path(path)
    return observation_from_frame(_read(path), path, fps)


@dataclass
class Truth:
    """Ground-truth positions: frames (N,), t (N,), positions (N, 3)."""

    frames: np.ndarray
    t: np.ndarray
    positions: np.ndarray
    source: Path | None = None


def load_truth(path: str | Path) -> Truth:
    """Read ``truth.csv`` (``frame,t,x,y,z[,...]``; ``t`` optional)."""
    path = Path(path)
    df = _read(path)
    missing = [c for c in ("frame", "x", "y", "z") if c not in df.columns]
    if missing:
        raise InputError(path, f"missing column(s) {', '.join(missing)}", where="line 1")
    fr = _column(df, "frame", path, allow_empty=False)
    xyz = np.column_stack([_column(df, c, path, allow_empty=False) for c in ("x", "y", "z")])
    t = _column(df, "t", path, allow_empty=False) if "t" in df.columns else np.full(len(df), np.nan)
    order = np.argsort(fr, kind="stable")
    return Truth(fr[order].astype(np.int64), t[order], xyz[order], path)
