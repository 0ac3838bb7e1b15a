"""``throwcli triangulate``: pixel pairs to 3D points with a stereo calibration."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import TYPE_CHECKING

import typer

from throwcli import config
from throwcli.cli import paramfile
from throwcli.cli.base import (choice, choice_option, claim_output, console, guarded, info, is_stdio, note, one_of,
                               quiet_option, stdin_path, summary_to_stderr, threads_option, verbose_option)
from throwcli.errors import InputError, UsageError
from throwcli.io.atomic import write_csv, write_csv_stream

if TYPE_CHECKING:
    import numpy as np

#: pixels may lie outside the image (with a warning) by at most this fraction of its width
#: and height: circle centres of a ball cut by the frame edge and synthetic points do, but
#: farther out the lens model means nothing (1e300, a swapped column)
PIXEL_MARGIN = 1.0
_COLUMNS = (("left_u", "left_v"), ("right_u", "right_v"))
#: The columns triangulate adds, with the contract's names: the point in the left camera's
#: frame (the calibration's units), in the world frame where a world transform is known
#: (``w`` for world: tracks.csv's world positions are its ``x,y,z``), and the reprojection
#: residual (px), after the contract's columns
LEFT_COLUMNS = ("x", "y", "z")
WORLD_COLUMNS = ("xw", "yw", "zw")
RESIDUAL_COLUMN = "residual_px"
#: triangulate's own options a parameter file may set (``[triangulate]``)
OWN_OPTIONS = {"method": "dlt", "world_from_left": str}


def parse_world_from_left(text: str | None) -> np.ndarray | None:
    """``--world-from-left``: 16 finite comma-separated numbers forming a rigid transform.

    Parameters
    ----------
    text : str or None
        Row-major 4x4, e.g. ``"1,0,0,0, 0,1,0,0, 0,0,1,0, 0,0,0,1"``.

    Returns
    -------
    (4, 4) float64 or None

    Raises
    ------
    UsageError
        Naming ``--world-from-left`` and the problem (exit 2).
    """
    from throwcli.io.calibration import transform_problem

    if text is None:
        return None
    import numpy as np  # here, not at the top: `throwcli --version` and --help do not import NumPy

    parts = [v.strip() for v in text.split(",")]
    try:
        W = np.array([float(v) for v in parts], dtype=np.float64)
    except ValueError:
        raise UsageError(f"--world-from-left must be 16 comma-separated numbers; got '{text}'") from None
    if W.size != 16:
        raise UsageError(f"--world-from-left must have 16 numbers (row-major 4x4), got {W.size}")
    if not np.all(np.isfinite(W)):
        raise UsageError(f"--world-from-left must be 16 finite numbers; got '{parts[int(np.flatnonzero(~np.isfinite(W))[0])]}'")
    problem = transform_problem(W)
    if problem is not None:
        raise UsageError(f"--world-from-left is not a rigid transform: {problem}")
    return W.reshape(4, 4)


def check_pixels(path: Path, df, image_size: tuple[int, int]) -> list[str]:
    """Rows of a pixel CSV against the calibration's image.

    Parameters
    ----------
    path : Path
        The CSV, for messages.
    df : DataFrame
        From :func:`~throwcli.io.table.read_numeric_csv` (its ``attrs["lines"]`` are file lines).
    image_size : (width, height)

    Returns
    -------
    list of str
        Warnings: one line for the pixels just outside the image (within
        :data:`PIXEL_MARGIN`), naming the first.

    Raises
    ------
    InputError
        No rows, or a pixel farther outside the image than :data:`PIXEL_MARGIN`.
    """
    if len(df) == 0:
        raise InputError(path, "no pixel rows (only a header)")
    w, h = image_size
    import numpy as np

    lines = df.attrs.get("lines") or tuple(range(2, len(df) + 2))
    outside = np.zeros(len(df), dtype=bool)
    for cu, cv in _COLUMNS:
        u, v = df[cu].to_numpy(), df[cv].to_numpy()
        far = (u < -PIXEL_MARGIN * w) | (u > (1 + PIXEL_MARGIN) * w) | (v < -PIXEL_MARGIN * h) | (v > (1 + PIXEL_MARGIN) * h)
        if far.any():
            i = int(np.flatnonzero(far)[0])
            raise InputError(
                path, f"{cu.split('_')[0]} pixel ({u[i]:g}, {v[i]:g}) lies far outside the {w}x{h} image "
                f"(more than {PIXEL_MARGIN:.0%} of its size beyond an edge)", f"line {lines[i]}",
            )
        outside |= (u < 0) | (u > w) | (v < 0) | (v > h)
    if not outside.any():
        return []
    first = lines[int(np.flatnonzero(outside)[0])]
    return [
        (f"warning: {path}: {int(outside.sum())} row(s) with a pixel outside the {w}x{h} image (first on line {first}); "
         "their points rest on the lens model beyond the image")
    ]


@guarded
def triangulate_cmd(
    ctx: typer.Context,
    calibration: Path = typer.Argument(..., help="OpenCV FileStorage (.yaml/.yml/.json/.xml) or Bouguet Calib_Results_stereo.mat."),
    pixels: Path = typer.Argument(..., help="CSV with left_u,left_v,right_u,right_v (distorted full-frame pixels); - reads it from standard input."),
    out: Path = typer.Option(None, "--out", help="Output CSV; - writes it to standard output (default: <pixels stem>_points.csv beside PIXELS; standard output when PIXELS is -)."),
    method: one_of(config.TRIANGULATION_METHODS) = choice_option("dlt", config.TRIANGULATION_METHODS, help="Triangulation: DLT (thesis 3.8) or the midpoint of the two rays."),
    world_from_left: str = typer.Option(None, help="16 comma-separated numbers (row-major 4x4) for calibrations without one."),
    params_file: Path = paramfile.params_option(),
    dump_params: Path = paramfile.dump_option(),
    quiet: bool = quiet_option(),
    verbose: bool = verbose_option(),
    threads: int = threads_option(),
) -> None:
    """Triangulate pixel pairs; adds x,y,z (left camera frame), xw,yw,zw (world, where a world transform is known) and residual_px.

    Pixels are distorted full-frame coordinates: rows with a pixel outside the image get one
    warning line; a pixel more than one image width or height beyond an edge is an error
    (exit 3). With --out - the CSV goes to standard output and the summary to stderr.
    """
    import numpy as np

    from throwcli.io.calibration import load_calibration
    from throwcli.io.table import read_numeric_csv
    from throwcli.stages.stereo import triangulate

    paramfile.check_not_stdout(dump_params)
    pf = paramfile.ParamFile(params_file, "triangulate", OWN_OPTIONS, ctx=ctx)
    method = pf.option("method", method)
    world_from_left = pf.option("world_from_left", world_from_left)
    method = choice(method, config.TRIANGULATION_METHODS, "--method")
    to_stdout = is_stdio(out) or (out is None and is_stdio(pixels))
    if to_stdout:
        summary_to_stderr()  # standard output carries the CSV
    pixels = stdin_path(pixels)
    # an option: checked before any file is read, and reported as a usage error (exit 2)
    W = parse_world_from_left(world_from_left)
    calib = load_calibration(calibration, world_from_left=W)
    for line in calib.warnings:  # units that look wrong for a stereo rig
        note(f"warning: {line}")
    df = read_numeric_csv(pixels, required=[c for pair in _COLUMNS for c in pair])
    for line in check_pixels(pixels, df, calib.image_size):
        note(line)
    tri = triangulate(calib, df[["left_u", "left_v"]].to_numpy(), df[["right_u", "right_v"]].to_numpy(), method=method)
    res = df.copy()
    added = LEFT_COLUMNS + (WORLD_COLUMNS if tri.X_world is not None else ()) + (RESIDUAL_COLUMN,)
    clash = [c for c in added if c in res.columns]
    if clash:
        note(f"warning: {pixels}: input column(s) {','.join(clash)} are replaced by the triangulated ones")
        res = res.drop(columns=clash)
    for c, v in zip(LEFT_COLUMNS, tri.X_left.T):
        res[c] = v
    if tri.X_world is not None:
        for c, v in zip(WORLD_COLUMNS, tri.X_world.T):
            res[c] = v
    res[RESIDUAL_COLUMN] = tri.residual
    lost = ~np.isfinite(tri.X_left).all(axis=1)
    if lost.any():
        # written as empty cells; say so rather than leave it to be found in the CSV
        lines = df.attrs.get("lines") or tuple(range(2, len(df) + 2))
        note(f"warning: {pixels}: {int(lost.sum())} row(s) could not be triangulated (first on line "
             f"{lines[int(np.flatnonzero(lost)[0])]}): their coordinates are empty")
    if tri.X_world is None:
        note(f"warning: {calibration}: no world transform (T_world_left, or --world-from-left): only left-camera "
             f"{','.join(LEFT_COLUMNS)} are written, no world {','.join(WORLD_COLUMNS)}")
    tables = {"triangulate": {"method": method, "world_from_left": world_from_left}}
    if to_stdout:
        out_path = "<stdout>"
        write_csv_stream(res, sys.stdout)
    else:
        out_path = claim_output(out if out is not None else pixels.with_name(pixels.stem + "_points.csv"), is_file=True)
        write_csv(res, out_path)
        info(f"wrote {out_path}")
    paramfile.dump(dump_params, "triangulate", tables)
    console.print(
        f"triangulated {len(res)} point(s) with {method}; median residual {np.median(tri.residual):.3f} px"
        + ("" if tri.X_world is not None else "; no world transform") + f" -> {out_path}",
        highlight=False, soft_wrap=True,
    )
