"""Where the seconds of one throwcli call go: interpreter, imports, Numba cache loading, the frames.

    .venv/bin/python scripts/startup.py [--runs 5] [--out /tmp/startup] [--flight FLIGHT]

Measures, each in fresh processes (the JIT cache on disk warm, the process cold), the median
over ``--runs`` runs:

* ``python -c pass`` (the interpreter and site, incl. every .pth file) and ``throwcli --version``;
* the phases of a warm ``throwcli detect`` on a 3-frame flight, timed inside one fresh
  process that starts as the command does (the command's import hook, which pauses Python's
  garbage collector while modules load, :mod:`throwcli.cli.app`): the CLI layer (Typer,
  rich), numpy and pandas, Numba, the detection modules, Numba's runtime (what loading a
  cached kernel needs; throwcli loads its kernels without Numba's typing and lowering
  registries, :mod:`throwcli`), ``load_flight`` (its lens check is the first kernel call),
  the first ``detect_flight`` (each kernel loaded from the cache and dispatched for the first
  time) and a second one on the same flight (the frames alone), writing tracks.csv; the
  garbage collector's share of the process, and how many jitted functions the call loaded
  (each one a cache index and object code to read and link);
* the wall time of ``throwcli detect`` on that flight;
* ``python -X importtime`` of that command: the modules that take longest (cumulative).

"Warm" is the state after a first call: the JIT cache and Python's bytecode cache written.
An environment with ``PYTHONDONTWRITEBYTECODE`` set (some sandboxes and CI images set it)
would have every call compile throwcli's modules from source, which no installed copy does
(``pip install`` writes the bytecode); the measured processes then get a bytecode cache of
their own under ``--out`` (``PYTHONPYCACHEPREFIX``), written by the untimed first run.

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

#: Timed inside one fresh process: each phase of a detect call on FLIGHT (printed as JSON), the
#: process started as the ``throwcli`` command starts (its import hook installed first).
PHASES = r"""
import gc, json, sys, time
gc_s = [0.0, 0.0]
def _gc(phase, info):
    if phase == "start":
        gc_s[1] = time.perf_counter()
    else:
        gc_s[0] += time.perf_counter() - gc_s[1]
gc.callbacks.append(_gc)
t = {}
t0 = time.perf_counter()
start = t0
gc.disable()  # as the command's import hook does while throwcli.cli.app loads
import throwcli.cli.app as app
gc.freeze()
gc.enable()
if hasattr(app, "pause_collection_while_importing"):  # (not in an older throwcli, measured for comparison)
    app.pause_collection_while_importing()
else:
    gc.unfreeze()
from throwcli.cli.detect import detect_cmd
t["import the CLI (Typer, rich, the commands)"] = time.perf_counter() - t0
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
from numba.core.runtime import rtsys
rtsys.initialize(cpu_target.target_context)
t["Numba CPU target and runtime (NRT)"] = time.perf_counter() - t0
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
t["garbage collection (all of the above)"] = gc_s[0]
t["sum of the phases"] = time.perf_counter() - start
t["frames"] = len(fl.frames)
t["registries"] = len(cpu_target.typing_context._registries) + len(cpu_target.target_context._registries)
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


def import_times(cmd: list[str], env, top: int = 14) -> list[tuple[str, float]]:
    """The ``top`` modules with the largest cumulative import time when ``cmd`` runs with ``-X importtime`` (s)."""
    r = subprocess.run([sys.executable, "-X", "importtime", *cmd], capture_output=True, text=True, env=env)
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


def warm_environment(out: Path) -> tuple[dict, str]:
    """The measured processes' environment, and a line saying how their bytecode is cached (see the docstring)."""
    env = dict(os.environ, NUMBA_NUM_THREADS=os.environ.get("NUMBA_NUM_THREADS", "2"))
    if env.pop("PYTHONDONTWRITEBYTECODE", None):
        env["PYTHONPYCACHEPREFIX"] = str(out / "pycache")
        return env, (f"PYTHONDONTWRITEBYTECODE was set: the measured processes cache their bytecode under {out / 'pycache'} "
                     "(as an installed copy has it), written by the untimed first run")
    return env, "bytecode cached where Python keeps it (__pycache__), written by the untimed first run if missing"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--out", type=Path, default=Path(tempfile.gettempdir()) / "throwcli_startup")
    ap.add_argument("--flight", type=Path, default=None, help="A short flight (default: a simulated 3-frame one).")
    a = ap.parse_args(argv)
    a.out.mkdir(parents=True, exist_ok=True)
    env, bytecode = warm_environment(a.out)
    flight = a.flight
    if flight is None:
        sim = a.out / "sim"
        if not (sim / "flight_000").is_dir():
            subprocess.run([*THROWCLI, "simulate", str(sim), "--flights", "1", "--max-frames", "3", "--db-size", "0", "--seed", "5"],
                           check=True, stdout=subprocess.DEVNULL, env=env)
        flight = sim / "flight_000"
    detect = ["detect", str(flight), "--out", str(a.out / "det")]
    # one untimed run fills the JIT cache if it is cold, and the bytecode cache
    subprocess.run([*THROWCLI, *detect], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    subprocess.run([*THROWCLI, "--version"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    load0 = os.getloadavg()[0]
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
    registries = phases[0].pop("registries")
    for p in phases[1:]:
        for k in ("frames", "jitted", "registries"):
            p.pop(k)
    for key in phases[0]:
        rows.append((f"phase: {key}", statistics.median(p[key] for p in phases)))
    rows.append((f"throwcli detect ({n_frames} frames)", statistics.median(_wall([*THROWCLI, *detect], a.runs, env))))
    imports = import_times(["-m", "throwcli", *detect], env)
    load1 = os.getloadavg()[0]

    import csv

    with open(a.out / "startup.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["what", "seconds"])
        for what, s in rows:
            w.writerow([what, f"{s:.4f}"])
        for name, s in imports:
            w.writerow([f"import {name} (cumulative)", f"{s:.4f}"])
        w.writerow(["module-level jitted functions dispatched", jitted])
        w.writerow(["numba registries initialised", registries])
    md = ["| what | seconds (median of %d) |" % a.runs, "|---|---:|"]
    md += [f"| {what} | {s:.3f} |" for what, s in rows]
    md += ["", f"Module-level jitted functions the call dispatched (each loaded from the cache): {jitted}; "
               f"Numba typing/lowering registries initialised: {registries}. {bytecode[0].upper() + bytecode[1:]}. "
               f"{os.cpu_count()} cores, load average {load0:.1f} before and {load1:.1f} after."]
    md += ["", "| module imported by `throwcli detect` | cumulative s |", "|---|---:|"]
    md += [f"| `{name}` | {s:.3f} |" for name, s in imports]
    (a.out / "startup.md").write_text("\n".join(md) + "\n")
    print("\n".join(md))
    print(f"\nwrote {a.out / 'startup.csv'} and {a.out / 'startup.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
