"""``throwcli report``: the results page from bench folders."""

from __future__ import annotations

from pathlib import Path

import typer

from throwcli.cli.base import console, guarded
from throwcli.errors import UsageError


@guarded
def report_cmd(
    bench_dir: list[Path] = typer.Option(None, "--bench-dir", help="Folders written by throwcli bench (default: every results/bench/*/ with timings.csv)."),
    out: Path = typer.Option(Path("docs/results.md"), "--out", help="The results page to (re)write."),
    figures: Path = typer.Option(None, "--figures", help="Where the page's figures are copied (default: <out stem>_figures/ beside it)."),
) -> None:
    """Regenerate the results page (thesis chapter 4 tables and figures, ours beside the thesis's)."""
    from throwcli.bench.report import build_report, find_bench_dirs

    dirs = list(bench_dir) if bench_dir else find_bench_dirs(Path("results") / "bench")
    if not dirs:
        raise UsageError("no bench results: run throwcli bench first or pass --bench-dir")
    path, n_fig = build_report(dirs, out, figures)
    console.print(f"wrote {path} ({len(dirs)} bench folder(s), {n_fig} figure(s))", highlight=False)
