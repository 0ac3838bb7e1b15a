"""Strict CSV reading: every bad cell is reported by file, line and column.

Two readers share the header checks and the messages: :func:`read_numeric_csv` for tables
whose every checked cell must be a number (one bad cell is a bad file), and
:func:`read_rows` for tables judged row by row (a bad ``offsets.csv`` row fails its frame,
not the flight).
"""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Iterator

import numpy as np
import pandas as pd

from throwcli.errors import InputError


def read_numeric_csv(
    path: str | Path,
    required: list[str],
    optional: list[str] = (),  # type: ignore[assignment]
    integer: list[str] = (),  # type: ignore[assignment]
    unique: str | None = None,
    allow_empty: tuple[str, ...] = (),
) -> pd.DataFrame:
    """Read a CSV whose named columns must all be finite numbers.

    Parameters
    ----------
    path : path-like
    required : columns that must exist
    optional : columns checked when present
    integer : columns that must hold integers
    unique : a column whose values must not repeat
    allow_empty : columns where an empty cell is allowed (read as NaN)

    Returns
    -------
    DataFrame with the checked columns as float64 (integer columns as int64) plus any others
    as strings. Line numbers in messages are 1-based file lines (the header is line 1).
    """
    path = Path(path)
    if not path.is_file():
        raise InputError(path, "file not found")
    if path.stat().st_size == 0:
        raise InputError(path, "empty file")
    try:
        df = pd.read_csv(path, dtype=str, keep_default_na=False, skip_blank_lines=True)
    except pd.errors.EmptyDataError:
        raise InputError(path, "empty file") from None
    except (pd.errors.ParserError, UnicodeDecodeError) as exc:
        raise InputError(path, f"not a readable CSV ({str(exc).splitlines()[0]})") from None
    df.columns = [c.strip() for c in df.columns]
    missing = [c for c in required if c not in df.columns]
    if missing:
        raise InputError(path, f"missing column(s) {', '.join(missing)}", "line 1")
    checked = list(required) + [c for c in optional if c in df.columns]
    # pandas drops blank lines, so recover true file lines for messages
    lines = _data_line_numbers(path, len(df))
    out = df.copy()
    for col in checked:
        raw = df[col].str.strip()
        vals = pd.to_numeric(raw, errors="coerce").to_numpy(dtype=np.float64)
        empty = (raw == "").to_numpy()
        bad = ~np.isfinite(vals)
        if col in allow_empty:
            bad &= ~empty
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            cell = df[col].iloc[i]
            what = "empty cell" if empty[i] else (f"non-finite value {cell!r}" if cell.strip().lower() in {"nan", "inf", "-inf", "+inf", "infinity", "-infinity"} else f"{cell!r} is not a number")
            raise InputError(path, f"{what} in column '{col}'", f"line {lines[i]}")
        if col in integer:
            if np.any(vals != np.round(vals)):
                i = int(np.flatnonzero(vals != np.round(vals))[0])
                raise InputError(path, f"'{df[col].iloc[i]}' in column '{col}' is not an integer", f"line {lines[i]}")
            # beyond 2**53 a float64 no longer holds every integer, and past 2**63 the cast wraps
            huge = np.abs(vals) > 2.0**53
            if huge.any():
                i = int(np.flatnonzero(huge)[0])
                raise InputError(path, f"'{df[col].iloc[i]}' in column '{col}' is too large an integer", f"line {lines[i]}")
            out[col] = vals.astype(np.int64)
        else:
            out[col] = vals
    if unique is not None:
        dup = out[unique].duplicated(keep="first").to_numpy()
        if dup.any():
            i = int(np.flatnonzero(dup)[0])
            raise InputError(path, f"duplicate {unique} {out[unique].iloc[i]}", f"line {lines[i]}")
    # a tuple, not an array: pandas compares attrs when it combines frames
    out.attrs["lines"] = tuple(int(v) for v in lines)
    return out


def _data_line_numbers(path: Path, n: int) -> np.ndarray:
    nums = []
    # pandas has decoded the file as UTF-8 already; the locale's encoding must not matter here
    with path.open(encoding="utf-8", errors="replace") as fh:
        next(fh, None)
        for i, line in enumerate(fh, start=2):
            if line.strip():
                nums.append(i)
    arr = np.asarray(nums[:n], dtype=np.int64)
    if arr.size < n:  # quoted multi-line cells: fall back to row order
        arr = np.arange(2, n + 2)
    return arr


def read_rows(path: str | Path, required: list[str]) -> Iterator[tuple[int, dict[str, str]]]:
    """The rows of a CSV as stripped strings of the ``required`` columns, with file lines.

    The file is UTF-8, with or without a byte-order mark. Blank lines are skipped; a row
    shorter than the header reads as empty cells. The file's problems (empty, unreadable,
    not UTF-8, missing columns) raise :class:`InputError` before the
    first row is returned; judging the cells is the caller's job.

    Yields
    ------
    (line, cells) : (int, dict)
        ``line`` is the 1-based file line (the header is line 1).
    """
    path = Path(path)
    try:
        # utf-8-sig: a byte-order mark is accepted, as pandas accepts it for the other tables
        with path.open(newline="", encoding="utf-8-sig") as fh:
            reader = csv.reader(fh)
            try:
                header = [h.strip() for h in next(reader)]
            except StopIteration:
                raise InputError(path, f"empty file (expected header {','.join(required)})") from None
            missing = [c for c in required if c not in header]
            if missing:
                raise InputError(path, f"missing column(s) {', '.join(missing)}", "line 1")
            idx = {c: header.index(c) for c in required}
            for line_no, row in enumerate(reader, start=2):
                if not row or all(not c.strip() for c in row):
                    continue
                yield line_no, {c: (row[i].strip() if i < len(row) else "") for c, i in idx.items()}
    except UnicodeDecodeError as exc:
        raise InputError(path, f"not a readable CSV (not UTF-8 text: {exc.reason} at byte {exc.start})") from None
    except csv.Error as exc:
        raise InputError(path, f"not a readable CSV ({exc})") from None
    except OSError as exc:
        raise InputError(path, f"cannot read the file ({exc.strerror or exc})") from None
