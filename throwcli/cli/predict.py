"""``throwcli predict``: k-NN flight prediction (thesis 2.2.7, 3.9)."""

from __future__ import annotations

import time
from pathlib import Path
from typing import NamedTuple, Optional

import typer

from throwcli import config
from throwcli.cli import paramfile
from throwcli.cli.base import (choice, choice_option, claim_output, default_database, guarded, info, is_stdio, note, one_of,
                               output_folder, parse_triple, progress, quiet_option, say, stdin_path, threads_option, verbose_option)
from throwcli.cli.runinfo import RunInfo
from throwcli.errors import InputError, UsageError
from throwcli.predict.inputs import flight_fps, predict_params

#: PredictParams fields whose option has another name
OPTION_OF = {"out_of_range_pct": "out_of_range", "fit_weights": "fit"}
#: predict's own options a parameter file may set (``[predict]``), with their defaults
OWN_OPTIONS = {"fps": float, "resample": config.DB_RESAMPLE, "plots": False, "strict": False}


def _find_truth(inp: Path) -> Path | None:
    """truth.csv of a flight folder, beside a tracks.csv, or flights/<name>/truth.csv."""
    if inp.is_dir():
        p = inp / "truth.csv"
        return p if p.is_file() else None
    for cand in (inp.parent / "truth.csv", Path("flights") / inp.parent.name / "truth.csv"):
        if cand.is_file() and cand.resolve() != inp.resolve():
            if cand.parts[0] == "flights":
                note(f"using {cand} as the truth (found relative to the current directory; --truth names another)")
            return cand
    return None


class _Input(NamedTuple):
    """What :func:`_load_input` read: the observation, and the input problems detection
    reported (a flight folder; none for a CSV)."""

    obs: object
    problems: list[str]


def _report_problems(problems: list[str]) -> None:
    """detect's input problems, one stderr line each, as ``throwcli detect`` prints them."""
    for msg in problems:
        note(f"error: {msg}")


def _load_input(inp: Path, fps: float | None, check=None) -> _Input:
    """The observation, with the fps of the flight settings it borrows.

    A flight folder is detected first (its flight.toml must be valid); its input problems
    (frames ``detect`` reports as errors) come back for the caller to report. A tracks.csv from
    detect sits in results/<flight>/, so flights/<flight>/flight.toml is borrowed when readable.
    ``check(settings, settings_path)``, when given, receives the settings (for the catch zone)
    as soon as they are read, before a flight folder's detection (None, None: none borrowed).
    """
    from throwcli.io.flight import load_flight, load_settings
    from throwcli.io.tracks import load_observation, observation_from_frame

    if inp.is_dir():
        from throwcli.detect.flight import detect_flight

        flight = load_flight(inp)
        toml = inp / "flight.toml"
        rate = fps or flight_fps(flight.settings, toml)
        if check is not None:
            check(flight.settings, toml)
        for w in flight.warnings:
            note(f"warning: {w}")
        res = detect_flight(flight, params=None)
        problems = list(res.summary.input_problems)
        try:
            obs = observation_from_frame(res.tracks, inp, rate, by_frame=True)
        except InputError:
            _report_problems(problems)  # the likely cause, before the error they lead to
            raise
        return _Input(obs, problems)
    if not inp.exists():
        raise InputError(inp, "no such file or folder")
    settings = None
    toml = Path("flights") / inp.parent.name / "flight.toml"
    if toml.is_file():
        try:
            settings = load_settings(toml)
            note(f"using the fps and catch zone of {toml} (found relative to the current directory; --fps and --catch-* win)")
        except InputError as exc:
            note(f"warning: not borrowing the fps or catch zone of {toml.parent}: {exc}")
    if fps is None and settings is not None:
        fps = flight_fps(settings, toml)
    if check is not None:
        check(settings, toml if settings is not None else None)
    return _Input(load_observation(inp, fps), [])


