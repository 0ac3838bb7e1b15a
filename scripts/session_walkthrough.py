"""Walk-through of issue 17's session path: a simulated stereo session with three throws and a
1 ms camera offset, written as a ROS 2 MCAP file and as two MP4 videos (FFV1, microsecond
timestamps), imported with ``throwcli import --session --sync estimate``, cut into flights,
the offset recovered per throw, and the tracks compared with the same throws recorded
hardware-synchronised.

Session: idle frames, throw, idle, throw, idle, throw, idle (full 2048 x 800 frames: the
simulator's crops pasted into its background); the right camera is exposed 1 ms after the
left one and both have 20 us trigger jitter, which the stamps show (the offset they do not).

Run: ``python scripts/session_walkthrough.py [--out DIR]`` (5 to 7 minutes on the 2-core
development machine, depending on its load, and ~550 MB of scratch files: rendering, two
imports of 148 full frames per camera, six throws detected with the estimate, three
synchronised references). Prints what the note quotes and
exits 1 if a check fails (three throws per route, offset within 3 sigma, mean 3D error at most
1.2x the synchronised one).
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
OFFSET_S = 1e-3
JITTER_S = 20e-6
IDLE = 10
FRAMES = 36
SEED = 17


def build(tmp: Path):
    """Render the three throws (synchronised and with the offset) and compose the session."""
    from throwcli.io.containers.recording import CameraStream
    from throwcli.simulate import build_scene_cache, flight_rng, plan_flight
    from throwcli.simulate.flight import write_flight
    from throwcli.simulate.rig import FPS, build_rig
    from throwcli.simulate.timing import write_unsynced_flight

    rig = build_rig()
    cache = build_scene_cache(rig, SEED, False)
    refs, flights = [], []
    for i in range(3):
        plan = plan_flight(rig, flight_rng(SEED, i), FRAMES)
        meta = {"seed": SEED, "flight": i}
        refs.append(write_flight(cache, plan, tmp / f"throw{i}_synced", meta))
        flights.append(write_unsynced_flight(cache, plan, tmp / f"throw{i}_offset", meta, offset_s=OFFSET_S, jitter_s=JITTER_S, seed=i))
    bg = {c: cv2.imread(str(flights[0] / f"background_{c}.bmp"), cv2.IMREAD_GRAYSCALE) for c in ("left", "right")}
    streams = {c: CameraStream() for c in ("left", "right")}
    truth_rows = []  # session frame -> true world position at the left camera's exposure
    k = 0

    def add(images, jitter):
        nonlocal k
        for c in ("left", "right"):
            streams[c].images.append(images[c])
            streams[c].times.append(k / FPS + jitter[c])
        k += 1

    for i, f in enumerate(flights):
        for _ in range(IDLE):
            add(bg, {"left": 0.0, "right": 0.0})
        off = pd.read_csv(f / "offsets.csv")
        stamps = pd.read_csv(f / "timestamps.csv")
        truth = pd.read_csv(f / "truth.csv")
        n = int(stamps.frame.max()) + 1
        for j in range(n):
            imgs, jit = {}, {}
            for c in ("left", "right"):
                img = bg[c].copy()
                crop = cv2.imread(str(f / c / f"{j:06d}.bmp"), cv2.IMREAD_GRAYSCALE)
                r = off[(off.frame == j) & (off.camera == c)].iloc[0]
                img[r.y_offset:r.y_offset + crop.shape[0], r.x_offset:r.x_offset + crop.shape[1]] = crop
                imgs[c] = img
                jit[c] = float(stamps[(stamps.frame == j) & (stamps.camera == c)].t.iloc[0]) - j / FPS
            row = truth[truth.frame == j]
            if len(row):
                truth_rows.append({"frame": k, "throw": i, "x": float(row.x.iloc[0]), "y": float(row.y.iloc[0]), "z": float(row.z.iloc[0])})
            add(imgs, jit)
    for _ in range(IDLE):
        add(bg, {"left": 0.0, "right": 0.0})
    return refs, flights, streams, pd.DataFrame(truth_rows)


def run(cmd: list[str]) -> str:
    print("$ " + " ".join(cmd[2:] if cmd[:2] == [sys.executable, "-m"] else cmd), flush=True)
    p = subprocess.run(cmd, capture_output=True, text=True, check=False)
    text = (p.stdout + p.stderr).strip()
    print(text, f"\nexit {p.returncode}", sep="", flush=True)
    if p.returncode != 0:
        raise SystemExit(f"command failed: exit {p.returncode}")
    return text


def evaluate(route: str, out: Path, truth: pd.DataFrame, ref_err: list[np.ndarray]) -> list[str]:
    """Detect each throw folder with its estimate; errors against the session's truth."""
    from throwcli.detect.flight import detect_flight

    summary = pd.read_csv(out / "session_summary.csv")
    throws = summary[summary.throw]
    problems = []
    print(f"\n{route}: {len(summary)} candidates, {len(throws)} throws")
    if len(throws) != 3:
        problems.append(f"{route}: {len(throws)} throws found, 3 made")
    for row in throws.itertuples():
        res = detect_flight(out / row.folder)
        s = res.summary.sync
        tr = res.tracks
        ok = tr[tr.status == "ok"]
        session_frames = ok.frame.to_numpy() + int(row.first_frame)
        t = truth.set_index("frame")
        have = np.isin(session_frames, t.index)
        true = t.loc[session_frames[have], ["x", "y", "z"]].to_numpy()
        err = np.linalg.norm(ok[["x", "y", "z"]].to_numpy()[have] - true, axis=1)
        which = int(np.bincount(t.loc[session_frames[have], "throw"].to_numpy()).argmax())
        ref = ref_err[which]
        est = s.offset_s if s is not None else float("nan")
        sigma = (s.uncertainty_s or float("nan")) if s is not None else float("nan")
        print(f"  {row.folder}: session frames {row.first_frame}-{row.last_frame} (t {row.t_start:.3f}-{row.t_end:.3f} s), "
              f"throw {which + 1}; offset {est * 1e6:+.1f} ± {sigma * 1e6:.1f} µs (true +{OFFSET_S * 1e6:.0f}; "
              f"{s.estimate.method if s is not None and s.estimate is not None else 'no estimate'}); "
              f"ok {len(ok)}/{len(tr)}; 3D error mean {err.mean() * 1e3:.2f} mm, median {np.median(err) * 1e3:.2f} mm "
              f"(synchronised recording: mean {ref.mean() * 1e3:.2f}, median {np.median(ref) * 1e3:.2f} mm)")
        if not abs(est - OFFSET_S) <= 3 * sigma:
            problems.append(f"{route} {row.folder}: offset {est * 1e6:+.1f} µs is not within 3 sigma of the truth")
        if not err.mean() <= 1.2 * ref.mean():
            problems.append(f"{route} {row.folder}: mean 3D error {err.mean() * 1e3:.2f} mm > 1.2 x {ref.mean() * 1e3:.2f} mm")
    return problems


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, help="keep everything here (default: a temporary folder)")
    a = ap.parse_args(argv)
    t0 = time.perf_counter()
    from throwcli.detect.flight import detect_flight, detection_errors
    from throwcli.io.containers.mcap import write_mcap
    from throwcli.io.containers.video import write_video_av
    from throwcli.io.flight import load_flight

    tmp = Path(a.out) if a.out else Path(tempfile.mkdtemp(prefix="session_walk_"))
    if tmp.exists() and a.out:
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True, exist_ok=True)
    try:
        print(f"== 1. render three throws (seed {SEED}, {FRAMES} frames each), right camera +{OFFSET_S * 1e3:g} ms, "
              f"{JITTER_S * 1e6:g} µs jitter", flush=True)
        refs, flights, streams, truth = build(tmp)
        ref_err = []
        for i, r in enumerate(refs):
            res = detect_flight(r)
            ref_err.append(detection_errors(res.tracks, load_flight(r).truth))
            print(f"throw {i + 1} recorded synchronised (the bound): ok {res.summary.ok}/{len(res.tracks)}, "
                  f"3D error mean {ref_err[-1].mean() * 1e3:.2f} mm")
        n = len(streams["left"].images)
        print(f"session: {n} frames per camera ({IDLE} idle frames before, between and after the throws), "
              f"{streams['left'].images[0].shape[1]} x {streams['left'].images[0].shape[0]} px")
        calib = flights[0] / "calibration.yaml"
        shutil.copyfile(calib, tmp / "calibration.yaml")
        print("\n== 2. write it as a ROS 2 MCAP file and as two MP4 files (FFV1, pts in µs)", flush=True)
        write_mcap(tmp / "recording.mcap", streams["left"], streams["right"])
        vids = tmp / "recording_videos"
        vids.mkdir()
        for c in ("left", "right"):
            write_video_av(vids / f"{c}.mp4", streams[c])
        for p in (tmp / "recording.mcap", vids / "left.mp4", vids / "right.mp4"):
            print(f"{p.name}: {p.stat().st_size / 1e6:.1f} MB")
        problems = []
        for route, src in (("MCAP", tmp / "recording.mcap"), ("MP4", vids)):
            print(f"\n== 3. import the {route} recording as a session, sync estimated", flush=True)
            out = tmp / f"flights_{route.lower()}"
            run([sys.executable, "-m", "throwcli", "import", str(src), "--out", str(out), "--session", "--sync", "estimate",
                 "--calibration", str(tmp / "calibration.yaml")])
            problems += evaluate(route, out / src.stem, truth, ref_err)
        print(f"\n{time.perf_counter() - t0:.0f} s")
        if problems:
            print("\n".join(["FAILED:", *problems]))
            return 1
        print("all checks passed: 3 of 3 throws per route, every offset within 3 sigma, every throw's mean 3D error "
              "within 1.2x the synchronised recording's")
        return 0
    finally:
        if not a.out:
            shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    raise SystemExit(main())
