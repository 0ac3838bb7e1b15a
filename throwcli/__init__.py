"""throwcli: ball detection, stereo localisation and k-NN flight prediction for Transport-by-Throwing."""

import os as _os


def _bound_opencv() -> None:
    # OpenCV reads these once, when cv2 is first imported, and every throwcli module that uses
    # cv2 imports this package first: images of any format are then bounded by OpenCV itself
    # as well as by io.images' header checks, and OpenCV's own log lines (e.g. imdecode_'s
    # "[ERROR:0@...]") stay off stderr, where throwcli reports the problem as one line
    from throwcli.config import MAX_IMAGE_PIXELS, MAX_IMAGE_SIDE_PX

    for name, bound in (
        ("OPENCV_IO_MAX_IMAGE_WIDTH", MAX_IMAGE_SIDE_PX),
        ("OPENCV_IO_MAX_IMAGE_HEIGHT", MAX_IMAGE_SIDE_PX),
        ("OPENCV_IO_MAX_IMAGE_PIXELS", MAX_IMAGE_PIXELS),
    ):
        raw = _os.environ.get(name, "")
        # a stricter bound set by the user stays
        if not (raw.isdigit() and 0 < int(raw) <= bound):
            _os.environ[name] = str(bound)
    _os.environ.setdefault("OPENCV_LOG_LEVEL", "SILENT")


_bound_opencv()

__version__ = "0.1.0"
