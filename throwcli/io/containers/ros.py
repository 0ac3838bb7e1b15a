"""What every ROS reader shares (MCAP, ROS 1 bags, ROS 2 sqlite3 bags): topic choice, the
header stamp, and the assembly of decoded ``Image`` / ``CompressedImage`` / ``CameraInfo``
messages into a :class:`~throwcli.io.containers.recording.Recording`.

A reader only iterates its container and hands each decoded message to a
:class:`RosCollector`; decoding of the image bytes (:mod:`throwcli.io.containers.images`) and
CameraInfo -> calibration (:mod:`throwcli.io.containers.camerainfo`) happen once, here.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from throwcli.errors import InputError
from throwcli.io.containers.camerainfo import stereo_from_infos
from throwcli.io.containers.images import image_from_compressed, image_from_ros
from throwcli.io.containers.recording import CameraStream, Recording

#: message types read as camera images (ROS 2 names; ROS 1 bags' types map onto these)
IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
INFO_TYPE = "sensor_msgs/msg/CameraInfo"


def stamp_ns(msg) -> int:
    """The message header's stamp, integer ns (ROS 1 ``secs/nsecs`` and ROS 2 ``sec/nanosec``)."""
    st = msg.header.stamp
    sec = getattr(st, "sec", None)
    if sec is None:
        sec = st.secs
    nsec = getattr(st, "nanosec", None)
    if nsec is None:
        nsec = st.nsecs
    return int(sec) * 1_000_000_000 + int(nsec)


def pick_topic(path: Path, topics: dict[str, str], given: str | None, cam: str) -> str:
    """The image topic of camera ``cam``: ``given`` (checked), else the one image topic whose
    name contains ``cam``.

    Raises
    ------
    InputError
        A given topic that is not an image topic, or no / several candidates.
    """
    images = sorted(t for t, s in topics.items() if s in IMAGE_TYPES)
    if given is not None:
        if topics.get(given) not in IMAGE_TYPES:
            raise InputError(path, f"topic {given!r} is not an image topic (image topics: {', '.join(images) or 'none'})")
        return given
    found = [t for t in images if cam in t.lower()]
    if len(found) != 1:
        raise InputError(path, f"{len(found)} image topics name '{cam}' ({', '.join(found) or 'none'}): choose one with --{cam}-topic")
    return found[0]


def info_topic(topics: dict[str, str], image_topic: str) -> str | None:
    """The one CameraInfo topic in the image topic's namespace, or None."""
    ns = image_topic.rsplit("/", 1)[0]
    infos = [t for t, s in topics.items() if s == INFO_TYPE and t.rsplit("/", 1)[0] == ns]
    return infos[0] if len(infos) == 1 else None


def choose_topics(path: Path, topics: dict[str, str], left_topic: str | None, right_topic: str | None) -> tuple[dict[str, str], dict[str, str | None]]:
    """Image topic and CameraInfo topic (or None) per camera (see :func:`pick_topic`)."""
    chosen = {"left": pick_topic(path, topics, left_topic, "left"), "right": pick_topic(path, topics, right_topic, "right")}
    if chosen["left"] == chosen["right"]:
        raise InputError(path, f"left and right are the same topic {chosen['left']!r}")
    return chosen, {cam: info_topic(topics, t) for cam, t in chosen.items()}


class RosCollector:
    """Collects one recording's decoded messages; :meth:`finish` makes the Recording.

    Parameters
    ----------
    path : Path
        The container (named in errors).
    chosen : dict
        Camera -> image topic.
    infos : dict
        Camera -> CameraInfo topic or None.
    """

    def __init__(self, path: Path, chosen: dict[str, str], infos: dict[str, str | None]):
        self.path = Path(path)
        self.chosen = chosen
        self.by_image = {t: cam for cam, t in chosen.items()}
        self.by_info = {t: cam for cam, t in infos.items() if t is not None}
        self.infos: dict[str, object] = {}
        self.rois: dict[str, dict[int, tuple[int, int]]] = {cam: {} for cam in chosen}
        self.raw: dict[str, list[tuple[int, np.ndarray]]] = {cam: [] for cam in chosen}

    @property
    def topics(self) -> list[str]:
        """The topics to read."""
        return list(self.by_image) + list(self.by_info)

    def add(self, topic: str, msgtype: str, msg) -> None:
        """One decoded message of ``topic`` (type name ``msgtype``).

        Raises
        ------
        InputError
            An image that does not decode, naming the topic and the stamp.
        """
        if topic in self.by_info:
            cam = self.by_info[topic]
            self.infos.setdefault(cam, msg)
            roi = msg.roi
            if int(roi.width) > 0 and int(roi.height) > 0:
                self.rois[cam][stamp_ns(msg)] = (int(roi.x_offset), int(roi.y_offset))
            return
        if topic not in self.by_image:
            return
        try:
            img = image_from_compressed(msg) if msgtype.endswith("CompressedImage") else image_from_ros(msg)
        except ValueError as exc:
            raise InputError(self.path, str(exc), f"topic {topic} stamp {stamp_ns(msg)} ns") from None
        self.raw[self.by_image[topic]].append((stamp_ns(msg), img))

    def finish(self, rectified: bool = False) -> Recording:
        """The Recording: times in s from the first left stamp, crops from CameraInfo rois, the
        calibration from both cameras' CameraInfo (a warning, not an error, where it is unusable).

        Raises
        ------
        InputError
            Fewer than two images on a topic, two images with one stamp, a cropped stream
            without a roi for an image.
        """
        path, chosen = self.path, self.chosen
        for cam, items in self.raw.items():
            if len(items) < 2:
                raise InputError(path, f"topic {chosen[cam]!r} has {len(items)} image messages (at least 2 needed)")
            items.sort(key=lambda x: x[0])
        # seconds from the first left stamp, the difference taken in integer ns (a float of a
        # Unix time in seconds keeps only ~0.2 us)
        t_ref = self.raw["left"][0][0]
        streams = {}
        for cam, items in self.raw.items():
            st = np.array([s for s, _ in items], dtype=np.int64)
            if np.any(np.diff(st) <= 0):
                k = int(np.flatnonzero(np.diff(st) <= 0)[0]) + 1
                raise InputError(path, f"two images with the same header stamp {st[k]} ns", f"topic {chosen[cam]}")
            s = streams[cam] = CameraStream()
            s.times = [float(v) / 1e9 for v in (st - t_ref)]
            s.images = [img for _, img in items]
            rois = self.rois[cam]
            if rois:
                missing = [int(v) for v in st if int(v) not in rois]
                if missing:
                    raise InputError(path, f"no CameraInfo roi with the stamp of image {missing[0]} ns (cropped stream)", f"topic {chosen[cam]}")
                s.offsets = [rois[int(v)] for v in st]
        rec = Recording(path, streams["left"], streams["right"])
        if any(img.dtype == np.uint16 for s in streams.values() for img in s.images[:1]):
            rec.bit_depth = 16
        if "left" in self.infos and "right" in self.infos:
            try:
                rec.calibration = stereo_from_infos(self.infos["left"], self.infos["right"], rectified)
            except ValueError as exc:
                rec.warnings.append(f"{path}: CameraInfo not used ({exc})")
        return rec
