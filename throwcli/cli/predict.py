"""``throwcli predict`` and ``throwcli evaluate``: k-NN flight prediction (thesis 2.2.7, 3.9)."""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import List, Optional

import numpy as np
import typer

from throwcli import config
from throwcli.cli.base import choice, console, err_console, guarded, parse_triple, progress_enabled, say
from throwcli.errors import InputError, ThrowcliError, UsageError


def _flight_toml(folder: Path) -> dict:
    path = folder / "flight.toml"
    if not path.is_file():
        raise InputError(folder, "not a flight folder (no flight.toml)")
    try:
        return tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise InputError(path, f"not valid TOML ({exc})") from None


def _catch_zone_from_toml(meta: dict, path: Path):
    cz = meta.get("catch_zone")
    if not isinstance(cz, dict):
        return None, None
    centre = cz.get("centre", cz.get("center"))
    radius = cz.get("radius")
    try:
        c = None if centre is None else tuple(float(v) for v in centre)
        r = None if radius is None else float(radius)
    except (TypeError, ValueError):
        raise InputError(path / "flight.toml", "[catch_zone] centre must be [x, y, z] and radius a number") from None
    if c is not None and len(c) != 3:
        raise InputError(path / "flight.toml", "[catch_zone] centre must have three numbers")
    return c, r


def _find_truth(inp: Path, folder_meta: bool) -> Path | None:
    """truth.csv of a flight folder, beside a tracks.csv, or flights/<name>/truth.csv."""
    if inp.is_dir():
        p = inp / "truth.csv"
        return p if p.is_file() else None
    for cand in (inp.parent / "truth.csv", Path("flights") / inp.parent.name / "truth.csv"):
        if cand.is_file() and cand.resolve() != inp.resolve():
            return cand
    return None


def _load_input(inp: Path, fps: float | None):
    """Observation from a flight folder (via detect), a tracks.csv or a t,x,y,z CSV."""
    from throwcli.io.tracks import load_observation, observation_from_frame

    if inp.is_dir():
        meta = _flight_toml(inp)
        try:
            from throwcli.detect.frame import detect_flight  # the lead's detect pipeline
        except ImportError:
            raise ThrowcliError(
                f"{inp}: predicting from a flight folder needs the detect pipeline (throwcli.detect.frame.detect_flight), "
                "which is not available in this build; run `throwcli detect` and pass its tracks.csv"
            ) from None
        res = detect_flight(inp, params=None)
        flight_fps = float(meta.get("fps", fps or config.DEFAULT_FPS))
        return observation_from_frame(res.tracks, inp / "tracks.csv", fps or flight_fps), meta
    if not inp.exists():
        raise InputError(inp, "no such file or folder")
    meta = {}
    # a tracks.csv from detect sits in results/<flight>/: borrow that flight's fps and catch zone
    flight = Path("flights") / inp.parent.name
    if (flight / "flight.toml").is_file():
        try:
            meta = _flight_toml(flight)
        except InputError:
            meta = {}
    if fps is None and "fps" in meta:
        fps = float(meta["fps"])
    return load_observation(inp, fps), meta


@guarded
def predict_cmd(
    input: Path = typer.Argument(..., help="A flight folder, a tracks.csv, or any CSV with t,x,y,z (optional frame)."),
    db: Path = typer.Option(..., "--db", help="Reference database CSV (trajectory,index,x,y,z and optionally t)."),
    out: Optional[Path] = typer.Option(None, "--out", help="Output folder (default results/<input stem>/)."),
    k: int = typer.Option(config.KNN_K, "--k", help="Number of nearest reference trajectories."),
    mode: str = typer.Option(config.KNN_MODE, "--mode", help="Compare positions or deltas (rates of change)."),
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
    resample: str = typer.Option(config.DB_RESAMPLE, "--resample", help="Resampling of database trajectories with another rate: linear or cubic."),
    plots: bool = typer.Option(False, "--plots", help="Write PNG plots."),
) -> None:
    """Predict the rest of a flight after every observed frame count, from the k best reference throws."""
    import time

    from throwcli.io.atomic import write_csv
    from throwcli.io.database import load_database
    from throwcli.io.tracks import load_truth
    from throwcli.predict.predictor import PredictParams, predict_progressive, result_tables, truth_errors

    mode = choice(mode, ("positions", "deltas"), "--mode")
    resample = choice(resample, ("linear", "cubic"), "--resample")
    if fps is not None and not fps > 0:
        raise UsageError(f"--fps must be positive; got {fps}")
    centre_opt = parse_triple(catch_centre, "--catch-centre")
    obs, meta = _load_input(input, fps)
    c_toml, r_toml = _catch_zone_from_toml(meta, input if input.is_dir() else Path("flights") / input.parent.name)
    params = PredictParams(
        k=k,
        mode=mode,
        out_of_range_pct=out_of_range,
        weighted=weighted,
        fit_weights=fit,
        subframe=subframe,
        min_observed=min_observed,
        t_move=t_move,
        catch_centre=centre_opt or c_toml or config.CATCH_ZONE_CENTRE,
        catch_radius=catch_radius if catch_radius is not None else (r_toml or config.CATCH_ZONE_RADIUS),
    ).validate()
    ref = load_database(db, fps=obs.fps, resample=resample)
    if k > ref.n_trajectories:
        raise UsageError(f"--k {k} is larger than the number of reference trajectories ({ref.n_trajectories})")
    if len(obs) < min_observed:
        raise InputError(obs.source, f"only {len(obs)} frames with a position span; --min-observed is {min_observed}")
    out_dir = out or Path("results") / (input.name if input.is_dir() else input.stem if input.name != "tracks.csv" else input.parent.name)
    t0 = time.perf_counter()
    if progress_enabled():
        from rich.progress import Progress

        with Progress(console=err_console, transient=True) as bar:
            task = bar.add_task("predicting", total=max(len(obs) - min_observed + 1, 1))
            res = predict_progressive(obs, ref, params, progress=lambda d, n: bar.update(task, completed=d))
    else:
        res = predict_progressive(obs, ref, params)
    elapsed = time.perf_counter() - t0
    pred_df, match_df, icpt_df = result_tables(res, ref)
    write_csv(pred_df, out_dir / "predictions.csv")
    write_csv(match_df, out_dir / "matches.csv")
    write_csv(icpt_df, out_dir / "intercept.csv")

    truth_path = truth or _find_truth(input, True)
    errs = None
    if truth_path is not None:
        errs = truth_errors(res, load_truth(truth_path))
        write_csv(errs, out_dir / "prediction_errors.csv")
    if plots:
        from throwcli.plots.predict import plot_errors, plot_predictions

        plot_predictions(res, ref, out_dir / "prediction.png")
        if errs is not None:
            plot_errors(errs, out_dir / "prediction_error.png")

    n_pred = len(res.predictions)
    per = np.array([p.compute_s for p in res.predictions]) * 1e3
    say(f"[bold]predict[/bold] {input} against {db} ({ref.n_trajectories} trajectories, {obs.fps:g} fps)")
    say(
        f"  {len(obs)} frames ({int(obs.valid.sum())} with a position); {n_pred} predictions "
        f"(observed {params.min_observed}..{len(obs)}), k={k} {mode} P_or={out_of_range:g}% {'fitted weights' if fit else 'weighted' if weighted else 'unweighted'}"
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
