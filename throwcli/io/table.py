"""Strict numeric CSV reading: every bad cell is reported by file, line and column."""

from __future__ import annotations

from pathlib import Path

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
            out[col] = vals.astype(np.int64)
        else:
            out[col] = vals
    if unique is not None:
        dup = out[unique].duplicated(keep="first").to_numpy()
        if dup.any():
            i = int(np.flatnonzero(dup)[0])
            raise InputError(path, f"duplicate {unique} {out[unique].iloc[i]}", f"line {lines[i]}")
    out.attrs["lines"] = lines
    return out


def _data_line_numbers(path: Path, n: int) -> np.ndarray:
    nums = []
    with path.open() as fh:
        next(fh, None)
        for i, line in enumerate(fh, start=2):
            if line.strip():
                nums.append(i)
    arr = np.asarray(nums[:n], dtype=np.int64)
    if arr.size < n:  # quoted multi-line cells: fall back to row order
        arr = np.arange(2, n + 2)
    return arr
