"""What a batch worker needs before its first flight, imported once for all of them.

A local batch's workers are forked from one server process (``multiprocessing``'s
``forkserver``) that runs :func:`prepare` first (it imports
:mod:`throwcli.batch.forkserver_preload`): the libraries and throwcli's detection and
prediction modules, Numba's runtime, and the kernels the last batch's workers used, from the
cache (:mod:`throwcli.batch.kernels`). Each worker then starts with all of it in place,
instead of every worker importing the same modules and loading the same kernels at the same
time.

Python's garbage collector is paused while that happens and what it built is frozen after
(:func:`gc.freeze`): nothing of it is garbage, and each worker's collector would otherwise
scan those million objects again and again (about a tenth of a flight's time) and, by
touching them, copy the server's memory pages into every worker.

Nothing here starts a thread: the forkserver forks after importing this module, and
Numba's OpenMP threading layer (started by the first ``numba.get_num_threads``,
``set_num_threads`` or parallel kernel) is not fork-safe, so only the workers start it. No
cache file is written here, and nothing is compiled (a kernel missing from the cache is
left to the workers, after the warm-up process :mod:`throwcli.batch.warm` wrote it).
"""

from __future__ import annotations

import gc

_done: list[bool] = []


def prepare(kernels: bool = True) -> None:
    """Import every module a flight needs, set up Numba's runtime and load the manifest's kernels, starting no thread.

    Idempotent and cheap once done; a worker started without the forkserver (``spawn``)
    calls it itself.

    Parameters
    ----------
    kernels : bool
        Also load the kernels of :func:`throwcli.batch.kernels.read_manifest` from the cache.
    """
    if _done:
        return
    was_enabled = gc.isenabled()
    gc.disable()
    try:
        import cv2  # noqa: F401 - starts no thread when imported (its pool starts with its first parallel call)
        import numba  # noqa: F401 - NUMBA_NUM_THREADS is read here: the worker's environment has it
        import numpy  # noqa: F401
        import pandas  # noqa: F401
        import pandas.io.formats.csvs  # noqa: F401 - the writer of every CSV, imported where first used

        import throwcli.batch.flight
        import throwcli.detect.flight
        import throwcli.detect.sync
        import throwcli.io.database
        import throwcli.io.flight
        import throwcli.io.timestamps
        import throwcli.io.tracks
        import throwcli.predict.progressive
        import throwcli.predict.tables
        import throwcli.stages.canny
        import throwcli.stages.ransac  # noqa: F401

        _init_runtime()
        if kernels:
            from throwcli.batch.kernels import preload_kernels

            preload_kernels()
        _done.append(True)
    finally:
        gc.freeze()
        if was_enabled:
            gc.enable()


def _init_runtime() -> None:
    """Numba's memory runtime (NRT), which the first kernel loaded from the cache would set up.

    throwcli loads its cached kernels without the rest of Numba's target initialisation
    (:mod:`throwcli`), so this is all a worker needs before its first kernel.
    """
    try:
        from numba.core.registry import cpu_target
        from numba.core.runtime import rtsys

        rtsys.initialize(cpu_target.target_context)
    except (ImportError, AttributeError):  # pragma: no cover - another Numba layout: the first kernel does it
        pass
