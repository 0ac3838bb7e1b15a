"""throwcli report: the results page from the CSVs that throwcli bench writes."""

from __future__ import annotations

import sys
from pathlib import Path

import pandas as pd
import pytest
from typer.testing import CliRunner

from throwcli.cli.app import app

sys.path.insert(0, str(Path(__file__).parent))


@pytest.fixture(scope="module")
def bench_dir(tmp_path_factory):
    from conftest import write_tiny_flight
    from test_bench import run_bench

    root = tmp_path_factory.mktemp("report")
    flight = write_tiny_flight(root / "tiny")
    out = root / "bench" / "tiny"
    res = run_bench(flight, out)
    assert res.exit_code == 0, res.output
    # a small sweep table too, written the way the command writes it
    from throwcli.bench import sweeps as S
    from throwcli.io.atomic import write_csv

    sw = S.sweep_db_size(S.SweepOptions(repeat=1, stride=45, db_sizes=(1, 10)))
    write_csv(sw, out / "sweeps.csv")
    write_csv(S.sweep_summary(sw), out / "sweep_summary.csv")
    return out


def test_report_writes_the_tables(bench_dir, tmp_path):
    page = tmp_path / "docs" / "results.md"
    res = CliRunner().invoke(app, ["report", "--bench-dir", str(bench_dir), "--out", str(page)], catch_exceptions=False)
    assert res.exit_code == 0, res.output
    text = page.read_text()
    for heading in ("### Machine and versions", "### Targets", "### Against the thesis", "### Per stage", "### Real-time analysis", "### Sweeps", "### Figures"):
        assert heading in text, heading
    assert "| target | measured | outcome |" in text
    assert "7.69" in text and "GTX 560 Ti" in text and "2.53" in text
    # our numbers are in the stage table: the cpu total median from summary.csv, as printed
    s = pd.read_csv(bench_dir / "summary.csv")
    med = s[(s.backend == "cpu") & (s.stage == "total")]["median"].iloc[0]
    assert f"| total | {med:.3f} |" in text
    assert "| 110 | 9.09 |" in text
    assert "Prediction vs database size" in text
    # figures copied beside the page, linked relatively, and the links resolve
    links = [line.split("](")[1].rstrip(")") for line in text.splitlines() if line.startswith("![")]
    assert links and all((page.parent / ln).is_file() for ln in links)
    assert "shared" in text  # the note about the shared machine


def test_report_without_bench_results_exits_2(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    res = CliRunner().invoke(app, ["report", "--out", str(tmp_path / "r.md")])
    assert res.exit_code == 2


def test_report_on_a_folder_that_is_not_a_bench_exits_3(tmp_path):
    res = CliRunner().invoke(app, ["report", "--bench-dir", str(tmp_path), "--out", str(tmp_path / "r.md")])
    assert res.exit_code == 3
