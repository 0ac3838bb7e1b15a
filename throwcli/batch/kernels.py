"""The compiled kernels a batch worker uses, loaded once for all workers before they start.

A worker's first flight calls about 50 kernels, each loaded from Numba's cache on its first
call (an index read, object code linked: 5-10 ms each); every worker would do it again. The
workers' server (:mod:`throwcli.batch.preload`) loads them instead, before it forks any
worker: each worker then starts with them in memory (shared with the server until written).

Which kernels and signatures: a manifest of what the last batch's workers used
(:func:`save_manifest`, written by a worker as it stops, when it used kernels the manifest
does not list), kept in a folder private to the user beside the warm-up markers
(:func:`state_dir`) and tied to the source files (:func:`source_digest`: a manifest of other
code is not used). Loading goes through the
cache only: an entry that is missing or stale is skipped (and compiled by the worker that
needs it, as without a manifest), nothing is compiled here. Kernels compiled with
``parallel=True`` are never loaded here: loading one starts Numba's threading layer, which a
process that forks must not have; workers run one thread and use the serial twins anyway.
"""

from __future__ import annotations

import hashlib
import os
import pickle
import sys
from pathlib import Path

#: File name of the manifest in :func:`state_dir`, ``{}``: the start of :func:`source_digest`
#: (each version of the code its own: two checkouts of throwcli do not overwrite each other's).
MANIFEST_NAME = "kernels-{}.pkl"
#: Manifests of other code versions unused for this long (s) are removed when one is written.
STALE_S = 7 * 86400.0
#: Entries kept at most (kernels x signatures); a bigger manifest is started afresh.
MAX_ENTRIES = 2000


def source_digest() -> str:
    """A digest of throwcli's version, its source files (relative path, size, mtime) and the Python version."""
    import throwcli

    pkg = Path(throwcli.__file__).resolve().parent
    h = hashlib.sha256(f"{throwcli.__version__}\n{sys.version}\n".encode())
    for p in sorted(pkg.rglob("*.py")):
        st = p.stat()
        h.update(f"{p.relative_to(pkg)}:{st.st_size}:{st.st_mtime_ns}\n".encode())
    return h.hexdigest()


def _dispatcher_type():
    # njit's dispatcher on the CPU target (a CUDA kernel's is another class)
    from numba.core.registry import CPUDispatcher

    return CPUDispatcher


def _loadable(mod_name: str) -> bool:
    # throwcli's own modules, but not the CUDA ones: importing Numba's CUDA target before a
    # fork is not what a CPU worker needs (nor safe once a driver is up)
    return mod_name.startswith("throwcli.") and "cuda" not in mod_name


def _serial(disp) -> bool:
    return not disp.targetoptions.get("parallel")


def loaded_kernels() -> set[tuple[str, str, tuple]]:
    """``(module, name, argument types)`` of every serial module-level kernel of throwcli this process has loaded or compiled."""
    if "numba" not in sys.modules:
        return set()
    dispatcher = _dispatcher_type()
    out = set()
    for mod_name, mod in list(sys.modules.items()):
        if mod is None or not _loadable(mod_name):
            continue
        for name, v in list(vars(mod).items()):
            if isinstance(v, dispatcher) and v.overloads and _serial(v) and getattr(v.py_func, "__module__", None) == mod_name:
                out.update((mod_name, name, tuple(sig)) for sig in list(v.overloads))
    return out


def state_dir() -> Path:
    """This user's folder of batch state beside the JIT cache: warm-up markers and the manifest (not created here)."""
    import tempfile

    uid = os.getuid() if hasattr(os, "getuid") else "user"
    return Path(tempfile.gettempdir()) / f"throwcli-warm-{uid}"


def make_state_dir() -> Path:
    """:func:`state_dir`, created private to this user if it is not there."""
    d = state_dir()
    d.mkdir(mode=0o700, parents=True, exist_ok=True)
    return d


def _private(folder: Path) -> bool:
    """Whether ``folder`` is this user's and nobody else may write into it (a manifest there may be unpickled)."""
    try:
        st = folder.stat()
    except OSError:
        return False
    mine = not hasattr(os, "getuid") or st.st_uid == os.getuid()
    return mine and not st.st_mode & 0o022


