"""A recording read from a container, and the flight folder written from it."""

from __future__ import annotations

import shutil
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from throwcli.camera import StereoCalibration
from throwcli.errors import InputError
from throwcli.io.containers.extra import MissingExtra  # noqa: F401 (re-exported)
from throwcli.io.timestamps import write_timestamps

_CAMERAS = ("left", "right")


@dataclass
class CameraStream:
    """One camera's frames: mid-exposure (or header) times, s, and images (grey uint8 or uint16)."""

    times: list[float] = field(default_factory=list)
    images: list[np.ndarray] = field(default_factory=list)
    #: per frame (x_offset, y_offset) of a crop (CameraInfo roi), or None for full frames
    offsets: list[tuple[int, int]] | None = None
    #: the constant rate that replaced quantised container times (None: the times as read)
    clock_fps: float | None = None
    #: the container's time base, s, where the constant rate replaced its times
    time_quantum: float | None = None
    #: significant bits of uint16 frames (None: 8-bit)
    bit_depth: int | None = None


@dataclass
class Recording:
    """Both cameras' streams, and what the container says about the cameras."""

    source: Path
    left: CameraStream
    right: CameraStream
    #: from CameraInfo where the container has it
    calibration: StereoCalibration | None = None
    #: significant bits of 16-bit images (None: 8-bit)
    bit_depth: int | None = None
    warnings: list[str] = field(default_factory=list)

    def stream(self, cam: str) -> CameraStream:
        return self.left if cam == "left" else self.right


def pair_frames(t_left: np.ndarray, t_right: np.ndarray) -> list[tuple[int, int]]:
    """Pairs (left index, right index) of frames of the two cameras: each left frame with the
    right frame nearest in time, within half the left camera's median frame period, each
    right frame used once (in time order)."""
    t_left = np.asarray(t_left, dtype=np.float64)
    t_right = np.asarray(t_right, dtype=np.float64)
    if len(t_left) < 2 or len(t_right) < 1:
        return [(0, 0)] if len(t_left) and len(t_right) else []
    half = 0.5 * float(np.median(np.diff(t_left)))
    pairs, last = [], -1
    for i, t in enumerate(t_left):
        j = int(np.clip(np.searchsorted(t_right, t), 0, len(t_right) - 1))
        if j > 0 and abs(t_right[j - 1] - t) < abs(t_right[j] - t):
            j -= 1
        if abs(t_right[j] - t) < half and j > last:
            pairs.append((i, j))
            last = j
    return pairs


def write_flight_folder(rec: Recording, out: Path, calibration: Path | None = None, sync: str | float | None = None) -> Path:
    """Write a recording as a flight folder (PNG frames, lossless; ``timestamps.csv``;
    ``offsets.csv`` for cropped streams; ``flight.toml``; the calibration).

    Parameters
    ----------
    rec : Recording
    out : Path
        The flight folder (created; must not hold a flight already).
    calibration : Path, optional
        A calibration file to use (copied); default: the container's CameraInfo.
    sync : str or float, optional
        flight.toml's ``sync`` (default: not written, the stamps taken as one clock).

    Returns
    -------
    Path

    Raises
    ------
    InputError
        No calibration anywhere, no frame pair, or an output folder that holds a flight.
    """
    import cv2

    from throwcli.io.atomic import write_csv, write_text
    from throwcli.io.calibration import save_calibration

    out = Path(out)
    if (out / "flight.toml").exists():
        raise InputError(out, "already holds a flight (flight.toml): choose another --out")
    if calibration is None and rec.calibration is None:
        raise InputError(rec.source, "has no CameraInfo for both cameras: give the calibration (--calibration FILE)")
    pairs = pair_frames(np.array(rec.left.times), np.array(rec.right.times))
    if len(pairs) < 2:
        raise InputError(rec.source, f"fewer than two frame pairs ({len(rec.left.times)} left, {len(rec.right.times)} right frames)")
    for cam in _CAMERAS:
        (out / cam).mkdir(parents=True, exist_ok=True)
    stamps = {c: np.empty(len(pairs)) for c in _CAMERAS}
    offsets = []
    for k, ij in enumerate(pairs):
        for cam, idx in zip(_CAMERAS, ij):
            s = rec.stream(cam)
            ok = cv2.imwrite(str(out / cam / f"{k:06d}.png"), s.images[idx])
            if not ok:
                raise InputError(out / cam, f"cannot write frame {k}")
            stamps[cam][k] = s.times[idx]
            if s.offsets is not None:
                offsets.append({"frame": k, "camera": cam, "x_offset": s.offsets[idx][0], "y_offset": s.offsets[idx][1]})
    t0 = stamps["left"][0]
    write_timestamps(out / "timestamps.csv", {c: stamps[c] - t0 for c in _CAMERAS})
    if offsets:
        import pandas as pd

        write_csv(pd.DataFrame(offsets), out / "offsets.csv")
    if calibration is not None:
        cal_name = Path(calibration).name
        shutil.copyfile(calibration, out / cal_name)
    else:
        cal_name = "calibration.yaml"
        save_calibration(out / cal_name, rec.calibration)
    fps = 1.0 / float(np.median(np.diff(stamps["left"])))
    lines = [f"# imported by throwcli import from {rec.source.name}", f"fps = {fps!r}", f'calibration = "{cal_name}"',
             f"frames = {len(pairs)}"]
    if rec.bit_depth is not None:
        lines.append(f"bit_depth = {int(rec.bit_depth)}")
    if sync is not None:
        lines.append(f'sync = "{sync}"' if isinstance(sync, str) else f"sync = {float(sync)!r}")
    write_text("\n".join(lines) + "\n", out / "flight.toml")
    return out
