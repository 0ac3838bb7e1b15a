"""throwcli batch: many flights in worker processes, resumable, with a summary; Dask optional.

The flights are small simulated ones (6 frames) with a small simulated database, so each
batch here costs the worker start-up (a spawned interpreter loading the JIT cache) and
little else. The references are the single-flight commands themselves: the outputs of a
batch must be the bytes ``detect`` and ``predict`` write.
"""

from __future__ import annotations

import csv
import json
import multiprocessing
import os
import shutil
import signal
import sys
from pathlib import Path
from typing import Literal

import pytest
from typer.testing import CliRunner

from throwcli.batch.commit import Stages
from throwcli.batch.flight import BatchOptions
from throwcli.batch.inputs import expand_inputs
from throwcli.batch.run import BatchRequest, run_batch
from throwcli.batch.summary import SUMMARY_COLUMNS
from throwcli.cli.app import app
from throwcli.errors import InputError, ParameterError
from throwcli.io.atomic import TMP_MARK

runner = CliRunner()
OUTPUTS = ["intercept.csv", "matches.csv", "prediction_errors.csv", "predictions.csv", "run.json", "tracks.csv"]


@pytest.fixture(scope="module")
def lab(tmp_path_factory):
    """``flights/flight_000``, ``flight_001`` (simulated), ``broken`` (a flight.toml that is not TOML), a db."""
    from throwcli.simulate import simulate

    root = tmp_path_factory.mktemp("lab")
    simulate(root / "flights", flights=2, seed=11, db_size=24, clutter=False, max_frames=8)
    broken = root / "flights" / "broken"
    shutil.copytree(root / "flights" / "flight_000", broken)
    (broken / "flight.toml").write_text("fps = [oops\n")
    return root


#: Columns that would hold a measured wall time: none by default (intercept.csv's t_estimate
#: uses the prediction's time budget unless PredictParams.include_compute_time), so every
#: output is compared byte for byte.
TIMED: set[str] = set()


def _stable(path: Path) -> bytes:
    """A file's bytes, or for a CSV with timed columns its bytes without those columns."""
    data = path.read_bytes()
    header = data.split(b"\n", 1)[0].decode().split(",")
    if not TIMED.intersection(header):
        return data
    keep = [i for i, c in enumerate(header) if c not in TIMED]
    return b"\n".join(b",".join(line.split(b",")[i] for i in keep) for line in data.rstrip(b"\n").split(b"\n"))


def _hidden(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if TMP_MARK in p.name)


def _summary(out: Path) -> list[dict]:
    with open(out / "batch_summary.csv", newline="") as fh:
        return list(csv.DictReader(fh))


def _request(lab: Path, out: Path, names, **kw) -> BatchRequest:
    kw.setdefault("jobs", 1)  # in this process; the pool's own tests ask for 2
    kw.setdefault("warm", False)
    kw.setdefault("db", lab / "flights" / "reference_db.csv")
    return BatchRequest(inputs=[str(lab / "flights" / n) for n in names], out=out, **kw)


