"""Canny's pixel kernels (thesis 3.5.1-3.5.3), private to :mod:`throwcli.stages.canny`.

Row kernels shared by the fused pass (:mod:`throwcli.stages._canny_fused`) and the
whole-image kernels behind the sub-step wrappers (``canny.gaussian3``, ``sobel``,
``nonmax_suppress``, ``auto_thresholds``), so the two paths cannot disagree. They see only
arrays and scalars; the wrappers in :mod:`throwcli.stages.canny` validate. The choices that
make the result equal to OpenCV's are described in that module's docstring.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

#: tan(22.5 deg) in Q15, OpenCV's TG22 (thesis 3.5.3's sector boundary).
TG22_Q15 = 13573
#: Codes of the padded NMS map: weak (low < |G| <= high) and strong / edge (|G| > high).
WEAK = 1
EDGE = 2


# ----------------------------------------------------------------------------------------
# row kernels (shared by the fused pass and the whole-image kernels)
# ----------------------------------------------------------------------------------------
@njit(cache=True, nogil=True)
def _blur_px(u, c, d, jl, j, jr):
    s = (
        np.int32(u[jl]) + 2 * np.int32(u[j]) + np.int32(u[jr])
        + 2 * (np.int32(c[jl]) + 2 * np.int32(c[j]) + np.int32(c[jr]))
        + np.int32(d[jl]) + 2 * np.int32(d[j]) + np.int32(d[jr])
    )
    return np.uint8((s + 8) >> 4)


@njit(cache=True, nogil=True)
def blur_row(u, c, d, out):
    """One row of the 3x3 Gaussian (thesis 3.5.1, eq. 3.5.1); u, c, d: rows above/at/below.

    Columns reflect-101 at the ends (column -1 reads column 1).
    """
    w = c.shape[0]
    out[0] = _blur_px(u, c, d, 1, 0, 1)
    for j in range(1, w - 1):
        s = (
            np.int32(u[j - 1]) + 2 * np.int32(u[j]) + np.int32(u[j + 1])
            + 2 * (np.int32(c[j - 1]) + 2 * np.int32(c[j]) + np.int32(c[j + 1]))
            + np.int32(d[j - 1]) + 2 * np.int32(d[j]) + np.int32(d[j + 1])
        )
        out[j] = np.uint8((s + 8) >> 4)
    out[w - 1] = _blur_px(u, c, d, w - 2, w - 1, w - 2)


@njit(cache=True, nogil=True)
def _reflect101(r, n):
    if r < 0:
        return -r
    if r >= n:
        return 2 * n - 2 - r
    return r


@njit(cache=True, nogil=True, inline="always")
def _sobel_xy(u, c, d, jl, j, jr):
    """Sobel Gx, Gy of column ``j`` from rows ``u, c, d`` with neighbour columns ``jl, jr``
    (thesis 3.5.2, eqs. 3.5.2-3.5.3), int32."""
    x = (
        (np.int32(u[jr]) - np.int32(u[jl]))
        + 2 * (np.int32(c[jr]) - np.int32(c[jl]))
        + (np.int32(d[jr]) - np.int32(d[jl]))
    )
    y = (
        (np.int32(d[jl]) + 2 * np.int32(d[j]) + np.int32(d[jr]))
        - (np.int32(u[jl]) + 2 * np.int32(u[j]) + np.int32(u[jr]))
    )
    return x, y


@njit(cache=True, nogil=True)
def _sobel_px(u, c, d, jl, j, jr, gx, gy, mag):
    x, y = _sobel_xy(u, c, d, jl, j, jr)
    gx[j] = x
    gy[j] = y
    mag[j + 1] = x * x + y * y


@njit(cache=True, nogil=True)
def sobel_row(u, c, d, gx, gy, mag):
    """One row of Sobel Gx, Gy and |G|^2 (thesis 3.5.2, eqs. 3.5.2-3.5.4).

    Columns replicate at the ends; ``mag`` is padded by one zero column on each side
    (``mag[j + 1]`` is column j) so NMS can read outside the image without a test.
    Returns the row's largest |G|^2 (NMS skips rows with nothing above the low threshold).
    """
    w = c.shape[0]
    _sobel_px(u, c, d, 0, 0, 1, gx, gy, mag)
    top = np.int32(0)
    for j in range(1, w - 1):
        x, y = _sobel_xy(u, c, d, j - 1, j, j + 1)
        gx[j] = x
        gy[j] = y
        mm = np.int32(x * x + y * y)
        mag[j + 1] = mm
        top = max(top, mm)
    _sobel_px(u, c, d, w - 2, w - 1, w - 1, gx, gy, mag)
    return max(top, mag[1], mag[w])


@njit(cache=True, nogil=True, inline="always")
def _sector(xs, ys):
    """The NMS sector of a gradient (thesis 3.5.3; see :func:`sobel_sector_row`)."""
    x = np.int32(abs(xs))
    y = np.int32(abs(ys)) << 15
    tg22x = x * np.int32(TG22_Q15)
    tg67x = tg22x + (x << 16)
    diag = np.uint8(2) + np.uint8((xs ^ ys) < 0)
    return np.uint8(0) if y < tg22x else (np.uint8(1) if y > tg67x else diag)


@njit(cache=True, nogil=True)
def _sector_px(u, c, d, jl, j, jr, sector, mag):
    """One border pixel of :func:`sobel_sector_row` (thesis 3.5.2, replicated columns)."""
    x, y = _sobel_xy(u, c, d, jl, j, jr)
    mag[j + 1] = x * x + y * y
    sector[j] = _sector(x, y)


@njit(cache=True, nogil=True)
def sobel_sector_row(u, c, d, sector, mag):
    """:func:`sobel_row` keeping, instead of Gx and Gy, each pixel's NMS sector (thesis
    3.5.3: 0 horizontal, 1 vertical, 2 the diagonal where Gx and Gy share a sign, 3 the
    other; OpenCV's Q15 test as in :func:`nms_map_row`), one byte a pixel: what auto mode
    keeps of a whole image until its thresholds are known. Returns the row's largest
    |G|^2."""
    w = c.shape[0]
    _sector_px(u, c, d, 0, 0, 1, sector, mag)
    top = np.int32(0)
    for j in range(1, w - 1):
        x, y = _sobel_xy(u, c, d, j - 1, j, j + 1)
        mm = np.int32(x * x + y * y)
        mag[j + 1] = mm
        top = max(top, mm)
        sector[j] = _sector(x, y)
    _sector_px(u, c, d, w - 2, w - 1, w - 1, sector, mag)
    return max(top, mag[1], mag[w])


@njit(cache=True, nogil=True)
def _push_strong(maprow, w, queue, qn, pbase):
    for j in range(w):
        if maprow[j + 1] == EDGE:
            queue[qn] = pbase + j
            qn += 1
    return qn


@njit(cache=True, nogil=True)
def nms_map_row(mp, ma, mn, gx, gy, lo2, hi2, maprow):
    """Non-maximum suppression + classification of one row (thesis 3.5.3, eq. 3.5.5).

    mp, ma, mn: |G|^2 of the rows above, at and below, padded by one zero column.
    Writes 0 (suppressed or |G| <= low), 1 (weak) or 2 (|G| > high) to ``maprow[j + 1]``;
    returns the number of 2s.
    OpenCV's four sectors in Q15: |Gy| < tan(22.5)|Gx| compares left/right,
    |Gy| > tan(67.5)|Gx| up/down, otherwise the diagonal the signs point along. Ties as
    OpenCV: ``m > a and m >= b`` horizontally and vertically, ``m > a and m > b`` on the
    diagonals. Written with selects, not branches (the sector is unpredictable on
    textured frames), and with the body inline (a call per pixel would cost more than
    the test), so the loop vectorises; the padding makes all eight loads safe.
    """
    w = gx.shape[0]
    lo = np.int32(lo2)
    hi = np.int32(hi2)
    n_strong = 0
    for j in range(w):
        m = ma[j + 1]
        xs = gx[j]
        ys = gy[j]
        x = np.int32(abs(xs))
        y = np.int32(abs(ys)) << 15
        tg22x = x * np.int32(TG22_Q15)
        tg67x = tg22x + (x << 16)
        horiz = y < tg22x
        vert = y > tg67x
        pos = (xs ^ ys) >= 0
        d_a = mp[j] if pos else mp[j + 2]
        d_b = mn[j + 2] if pos else mn[j]
        a = ma[j] if horiz else (mp[j + 1] if vert else d_a)
        b = ma[j + 2] if horiz else (mn[j + 1] if vert else d_b)
        tie = np.int32(1) if (horiz or vert) else np.int32(0)
        keep = (m > a) & (m > b - tie) & (m > lo)
        v = np.uint8(1 + (m > hi)) if keep else np.uint8(0)
        maprow[j + 1] = v
        n_strong += v >> 1
    return n_strong


@njit(cache=True, nogil=True)
def nms_row(mp, ma, mn, gx, gy, lo2, hi2, maprow, queue, qn, pbase):
    """NMS + classification of one row, then strong pixels queued (thesis 3.5.3/3.5.4,
    footnote 4: the first queue is filled here). ``pbase + j`` is the padded linear index
    of column j; returns the new queue length."""
    if nms_map_row(mp, ma, mn, gx, gy, lo2, hi2, maprow) == 0:
        return qn
    return _push_strong(maprow, gx.shape[0], queue, qn, pbase)


@njit(cache=True, nogil=True, inline="always")
def nms_code(mf, p, W, sector, hi):
    """The map code (0, :data:`WEAK` or :data:`EDGE`) of the pixel at padded linear index
    ``p`` whose ``|G|^2 = mf[p]`` is above the low threshold: the comparisons and ties of
    :func:`nms_map_row` (thesis 3.5.3, eq. 3.5.5) in the pixel's ``sector``
    (:func:`sobel_sector_row`), written with branches for the few pixels that reach it.
    ``mf``: the padded |G|^2 image flattened (row length ``W``)."""
    m = mf[p]
    if sector == 0:
        keep = m > mf[p - 1] and m >= mf[p + 1]
    elif sector == 1:
        keep = m > mf[p - W] and m >= mf[p + W]
    elif sector == 2:
        keep = m > mf[p - W - 1] and m > mf[p + W + 1]
    else:
        keep = m > mf[p - W + 1] and m > mf[p + W - 1]
    if not keep:
        return np.uint8(0)
    return np.uint8(EDGE) if m > hi else np.uint8(WEAK)


@njit(cache=True, nogil=True)
def nms_sector_row(mp, ma, mn, sector, lo2, hi2, maprow, c0, c1):
    """:func:`nms_map_row` over columns ``[c0, c1)`` from the pixels' sectors
    (:func:`sobel_sector_row`) instead of their gradients: the same comparisons, ties and
    codes, as selects so that the loop vectorises. Returns the number of strong pixels."""
    lo = np.int32(lo2)
    hi = np.int32(hi2)
    n_strong = 0
    for j in range(c0, c1):
        m = ma[j + 1]
        s = sector[j]
        d_a = mp[j] if s == 2 else mp[j + 2]
        d_b = mn[j + 2] if s == 2 else mn[j]
        a = ma[j] if s == 0 else (mp[j + 1] if s == 1 else d_a)
        b = ma[j + 2] if s == 0 else (mn[j + 1] if s == 1 else d_b)
        tie = np.int32(1) if s < 2 else np.int32(0)
        keep = (m > a) & (m > b - tie) & (m > lo)
        v = np.uint8(1 + (m > hi)) if keep else np.uint8(0)
        maprow[j + 1] = v
        n_strong += v >> 1
    return n_strong


@njit(cache=True, nogil=True)
def nms_sectors(magp, sectors, rowtop, lo2, hi2, r0, r1, c0, c1, mapp, queue, qn):
    """:func:`nms_row` for auto mode, where the thresholds are known only after the whole
    |G| histogram, over the rows ``[r0, r1)`` and columns ``[c0, c1)`` of one image
    (:func:`nms_sector_row`), strong pixels queued in raster order.

    ``magp`` (h+2, w+2): the image's padded |G|^2, complete; ``sectors`` (h, w) its
    pixels' sectors; ``rowtop`` (h,) each row's largest |G|^2. Writes the box of the
    padded map ``mapp``; returns the new queue length.
    """
    W = magp.shape[1]
    for r in range(r0, r1):
        row = mapp[r + 1]
        if rowtop[r] <= lo2:
            row[c0 + 1 : c1 + 1] = 0  # nothing above low: no NMS needed
            continue
        if nms_sector_row(magp[r], magp[r + 1], magp[r + 2], sectors[r], lo2, hi2, row,
                          c0, c1) == 0:
            continue
        base = (r + 1) * W
        for c in range(c0 + 1, c1 + 1):
            if row[c] == EDGE:
                queue[qn] = base + c
                qn += 1
    return qn


@njit(cache=True, nogil=True)
def hist_row(mag, tmpv, hist):
    """Add one padded |G|^2 row to the integer-|G| histogram ``hist`` (4, N_BINS).

    floor(sqrt) is taken vectorised in float32, which is the exact integer square root in
    this range; four interleaved sub-histograms keep consecutive increments of one busy bin
    from waiting on each other (they are summed when the thresholds are derived).
    """
    w = mag.shape[0] - 2
    for j in range(w):
        # exact without a correction: |G|^2 <= 2 * 1020^2 < 2^22 is exact in float32, and
        # for k = isqrt(m) < 2896 the correctly rounded root stays in [k, k + 1): the root
        # of a non-square lies below k + 1 by more than 1 / (2 (k + 1)), above half an ulp
        # (an exhaustive check over every m < 2^22 agrees)
        tmpv[j] = np.int32(math.sqrt(np.float32(mag[j + 1])))
    j = 0
    while j + 4 <= w:
        hist[0, tmpv[j]] += 1
        hist[1, tmpv[j + 1]] += 1
        hist[2, tmpv[j + 2]] += 1
        hist[3, tmpv[j + 3]] += 1
        j += 4
    while j < w:
        hist[0, tmpv[j]] += 1
        j += 1


@njit(cache=True, nogil=True)
def blur_band(S, soff, h, b0, b1, blurbuf, boff):
    for r in range(b0, b1):
        ru = _reflect101(r - 1, h) - soff
        rd = _reflect101(r + 1, h) - soff
        blur_row(S[ru], S[r - soff], S[rd], blurbuf[boff + r - b0])



# ----------------------------------------------------------------------------------------
# whole-image kernels behind the sub-step wrappers
# ----------------------------------------------------------------------------------------
@njit(cache=True, nogil=True)
def gaussian_image(src, out):
    """Thesis 3.5.1 on a whole image (reflect-101 border)."""
    blur_band(src, 0, src.shape[0], 0, src.shape[0], out, 0)


@njit(cache=True, nogil=True)
def sobel_image(img, gx, gy, magp):
    """Thesis 3.5.2 on a whole image; ``magp`` (h+2, w+2) gets |G|^2 with a zero border."""
    h = img.shape[0]
    for r in range(h):
        sobel_row(img[max(r - 1, 0)], img[r], img[min(r + 1, h - 1)], gx[r], gy[r],
                  magp[r + 1])


@njit(cache=True, nogil=True)
def magnitude_image(gx, gy, magp):
    h, w = gx.shape
    for r in range(h):
        for j in range(w):
            x = gx[r, j]
            y = gy[r, j]
            magp[r + 1, j + 1] = x * x + y * y


@njit(cache=True, nogil=True)
def nms_image(gx, gy, magp, lo2, hi2, mapp, queue):
    """Thesis 3.5.3 on whole-image gradients; returns the strong count."""
    h, w = gx.shape
    W = w + 2
    qn = 0
    for r in range(h):
        qn = nms_row(magp[r], magp[r + 1], magp[r + 2], gx[r], gy[r], lo2, hi2,
                     mapp[r + 1], queue, qn, (r + 1) * W + 1)
    return qn


@njit(cache=True, nogil=True)
def hist_image(magp, hrow, hist4, hist):
    hist4[:] = 0
    for r in range(1, magp.shape[0] - 1):
        hist_row(magp[r], hrow, hist4)
    for v in range(hist.shape[0]):
        hist[v] = hist4[0, v] + hist4[1, v] + hist4[2, v] + hist4[3, v]


@njit(cache=True, nogil=True)
def strong_from_map(mapp, queue):
    """Queue the strong pixels of a padded map in raster order."""
    h, W = mapp.shape
    qn = 0
    for r in range(1, h - 1):
        for c in range(1, W - 1):
            if mapp[r, c] == EDGE:
                queue[qn] = r * W + c
                qn += 1
    return qn

