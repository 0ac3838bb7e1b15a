"""Reading and validating the reference trajectory database (one CSV, or a folder of CSVs;
thesis 3.9).

Contract: columns ``trajectory,index,x,y,z`` required, ``t`` optional (seconds from that
trajectory's first sample), ``session`` optional (recordings of one session are left out
together in a grouped cross-validation); one row per recorded position in world metres;
trajectory ids may be any integers or strings; rows may come in any order. A folder holds one
trajectory per ``*.csv`` file (``t,x,y,z``, optional ``index``), its id the file's stem.
A TOML file beside the database (``DB.toml`` for ``DB.csv``, ``database.toml`` in a folder) may
give the known planes: ``table_z``, ``floor_z`` (world z of the surfaces, m), ``ball_radius``
(m) and ``session_pattern`` is not read: sessions come from the ``session`` column only.

The database is held as the thesis's 3-D array (Figure 55): ``positions[trajectory, index,
coordinate]``, NaN-padded to the longest trajectory, with each trajectory's length beside it.

Loading is tolerant and honest (real recordings): a row that repeats its predecessor's stamp
and position is merged into it; jittered or quantised host stamps are replaced by a robust
clock model (:mod:`throwcli.io.timebase`); trajectories are put on one uniform grid (the
flight's rate, or the database's own median rate) with gap-respecting interpolation; a
trajectory that stays invalid (a damaged cell, too short, non-increasing stamps that no clock
explains, an implausible position or span) is skipped. Every repair or skip is a
:class:`Repair` in ``ReferenceDB.report`` (trajectory, file line, action); with
``strict=True`` the first one is an InputError (exit 3) instead. A problem of the file itself
(unreadable, missing columns, no usable trajectory at all) is always an InputError.

Row numbers in messages are file **line** numbers (the header is line 1, the first data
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
from throwcli.io.timebase import clock_model, gap_mask, needs_clock, resample_trajectory, resampled_length
from throwcli.io.tracks import FRAME_LIMIT, check_csv_shape, check_fps

REQUIRED = ("trajectory", "index", "x", "y", "z")
#: Columns of ``database_report.csv``.
REPORT_COLUMNS = ("trajectory", "line", "action")

__all__ = ["REQUIRED", "REPORT_COLUMNS", "Repair", "ReferenceDB", "database_from_arrays", "load_database",
           "report_table", "report_summary", "resample_trajectory", "resampled_length"]


@dataclass(frozen=True)
class Repair:
    """One repair or skip of the loader: the trajectory, the file line it concerns (0: the
    trajectory as a whole; in a folder, the line of that trajectory's file) and what was done."""

    trajectory: str
    line: int
    action: str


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
    sessions : list of str or None
        Each trajectory's session (the ``session`` column), None when the file has none.
    table_z, floor_z : float or None
        World z of the known planes the ball bounces on (the database's TOML), None if unknown.
    ball_radius : float or None
        The ball's radius (m), from the TOML; contact is at plane + radius.
    report : list of Repair
        What the loader repaired or skipped.
    """

    ids: list[str]
    positions: np.ndarray
    lengths: np.ndarray
    fps: float | None = None
    source: Path | None = None
    sessions: list[str] | None = None
    table_z: float | None = None
    floor_z: float | None = None
    ball_radius: float | None = None
    report: list[Repair] = field(default_factory=list)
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
        return ReferenceDB([self.ids[i] for i in idx], self.positions[idx, :lmax].copy(), lengths, self.fps, self.source,
                           None if self.sessions is None else [self.sessions[i] for i in idx], self.table_z, self.floor_z,
                           self.ball_radius, list(self.report))

    def contact_z(self) -> float | None:
        """Height of the ball's centre at contact with the highest known plane (plane + radius),
        None when no plane is known."""
        planes = [z for z in (self.table_z, self.floor_z) if z is not None]
        if not planes:
            return None
        return float(max(planes)) + float(self.ball_radius if self.ball_radius is not None else config.BALL_RADIUS_M)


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


def _sort_key(ids: list[str]):
    """Numeric ids sort as numbers, anything else as strings (stable across row orders)."""
    try:
        as_int = [int(s) for s in ids]
        return sorted(range(len(ids)), key=lambda j: (as_int[j], ids[j]))
    except ValueError:
        return sorted(range(len(ids)), key=lambda j: ids[j])


def _cells(df: pd.DataFrame, col: str, limit: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """One column as float64 and the problem of each row ('' where the cell is good)."""
    raw = df[col].astype(str).str.strip()
    vals = pd.to_numeric(raw, errors="coerce").to_numpy(dtype=np.float64, copy=True)
    problem = np.full(len(vals), "", dtype=object)
    bad = ~np.isfinite(vals)
    for i in np.flatnonzero(bad):
        cell = raw.iloc[i]
        if cell == "":
            problem[i] = f"{col} is empty"
        elif np.isnan(vals[i]) and cell.lower() not in ("nan", "na", "-nan", "+nan"):
            problem[i] = f"{col} is not a number: '{cell}'"
        else:
            problem[i] = f"{col} is not finite: '{cell}'"
    if limit is not None:
        with np.errstate(invalid="ignore"):
            far = np.flatnonzero(np.isfinite(vals) & (np.abs(vals) > limit))
        for i in far:
            problem[i] = (f"{col} = {raw.iloc[i]} is implausible: positions lie within {limit:g} m of the world origin "
                          "(config.MAX_POSITION_M; wrong units?)")
    return vals, problem


def _read_table(path: Path) -> tuple[pd.DataFrame, np.ndarray, np.ndarray]:
    """The database's rows as strings, their file lines and (for a folder) their files."""
    if path.is_dir():
        files = sorted(p for p in path.glob("*.csv") if p.is_file())
        if not files:
            raise InputError(path, "a folder database needs *.csv files with t,x,y,z (one trajectory each)")
        parts, lines, srcs = [], [], []
        for f in files:
            df = read_numeric_csv(f, required=[])
            check_csv_shape(f, ("index", "t", "x", "y", "z"))
            ln = np.asarray(df.attrs.pop("lines"), dtype=np.int64)
            df.columns = [str(c).lower() for c in df.columns]
            missing = [c for c in ("x", "y", "z") if c not in df.columns]
            if missing:
                raise InputError(f, f"missing column(s) {', '.join(missing)} (need t,x,y,z)", where="line 1")
            if "index" not in df.columns:
                df["index"] = [str(i) for i in range(len(df))]
            df["trajectory"] = f.stem
            parts.append(df)
            lines.append(ln)
            srcs.extend([f.name] * len(df))
        df = pd.concat(parts, ignore_index=True).fillna("")
        return df, np.concatenate(lines), np.asarray(srcs, dtype=object)
    df = read_numeric_csv(path, required=[])
    check_csv_shape(path, REQUIRED + ("t", "session"))
    # the file lines leave the table's attrs: pandas compares attrs in later operations
    lines = np.asarray(df.attrs.pop("lines"), dtype=np.int64)
    df.columns = [str(c).lower() for c in df.columns]
    return df, lines, np.full(len(df), "", dtype=object)


def _metadata(path: Path) -> dict:
    """The optional TOML beside the database: ``table_z``, ``floor_z``, ``ball_radius``."""
    toml = path / "database.toml" if path.is_dir() else path.with_suffix(".toml")
    if not toml.is_file():
        return {}
    import tomllib

    try:
        meta = tomllib.loads(toml.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise InputError(toml, f"not valid TOML ({exc})") from None
    out = {}
    for key in ("table_z", "floor_z", "ball_radius"):
        if key in meta:
            v = meta[key]
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v) or abs(v) > config.MAX_POSITION_M:
                raise InputError(toml, f"{key} must be a finite number within {config.MAX_POSITION_M:g} m; got {v!r}", where=f"key {key}")
            if key == "ball_radius" and not 0 < v < 1:
                raise InputError(toml, f"ball_radius must be between 0 and 1 m; got {v!r}", where="key ball_radius")
            out[key] = float(v)
    return out


def _clean_trajectory(name, idx, t, xyz, lines, report, t_raw=None):
    """Merge repeats, fit a clock where the stamps need one, judge what is left.

    Returns ``(t or None, positions)`` or None when the trajectory is skipped (reported)."""
    keep = np.ones(len(idx), dtype=bool)
    # equal index: a repeated row when every value repeats, else the index is not a sample count
    same_i = np.flatnonzero(idx[1:] == idx[:-1]) + 1
    for j in same_i:
        if np.array_equal(xyz[j], xyz[j - 1]) and (t is None or t[j] == t[j - 1]):
            keep[j] = False
            report.append(Repair(name, int(lines[j]), f"merged: duplicate index {idx[j]} repeats line {lines[j - 1]} (same t and position)"))
        else:
            report.append(Repair(name, int(lines[j]), f"skipped: duplicate index {idx[j]} with another position (first at line {lines[j - 1]})"))
            return None
    if t is not None:
        # a repeated stamp with the same position is one sample recorded twice
        for j in range(1, len(idx)):
            if keep[j] and t[j] == t[j - 1] and np.array_equal(xyz[j], xyz[j - 1]):
                keep[j] = False
                report.append(Repair(name, int(lines[j]), f"merged: t is not increasing: {t[j]:g} after {t[j - 1]:g}, a repeat of line {lines[j - 1]} (same position)"))
    # a merged repeat that took an index of its own took no sample: later indices move down
    removed = np.cumsum(~keep) - (~keep)
    moved = np.concatenate([[False], idx[1:] != idx[:-1]]) & ~keep
    idx = idx - (np.cumsum(moved) if moved.any() else 0)
    del removed
    idx, xyz, lines = idx[keep], xyz[keep], lines[keep]
    t = None if t is None else t[keep]
    if len(idx) < max(config.DB_MIN_SAMPLES, 2):
        report.append(Repair(name, int(lines[0]), f"skipped: {len(idx)} sample(s); a trajectory needs at least {max(config.DB_MIN_SAMPLES, 2)} (at least two positions)"))
        return None
    if t is None:
        step = np.diff(idx)
        if np.any(step > 1):
            j = int(np.flatnonzero(step > 1)[0]) + 1
            # without t the index is the time base: a missing index is a dropout on the grid
            report.append(Repair(name, int(lines[j]), f"bridged: gap in index: {idx[j]} follows {idx[j - 1]} (a dropout on the grid)"))
            t = (idx - idx[0]).astype(np.float64)  # in frames; the caller scales
            return ("frames", t), xyz, lines
        return None, xyz, lines
    if t_raw is not None:
        t_raw = t_raw[keep]
    clock = clock_model(t, idx)
    replaced = needs_clock(t, clock)
    if replaced:
        j = int(np.flatnonzero(np.diff(t) <= 0)[0]) + 1 if np.any(np.diff(t) <= 0) else 0
        report.append(Repair(name, int(lines[j]),
                             f"clock: stamps replaced by the clock model (period {clock.period * 1e3:.3f} ms, jitter {clock.jitter * 1e3:.3f} ms, "
                             f"{clock.gaps} dropout(s))"))
        t = clock.offset + clock.period * clock.count
    elif np.any(np.diff(t) <= 0):
        j = int(np.flatnonzero(np.diff(t) <= 0)[0]) + 1
        report.append(Repair(name, int(lines[j]), f"skipped: t is not increasing: {t[j]:g} after {t[j - 1]:g}"))
        return None
    span = float(t[-1] - t[0])
    if span > config.MAX_FLIGHT_S:
        j = len(t) - 1 if t[-1] - np.median(t) >= np.median(t) - t[0] else 0
        cell = t_raw[j] if t_raw is not None and not replaced else f"{t[j]:g}"
        report.append(Repair(name, int(lines[j]), f"skipped: t = {cell} makes the trajectory span {span:g} s; a flight lasts at most "
                             f"{config.MAX_FLIGHT_S:g} s (config.MAX_FLIGHT_S)"))
        return None
    return t, xyz, lines


def _load_clean(path: Path, strict: bool):
    """Read, repair and judge every trajectory (no resampling): ``(kept, meta, report, session)``
    with ``kept[name] = (t or None or ("frames", t), positions, first line, session, lines)``."""
    if not path.exists():
        raise InputError(path, "file not found")
    df, lines, files = _read_table(path)
    meta = _metadata(path)
    missing = [c for c in REQUIRED if c not in df.columns]
    if missing:
        raise InputError(path, f"missing column(s) {', '.join(missing)} (need {','.join(REQUIRED)}[,t])", where="line 1")
    if len(df) == 0:
        raise InputError(path, "no data rows")
    report: list[Repair] = []
    traj = df["trajectory"].astype(str).str.strip().to_numpy(dtype=object)
    problem = np.full(len(df), "", dtype=object)
    for i in np.flatnonzero(traj == ""):
        report.append(Repair("", int(lines[i]), "skipped row: trajectory id is empty"))
    index, p_idx = _cells(df, "index")
    nonint = np.isfinite(index) & ((index != np.round(index)) | (np.abs(index) > FRAME_LIMIT))
    for i in np.flatnonzero(nonint):
        p_idx[i] = f"index is {'not an integer' if index[i] != np.round(index[i]) else 'out of range (|index| <= 2^53)'}: '{df['index'].iloc[i]}'"
    cols = [_cells(df, c, limit=config.MAX_POSITION_M) for c in ("x", "y", "z")]
    xyz = np.column_stack([c[0] for c in cols])
    has_t = "t" in df.columns
    tt, p_t = _cells(df, "t") if has_t else (None, np.full(len(df), "", dtype=object))
    for pr in (p_idx, cols[0][1], cols[1][1], cols[2][1], p_t):
        problem = np.where(problem == "", pr, problem)
    session = df["session"].astype(str).str.strip().to_numpy(dtype=object) if "session" in df.columns else None

    where = {}
    names = []
    for i, name in enumerate(traj):
        if name == "":
            continue
        if name not in where:
            where[name] = []
            names.append(name)
        where[name].append(i)
    # the stamps as written, for repairs that quote them: stripped once, not per trajectory
    t_text = None if tt is None else df["t"].astype(str).str.strip().to_numpy(dtype=object)
    kept: dict[str, tuple] = {}
    for name in names:
        rows = np.asarray(where[name], dtype=np.int64)
        bad = rows[problem[rows] != ""]
        if len(bad):
            i = int(bad[0])
            report.append(Repair(name, int(lines[i]), f"skipped: {problem[i]}"))
            continue
        order = rows[np.lexsort((lines[rows], index[rows]))]
        res = _clean_trajectory(name, index[order].astype(np.int64), None if tt is None else tt[order], xyz[order], lines[order], report,
                                None if t_text is None else t_text[order])
        if res is None:
            continue
        kept[name] = (res[0], res[1], int(lines[order[0]]), None if session is None else str(session[order[0]]), res[2])
    if files[0] != "":
        # a folder: say which file a line is in
        first_file = {traj[i]: files[i] for i in range(len(traj))}
        report = [Repair(r.trajectory, r.line, f"{r.action} ({first_file.get(r.trajectory, '')})") for r in report]
    if strict and report:
        r = report[0]
        what = (f"{r.action.removeprefix('skipped: ')} (without --strict the trajectory is skipped)" if r.action.startswith("skipped: ")
                else f"{r.action} (without --strict a reported repair)")
        raise InputError(path, what,
                         where=f"trajectory {r.trajectory}, line {r.line}" if r.trajectory else f"line {r.line}")
    if not kept:
        r = report[0] if report else Repair("", 0, "no trajectory")
        raise InputError(path, f"{r.action.removeprefix('skipped: ')} (no usable trajectory left: every one was skipped)",
                         where=f"trajectory {r.trajectory}, line {r.line}" if r.trajectory else f"line {r.line}")

    return kept, meta, report, session


def load_database(path: str | Path, fps: float | None = None, resample: str | None = None, strict: bool = False) -> ReferenceDB:
    """Load, repair where a documented rule allows, and validate a reference database.

    Parameters
    ----------
    path : path-like
        The CSV (``trajectory,index,x,y,z[,t][,session]``) or a folder of ``t,x,y,z`` CSVs.
    fps : float, optional
        The grid's rate (the flight's). Every trajectory with ``t`` that is not on the grid
        ``t0 + j / fps`` (within 1e-3 frames) is resampled onto it (see
        :func:`throwcli.io.timebase.resample_trajectory`); without ``fps`` the grid is the
        database's own median rate.
    resample : {'linear', 'cubic'}, optional
        Interpolation between samples (:data:`throwcli.config.DB_RESAMPLES`; default
        :data:`throwcli.config.DB_RESAMPLE`); dropouts are bridged along the flight either way.
    strict : bool
        Any repair or skip is an InputError (exit 3) instead of a report entry.

    Returns
    -------
    ReferenceDB
        Trajectories ordered by id (numerically when every id is an integer), with
        ``report`` listing every repair and skip.

    Raises
    ------
    ParameterError
        ``resample`` not one of :data:`throwcli.config.DB_RESAMPLES`; ``fps`` not finite or
        outside :data:`throwcli.config.PREDICT_FPS_RANGE`.
    InputError
        (exit 3) naming the file, the trajectory and the file line: the file unreadable, missing
        or duplicate columns, no data rows, no usable trajectory (with the first skip's reason),
        the rate ``t`` implies outside :data:`throwcli.config.PREDICT_FPS_RANGE`, more than
        :data:`throwcli.config.DB_MAX_POSITIONS` positions after resampling and padding; with
        ``strict``, the first repair or skip.
    """
    path = Path(path)
    resample = (resample or config.DB_RESAMPLE).lower()
    if resample not in config.DB_RESAMPLES:
        raise ParameterError("resample", f"must be one of {', '.join(config.DB_RESAMPLES)}; got '{resample}'")
    if fps is not None:
        fps = check_fps(fps)
    kept, meta, report, session = _load_clean(path, strict)
    # the grid: the flight's rate, else the median rate of the trajectories' times
    timed = [v[0] for v in kept.values() if v[0] is not None and not isinstance(v[0], tuple)]
    if fps is None and timed:
        fps_out: float | None = float(np.median([1.0 / float(np.median(np.diff(t))) for t in timed]))
        lo, hi = config.PREDICT_FPS_RANGE
        if not lo <= fps_out <= hi:
            raise InputError(path, f"the steps of t imply {fps_out:g} fps (median over trajectories); prediction works at {lo:g} to {hi:g} fps "
                             "(config.PREDICT_FPS_RANGE): a unit error in t?")
        if abs(fps_out - round(fps_out)) <= 1e-6 * fps_out:
            fps_out = float(round(fps_out))
    else:
        fps_out = fps
    # first the plan (which trajectories are resampled, to how many samples), judged against
    # the bounds; only then anything the size of the plan is allocated
    plan = {}
    for name, (t, p, line0, _, _) in kept.items():
        if isinstance(t, tuple):  # an index gap without t: the grid is the index
            plan[name] = ("frames", resampled_length(t[1], 1.0))
        elif t is not None and fps_out is not None:
            on_grid = np.abs((t - t[0]) * fps_out - np.arange(len(t))).max() <= 1e-3
            plan[name] = ("keep", len(t)) if on_grid else ("time", resampled_length(t, fps_out))
        else:
            plan[name] = ("keep", len(p))
    for name, (how, n_out) in plan.items():
        if n_out < 2:
            report.append(Repair(name, kept[name][2], f"skipped: shorter than two samples at {fps_out:g} fps after resampling"))
    plan = {k: v for k, v in plan.items() if v[1] >= 2}
    if not plan:
        raise InputError(path, f"no usable trajectory at {fps_out:g} fps (each is shorter than two samples after resampling)")
    longest = max(plan, key=lambda k: plan[k][1])
    cells = len(plan) * plan[longest][1]
    if cells > config.DB_MAX_POSITIONS:
        rate = f" at {fps_out:g} fps" if plan[longest][0] == "time" else ""
        raise InputError(path, f"{len(plan)} trajectories padded to the longest ({plan[longest][1]} samples{rate}) make {cells} positions; "
                         f"a database holds at most {config.DB_MAX_POSITIONS} (config.DB_MAX_POSITIONS)",
                         where=f"trajectory {longest}, line {kept[longest][2]}")
    trajs, ids, sessions = [], [], []
    for name, (how, _) in plan.items():
        t, p, _, sess, tl = kept[name]
        if how == "time":
            for j in np.flatnonzero(gap_mask(t)):
                report.append(Repair(name, int(tl[j + 1]), f"bridged: a dropout of {(t[j + 1] - t[j]) * 1e3:.1f} ms before this sample, bridged along the flight"))
            p = resample_trajectory(t, p, fps_out, resample)
        elif how == "frames":
            p = resample_trajectory(t[1], p, 1.0, resample)
        trajs.append(p)
        ids.append(name)
        sessions.append(sess)
    perm = _sort_key(ids)
    db = database_from_arrays([trajs[j] for j in perm], ids=[ids[j] for j in perm], fps=fps_out)
    db.source = path
    db.sessions = None if session is None else [sessions[j] for j in perm]
    db.table_z, db.floor_z, db.ball_radius = meta.get("table_z"), meta.get("floor_z"), meta.get("ball_radius")
    db.report = report
    return db


def report_table(db: ReferenceDB) -> pd.DataFrame:
    """``database_report.csv``: one row per repair or skip (``trajectory,line,action``)."""
    return pd.DataFrame([(r.trajectory, r.line, r.action) for r in db.report], columns=list(REPORT_COLUMNS))


def report_summary(db: ReferenceDB) -> str | None:
    """One line for stderr counting the loader's repairs and skips, None when there are none."""
    if not db.report:
        return None
    kinds: dict[str, int] = {}
    for r in db.report:
        k = r.action.split(":", 1)[0]
        kinds[k] = kinds.get(k, 0) + 1
    what = ", ".join(f"{n} {k}" for k, n in sorted(kinds.items()))
    src = db.source if db.source is not None else "database"
    return f"warning: {src}: {len(db.report)} repair(s) or skip(s) ({what}); kept {db.n_trajectories} trajectories; see database_report.csv"


@dataclass
class Recordings:
    """Repaired trajectories at their own (possibly irregular) times, not resampled: what an
    evaluation over recorded flights queries (:func:`load_recordings`).

    Attributes
    ----------
    ids : list of str
    times : list of ndarray (L_i,)
        Seconds from each trajectory's first sample (the clock model's where it replaced the stamps).
    positions : list of ndarray (L_i, 3)
    sessions : list of str or None
    table_z, floor_z, ball_radius : float or None
        As :class:`ReferenceDB`.
    report : list of Repair
    source : Path
    """

    ids: list[str]
    times: list[np.ndarray]
    positions: list[np.ndarray]
    sessions: list[str] | None
    table_z: float | None
    floor_z: float | None
    ball_radius: float | None
    report: list[Repair]
    source: Path

    @property
    def n_trajectories(self) -> int:
        """The number of trajectories."""
        return len(self.ids)

    def contact_z(self) -> float | None:
        """As :meth:`ReferenceDB.contact_z`."""
        planes = [z for z in (self.table_z, self.floor_z) if z is not None]
        if not planes:
            return None
        return float(max(planes)) + float(self.ball_radius if self.ball_radius is not None else config.BALL_RADIUS_M)


def load_recordings(path: str | Path, strict: bool = False) -> Recordings:
    """Load a database or a folder of trajectory CSVs with ``t`` as repaired recordings, each at
    its own times (see :func:`load_database` for the repairs, skips and errors).

    Raises
    ------
    InputError
        As :func:`load_database`; also a trajectory without ``t`` (its rate would be a guess).
    """
    path = Path(path)
    kept, meta, report, session = _load_clean(path, strict)
    ids, times, positions, sessions = [], [], [], []
    for name in _sort_names(list(kept)):
        t, p, line0, sess, _ = kept[name]
        if t is None or isinstance(t, tuple):
            raise InputError(path, "an evaluation over recordings needs t (seconds) in every trajectory", where=f"trajectory {name}, line {line0}")
        ids.append(name)
        times.append(t - t[0])
        positions.append(p)
        sessions.append(sess)
    return Recordings(ids, times, positions, None if session is None else sessions, meta.get("table_z"), meta.get("floor_z"),
                      meta.get("ball_radius"), report, path)


def _sort_names(names: list[str]) -> list[str]:
    return [names[j] for j in _sort_key(names)]
