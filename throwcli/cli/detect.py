"""``throwcli detect``: parse the options, run :func:`throwcli.detect.flight.detect_flight`,
write tracks.csv (and plots), print the summary."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.table import Table

from throwcli import config
from throwcli.cli.base import choice, claim_output, console, guarded, note, parse_profile, parse_range, progress
from throwcli.config import DetectParams
from throwcli.errors import InputError
from throwcli.io.atomic import write_csv

#: the option defaults are the parameters' defaults
_DEFAULTS = DetectParams()


def _words(words) -> str:
    return " | ".join(words)


@guarded
def detect_cmd(
    flight: Path = typer.Argument(..., help="Flight folder (flight.toml, offsets.csv, left/, right/, ...)."),
    out: Path = typer.Option(None, "--out", help="Output folder (default: results/<flight name>/)."),
    detector: str = typer.Option(_DEFAULTS.detector, help=f"Circle detector: {_words(config.DETECTORS)}."),
    hough_strategy: str = typer.Option(config.HOUGH_STRATEGY, help=f"Hough voting: {_words(config.HOUGH_STRATEGIES)}."),
    circle_draw: str = typer.Option(config.CIRCLE_DRAW, help=f"Circle drawing: {_words(config.CIRCLE_DRAWS)}."),
    background: bool = typer.Option(True, "--background/--no-background", help="Use the background images (when the flight has them)."),
    background_mode: str = typer.Option(config.BACKGROUND_MODE, help="gate: keep edges on the boundary of the changed region | subtract: thesis eq. 3.4.1 | subtract-gate: both."),
    thresholds: str = typer.Option("default", help=f"Canny thresholds: {_words(m for m in config.THRESHOLD_MODES if m != 'default')} (default: from flight.toml, else auto)."),
    low: float = typer.Option(config.CANNY_LOW, help="Fixed low hysteresis threshold."),
    high: float = typer.Option(config.CANNY_HIGH, help="Fixed high hysteresis threshold."),
    light_profile: str = typer.Option(None, help="Thresholds per frame interval, e.g. '0-30:15:40,31-90:20:60'."),
    radius_range: str = typer.Option(None, help="Fixed radius window in px, e.g. '10:70' (default: automatic)."),
    radius_profile: str = typer.Option(None, help="Radius window per frame interval, e.g. '0-30:15:30,31-90:25:62'."),
    trials: int = typer.Option(config.RANSAC_TRIALS, help=f"RANSAC trials per image (1 to {config.RANSAC_MAX_TRIALS})."),
    seed: int = typer.Option(config.RANSAC_SEED, help="RANSAC seed."),
    sphere_bias: bool = typer.Option(True, "--sphere-bias/--no-sphere-bias", help="Correct the sphere-image centre bias."),
    track_gate: bool = typer.Option(True, "--track-gate/--no-track-gate", help="Search only where the track (or the cropping unit) says the ball is."),
    stereo_check: str = typer.Option(_DEFAULTS.stereo_check, help="Pairs the stereo geometry, the ball's size or the track disagree with: reject | prefer (search other candidates, else report anyway) | off; auto: prefer with the background, reject without."),
    backend: str = typer.Option(config.DEFAULT_BACKEND, help=f"{_words(config.BACKENDS)}."),
    plots: bool = typer.Option(False, "--plots", help="Write PNGs of the 3D track and of a few frames."),
    strict: bool = typer.Option(False, "--strict", help="Exit 3 when the track fails the physics check (its acceleration is not gravity)."),
) -> None:
    """Find the ball in every frame of FLIGHT and write tracks.csv (one row per frame)."""
    from throwcli.detect.flight import detect_flight
    from throwcli.detect.frame import check_params
    from throwcli.io.flight import load_flight

    params = DetectParams(
        detector=choice(detector, config.DETECTORS, "--detector"),
        hough_strategy=choice(hough_strategy, config.HOUGH_STRATEGIES, "--hough-strategy"),
        circle_draw=choice(circle_draw, config.CIRCLE_DRAWS, "--circle-draw"),
        background=background,
        background_mode=choice(background_mode, config.BACKGROUND_MODES, "--background-mode"),
        threshold_mode=choice(thresholds, config.THRESHOLD_MODES, "--thresholds"),
        low=low,
        high=high,
        light_profile=parse_profile(light_profile, "--light-profile"),
        radius_range=parse_range(radius_range, "--radius-range"),
        radius_profile=parse_profile(radius_profile, "--radius-profile"),
        trials=trials,
        seed=seed,
        sphere_bias=sphere_bias,
        track_gate=track_gate,
        stereo_check=choice(stereo_check, config.STEREO_CHECKS, "--stereo-check"),
        backend=backend,
    )
    check_params(params)  # the options as given (thresholds, trials, windows), before the flight is read
    fl = load_flight(flight)
    for w in fl.warnings:
        note(f"warning: {w}")
    if background and not fl.has_background:
        note(f"warning: {fl.path}: no background images; detecting without background subtraction")
    out_dir = claim_output(out if out is not None else Path("results") / fl.name)
    with progress("detect", total=len(fl.frames)) as bar:
        result = detect_flight(fl, params, progress=bar)
    path = write_csv(result.tracks, out_dir / "tracks.csv")
    if plots:
        from throwcli.plots.detect import plot_detection

        for p in plot_detection(result, fl, out_dir):
            note(f"wrote {p}")
    _print_summary(result, path)
    if not result.world:
        note(f"warning: {fl.path / fl.settings.calibration}: no world transform (T_world_left): positions are in the left camera's frame")
    g = result.summary.gravity
    if g is not None and g.verdict == "off":
        note(f"{'error' if strict else 'warning'}: {fl.path}: physics check: {g.reason}")
    for msg in result.summary.input_problems:
        note(f"error: {msg}")
    if result.summary.input_problems or (strict and g is not None and g.verdict == "off"):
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
    if s.gravity is not None:
        t.add_row("physics check", f"{s.gravity.verdict}: {s.gravity.reason}")
    if not result.world:
        t.add_row("coordinates", "left camera frame (calibration has no world transform)")
    t.add_row("tracks", str(path))
    console.print(t)
