"""Frames of ROS messages and video files as grey images: encodings, Bayer demosaicing, 16 bits."""

from __future__ import annotations

import numpy as np

#: ROS ``sensor_msgs/Image`` encodings read, and OpenCV's conversion of each to grey
_BAYER = {"bayer_rggb8": "COLOR_BayerRG2GRAY", "bayer_bggr8": "COLOR_BayerBG2GRAY", "bayer_gbrg8": "COLOR_BayerGB2GRAY",
          "bayer_grbg8": "COLOR_BayerGR2GRAY", "bayer_rggb16": "COLOR_BayerRG2GRAY", "bayer_bggr16": "COLOR_BayerBG2GRAY",
          "bayer_gbrg16": "COLOR_BayerGB2GRAY", "bayer_grbg16": "COLOR_BayerGR2GRAY"}
ENCODINGS = ("mono8", "mono16", "8UC1", "16UC1", "rgb8", "bgr8", "rgba8", "bgra8", *_BAYER)


#: Bayer patterns (the first 2x2 cell, row by row)
BAYER_PATTERNS = ("rggb", "bggr", "gbrg", "grbg")


def bayer_to_grey(img: np.ndarray, pattern: str) -> np.ndarray:
    """A raw Bayer mosaic (uint8 or uint16, one channel) demosaiced to grey, as ROS's
    ``bayer_<pattern>8`` / ``16`` images are.

    Raises
    ------
    ValueError
        An unknown pattern, or an image that is not one channel.
    """
    import cv2

    if pattern not in BAYER_PATTERNS:
        raise ValueError(f"Bayer pattern {pattern!r} is not known (known: {', '.join(BAYER_PATTERNS)})")
    if img.ndim != 2:
        raise ValueError(f"a Bayer mosaic has one channel, got shape {img.shape}")
    return cv2.cvtColor(np.ascontiguousarray(img), getattr(cv2, _BAYER[f"bayer_{pattern}8"]))


def image_from_ros(msg) -> np.ndarray:
    """A ``sensor_msgs/Image`` as a grey uint8 or uint16 array.

    Raises
    ------
    ValueError
        For an encoding outside :data:`ENCODINGS` or a data size that does not match.
    """
    import cv2

    enc = msg.encoding
    if enc not in ENCODINGS:
        raise ValueError(f"image encoding {enc!r} is not read (known: {', '.join(ENCODINGS)})")
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    wide = enc.endswith("16") or enc == "16UC1"
    chans = 4 if enc in ("rgba8", "bgra8") else 3 if enc in ("rgb8", "bgr8") else 1
    bpp = (2 if wide else 1) * chans
    data = np.frombuffer(bytes(msg.data), dtype=np.uint8)
    if step < w * bpp or data.size < step * h:
        raise ValueError(f"{enc} image {w}x{h} with step {step} needs {step * h} bytes, got {data.size}")
    rows = data[: step * h].reshape(h, step)[:, : w * bpp]
    if wide:
        img = rows.copy().view(">u2" if msg.is_bigendian else "<u2").astype(np.uint16).reshape(h, w, chans)
    else:
        img = rows.reshape(h, w, chans)
    if enc in _BAYER:
        return bayer_to_grey(img[:, :, 0], enc[6:10])
    if chans == 1:
        return np.ascontiguousarray(img[:, :, 0])
    code = {"rgb8": cv2.COLOR_RGB2GRAY, "bgr8": cv2.COLOR_BGR2GRAY, "rgba8": cv2.COLOR_RGBA2GRAY, "bgra8": cv2.COLOR_BGRA2GRAY}[enc]
    return cv2.cvtColor(np.ascontiguousarray(img), code)


def image_from_compressed(msg) -> np.ndarray:
    """A ``sensor_msgs/CompressedImage`` (PNG, JPEG, ... as OpenCV decodes) as grey, keeping 16 bits."""
    import cv2

    img = cv2.imdecode(np.frombuffer(bytes(msg.data), dtype=np.uint8), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise ValueError(f"compressed image ({msg.format!r}) does not decode")
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGRA2GRAY if img.shape[2] == 4 else cv2.COLOR_BGR2GRAY)
    return img


def ros_image(img: np.ndarray, stamp_ns: int, frame_id: str) -> dict:
    """A grey uint8 / uint16 array as a ``sensor_msgs/Image`` message dict (mono8 / mono16)."""
    wide = img.dtype == np.uint16
    h, w = img.shape
    return {"header": header(stamp_ns, frame_id), "height": h, "width": w, "encoding": "mono16" if wide else "mono8",
            "is_bigendian": 0, "step": w * (2 if wide else 1), "data": np.ascontiguousarray(img).astype("<u2" if wide else np.uint8).tobytes()}


def header(stamp_ns: int, frame_id: str) -> dict:
    """A ``std_msgs/Header`` dict."""
    return {"stamp": {"sec": int(stamp_ns // 1_000_000_000), "nanosec": int(stamp_ns % 1_000_000_000)}, "frame_id": frame_id}
