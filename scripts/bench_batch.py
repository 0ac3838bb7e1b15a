"""Throughput of ``throwcli batch`` against the two ways of doing without it, in one run.

    .venv/bin/python scripts/bench_batch.py [--flights 12] [--frames 30] [--distinct D] [--jobs 2] [--dask]
                                            [--only batch,serial,shell,dask,resume]
                                            [--out /tmp/throwcli_bench_batch] [--docs docs/results.md]

On ``--flights`` simulated flights (``throwcli simulate --seed 21 --max-frames F``; the
bundled reference database) it times, one after another on the same machine:

* ``batch``: ``throwcli batch FLIGHTS --jobs J``, the console script as a user types it
  (wall clock of the whole command: interpreter, imports, workers, warm-up check, writing);
* ``serial``: one Python process looping over the flights with the library calls
  ``detect`` and ``predict`` make (``load_flight``, ``detect_flight``, the tracks writer,
  ``load_observation``, ``predict_progressive``, the prediction writers; the database loaded
  once), with one Numba thread (wall clock of the process, interpreter and imports included,
  as for ``batch``);
* ``shell``: a loop of ``throwcli detect`` and ``throwcli predict`` processes per flight, as
  a shell script would run them;
* ``dask`` (``--dask``, needs ``throwcli[dask]``): ``throwcli batch --dask --jobs J`` on an
  embedded LocalCluster;
* ``resume``: ``throwcli batch`` interrupted with SIGTERM after a few flights, then rerun with
  ``--resume``: how many flights the rerun recomputed and skipped (none finished may be
  recomputed, none may be missing).

Each of ``batch``, ``serial`` and ``dask`` is also split into a **steady state** and a
**start-up**, from the moments its flights end (``run.json``'s ``ended``; the serial loop
prints them): the steady-state throughput is ``(N - J) / (end of the last flight - end of the
J-th)``, J the number of workers (1 for the serial loop), i.e. the rate once the first
flight of every worker is done; the start-up is what the wall clock holds beyond that rate
(``wall - N / steady``): interpreter, imports, worker start, Numba loading its cache, the
database, the last summary. ``--distinct D`` simulates only D flights and makes the
``--flights`` N folders from them by hard links (the same bytes under other names), so a
run of 200 flights costs no more simulation and disk than D.

The outputs of ``batch`` and ``shell`` are compared byte for byte. Writes ``bench_batch.csv``
and ``bench_batch.md`` into ``--out``; with ``--docs PAGE`` the table replaces the page's
``[batch]`` section (``docs/results.md``). Ratios are throughputs against ``serial`` and
``shell`` measured in this run: on a shared machine absolute times drift, ratios less.
"""

from __future__ import annotations

import argparse
import csv
import datetime
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))
#: The command as a user runs it: the console script beside this interpreter (``-m`` without one).
_SCRIPT = Path(sys.executable).with_name("throwcli")
THROWCLI = [str(_SCRIPT)] if _SCRIPT.is_file() else [sys.executable, "-m", "throwcli"]
DB = REPO / "reference_db" / "reference_db.csv"
OUTPUTS = ("tracks.csv", "predictions.csv", "matches.csv", "intercept.csv", "prediction_errors.csv")

#: The serial baseline: every flight's detect + predict in one process, one Numba thread.
SERIAL = r"""
import json, sys, time
from pathlib import Path
import numba
numba.set_num_threads(1)
from throwcli.detect.flight import detect_flight
from throwcli.io.atomic import write_csv
from throwcli.io.database import load_database
from throwcli.io.flight import load_flight
from throwcli.io.tracks import load_observation, load_truth
from throwcli.predict.progressive import predict_progressive
from throwcli.predict.tables import prediction_errors, result_tables
from throwcli.config import PredictParams
out, db_path, method, flights = Path(sys.argv[1]), sys.argv[2], sys.argv[3], sys.argv[4:]
dbs = {}
t0 = time.perf_counter()
ends = []
for f in flights:
    fl = load_flight(f)
    d = out / fl.name
    d.mkdir(parents=True, exist_ok=True)
    r = detect_flight(fl)
    write_csv(r.tracks, d / "tracks.csv")
    obs = load_observation(d / "tracks.csv", fl.fps)
    if obs.fps not in dbs:
        dbs[obs.fps] = load_database(db_path, fps=obs.fps)
    s = fl.settings
    p = PredictParams(method=method, catch_centre=s.catch_centre or PredictParams().catch_centre,
                      catch_radius=s.catch_radius or PredictParams().catch_radius).validate()
    res = predict_progressive(obs, dbs[obs.fps], p)
    a, b, c = result_tables(res)
    write_csv(a, d / "predictions.csv"); write_csv(b, d / "matches.csv"); write_csv(c, d / "intercept.csv")
    if (Path(f) / "truth.csv").is_file():
        write_csv(prediction_errors(res, load_truth(Path(f) / "truth.csv")), d / "prediction_errors.csv")
    ends.append(time.time())
print(json.dumps(ends))
print(time.perf_counter() - t0)
"""