def manifest_path(digest: str | None = None) -> Path:
    """Where the manifest of this code (of ``digest``, default :func:`source_digest`) lives, in :func:`state_dir`."""
    return state_dir() / MANIFEST_NAME.format((source_digest() if digest is None else digest)[:20])


def _remove_stale(folder: Path, keep: Path) -> None:
    import time

    now = time.time()
    for p in folder.glob(MANIFEST_NAME.format("*")):
        try:
            if p != keep and now - p.stat().st_mtime > STALE_S:
                p.unlink()
        except OSError:
            pass


def read_manifest(path: Path | None = None, digest: str | None = None) -> set[tuple[str, str, tuple]]:
    """The manifest's entries (empty: none, unreadable, or written for other source files)."""
    digest = source_digest() if digest is None else digest
    path = manifest_path(digest) if path is None else path
    if not _private(path.parent):  # a folder others may write to: its pickle is not to be trusted
        return set()
    try:
        with open(path, "rb") as fh:
            data = pickle.load(fh)
        if data.get("digest") != digest:
            return set()
        return {tuple(e) for e in data["kernels"]}
    except Exception:  # noqa: BLE001 - a missing or damaged manifest only means no preloading
        return set()


def save_manifest(kernels: set[tuple[str, str, tuple]] | None = None, path: Path | None = None) -> bool:
    """Add ``kernels`` (default: :func:`loaded_kernels`) to the manifest, atomically; True if it was written.

    Nothing is written when the manifest already lists them all (the usual case once a
    batch has run), or when its folder is not writable or not private to this user.
    """
    kernels = loaded_kernels() if kernels is None else set(kernels)
    if not kernels:
        return False
    digest = source_digest()
    if path is None:
        try:
            make_state_dir()
        except OSError:
            return False
        path = manifest_path(digest)
    known = read_manifest(path, digest)
    if kernels <= known:
        return False
    merged = known | kernels if len(known) + len(kernels) <= MAX_ENTRIES else kernels
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    if not _private(path.parent):
        return False
    try:
        with open(tmp, "wb") as fh:
            pickle.dump({"digest": digest, "kernels": sorted(merged, key=repr)}, fh, protocol=pickle.HIGHEST_PROTOCOL)
        os.replace(tmp, path)
        _remove_stale(path.parent, path)
        return True
    except Exception:  # noqa: BLE001 - a read-only cache, unpicklable types: no manifest, no harm
        try:
            tmp.unlink()
        except OSError:
            pass
        return False


def _load_cached(disp, sig) -> bool:
    """``disp``'s overload for ``sig`` from the cache, registered as a compile would; never compiles."""
    if sig in disp.overloads:
        return True
    cres = disp._cache.load_overload(sig, disp.targetctx)
    if cres is None:
        return False
    if not cres.objectmode:
        disp.targetctx.insert_user_function(cres.entry_point, cres.fndesc, [cres.library])
    disp.add_overload(cres)
    return True


def preload_kernels(entries: set[tuple[str, str, tuple]] | None = None) -> int:
    """Import the manifest's modules and load its (serial) kernels from the cache; how many loaded.

    Starts no thread and compiles nothing (see the module's docstring).
    """
    entries = read_manifest() if entries is None else entries
    if not entries:
        return 0
    try:
        from numba.core.compiler_lock import global_compiler_lock
    except ImportError:  # pragma: no cover - another Numba layout
        return 0
    import importlib

    modules = {}
    for mod_name in sorted({e[0] for e in entries}):
        if _loadable(mod_name):
            try:
                # a flight imports it anyway (several stages are imported where first used)
                modules[mod_name] = importlib.import_module(mod_name)
            except Exception:  # noqa: BLE001 - a module of older code: nothing to load
                pass
    dispatcher = _dispatcher_type()
    n = 0
    with global_compiler_lock:
        for mod_name, name, sig in sorted(entries, key=repr):
            disp = getattr(modules.get(mod_name), name, None)
            if not isinstance(disp, dispatcher) or not _serial(disp):
                continue
            try:
                n += _load_cached(disp, tuple(sig))
            except Exception:  # noqa: BLE001 - this kernel is left to the worker's first call
                pass
    return n
