"""Where the seconds of one throwcli call go: interpreter, imports, Numba cache loading, the frames.

    .venv/bin/python scripts/startup.py [--runs 5] [--out /tmp/startup] [--flight FLIGHT]

Measures, each in fresh processes (the JIT cache on disk warm, the process cold), the median
over ``--runs`` runs:

* ``python -c pass`` (the interpreter and site, incl. every .pth file) and ``throwcli --version``;
* ``python -X importtime`` of ``throwcli.cli.app``: the modules that take longest;
* the phases of a warm ``throwcli detect`` on a 3-frame flight, timed inside one fresh
  process: importing the detection modules, initialising Numba's CPU target (its typing and
  lowering registries, which the first dispatch of any kernel, cached or not, pays),
  ``load_flight`` (its lens check is the first kernel call), the first ``detect_flight``
  (Numba loading each kernel's cache and dispatching it for the first time) and a second
  one on the same flight (the frames alone), writing tracks.csv; and how many jitted
  functions the call loaded (each one a cache index and object code to read and link);
* the wall time of ``throwcli detect`` on that flight.

The 3-frame flight is simulated (``throwcli simulate --max-frames 3``) unless ``--flight``
names one. Writes ``startup.csv`` and ``startup.md`` (a markdown table) into ``--out``.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
#: The command as a user runs it: the console script beside this interpreter (``-m`` without one).
_SCRIPT = Path(sys.executable).with_name("throwcli")
THROWCLI = [str(_SCRIPT)] if _SCRIPT.is_file() else [sys.executable, "-m", "throwcli"]

#: Timed inside one fresh process: each phase of a detect call on FLIGHT (printed as JSON).
PHASES = r"""
import json, sys, time
t = {}
t0 = time.perf_counter()
import numpy, pandas
t["import numpy, pandas"] = time.perf_counter() - t0
t0 = time.perf_counter()
import numba
t["import numba"] = time.perf_counter() - t0
t0 = time.perf_counter()
from throwcli.detect.flight import detect_flight
from throwcli.io.atomic import write_csv
from throwcli.io.flight import load_flight
t["import throwcli.detect (stages, cv2)"] = time.perf_counter() - t0
t0 = time.perf_counter()
from numba.core.registry import cpu_target
cpu_target.typing_context.refresh(); cpu_target.target_context.refresh()
t["Numba CPU target init (registries)"] = time.perf_counter() - t0
t0 = time.perf_counter()
fl = load_flight(sys.argv[1])
t["load_flight"] = time.perf_counter() - t0
t0 = time.perf_counter()
r = detect_flight(fl)
t["first detect_flight (cache load + dispatch + frames)"] = time.perf_counter() - t0
t0 = time.perf_counter()
r = detect_flight(load_flight(sys.argv[1]))
t["second detect_flight (frames only)"] = time.perf_counter() - t0
t0 = time.perf_counter()
write_csv(r.tracks, sys.argv[2])
t["write tracks.csv"] = time.perf_counter() - t0
t["frames"] = len(fl.frames)
from numba.core.dispatcher import Dispatcher
seen = set()
for name, mod in list(sys.modules.items()):
    if name.startswith("throwcli") and mod is not None:
        for v in vars(mod).values():
            if isinstance(v, Dispatcher) and id(v) not in seen and v.overloads:
                seen.add(id(v))
t["jitted"] = len(seen)
print(json.dumps(t))
"""


def _wall(cmd: list[str], runs: int, env=None) -> list[float]:
    out = []
    for _ in range(runs):
        t0 = time.perf_counter()
        subprocess.run(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env, check=False)
        out.append(time.perf_counter() - t0)
    return out


def import_times(top: int = 12) -> list[tuple[str, float]]:
    """The ``top`` modules with the largest cumulative import time under ``throwcli.cli.app`` (s)."""
    r = subprocess.run([sys.executable, "-X", "importtime", "-c", "import throwcli.cli.app"], capture_output=True, text=True)
    rows = []
    for line in r.stderr.splitlines():
        m = re.match(r"import time:\s+(\d+) \|\s+(\d+) \|(\s*)(\S+)", line)
        if m:
            depth = len(m.group(3)) // 2
            rows.append((m.group(4), int(m.group(2)) / 1e6, depth))
    # the direct children of the top level and of throwcli's own packages say most
    rows = [r_ for r_ in rows if r_[2] <= 2]
    rows.sort(key=lambda r_: -r_[1])
    return [(name, cum) for name, cum, _ in rows[:top]]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--out", type=Path, default=Path(tempfile.gettempdir()) / "throwcli_startup")
    ap.add_argument("--flight", type=Path, default=None, help="A short flight (default: a simulated 3-frame one).")
    a = ap.parse_args(argv)
    a.out.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ, NUMBA_NUM_THREADS=os.environ.get("NUMBA_NUM_THREADS", "2"))
    flight = a.flight
    if flight is None:
        sim = a.out / "sim"
        if not (sim / "flight_000").is_dir():
            subprocess.run([*THROWCLI, "simulate", str(sim), "--flights", "1", "--max-frames", "3", "--db-size", "0", "--seed", "5"],
                           check=True, stdout=subprocess.DEVNULL, env=env)
        flight = sim / "flight_000"
    # one untimed run fills the JIT cache if it is cold
    subprocess.run([*THROWCLI, "detect", str(flight), "--out", str(a.out / "det")], stdout=subprocess.DEVNULL,
                   stderr=subprocess.DEVNULL, env=env)
    rows = []
    rows.append(("python -c pass", statistics.median(_wall([sys.executable, "-c", "pass"], a.runs, env))))
    rows.append(("throwcli --version", statistics.median(_wall([*THROWCLI, "--version"], a.runs, env))))
    phases = []
    for _ in range(a.runs):
        r = subprocess.run([sys.executable, "-c", PHASES, str(flight), str(a.out / "phase_tracks.csv")],
                           capture_output=True, text=True, env=env, check=True)
        phases.append(json.loads(r.stdout.strip().splitlines()[-1]))
    n_frames = phases[0].pop("frames")
    jitted = phases[0].pop("jitted")
    for p in phases[1:]:
        p.pop("frames")
        p.pop("jitted")
    for key in phases[0]:
        rows.append((f"phase: {key}", statistics.median(p[key] for p in phases)))
    rows.append((f"throwcli detect ({n_frames} frames)",
                 statistics.median(_wall([*THROWCLI, "detect", str(flight), "--out", str(a.out / "det")], a.runs, env))))
    imports = import_times()

    import csv

    with open(a.out / "startup.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["what", "seconds"])
        for what, s in rows:
            w.writerow([what, f"{s:.4f}"])
        for name, s in imports:
            w.writerow([f"import {name} (cumulative)", f"{s:.4f}"])
        w.writerow(["module-level jitted functions dispatched", jitted])
    md = ["| what | seconds (median of %d) |" % a.runs, "|---|---:|"]
    md += [f"| {what} | {s:.3f} |" for what, s in rows]
    md += ["", f"Module-level jitted functions the call dispatched (each loaded from the cache): {jitted}."]
    md += ["", "| module imported by `throwcli.cli.app` | cumulative s |", "|---|---:|"]
    md += [f"| `{name}` | {s:.3f} |" for name, s in imports]
    (a.out / "startup.md").write_text("\n".join(md) + "\n")
    print("\n".join(md))
    print(f"\nwrote {a.out / 'startup.csv'} and {a.out / 'startup.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
