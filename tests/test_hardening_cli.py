"""The CLI shell under stress (issue 14): interrupts, output folders, locks, usage lines, option limits.

Signals are sent to real child processes (``python -m throwcli`` or a small script that
uses the same handlers); everything else runs in-process through the Typer app.
"""

from __future__ import annotations

import errno
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from throwcli import config
from throwcli.cli.app import app
from throwcli.io import atomic

sys.path.insert(0, str(Path(__file__).parent))
from conftest import make_rig, write_tiny_flight  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
runner = CliRunner()


def run(*args):
    return runner.invoke(app, [str(a) for a in args])


def error_lines(result) -> list[str]:
    return [ln for ln in result.stderr.splitlines() if ln.strip()]


def leftovers(folder: Path) -> list[Path]:
    """Temporaries, staging folders and locks anywhere under ``folder``."""
    return [p for p in Path(folder).rglob("*") if atomic.TMP_MARK in p.name or p.name.endswith(atomic.LOCK_NAME)]


def dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def pixels_csv(tmp_path: Path) -> tuple[Path, Path]:
    """A calibration and a pixel-pair CSV: the fastest command that writes a file (triangulate)."""
    from throwcli.io.calibration import save_calibration

    calib = tmp_path / "calibration.yaml"
    save_calibration(calib, make_rig())
    px = tmp_path / "px.csv"
    px.write_text("left_u,left_v,right_u,right_v\n1000,400,1050,400\n")
    return calib, px


def child_env() -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    env.setdefault("NUMBA_NUM_THREADS", "2")
    return env


# --- 1. interrupts ------------------------------------------------------------------------

_SCRIPT = textwrap.dedent("""
    import os, signal, sys, time
    from pathlib import Path
    import typer
    from throwcli.cli.base import guarded, install_signal_handlers
    from throwcli.io.atomic import atomic_path

    out, when, sig = Path(sys.argv[1]), sys.argv[2], getattr(signal, sys.argv[3])
    install_signal_handlers()

    @guarded
    def work():
        with atomic_path(out / "figure.png", keep_suffix=False) as tmp:
            tmp.write_bytes(b"")  # a 0-byte temporary, as savefig leaves it when cut short
            if when == "writing":
                os.kill(os.getpid(), sig)
                if len(sys.argv) > 4:  # a second signal while the first one unwinds
                    os.kill(os.getpid(), sig)
                time.sleep(10)
            tmp.write_bytes(b"png")
        print("done", flush=True)

    try:
        work()
    except typer.Exit as exc:
        sys.exit(exc.exit_code)
    if when == "shutdown":  # the outputs are written; a late signal still says so
        os.kill(os.getpid(), sig)
        time.sleep(10)
    sys.exit(0)
""")


@pytest.mark.parametrize("sig,code", [("SIGINT", 130), ("SIGTERM", 143)])
@pytest.mark.parametrize("when", ["writing", "shutdown"])
def test_signal_gives_one_line_and_its_exit_code(tmp_path, sig, code, when):
    out = tmp_path / "out"
    out.mkdir()
    r = subprocess.run([sys.executable, "-c", _SCRIPT, str(out), when, sig], capture_output=True, text=True,
                       timeout=60, env=child_env())
    assert r.returncode == code, r.stderr
    assert r.stderr.splitlines() == ["error: interrupted"], r.stderr
    assert "Traceback" not in r.stderr
    assert leftovers(out) == []
    # interrupted while writing: no output at all; after writing: the complete output
    assert [p.name for p in out.iterdir()] == ([] if when == "writing" else ["figure.png"])


