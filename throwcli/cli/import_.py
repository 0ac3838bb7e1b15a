"""``throwcli import SOURCE --out FLIGHTS_DIR``: a recording in a container (ROS 2 MCAP, ROS 1/2 bags, or
one video per camera) as a flight folder (docs/time.md)."""

from __future__ import annotations

from pathlib import Path

import typer

from throwcli.cli.base import (
    claim_output,
    console,
    guarded,
    note,
    output_folder,
    quiet_option,
    threads_option,
    verbose_option,
)
from throwcli.errors import UsageError


def _sync(value: str | None):
    if value is None or value in ("hardware", "estimate"):
        return value
    try:
        return float(value)
    except ValueError:
        raise UsageError(f"--sync must be hardware, estimate or an offset in seconds; got {value!r}") from None


@guarded
def import_cmd(
    source: Path = typer.Argument(..., help="An .mcap file or ROS bag (ROS 1 .bag, ROS 2 bag folder with metadata.yaml; sensor_msgs Image or CompressedImage, CameraInfo), or a folder with left.<video> and right.<video>."),
    out: Path = typer.Option(..., "--out", help="Folder of flights: the recording becomes FLIGHTS_DIR/<source name>/."),
    left_topic: str | None = typer.Option(None, "--left-topic", help="ROS image topic of the left camera (default: the one image topic naming 'left')."),
    right_topic: str | None = typer.Option(None, "--right-topic", help="ROS image topic of the right camera (default: the one naming 'right')."),
    calibration: Path | None = typer.Option(None, "--calibration", help="Calibration file to use instead of the recording's CameraInfo (any format detect reads, or a Kalibr camchain.yaml)."),
    rectified: bool = typer.Option(False, "--rectified/--raw", help="The ROS image topics are rectified: use CameraInfo's P, no distortion."),
    video_reader: str = typer.Option("auto", "--video-reader", help="Video reader: auto (PyAV if installed, else OpenCV) | pyav | opencv."),
    bayer: str | None = typer.Option(None, "--bayer", help="The videos' grey frames are a raw Bayer mosaic: rggb | bggr | gbrg | grbg (demosaiced)."),
    sync: str | None = typer.Option(None, "--sync", help="flight.toml sync: hardware | estimate | OFFSET_S (default: the stamps share one clock)."),
    session: bool = typer.Option(False, "--session/--flight", help="The recording is a session of many throws (full frames): cut it into FLIGHTS_DIR/<name>/throw_NNN/ and session_summary.csv (the whole recording in <name>/session/)."),
    quiet: bool = quiet_option(),
    verbose: bool = verbose_option(),
    threads: int = threads_option(),
) -> None:
    """Import a recording from a container into a flight folder (PNG frames, timestamps.csv, calibration)."""
    output_folder(out, "--out")
    sync_value = _sync(sync)
    from throwcli.io.containers.images import BAYER_PATTERNS
    from throwcli.io.containers.video import VIDEO_READERS

    if video_reader not in VIDEO_READERS:
        raise UsageError(f"--video-reader must be one of {', '.join(VIDEO_READERS)}; got {video_reader!r}")
    if bayer is not None and bayer not in BAYER_PATTERNS:
        raise UsageError(f"--bayer must be one of {', '.join(BAYER_PATTERNS)}; got {bayer!r}")
    if calibration is not None and not calibration.is_file():
        raise UsageError(f"--calibration {calibration}: not a file")
    if calibration is not None:  # checked before any frame is written (a bad key: exit 3)
        from throwcli.io.calibration import load_calibration

        load_calibration(calibration)
    from throwcli.io.containers import MissingExtra, read_source, write_flight_folder

    # a ROS 2 bag named by its .db3 or metadata.yaml is named after its folder
    name = source.parent.name if source.is_file() and (source.name == "metadata.yaml" or source.suffix.lower() == ".db3") else source.stem
    target = Path(out) / name / "session" if session else Path(out) / name
    claim_output(out)
    try:
        rec = read_source(source, left_topic, right_topic, rectified, video_reader, bayer)
    except MissingExtra as exc:
        raise UsageError(str(exc)) from None
    for w in rec.warnings:
        note(f"warning: {w}")
    folder = write_flight_folder(rec, target, calibration, sync_value)
    n = sum(1 for _ in (folder / "left").iterdir())
    console.print(f"{folder}: {n} frame pairs from {source}", highlight=False, soft_wrap=True)
    if session:
        from throwcli.detect.session import cut_session

        res = cut_session(folder, folder.parent)
        for p in res.throws:
            console.print(f"{p}: a throw", highlight=False, soft_wrap=True)
        console.print(f"{folder.parent / 'session_summary.csv'}: {len(res.summary)} candidates, {len(res.throws)} throws",
                      highlight=False, soft_wrap=True)
