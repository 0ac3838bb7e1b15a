"""``throwcli detect``: parse the options, run :func:`throwcli.detect.flight.detect_flight`,
write tracks.csv (and plots), print the summary."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.table import Table

from throwcli import config
from throwcli.cli import paramfile
from throwcli.cli.base import (choice, choice_option, claim_output, console, guarded, info, note, one_of, output_folder, parse_profile,
                               parse_range, progress, quiet_option, threads_option, verbose_option)
from throwcli.cli.runinfo import RunInfo
from throwcli.config import DetectParams
from throwcli.errors import InputError
from throwcli.io.atomic import write_csv

#: the option defaults are the parameters' defaults
_DEFAULTS = DetectParams()


def _words(words) -> str:
    return " | ".join(words)


#: DetectParams fields whose option has another name
OPTION_OF = {"threshold_mode": "thresholds"}
#: detect's own options a parameter file may set (``[detect]``), with their defaults
OWN_OPTIONS = {"plots": False, "strict": False}


@guarded
def detect_cmd(
    ctx: typer.Context,
    flight: Path = typer.Argument(..., help="Flight folder (flight.toml, offsets.csv, left/, right/, ...)."),
    out: Path = typer.Option(None, "--out", help="Output folder (default: results/<flight name>/, relative to the current directory)."),
    detector: one_of(config.DETECTORS) = choice_option(_DEFAULTS.detector, config.DETECTORS, help="Circle detector."),
    hough_strategy: one_of(config.HOUGH_STRATEGIES) = choice_option(config.HOUGH_STRATEGY, config.HOUGH_STRATEGIES, help="Hough voting."),
    circle_draw: one_of(config.CIRCLE_DRAWS) = choice_option(config.CIRCLE_DRAW, config.CIRCLE_DRAWS, help="Circle drawing."),
    background: bool = typer.Option(True, "--background/--no-background", help="Use the background images (when the flight has them)."),
    estimate_background: bool = typer.Option(True, "--estimate-background/--no-estimate-background", help="Without background images, estimate the background from the flight's own frames (temporal median of the crops)."),
    background_mode: one_of(config.BACKGROUND_MODES) = choice_option(config.BACKGROUND_MODE, config.BACKGROUND_MODES, help="gate: keep edges on the boundary of the changed region; subtract: thesis eq. 3.4.1; subtract-gate: both."),
    thresholds: one_of(config.THRESHOLD_MODES) = choice_option("default", config.THRESHOLD_MODES, help="Canny thresholds; default: fixed thresholds or a light profile from flight.toml, else auto."),
    low: float = typer.Option(config.CANNY_LOW, help="Fixed low hysteresis threshold."),
    high: float = typer.Option(config.CANNY_HIGH, help="Fixed high hysteresis threshold."),
    light_profile: str = typer.Option(None, help="Thresholds per frame interval, e.g. '0-30:15:40,31-90:20:60'."),
    radius_range: str = typer.Option(None, help="Fixed radius window in px, e.g. '10:70' (default: automatic)."),
    radius_profile: str = typer.Option(None, help="Radius window per frame interval, e.g. '0-30:15:30,31-90:25:62'."),
    trials: int = typer.Option(config.RANSAC_TRIALS, help=f"RANSAC trials per image (1 to {config.RANSAC_MAX_TRIALS})."),
    seed: int = typer.Option(config.RANSAC_SEED, help="RANSAC seed."),
    sphere_bias: bool = typer.Option(True, "--sphere-bias/--no-sphere-bias", help="Correct the sphere-image centre bias."),
    track_gate: bool = typer.Option(True, "--track-gate/--no-track-gate", help="Search only where the track (or the cropping unit) says the ball is."),
    trajectory_check: bool = typer.Option(DetectParams.trajectory_check, "--trajectory-check/--no-trajectory-check", help="Judge and redo frames against the flight's own trajectory (docs/circles.md)."),
    stereo_check: one_of(config.STEREO_CHECKS) = choice_option(_DEFAULTS.stereo_check, config.STEREO_CHECKS, help="Pairs the stereo geometry, the ball's size or the track disagree with: reject; prefer (search other candidates, else report anyway); off; auto: prefer with the background, reject without."),
    backend: one_of(config.BACKENDS) = choice_option(config.DEFAULT_BACKEND, config.BACKENDS, help="Where detection runs (auto: CUDA when there is a GPU, else CPU)."),
    plots: bool = typer.Option(False, "--plots", help="Write PNGs of the 3D track and of a few frames."),
    strict: bool = typer.Option(False, "--strict", help="Exit 3 when the track fails the physics check (its acceleration is not gravity)."),
    params_file: Path = paramfile.params_option(),
    dump_params: Path = paramfile.dump_option(),
    quiet: bool = quiet_option(),
    verbose: bool = verbose_option(),
    threads: int = threads_option(),
) -> None:
    """Find the ball in every frame of FLIGHT and write tracks.csv (one row per frame) and run.json."""
    from throwcli.detect.flight import detect_flight
    from throwcli.detect.params import check_params
    from throwcli.io.flight import load_flight

    run = RunInfo("detect", ctx)
    output_folder(out)
    paramfile.check_not_stdout(dump_params)
    pf = paramfile.ParamFile(params_file, "detect", OWN_OPTIONS, detection=True, ctx=ctx)
    plots = pf.option("plots", plots)
    strict = pf.option("strict", strict)

    params = DetectParams(
        detector=choice(detector, config.DETECTORS, "--detector"),
        hough_strategy=choice(hough_strategy, config.HOUGH_STRATEGIES, "--hough-strategy"),
        circle_draw=choice(circle_draw, config.CIRCLE_DRAWS, "--circle-draw"),
        background=background,
        estimate_background=estimate_background,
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
        trajectory_check=trajectory_check,
        stereo_check=choice(stereo_check, config.STEREO_CHECKS, "--stereo-check"),
        backend=backend,
    )
    params = pf.overlay(params, paramfile.DETECTION, OPTION_OF)
    if pf.tables.get(paramfile.DETECTION):
        # the file's words, checked as the options' are
        for field, words in (("detector", config.DETECTORS), ("hough_strategy", config.HOUGH_STRATEGIES), ("circle_draw", config.CIRCLE_DRAWS),
                             ("background_mode", config.BACKGROUND_MODES), ("threshold_mode", config.THRESHOLD_MODES),
                             ("stereo_check", config.STEREO_CHECKS), ("backend", config.BACKENDS)):
            setattr(params, field, choice(getattr(params, field), words, f"{params_file}: [detection] {field}"))
    check_params(params)  # the options as given (thresholds, trials, windows), before the flight is read
    fl = load_flight(flight)
    if strict and fl.unit_problems:  # the calibration's units look wrong for the rig and ball
        raise fl.unit_problems[0]
    for w in fl.warnings:
        note(f"warning: {w}")
    if background and not fl.has_background:
        note(f"warning: {fl.path}: no background images; "
             + ("estimating the background from the flight's frames" if params.estimate_background else "detecting without background"))
    out_dir = claim_output(out if out is not None else Path("results") / fl.name)
    with progress("detect", total=len(fl.frames)) as bar:
        result = detect_flight(fl, params, progress=bar)
    path = write_csv(result.tracks, out_dir / "tracks.csv")
    written = [path]
    if plots:
        from throwcli.plots.detect import plot_detection

        for p in plot_detection(result, fl, out_dir):
            note(f"wrote {p}")
            written.append(p)
    g = result.summary.gravity
    failed = bool(result.summary.input_problems) or (strict and g is not None and g.verdict == "off")
    tables = {paramfile.DETECTION: result.params, "detect": {"plots": plots, "strict": strict}}
    if dump_params is not None:
        written.append(paramfile.dump(dump_params, "detect", tables))
    info(f"parameters: {result.params}")
    run.write(out_dir, tables, [fl.path], exit_code=InputError.exit_code if failed else 0, outputs=written,
              extra={"frames": result.summary.frames, "ok": result.summary.ok, "backend": result.backend,
                     "background": result.summary.background, "low_confidence": result.summary.low_confidence,
                     **({"sync_offset_s": result.summary.sync.offset_s, "sync_uncertainty_s": result.summary.sync.uncertainty_s,
                         "sync_method": (result.summary.sync.estimate.method if result.summary.sync.estimate is not None
                                         else result.summary.sync.mode)}
                        if result.summary.sync is not None else {})})
    _print_summary(result, path)
    for w in result.summary.sync.warnings if result.summary.sync is not None else ():
        note(f"warning: {w}")
    if not result.world:
        note(f"warning: {fl.path / fl.settings.calibration}: no world transform (T_world_left): positions are in the left camera's frame")
    if g is not None and g.verdict == "off":
        note(f"{'error' if strict else 'warning'}: {fl.path}: physics check: {g.reason}")
    for msg in result.summary.input_problems:
        note(f"error: {msg}")
    if failed:
        raise typer.Exit(InputError.exit_code)


def _print_summary(result, path: Path) -> None:
    s = result.summary
    t = Table(title=f"throwcli detect: {result.flight}", show_header=False)
    t.add_row("backend", result.backend)
    t.add_row("background", f"{s.background} ({s.background_frames} of {s.frames} frames with it)")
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
    if s.sync is not None:
        t.add_row("camera sync", s.sync.line().removeprefix("sync: "))
    if not result.world:
        t.add_row("coordinates", "left camera frame (calibration has no world transform)")
    t.add_row("tracks", str(path))
    console.print(t)