def test_batch_cli_two_flights_and_a_broken_one(lab, tmp_path, monkeypatch):
    monkeypatch.chdir(lab)  # predict on a tracks.csv borrows flights/<name>/flight.toml from here
    out = tmp_path / "batch"
    flights = [str(lab / "flights" / n) for n in ("flight_000", "broken", "flight_001")]
    r = runner.invoke(app, ["batch", *flights, "--out", str(out), "--db", str(lab / "flights" / "reference_db.csv"), "--jobs", "2"])
    assert r.exit_code == 3, r.output
    assert "broken" in r.stderr and "flight.toml" in r.stderr
    rows = {row["flight"]: row for row in _summary(out)}
    assert list(rows) == ["flight_000", "broken", "flight_001"]  # input order
    assert rows["broken"]["status"] == "failed" and rows["broken"]["exit_code"] == "3"
    assert "flight.toml" in rows["broken"]["reason"]
    for name in ("flight_000", "flight_001"):
        assert rows[name]["status"] == "ok", rows[name]
        assert int(rows[name]["frames"]) == 8 and int(rows[name]["frames_ok"]) >= 6
        assert float(rows[name]["pred_end_error_median_mm"]) >= 0
        assert rows[name]["physics"] in ("ok", "too_few", "off")
        assert sorted(p.name for p in (out / name).iterdir()) == OUTPUTS
        rec = json.loads((out / name / "run.json").read_text())
        assert rec["command"] == "batch" and rec["status"] == "finished" and rec["exit_code"] == 0
        assert rec["inputs"][0]["path"] == str(lab / "flights" / name) and len(rec["inputs"][0]["sha256"]) == 64
        assert rec["inputs"][1]["path"].endswith("reference_db.csv")
        assert rec["options"]["detect"]["detector"] == "ransac" and rec["options"]["predict"]["k"] == 3
        # a worker: one Numba thread, and a pool of one (the env was set before Numba started;
        # this test process runs with NUMBA_NUM_THREADS=2, conftest.py)
        assert rec["extra"]["numba_threads"] == 1 and rec["extra"]["numba_pool_threads"] == 1
    # the broken flight's folder holds only its record, which says why
    assert sorted(p.name for p in (out / "broken").iterdir()) == ["run.json"]
    assert json.loads((out / "broken" / "run.json").read_text())["status"] == "failed"
    assert _hidden(out) == []

    # the reference: the single-flight commands, byte for byte
    ref = tmp_path / "ref"
    for name in ("flight_000", "flight_001"):
        d = runner.invoke(app, ["detect", str(lab / "flights" / name), "--out", str(ref / name)])
        assert d.exit_code == 0, d.output
        p = runner.invoke(app, ["predict", str(ref / name / "tracks.csv"), "--db", str(lab / "flights" / "reference_db.csv"),
                                "--out", str(ref / name)])
        assert p.exit_code == 0, p.output
        for f in OUTPUTS:
            if f != "run.json" and (ref / name / f).exists():
                assert _stable(out / name / f) == _stable(ref / name / f), (name, f)
        assert (ref / name / "prediction_errors.csv").exists()


def test_workers_use_the_database_the_batch_checked(lab, tmp_path):
    """The database is read once, by the batch's own process: the workers get that copy, so a
    file changed after the check changes nothing (and the digest in run.json is what was used)."""
    db = tmp_path / "reference_db.csv"
    shutil.copy(lab / "flights" / "reference_db.csv", db)
    names = ["flight_000", "flight_001"]
    ref = run_batch(_request(lab, tmp_path / "ref", names, db=db))
    assert ref.exit_code == 0

    def spoil(_n):  # after the check, before any flight
        db.write_text("trajectory,index,t,x,y,z\n")

    res = run_batch(_request(lab, tmp_path / "b", names, db=db, jobs=2), on_start=spoil)
    assert [o.status for o in res.outcomes] == ["ok", "ok"], [o.reason for o in res.outcomes]
    for n in names:
        for f in ("predictions.csv", "matches.csv", "intercept.csv", "prediction_errors.csv"):
            assert (tmp_path / "b" / n / f).read_bytes() == (tmp_path / "ref" / n / f).read_bytes(), (n, f)


