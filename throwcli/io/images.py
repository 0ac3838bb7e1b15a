"""BMP loading with validation: 8-bit grey, 24-bit and 32-bit colour in, 8-bit grey out.

``cv2.imread`` returns None for many problems and silently decodes some truncated files, so
the file and its header are checked first: a regular file of a size a BMP of the allowed
dimensions can have, the ``BM`` magic, the declared dimensions against the bounds (the
caller's, e.g. the camera frame, and :data:`throwcli.config.MAX_IMAGE_SIDE_PX` /
:data:`~throwcli.config.MAX_IMAGE_PIXELS`) and, for uncompressed BMPs, the pixel array
against the file length. Nothing is decoded, so nothing large is allocated, before the
header has passed: a 1 KB RLE file cannot declare 32000x32000 px.
"""

from __future__ import annotations

import os
import stat
import struct
from pathlib import Path

import numpy as np

from throwcli import config
from throwcli.errors import InputError

_BI_RGB = 0
_BI_RLE8 = 1
_BI_RLE4 = 2
_BI_BITFIELDS = 3
_BI_ALPHABITFIELDS = 6
_COMPRESSIONS = {_BI_RGB, _BI_RLE8, _BI_RLE4, _BI_BITFIELDS, _BI_ALPHABITFIELDS}
#: room for headers, bit masks and a colour table beyond the pixel array
_HEADER_SLACK_BYTES = 1 << 16
#: the DIB header sizes that exist (core, info, v2, v3, OS/2 v2, v4, v5)
_DIB_SIZES = {12, 40, 52, 56, 64, 108, 124}
#: bytes an uncompressed file may carry past its pixel array (some writers pad the file to
#: an even or aligned length; a v5 header's colour profile there is allowed for on top): more
#: means the header's size or bit depth does not describe the file
_TRAILING_SLACK_BYTES = 64


class ImageSizeError(InputError):
    """An image whose declared size is above the bounds or not the size expected (exit 3)."""


def _shape_bound(max_shape: tuple[int, int] | None) -> tuple[int, int]:
    h = config.MAX_IMAGE_SIDE_PX if max_shape is None else min(int(max_shape[0]), config.MAX_IMAGE_SIDE_PX)
    w = config.MAX_IMAGE_SIDE_PX if max_shape is None else min(int(max_shape[1]), config.MAX_IMAGE_SIDE_PX)
    return h, w


