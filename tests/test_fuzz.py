"""A bounded fuzz run in ``make test``: seeded mutations of every input type through the CLI.

36 cases (3 per input type: BMP subimages and backgrounds, offsets.csv, flight.toml, OpenCV
YAML and Bouguet .mat calibrations, the database, tracks.csv, t,x,y,z CSVs, truth.csv, the
triangulate pixels CSV, command-line options), two children side by side: ~40 s on 2 cores.
Each case is one test item, so a failure names its input type and mutation; the verdicts
are defined in ``tests/fuzz_cases.py``. The long run is ``scripts/fuzz.py``.
"""

from __future__ import annotations

import fuzz_cases as fz
import pytest

SEED = 14
N_CASES = 3 * len(fz.KIND_NAMES)

pytestmark = pytest.mark.fuzz


@pytest.fixture(scope="module")
def fuzz_results(tmp_path_factory):
    root = tmp_path_factory.mktemp("fuzz")
    runner = fz.Runner(root, timeout=20.0)  # a clean case takes 1-3 s; a hang must not eat the budget
    cases = [fz.make_case(runner.base, SEED, i) for i in range(N_CASES)]
    results = fz.run_cases(runner, cases, jobs=2, keep=root / "repro")
    return {r.case.index: r for r in results}, root


def test_cases_are_deterministic(tmp_path):
    base = fz.build_base(tmp_path)
    for i in (0, 5, 11, 13):
        a, b = fz.make_case(base, SEED, i), fz.make_case(base, SEED, i)
        assert (a.kind, a.target, a.mutation.text, a.payload, a.extra_args) == \
               (b.kind, b.target, b.mutation.text, b.payload, b.extra_args)
    assert {fz.make_case(base, SEED, i).kind for i in range(len(fz.KIND_NAMES))} == set(fz.KIND_NAMES)


def test_judge_catches_each_failure_kind():
    case = fz.Case(0, 0, "offsets", "detect", "fl/offsets.csv", fz.Mutation("row 1 x = 'nan'"))

    def verdict(rc, err="", sig="same", rss=100_000, seconds=1.0, mutation=None):
        c = case if mutation is None else fz.Case(0, 0, "offsets", "detect", "", mutation)
        r = fz.Result(c, rc, seconds, rss, "", err, sig)
        fz.judge(r, "same")
        return r.verdict

    assert verdict(3, "error: fl/offsets.csv: line 2: x 'nan' is not a number\n") == "ok"
    assert verdict(1, "error: internal error: KeyError: 'x'\n") == "exit1"
    assert verdict(0, "Traceback (most recent call last):\n  File ...\n") == "traceback"
    assert verdict(-6, "LLVM ERROR: out of memory\n") == "memory"
    assert verdict(-11) == "signal"
    assert verdict(0, rss=2 * fz.RSS_LIMIT_KB) == "memory"
    assert verdict(2, "╭─ Error ─╮\n│ bad │\n╰──╯\n") == "messy"
    assert verdict(3, "error: x\n" * 100) == "messy"
    assert verdict(0, sig="other") == "silent"
    assert verdict(0, "warning: fl/offsets.csv: line 2: x is NaN; frame skipped\n", sig="other") == "ok"
    assert verdict(0, sig="other", mutation=fz.Mutation("pixel flip", damaging=False)) == "ok"
    assert verdict(3, "error: bom\n", mutation=fz.Mutation("UTF-8 BOM", damaging=False, benign=True)) \
        == "rejected_valid"


@pytest.mark.parametrize("index", range(N_CASES))
def test_fuzz_case(fuzz_results, index):
    results, root = fuzz_results
    r = results[index]
    c = r.case
    assert r.verdict == "ok", (
        f"{c.kind} {c.target} [{c.mutation.text}] via {c.command}: {r.verdict} ({r.why}); exit {r.rc}, "
        f"{r.seconds:.1f} s, {r.maxrss_kb // 1024} MB; stderr: {r.error_line!r}; "
        f"reproducer under {root / 'repro'}")