def test_workers_do_not_run_the_main_script_again(lab, tmp_path):
    """A batch started from a script file (the console script is one): its workers do not run
    that script again (multiprocessing would, as __mp_main__, importing the whole CLI into each)."""
    marks = tmp_path / "marks"
    marks.mkdir()
    script = tmp_path / "main_script.py"
    script.write_text(
        "import os\n"
        "from pathlib import Path\n"
        "(Path(os.environ['MARKS']) / str(os.getpid())).touch()\n"
        "if __name__ == '__main__':\n"
        "    import sys\n"
        "    from throwcli.batch.run import BatchRequest, run_batch\n"
        "    res = run_batch(BatchRequest(inputs=sys.argv[2:4], out=Path(sys.argv[1]), db=Path(sys.argv[4]), jobs=2, warm=False))\n"
        "    sys.exit(res.exit_code)\n")
    import subprocess

    flights = [str(lab / "flights" / n) for n in ("flight_000", "flight_001")]
    r = subprocess.run([sys.executable, str(script), str(tmp_path / "b"), *flights, str(lab / "flights" / "reference_db.csv")],
                       env=dict(os.environ, MARKS=str(marks)), capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert len(list(marks.iterdir())) == 1, sorted(p.name for p in marks.iterdir())  # the batch's own process only


def test_the_command_starts_the_workers_server_early_only_for_a_local_batch():
    from throwcli.cli.app import batch_uses_workers

    many = len(os.sched_getaffinity(0)) > 1
    assert batch_uses_workers(["batch", "flights"]) is many
    assert batch_uses_workers(["-q", "--threads", "2", "batch", "flights", "--jobs", "2"])
    assert batch_uses_workers(["batch", "flights", "--jobs=3"])
    for argv in (["batch", "flights", "--jobs", "1"], ["batch", "flights", "--dask"], ["batch", "f", "--dask=tcp://h:1"],
                 ["batch", "f", "--scheduler", "h:1"], ["batch", "--help"], ["detect", "batch"], ["-V"], [],
                 ["batch", "f", "--jobs", "x"]):
        assert not batch_uses_workers(argv), argv


def test_summary_columns(lab, tmp_path):
    out = tmp_path / "b"
    res = run_batch(_request(lab, out, ["flight_000"], jobs=1))
    with open(out / "batch_summary.csv", newline="") as fh:
        header = next(csv.reader(fh))
    assert header == SUMMARY_COLUMNS
    for col in ("flight", "status", "frames", "frames_ok", "statuses", "median_residual_px", "tracking_error_mm",
                "pred_end_error_median_mm", "physics", "seconds"):
        assert col in header
    assert res.exit_code == 0 and res.count("ok") == 1 and res.frames == 8
    res = run_batch(_request(lab, out, ["flight_000"], jobs=1, resume=True, plots=True))
    assert res.plots == [out / "batch_overview.png"] and (out / "batch_overview.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_resume_skips_finished_and_redoes_changed(lab, tmp_path):
    out = tmp_path / "b"
    names = ["flight_000", "flight_001"]
    first = run_batch(_request(lab, out, names))
    assert first.exit_code == 0
    stamps = {n: (out / n / "run.json").stat().st_mtime_ns for n in names}
    again = run_batch(_request(lab, out, names, resume=True))
    assert [o.resumed for o in again.outcomes] == [True, True]
    assert {n: (out / n / "run.json").stat().st_mtime_ns for n in names} == stamps
    assert again.exit_code == 0 and [r["resumed"] for r in _summary(out)] == ["1", "1"]
    assert [r["frames"] for r in _summary(out)] == ["8", "8"]  # the earlier figures are kept
    # other options: not the same run, so redone
    other = run_batch(_request(lab, out, names[:1], resume=True, options=BatchOptions(strict=True)))
    assert [o.resumed for o in other.outcomes] == [False]
    assert (out / "flight_000" / "run.json").stat().st_mtime_ns != stamps["flight_000"]


def test_resume_redoes_a_flight_whose_input_changed(lab, tmp_path):
    flights = tmp_path / "flights"
    shutil.copytree(lab / "flights" / "flight_001", flights / "flight_001")
    req = BatchRequest(inputs=[str(flights / "flight_001")], out=tmp_path / "b", db=lab / "flights" / "reference_db.csv",
                       jobs=1, warm=False, options=BatchOptions(predict=None))
    run_batch(req)
    stamp = (tmp_path / "b" / "flight_001" / "run.json").stat().st_mtime_ns
    with open(flights / "flight_001" / "truth.csv", "a") as fh:
        fh.write("\n")
    req.resume = True
    res = run_batch(req)
    assert not res.outcomes[0].resumed
    assert (tmp_path / "b" / "flight_001" / "run.json").stat().st_mtime_ns != stamp


def test_no_predict_writes_detect_outputs_only(lab, tmp_path):
    out = tmp_path / "b"
    res = run_batch(_request(lab, out, ["flight_000"], jobs=1, options=BatchOptions(predict=None), db=None))
    assert res.exit_code == 0
    assert sorted(p.name for p in (out / "flight_000").iterdir()) == ["run.json", "tracks.csv"]
    rec = json.loads((out / "flight_000" / "run.json").read_text())
    assert rec["options"]["predict"] is None and len(rec["inputs"]) == 1


class _Stop(KeyboardInterrupt):
    pass


def test_interrupted_batch_leaves_whole_flights_and_resume_finishes(lab, tmp_path):
    out = tmp_path / "b"
    names = ["flight_000", "flight_001"]
    seen = []

    def interrupt(outcome):
        seen.append(outcome.name)
        raise _Stop()  # as the signal handler raises in the main thread, right after one flight is in place

    with pytest.raises(_Stop):
        run_batch(_request(lab, out, names, jobs=2), on_outcome=interrupt)
    done = seen[0]
    rest = [n for n in names if n != done][0]
    assert sorted(p.name for p in (out / done).iterdir()) == OUTPUTS
    assert not (out / rest).exists()  # nothing half-written
    assert _hidden(out) == []
    rows = {r["flight"]: r["status"] for r in _summary(out)}
    assert rows == {done: "ok", rest: "pending"}
    stamp = (out / done / "run.json").stat().st_mtime_ns
    res = run_batch(_request(lab, out, names, resume=True))
    by = {o.name: o for o in res.outcomes}
    assert by[done].resumed and not by[rest].resumed and by[rest].status == "ok"
    assert (out / done / "run.json").stat().st_mtime_ns == stamp
    assert sorted(p.name for p in (out / rest).iterdir()) == OUTPUTS


def test_killed_worker_loses_only_its_flight(lab, tmp_path):
    out = tmp_path / "b"
    names = ["flight_000", "flight_001", "broken"]
    killed = []

    def kill_a_worker(outcome):
        if not killed:
            for child in multiprocessing.active_children():
                if child.name == "throwcli-batch-worker" and child.is_alive():
                    os.kill(child.pid, signal.SIGKILL)
                    killed.append(child.pid)
                    break

    res = run_batch(_request(lab, out, names, jobs=2), on_outcome=kill_a_worker)
    assert killed
    assert _hidden(out) == []
    for o in res.outcomes:
        if o.status == "error":
            assert "worker process died (killed by signal 9)" in o.reason
            assert not (out / o.name).exists()  # nothing of the flight it held
        elif o.name != "broken":
            assert o.status == "ok" and sorted(p.name for p in (out / o.name).iterdir()) == OUTPUTS
    assert res.exit_code in (1, 3)


def test_stale_staging_folder_of_a_killed_batch_is_removed(lab, tmp_path):
    out = tmp_path / "b"
    out.mkdir()
    dead = f".flight_000{TMP_MARK}999999-abcd1234"  # a pid that is not running
    (out / dead).mkdir()
    (out / dead / "tracks.csv").write_text("half")
    run_batch(_request(lab, out, ["flight_000"], jobs=1, options=BatchOptions(predict=None), db=None))
    assert _hidden(out) == []


def test_commit_replaces_an_older_folder_whole(tmp_path):
    st = Stages(tmp_path)
    final = tmp_path / "f"
    final.mkdir()
    (final / "old.csv").write_text("old")
    stage = st.new("f")
    (stage / "new.csv").write_text("new")
    st.commit(stage, final)
    assert sorted(p.name for p in final.iterdir()) == ["new.csv"]
    assert _hidden(tmp_path) == []


def test_expand_inputs(lab, tmp_path):
    fl = lab / "flights"
    found, warnings = expand_inputs([str(fl)])  # a folder of flights: its flights
    assert [p.name for p in found] == ["broken", "flight_000", "flight_001"]
    found, warnings = expand_inputs([str(fl / "flight_*"), str(fl / "flight_000"), str(tmp_path / "none*")])
    assert [p.name for p in found] == ["flight_000", "flight_001"] and len(warnings) == 1
    lst = tmp_path / "list.txt"
    lst.write_text(f"# flights\n{fl / 'flight_001'}\n\n{fl / 'missing'}\n")
    found, _ = expand_inputs([], lst)
    assert [p.name for p in found] == ["flight_001", "missing"]  # a missing one fails in its own row
    twin = tmp_path / "other" / "flight_000"
    shutil.copytree(fl / "flight_000", twin)
    with pytest.raises(ParameterError, match="two flights named 'flight_000'"):
        expand_inputs([str(fl / "flight_000"), str(twin)])
    with pytest.raises(InputError, match="no flight"):
        expand_inputs([str(tmp_path / "nothing*")])
    with pytest.raises(InputError, match="no such file"):
        expand_inputs([], tmp_path / "nolist.txt")


def test_cli_usage_errors(lab, tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)  # as if dask[distributed] were not installed
    r = runner.invoke(app, ["batch", str(lab / "flights" / "flight_000"), "--dask", "--out", str(tmp_path / "b")])
    assert r.exit_code == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "--dask" in lines[0] and "throwcli[dask]" in lines[0]
    assert not (tmp_path / "b").exists()
    r = runner.invoke(app, ["batch", str(lab / "flights" / "flight_000"), "--jobs", "0", "--out", str(tmp_path / "b")])
    assert r.exit_code == 2 and "--jobs" in r.stderr
    r = runner.invoke(app, ["batch", "--out", str(tmp_path / "b")])
    assert r.exit_code == 2
    r = runner.invoke(app, ["batch", str(lab / "flights" / "flight_000"), "--db", str(tmp_path / "no.csv"), "--out", str(tmp_path / "b")])
    assert r.exit_code == 3 and "no.csv" in r.stderr


def test_dask_local_cluster(lab, tmp_path):
    pytest.importorskip("distributed")
    out = tmp_path / "b"
    res = run_batch(_request(lab, out, ["flight_000", "broken"], jobs=1, dask=True))
    by = {o.name: o for o in res.outcomes}
    assert by["flight_000"].status == "ok" and by["broken"].status == "failed"
    assert res.exit_code == 3
    assert sorted(p.name for p in (out / "flight_000").iterdir()) == OUTPUTS
    assert _hidden(out) == []


def test_dask_takes_an_address_as_the_contract_spells_it():
    """``--dask [ADDRESS]``: an address after --dask (or --dask=ADDRESS) is the scheduler; a
    flight path after it is not."""
    from throwcli.cli.app import dask_address_argv

    assert dask_address_argv(["batch", "f1", "--dask", "tcp://10.0.0.5:8786"]) == ["batch", "f1", "--dask", "--scheduler", "tcp://10.0.0.5:8786"]
    assert dask_address_argv(["batch", "--dask", "node7:8786", "f1"]) == ["batch", "--dask", "--scheduler", "node7:8786", "f1"]
    assert dask_address_argv(["batch", "--dask=tcp://h:1", "f1"]) == ["batch", "--dask", "--scheduler", "tcp://h:1", "f1"]
    assert dask_address_argv(["batch", "--dask", "flights/sample_plain"]) == ["batch", "--dask", "flights/sample_plain"]
    assert dask_address_argv(["batch", "--dask", "results/*/"]) == ["batch", "--dask", "results/*/"]
    assert dask_address_argv(["detect", "--dask", "h:1"]) == ["detect", "--dask", "h:1"]  # batch only


def test_an_unreachable_scheduler_is_a_usage_error(lab, tmp_path, monkeypatch):
    pytest.importorskip("distributed")
    from throwcli.batch import dask_run

    monkeypatch.setattr(dask_run, "DASK_CONNECT_TIMEOUT_S", 1)
    r = runner.invoke(app, ["batch", str(lab / "flights" / "flight_000"), "--dask", "127.0.0.1:9", "--out", str(tmp_path / "b")])
    assert r.exit_code == 2, r.output
    assert "cannot reach a Dask scheduler at 127.0.0.1:9" in r.output


# --- start-up: cached kernels without Numba's target refresh, no collection while importing,
# --- the workers' server loading the kernels the last batch used ---------------------------

#: Run in a fresh interpreter: a flight detected (its kernels from the cache), then what Numba
#: initialised and the tracks' bytes, as JSON on the last line.
_DETECT_AND_REPORT = r"""
import hashlib, json, sys
import throwcli
from throwcli.detect.flight import detect_flight
from throwcli.io.flight import load_flight
from numba.core.registry import cpu_target
r = detect_flight(load_flight(sys.argv[1]))
print(json.dumps({"typing": len(cpu_target.typing_context._registries), "target": len(cpu_target.target_context._registries),
                  "tracks": hashlib.sha256(r.tracks.to_csv(index=False).encode()).hexdigest()}))
"""


def _report(code: str, *args, **env) -> dict:
    import subprocess

    r = subprocess.run([sys.executable, "-c", code, *map(str, args)], capture_output=True, text=True, timeout=600,
                       env={k: v for k, v in dict(os.environ, **env).items() if v is not None})
    assert r.returncode == 0, r.stderr[-2000:]
    return json.loads(r.stdout.strip().splitlines()[-1])


def test_cached_kernels_load_without_refreshing_numba_target(lab):
    """throwcli's kernels come from the cache without Numba's typing and lowering registries
    (the refresh it does before every cache load, a third of a warm detect's start-up), and
    detect exactly what they detect with the refresh."""
    flight = lab / "flights" / "flight_000"
    full = _report(_DETECT_AND_REPORT, flight, THROWCLI_NUMBA_FULL_REFRESH="1")  # fills the cache if cold
    light = _report(_DETECT_AND_REPORT, flight, THROWCLI_NUMBA_FULL_REFRESH=None)
    assert full["typing"] > 0 and full["target"] > 0
    assert light["typing"] == 0 and light["target"] == 0
    assert light["tracks"] == full["tracks"]


def test_light_load_is_only_for_throwcli_cpu_kernels_without_registry_symbols():
    import types

    import throwcli

    # object code calling the string-hash secret (defined by a registry module): full refresh
    assert throwcli._needs_registries([("lib", "object", (b"\x7fELF..._numba_hashsecret_siphash_k0...", b"BC"))])
    assert not throwcli._needs_registries([("lib", "object", (b"\x7fELF...numba_gil_ensure...", b"BC"))])
    assert throwcli._needs_registries([("lib", "other", None)]) and throwcli._needs_registries(None)

    calls = []

    class Cache:
        def load_overload(self, sig, target_context):
            calls.append("numba's own")

    caching = types.SimpleNamespace(Cache=Cache)
    throwcli._patch_numba_caching(caching)
    throwcli._patch_numba_caching(caching)  # once only
    c = Cache()
    c._py_func = types.SimpleNamespace(__module__="someone.elses")
    c.load_overload((), object())
    from numba.core.registry import cpu_target

    c._py_func = types.SimpleNamespace(__module__="throwcli.stages.x")
    c.load_overload((), object())  # not the CPU target (e.g. CUDA's)
    c.load_overload((), cpu_target.target_context)  # not a cache Numba's code knows: its own loading
    assert calls == ["numba's own"] * 3


def test_no_collection_while_importing():
    """The command's ``__import__``: the collector paused during an import, what the import
    built frozen after it, and left alone when someone else paused it."""
    import gc

    from throwcli.cli.app import _NoCollectionWhileImporting

    seen = []

    def fake_import(name, *a):
        seen.append((name, gc.isenabled()))
        if name == "outer":
            wrapped("inner")  # an import inside the module being imported
            sys.modules["_throwcli_test_fake_module"] = object()
        return name

    wrapped = _NoCollectionWhileImporting(fake_import)
    frozen = gc.get_freeze_count()
    assert gc.isenabled()
    try:
        assert wrapped("outer") == "outer"
        assert seen == [("outer", False), ("inner", False)]
        assert gc.isenabled()
        assert gc.get_freeze_count() > frozen  # a module was added: frozen
        import threading

        other = threading.Thread(target=wrapped, args=("another thread's",))
        other.start()
        other.join()
        assert seen[-1] == ("another thread's", True)  # only the installing thread pauses it
        gc.disable()
        wrapped("third")
        assert seen[-1] == ("third", False) and not gc.isenabled()
    finally:
        gc.enable()
        sys.modules.pop("_throwcli_test_fake_module", None)


def test_kernel_manifest_round_trip_and_trust(tmp_path, monkeypatch):
    from numba.core import types as nt

    from throwcli.batch import kernels

    state = tmp_path / "state"
    monkeypatch.setattr(kernels, "state_dir", lambda: state)
    entries = {("throwcli.stages.rng", "stream_key", (nt.int64, nt.int64)), ("throwcli.camera", "_distort", (nt.float64[:, ::1],))}
    assert kernels.save_manifest(entries)
    assert oct(state.stat().st_mode & 0o777) == "0o700"
    assert kernels.read_manifest() == entries
    assert not kernels.save_manifest(set(list(entries)[:1]))  # nothing new: not rewritten
    assert kernels.read_manifest(digest="another version of the code") == set()
    state.chmod(0o777)  # others may write there: not unpickled, not written
    assert kernels.read_manifest() == set()
    assert not kernels.save_manifest({("throwcli.x", "y", ())})


#: In a fresh interpreter with a worker's environment: the server's preparation, then what it
#: loaded, compiled and started.
_PREPARE_AND_REPORT = r"""
import gc, json, os, sys
from throwcli.batch.preload import prepare
prepare()
from throwcli.batch.kernels import loaded_kernels, read_manifest
from numba.core.registry import CPUDispatcher
misses = sum(sum(v._cache_misses.values()) for m in list(sys.modules.values()) if m is not None and getattr(m, "__name__", "").startswith("throwcli.")
             for v in vars(m).values() if isinstance(v, CPUDispatcher))
print(json.dumps({"manifest": len(read_manifest()), "loaded": len(loaded_kernels()), "compiled": misses,
                  "threads": len(os.listdir("/proc/self/task")) if os.path.isdir("/proc/self/task") else 1,
                  "frozen": gc.get_freeze_count(), "gc": gc.isenabled()}))
"""


def test_workers_server_loads_the_kernels_the_last_batch_used(lab, tmp_path):
    """A batch's workers leave a manifest of their kernels; the next batch's server loads them
    from the cache before forking (nothing compiled, no thread started, its objects frozen)."""
    from throwcli.batch.pool import WORKER_ENV

    env = dict(WORKER_ENV, TMPDIR=str(tmp_path))  # a state folder of this test's own
    res = run_batch(_request(lab, tmp_path / "b", ["flight_000", "flight_001"], jobs=2, warm=False))
    assert res.exit_code == 0
    assert not list(tmp_path.glob("throwcli-warm-*/kernels-*.pkl"))  # this process's state folder is not tmp_path
    code = ("import os, sys, runpy\nfrom throwcli.batch.pool import _record_kernels\n"
            "from throwcli.detect.flight import detect_flight\nfrom throwcli.io.flight import load_flight\n"
            "detect_flight(load_flight(sys.argv[1]))\n_record_kernels()\nprint('{}')\n")
    _report(code, lab / "flights" / "flight_000", **env)  # a worker's flight, and what it does as it stops
    assert len(list(tmp_path.glob("throwcli-warm-*/kernels-*.pkl"))) == 1
    rep = _report(_PREPARE_AND_REPORT, **env)
    assert rep["manifest"] >= 10 and rep["loaded"] == rep["manifest"], rep
    assert rep["compiled"] == 0 and rep["threads"] == 1, rep
    assert rep["frozen"] > 100_000 and rep["gc"], rep


def test_plain_option_values_parse_as_typer_parses_them(tmp_path, monkeypatch):
    """Options taken without Pydantic (the start-up's plain path) give the values, and the
    errors, that Typer's own coercion gives: compared on one command, both ways."""
    import typer.core

    from throwcli.cli import app as cli_app

    assert cli_app.plain_coercion()
    plain = typer.core.build_runtime_param
    got = {}

    def command(i: int = typer.Option(1), f: float = typer.Option(0.5), s: str = typer.Option("x"),
                p: Path = typer.Option(None), c: Literal["ransac", "hough"] = typer.Option("ransac", case_sensitive=False),
                b: bool = typer.Option(False, "--b/--no-b"), r: int = typer.Option(3, min=1, max=9)):
        got["values"] = (i, f, s, p, c, b, r)

    tiny = typer.Typer()
    tiny.command()(command)
    tiny.command("other")(command)  # two commands: Typer makes a group, as throwcli's
    (tmp_path / "unreadable").write_text("")
    (tmp_path / "unreadable").chmod(0)
    cases = [[]] + [["--i", v] for v in ("0", "12", "-3", "-0", "007", "+5", " 5", "1.0", "1e3", "abc", "99999999999999999999", "١٢")]
    cases += [["--f", v] for v in ("0.5", "-1.25", "2", "1e-3", "nan", "inf", " 2", "3.", ".5", "-0", "1_0", "x")]
    cases += [["--c", v] for v in ("RANSAC", "hough", "Hough", "foo", "")]
    cases += [["--p", v] for v in ("a/b", "", "-", str(tmp_path / "unreadable"), "x\0y")]
    cases += [["--s", "anything"], ["--b"], ["--no-b"], ["--r", "5"], ["--r", "0"], ["--i", "5", "--f", "1.5", "--s", "-"]]
    for args in cases:
        results = []
        for build in (plain, plain.typer_own):
            monkeypatch.setattr(typer.core, "build_runtime_param", build)
            got.clear()
            r = runner.invoke(tiny, ["other", *args])
            results.append((r.exit_code, r.output, repr(got.get("values"))))
        assert results[0] == results[1], (args, results)


def test_detect_on_plain_options_does_not_import_pydantic(lab, tmp_path):
    """``throwcli detect`` with ordinary option values: Pydantic is never imported."""
    import subprocess

    code = ("import runpy, sys, atexit\n"
            "atexit.register(lambda: print('pydantic' in sys.modules))\n"
            "sys.argv = ['throwcli'] + sys.argv[1:]\n"
            "runpy.run_module('throwcli', run_name='__main__', alter_sys=True)\n")
    r = subprocess.run([sys.executable, "-c", code, "detect", str(lab / "flights" / "flight_000"), "--out", str(tmp_path / "d"),
                        "--trials", "256", "--detector", "RANSAC", "--radius-range", "5:40", "-q"],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.strip().splitlines()[-1] == "False"
