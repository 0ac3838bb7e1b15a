"""Atomic file writes: a crash leaves the previous file or none, never half a file."""

from __future__ import annotations

import json
import os
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

import pandas as pd


@contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path`` (same suffix); rename it over ``path`` on success."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=path.suffix, dir=path.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        os.replace(tmp_path, path)
    except BaseException:
        tmp_path.unlink(missing_ok=True)
        raise


def write_csv(df: pd.DataFrame, path: str | Path, float_format: str = "%.9g") -> Path:
    """Write a DataFrame as CSV atomically, with a fixed float format for byte-stable output."""
    path = Path(path)
    with atomic_path(path) as tmp:
        df.to_csv(tmp, index=False, float_format=float_format, lineterminator="\n")
    return path


def write_text(text: str, path: str | Path) -> Path:
    path = Path(path)
    with atomic_path(path) as tmp:
        tmp.write_text(text)
    return path


def write_json(obj: dict, path: str | Path) -> Path:
    """Write ``obj`` as indented JSON atomically (values JSON cannot hold are written as ``str``).

    Parameters
    ----------
    obj : dict
    path : path-like

    Returns
    -------
    Path
        ``path``.
    """
    return write_text(json.dumps(obj, indent=2, default=str) + "\n", path)
