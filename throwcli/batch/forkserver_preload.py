"""Imported by the forkserver of a local batch, and by nothing else: :func:`throwcli.batch.preload.prepare`.

The workers are forked from that server after this import, so they start with the
modules imported and Numba's CPU target initialised (see :mod:`throwcli.batch.preload`).
A Ctrl-C reaches the whole process group: the batch's own process handles it, and the
server ends when that process does, so the server ignores it (no traceback while it
imports); each worker sets its own handlers.
"""

import signal

from throwcli.batch.preload import prepare

signal.signal(signal.SIGINT, signal.SIG_IGN)
try:
    prepare()
except Exception:  # noqa: BLE001 - a server that cannot prepare still forks: each worker prepares itself
    pass