@guarded
def predict_cmd(
    ctx: typer.Context,
    input: Path = typer.Argument(..., help="A flight folder, a tracks.csv, or any CSV with t,x,y,z (optional frame); - reads the CSV from standard input."),
    db: Optional[Path] = typer.Option(None, "--db", show_default=False, help=f"Reference database CSV (trajectory,index,x,y,z and optionally t). Default: the bundled {config.BUNDLED_DB}."),
    out: Optional[Path] = typer.Option(None, "--out", help="Output folder (default: results/<input stem>/, relative to the current directory; required with INPUT -)."),
    method: one_of(config.PREDICT_METHODS) = choice_option(config.PREDICT_METHOD, config.PREDICT_METHODS, "--method", help="Predictor: hybrid (physics fit blended with the k-NN, with a 90 % radius; the default, measured best on real flights), physics, or knn (the k-NN options below)."),
    k: int = typer.Option(config.KNN_K, "--k", help="Number of nearest reference trajectories."),
    mode: one_of(config.KNN_MODES) = choice_option(config.KNN_MODE, config.KNN_MODES, "--mode", help="Compare positions or deltas (rates of change)."),
    out_of_range: float = typer.Option(config.KNN_OUT_OF_RANGE_PCT, "--out-of-range", help="P_or: percent of observed positions allowed outside a reference."),
    weighted: bool = typer.Option(False, "--weighted/--unweighted", help="Weight the k matches by resemblance (1/(d+eps))."),
    fit: bool = typer.Option(False, "--fit-weights", help="Convex weights fitted to the observed window (overrides --weighted)."),
    subframe: bool = typer.Option(True, "--subframe/--no-subframe", help="Refine each match's alignment to a fraction of a frame."),
    min_observed: int = typer.Option(config.MIN_OBSERVED, "--min-observed", help="First observed count to predict from."),
    t_move: float = typer.Option(config.T_MOVE_S, "--t-move", help="Robot move time t_move in seconds (eq. 2.2.1)."),
    catch_centre: Optional[str] = typer.Option(None, "--catch-centre", help="Catch zone centre X,Y,Z (m)."),
    catch_radius: Optional[float] = typer.Option(None, "--catch-radius", help="Catch zone radius (m)."),
    fps: Optional[float] = typer.Option(None, "--fps", help="Frame rate of a CSV input (default: inferred from t, else 110)."),
    truth: Optional[Path] = typer.Option(None, "--truth", help="truth.csv to report the prediction error against."),
    resample: one_of(config.DB_RESAMPLES) = choice_option(config.DB_RESAMPLE, config.DB_RESAMPLES, "--resample", help="Resampling of database trajectories with another rate."),
    plots: bool = typer.Option(False, "--plots", help="Write PNG plots."),
    strict: bool = typer.Option(False, "--strict", help="Any repair or skip of the reference database is an error (exit 3)."),
    params_file: Path = paramfile.params_option(),
    dump_params: Path = paramfile.dump_option(),
    quiet: bool = quiet_option(),
    verbose: bool = verbose_option(),
    threads: int = threads_option(),
) -> None:
    """Predict the rest of a flight after every observed frame count, from the k best reference throws; write run.json."""
    from throwcli.config import PredictParams
    from throwcli.io.atomic import write_csv
    from throwcli.io.database import load_database, report_summary, report_table
    from throwcli.io.tracks import check_fps, load_truth
    from throwcli.predict.progressive import predict_progressive
    from throwcli.predict.tables import prediction_errors, result_tables

    run = RunInfo("predict", ctx)
    output_folder(out)
    paramfile.check_not_stdout(dump_params)
    if is_stdio(input) and out is None:
        raise UsageError("INPUT '-' (standard input) needs --out: there is no file name to name the output folder after")
    pf = paramfile.ParamFile(params_file, "predict", OWN_OPTIONS, prediction=True, ctx=ctx)
    fps = pf.option("fps", fps)
    resample, plots, strict = pf.option("resample", resample), pf.option("plots", plots), pf.option("strict", strict)
    mode = choice(mode, config.KNN_MODES, "--mode")
    resample = choice(resample, config.DB_RESAMPLES, "--resample")
    if fps is not None:
        fps = check_fps(fps)
    centre_opt = parse_triple(catch_centre, "--catch-centre")
    options = {"k": k, "mode": mode, "out_of_range_pct": out_of_range, "weighted": weighted, "fit_weights": fit,
               "subframe": subframe, "min_observed": min_observed, "t_move": t_move,
               "method": choice(method, config.PREDICT_METHODS, "--method")}
    # a --params file: its [prediction] values where no option was given (the catch zone
    # as if given: it wins over the flight's)
    from_file = pf.tables.get(paramfile.PREDICTION, {})
    for key, value in from_file.items():
        if not paramfile.given(ctx, OPTION_OF.get(key, key)):
            if key == "catch_centre":
                centre_opt = value
            elif key == "catch_radius":
                catch_radius = value
            else:
                options[key] = value
    if "mode" in from_file:
        options["mode"] = choice(options["mode"], config.KNN_MODES, f"{params_file}: [prediction] mode")
    min_observed = options["min_observed"]
    db = default_database(db)
    source = input
    input = stdin_path(input)
    # the options alone first: a bad value is a usage error before any input is read
    PredictParams(**options, catch_centre=centre_opt or config.CATCH_ZONE_CENTRE,
                  catch_radius=catch_radius if catch_radius is not None else config.CATCH_ZONE_RADIUS).validate()
    chosen: list[PredictParams] = []

    def zone(settings, settings_path) -> None:
        """The parameters with the flight's catch zone where the options give none."""
        chosen.append(predict_params({**options, "catch_centre": centre_opt, "catch_radius": catch_radius}, settings, settings_path))

    obs, problems = _load_input(input, fps, zone)
    for w in obs.warnings:
        note(f"warning: {w}")
    params = chosen[-1]
    try:
        ref = load_database(db, fps=obs.fps, resample=resample, strict=strict)
        if len(obs) < min_observed:
            raise InputError(obs.source, f"only {len(obs)} frames with a position span; --min-observed is {min_observed}")
        # every input is judged before the work and before any output is written
        truth_path = truth or (None if is_stdio(source) else _find_truth(input))
        true = load_truth(truth_path) if truth_path is not None else None
    except InputError:
        _report_problems(problems)  # detect's findings first: they may be why the track is short
        raise
    out_dir = claim_output(out or Path("results") / (input.name if input.is_dir() else input.stem if input.name != "tracks.csv" else input.parent.name))
    info(f"parameters: {params}; database {db}")
    t0 = time.perf_counter()
    with progress("predicting", max(len(obs) - min_observed + 1, 1)) as bar:
        res = predict_progressive(obs, ref, params, progress=bar)
    elapsed = time.perf_counter() - t0
    pred_df, match_df, icpt_df = result_tables(res)
    written = [write_csv(pred_df, out_dir / "predictions.csv"), write_csv(match_df, out_dir / "matches.csv"),
               write_csv(icpt_df, out_dir / "intercept.csv")]
    if ref.report:
        written.append(write_csv(report_table(ref), out_dir / "database_report.csv"))
        note(report_summary(ref))

    errs = None
    if true is not None:
        errs = prediction_errors(res, true)
        written.append(write_csv(errs, out_dir / "prediction_errors.csv"))
    if plots:
        from throwcli.plots.predict import plot_errors, plot_predictions

        plot_predictions(res, ref, out_dir / "prediction.png")
        written.append(out_dir / "prediction.png")
        if errs is not None:
            plot_errors(errs, out_dir / "prediction_error.png")
            written.append(out_dir / "prediction_error.png")
    tables = {paramfile.PREDICTION: params,
              "predict": {"fps": fps, "resample": resample, "plots": plots, "strict": strict}}
    if dump_params is not None:
        written.append(paramfile.dump(dump_params, "predict", tables))
    run.write(out_dir, tables, [input, db, truth_path], exit_code=InputError.exit_code if problems else 0, outputs=written,
              extra={"observed_frames": len(obs), "predictions": len(res.predictions), "fps": obs.fps})

    n_pred = len(res.predictions)
    import numpy as np  # here: `throwcli --version` and `--help` must not load numpy

    per = np.array([p.compute_s for p in res.predictions]) * 1e3
    say(f"[bold]predict[/bold] {'<stdin>' if is_stdio(source) else source} against {db} ({ref.n_trajectories} trajectories, {obs.fps:g} fps)")
    say(
        f"  {len(obs)} frames ({int(obs.valid.sum())} with a position); {n_pred} predictions "
        f"(observed {params.min_observed}..{len(obs)}), method {params.method}; k-NN k={params.k} {params.mode} P_or={params.out_of_range_pct:g}% "
        f"{'fitted weights' if params.fit_weights else 'weighted' if params.weighted else 'unweighted'}"
    )
    if n_pred:
        say(f"  compute per prediction: median {np.median(per):.3f} ms, max {per.max():.3f} ms; total {elapsed:.2f} s")
        fb = sum(p.fallback for p in res.predictions)
        if fb:
            say(f"  {fb} predictions fell back to the drag model (no reference admitted a shift)")
    first = res.first_catchable
    zone = f"zone centre ({', '.join(f'{v:g}' for v in params.catch_centre)}) r={params.catch_radius:g} m"
    if first is not None:
        say(
            f"  catch possible from observed frame {first.observed} (frame {obs.frames[first.observed - 1]}): "
            f"t_estimate {first.t_estimate:.4f} s + t_move {params.t_move:g} s <= t_flight {first.intercept.t:.4f} s; {zone}"
        )
    elif len(icpt_df):
        say(f"  the predicted path enters the catch zone, but never early enough for t_move {params.t_move:g} s; {zone}")
    else:
        say(f"  no prediction enters the catch zone ({zone})")
    if errs is not None:
        show = errs.dropna(subset=["end_error"])
        for n in sorted({params.min_observed, 10, 15, 20, 30, int(errs["observed"].max())}):
            row = show[show["observed"] == n]
            if len(row):
                r = row.iloc[0]
                say(
                    f"  error vs truth after {n:3d} frames: end {r.end_error * 1e3:7.1f} mm, intercept {r.intercept_error * 1e3:7.1f} mm, mean {r.mean_error * 1e3:7.1f} mm"
                )
    say(f"  wrote {out_dir}/predictions.csv, matches.csv, intercept.csv" + (", prediction_errors.csv" if errs is not None else ""))
    # as detect: the frames with bad input data are reported after every output is written
    _report_problems(problems)
    if problems:
        raise typer.Exit(InputError.exit_code)