def check_bmp_header(
    path: Path,
    data: bytes,
    max_shape: tuple[int, int] | None = None,
    expected_shape: tuple[int, int] | None = None,
) -> tuple[int, int, int]:
    """Validate a BMP's headers against its bytes and the size bounds.

    Parameters
    ----------
    path : Path
        For messages.
    data : bytes
        The whole file.
    max_shape : (height, width), optional
        The largest image allowed (e.g. the camera frame); never above
        :data:`throwcli.config.MAX_IMAGE_SIDE_PX` per side and
        :data:`throwcli.config.MAX_IMAGE_PIXELS` in all.
    expected_shape : (height, width), optional
        The one size allowed.

    Returns
    -------
    (width, height, bits per pixel)

    Raises
    ------
    ImageSizeError
        Dimensions above the bounds or other than ``expected_shape``.
    InputError
        Anything else wrong with the header or the file's length.
    """
    if len(data) == 0:
        raise InputError(path, "empty file")
    if len(data) < 26 or data[:2] != b"BM":
        raise InputError(path, "not a BMP file (missing 'BM' signature)")
    declared_size, _, _, pixel_offset, dib_size = struct.unpack_from("<IHHII", data, 2)
    if dib_size not in _DIB_SIZES:
        raise InputError(path, f"invalid BMP header size {dib_size} (a BMP header is one of {sorted(_DIB_SIZES)} bytes)")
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
    if compression not in _COMPRESSIONS or (compression == _BI_RLE8 and bpp != 8) or (compression == _BI_RLE4 and bpp != 4):
        raise InputError(path, f"unsupported BMP compression {compression} at {bpp} bits per pixel")
    if expected_shape is not None and (height_abs, width) != tuple(expected_shape):
        raise ImageSizeError(path, f"image is {width}x{height_abs}, expected {expected_shape[1]}x{expected_shape[0]}")
    max_h, max_w = _shape_bound(max_shape)
    if width > max_w or height_abs > max_h:
        what = f"the {max_w}x{max_h} camera frame" if max_shape is not None else f"the maximum {config.MAX_IMAGE_SIDE_PX} px per side"
        raise ImageSizeError(path, f"BMP declares {width}x{height_abs} px, larger than {what}")
    if width * height_abs > config.MAX_IMAGE_PIXELS:
        raise ImageSizeError(path, f"BMP declares {width}x{height_abs} px, more than the maximum {config.MAX_IMAGE_PIXELS} pixels")
    # the pixel array must start after the headers, the bit masks and the colour table: a
    # header that contradicts its file is misread silently by decoders, so it is refused
    colours = 0
    if bpp <= 8:
        clr_used = 0 if dib_size == 12 else struct.unpack_from("<I", data, 46)[0]
        if clr_used > (1 << bpp):
            raise InputError(path, f"BMP declares {clr_used} palette colours, more than {1 << bpp} at {bpp} bits per pixel")
        colours = clr_used or (1 << bpp)
    masks = 12 if dib_size == 40 and compression == _BI_BITFIELDS else 16 if dib_size == 40 and compression == _BI_ALPHABITFIELDS else 0
    first_pixel = 14 + dib_size + masks + colours * (3 if dib_size == 12 else 4)
    if not first_pixel <= pixel_offset <= len(data):
        raise InputError(path, f"BMP pixel data offset {pixel_offset} is not between the end of its headers and palette "
                               f"({first_pixel}) and the end of the file ({len(data)})")
    if compression in (_BI_RGB, _BI_BITFIELDS, _BI_ALPHABITFIELDS):
        stride = ((width * bpp + 31) // 32) * 4
        needed = pixel_offset + stride * height_abs
        if len(data) < needed:
            raise InputError(path, f"truncated BMP: {len(data)} bytes, header needs {needed}")
        end = needed
        if dib_size == 124:  # a v5 header's colour profile may follow the pixels
            prof_off, prof_size = struct.unpack_from("<II", data, 14 + 112)
            end = max(end, min(len(data), 14 + prof_off + prof_size))
        # bytes inserted into or cut from the pixels shift every row after them: a file whose
        # length contradicts its own plausible size field is refused (writers that leave the
        # field 0 or set it below the pixel array are not judged by it)
        if declared_size >= needed and len(data) != declared_size:
            raise InputError(path, f"BMP is {len(data)} bytes but its header says {declared_size}: the file was altered or cut")
        if len(data) > end + _TRAILING_SLACK_BYTES:
            raise InputError(path, f"BMP has {len(data) - needed} bytes beyond the pixel array its header declares "
                                   f"({width}x{height_abs} px at {bpp} bits per pixel): the header does not match the file")
        if bpp == 8 and colours < 256:
            # every pixel must index the palette; padding bytes are zero
            rows = np.frombuffer(data, dtype=np.uint8, count=stride * height_abs, offset=pixel_offset).reshape(height_abs, stride)
            top = int(rows[:, :width].max())
            if top >= colours:
                raise InputError(path, f"BMP pixel value {top} indexes past its {colours}-colour palette")
    elif declared_size and len(data) < declared_size:
        raise InputError(path, f"truncated BMP: {len(data)} bytes, header says {declared_size}")
    return width, height_abs, bpp


def bmp_shape(path: str | Path) -> tuple[int, int] | None:
    """(height, width) as a BMP's header declares it, from its first bytes; None where the
    file cannot be read or its header is not a BMP's (never raises)."""
    try:
        with open(path, "rb") as fh:
            head = fh.read(26)
    except OSError:
        return None
    if len(head) < 26 or head[:2] != b"BM":
        return None
    dib_size = struct.unpack_from("<I", head, 14)[0]
    if dib_size == 12:
        width, height = struct.unpack_from("<HH", head, 18)
    else:
        width, height = struct.unpack_from("<ii", head, 18)
    return (abs(height), width) if width > 0 and height != 0 else None


def decode_grey(path: Path, data: bytes) -> np.ndarray:
    """Decode validated BMP bytes to a C-contiguous uint8 grey image (thesis 3.3.3)."""
    import cv2

    buf = np.frombuffer(data, dtype=np.uint8)
    log = cv2.utils.logging
    level = log.getLogLevel()
    # imdecode logs its own failures on stderr; the InputError below is the one report
    log.setLogLevel(log.LOG_LEVEL_SILENT)
    try:
        img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
    except cv2.error:  # OpenCV's own size bounds raise instead of returning None
        img = None
    finally:
        log.setLogLevel(level)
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


def _read_image_bytes(path: Path, max_shape: tuple[int, int] | None) -> bytes:
    # stat first: a FIFO or a device would block or never end, and a file longer than any
    # BMP of the allowed size is not read into memory
    try:
        st = os.stat(path)
    except FileNotFoundError:
        raise InputError(path, "image file not found") from None
    except OSError as exc:
        raise InputError(path, f"cannot read image ({exc.strerror})") from None
    if stat.S_ISDIR(st.st_mode):
        raise InputError(path, "is a directory, not an image")
    if not stat.S_ISREG(st.st_mode):
        raise InputError(path, "not a regular file")
    h, w = _shape_bound(max_shape)
    limit = min(h * (4 * w + 4), 4 * config.MAX_IMAGE_PIXELS + 4 * h) + _HEADER_SLACK_BYTES
    if st.st_size > limit:
        raise ImageSizeError(path, f"file is {st.st_size} bytes, more than a BMP within the size bounds can hold ({limit})")
    try:
        return path.read_bytes()
    except IsADirectoryError:
        raise InputError(path, "is a directory, not an image") from None
    except OSError as exc:
        raise InputError(path, f"cannot read image ({exc.strerror})") from None


def load_grey_bmp(
    path: str | Path,
    expected_shape: tuple[int, int] | None = None,
    max_shape: tuple[int, int] | None = None,
) -> np.ndarray:
    """Read a BMP as 8-bit grey, raising :class:`InputError` for any problem.

    Parameters
    ----------
    path : path-like
    expected_shape : (height, width), optional
        If given, an image of another size is an error (checked from the header, before
        decoding).
    max_shape : (height, width), optional
        The largest image allowed, e.g. the camera frame for a subimage (checked from the
        header, before decoding).

    Raises
    ------
    ImageSizeError
        The image declares a size above the bounds or other than ``expected_shape``.
    InputError
        The file is missing, not a regular file, or not a readable BMP.
    """
    path = Path(path)
    data = _read_image_bytes(path, max_shape)
    w, h, _ = check_bmp_header(path, data, max_shape=max_shape, expected_shape=expected_shape)
    img = decode_grey(path, data)
    if img.shape != (h, w):
        raise InputError(path, f"decoded size {img.shape[1]}x{img.shape[0]} differs from header {w}x{h}")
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
