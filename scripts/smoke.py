"""CI's smoke check: run every command of the CLI on every bundled flight.

Each command runs as a user would run it (``python -m throwcli ...``) into a temporary
folder; the script stops at the first command that does not exit 0 and prints its output.
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pandas as pd

REPO = Path(__file__).resolve().parents[1]
DB = REPO / "reference_db" / "reference_db.csv"


def run(*args: str | Path) -> None:
    cmd = [sys.executable, "-m", "throwcli", *map(str, args)]
    t0 = time.perf_counter()
    p = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO)
    dt = time.perf_counter() - t0
    print(f"[{dt:6.1f} s] throwcli {' '.join(map(str, args))} -> exit {p.returncode}", flush=True)
    if p.returncode != 0:
        print(p.stdout)
        print(p.stderr, file=sys.stderr)
        raise SystemExit(f"smoke: 'throwcli {args[0]}' failed with exit {p.returncode}")


def main() -> None:
    flights = sorted(p for p in (REPO / "flights").iterdir() if (p / "flight.toml").is_file())
    if not flights:
        raise SystemExit("smoke: no bundled flights under flights/")
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        run("--version")
        for fl in flights:
            out = tmp / fl.name
            run("detect", fl, "--out", out, "--plots")
            tracks = pd.read_csv(out / "tracks.csv")
            ok = tracks[tracks.status == "ok"]
            print(f"         {fl.name}: {len(ok)}/{len(tracks)} frames ok")
            run("detect", fl, "--out", out / "hough", "--detector", "hough")
            px = out / "pixels.csv"
            ok[["left_u", "left_v", "right_u", "right_v"]].to_csv(px, index=False)
            run("triangulate", fl / "calibration.yaml", px, "--out", out / "points.csv")
            run("predict", out / "tracks.csv", "--db", DB, "--out", out / "predict", "--plots")
            run("bench", fl, "--repeat", "2", "--out", out / "bench")
        run("evaluate", "--db", DB, "--out", tmp / "evaluate", "--max-queries", "10")
        run("report", "--bench-dir", tmp / flights[0].name / "bench", "--out", tmp / "results.md")
        run("simulate", tmp / "sim", "--flights", "1", "--seed", "7", "--db-size", "5")
        run("detect", tmp / "sim" / "flight_000", "--out", tmp / "sim_out")
    print("smoke: all commands ran on every bundled flight")


if __name__ == "__main__":
    main()
