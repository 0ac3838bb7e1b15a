"""``throwcli evaluate``: leave-one-out and flight evaluation of k-NN prediction (thesis 3.9)."""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer

from throwcli import config
from throwcli.cli.base import claim_output, guarded, note, parse_triple, progress, say
from throwcli.errors import UsageError


@guarded
def evaluate_cmd(
    more_flights: Optional[List[Path]] = typer.Argument(None, help="More flight folders (so that `--flights F1 F2 ...` works).", show_default=False),
    db: Path = typer.Option(..., "--db", help="Reference database CSV."),
    flights: Optional[List[Path]] = typer.Option(None, "--flights", help="Flight folders with truth.csv (repeatable; or several after one --flights)."),
    observed: str = typer.Option(",".join(str(n) for n in config.EVAL_OBSERVED), "--observed", help="Observed counts n, comma-separated."),
    out: Path = typer.Option(Path("results/evaluation"), "--out", help="Output folder."),
    max_queries: int = typer.Option(config.EVAL_MAX_QUERIES, "--max-queries", help="Leave-one-out queries (evenly subsampled; 0 = all)."),
    fps: Optional[float] = typer.Option(None, "--fps", help="Frame rate (default: the flights', else the database's, else 110)."),
    catch_centre: Optional[str] = typer.Option(None, "--catch-centre", help="Catch zone centre X,Y,Z (m)."),
    catch_radius: Optional[float] = typer.Option(None, "--catch-radius", help="Catch zone radius (m)."),
    methods: Optional[str] = typer.Option(None, "--methods", help="Comma-separated subset of method names (default: all)."),
    plots: bool = typer.Option(False, "--plots", help="Write evaluation.png."),
) -> None:
    """Leave-one-out and flight evaluation of k-NN prediction against the baselines."""
    from throwcli.config import PredictParams
    from throwcli.io.tracks import check_fps
    from throwcli.predict.evaluate import default_methods, run_evaluation

    try:
        ns = sorted({int(v) for v in observed.split(",") if v.strip()})
    except ValueError:
        raise UsageError(f"--observed needs comma-separated integers; got '{observed}'") from None
    if not ns or min(ns) < 2:
        raise UsageError("--observed counts must be >= 2")
    if max_queries < 0:
        raise UsageError("--max-queries must be >= 0")
    centre = parse_triple(catch_centre, "--catch-centre") or config.CATCH_ZONE_CENTRE
    radius = catch_radius if catch_radius is not None else config.CATCH_ZONE_RADIUS
    # every number finite and in range (ParameterError -> exit 2 naming the flag), before
    # the database is read: a bad --fps is the option's fault, not the database's
    PredictParams(catch_centre=centre, catch_radius=radius).validate()
    if fps is not None:
        check_fps(fps)
    all_methods = default_methods()
    if methods:
        want = [m.strip() for m in methods.split(",") if m.strip()]
        unknown = [m for m in want if m not in all_methods]
        if unknown:
            raise UsageError(f"unknown method(s) {', '.join(unknown)}; known: {', '.join(all_methods)}")
        sel = {m: all_methods[m] for m in want}
    else:
        sel = all_methods
    claim_output(out)
    with progress("evaluating") as bar:
        res = run_evaluation(db, list(flights or []) + list(more_flights or []), ns, out, max_queries=max_queries, fps=fps,
                             centre=centre, radius=radius, methods=sel, progress=bar, warn=note)
    table = res.table
    if plots:
        from throwcli.plots.predict import plot_evaluation

        plot_evaluation(table, out / "evaluation.png")
    say(f"[bold]evaluate[/bold] {db}: {res.n_loo} leave-one-out queries, {res.n_flights} flight queries, n = {', '.join(map(str, ns))} ({res.elapsed_s:.1f} s)")
    for source in table["source"].unique():
        sub = table[(table["source"] == source) & (table["metric"] == "end")]
        if not len(sub):
            continue
        say(f"  {source}: median end-point error (mm) by n")
        piv = sub.pivot(index="method", columns="n", values="median") * 1e3
        cov = sub.pivot(index="method", columns="n", values="coverage")
        for mth in piv.index:
            vals = "  ".join(f"{piv.loc[mth, n]:8.1f}" for n in piv.columns)
            say(f"    {mth:34s} {vals}   coverage {cov.loc[mth].min():.0%}")
    say(f"  wrote {out}/evaluation.csv" + (f", {out}/evaluation.png" if plots else ""))
