"""A bounded reader for the few small numeric variables wanted from a MATLAB v5 ``.mat`` file.

Bouguet's ``Calib_Results_stereo.mat`` is read here rather than by ``scipy.io.loadmat``: a
compressed variable of a few KB can inflate to gigabytes and scipy inflates every variable
it walks past (even those it is asked to skip), and some corrupt elements crash its
compiled reader. Here only a bounded prefix of each compressed variable is inflated to learn
its name, a wanted variable must inflate to at most ``max_bytes``, and every sub-element of
a wanted one is checked (type, size) before its numbers are decoded.

Layout: MATLAB's "MAT-File Format" (128-byte header, then tagged miMATRIX or miCOMPRESSED
elements; a miMATRIX holds array flags, dimensions, name and the real part; a struct's holds
its field names and one miMATRIX per field).

:func:`read_mat_v5` decodes a few named numeric variables (Bouguet's files);
:func:`read_mat_v5_tree` reads a file's variables with 1x1 structs as nested dicts and char
rows as strings (MATLAB's ``toStruct`` exports), each compressed variable inflated to at
most a bound and numeric arrays decoded only up to a size.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Collection

import numpy as np

# data types of the real part -> numpy codes; array classes
_MI_DTYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 9: "f8", 12: "i8", 13: "u8"}
# numeric array classes -> the numpy type of the values (the stored data type may be smaller:
# MATLAB writes an integral double array as uint8, say)
_MX_NUMERIC = {6: "f8", 7: "f4", 8: "i1", 9: "u1", 10: "i2", 11: "u2", 12: "i4", 13: "u4", 14: "i8", 15: "u8"}
_MX_NAMES = {1: "a cell array", 2: "a struct", 3: "an object", 4: "a string", 5: "a sparse matrix"}
_MI_MATRIX, _MI_COMPRESSED = 14, 15


class MatFormatError(Exception):
    """The file does not parse as MAT v5; :attr:`problem` says where, in a few words."""

    def __init__(self, problem: str):
        self.problem = problem
        super().__init__(problem)


class _Corrupt(Exception):
    pass


def _variables(raw: bytes, max_bytes: int, wanted: Collection[str] | None):
    """Walk a MAT v5 file's top-level elements: yield ``(pos, name, matrix)`` for each.

    ``matrix`` is the miMATRIX element (tag included, compressed ones inflated) for a wanted
    name (``wanted=None``: every name), ``None`` otherwise; an unwanted compressed variable is
    inflated only far enough to learn its name. Elements that are no matrix yield name ``""``.
    The one header check and element walk behind both readers.
    """
    bo = _byte_order(raw)
    (version,) = struct.unpack_from(bo + "H", raw, 124)
    if version == 0x0200:
        raise MatFormatError("MATLAB v7.3 (HDF5) .mat files are not supported; save with -v7")
    pos = 128
    while pos + 8 <= len(raw):
        mdtype, nbytes = struct.unpack_from(bo + "II", raw, pos)
        end = pos + 8 + nbytes
        if end > len(raw):
            raise MatFormatError(f"not a readable MATLAB .mat file (variable at byte {pos} runs past the end: truncated?)")
        matrix: bytes | None = None
        try:
            if mdtype == _MI_COMPRESSED:
                z = zlib.decompressobj()
                head = z.decompress(raw[pos + 8 : end], 512)
                name = _name(head, bo)
                if wanted is None or name in wanted:
                    matrix = head + z.decompress(z.unconsumed_tail, max_bytes)
                    if z.unconsumed_tail or len(matrix) > max_bytes:
                        raise MatFormatError(f"'{name}' holds more than {max_bytes} bytes")
            elif mdtype == _MI_MATRIX:
                name = _name(raw[pos:end], bo)
                if wanted is None or name in wanted:
                    matrix = raw[pos:end]
            else:
                name = ""
        except (_Corrupt, struct.error, zlib.error, ValueError):
            raise _corrupt(pos) from None
        yield pos, name, matrix
        pos = end


def _byte_order(raw: bytes) -> str:
    return "<" if raw[126:128] == b"IM" else ">"


def _corrupt(pos: int) -> MatFormatError:
    return MatFormatError(f"not a readable MATLAB .mat file (variable at byte {pos} is corrupt)")


def is_mat_v5(raw: bytes) -> bool:
    """Whether ``raw`` starts with a MAT v5 (or v7.3) header (its endian indicator)."""
    return len(raw) >= 128 and raw[126:128] in (b"IM", b"MI")


def _subelement(buf: bytes, off: int, bo: str) -> tuple[int, bytes, int]:
    """One sub-element: its data type, its data, and the offset after it (padded to 8)."""
    if off + 8 > len(buf):
        raise _Corrupt
    (tag,) = struct.unpack_from(bo + "I", buf, off)
    if tag >> 16:  # small data element: size in the upper half, data in the tag's second word
        n, mi = tag >> 16, tag & 0xFFFF
        if n > 4:
            raise _Corrupt
        return mi, buf[off + 4 : off + 4 + n], off + 8
    mi, n = struct.unpack_from(bo + "II", buf, off)
    if off + 8 + n > len(buf):
        raise _Corrupt
    return mi, buf[off + 8 : off + 8 + n], off + 8 + ((n + 7) // 8) * 8


def _name(matrix: bytes, bo: str) -> str:
    _, _, off = _subelement(matrix, 8, bo)  # array flags
    _, _, off = _subelement(matrix, off, bo)  # dimensions
    _, name, _ = _subelement(matrix, off, bo)
    return name.decode("latin-1")


def _array(matrix: bytes, bo: str, max_elements: int) -> np.ndarray | str:
    """A miMATRIX element as an array of its MATLAB class, or what is wrong with it (``"is a struct, ..."``)."""
    mi, flags, off = _subelement(matrix, 8, bo)
    if mi != 6 or len(flags) != 8:
        raise _Corrupt
    (word,) = struct.unpack_from(bo + "I", flags, 0)
    cls = word & 0xFF
    if cls not in _MX_NUMERIC:
        return f"is {_MX_NAMES.get(cls, f'of MATLAB class {cls}')}, not a numeric array"
    if word & 0x0800:
        return "is a complex array, not a real one"
    if word & 0x0200:
        return "is a logical array, not a numeric one"
    mi, dims_raw, off = _subelement(matrix, off, bo)
    if mi != 5 or len(dims_raw) % 4 or not dims_raw:
        raise _Corrupt
    dims = struct.unpack(f"{bo}{len(dims_raw) // 4}i", dims_raw)
    if min(dims) < 0:
        raise _Corrupt
    if int(np.prod(dims, dtype=np.float64)) > max_elements:
        return f"has shape {'x'.join(map(str, dims))}; at most {max_elements} numbers are expected"
    _, _, off = _subelement(matrix, off, bo)  # name
    mi, data, _ = _subelement(matrix, off, bo)
    count = int(np.prod(dims))
    if mi not in _MI_DTYPES:
        raise _Corrupt
    dt = np.dtype(bo + _MI_DTYPES[mi])
    if len(data) != count * dt.itemsize:
        raise _Corrupt
    return np.frombuffer(data, dtype=dt, count=count).astype(_MX_NUMERIC[cls]).reshape(dims, order="F")


def read_mat_v5(
    raw: bytes, wanted: Collection[str], max_elements: int, max_bytes: int,
) -> tuple[dict[str, np.ndarray | str], list[str]]:
    """The wanted numeric variables of a MAT v5 file.

    Parameters
    ----------
    raw : bytes
        The whole file (:func:`is_mat_v5` true).
    wanted : collection of str
        Variable names to decode; all others are skipped unread.
    max_elements : int
        A wanted variable with more elements is reported, not decoded.
    max_bytes : int
        A wanted compressed variable that inflates to more is an error.

    Returns
    -------
    values : dict
        Name -> array in MATLAB's shape and class (double -> float64, int8 -> int8, ...),
        or a string saying what the variable is
        instead (``"is a cell array, not a numeric array"``); absent names are absent.
    names : list of str
        Every variable name in the file, in order.

    Raises
    ------
    MatFormatError
        v7.3 (HDF5) files, truncated or corrupt elements, repeated or oversized wanted ones.
    """
    bo = _byte_order(raw)
    out: dict[str, np.ndarray | str] = {}
    names: list[str] = []
    for pos, name, matrix in _variables(raw, max_bytes, wanted):
        names.append(name)
        if matrix is None:
            continue
        if name in out:
            raise MatFormatError(f"'{name}' appears twice")
        try:
            out[name] = _array(matrix, bo, max_elements)
        except (_Corrupt, struct.error, ValueError):
            raise _corrupt(pos) from None
    return out, names


# --- structs (MATLAB's toStruct exports) -----------------------------------------------------

_MX_STRUCT, _MX_CHAR, _MX_OPAQUE = 2, 4, 17
_MI_INT8, _MI_INT32, _MI_UINT8, _MI_UINT16, _MI_UTF8, _MI_UTF16 = 1, 5, 2, 4, 16, 17
#: nesting a calibration struct never exceeds (stereo struct > camera struct > pose struct)
_MAX_DEPTH = 6


class Unread(str):
    """A value the tree reader did not decode; the text says what it is
    (``"a cell array"``, ``"a 54x2 array (more numbers than expected)"``)."""


def _tree_value(matrix: bytes, bo: str, max_elements: int, depth: int):
    """A miMATRIX element (its tag included) as an array, a str, a dict (1x1 struct) or an
    :class:`Unread` note."""
    if len(matrix) == 8:  # an empty element: MATLAB's [] in a struct field
        return np.zeros((0, 0))
    mi, flags, off = _subelement(matrix, 8, bo)
    if mi != 6 or len(flags) != 8:
        raise _Corrupt
    (word,) = struct.unpack_from(bo + "I", flags, 0)
    cls = word & 0xFF
    mi, dims_raw, off = _subelement(matrix, off, bo)
    if mi != 5 or len(dims_raw) % 4 or not dims_raw:
        raise _Corrupt
    dims = struct.unpack(f"{bo}{len(dims_raw) // 4}i", dims_raw)
    if min(dims) < 0:
        raise _Corrupt
    count = int(np.prod(dims, dtype=np.float64))
    shape = "x".join(map(str, dims))
    if cls == _MX_CHAR:
        _, _, off = _subelement(matrix, off, bo)  # name
        mi, data, _ = _subelement(matrix, off, bo)
        if count > 4096:
            return Unread(f"a {shape} string (too long)")
        codec = {_MI_UTF8: "utf-8", _MI_UINT8: "latin-1", _MI_INT8: "latin-1"}.get(mi)
        if codec is not None:
            chars = data.decode(codec, "replace")
        elif mi in (_MI_UINT16, _MI_UTF16):
            chars = "".join(map(chr, struct.unpack(f"{bo}{len(data) // 2}H", data)))
        else:
            raise _Corrupt
        if len(dims) == 2 and dims[0] > 1:  # a char matrix: column-major rows
            return Unread(f"a {shape} char matrix, not a string")
        return chars
    if cls == _MX_STRUCT:
        if depth >= _MAX_DEPTH:
            return Unread("a struct nested too deep")
        _, _, off = _subelement(matrix, off, bo)  # name
        mi, raw_len, off = _subelement(matrix, off, bo)
        if mi != _MI_INT32 or len(raw_len) != 4:
            raise _Corrupt
        (flen,) = struct.unpack(bo + "i", raw_len)
        mi, raw_names, off = _subelement(matrix, off, bo)
        if flen <= 0 or len(raw_names) % flen:
            raise _Corrupt
        fields = [raw_names[i : i + flen].split(b"\0", 1)[0].decode("latin-1") for i in range(0, len(raw_names), flen)]
        if count != 1:
            return Unread(f"a {shape} struct array")
        out: dict = {}
        for name in fields:
            if off + 8 > len(matrix):
                raise _Corrupt
            mi, n = struct.unpack_from(bo + "II", matrix, off)
            if mi != _MI_MATRIX or off + 8 + n > len(matrix):
                raise _Corrupt
            out[name] = _tree_value(matrix[off : off + 8 + n], bo, max_elements, depth + 1)
            off += 8 + ((n + 7) // 8) * 8
        return out
    if cls not in _MX_NUMERIC:
        what = {_MX_OPAQUE: "a MATLAB object"}.get(cls) or _MX_NAMES.get(cls, f"of MATLAB class {cls}")
        return Unread(what)
    if count > max_elements:
        return Unread(f"a {shape} array (more than {max_elements} numbers)")
    a = _array(matrix, bo, max_elements)
    return Unread(a.removeprefix("is ")) if isinstance(a, str) else a


def read_mat_v5_tree(raw: bytes, max_elements: int, max_bytes: int) -> dict[str, object]:
    """Every variable of a MAT v5 file, structs as nested dicts (MATLAB ``toStruct`` output).

    Parameters
    ----------
    raw : bytes
        The whole file (:func:`is_mat_v5` true).
    max_elements : int
        A numeric array with more elements is not decoded (an :class:`Unread` note).
    max_bytes : int
        A compressed variable that inflates to more is an error.

    Returns
    -------
    dict
        Name -> float64/int array in MATLAB's shape and class, str (a char row), dict (a 1x1
        struct, recursively) or :class:`Unread` (cells, objects, struct arrays, large arrays).

    Raises
    ------
    MatFormatError
        v7.3 (HDF5) files, truncated, corrupt or oversized elements, repeated names.
    """
    bo = _byte_order(raw)
    out: dict[str, object] = {}
    for pos, name, matrix in _variables(raw, max_bytes, None):
        if matrix is None:  # not a matrix element
            continue
        if name in out:
            raise MatFormatError(f"'{name}' appears twice")
        try:
            out[name] = _tree_value(matrix, bo, max_elements, 0)
        except (_Corrupt, struct.error, ValueError):
            raise _corrupt(pos) from None
    return out
