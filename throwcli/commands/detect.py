"""``throwcli detect`` and ``throwcli triangulate``."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import typer
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from throwcli import config
from throwcli.cli_base import app, choice, console, err_console, guarded, progress_enabled
from throwcli.config import DetectParams
from throwcli.errors import InputError, UsageError
from throwcli.io.atomic import write_csv

DETECTORS = ("ransac", "hough")
STRATEGIES = ("straightforward", "edge-queue", "inverse")
DRAWS = ("pythagoras", "trig")
THRESHOLD_MODES = ("default", "auto", "fixed", "profile")
BACKGROUND_MODES = ("gate", "subtract", "subtract-gate")


def parse_range(text: str | None, option: str) -> tuple[float, float] | None:
    """``"10:70"`` -> (10.0, 70.0)."""
    if text is None:
        return None
    try:
        a, b = (float(v) for v in text.replace(",", ":").split(":"))
    except ValueError:
        raise UsageError(f"{option} must look like MIN:MAX, got '{text}'") from None
    if not (np.isfinite(a) and np.isfinite(b)) or a <= 0 or b < a:
        raise UsageError(f"{option} must satisfy 0 < MIN <= MAX, got '{text}'")
    return (a, b)


def parse_profile(text: str | None, option: str) -> list[tuple[int, int, float, float]]:
    """``"0-30:15:40,31-90:20:60"`` -> [(0, 30, 15, 40), (31, 90, 20, 60)]."""
    if not text:
        return []
    out = []
    for part in text.split(","):
        try:
            frames, a, b = part.split(":")
            first, last = (int(v) for v in frames.split("-"))
            a_f, b_f = float(a), float(b)
        except ValueError:
            raise UsageError(f"{option} entries must look like FIRST-LAST:A:B, got '{part}'") from None
        if last < first or a_f < 0 or b_f < a_f:
            raise UsageError(f"{option} entry '{part}' is not ordered (FIRST <= LAST, 0 <= A <= B)")
        out.append((first, last, a_f, b_f))
    return out


@app.command("detect")
@guarded
def detect_cmd(
    flight: Path = typer.Argument(..., help="Flight folder (flight.toml, offsets.csv, left/, right/, ...)."),
    out: Path = typer.Option(None, "--out", help="Output folder (default: results/<flight name>/)."),
    detector: str = typer.Option("ransac", help="Circle detector: ransac | hough."),
    hough_strategy: str = typer.Option(config.HOUGH_STRATEGY, help="Hough voting: straightforward | edge-queue | inverse."),
    circle_draw: str = typer.Option(config.CIRCLE_DRAW, help="Circle drawing: pythagoras | trig."),
    background: bool = typer.Option(True, "--background/--no-background", help="Use the background images (when the flight has them)."),
    background_mode: str = typer.Option(config.BACKGROUND_MODE, help="gate: keep edges on the boundary of the changed region | subtract: thesis eq. 3.4.1 | subtract-gate: both."),
    thresholds: str = typer.Option("default", help="Canny thresholds: auto | fixed | profile (default: from flight.toml, else auto)."),
    low: float = typer.Option(config.CANNY_LOW, help="Fixed low hysteresis threshold."),
    high: float = typer.Option(config.CANNY_HIGH, help="Fixed high hysteresis threshold."),
    light_profile: str = typer.Option(None, help="Thresholds per frame interval, e.g. '0-30:15:40,31-90:20:60'."),
    radius_range: str = typer.Option(None, help="Fixed radius window in px, e.g. '10:70' (default: automatic)."),
    radius_profile: str = typer.Option(None, help="Radius window per frame interval, e.g. '0-30:15:30,31-90:25:62'."),
    trials: int = typer.Option(config.RANSAC_TRIALS, min=1, help="RANSAC trials per image."),
    seed: int = typer.Option(config.RANSAC_SEED, help="RANSAC seed."),
    sphere_bias: bool = typer.Option(True, "--sphere-bias/--no-sphere-bias", help="Correct the sphere-image centre bias."),
    track_gate: bool = typer.Option(True, "--track-gate/--no-track-gate", help="Search only where the track (or the cropping unit) says the ball is."),
    stereo_check: str = typer.Option("auto", help="Pairs the stereo geometry, the ball's size or the track disagree with: reject | prefer (search other candidates, else report anyway) | off; auto: prefer with the background, reject without."),
    backend: str = typer.Option(config.DEFAULT_BACKEND, help="auto | cpu | cuda | opencv."),
    plots: bool = typer.Option(False, "--plots", help="Write PNGs of the 3D track and of a few frames."),
) -> None:
    """Find the ball in every frame of FLIGHT and write tracks.csv (one row per frame)."""
    from throwcli.pipeline import detect_flight
    from throwcli.io.flight import load_flight

    params = DetectParams(
        detector=choice(detector, DETECTORS, "--detector"),
        hough_strategy=choice(hough_strategy, STRATEGIES, "--hough-strategy"),
        circle_draw=choice(circle_draw, DRAWS, "--circle-draw"),
        background=background,
        background_mode=choice(background_mode, BACKGROUND_MODES, "--background-mode"),
        threshold_mode=choice(thresholds, THRESHOLD_MODES, "--thresholds"),
        low=low,
        high=high,
        light_profile=parse_profile(light_profile, "--light-profile"),
        radius_range=parse_range(radius_range, "--radius-range"),
        radius_profile=parse_profile(radius_profile, "--radius-profile"),
        trials=trials,
        seed=seed,
        sphere_bias=sphere_bias,
        track_gate=track_gate,
        stereo_check=choice(stereo_check, ("auto", "reject", "prefer", "off"), "--stereo-check"),
        backend=backend,
    )
    if low < 0 or high <= 0 or low > high:
        raise UsageError(f"thresholds must satisfy 0 <= --low <= --high and --high > 0; got {low:g}, {high:g}")
    fl = load_flight(flight)
    for w in fl.warnings:
        err_console.print(f"warning: {w}", soft_wrap=True, markup=False, highlight=False)
    if background and not fl.has_background:
        err_console.print(f"warning: {fl.path}: no background images; detecting without background subtraction", soft_wrap=True, markup=False)
    out_dir = out if out is not None else Path("results") / fl.name
    if progress_enabled():
        with Progress(TextColumn("detect"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(), console=err_console, transient=True) as bar:
            task = bar.add_task("frames", total=len(fl.frames))
            result = detect_flight(fl, params, progress=lambda done, total: bar.update(task, completed=done))
    else:
        result = detect_flight(fl, params)
    path = write_csv(result.tracks, out_dir / "tracks.csv")
    if plots:
        from throwcli.plots import plot_detection

        for p in plot_detection(result, fl, out_dir):
            err_console.print(f"wrote {p}", markup=False, highlight=False)
    _print_summary(result, path)
    for msg in result.summary.input_problems:
        err_console.print(f"error: {msg}", soft_wrap=True, markup=False, highlight=False)
    if result.summary.input_problems:
        raise typer.Exit(InputError.exit_code)


def _print_summary(result, path: Path) -> None:
    s = result.summary
    t = Table(title=f"throwcli detect: {result.flight}", show_header=False)
    t.add_row("backend", result.backend)
    t.add_row("detector", result.params.detector + (f" ({result.params.hough_strategy}, {result.params.circle_draw})" if result.params.detector == "hough" else ""))
    t.add_row("frames ok", f"{s.ok} / {s.frames}")
    if s.failed:
        t.add_row("frames failed", ", ".join(f"{k}: {v}" for k, v in sorted(s.failed.items())))
    t.add_row("median reprojection residual", f"{s.median_residual_px:.3f} px")
    if s.tracking_error_mm is not None:
        t.add_row("tracking error (RTS)", f"{s.tracking_error_mm:.2f} mm")
    if s.error_median_mm is not None:
        t.add_row("3D error vs truth", f"median {s.error_median_mm:.2f} mm, p95 {s.error_p95_mm:.2f} mm")
    if not result.world:
        t.add_row("coordinates", "left camera frame (calibration has no world transform)")
    t.add_row("tracks", str(path))
    console.print(t)


@app.command("triangulate")
@guarded
def triangulate_cmd(
    calibration: Path = typer.Argument(..., help="OpenCV FileStorage (.yaml/.yml/.json/.xml) or Bouguet Calib_Results_stereo.mat."),
    pixels: Path = typer.Argument(..., help="CSV with left_u,left_v,right_u,right_v (distorted full-frame pixels)."),
    out: Path = typer.Option(None, "--out", help="Output CSV (default: <pixels stem>_points.csv beside it)."),
    method: str = typer.Option("dlt", help="dlt | midpoint."),
    world_from_left: str = typer.Option(None, help="16 comma-separated numbers (row-major 4x4) for calibrations without one."),
) -> None:
    """Triangulate pixel pairs; adds x,y,z (left camera frame) and xw,yw,zw where a world transform is known."""
    from throwcli.io.calibration import load_calibration
    from throwcli.io.table import read_numeric_csv
    from throwcli.stages.stereo import METHODS, triangulate

    method = choice(method, METHODS, "--method")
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
