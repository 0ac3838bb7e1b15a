"""The one place that names the frame-detector backends and builds their implementations.

``cpu`` (:mod:`throwcli.detect.cpu`, Numba), ``opencv`` (:mod:`throwcli.detect.opencv`, the
OpenCV reference) and ``cuda`` (:mod:`throwcli.detect.cuda`, numba-cuda). Which of them
``auto`` means is :func:`throwcli.backends.resolve_backend`'s answer; this module takes the
resolved name. The CUDA module is imported only when it is asked for, so a machine without
numba-cuda or a GPU never imports it.
"""

from __future__ import annotations

from dataclasses import replace

from throwcli.config import DetectParams
from throwcli.detect.base import FrameImpl, FrameSetup
from throwcli.detect.cpu import CpuImpl
from throwcli.detect.opencv import OpencvImpl
from throwcli.errors import ParameterError

#: The resolved backends a frame detector can run on.
FRAME_BACKENDS: tuple[str, ...] = ("cpu", "opencv", "cuda")


def check_backend(backend: str) -> str:
    """Return ``backend`` if it is one of :data:`FRAME_BACKENDS`.

    Raises
    ------
    ParameterError
        For any other name (``auto`` included: resolve it first with
        :func:`throwcli.backends.resolve_backend`).
    """
    if backend not in FRAME_BACKENDS:
        raise ParameterError("backend", f"must be one of {', '.join(FRAME_BACKENDS)} (resolved); got '{backend}'")
    return backend


def backend_params(backend: str, params: DetectParams) -> DetectParams:
    """The parameters ``backend`` runs with.

    The OpenCV reference stays a plain OpenCV pipeline: no track gate, no stereo check.

    Parameters
    ----------
    backend : {"cpu", "opencv", "cuda"}
    params : DetectParams

    Returns
    -------
    DetectParams
        ``params`` itself, or an adjusted copy.
    """
    if check_backend(backend) == "opencv":
        return replace(params, track_gate=False, stereo_check="off")
    return params


def build_frame_impl(backend: str, setup: FrameSetup) -> FrameImpl:
    """The frame detector of ``backend`` for one flight, with buffers for ``setup.shape``.

    Parameters
    ----------
    backend : {"cpu", "opencv", "cuda"}
    setup : FrameSetup

    Returns
    -------
    FrameImpl
        A :class:`~throwcli.detect.cpu.CpuImpl`, :class:`~throwcli.detect.opencv.OpencvImpl`
        or :class:`~throwcli.detect.cuda.CudaImpl`.
    """
    if check_backend(backend) == "cuda":
        from throwcli.detect.cuda import CudaImpl  # numba-cuda: imported only when asked for

        return CudaImpl(setup)
    if backend == "opencv":
        return OpencvImpl(setup)
    return CpuImpl(setup)
