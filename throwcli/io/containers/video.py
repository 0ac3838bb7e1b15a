"""Video files, one per camera (``left.<suffix>``, ``right.<suffix>``), through PyAV (optional,
``av``: each frame's pts in the stream's time base) or OpenCV's video reader (each frame's
``CAP_PROP_POS_MSEC``): the presentation time is the frame's timestamp.

Grey streams keep their bits (``gray16le`` FFV1: uint16; through OpenCV unconverted,
``CAP_PROP_CONVERT_RGB`` off); colour streams are read as grey with OpenCV's weights; a
Bayer stream (PyAV's ``bayer_*`` formats, or grey frames declared ``bayer=PATTERN``) is
demosaiced as the ROS readers do. Full frames only (a video has no crop offsets). A lossless codec (FFV1, PNG in MKV) keeps detection exact; a lossy one
(MJPG, H.264) moves the detected centres by its compression error.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from throwcli.errors import InputError
from throwcli.io.containers.recording import CameraStream, MissingExtra, Recording
from throwcli.io.timebase import clock_model

#: the coarsest time base of a video container (Matroska's default, 1 ms)
VIDEO_TIME_QUANTUM_S = 1e-3


def _find(folder: Path, cam: str, suffixes: tuple[str, ...]) -> Path:
    found = [p for p in sorted(folder.iterdir()) if p.stem == cam and p.suffix.lower() in suffixes]
    if len(found) != 1:
        raise InputError(folder, f"{len(found)} {cam} videos ({cam}.<{'|'.join(s.lstrip('.') for s in suffixes)}>); one is needed")
    return found[0]


#: video readers: PyAV (the container's own timestamps, every pixel format) or OpenCV's
VIDEO_READERS = ("auto", "pyav", "opencv")


def _check_times(path: Path, t: np.ndarray) -> None:
    if np.any(np.diff(t) <= 0):
        k = int(np.flatnonzero(np.diff(t) <= 0)[0]) + 1
        raise InputError(path, f"frame times do not increase ({t[k]:.6f} s after {t[k - 1]:.6f} s)", f"frame {k}")


def _read_pyav(path: Path, bayer: str | None) -> tuple[CameraStream, float, float]:
    """Frames and pts times through PyAV; also the stream's time base (s) and declared rate."""
    import av
    import cv2

    from throwcli.io.containers.images import bayer_to_grey

    s = CameraStream()
    try:
        container = av.open(str(path))
    except (av.error.FFmpegError, OSError) as exc:
        raise InputError(path, f"not a video PyAV can open ({exc})") from None
    try:
        if not container.streams.video:
            raise InputError(path, "has no video stream")
        vs = container.streams.video[0]
        tb = vs.time_base
        rate = float(vs.average_rate or 0.0)
        for k, frame in enumerate(container.decode(vs)):
            if frame.pts is None:
                raise InputError(path, "a frame without a presentation time", f"frame {k}")
            s.times.append(float(frame.pts * tb))
            fmt = frame.format.name
            if fmt in ("gray", "gray16le", "gray16be", "gray10le", "gray12le", "gray14le", "gray10be", "gray12be", "gray14be"):
                img = frame.to_ndarray()
                depth = 8 if fmt == "gray" else int(fmt[4:6])
            elif fmt.startswith("bayer_"):
                # the pattern is in the format's name: bayer_rggb8, bayer_rggb16le, ...
                img, depth = bayer_to_grey(frame.to_ndarray(), fmt[6:10]), 16 if "16" in fmt else 8
            else:  # colour (yuv, rgb): grey with OpenCV's weights, as the OpenCV path
                img, depth = cv2.cvtColor(frame.to_ndarray(format="bgr24"), cv2.COLOR_BGR2GRAY), 8
            if bayer is not None and not fmt.startswith("bayer_"):
                img = bayer_to_grey(img, bayer)
            s.images.append(np.ascontiguousarray(img))
            s.bit_depth = depth if depth > 8 else s.bit_depth
    except InputError:
        raise
    except (av.error.FFmpegError, ValueError) as exc:
        raise InputError(path, f"cannot decode the video ({type(exc).__name__}: {exc})", f"frame {len(s.images)}") from None
    finally:
        container.close()
    return s, float(tb) if tb else VIDEO_TIME_QUANTUM_S, rate


def _read_opencv(path: Path, bayer: str | None) -> tuple[CameraStream, float, float]:
    """Frames and times (``CAP_PROP_POS_MSEC``) through OpenCV, keeping 16-bit grey frames."""
    import cv2

    from throwcli.io.containers.images import bayer_to_grey

    def open_(raw: bool):
        params = [cv2.CAP_PROP_CONVERT_RGB, 0] if raw else []
        cap = cv2.VideoCapture(str(path), cv2.CAP_ANY, params)
        if not cap.isOpened():
            raise InputError(path, "not a video OpenCV can open")
        return cap

    # unconverted first: a grey (8 or 16 bit) stream comes as it is; anything else (the
    # raw bytes of a YUV frame) is read again through OpenCV's BGR conversion
    cap = open_(True)
    size = (int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)), int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)))
    ok, first = cap.read()
    if not (ok and first.ndim == 2 and first.shape == size and first.dtype in (np.uint8, np.uint16)):
        cap.release()
        cap = open_(False)
    else:
        cap.release()
        cap = open_(True)
    s = CameraStream()
    rate = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
    try:
        while True:
            ok, frame = cap.read()
            if not ok:
                break
            # the time of the frame just decoded
            s.times.append(float(cap.get(cv2.CAP_PROP_POS_MSEC)) / 1000.0)
            img = cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY) if frame.ndim == 3 else frame
            if bayer is not None:
                img = bayer_to_grey(img, bayer)
            s.images.append(img)
            if img.dtype == np.uint16:
                s.bit_depth = 16
    finally:
        cap.release()
    return s, VIDEO_TIME_QUANTUM_S, rate


