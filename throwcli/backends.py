"""Which backend runs: the vocabulary's resolution and the one CUDA availability probe.

``auto`` resolves to ``cuda`` when numba-cuda is installed and a GPU is usable, to ``cpu``
otherwise. Which classes implement a backend is decided in one place,
:mod:`throwcli.detect.backend` (detection) and the CPU/CUDA twins of each stage; this module
only answers "which backend" and "is CUDA there", without importing numba-cuda unless asked.
"""

from __future__ import annotations

import functools

from throwcli.config import BACKENDS
from throwcli.errors import ParameterError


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
    """Turn a backend name (one of :data:`throwcli.config.BACKENDS`) into a concrete backend.

    Raises
    ------
    ParameterError
        (a ``ValueError``) for an unknown name, or ``cuda`` without a usable GPU.
    """
    name = name.strip().lower()
    if name not in BACKENDS:
        raise ParameterError("backend", f"must be one of {', '.join(BACKENDS)}; got '{name}'")
    if name == "auto":
        return "cuda" if cuda_available() else "cpu"
    if name == "cuda" and not cuda_available():
        raise ParameterError("backend", "cuda needs numba-cuda and a usable NVIDIA GPU; none was found (use the cpu backend)")
    return name
