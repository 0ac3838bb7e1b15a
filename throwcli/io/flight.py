"""A recorded flight folder: discovery, validation and per-frame loading.

Flight-level problems (no flight.toml, no offsets.csv, a bad calibration) raise
:class:`InputError`. Frame-level problems (a missing partner image, an unreadable BMP, a
duplicate or bad offsets row, a subimage outside its background) never stop the flight:
they are recorded on the frame, which gets its own row in ``tracks.csv`` with a status word,
and the command reports each one as one line and exits 3 at the end.
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from throwcli import config
from throwcli.camera import StereoCalibration
from throwcli.errors import InputError
from throwcli.io.calibration import load_calibration
from throwcli.io.images import load_grey_bmp
from throwcli.io.table import read_rows
from throwcli.io.tracks import Truth, load_truth

CAMERAS = ("left", "right")


@dataclass
class FrameEntry:
    """What the folder holds for one frame number; ``status`` is None while nothing is wrong."""

    frame: int
    left_path: Path | None = None
    right_path: Path | None = None
    left_offset: tuple[int, int] | None = None
    right_offset: tuple[int, int] | None = None
    status: str | None = None
    message: str | None = None

    def fail(self, status: str, message: str) -> None:
        # the first problem found is the one reported; later ones follow from it
        if self.status is None:
            self.status = status
            self.message = message


@dataclass
class FlightSettings:
    """``flight.toml`` after validation."""

    fps: float
    ball_radius_m: float = config.BALL_RADIUS_M
    calibration: str = config.DEFAULT_CALIBRATION_NAME
    frames: int | None = None
    low: float | None = None
    high: float | None = None
    light_profile: list[tuple[int, int, float, float]] = field(default_factory=list)
    radius_range: tuple[float, float] | None = None
    radius_profile: list[tuple[int, int, float, float]] = field(default_factory=list)
    catch_centre: tuple[float, float, float] | None = None
    catch_radius: float | None = None
    world_from_left: np.ndarray | None = None


@dataclass
class Flight:
    """A validated flight folder. Images are loaded per frame with :meth:`load_pair`."""

    path: Path
    settings: FlightSettings
    calibration: StereoCalibration
    entries: dict[int, FrameEntry]
    background_left: np.ndarray | None = None
    background_right: np.ndarray | None = None
    truth: Truth | None = None
    warnings: list[str] = field(default_factory=list)

    @property
    def name(self) -> str:
        return self.path.name

    @property
    def fps(self) -> float:
        return self.settings.fps

    @property
    def frames(self) -> list[int]:
        return sorted(self.entries)

    @property
    def has_background(self) -> bool:
        return self.background_left is not None and self.background_right is not None

    def backgrounds(self) -> tuple[np.ndarray, np.ndarray] | None:
        return (self.background_left, self.background_right) if self.has_background else None

    def load_pair(self, frame: int) -> tuple[np.ndarray, np.ndarray]:
        """Load and check one frame's left and right subimage.

        Raises
        ------
        InputError
            The frame's first problem (the caller records it as the frame's status).
        """
        e = self.entries[frame]
        if e.status is not None:
            raise InputError(None, e.message or e.status)
        w, h = self.calibration.image_size
        images = []
        for cam, p, off in (("left", e.left_path, e.left_offset), ("right", e.right_path, e.right_offset)):
            img = load_grey_bmp(p)
            x0, y0 = off
            if x0 < 0 or y0 < 0 or x0 + img.shape[1] > w or y0 + img.shape[0] > h:
                raise InputError(
                    p,
                    f"frame {frame}: {img.shape[1]}x{img.shape[0]} subimage at offset ({x0}, {y0}) "
                    f"lies outside the {w}x{h} {'background' if self.has_background else 'camera frame'}",
                )
            images.append(img)
        if images[0].shape != images[1].shape:
            raise InputError(e.right_path, f"frame {frame}: right subimage size differs from left")
        return images[0], images[1]


def _num(path: Path, where: str, value, name: str, positive: bool = False) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(path, f"'{name}' must be a number, got {value!r}", where) from None
    if not math.isfinite(v):
        raise InputError(path, f"'{name}' must be finite, got {value!r}", where)
    if positive and v <= 0:
        raise InputError(path, f"'{name}' must be positive, got {value!r}", where)
    return v


def _profile(path: Path, key: str, value) -> list[tuple[int, int, float, float]]:
    if not isinstance(value, list):
        raise InputError(path, f"'{key}' must be a list of [first_frame, last_frame, a, b]")
    out = []
    for i, item in enumerate(value):
        if not isinstance(item, list) or len(item) != 4:
            raise InputError(path, f"'{key}' entry {i + 1} must be [first_frame, last_frame, a, b]")
        first, last = int(_num(path, key, item[0], "first_frame")), int(_num(path, key, item[1], "last_frame"))
        a, b = _num(path, key, item[2], "a"), _num(path, key, item[3], "b")
        if last < first or a < 0 or b < a:
            raise InputError(path, f"'{key}' entry {i + 1} {item} is not ordered (first <= last, 0 <= a <= b)")
        out.append((first, last, a, b))
    return out


def load_settings(path: Path) -> FlightSettings:
    """Parse and validate ``flight.toml``."""
    if not path.is_file():
        raise InputError(path, "flight.toml not found (a flight folder needs one)")
    try:
        data = tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise InputError(path, f"invalid TOML ({exc})") from None
    if "fps" not in data:
        raise InputError(path, "missing required key 'fps'")
    s = FlightSettings(fps=_num(path, "fps", data["fps"], "fps", positive=True))
    if "ball_radius_m" in data:
        s.ball_radius_m = _num(path, "ball_radius_m", data["ball_radius_m"], "ball_radius_m", positive=True)
    if "calibration" in data:
        if not isinstance(data["calibration"], str) or not data["calibration"]:
            raise InputError(path, "'calibration' must be a file name")
        s.calibration = data["calibration"]
    if "frames" in data:
        s.frames = int(_num(path, "frames", data["frames"], "frames"))
    det = data.get("detection", {})
    if not isinstance(det, dict):
        raise InputError(path, "[detection] must be a table")
    if "low" in det:
        s.low = _num(path, "detection.low", det["low"], "low")
    if "high" in det:
        s.high = _num(path, "detection.high", det["high"], "high", positive=True)
    if s.low is not None and s.high is not None and s.low > s.high:
        raise InputError(path, f"detection.low {s.low} is above detection.high {s.high}")
    if "light_profile" in det:
        s.light_profile = _profile(path, "detection.light_profile", det["light_profile"])
    if "radius_profile" in det:
        s.radius_profile = _profile(path, "detection.radius_profile", det["radius_profile"])
    if "radius_range" in det:
        rr = det["radius_range"]
        if not isinstance(rr, list) or len(rr) != 2:
            raise InputError(path, "'detection.radius_range' must be [rmin, rmax]")
        lo, hi = _num(path, "radius_range", rr[0], "rmin", True), _num(path, "radius_range", rr[1], "rmax", True)
        if hi < lo:
            raise InputError(path, f"'detection.radius_range' {rr} has rmax < rmin")
        s.radius_range = (lo, hi)
    cz = data.get("catch_zone", {})
    if cz:
        if "centre" in cz:
            c = cz["centre"]
            if not isinstance(c, list) or len(c) != 3:
                raise InputError(path, "'catch_zone.centre' must be [x, y, z]")
            s.catch_centre = tuple(_num(path, "catch_zone.centre", v, "centre") for v in c)  # type: ignore[assignment]
        if "radius" in cz:
            s.catch_radius = _num(path, "catch_zone.radius", cz["radius"], "radius", positive=True)
    if "world_from_left" in data:
        m = np.asarray(data["world_from_left"], dtype=object)
        try:
            s.world_from_left = np.asarray(m, dtype=np.float64).reshape(4, 4)
        except (ValueError, TypeError):
            raise InputError(path, "'world_from_left' must be a 4x4 list of numbers") from None
    return s


def _frame_number(p: Path) -> int | None:
    stem = p.stem
    return int(stem) if stem.isdigit() else None


def _read_offsets(path: Path, entries: dict[int, FrameEntry]) -> None:
    if not path.is_file():
        raise InputError(path, "offsets.csv not found (a flight folder needs one)")
    seen: dict[tuple[int, str], int] = {}
    for line_no, cells in read_rows(path, ["frame", "camera", "x_offset", "y_offset"]):
        # one row's problems fail its frame, not the flight
        where = f"line {line_no}"
        f_raw = cells["frame"]
        if not f_raw.lstrip("-").isdigit():
            raise InputError(path, f"frame {f_raw!r} is not an integer", where)
        frame = int(f_raw)
        e = entries.setdefault(frame, FrameEntry(frame))
        cam = cells["camera"].lower()
        if cam not in CAMERAS:
            e.fail("bad_offsets", f"{path}: {where}: camera {cells['camera']!r} is not left or right")
            continue
        key = (frame, cam)
        if key in seen:
            e.fail("duplicate_offsets", f"{path}: {where}: duplicate offsets for frame {frame} {cam} (first on line {seen[key]})")
            continue
        seen[key] = line_no
        vals = []
        for c in ("x_offset", "y_offset"):
            raw = cells[c]
            if raw == "":
                e.fail("bad_offsets", f"{path}: {where}: empty {c} for frame {frame} {cam}")
                break
            try:
                v = float(raw)
            except ValueError:
                e.fail("bad_offsets", f"{path}: {where}: {c} {raw!r} is not a number (frame {frame} {cam})")
                break
            if not math.isfinite(v) or v != int(v):
                e.fail("bad_offsets", f"{path}: {where}: {c} {raw!r} is not a finite integer (frame {frame} {cam})")
                break
            vals.append(int(v))
        else:
            if cam == "left":
                e.left_offset = (vals[0], vals[1])
            else:
                e.right_offset = (vals[0], vals[1])


def load_flight(folder: str | Path) -> Flight:
    """Discover and validate a flight folder (see ``docs/formats.md``).

    Raises
    ------
    InputError
        For flight-level problems; frame-level ones are recorded on the frame entries.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise InputError(folder, "flight folder not found")
    settings = load_settings(folder / "flight.toml")
    calib = load_calibration(folder / settings.calibration, world_from_left=settings.world_from_left)
    entries: dict[int, FrameEntry] = {}
    warnings: list[str] = []
    for cam in CAMERAS:
        d = folder / cam
        if not d.is_dir():
            raise InputError(d, f"missing '{cam}/' image folder")
        for p in sorted(d.iterdir()):
            if p.name.startswith("."):
                continue
            n = _frame_number(p)
            if n is None:
                warnings.append(f"{p}: ignored (file stem is not a frame number)")
                continue
            e = entries.setdefault(n, FrameEntry(n))
            attr = f"{cam}_path"
            if getattr(e, attr) is not None:
                e.fail("duplicate_frame", f"{p}: frame {n} has two {cam} images ({getattr(e, attr).name} and {p.name})")
                continue
            setattr(e, attr, p)
    _read_offsets(folder / "offsets.csv", entries)
    if settings.frames is not None:
        for n in range(settings.frames):
            entries.setdefault(n, FrameEntry(n))
    for n, e in entries.items():
        if e.left_path is None:
            e.fail("no_left", f"{folder / 'left'}: frame {n}: no left image" + (" (right image has no partner)" if e.right_path else ""))
        elif e.right_path is None:
            e.fail("no_right", f"{folder / 'right'}: frame {n}: no right image (left image has no partner)")
        if e.left_offset is None:
            e.fail("no_offsets", f"{folder / 'offsets.csv'}: frame {n}: no left offsets row")
        elif e.right_offset is None:
            e.fail("no_offsets", f"{folder / 'offsets.csv'}: frame {n}: no right offsets row")
    backgrounds = {}
    w, h = calib.image_size
    for cam in CAMERAS:
        p = folder / f"background_{cam}.bmp"
        if p.exists():
            backgrounds[cam] = load_grey_bmp(p, expected_shape=(h, w))
    if len(backgrounds) == 1:
        warnings.append(f"{folder}: only one background image; background subtraction is off")
    truth_path = folder / "truth.csv"
    truth = load_truth(truth_path) if truth_path.exists() else None
    return Flight(
        path=folder,
        settings=settings,
        calibration=calib,
        entries=entries,
        background_left=backgrounds.get("left") if len(backgrounds) == 2 else None,
        background_right=backgrounds.get("right") if len(backgrounds) == 2 else None,
        truth=truth,
        warnings=warnings,
    )