def test_repeated_signal_still_one_line(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    r = subprocess.run([sys.executable, "-c", _SCRIPT, str(out), "writing", "SIGINT", "twice"], capture_output=True,
                       text=True, timeout=60, env=child_env())
    assert r.returncode == 130 and r.stderr.splitlines() == ["error: interrupted"], r.stderr
    assert list(out.iterdir()) == []


@pytest.mark.parametrize("sig,code", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_interrupted_bench_keeps_the_previous_set(tmp_path, sig, code):
    flight = write_tiny_flight(tmp_path / "tiny", n_frames=2)
    out = tmp_path / "bench"
    out.mkdir()
    (out / "machine.json").write_text('{"old": true}\n')
    (out / "timings.csv").write_text("old\n")
    p = subprocess.Popen([sys.executable, "-m", "throwcli", "bench", str(flight), "--repeat", "100000", "--no-predict",
                          "--out", str(out)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=child_env(),
                         cwd=tmp_path)
    # wait until it holds its lock (the work has begun), then a little longer
    deadline = time.time() + 60
    while not (out / atomic.LOCK_NAME).exists() and time.time() < deadline and p.poll() is None:
        time.sleep(0.05)
    time.sleep(1.0)
    p.send_signal(sig)
    _, err = p.communicate(timeout=60)
    assert p.returncode == code, err
    assert err.splitlines() == ["error: interrupted"], err
    assert sorted(x.name for x in out.iterdir()) == ["machine.json", "timings.csv"]
    assert json.loads((out / "machine.json").read_text()) == {"old": True}
    assert (out / "timings.csv").read_text() == "old\n"


_COMMIT = textwrap.dedent("""
    import os, signal, sys
    from pathlib import Path
    import typer
    from throwcli.cli.base import guarded, install_signal_handlers
    from throwcli.io.atomic import staged_folder, write_text

    out = Path(sys.argv[1])
    install_signal_handlers()

    def owned(name):  # called while the set moves into place: the signal arrives mid-move
        os.kill(os.getpid(), signal.SIGTERM)
        return name.endswith(".csv")

    @guarded
    def work():
        with staged_folder(out, "machine.json", owned=owned) as stage:
            for name in ("a.csv", "b.csv", "machine.json"):
                write_text("new\\n", stage / name)

    try:
        work()
    except typer.Exit as exc:
        sys.exit(exc.exit_code)
""")


def test_signal_while_the_set_moves_in_waits_for_the_whole_set(tmp_path):
    out = tmp_path / "out"
    out.mkdir()
    for name in ("a.csv", "old.csv", "machine.json"):
        (out / name).write_text("old\n")
    r = subprocess.run([sys.executable, "-c", _COMMIT, str(out)], capture_output=True, text=True, timeout=60, env=child_env())
    assert r.returncode == 143 and r.stderr.splitlines() == ["error: interrupted"], r.stderr
    assert {p.name: p.read_text() for p in out.iterdir()} == {"a.csv": "new\n", "b.csv": "new\n", "machine.json": "new\n"}


def test_killed_writers_leftovers_are_removed_by_the_next_write(tmp_path):
    calib, px = pixels_csv(tmp_path)
    out = tmp_path / "out"
    out.mkdir()
    dead = dead_pid()
    stale_file = out / f".frames_total.png{atomic.TMP_MARK}{dead}-0a1b2c3d"
    stale_file.write_bytes(b"")
    stale_dir = out / f".set{atomic.TMP_MARK}{dead}-0a1b2c3d"
    stale_dir.mkdir()
    (stale_dir / "timings.csv").write_text("half\n")
    live = out / f".points.csv{atomic.TMP_MARK}{os.getpid()}-0a1b2c3d"  # a live writer's: kept
    live.write_bytes(b"")
    assert not stale_file.name.endswith(".png")  # no glob for figures takes it for one
    r = run("triangulate", calib, px, "--out", out / "points.csv")
    assert r.exit_code == 0, r.output
    assert sorted(p.name for p in out.iterdir()) == sorted(["points.csv", live.name])


def test_temporaries_carry_the_mark_and_no_output_suffix(tmp_path):
    seen = []
    with atomic.atomic_path(tmp_path / "a.png", keep_suffix=False) as tmp:
        seen.append(tmp.name)
        tmp.write_bytes(b"x")
    with atomic.atomic_path(tmp_path / "b.bmp") as tmp:  # OpenCV picks the format from the suffix
        seen.append(tmp.name)
        tmp.write_bytes(b"x")
    assert seen[0].startswith(".a.png" + atomic.TMP_MARK) and not seen[0].endswith(".png")
    assert seen[1].endswith(".bmp") and all(atomic.is_temporary(n) for n in seen)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.png", "b.bmp"]


# --- 2. multi-file outputs as a set -------------------------------------------------------


def _old_set(folder: Path) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    for name in ("machine.json", "timings.csv", "sweeps.csv", "frames_total.png"):
        (folder / name).write_text("old\n")
    (folder / "notes.txt").write_text("mine\n")


def test_staged_set_moves_in_whole_or_not_at_all(tmp_path):
    from throwcli.bench.run import MARKER, is_bench_file

    out = tmp_path / "bench"
    _old_set(out)
    with pytest.raises(RuntimeError):
        with atomic.staged_folder(out, MARKER, owned=is_bench_file) as stage:
            atomic.write_text("new\n", stage / "timings.csv")
            raise RuntimeError("killed in the middle")
    assert {p.name: p.read_text() for p in out.iterdir()} == {n: "old\n" for n in ("machine.json", "timings.csv", "sweeps.csv", "frames_total.png")} | {"notes.txt": "mine\n"}
    with atomic.staged_folder(out, MARKER, owned=is_bench_file) as stage:
        atomic.write_text("new\n", stage / "timings.csv")
        atomic.write_text("new\n", stage / MARKER)
    # the old run's sweeps and figure are not left beside the new marker; other files stay
    assert {p.name: p.read_text() for p in out.iterdir()} == {"machine.json": "new\n", "timings.csv": "new\n", "notes.txt": "mine\n"}


def test_bench_replaces_the_previous_set(tmp_path):
    flight = write_tiny_flight(tmp_path / "tiny", n_frames=2)
    out = tmp_path / "bench"
    _old_set(out)
    r = run("bench", flight, "--repeat", "1", "--no-predict", "--no-plots", "--no-opencv", "--no-components", "--out", out)
    assert r.exit_code == 0, r.output
    names = sorted(p.name for p in out.iterdir())
    assert "sweeps.csv" not in names and "frames_total.png" not in names and "notes.txt" in names
    assert json.loads((out / "machine.json").read_text())["repeat"] == 1
    assert leftovers(out) == []


def _bench_dir(tmp_path: Path) -> Path:
    """A minimal bench folder the report accepts (built by a real bench run)."""
    flight = write_tiny_flight(tmp_path / "tiny", n_frames=2)
    out = tmp_path / "bench"
    r = run("bench", flight, "--repeat", "1", "--no-predict", "--no-opencv", "--no-components", "--out", out)
    assert r.exit_code == 0, r.output
    return out


def test_report_failure_keeps_the_previous_page_and_figures_outside_link_right(tmp_path, monkeypatch):
    import throwcli.bench.report as R

    bench = _bench_dir(tmp_path)
    page = tmp_path / "docs" / "results.md"
    page.parent.mkdir()
    page.write_text("old page\n")
    real = R.build_report

    def broken(dirs, out, figures=None):
        real(dirs, out, figures)
        raise KeyboardInterrupt  # interrupted after the staged page and figures are written

    monkeypatch.setattr(R, "build_report", broken)
    r = run("report", "--bench-dir", bench, "--out", page)
    assert r.exit_code == 130 and error_lines(r) == ["error: interrupted"], r.output
    assert page.read_text() == "old page\n"
    assert sorted(p.name for p in page.parent.iterdir()) == ["results.md"]
    monkeypatch.setattr(R, "build_report", real)
    figs = tmp_path / "elsewhere" / "figs"
    r = run("report", "--bench-dir", bench, "--out", page, "--figures", figs)
    assert r.exit_code == 0, r.output
    links = [ln.split("](")[1].rstrip(")") for ln in page.read_text().splitlines() if ln.startswith("![")]
    assert links and all(Path(link).is_file() and Path(link).is_relative_to(figs.resolve()) for link in links)
    assert leftovers(tmp_path / "docs") == [] and leftovers(tmp_path / "elsewhere") == []


# --- 3. one writer per output -------------------------------------------------------------

_HOLD = textwrap.dedent("""
    import sys, time
    from throwcli.io.atomic import lock_output
    lock_output(sys.argv[1])
    print("locked", flush=True)
    time.sleep(60)
""")


def test_second_writer_exits_3_naming_folder_and_pid(tmp_path):
    out = tmp_path / "out"
    holder = subprocess.Popen([sys.executable, "-c", _HOLD, str(out)], stdout=subprocess.PIPE, text=True, env=child_env())
    try:
        assert holder.stdout.readline().strip() == "locked"
        r = run("simulate", out, "--flights", "0", "--db-size", "2")
        assert r.exit_code == 3, r.output
        (line,) = error_lines(r)
        assert str(out) in line and f"pid {holder.pid}" in line
        assert not (out / "reference_db.csv").exists()
    finally:
        holder.kill()
        holder.wait()
    # the holder was killed: its lock is stale and taken over
    r = run("simulate", out, "--flights", "0", "--db-size", "2")
    assert r.exit_code == 0, r.output
    assert (out / "reference_db.csv").is_file() and leftovers(out) == []


def test_stale_lock_file_of_a_dead_pid_is_taken_over(tmp_path):
    calib, px = pixels_csv(tmp_path)
    (tmp_path / f".points.csv{atomic.LOCK_NAME}").write_text(f"{dead_pid()}\n")
    r = run("triangulate", calib, px, "--out", tmp_path / "points.csv")
    assert r.exit_code == 0, r.output
    assert (tmp_path / "points.csv").is_file() and leftovers(tmp_path) == []


def test_every_writing_command_takes_the_lock(tmp_path, tiny_flight):
    from throwcli.cli.base import claim_output

    out = tmp_path / "held"
    db = REPO / "reference_db" / "reference_db.csv"
    calib, px = pixels_csv(tmp_path)
    cases = {
        "detect": ["detect", tiny_flight, "--out", out],
        "predict": ["predict", REPO / "flights" / "sample_plain" / "truth.csv", "--db", db, "--out", out],
        "evaluate": ["evaluate", "--db", db, "--max-queries", "2", "--out", out],
        "bench": ["bench", tiny_flight, "--repeat", "1", "--out", out],
        "simulate": ["simulate", out, "--flights", "0", "--db-size", "2"],
        "report": ["report", "--bench-dir", tmp_path, "--out", out / "r.md", "--figures", out],
    }
    holder = subprocess.Popen([sys.executable, "-c", _HOLD, str(out)], stdout=subprocess.PIPE, text=True, env=child_env())
    try:
        assert holder.stdout.readline().strip() == "locked"
        for name, args in cases.items():
            r = run(*args)
            assert r.exit_code == 3 and f"pid {holder.pid}" in r.stderr, (name, r.output)
    finally:
        holder.kill()
        holder.wait()
    claim_output(tmp_path / "pts.csv", is_file=True)  # this process: a file lock beside the file
    try:
        r = subprocess.run([sys.executable, "-m", "throwcli", "triangulate", str(calib), str(px), "--out", str(tmp_path / "pts.csv")],
                           capture_output=True, text=True, env=child_env(), timeout=120)
        assert r.returncode == 3 and f"pid {os.getpid()}" in r.stderr, r.stderr
    finally:
        atomic.release_locks()


# --- 4. unusable --out ---------------------------------------------------------------------


def test_out_is_a_file_or_under_a_file(tmp_path, tiny_flight):
    f = tmp_path / "afile"
    f.write_text("x")
    for args, named in ((["detect", tiny_flight, "--out", f], f), (["detect", tiny_flight, "--out", f / "sub"], f),
                        (["simulate", f, "--flights", "0", "--db-size", "2"], f),
                        (["simulate", f / "a" / "b", "--flights", "0", "--db-size", "2"], f)):
        r = run(*args)
        assert r.exit_code == 3, (args, r.output)
        (line,) = error_lines(r)
        assert line.startswith(f"error: {named}: ") and "is a file" in line, line
    assert f.read_text() == "x"


def test_out_not_writable(tmp_path, monkeypatch):
    calib, px = pixels_csv(tmp_path)
    ro = tmp_path / "ro"
    ro.mkdir()
    real = os.access
    # as root chmod does not stop writes, so the check is seen through os.access
    monkeypatch.setattr(atomic.os, "access", lambda p, mode, *a, **k: False if Path(p) == ro else real(p, mode, *a, **k))
    r = run("triangulate", calib, px, "--out", ro / "points.csv")
    assert r.exit_code == 3, r.output
    assert error_lines(r) == [f"error: {ro}: is not writable"]


def test_disk_full_at_the_end_is_exit_3(tmp_path, tiny_flight, monkeypatch):
    import pandas as pd

    def full(self, path, *a, **k):
        raise OSError(errno.ENOSPC, "No space left on device", str(path))

    monkeypatch.setattr(pd.DataFrame, "to_csv", full)
    out = tmp_path / "out"
    r = run("detect", tiny_flight, "--out", out)
    assert r.exit_code == 3, r.output
    (line,) = [ln for ln in error_lines(r) if ln.startswith("error:")]
    assert line == f"error: {out / 'tracks.csv'}: cannot write (No space left on device)"
    assert leftovers(out) == [] and not (out / "tracks.csv").exists()


# --- 5, 6. usage lines, no emoji or markup ---------------------------------------------------


@pytest.mark.parametrize("args,named", [
    (["detect"], "'flight'"),
    (["bench", "x", "--repeat", "abc"], "--repeat"),
    (["detect", "x", "--no-such-option"], "--no-such-option"),
    (["simulate", "x", "--flights"], "--flights"),
    (["nosuchcommand"], "nosuchcommand"),
    (["detect", "x", "--trials", "0"], "--trials"),
])
def test_usage_errors_are_one_line(args, named):
    r = run(*args)
    assert r.exit_code == 2, r.output
    (line,) = error_lines(r)
    assert line.startswith("error: ") and named in line and "─" not in line


def test_help_is_kept():
    r = run("detect", "--help")
    assert r.exit_code == 0 and "Usage" in r.stdout and "--light-profile" in r.stdout
    r = run()
    assert "Usage" in r.stdout and "detect" in r.stdout


def test_no_emoji_or_markup_in_diagnostics_and_summaries(tmp_path, tiny_flight):
    r = run("detect", tiny_flight, "--light-profile", "zzz", "--out", tmp_path / "o")
    assert r.exit_code == 2
    assert error_lines(r) == ["error: --light-profile entries must look like FIRST-LAST:A:B, got 'zzz'"]
    out = tmp_path / "odd [/red] :A: [bold]name"
    r = run("simulate", out, "--flights", "0", "--db-size", "2")
    assert r.exit_code == 0, r.output
    assert f"{out / 'reference_db.csv'}: 2 reference trajectories" in r.stdout
    assert "🅰" not in r.output


# --- 7. option limits -----------------------------------------------------------------------


@pytest.mark.parametrize("flag,value", [
    ("--repeat", config.BENCH_MAX_REPEAT + 1), ("--warmup", config.BENCH_MAX_WARMUP + 1),
    ("--workers", 0), ("--workers", config.BENCH_MAX_WORKERS + 1), ("--replays", config.BENCH_MAX_REPLAYS + 1),
    ("--sweep-repeat", config.BENCH_MAX_SWEEP_REPEAT + 1), ("--knn-large-n", config.BENCH_MAX_KNN_LARGE_N + 1),
    ("--cli-wall", config.BENCH_MAX_CLI_WALL + 1), ("--cli-wall", -1),
])
def test_bench_option_limits(tmp_path, flag, value):
    r = run("bench", tmp_path / "never-read", "--throughput", flag, value, "--out", tmp_path / "o")
    assert r.exit_code == 2, r.output
    (line,) = error_lines(r)
    assert line.startswith(f"error: {flag} ") and str(value) in line
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("flag,value", [
    ("--flights", config.SIMULATE_MAX_FLIGHTS + 1), ("--db-size", config.SIMULATE_MAX_DB_SIZE + 1),
    ("--max-frames", config.SIMULATE_MAX_FRAMES + 1), ("--max-frames", 1), ("--flights", -1),
])
def test_simulate_option_limits(tmp_path, flag, value):
    r = run("simulate", tmp_path / "o", flag, value)
    assert r.exit_code == 2, r.output
    (line,) = error_lines(r)
    assert line.startswith(f"error: {flag} ") and str(value) in line
    assert not (tmp_path / "o").exists()
