"""ROS 2 recordings in MCAP files (``sensor_msgs/Image`` or ``CompressedImage`` per camera, with
``CameraInfo``): reader and writer, through the optional ``mcap-ros2-support`` package.

The frame time is the message header's stamp (the driver's capture stamp), not the
recorder's log time. A CameraInfo whose ``roi`` has a size marks the images with the same
stamp as crops at (``roi.x_offset``, ``roi.y_offset``) of the camera frame.
"""

from __future__ import annotations

import struct
from pathlib import Path

from throwcli.errors import InputError
from throwcli.io.containers.images import header, ros_image
from throwcli.io.containers.recording import CameraStream, MissingExtra, Recording
from throwcli.io.containers.ros import RosCollector, choose_topics

_HEADER = """std_msgs/Header header
"""
_DEPS = """================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
"""
IMAGE_MSGDEF = _HEADER + """uint32 height
uint32 width
string encoding
uint8 is_bigendian
uint32 step
uint8[] data
""" + _DEPS
INFO_MSGDEF = _HEADER + """uint32 height
uint32 width
string distortion_model
float64[] d
float64[9] k
float64[9] r
float64[12] p
uint32 binning_x
uint32 binning_y
sensor_msgs/RegionOfInterest roi
""" + _DEPS + """================================================================================
MSG: sensor_msgs/RegionOfInterest
uint32 x_offset
uint32 y_offset
uint32 height
uint32 width
bool do_rectify
"""


def _need():
    try:
        import mcap_ros2.decoder  # noqa: F401
    except ImportError:
        raise MissingExtra("containers", "mcap-ros2-support") from None


def _topics(path: Path) -> dict[str, str]:
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    try:
        with path.open("rb") as fh:
            summary = make_reader(fh).get_summary()
    except (McapError, ValueError, EOFError, struct.error) as exc:
        raise InputError(path, f"not a readable MCAP file ({exc})") from None
    if summary is None:
        raise InputError(path, "MCAP file without a summary (unfinished recording?)")
    return {ch.topic: summary.schemas[ch.schema_id].name for ch in summary.channels.values() if ch.schema_id in summary.schemas}


def read_mcap(path: Path, left_topic: str | None = None, right_topic: str | None = None, rectified: bool = False) -> Recording:
    """Read both cameras of a ROS 2 MCAP file (see the module docstring).

    Raises
    ------
    MissingExtra
        Without ``mcap-ros2-support``.
    InputError
        An unreadable file, no or ambiguous image topics, an image that does not decode
        (naming the topic and the message's stamp), stamps that do not increase.
    """
    _need()
    from mcap.exceptions import McapError
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    path = Path(path)
    topics = _topics(path)
    col = RosCollector(path, *choose_topics(path, topics, left_topic, right_topic))
    try:
        fh = path.open("rb")
    except OSError as exc:
        raise InputError(path, f"cannot read the file ({exc.strerror or exc})") from None
    try:
        reader = make_reader(fh, decoder_factories=[DecoderFactory()])
        for schema, channel, _, msg in reader.iter_decoded_messages(topics=col.topics):
            col.add(channel.topic, schema.name, msg)
    except InputError:
        raise
    except (McapError, ValueError, EOFError, struct.error, IndexError) as exc:  # damaged chunks, bad CDR
        raise InputError(path, f"cannot read the messages ({type(exc).__name__}: {exc})") from None
    finally:
        fh.close()
    return col.finish(rectified)


def write_mcap(path: Path, left: CameraStream, right: CameraStream, infos: tuple[dict, dict] | None = None,
               topics: tuple[str, str] = ("/stereo/left/image_raw", "/stereo/right/image_raw"), t0_ns: int = 1_700_000_000_000_000_000) -> Path:
    """Write two camera streams as a ROS 2 MCAP file (mono8 / mono16 ``Image`` messages; with
    ``infos`` a ``CameraInfo`` per image, its roi the crop offsets where the stream has them).

    Parameters
    ----------
    path : Path
    left, right : CameraStream
        Times in seconds from ``t0_ns``.
    infos : (dict, dict), optional
        CameraInfo fields (:func:`throwcli.io.containers.camerainfo.infos_from_stereo`).
    topics : (str, str)
    t0_ns : int
        The stamp of time 0, ns since the Unix epoch.
    """
    _need()
    from mcap_ros2.writer import Writer

    with Path(path).open("wb") as fh:
        w = Writer(fh)
        s_img = w.register_msgdef("sensor_msgs/msg/Image", IMAGE_MSGDEF)
        s_info = w.register_msgdef("sensor_msgs/msg/CameraInfo", INFO_MSGDEF)
        for cam, stream, topic, info in (("left", left, topics[0], infos[0] if infos else None),
                                         ("right", right, topics[1], infos[1] if infos else None)):
            frame_id = f"{cam}_camera"
            for k, (t, img) in enumerate(zip(stream.times, stream.images)):
                ns = t0_ns + round(t * 1e9)
                w.write_message(topic, s_img, ros_image(img, ns, frame_id), log_time=ns, publish_time=ns, sequence=k)
                if info is not None:
                    off = stream.offsets[k] if stream.offsets is not None else (0, 0)
                    h, wd = img.shape
                    roi = {"x_offset": off[0], "y_offset": off[1], "height": h if stream.offsets is not None else 0,
                           "width": wd if stream.offsets is not None else 0, "do_rectify": False}
                    msg = {"header": header(ns, frame_id), **info, "binning_x": 0, "binning_y": 0, "roi": roi}
                    w.write_message(topic.rsplit("/", 1)[0] + "/camera_info", s_info, msg, log_time=ns, publish_time=ns, sequence=k)
        w.finish()
    return Path(path)
