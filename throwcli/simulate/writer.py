"""Atomic writers for the simulator's outputs (BMP, flight.toml); CSVs use throwcli.io.atomic."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from throwcli.io.atomic import atomic_path, write_text


def write_bmp(path: str | Path, image: np.ndarray) -> Path:
    """Write an 8-bit grey image as BMP (palettised, 1 byte per pixel), atomically."""
    import cv2

    path = Path(path)
    img = np.ascontiguousarray(image, dtype=np.uint8)
    with atomic_path(path) as tmp:
        if not cv2.imwrite(str(tmp), img):
            raise OSError(f"could not write {path}")
    return path


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    if isinstance(v, (float, np.floating)):
        return repr(float(v))
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple, np.ndarray)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {type(v).__name__} to TOML")


def write_flight_toml(path: str | Path, top: dict, tables: dict, comments: list[str]) -> Path:
    """Write flight.toml: comment lines, top-level keys, then ``[table]`` sections."""
    lines = [f"# {c}" for c in comments]
    lines += [f"{k} = {_toml_value(v)}" for k, v in top.items()]
    for name, body in tables.items():
        lines.append("")
        lines.append(f"[{name}]")
        lines += [f"{k} = {_toml_value(v)}" for k, v in body.items()]
    return write_text("\n".join(lines) + "\n", path)
