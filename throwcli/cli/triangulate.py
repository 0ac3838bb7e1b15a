"""``throwcli triangulate``: pixel pairs to 3D points with a stereo calibration."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import typer

from throwcli import config
from throwcli.cli.base import choice, console, guarded
from throwcli.errors import UsageError
from throwcli.io.atomic import write_csv


@guarded
def triangulate_cmd(
    calibration: Path = typer.Argument(..., help="OpenCV FileStorage (.yaml/.yml/.json/.xml) or Bouguet Calib_Results_stereo.mat."),
    pixels: Path = typer.Argument(..., help="CSV with left_u,left_v,right_u,right_v (distorted full-frame pixels)."),
    out: Path = typer.Option(None, "--out", help="Output CSV (default: <pixels stem>_points.csv beside it)."),
    method: str = typer.Option("dlt", help=f"{' | '.join(config.TRIANGULATION_METHODS)}."),
    world_from_left: str = typer.Option(None, help="16 comma-separated numbers (row-major 4x4) for calibrations without one."),
) -> None:
    """Triangulate pixel pairs; adds x,y,z (left camera frame) and xw,yw,zw where a world transform is known."""
    from throwcli.io.calibration import load_calibration
    from throwcli.io.table import read_numeric_csv
    from throwcli.stages.stereo import triangulate

    method = choice(method, config.TRIANGULATION_METHODS, "--method")
    W = None
    if world_from_left is not None:
        try:
            W = np.array([float(v) for v in world_from_left.split(",")], dtype=np.float64)
        except ValueError:
            raise UsageError("--world-from-left must be 16 comma-separated numbers") from None
        if W.size != 16:
            raise UsageError(f"--world-from-left must have 16 numbers, got {W.size}")
        W = W.reshape(4, 4)
    calib = load_calibration(calibration, world_from_left=W)
    df = read_numeric_csv(pixels, required=["left_u", "left_v", "right_u", "right_v"])
    tri = triangulate(calib, df[["left_u", "left_v"]].to_numpy(), df[["right_u", "right_v"]].to_numpy(), method=method)
    res = df.copy()
    res["x"], res["y"], res["z"] = tri.X_left.T
    if tri.X_world is not None:
        res["xw"], res["yw"], res["zw"] = tri.X_world.T
    res["residual_px"] = tri.residual
    out_path = out if out is not None else pixels.with_name(pixels.stem + "_points.csv")
    write_csv(res, out_path)
    console.print(
        f"triangulated {len(res)} point(s) with {method}; median residual {np.median(tri.residual):.3f} px"
        + ("" if tri.X_world is not None else "; no world transform") + f" -> {out_path}",
        highlight=False,
    )