def _run(cmd, **kw) -> float:
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, **kw)
    return time.perf_counter() - t0


def _rows(summary: Path) -> list[dict]:
    with open(summary, newline="") as fh:
        return list(csv.DictReader(fh))


def _frames(flights: list[Path]) -> int:
    return sum(len(list((f / "left").glob("*.bmp"))) for f in flights)


def _ends(out: Path, names) -> list[float]:
    """The moments (epoch s) the flights of a batch output ended, from their run.json."""
    ends = []
    for n in names:
        try:
            rec = json.loads((out / n / "run.json").read_text())
            ends.append(datetime.datetime.fromisoformat(rec["ended"]).timestamp())
        except (OSError, KeyError, ValueError):
            pass
    return sorted(ends)


def split(wall: float, ends: list[float], workers: int) -> tuple[float | None, float | None]:
    """(steady-state flights/s, start-up s) of a run of ``wall`` seconds whose flights ended at ``ends`` (see the docstring)."""
    j = max(1, int(workers))
    if len(ends) <= j or ends[-1] <= ends[j - 1]:
        return None, None
    rate = (len(ends) - j) / (ends[-1] - ends[j - 1])
    return rate, wall - len(ends) / rate


def _copies(sim: Path, n: int, out: Path) -> list[Path]:
    """``n`` flight folders made of the flights in ``sim`` taken in turn, by hard links."""
    base = sorted(p for p in sim.iterdir() if (p / "flight.toml").is_file())
    if not (out / f"flight_{n - 1:04d}" / "flight.toml").is_file():
        shutil.rmtree(out, ignore_errors=True)
        for i in range(n):
            src, dst = base[i % len(base)], out / f"flight_{i:04d}"
            for f in src.rglob("*"):
                t = dst / f.relative_to(src)
                if f.is_dir():
                    t.mkdir(parents=True, exist_ok=True)
                else:
                    t.parent.mkdir(parents=True, exist_ok=True)
                    os.link(f, t)
    return sorted(p for p in out.iterdir() if (p / "flight.toml").is_file())


#: Columns holding a measured wall time, left out of the comparison: none by default
#: (intercept.csv's t_estimate uses the prediction's time budget, not the measured time).
TIMED: set[str] = set()


def _stable(path: Path) -> bytes:
    data = path.read_bytes()
    header = data.split(b"\n", 1)[0].decode().split(",")
    keep = [i for i, c in enumerate(header) if c not in TIMED]
    if len(keep) == len(header):
        return data
    return b"\n".join(b",".join(line.split(b",")[i] for i in keep) for line in data.rstrip(b"\n").split(b"\n"))


def _same(a: Path, b: Path, names) -> bool:
    for n in names:
        for f in OUTPUTS:
            pa, pb = a / n / f, b / n / f
            if pa.exists() != pb.exists() or (pa.exists() and _stable(pa) != _stable(pb)):
                return False
    return True


