"""``throwcli detect`` and ``throwcli triangulate``."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import typer
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from throwcli import config
from throwcli.cli.base import choice, console, err_console, guarded, parse_profile, parse_range, progress_enabled
from throwcli.config import DetectParams
from throwcli.errors import InputError, UsageError
from throwcli.io.atomic import write_csv

DETECTORS = ("ransac", "hough")
STRATEGIES = ("straightforward", "edge-queue", "inverse")
DRAWS = ("pythagoras", "trig")
THRESHOLD_MODES = ("default", "auto", "fixed", "profile")
BACKGROUND_MODES = ("gate", "subtract", "subtract-gate")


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
    from throwcli.detect.frame import detect_flight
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
        from throwcli.plots.detect import plot_detection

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
