"""Recordings in containers (beyond the thesis): ROS 2 MCAP files, ROS 1 / ROS 2 bags and video files, read into a
:class:`Recording` (per camera: timestamps, images, crop offsets; the calibration where the
container carries one) and written out as a flight folder (:func:`write_flight_folder`).

The readers need optional packages (``pip install throwcli[containers]``): a reader whose
package is missing raises :class:`MissingExtra` naming the extra. Image decoding, Bayer
demosaicing and 16-bit handling live in :mod:`throwcli.io.containers.images`.
"""

from __future__ import annotations

from pathlib import Path

from throwcli.io.containers.recording import (
    MissingExtra,
    Recording,
    pair_frames,
    write_flight_folder,
)

__all__ = ["MissingExtra", "Recording", "pair_frames", "read_source", "write_flight_folder"]

#: suffixes read as video files (one per camera: left.<suffix>, right.<suffix>)
VIDEO_SUFFIXES = (".mp4", ".mkv", ".avi", ".mov", ".webm")


def read_source(source: str | Path, left_topic: str | None = None, right_topic: str | None = None, rectified: bool = False,
                video_reader: str = "auto", bayer: str | None = None) -> Recording:
    """Read a recording: an ``.mcap`` file, a ROS 1 ``.bag``, a ROS 2 bag folder (``metadata.yaml``
    with sqlite3 or MCAP storage), or a folder with one video per camera (``left.<suffix>``,
    ``right.<suffix>``, suffix in :data:`VIDEO_SUFFIXES`).

    Parameters
    ----------
    source : path
    left_topic, right_topic : str, optional
        ROS image topics (default: the one image topic whose name contains ``left``,
        respectively ``right``).
    rectified : bool
        ROS image topics are rectified: CameraInfo's P, no distortion.
    video_reader : {"auto", "pyav", "opencv"}
        See :func:`throwcli.io.containers.video.read_video`.
    bayer : {"rggb", "bggr", "gbrg", "grbg"}, optional
        Videos whose grey frames are a raw Bayer mosaic (ROS images say so in their encoding).

    Raises
    ------
    InputError
        For a source that is not a recording, or a recording the reader cannot use.
    MissingExtra
        When the reader's optional package is not installed.
    """
    from throwcli.errors import InputError
    from throwcli.io.containers.rosbag import bag_root

    source = Path(source)
    if source.is_file() and source.suffix.lower() == ".mcap":
        from throwcli.io.containers.mcap import read_mcap

        return read_mcap(source, left_topic, right_topic, rectified)
    if bag_root(source) is not None:
        from throwcli.io.containers.rosbag import read_bag

        return read_bag(source, left_topic, right_topic, rectified)
    if source.is_dir():
        from throwcli.io.containers.video import read_video_pair

        return read_video_pair(source, VIDEO_SUFFIXES, video_reader, bayer)
    if not source.exists():
        raise InputError(source, "not found")
    raise InputError(source, "not a recording throwcli reads (an .mcap file, a ROS .bag, a ROS 2 bag folder with metadata.yaml, "
                             "or a folder with left.<video> and right.<video>)")
