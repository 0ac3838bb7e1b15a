"""What a batch worker needs before its first flight, imported once for all of them.

A local batch's workers are forked from one server process (``multiprocessing``'s
``forkserver``) that runs :func:`prepare` first (it imports
:mod:`throwcli.batch.forkserver_preload`): the libraries and throwcli's detection and
prediction modules, and Numba's CPU target with its registries (:func:`prepare`). Each
worker then starts with all of it in place, instead of every worker importing and
initialising the same modules (about a second each) at the same time.

Nothing here starts a thread: the forkserver forks after importing this module, and
Numba's OpenMP threading layer (started by the first ``numba.get_num_threads``,
``set_num_threads`` or parallel kernel) is not fork-safe, so only the workers start it. No
kernel is called and no cache file is read or written here (the warm-up process
:mod:`throwcli.batch.warm` owns the cache while it runs).
"""

from __future__ import annotations


def prepare() -> None:
    """Import every module a flight needs and initialise Numba's CPU target, starting no thread.

    Idempotent and cheap once done; a worker started without the forkserver (``spawn``)
    calls it itself.
    """
    import numba  # noqa: F401 - NUMBA_NUM_THREADS is read here: the worker's environment has it
    import numpy  # noqa: F401
    import pandas  # noqa: F401

    import throwcli.batch.flight
    import throwcli.detect.flight
    import throwcli.io.database
    import throwcli.io.flight
    import throwcli.io.tracks
    import throwcli.predict.progressive
    import throwcli.predict.tables  # noqa: F401

    _init_cpu_target()


def _init_cpu_target() -> None:
    """The first dispatch of any kernel initialises the CPU target (its typing and lowering
    registries: hundreds of modules); done here once instead. Nothing is compiled."""
    try:
        from numba.core.registry import cpu_target

        cpu_target.typing_context.refresh()
        cpu_target.target_context.refresh()
    except (ImportError, AttributeError):  # pragma: no cover - another Numba layout: the first flight does it
        pass