def read_video(path: Path, reader: str = "auto", bayer: str | None = None) -> CameraStream:
    """Every frame of a video as grey uint8 (uint16 for a 16-bit stream, bits kept) with its
    presentation time, s.

    Parameters
    ----------
    path : Path
    reader : {"auto", "pyav", "opencv"}
        ``auto``: PyAV where it is installed (the container's own timestamps), else OpenCV.
    bayer : {"rggb", "bggr", "gbrg", "grbg"}, optional
        The frames are a raw Bayer mosaic stored as grey: demosaiced as the ROS readers do.

    Raises
    ------
    InputError
        A file that cannot be opened, without frames, or whose times do not increase.
    MissingExtra
        ``reader="pyav"`` without PyAV.
    """
    if reader not in VIDEO_READERS:
        raise ValueError(f"reader must be one of {VIDEO_READERS}, got {reader!r}")
    use_av = reader == "pyav"
    if reader == "auto" or use_av:
        try:
            import av  # the optional reader: its presence decides
        except ImportError:
            if use_av:
                raise MissingExtra("containers", "av") from None
        else:
            del av
            use_av = True
    if use_av:
        s, quantum, nominal_fps = _read_pyav(Path(path), bayer)
    else:
        s, quantum, nominal_fps = _read_opencv(Path(path), bayer)
    if len(s.images) < 2:
        raise InputError(path, f"{len(s.images)} frames decoded (at least 2 needed)")
    t = np.array(s.times)
    _check_times(path, t)
    # Matroska keeps times in whole milliseconds by default: at 110 fps that is up to 0.5 ms
    # (5 mm at 10 m/s) of error per frame. Stamps that a constant rate explains to within
    # half the time base are replaced by the rate (the robust clock of io/timebase.py);
    # others (a variable frame rate, a dropout, real jittered stamps) are kept as they are.
    # The stream's declared rate first (exact where the container states it), else the fit.
    if quantum < 1e-4:  # a fine time base (MP4's us): the stamps are what the recorder wrote
        return s
    k = np.arange(len(t))
    models = []
    if nominal_fps > 0:
        models.append((nominal_fps, float(np.median(t - k / nominal_fps)) + k / nominal_fps))
    clock = clock_model(t)
    if clock is not None and clock.gaps == 0:
        models.append((1.0 / clock.period, clock.offset + clock.period * clock.count))
    for fps, model in models:
        if np.max(np.abs(t - model)) <= 0.5 * quantum + 1e-9:
            s.times = list(model - model[0] + t[0])
            s.clock_fps = fps
            s.time_quantum = quantum
            break
    return s


def read_video_pair(folder: Path, suffixes: tuple[str, ...], reader: str = "auto", bayer: str | None = None) -> Recording:
    """The two cameras' videos of a folder (see the module docstring and :func:`read_video`)."""
    folder = Path(folder)
    rec = Recording(folder, read_video(_find(folder, "left", suffixes), reader, bayer),
                    read_video(_find(folder, "right", suffixes), reader, bayer))
    depths = {s.bit_depth for s in (rec.left, rec.right)}
    if len(depths) > 1:
        raise InputError(folder, f"the left video has {rec.left.bit_depth or 8}-bit frames, the right {rec.right.bit_depth or 8}-bit")
    rec.bit_depth = depths.pop()
    for cam in ("left", "right"):
        s = rec.stream(cam)
        if s.clock_fps is not None:
            rec.warnings.append(f"{folder}: {cam} frame times fit a constant {s.clock_fps:.4f} fps to within the container's "
                                f"time base ({s.time_quantum * 1e3:g} ms): the constant rate is used")
    return rec


def write_video(path: Path, stream: CameraStream, fps: float, fourcc: str = "FFV1") -> Path:
    """Write grey frames as a constant-rate video (for tests and the simulator's sessions)."""
    import cv2

    h, w = stream.images[0].shape
    out = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), float(fps), (w, h), isColor=True)
    if not out.isOpened():
        raise InputError(path, f"OpenCV cannot write {fourcc} video here")
    try:
        for img in stream.images:
            out.write(cv2.cvtColor(img, cv2.COLOR_GRAY2BGR))
    finally:
        out.release()
    return Path(path)


def write_video_av(path: Path, stream: CameraStream, codec: str = "ffv1") -> Path:
    """Write grey frames (uint8, or uint16 as ``gray16le``) with their own times as a video
    through PyAV, pts in microseconds (MP4 keeps them; Matroska rounds them to 1 ms).

    Parameters
    ----------
    path : Path
        ``.mp4`` or ``.mkv``.
    stream : CameraStream
        Times in s from 0 (increasing).
    codec : str
        A lossless codec that takes grey frames (``ffv1``).

    Raises
    ------
    MissingExtra
        Without PyAV.
    """
    from fractions import Fraction

    try:
        import av
    except ImportError:
        raise MissingExtra("containers", "av") from None
    tb = Fraction(1, 1_000_000)
    h, w = stream.images[0].shape
    wide = stream.images[0].dtype == np.uint16
    fmt = "gray16le" if wide else "gray"
    with av.open(str(path), "w") as out:
        vs = out.add_stream(codec)
        vs.width, vs.height, vs.pix_fmt = w, h, fmt
        vs.codec_context.time_base = tb
        vs.time_base = tb
        for t, img in zip(stream.times, stream.images):
            frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(img), format=fmt)
            frame.pts = round(t * 1e6)
            frame.time_base = tb
            for packet in vs.encode(frame):
                out.mux(packet)
        for packet in vs.encode():
            out.mux(packet)
    return Path(path)
