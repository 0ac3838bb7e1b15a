"""throwcli: ball detection, stereo localisation and k-NN flight prediction for Transport-by-Throwing."""

import os as _os
import sys as _sys


def _bound_opencv() -> None:
    # OpenCV reads these once, when cv2 is first imported, and every throwcli module that uses
    # cv2 imports this package first: images of any format are then bounded by OpenCV itself
    # as well as by io.images' header checks, and OpenCV's own log lines (e.g. imdecode_'s
    # "[ERROR:0@...]") stay off stderr, where throwcli reports the problem as one line
    from throwcli.config import MAX_IMAGE_PIXELS, MAX_IMAGE_SIDE_PX

    for name, bound in (
        ("OPENCV_IO_MAX_IMAGE_WIDTH", MAX_IMAGE_SIDE_PX),
        ("OPENCV_IO_MAX_IMAGE_HEIGHT", MAX_IMAGE_SIDE_PX),
        ("OPENCV_IO_MAX_IMAGE_PIXELS", MAX_IMAGE_PIXELS),
    ):
        raw = _os.environ.get(name, "")
        # a stricter bound set by the user stays
        if not (raw.isdigit() and 0 < int(raw) <= bound):
            _os.environ[name] = str(bound)
    _os.environ.setdefault("OPENCV_LOG_LEVEL", "SILENT")


_bound_opencv()

# --- loading throwcli's kernels from Numba's cache without initialising its compiler ---------
#
# Numba refreshes its CPU target before it loads any cached kernel: it imports and registers
# every typing template and lowering implementation it has (a few hundred modules and
# thousands of templates, about a third of a warm `throwcli detect`'s start-up), all of which
# only compiling uses. A cached kernel is object code: loading it needs the NRT (the memory
# allocator its arrays use) and the symbols its code calls, nothing else. So for throwcli's own
# kernels on the CPU the refresh is left to the first compile (Numba's compiler refreshes the
# target itself), and a load does what it needs: the NRT, and the full refresh after all when
# the object code calls a symbol that only a registry module defines (the string-hash secret).
# Every other kernel, and every other target (CUDA), is loaded by Numba's own code.

#: Symbols of cached object code that only one of the registry modules defines (they are
#: added to LLVM's symbol table when that module is imported: ``numba.cpython.hashing``).
NUMBA_REGISTRY_SYMBOLS = (b"_numba_hashsecret_",)
#: Modules whose kernels load without the refresh.
LIGHT_LOAD_PREFIX = __name__ + "."


def _needs_registries(payload) -> bool:
    """Whether a cache entry's object code refers to a symbol only the full refresh defines
    (or has a layout this code does not know: then the refresh is done, as Numba would)."""
    try:
        _name, kind, data = payload[0]
        blobs = data if kind == "object" else (data,)
        return not all(isinstance(b, bytes) for b in blobs) or any(s in b for b in blobs for s in NUMBA_REGISTRY_SYMBOLS)
    except (TypeError, ValueError, IndexError):
        return True


def _light_load(self, sig, target_context):
    """A throwcli kernel's cached overload, without refreshing the CPU target (see above)."""
    from numba.core.runtime import rtsys

    if not self._enabled:
        return None
    rtsys.initialize(target_context)  # idempotent; what the refresh would do first
    key = self._index_key(sig, target_context.codegen())
    data = self._cache_file.load(key)
    if data is None:
        return None  # a compile follows, and refreshes
    if _needs_registries(data):
        target_context.refresh()
    return self._impl.rebuild(target_context, data)


def _patch_numba_caching(caching) -> None:
    """Route :meth:`numba.core.caching.Cache.load_overload` of throwcli's CPU kernels to :func:`_light_load`."""
    cls = getattr(caching, "Cache", None)
    full = getattr(cls, "load_overload", None)
    if full is None or getattr(full, "_throwcli_light", False):
        return
    try:
        from numba.core.cpu import CPUContext
    except ImportError:  # pragma: no cover - another Numba layout: its own loading
        return
    needed = ("_enabled", "_index_key", "_cache_file", "_impl", "_guard_against_spurious_io_errors")

    def load_overload(self, sig, target_context):
        name = getattr(getattr(self, "_py_func", None), "__module__", None) or ""
        if not (name.startswith(LIGHT_LOAD_PREFIX) and isinstance(target_context, CPUContext)
                and all(hasattr(self, a) for a in needed)):
            return full(self, sig, target_context)
        with self._guard_against_spurious_io_errors():
            return _light_load(self, sig, target_context)

    load_overload._throwcli_light = True
    load_overload.__doc__ = full.__doc__
    cls.load_overload = load_overload


class _PatchingLoader:
    """``numba.core.caching``'s own loader, and the patch right after it ran (before anyone uses the module)."""

    def __init__(self, loader):
        self._loader = loader

    def __getattr__(self, name):  # get_source, get_filename, ...: the module's loader answers
        return getattr(self._loader, name)

    def create_module(self, spec):
        return self._loader.create_module(spec)

    def exec_module(self, module):
        self._loader.exec_module(module)
        _patch_numba_caching(module)


class _NumbaCachingHook:
    """Finds ``numba.core.caching`` when Numba imports it, with :class:`_PatchingLoader`, then leaves ``sys.meta_path``."""

    target = "numba.core.caching"

    def find_spec(self, name, path=None, target=None):
        if name != self.target:
            return None
        import importlib.util

        _sys.meta_path[:] = [f for f in _sys.meta_path if f is not self]
        spec = importlib.util.find_spec(name)
        if spec is not None and hasattr(getattr(spec, "loader", None), "exec_module"):
            spec.loader = _PatchingLoader(spec.loader)
        return spec


#: Set (to anything but 0) to have Numba refresh its target before every cache load, as it does by itself.
FULL_REFRESH_ENV = "THROWCLI_NUMBA_FULL_REFRESH"


def _light_cache_loads() -> None:
    """Install the patch now if Numba's caching module is loaded, else when Numba loads it."""
    if _os.environ.get(FULL_REFRESH_ENV, "") not in ("", "0"):
        return
    mod = _sys.modules.get(_NumbaCachingHook.target)
    if mod is not None:
        _patch_numba_caching(mod)
    else:
        _sys.meta_path.insert(0, _NumbaCachingHook())


_light_cache_loads()

__version__ = "0.1.0"
