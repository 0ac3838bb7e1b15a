"""Reading and validating the reference trajectory database (one CSV, thesis 3.9).

Contract: columns ``trajectory,index,x,y,z`` required, ``t`` optional (seconds from that
trajectory's first sample); one row per recorded position in world metres; trajectory ids
may be any integers or strings; rows may come in any order.

The database is held as the thesis's 3-D array (Figure 55): ``positions[trajectory, index,
coordinate]``, NaN-padded to the longest trajectory, with each trajectory's length beside it.

Row numbers in error messages are file **line** numbers (the header is line 1, the first data
row line 2), so that ``sed -n Np`` or an editor's "go to line" finds the row. The file is read
by the project's one strict CSV reader (:func:`throwcli.io.table.read_numeric_csv`); the cells
are judged here, where a message can name the trajectory as well as the line.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from throwcli import config
from throwcli.errors import InputError, ParameterError
from throwcli.io.table import read_numeric_csv
from throwcli.io.tracks import FRAME_LIMIT, check_csv_shape, check_fps

REQUIRED = ("trajectory", "index", "x", "y", "z")


@dataclass
class ReferenceDB:
    """Reference trajectories as contiguous arrays.

    Attributes
    ----------
    ids : list of str
        Trajectory ids, in the order of the first axis of ``positions``.
    positions : ndarray, shape (T, Lmax, 3), float64
        World positions; entries at index >= ``lengths[i]`` are NaN.
    lengths : ndarray, shape (T,), int64
        Number of positions of each trajectory (>= 2).
    fps : float or None
        The frame rate the trajectories are sampled at (the flight's rate after resampling);
        None when the file has no ``t`` and no rate was requested.
    source : Path or None
        The file it was loaded from.
    """

    ids: list[str]
    positions: np.ndarray
    lengths: np.ndarray
    fps: float | None = None
    source: Path | None = None
    _prefix: np.ndarray | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        self.positions = np.ascontiguousarray(self.positions, dtype=np.float64)
        self.lengths = np.ascontiguousarray(self.lengths, dtype=np.int64)
        if self.positions.ndim != 3 or self.positions.shape[2] != 3:
            raise ParameterError("positions", f"must have shape (T, Lmax, 3); got {self.positions.shape}")
        if self.lengths.shape != (self.positions.shape[0],):
            raise ParameterError("lengths", f"must have shape (T,) = ({self.positions.shape[0]},); got {self.lengths.shape}")
        if len(self.ids) != self.positions.shape[0]:
            raise ParameterError("ids", f"needs one id per trajectory ({self.positions.shape[0]}); got {len(self.ids)}")

    @property
    def n_trajectories(self) -> int:
        """The number of trajectories T."""
        return int(self.positions.shape[0])

    def __len__(self) -> int:
        return self.n_trajectories

    def trajectory(self, i: int) -> np.ndarray:
        """The ``(lengths[i], 3)`` positions of trajectory ``i`` (a view)."""
        return self.positions[i, : self.lengths[i]]

    @property
    def prefix(self) -> np.ndarray:
        """Cumulative position sums ``(T, Lmax + 1, 3)`` (row 0 zero), computed once.

        The matcher uses them for an O(1) lower bound on a shift's mean distance.
        """
        if self._prefix is None:
            p = np.zeros((self.positions.shape[0], self.positions.shape[1] + 1, 3))
            np.cumsum(np.nan_to_num(self.positions, nan=0.0), axis=1, out=p[:, 1:])
            self._prefix = p
        return self._prefix

    def subset(self, keep: np.ndarray) -> "ReferenceDB":
        """A new database with the trajectories selected by a boolean mask or index array."""
        keep = np.asarray(keep)
        idx = np.flatnonzero(keep) if keep.dtype == bool else keep.astype(np.int64)
        lengths = self.lengths[idx]
        lmax = int(lengths.max()) if len(idx) else 2
        return ReferenceDB([self.ids[i] for i in idx], self.positions[idx, :lmax].copy(), lengths, self.fps, self.source)


def database_from_arrays(trajectories, ids=None, fps: float | None = None) -> ReferenceDB:
    """Build a :class:`ReferenceDB` from a sequence of ``(L_i, 3)`` arrays (L_i >= 2, finite).

    Parameters
    ----------
    trajectories : sequence of array_like (L_i, 3)
    ids : sequence, optional
        One id per trajectory (default ``"0", "1", ...``); kept as strings.
    fps : float, optional
        The rate the trajectories are sampled at.

    Raises
    ------
    ParameterError
        (``trajectories``) none given, or one of the wrong shape or with non-finite positions.
    """
    trajs = [np.asarray(a, dtype=np.float64) for a in trajectories]
    if not trajs:
        raise ParameterError("trajectories", "must hold at least one trajectory for a reference database")
    for i, a in enumerate(trajs):
        if a.ndim != 2 or a.shape[1] != 3 or a.shape[0] < 2:
            raise ParameterError("trajectories", f"[{i}] must have shape (L >= 2, 3); got {a.shape}")
        if not np.all(np.isfinite(a)):
            raise ParameterError("trajectories", f"[{i}] has non-finite positions")
    lengths = np.array([a.shape[0] for a in trajs], dtype=np.int64)
    pos = np.full((len(trajs), int(lengths.max()), 3), np.nan)
    for i, a in enumerate(trajs):
        pos[i, : a.shape[0]] = a
    ids = [str(i) for i in range(len(trajs))] if ids is None else [str(i) for i in ids]
    return ReferenceDB(ids, pos, lengths, fps)


def _numeric(df: pd.DataFrame, col: str, path: Path, traj: pd.Series, lines: np.ndarray, limit: float | None = None) -> np.ndarray:
    """Parse one column; the first empty, non-numeric or non-finite cell, or one beyond
    ``limit`` in magnitude, is an InputError."""
    raw = df[col].astype(str).str.strip()
    vals = pd.to_numeric(raw, errors="coerce").to_numpy(dtype=np.float64, copy=True)
    bad = ~np.isfinite(vals)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        cell = raw.iloc[i]
        if cell == "":
            what = f"{col} is empty"
        elif np.isnan(vals[i]) and cell.lower() not in ("nan", "na", "-nan", "+nan"):
            what = f"{col} is not a number: '{cell}'"
        else:
            what = f"{col} is not finite: '{cell}'"
        raise InputError(path, what, where=f"trajectory {traj.iloc[i]}, line {lines[i]}")
    if limit is not None:
        far = np.flatnonzero(np.abs(vals) > limit)
        if len(far):
            i = int(far[0])
            raise InputError(path, f"{col} = {raw.iloc[i]} is implausible: positions lie within {limit:g} m of the world origin "
                             "(config.MAX_POSITION_M; wrong units?)", where=f"trajectory {traj.iloc[i]}, line {lines[i]}")
    return vals


def _sort_key(ids: list[str]):
    """Numeric ids sort as numbers, anything else as strings (stable across row orders)."""
    try:
        as_int = [int(s) for s in ids]
        return sorted(range(len(ids)), key=lambda j: (as_int[j], ids[j]))
    except ValueError:
        return sorted(range(len(ids)), key=lambda j: ids[j])


def resample_trajectory(t: np.ndarray, p: np.ndarray, fps: float, method: str = "linear") -> np.ndarray:
    """Resample positions ``p`` sampled at times ``t`` onto ``t[0] + j / fps``, ``j = 0, 1, ...``.

    The grid ends at the last sample (no extrapolation); its length is
    :func:`resampled_length`. ``method`` is ``linear``
    (:func:`numpy.interp` per axis) or ``cubic`` (a not-a-knot cubic spline,
    :class:`scipy.interpolate.CubicSpline`; falls back to linear below four samples).
    """
    n_out = resampled_length(t, fps)
    tg = t[0] + np.arange(n_out) / fps
    if method == "cubic" and len(t) >= 4:
        from scipy.interpolate import CubicSpline

        return CubicSpline(t, p, axis=0)(tg)
    return np.column_stack([np.interp(tg, t, p[:, a]) for a in range(3)])


def resampled_length(t: np.ndarray, fps: float) -> int:
    """Samples of :func:`resample_trajectory`'s grid ``t[0] + j / fps`` up to ``t[-1]``."""
    return int(np.floor((t[-1] - t[0]) * fps + 1e-6)) + 1


def load_database(path: str | Path, fps: float | None = None, resample: str | None = None) -> ReferenceDB:
    """Load and validate a reference database CSV.

    Parameters
    ----------
    path : path-like
        The CSV (``trajectory,index,x,y,z[,t]``).
    fps : float, optional
        The flight's frame rate. Where the file has ``t`` and a trajectory's samples are not on
        the grid ``t0 + (index - index0) / fps`` (within 1e-3 frames), that trajectory is
        resampled onto the flight's grid (see :func:`resample_trajectory`).
    resample : {'linear', 'cubic'}, optional
        Interpolation for resampling (:data:`throwcli.config.DB_RESAMPLES`; default
        :data:`throwcli.config.DB_RESAMPLE`).

    Returns
    -------
    ReferenceDB
        Trajectories ordered by id (numerically when every id is an integer).

    Raises
    ------
    ParameterError
        ``resample`` not one of :data:`throwcli.config.DB_RESAMPLES`; ``fps`` not finite or
        outside :data:`throwcli.config.PREDICT_FPS_RANGE`.
    InputError
        (exit 3) naming the file, the trajectory and the file line: missing or duplicate
        columns, empty, non-numeric or non-finite cells, duplicate (trajectory, index), gaps
        in index, non-integer index (or one beyond 2^53), fewer than two positions,
        non-increasing t; and the plausibility bounds, checked before anything is allocated:
        |x|, |y|, |z| at most :data:`throwcli.config.MAX_POSITION_M`, a trajectory's t span
        at most :data:`throwcli.config.MAX_FLIGHT_S`, the rate t implies (without ``fps``)
        within :data:`throwcli.config.PREDICT_FPS_RANGE`, and at most
        :data:`throwcli.config.DB_MAX_POSITIONS` positions after resampling and padding.
    """
    path = Path(path)
    resample = (resample or config.DB_RESAMPLE).lower()
    if resample not in config.DB_RESAMPLES:
        raise ParameterError("resample", f"must be one of {', '.join(config.DB_RESAMPLES)}; got '{resample}'")
    if fps is not None:
        fps = check_fps(fps)
    # the reader checks the file and the header; the cells are judged below, by trajectory
    df = read_numeric_csv(path, required=[])
    check_csv_shape(path, REQUIRED + ("t",))
    # the file lines leave the table's attrs: pandas compares attrs in later operations
    lines = np.asarray(df.attrs.pop("lines"), dtype=np.int64)
    df.columns = [str(c).lower() for c in df.columns]
    missing = [c for c in REQUIRED if c not in df.columns]
    if missing:
        raise InputError(path, f"missing column(s) {', '.join(missing)} (need {','.join(REQUIRED)}[,t])", where="line 1")
    if len(df) == 0:
        raise InputError(path, "no data rows")
    traj = df["trajectory"].astype(str).str.strip()
    empty = (traj == "").to_numpy()
    if empty.any():
        i = int(np.flatnonzero(empty)[0])
        raise InputError(path, "trajectory id is empty", where=f"line {lines[i]}")
    index = _numeric(df, "index", path, traj, lines)
    nonint = (index != np.round(index)) | (np.abs(index) > FRAME_LIMIT)
    if nonint.any():
        i = int(np.flatnonzero(nonint)[0])
        what = "not an integer" if index[i] != np.round(index[i]) else "out of range (|index| <= 2^53)"
        raise InputError(path, f"index is {what}: '{df['index'].iloc[i]}'", where=f"trajectory {traj.iloc[i]}, line {lines[i]}")
    index = index.astype(np.int64)
    xyz = np.column_stack([_numeric(df, c, path, traj, lines, limit=config.MAX_POSITION_M) for c in ("x", "y", "z")])
    has_t = "t" in df.columns
    tt = _numeric(df, "t", path, traj, lines) if has_t else None

    codes, uniques = pd.factorize(traj, sort=False)
    uniques = [str(u) for u in uniques]
    # sort rows by (trajectory code, index); stable so that duplicates keep file order
    order = np.lexsort((lines, index, codes))
    c_s, i_s, l_s = codes[order], index[order], lines[order]
    same = c_s[1:] == c_s[:-1]
    dup = same & (i_s[1:] == i_s[:-1])
    if dup.any():
        j = int(np.flatnonzero(dup)[0]) + 1
        first = l_s[j - 1]
        raise InputError(path, f"duplicate index {i_s[j]} (first at line {first})", where=f"trajectory {uniques[c_s[j]]}, line {l_s[j]}")
    gap = same & (i_s[1:] != i_s[:-1] + 1)
    if gap.any():
        j = int(np.flatnonzero(gap)[0]) + 1
        raise InputError(path, f"gap in index: {i_s[j]} follows {i_s[j - 1]}", where=f"trajectory {uniques[c_s[j]]}, line {l_s[j]}")
    counts = np.bincount(codes, minlength=len(uniques))
    short = np.flatnonzero(counts < 2)
    if len(short):
        c = int(short[0])
        first_line = int(lines[np.flatnonzero(codes == c)[0]])
        raise InputError(path, "a trajectory needs at least two positions", where=f"trajectory {uniques[c]}, line {first_line}")
    if has_t:
        t_s = tt[order]
        nonincr = same & (t_s[1:] <= t_s[:-1])
        if nonincr.any():
            j = int(np.flatnonzero(nonincr)[0]) + 1
            raise InputError(path, f"t is not increasing: {t_s[j]:g} after {t_s[j - 1]:g}", where=f"trajectory {uniques[c_s[j]]}, line {l_s[j]}")

    # after the sort, trajectory code g occupies rows starts[g]:starts[g + 1]
    starts = np.concatenate([[0], np.cumsum(counts)])
    p_s = xyz[order]
    # first the plan (which trajectories are resampled, to how many samples), judged against
    # the bounds; only then anything the size of the plan is allocated
    out_len = counts.astype(np.int64)
    to_resample = np.zeros(len(uniques), dtype=bool)
    inferred_rates = []
    for g in range(len(uniques)):
        a, b = starts[g], starts[g + 1]
        if has_t:
            t = t_s[a:b]
            span = float(t[-1] - t[0])
            if span > config.MAX_FLIGHT_S:
                j = a + (b - 1 - a if t[-1] - np.median(t) >= np.median(t) - t[0] else 0)
                raise InputError(path, f"t = {str(df['t'].iloc[order[j]]).strip()} makes the trajectory span {span:g} s; a flight lasts at most "
                                 f"{config.MAX_FLIGHT_S:g} s (config.MAX_FLIGHT_S)", where=f"trajectory {uniques[g]}, line {l_s[j]}")
            steps = np.diff(t)
            inferred_rates.append(1.0 / float(np.median(steps)))
            if fps is not None:
                on_grid = np.abs((t - t[0]) * fps - (i_s[a:b] - i_s[a])).max() <= 1e-3
                if not on_grid:
                    to_resample[g] = True
                    out_len[g] = resampled_length(t, fps)
                    if out_len[g] < 2:
                        raise InputError(path, f"shorter than two frames at {fps:g} fps after resampling", where=f"trajectory {uniques[g]}, line {l_s[a]}")
    if fps is None and has_t:
        fps_out: float | None = float(np.median(inferred_rates))
        lo, hi = config.PREDICT_FPS_RANGE
        if not lo <= fps_out <= hi:
            raise InputError(path, f"the steps of t imply {fps_out:g} fps (median over trajectories); prediction works at {lo:g} to {hi:g} fps "
                             "(config.PREDICT_FPS_RANGE): a unit error in t?")
    else:
        fps_out = fps
    cells = len(uniques) * int(out_len.max())
    if cells > config.DB_MAX_POSITIONS:
        g = int(np.argmax(out_len))
        rate = f" at {fps:g} fps" if to_resample[g] else ""
        raise InputError(path, f"{len(uniques)} trajectories padded to the longest ({int(out_len[g])} samples{rate}) make {cells} positions; "
                         f"a database holds at most {config.DB_MAX_POSITIONS} (config.DB_MAX_POSITIONS)",
                         where=f"trajectory {uniques[g]}, line {l_s[starts[g]]}")
    trajs: list[np.ndarray] = []
    for g in range(len(uniques)):
        a, b = starts[g], starts[g + 1]
        p = p_s[a:b]
        if to_resample[g]:
            p = resample_trajectory(t_s[a:b], p, fps, resample)
        trajs.append(p)
    perm = _sort_key(uniques)
    db = database_from_arrays([trajs[j] for j in perm], ids=[uniques[j] for j in perm], fps=fps_out)
    db.source = path
    return db
