"""The backend registry: which implementation of each stage runs.

Each stage maps backend names to ``"module:function"`` strings, imported on first use, so
that CUDA (numba-cuda) costs nothing on a machine without it. ``auto`` resolves to ``cuda``
when a GPU is usable and to ``cpu`` otherwise. The test suite's comparison table
(``tests/comparisons.py``) adds the plain-numpy references and checks every entry against
the others; ``throwcli bench`` times them.
"""

from __future__ import annotations

import functools
import importlib
from typing import Callable

from throwcli.errors import UsageError

BACKENDS = ("auto", "cpu", "cuda", "opencv")

#: stage -> backend -> "module:function"
REGISTRY: dict[str, dict[str, str]] = {
    "background": {
        "cpu": "throwcli.stages.background:subtract_background",
        "cuda": "throwcli.stages.background_cuda:subtract_background",
    },
    "canny": {
        "cpu": "throwcli.stages.canny:canny",
        "cuda": "throwcli.stages.canny_cuda:canny",
        "opencv": "throwcli.stages.opencv_ref:canny",
    },
    "hough": {
        "cpu": "throwcli.stages.hough:hough_circle",
        "cuda": "throwcli.stages.hough_cuda:hough_circle",
        "opencv": "throwcli.stages.opencv_ref:hough_circle",
    },
    "ransac": {
        "cpu": "throwcli.stages.ransac:ransac_circle",
        "cuda": "throwcli.stages.ransac_cuda:ransac_circle",
    },
    "stereo": {
        "cpu": "throwcli.stages.stereo:triangulate",
        "opencv": "throwcli.stages.opencv_ref:triangulate",
    },
    "knn": {
        "cpu": "throwcli.stages.knn:knn_match",
        "cuda": "throwcli.stages.knn_cuda:knn_match",
    },
    "smoothing": {
        "cpu": "throwcli.stages.smoothing:rts_smooth",
    },
}


@functools.lru_cache(maxsize=1)
def cuda_available() -> bool:
    """True when numba-cuda is installed and a GPU (or the CUDA simulator) is usable."""
    try:
        from numba import cuda  # imported lazily: costs nothing unless asked
    except ImportError:
        return False
    try:
        return bool(cuda.is_available())
    except Exception:  # driver errors of every kind mean "not usable"
        return False


def resolve_backend(name: str) -> str:
    """Turn a ``--backend`` value into a concrete backend; exit 2 for impossible requests."""
    name = name.strip().lower()
    if name not in BACKENDS:
        raise UsageError(f"--backend must be one of {', '.join(BACKENDS)}; got '{name}'")
    if name == "auto":
        return "cuda" if cuda_available() else "cpu"
    if name == "cuda" and not cuda_available():
        raise UsageError("--backend cuda needs numba-cuda and a usable NVIDIA GPU; none was found (use --backend cpu)")
    return name


def get(stage: str, backend: str) -> Callable:
    """The implementation of ``stage`` on ``backend`` (already resolved)."""
    try:
        target = REGISTRY[stage][backend]
    except KeyError:
        raise UsageError(f"stage '{stage}' has no '{backend}' backend") from None
    module, func = target.split(":")
    return getattr(importlib.import_module(module), func)


def available(stage: str) -> list[str]:
    """Backends of ``stage`` whose module imports here."""
    out = []
    for backend, target in REGISTRY[stage].items():
        if backend == "cuda" and not cuda_available():
            continue
        try:
            importlib.import_module(target.split(":")[0])
        except ImportError:
            continue
        out.append(backend)
    return out
