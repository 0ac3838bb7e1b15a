"""The long fuzz run: seeded mutations of every input type, each through the real CLI.

    python scripts/fuzz.py --cases 2000 --seed 1 --out /tmp/fuzz [--jobs 2] [--kinds offsets,calib_yaml]

Writes ``DIR/cases.csv`` (one row per case: index, input type, file, command, mutation,
exit code, seconds, max RSS, verdict, why, last stderr line) and, for every failure,
``DIR/repro/case_<seed>_<index>_<type>/`` with the mutated inputs and a README.txt holding
the command line that reproduces it. Exits 1 when any case failed. The cases and their
verdicts are defined in ``tests/fuzz_cases.py`` (shared with ``tests/test_fuzz.py``).
"""

from __future__ import annotations

import argparse
import csv
import sys
import time
from collections import Counter
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

import fuzz_cases as fz

FIELDS = ["index", "kind", "target", "command", "mutation", "rc", "seconds", "maxrss_mb", "verdict", "why",
          "stderr"]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cases", type=int, default=300)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--jobs", type=int, default=2, help="children side by side")
    ap.add_argument("--start", type=int, default=0, help="first case index")
    ap.add_argument("--kinds", default="", help="comma-separated input types (default: all): "
                                               + ",".join(fz.KIND_NAMES))
    ap.add_argument("--timeout", type=float, default=fz.TIMEOUT_S)
    a = ap.parse_args(argv)
    kinds = [k for k in a.kinds.split(",") if k] or None
    bad = set(kinds or []) - set(fz.KIND_NAMES)
    if bad:
        ap.error(f"unknown input types: {', '.join(sorted(bad))}")
    a.out.mkdir(parents=True, exist_ok=True)
    runner = fz.Runner(a.out / "work", timeout=a.timeout)
    cases = [fz.make_case(runner.base, a.seed, i, kinds) for i in range(a.start, a.start + a.cases)]
    t0 = time.perf_counter()
    counts: Counter = Counter()
    with open(a.out / "cases.csv", "w", newline="", encoding="utf-8") as fh:
        w = csv.DictWriter(fh, FIELDS)
        w.writeheader()

        def record(r: fz.Result) -> None:
            counts[r.verdict] += 1
            w.writerow({"index": r.case.index, "kind": r.case.kind, "target": r.case.target,
                        "command": r.case.command, "mutation": r.case.mutation.text, "rc": r.rc,
                        "seconds": f"{r.seconds:.2f}", "maxrss_mb": f"{r.maxrss_kb / 1024:.0f}",
                        "verdict": r.verdict, "why": r.why, "stderr": r.error_line})
            fh.flush()
            if r.verdict != "ok":
                print(f"[{r.case.index:5d}] {r.verdict:14s} {r.case.kind}/{r.case.command} {r.case.target} "
                      f"{r.case.mutation.text} -> exit {r.rc}: {r.error_line[:160]}", flush=True)

        fz.run_cases(runner, cases, jobs=a.jobs, keep=a.out / "repro", on_result=record)
    dt = time.perf_counter() - t0
    summarize(a.out / "cases.csv")
    print(f"fuzz: {len(cases)} cases in {dt:.0f} s (seed {a.seed}): "
          + ", ".join(f"{k} {v}" for k, v in sorted(counts.items())) + f"; wrote {a.out / 'cases.csv'}")
    return 0 if set(counts) <= {"ok"} else 1


def summarize(path: Path) -> None:
    """Print the distinct failures: (input type, verdict, message with digits masked) and a count."""
    import re

    groups: dict[tuple[str, str, str], list[dict]] = {}
    with open(path, encoding="utf-8") as fh:
        for row in csv.DictReader(fh):
            if row["verdict"] != "ok":
                # exit-0 verdicts have no message: group them by the mutation's shape
                text = row["stderr"] if row["rc"] != "0" and row["stderr"] else f"[{row['mutation']}] {row['why']}"
                msg = re.sub(r"\d+", "#", text)[:120]
                groups.setdefault((row["kind"], row["verdict"], msg), []).append(row)
    if groups:
        print(f"distinct failures ({len(groups)}):")
    for (kind, verdict, msg), rows in sorted(groups.items()):
        r = rows[0]
        print(f"  {kind:14s} {verdict:14s} x{len(rows):<3d} e.g. case {r['index']} [{r['mutation']}] "
              f"exit {r['rc']}: {msg}")


if __name__ == "__main__":
    raise SystemExit(main())