def resume_check(flights_dir: Path, out: Path, jobs: int, env, after: int, extra=()) -> dict:
    """Interrupt a batch (SIGTERM) once ``after`` flights are in place; rerun with --resume."""
    shutil.rmtree(out, ignore_errors=True)
    p = subprocess.Popen([*THROWCLI, "batch", str(flights_dir), "--jobs", str(jobs), "--out", str(out), "--db", str(DB), *extra],
                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    summary = out / "batch_summary.csv"
    done = 0
    while p.poll() is None:
        time.sleep(0.2)
        if summary.exists():
            try:
                done = sum(r["status"] != "pending" for r in _rows(summary))
            except (OSError, csv.Error, KeyError):
                continue
            if done >= after:
                p.send_signal(signal.SIGTERM)  # SIGINT may be ignored: a background job inherits that
                break
    rc = p.wait()
    before = {r["flight"]: r["status"] for r in _rows(summary)}
    finished = {n for n, s in before.items() if s != "pending"}
    complete = {n for n in finished if (out / n / "run.json").is_file()}
    stamps = {n: (out / n / "run.json").stat().st_mtime_ns for n in complete}
    subprocess.run([*THROWCLI, "batch", str(flights_dir), "--jobs", str(jobs), "--out", str(out), "--db", str(DB), "--resume", *extra],
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    after_rows = {r["flight"]: r for r in _rows(summary)}
    recomputed_finished = sum((out / n / "run.json").stat().st_mtime_ns != stamps[n] for n in complete)
    return {"interrupt_rc": rc, "finished_before": len(finished), "complete_before": len(complete),
            "skipped": sum(r["resumed"] == "1" for r in after_rows.values()),
            "recomputed_finished": recomputed_finished,
            "missing": sum(r["status"] == "pending" for r in after_rows.values())}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--flights", type=int, default=12)
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--distinct", type=int, default=None, help="Simulate this many flights; the --flights folders are hard-linked copies.")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--dask", action="store_true", help="Also time --dask (embedded LocalCluster).")
    ap.add_argument("--repeat", type=int, default=1, help="Time batch and serial this many times, alternating; medians are reported.")
    ap.add_argument("--only", default=None, help="Comma-separated subset of batch,serial,shell,dask,resume to run.")
    ap.add_argument("--method", default=None, help="Predictor (predict --method; default: predict's default).")
    ap.add_argument("--no-shell", action="store_true", help="Skip the (slow) shell loop.")
    ap.add_argument("--out", type=Path, default=Path("/tmp/throwcli_bench_batch"))
    ap.add_argument("--docs", type=Path, default=None, help="Markdown page whose [batch] section (or --section) gets the table.")
    ap.add_argument("--section", default="batch", help="Name of the generated section in --docs (a second run, e.g. 200 flights, keeps its own).")
    a = ap.parse_args(argv)
    runs = {"batch", "serial", "shell", "resume"} | ({"dask"} if a.dask else set())
    if a.no_shell:
        runs.discard("shell")
    if a.only:
        runs = {r.strip() for r in a.only.split(",") if r.strip()}
    a.out.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ)
    env.pop("NUMBA_NUM_THREADS", None)  # the commands as a user runs them
    distinct = min(a.distinct or a.flights, a.flights)
    sim = a.out / f"sim_{distinct}x{a.frames}"
    if not (sim / f"flight_{distinct - 1:03d}").is_dir():
        shutil.rmtree(sim, ignore_errors=True)
        subprocess.run([*THROWCLI, "simulate", str(sim), "--flights", str(distinct), "--max-frames", str(a.frames),
                        "--db-size", "0", "--seed", "21"], check=True, stdout=subprocess.DEVNULL, env=env)
    if distinct < a.flights:
        sim = a.out / f"copies_{a.flights}_of_{distinct}x{a.frames}"
        flights = _copies(a.out / f"sim_{distinct}x{a.frames}", a.flights, sim)
    else:
        flights = sorted(p for p in sim.iterdir() if (p / "flight.toml").is_file())
    names = [f.name for f in flights]
    frames = _frames(flights)
    from throwcli import config

    method = a.method or config.PREDICT_METHOD
    mopt = ["--method", method]
    # untimed: fills the JIT cache if it is cold, and leaves the batches' warm-up marker
    _run([*THROWCLI, "batch", str(flights[0]), str(flights[1]), "--jobs", "2", "--out", str(a.out / "warm"), "--db", str(DB), *mopt], env=env)

    load0 = os.getloadavg()
    reps: list[dict] = []
    results = []  # (key, what, wall, loop, steady flights/s, start-up s)
    pairs = []  # per repetition: (batch wall, serial wall, batch steady, serial steady)
    for rep in range(max(1, a.repeat) if {"batch", "serial"} <= runs else 1):
        for d in ("batch", "serial", "shell", "dask"):
            shutil.rmtree(a.out / d, ignore_errors=True)
        got = {}
        # alternate which goes first: a machine whose load drifts favours neither
        for k in (("batch", "serial") if rep % 2 == 0 else ("serial", "batch")):
            if k not in runs:
                continue
            if k == "batch":
                wall = _run([*THROWCLI, "batch", str(sim), "--jobs", str(a.jobs), "--out", str(a.out / "batch"), "--db", str(DB), *mopt], env=env)
                got[k] = (k, f"throwcli batch --jobs {a.jobs}", wall, None, *split(wall, _ends(a.out / "batch", names), a.jobs))
            else:
                t0 = time.perf_counter()
                r = subprocess.run([sys.executable, "-c", SERIAL, str(a.out / "serial"), str(DB), method, *map(str, flights)],
                                   check=True, capture_output=True, text=True, env=dict(env, NUMBA_NUM_THREADS="1"))
                wall = time.perf_counter() - t0
                lines = r.stdout.strip().splitlines()
                got[k] = (k, "one process, detect + predict per flight, 1 Numba thread", wall, float(lines[-1]),
                          *split(wall, json.loads(lines[-2]), 1))
        if len(got) == 2:
            pairs.append((got["batch"][2], got["serial"][2], got["batch"][4], got["serial"][4]))
            print(f"repetition {rep + 1}: batch {got['batch'][2]:.2f} s, serial {got['serial'][2]:.2f} s: "
                  f"{got['serial'][2] / got['batch'][2]:.2f}x", file=sys.stderr)
        reps.append(got)
    both = [g for g in reps if len(g) == 2]
    # the repetition with the median ratio stands for both methods (their rows come from one repetition)
    shown = sorted(both, key=lambda g: g["serial"][2] / g["batch"][2])[len(both) // 2] if both else (reps[0] if reps else {})
    results += [shown[k] for k in ("batch", "serial") if k in shown]
    same = None
    if "shell" in runs:
        t0 = time.perf_counter()
        for f in flights:
            d = a.out / "shell" / f.name
            _run([*THROWCLI, "detect", str(f), "--out", str(d)], env=env)
            _run([*THROWCLI, "predict", str(d / "tracks.csv"), "--db", str(DB), "--out", str(d), "--truth", str(f / "truth.csv"),
                  "--fps", "110", *mopt], env=env)
        results.append(("shell", "shell loop: throwcli detect + throwcli predict per flight", time.perf_counter() - t0, None, None, None))
        if "batch" in runs:
            same = _same(a.out / "batch", a.out / "shell", names)
    if "dask" in runs:
        wall = _run([*THROWCLI, "batch", str(sim), "--dask", "--jobs", str(a.jobs), "--out", str(a.out / "dask"), "--db", str(DB), *mopt], env=env)
        results.append(("dask", f"throwcli batch --dask --jobs {a.jobs} (LocalCluster)", wall, None,
                        *split(wall, _ends(a.out / "dask", names), a.jobs)))
    res = resume_check(sim, a.out / "resume", a.jobs, env, after=max(2, a.flights // 3), extra=mopt) if "resume" in runs else None
    load1 = os.getloadavg()

    by = {k: w for k, _, w, *_ in results}
    steady = {k: st for k, _, _, _, st, _ in results if st}
    ref = "serial" if "serial" in by else None
    with open(a.out / "bench_batch.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["method", "what", "flights", "frames", "wall_s", "loop_s", "flights_per_s", "frames_per_s",
                    "speedup_vs_serial", "speedup_vs_shell", "steady_flights_per_s", "startup_s", "steady_speedup_vs_serial"])
        for k, what, wall, loop, st, su in results:
            w.writerow([k, what, a.flights, frames, f"{wall:.3f}", "" if loop is None else f"{loop:.3f}",
                        f"{a.flights / wall:.3f}", f"{frames / wall:.1f}", f"{by[ref] / wall:.2f}" if ref else "",
                        f"{by['shell'] / wall:.2f}" if "shell" in by else "", "" if st is None else f"{st:.3f}",
                        "" if su is None else f"{su:.2f}", f"{st / steady[ref]:.2f}" if st and ref in steady else ""])
    md = [f"{a.flights} simulated flights of {a.frames} frames ({frames} stereo frames; `throwcli simulate --seed 21`"
          + (f", {distinct} distinct flights, each hard-linked under {a.flights // distinct}+ names" if distinct < a.flights else "")
          + f"), the bundled database, predictor `{method}`, {os.cpu_count()} cores, load average {load0[0]:.1f} before and {load1[0]:.1f} after.",
          "", "| method | wall s | flights/s | frames/s | × serial | × shell | steady flights/s | start-up s | steady × serial |",
          "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for k, what, wall, loop, st, su in results:
        extra = f" (loop alone {loop:.2f} s)" if loop is not None else ""
        md.append(f"| {what}{extra} | {wall:.2f} | {a.flights / wall:.2f} | {frames / wall:.1f} | "
                  + (f"{by[ref] / wall:.2f}" if ref else "") + " | "
                  + (f"{by['shell'] / wall:.2f}" if "shell" in by else "") + " | "
                  + ("" if st is None else f"{st:.2f}") + " | " + ("" if su is None else f"{su:.2f}") + " | "
                  + (f"{st / steady[ref]:.2f}" if st and ref in steady else "") + " |")
    md.append("")
    if len(pairs) > 1:
        import statistics

        md.append(f"`batch` against `serial` over {len(pairs)} alternating repetitions: per-repetition ratios "
                  + ", ".join(f"{s_ / b:.2f}" for b, s_, _, _ in pairs)
                  + f" (median {statistics.median(s_ / b for b, s_, _, _ in pairs):.2f}); the table shows the repetition with the median ratio.")
    md.append("Wall: from the command's launch to its exit (the serial loop: its process, imports included). Steady: "
              "flights per second once every worker's first flight is done, from the flights' end times; start-up: "
              "the wall time beyond that rate (imports, workers, Numba's cache, the database).")
    if "batch" in steady and "dask" in steady:
        q = steady["dask"] / steady["batch"]
        md.append(f"`--dask` against `--jobs` in steady state: {q:.2f}× the throughput "
                  f"({abs(1 - q) * 100:.0f} % {'slower' if q < 1 else 'faster'}; start-up apart, in the table).")
    if same is not None:
        md.append(f"Outputs of `batch` and the shell loop byte-identical: {'yes' if same else 'NO'}.")
    if res is not None:
        md.append(f"Resume after SIGTERM: {res['finished_before']} flights finished before the interruption "
                  f"({res['complete_before']} complete folders), the rerun with `--resume` skipped {res['skipped']}, "
                  f"recomputed {res['recomputed_finished']} of the finished ones, left {res['missing']} missing "
                  f"(interrupted run's exit code {res['interrupt_rc']}).")
    text = "\n".join(md) + "\n"
    (a.out / "bench_batch.md").write_text(text)
    print(text)
    if a.docs is not None:
        import re

        from throwcli.bench.report import section_markers, splice_section

        cmd = (f"python scripts/bench_batch.py --flights {a.flights} --frames {a.frames} --jobs {a.jobs}" + (" --dask" if a.dask else "")
               + (f" --distinct {distinct}" if distinct < a.flights else "") + (f" --only {a.only}" if a.only else "")
               + (" --no-shell" if a.no_shell else "") + (f" --repeat {a.repeat}" if a.repeat > 1 else "") + (f" --method {a.method}" if a.method else "")
               + (f" --section {a.section}" if a.section != "batch" else "") + f" --docs {a.docs}")
        body = ("Generated by `" + cmd + "`; do not edit by hand. `throwcli batch` against a serial in-process loop and a "
                "shell loop of CLI calls, measured one after another in the same run (see docs/batch.md).\n\n" + text)
        page = a.docs.read_text()
        place = re.compile(r"^<!-- place of the \[batch\] section.*-->$", re.M)
        if a.section == "batch" and "generated [batch]" not in page and place.search(page):
            begin, end = section_markers("batch", cmd)
            page = place.sub(lambda _m: f"{begin}\n{body.rstrip()}\n{end}", page, count=1)
        else:
            page = splice_section(page, a.section, cmd, body)
        a.docs.write_text(page)
        print(f"updated {a.docs}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
