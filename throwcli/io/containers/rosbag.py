"""ROS 1 bags (``.bag``) and ROS 2 bags (a folder with ``metadata.yaml`` and sqlite3 ``.db3``
or ``.mcap`` storage) through the optional pure-Python ``rosbags`` package: reader and writer.

The messages are the same as in an MCAP file (``sensor_msgs/Image`` or ``CompressedImage`` per
camera, ``CameraInfo`` beside it) and are assembled by the one ROS path
(:class:`~throwcli.io.containers.ros.RosCollector`): the frame time is the header stamp, a
CameraInfo roi marks crops, both CameraInfos give the calibration. ROS 1's CameraInfo
spells its arrays ``D K R P``; :mod:`~throwcli.io.containers.camerainfo` reads both spellings.
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

from throwcli.errors import InputError
from throwcli.io.containers.recording import CameraStream, MissingExtra, Recording
from throwcli.io.containers.ros import INFO_TYPE, RosCollector, choose_topics


def _need():
    try:
        import rosbags.highlevel  # noqa: F401
    except ImportError:
        raise MissingExtra("containers", "rosbags") from None


def bag_root(source: Path) -> Path | None:
    """The bag that ``source`` names (a ``.bag`` file; a ROS 2 bag folder with
    ``metadata.yaml``, or its ``.db3`` file or ``metadata.yaml``), or None when it is none."""
    source = Path(source)
    if source.is_file() and source.suffix.lower() == ".bag":
        return source
    if source.is_dir() and (source / "metadata.yaml").is_file():
        return source
    if source.is_file() and (source.suffix.lower() == ".db3" or source.name == "metadata.yaml") and (source.parent / "metadata.yaml").is_file():
        return source.parent
    return None


def read_bag(path: Path, left_topic: str | None = None, right_topic: str | None = None, rectified: bool = False) -> Recording:
    """Read both cameras of a ROS 1 or ROS 2 bag (see the module docstring).

    Parameters
    ----------
    path : Path
        A ``.bag`` file or a ROS 2 bag folder (or its ``.db3`` / ``metadata.yaml``).
    left_topic, right_topic : str, optional
        Image topics (default: the one image topic naming ``left`` / ``right``).
    rectified : bool
        The image topics are rectified: CameraInfo's P, no distortion.

    Raises
    ------
    MissingExtra
        Without ``rosbags``.
    InputError
        Not a bag, an unreadable bag, no or ambiguous image topics, an image that does not
        decode (naming topic and stamp), repeated stamps.
    """
    _need()
    from rosbags.highlevel import AnyReader, AnyReaderError
    from rosbags.rosbag1 import ReaderError as Ros1Error
    from rosbags.rosbag2 import ReaderError as Ros2Error
    from rosbags.typesys import Stores, get_typestore

    path = Path(path)
    root = bag_root(path)
    if root is None:
        raise InputError(path, "not a ROS bag (a .bag file, or a folder with metadata.yaml)")
    bad = (AnyReaderError, Ros1Error, Ros2Error, ValueError, KeyError, EOFError, struct.error, IndexError, OSError)
    # a ROS 2 bag stores no message definitions: the standard ones of a current ROS 2
    default = get_typestore(Stores.ROS2_HUMBLE)
    try:
        with AnyReader([root], default_typestore=default) as reader:
            topics = {c.topic: c.msgtype for c in reader.connections}
            col = RosCollector(root, *choose_topics(root, topics, left_topic, right_topic))
            conns = [c for c in reader.connections if c.topic in col.topics]
            for conn, _, raw in reader.messages(connections=conns):
                col.add(conn.topic, conn.msgtype, reader.deserialize(raw, conn.msgtype))
    except InputError:
        raise
    except bad as exc:
        raise InputError(root, f"cannot read the bag ({type(exc).__name__}: {exc})") from None
    return col.finish(rectified)


def write_bag(path: Path, left: CameraStream, right: CameraStream, infos: tuple[dict, dict] | None = None, version: int = 2,
              topics: tuple[str, str] = ("/stereo/left/image_raw", "/stereo/right/image_raw"),
              t0_ns: int = 1_700_000_000_000_000_000, encoder=None) -> Path:
    """Write two camera streams as a ROS 1 bag (``version=1``, ``path`` a ``.bag`` file) or a
    ROS 2 sqlite3 bag (``version=2``, ``path`` a new folder).

    Parameters
    ----------
    path : Path
    left, right : CameraStream
        Times in seconds from ``t0_ns``.
    infos : (dict, dict), optional
        CameraInfo fields (:func:`throwcli.io.containers.camerainfo.infos_from_stereo`); one
        CameraInfo per image, its roi the crop where the stream has offsets.
    version : 1 or 2
    topics : (str, str)
    t0_ns : int
        The stamp of time 0, ns since the Unix epoch.
    encoder : callable, optional
        ``encoder(img) -> (msgtype, fields)`` with msgtype ``"sensor_msgs/msg/Image"`` (fields
        height, width, encoding, is_bigendian, step, data) or ``".../CompressedImage"``
        (format, data); default mono8 / mono16 Image.
    """
    _need()
    from rosbags.typesys import Stores, get_typestore

    from throwcli.io.containers.images import ros_image

    if version not in (1, 2):
        raise ValueError(f"version must be 1 or 2, got {version!r}")
    store = get_typestore(Stores.ROS1_NOETIC if version == 1 else Stores.ROS2_HUMBLE)
    T = store.types
    Header, Time = T["std_msgs/msg/Header"], T["builtin_interfaces/msg/Time"]

    def header(ns: int, frame_id: str, seq: int):
        stamp = Time(sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000))
        return Header(seq=seq, stamp=stamp, frame_id=frame_id) if version == 1 else Header(stamp=stamp, frame_id=frame_id)

    def image(img):
        if encoder is not None:
            return encoder(img)
        d = ros_image(img, 0, "")
        d.pop("header")
        return "sensor_msgs/msg/Image", d

    def serialize(msg, msgtype):
        return store.serialize_ros1(msg, msgtype) if version == 1 else store.serialize_cdr(msg, msgtype)

    if version == 1:
        from rosbags.rosbag1 import Writer

        writer = Writer(Path(path))
    else:
        from rosbags.rosbag2 import Writer

        writer = Writer(Path(path), version=9)
    conns: dict[tuple[str, str], object] = {}

    def conn(topic, msgtype):
        if (topic, msgtype) not in conns:
            conns[(topic, msgtype)] = writer.add_connection(topic, msgtype, typestore=store)
        return conns[(topic, msgtype)]

    with writer:
        for cam, stream, topic, info in (("left", left, topics[0], infos[0] if infos else None),
                                         ("right", right, topics[1], infos[1] if infos else None)):
            frame_id = f"{cam}_camera"
            for k, (t, img) in enumerate(zip(stream.times, stream.images)):
                ns = t0_ns + round(t * 1e9)
                msgtype, fields = image(img)
                fields = {**fields, "data": np.frombuffer(bytes(fields["data"]), dtype=np.uint8)}
                msg = T[msgtype](header=header(ns, frame_id, k), **fields)
                writer.write(conn(topic, msgtype), ns, serialize(msg, msgtype))
                if info is not None:
                    off = stream.offsets[k] if stream.offsets is not None else (0, 0)
                    h, wd = img.shape[:2]
                    cropped = stream.offsets is not None
                    roi = T["sensor_msgs/msg/RegionOfInterest"](x_offset=off[0], y_offset=off[1], height=h if cropped else 0,
                                                                width=wd if cropped else 0, do_rectify=False)
                    arrays = {name.upper() if version == 1 else name: np.asarray(info[name], dtype=np.float64) for name in "dkrp"}
                    msg = T[INFO_TYPE](header=header(ns, frame_id, k), height=info["height"], width=info["width"],
                                       distortion_model=info["distortion_model"], binning_x=0, binning_y=0, roi=roi, **arrays)
                    writer.write(conn(topic.rsplit("/", 1)[0] + "/camera_info", INFO_TYPE), ns, serialize(msg, INFO_TYPE))
    return Path(path)
