"""pytest-benchmark over the COMPARISONS table: every implementation of a stage on the same
inputs, grouped by stage, so ratios come from one run.

    .venv/bin/pytest benchmarks/test_comparisons_bench.py --benchmark-enable --benchmark-group-by=group
"""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from comparisons import COMPARISONS  # noqa: E402

CASES = [(stage, impl) for stage, c in COMPARISONS.items() for impl in ["naive", *c.impls]]


@pytest.mark.parametrize("stage, impl", CASES, ids=[f"{s}-{i}" for s, i in CASES])
def test_stage(benchmark, stage, impl):
    c = COMPARISONS[stage]
    args = c.inputs()
    fn = c.naive if impl == "naive" else c.impls[impl]
    fn(*args)  # warm-up: JIT compilation is not timed
    benchmark.group = stage
    benchmark(fn, *args)
