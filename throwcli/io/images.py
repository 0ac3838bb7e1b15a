"""BMP loading with validation: 8-bit grey, 24-bit and 32-bit colour in, 8-bit grey out.

``cv2.imread`` returns None for many problems and silently decodes some truncated files, so
the header is checked first: the ``BM`` magic, the declared size against the real size, and
the pixel array against the file length.
"""

from __future__ import annotations

import struct
from pathlib import Path

import numpy as np

from throwcli.errors import InputError

_BI_RGB = 0
_BI_BITFIELDS = 3
_BI_ALPHABITFIELDS = 6


def check_bmp_header(path: Path, data: bytes) -> tuple[int, int, int]:
    """Validate a BMP's headers against its bytes; return (width, height, bits per pixel)."""
    if len(data) == 0:
        raise InputError(path, "empty file")
    if len(data) < 26 or data[:2] != b"BM":
        raise InputError(path, "not a BMP file (missing 'BM' signature)")
    declared_size, _, _, pixel_offset, dib_size = struct.unpack_from("<IHHII", data, 2)
    if dib_size < 12:
        raise InputError(path, f"invalid BMP header size {dib_size}")
    if len(data) < 14 + min(dib_size, 40):
        raise InputError(path, "truncated BMP header")
    if dib_size == 12:  # OS/2 BITMAPCOREHEADER
        width, height, _, bpp = struct.unpack_from("<HHHH", data, 18)
        compression = _BI_RGB
    else:
        if len(data) < 54:
            raise InputError(path, "truncated BMP header")
        width, height, _, bpp, compression = struct.unpack_from("<iiHHI", data, 18)
    height_abs = abs(height)
    if width <= 0 or height_abs == 0:
        raise InputError(path, f"BMP has invalid size {width}x{height}")
    if bpp not in (1, 4, 8, 16, 24, 32):
        raise InputError(path, f"unsupported BMP bit depth {bpp}")
    if compression in (_BI_RGB, _BI_BITFIELDS, _BI_ALPHABITFIELDS):
        stride = ((width * bpp + 31) // 32) * 4
        needed = pixel_offset + stride * height_abs
        if len(data) < needed:
            raise InputError(path, f"truncated BMP: {len(data)} bytes, header needs {needed}")
    elif declared_size and len(data) < declared_size:
        raise InputError(path, f"truncated BMP: {len(data)} bytes, header says {declared_size}")
    return width, height_abs, bpp


def decode_grey(path: Path, data: bytes) -> np.ndarray:
    """Decode validated BMP bytes to a C-contiguous uint8 grey image (thesis 3.3.3)."""
    import cv2

    buf = np.frombuffer(data, dtype=np.uint8)
    img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
    if img is None:
        raise InputError(path, "OpenCV could not decode the image")
    if img.dtype != np.uint8:
        raise InputError(path, f"unsupported pixel type {img.dtype}")
    if img.ndim == 3:
        if img.shape[2] == 3:
            img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)
        elif img.shape[2] == 4:
            img = cv2.cvtColor(img, cv2.COLOR_BGRA2GRAY)
        elif img.shape[2] == 1:
            img = img[:, :, 0]
        else:
            raise InputError(path, f"unsupported channel count {img.shape[2]}")
    return np.ascontiguousarray(img)


def load_grey_bmp(path: str | Path, expected_shape: tuple[int, int] | None = None) -> np.ndarray:
    """Read a BMP as 8-bit grey, raising :class:`InputError` for any problem.

    Parameters
    ----------
    path : path-like
    expected_shape : (height, width), optional
        If given, an image of another size is an error.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise InputError(path, "image file not found") from None
    except IsADirectoryError:
        raise InputError(path, "is a directory, not an image") from None
    except OSError as exc:
        raise InputError(path, f"cannot read image ({exc.strerror})") from None
    w, h, _ = check_bmp_header(path, data)
    img = decode_grey(path, data)
    if img.shape != (h, w):
        raise InputError(path, f"decoded size {img.shape[1]}x{img.shape[0]} differs from header {w}x{h}")
    if expected_shape is not None and img.shape != tuple(expected_shape):
        raise InputError(
            path, f"image is {img.shape[1]}x{img.shape[0]}, expected {expected_shape[1]}x{expected_shape[0]}"
        )
    return img


def save_grey_bmp(path: str | Path, img: np.ndarray) -> None:
    """Write an 8-bit grey BMP atomically."""
    import cv2

    from throwcli.io.atomic import atomic_path

    ok, buf = cv2.imencode(".bmp", np.ascontiguousarray(img, dtype=np.uint8))
    if not ok:  # pragma: no cover - OpenCV always encodes uint8 BMP
        raise RuntimeError(f"cannot encode {path}")
    with atomic_path(path) as tmp:
        tmp.write_bytes(buf.tobytes())
