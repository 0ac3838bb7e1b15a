"""Every tunable of throwcli in one place.

Values can be overridden by environment variables named ``THROWCLI_<NAME>`` where noted, so
that a benchmark or CI run can change them without editing code. Per-flight detection
parameters (thresholds, light and radius profiles, catch zone) may also come from a flight's
``flight.toml``; command-line options override both.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field


def _env_bool(name: str, default: bool) -> bool:
    raw = os.environ.get(name)
    if raw is None:
        return default
    return raw.strip().lower() in {"1", "true", "yes", "on"}


def _env_int(name: str, default: int) -> int:
    raw = os.environ.get(name)
    return default if raw is None or raw.strip() == "" else int(raw)


# --- Numba -----------------------------------------------------------------------------
#: fastmath lets LLVM reorder float sums; kept off by default so that results are bitwise
#: reproducible across machines and thread counts (THROWCLI_FASTMATH=1 to enable).
FASTMATH: bool = _env_bool("THROWCLI_FASTMATH", False)
#: CUDA threads per block for 2-D image kernels (a square tile of this many threads).
CUDA_TILE: int = _env_int("THROWCLI_CUDA_TILE", 16)
#: CUDA threads per block for 1-D kernels (queues, RANSAC trials, k-NN shifts).
CUDA_THREADS_PER_BLOCK: int = _env_int("THROWCLI_CUDA_THREADS_PER_BLOCK", 256)
#: Default backend for `--backend auto` resolution override (auto|cpu|cuda|opencv).
DEFAULT_BACKEND: str = os.environ.get("THROWCLI_BACKEND", "auto")

# --- Scene -----------------------------------------------------------------------------
BALL_RADIUS_M: float = 0.0335  # a tennis ball
DEFAULT_CALIBRATION_NAME: str = "calibration.yaml"
SUBIMAGE_SIZE: int = 300

# --- Canny (thesis 3.5) ------------------------------------------------------------------
CANNY_LOW: float = 20.0
CANNY_HIGH: float = 50.0
#: Automatic thresholds: high = max(floor, AUTO_HIGH_FACTOR * percentile of the magnitude).
AUTO_PERCENTILE: float = 98.5
AUTO_HIGH_FACTOR: float = 0.6
AUTO_LOW_RATIO: float = 0.4
AUTO_HIGH_FLOOR: float = 12.0

# --- Radius window (thesis 3.6) ----------------------------------------------------------
#: Half-width of the automatic radius window, as a fraction of the predicted radius, plus px.
RADIUS_WINDOW_FRACTION: float = 0.18
RADIUS_WINDOW_PAD_PX: float = 3.0
#: The window used before any 3D position is known (first frames of a flight).
RADIUS_INITIAL: tuple[float, float] = (8.0, 75.0)

# --- RANSAC (thesis 3.7) -----------------------------------------------------------------
RANSAC_TRIALS: int = 1024
RANSAC_INLIER_TOL_PX: float = 1.0
RANSAC_SEED: int = 0
RANSAC_REFINE_ITERS: int = 8

# --- Hough (thesis 3.6) ------------------------------------------------------------------
HOUGH_STRATEGY: str = "edge-queue"
CIRCLE_DRAW: str = "pythagoras"

# --- Prediction (thesis 3.9, 2.2) --------------------------------------------------------
KNN_K: int = 3
KNN_MODE: str = "deltas"
KNN_OUT_OF_RANGE_PCT: float = 20.0
MIN_OBSERVED: int = 5
T_MOVE_S: float = 0.0335  # KUKA LBR 4+ (thesis 2.2.1)
#: Default catch zone: a sphere in front of the robot base, world metres.
CATCH_ZONE_CENTRE: tuple[float, float, float] = (0.0, 0.0, 0.8)
CATCH_ZONE_RADIUS: float = 0.35


@dataclass(frozen=True)
class Thresholds:
    """Canny hysteresis thresholds for one frame; ``auto`` means derive them per image."""

    low: float = CANNY_LOW
    high: float = CANNY_HIGH
    auto: bool = False


@dataclass
class DetectParams:
    """Detection parameters resolved from defaults, flight.toml and options."""

    detector: str = "ransac"
    hough_strategy: str = HOUGH_STRATEGY
    circle_draw: str = CIRCLE_DRAW
    background: bool = True
    threshold_mode: str = "auto"  # auto | fixed | profile
    low: float = CANNY_LOW
    high: float = CANNY_HIGH
    #: light profile: list of (first_frame, last_frame, low, high)
    light_profile: list[tuple[int, int, float, float]] = field(default_factory=list)
    #: radius window: None -> automatic; else (rmin, rmax) fixed
    radius_range: tuple[float, float] | None = None
    #: radius profile: list of (first_frame, last_frame, rmin, rmax)
    radius_profile: list[tuple[int, int, float, float]] = field(default_factory=list)
    trials: int = RANSAC_TRIALS
    inlier_tol: float = RANSAC_INLIER_TOL_PX
    seed: int = RANSAC_SEED
    refine: bool = True
    sphere_bias: bool = True
    backend: str = DEFAULT_BACKEND
