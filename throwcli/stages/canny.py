"""Canny edge detector (thesis 3.5), fused with background subtraction (thesis 3.4).

Steps and the choices that make the result equal to OpenCV's
``cv2.Canny(cv2.GaussianBlur(img, (3, 3), 0), low, high, L2gradient=True)``:

* 3.5.1 Gaussian ``(1 2 1)^T (1 2 1) / 16`` in integers, rounded ``(s + 8) >> 4`` (what
  OpenCV's bit-exact fixed-point GaussianBlur computes for 8-bit images). Border:
  reflect-101 (``cv2.BORDER_DEFAULT``: row -1 reads row 1), so no undefined memory is read
  and the outermost rows and columns are filtered like the others.
* 3.5.2 Sobel ``Gx``, ``Gy`` with a replicated border (``cv2.Canny``'s own choice);
  ``Gy`` is the lower row minus the upper row because image rows grow downwards (the
  thesis's figure 36 has the opposite sign, which changes no magnitude and no edge).
  ``|G|^2 = Gx^2 + Gy^2`` is kept as an exact integer; ``|G| > t`` is tested as
  ``|G|^2 > floor(t^2)``, which is the same test for integer ``|G|^2`` (and OpenCV's).
* 3.5.3 Non-maximum suppression with OpenCV's four sectors, decided in Q15 integers:
  ``|Gy| < tan(22.5) |Gx|`` horizontal (compare left/right), ``|Gy| > tan(67.5) |Gx|``
  vertical (up/down), otherwise the diagonal the gradient's signs point along. Ties are
  broken like OpenCV (``>`` on one side, ``>=`` on the other). Magnitudes outside the
  image count as 0.
* 3.5.4 Hysteresis from a queue of the strong pixels, filled during NMS (the thesis's
  footnote 4); a weak pixel is marked an edge when it is queued, so each pixel enters the
  queue at most once and the loop ends (the thesis's warning about endless loops).

The work runs in row bands: a band recomputes the two blurred rows and one gradient row
above and below it (its halo) instead of reading another band's results, so bands never
share writable memory and the output does not depend on the number of bands or threads.
The fused pass per band is subtract -> blur into a band buffer, then Sobel + magnitude +
NMS streaming through three-row ring buffers. Edge points are emitted in raster order by a
two-pass counting sort of the queue (col, then row), which is O(n) in the edge count.

Automatic thresholds (no profile needed) come from the frame's integer-|G| histogram:
``high = max(AUTO_HIGH_FLOOR, AUTO_HIGH_FACTOR * P(AUTO_PERCENTILE) of |G| > 0,
AUTO_NOISE_FACTOR * median |G|)``, ``low = AUTO_LOW_RATIO * high``. The percentile term
follows the ball's contrast (it changes ~3x over a flight); the median term (the noise level)
keeps high above the noise when the ball is small; the floor handles constant frames.
See docs/canny.md for the measured agreement with OpenCV and timings.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np
from numba import njit, prange

from throwcli import config
from throwcli.stages.background import _gate_points, _subtract_row, check_offsets
from throwcli.stages.roi import _annulus_filter

#: tan(22.5 deg) in Q15, OpenCV's TG22.
_TG22 = 13573
#: |G| <= sqrt(2) * 4 * 255 = 1442.5 for 8-bit input, so integer |G| fits 1443 bins.
N_BINS = 1444
#: OpenCV clamps thresholds to 32767 before squaring.
_T_MAX = 32767.0
_INT32_MAX = 2147483647

_WEAK = 1
_EDGE = 2


# ----------------------------------------------------------------------------------------
# row kernels (shared by the fused pass and the sub-step wrappers)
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
def _blur_row(u, c, d, out):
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


@njit(cache=True, nogil=True)
def _sobel_px(u, c, d, jl, j, jr, gx, gy, mag):
    x = (
        (np.int32(u[jr]) - np.int32(u[jl]))
        + 2 * (np.int32(c[jr]) - np.int32(c[jl]))
        + (np.int32(d[jr]) - np.int32(d[jl]))
    )
    y = (
        (np.int32(d[jl]) + 2 * np.int32(d[j]) + np.int32(d[jr]))
        - (np.int32(u[jl]) + 2 * np.int32(u[j]) + np.int32(u[jr]))
    )
    gx[j] = x
    gy[j] = y
    mag[j + 1] = x * x + y * y


@njit(cache=True, nogil=True)
def _sobel_row(u, c, d, gx, gy, mag):
    """One row of Sobel Gx, Gy and |G|^2 (thesis 3.5.2, eqs. 3.5.2-3.5.4).

    Columns replicate at the ends; ``mag`` is padded by one zero column on each side
    (``mag[j + 1]`` is column j) so NMS can read outside the image without a test.
    Returns the row's largest |G|^2 (NMS skips rows with nothing above the low threshold).
    """
    w = c.shape[0]
    _sobel_px(u, c, d, 0, 0, 1, gx, gy, mag)
    top = np.int32(0)
    for j in range(1, w - 1):
        x = (
            (np.int32(u[j + 1]) - np.int32(u[j - 1]))
            + 2 * (np.int32(c[j + 1]) - np.int32(c[j - 1]))
            + (np.int32(d[j + 1]) - np.int32(d[j - 1]))
        )
        y = (
            (np.int32(d[j - 1]) + 2 * np.int32(d[j]) + np.int32(d[j + 1]))
            - (np.int32(u[j - 1]) + 2 * np.int32(u[j]) + np.int32(u[j + 1]))
        )
        gx[j] = x
        gy[j] = y
        mm = np.int32(x * x + y * y)
        mag[j + 1] = mm
        top = max(top, mm)
    _sobel_px(u, c, d, w - 2, w - 1, w - 1, gx, gy, mag)
    return max(top, mag[1], mag[w])


@njit(cache=True, nogil=True)
def _push_strong(maprow, w, queue, qn, pbase):
    for j in range(w):
        if maprow[j + 1] == _EDGE:
            queue[qn] = pbase + j
            qn += 1
    return qn


@njit(cache=True, nogil=True)
def _nms_map_row(mp, ma, mn, gx, gy, lo2, hi2, maprow):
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
        tg22x = x * np.int32(_TG22)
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
def _nms_row(mp, ma, mn, gx, gy, lo2, hi2, maprow, queue, qn, pbase):
    """NMS + classification of one row, then strong pixels queued (thesis 3.5.3/3.5.4,
    footnote 4: the first queue is filled here). ``pbase + j`` is the padded linear index
    of column j; returns the new queue length."""
    if _nms_map_row(mp, ma, mn, gx, gy, lo2, hi2, maprow) == 0:
        return qn
    return _push_strong(maprow, gx.shape[0], queue, qn, pbase)


@njit(cache=True, nogil=True)
def _nms_row_mag(mp, ma, mn, gx, gy, maprow, out):
    """NMS of one row keeping |G|^2 of the local maxima (0 elsewhere); for auto mode,
    where the thresholds are known only after the whole |G| histogram.

    The same sector test as :func:`_nms_map_row` with ``low = 0`` (a local maximum needs
    ``|G|^2 > 0``), written straight to ``out`` instead of through a map row and a
    second pass. ``maprow`` is not used (kept for the callers' signature).
    """
    w = gx.shape[0]
    for j in range(w):
        m = ma[j + 1]
        xs = gx[j]
        ys = gy[j]
        x = np.int32(abs(xs))
        y = np.int32(abs(ys)) << 15
        tg22x = x * np.int32(_TG22)
        tg67x = tg22x + (x << 16)
        horiz = y < tg22x
        vert = y > tg67x
        pos = (xs ^ ys) >= 0
        d_a = mp[j] if pos else mp[j + 2]
        d_b = mn[j + 2] if pos else mn[j]
        a = ma[j] if horiz else (mp[j + 1] if vert else d_a)
        b = ma[j + 2] if horiz else (mn[j + 1] if vert else d_b)
        tie = np.int32(1) if (horiz or vert) else np.int32(0)
        keep = (m > a) & (m > b - tie) & (m > 0)
        out[j] = m if keep else np.int32(0)


@njit(cache=True, nogil=True)
def _hist_row(mag, tmpv, hist):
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
def _classify_row(nmsmag, lo2, hi2, maprow, queue, qn, pbase):
    """Thresholds applied to the auto-mode NMS row; the same output as :func:`_nms_row`
    (rows without a strong pixel skip the queueing scan)."""
    w = nmsmag.shape[0]
    lo = np.int32(lo2)
    hi = np.int32(hi2)
    n_strong = 0
    for j in range(w):
        m = nmsmag[j]
        v = np.uint8(1 + (m > hi)) if m > lo else np.uint8(0)
        maprow[j + 1] = v
        n_strong += v >> 1
    if n_strong == 0:
        return qn
    return _push_strong(maprow, w, queue, qn, pbase)


@njit(cache=True, nogil=True)
def _sq_threshold(t):
    """OpenCV's L2 threshold: |G| > t  <=>  |G|^2 > floor(t^2) (t clamped to 32767)."""
    if t <= 0.0:
        return np.int64(0)
    t = min(t, _T_MAX)
    return np.int64(math.floor(t * t))


# ----------------------------------------------------------------------------------------
# hysteresis and output
# ----------------------------------------------------------------------------------------
@njit(cache=True, nogil=True)
def _hysteresis(mapp, queue, n_strong):
    """Thesis 3.5.4: grow edges from the strong pixels through 8-connected weak ones.

    ``mapp`` is the padded map (zero border), ``queue[:n_strong]`` the strong pixels as
    padded linear indices. A weak pixel becomes an edge when queued, so every pixel is
    queued at most once; on return ``queue[:n]`` holds every edge pixel exactly once.
    """
    W = mapp.shape[1]
    flat = mapp.reshape(-1)
    head = 0
    tail = n_strong
    while head < tail:
        p = queue[head]
        head += 1
        q = p - W - 1
        if flat[q] == _WEAK:
            flat[q] = _EDGE
            queue[tail] = q
            tail += 1
        q = p - W
        if flat[q] == _WEAK:
            flat[q] = _EDGE
            queue[tail] = q
            tail += 1
        q = p - W + 1
        if flat[q] == _WEAK:
            flat[q] = _EDGE
            queue[tail] = q
            tail += 1
        q = p - 1
        if flat[q] == _WEAK:
            flat[q] = _EDGE
            queue[tail] = q
            tail += 1
        q = p + 1
        if flat[q] == _WEAK:
            flat[q] = _EDGE
            queue[tail] = q
            tail += 1
        q = p + W - 1
        if flat[q] == _WEAK:
            flat[q] = _EDGE
            queue[tail] = q
            tail += 1
        q = p + W
        if flat[q] == _WEAK:
            flat[q] = _EDGE
            queue[tail] = q
            tail += 1
        q = p + W + 1
        if flat[q] == _WEAK:
            flat[q] = _EDGE
            queue[tail] = q
            tail += 1
    return tail


@njit(cache=True, nogil=True)
def _emit(queue, n, W, edges, points, tmp, cnt):
    """Edge map (0/255) and points [x, y] in raster order from the queued edge pixels.

    Two stable counting sorts (by column, then by row) give row-major order in O(n), so
    the order never depends on how the queue was filled (bands, threads, CPU or CUDA).
    """
    h, w = edges.shape
    edges[:, :] = 0
    cnt[:w] = 0
    for i in range(n):
        cnt[queue[i] % W - 1] += 1
    acc = 0
    for c in range(w):
        k = cnt[c]
        cnt[c] = acc
        acc += k
    for i in range(n):
        p = queue[i]
        c = p % W - 1
        tmp[cnt[c]] = p
        cnt[c] += 1
    cnt[:h] = 0
    for i in range(n):
        cnt[tmp[i] // W - 1] += 1
    acc = 0
    for r in range(h):
        k = cnt[r]
        cnt[r] = acc
        acc += k
    for i in range(n):
        p = tmp[i]
        r = p // W - 1
        c = p % W - 1
        k = cnt[r]
        cnt[r] = k + 1
        points[k, 0] = c
        points[k, 1] = r
        edges[r, c] = 255
    return n


# ----------------------------------------------------------------------------------------
# automatic thresholds
# ----------------------------------------------------------------------------------------
@njit(cache=True, nogil=True)
def _hist_quantile(hist, start, frac):
    """Smallest bin v >= start with count(start..v) >= ceil(frac * n), n = count(start..)."""
    n = 0
    for v in range(start, hist.shape[0]):
        n += hist[v]
    if n == 0:
        return 0.0
    need = max(1, np.int64(math.ceil(frac * n)))
    acc = 0
    for v in range(start, hist.shape[0]):
        acc += hist[v]
        if acc >= need:
            return np.float64(v)
    return np.float64(hist.shape[0] - 1)


@njit(cache=True, nogil=True)
def _auto_from_hist(hist, percentile, factor, ratio, floor, noise_factor):
    """Automatic (low, high) from the integer-|G| histogram (see module docstring)."""
    high = max(
        floor,
        factor * _hist_quantile(hist, 1, percentile / 100.0),
        noise_factor * _hist_quantile(hist, 0, 0.5),
    )
    return ratio * high, high


# ----------------------------------------------------------------------------------------
# fused pass
# ----------------------------------------------------------------------------------------
@njit(cache=True, nogil=True)
def _blur_band(S, soff, h, b0, b1, blurbuf, boff):
    for r in range(b0, b1):
        ru = _reflect101(r - 1, h) - soff
        rd = _reflect101(r + 1, h) - soff
        _blur_row(S[ru], S[r - soff], S[rd], blurbuf[boff + r - b0])


@njit(cache=True, nogil=True)
def _band(src, bg, xo, yo, use_bg, r0, r1, subbuf, soffb, blurbuf, boff,
          gxr, gyr, magr, tops, auto, lo2, hi2, mapp, queue, qbase, nmsmag, hist, hrow):
    """Fused thesis 3.4 + 3.5.1-3.5.3 for image rows [r0, r1) of one image.

    Background subtraction and blur fill a band buffer (with a 2-row halo), then Sobel,
    |G|^2 and NMS stream through 3-row rings. Fixed thresholds: writes map rows and
    queues strong pixels at ``queue[qbase:]``; auto: writes NMS |G|^2 rows and the band's
    |G| histogram. Touches only its own rows of shared arrays. Returns the strong count.
    """
    h, w = src.shape
    b0 = max(0, r0 - 2)
    b1 = min(h, r1 + 2)
    if use_bg:
        s0 = max(0, b0 - 1)
        s1 = min(h, b1 + 1)
        for r in range(s0, s1):
            _subtract_row(src[r], bg[yo + r, xo : xo + w], subbuf[soffb + r - s0])
        _blur_band(subbuf, s0 - soffb, h, b0, b1, blurbuf, boff)
    else:
        _blur_band(src, 0, h, b0, b1, blurbuf, boff)
    if auto:
        hist[:] = 0
    W = w + 2
    qn = qbase
    for r in range(r0 - 1, r1 + 1):
        slot = (r + 3) % 3
        if r >= 0 and r < h:
            ru = max(r - 1, 0) - b0 + boff
            rd = min(r + 1, h - 1) - b0 + boff
            tops[slot] = _sobel_row(blurbuf[ru], blurbuf[r - b0 + boff], blurbuf[rd],
                                    gxr[slot], gyr[slot], magr[slot])
            if auto and r >= r0 and r < r1:
                _hist_row(magr[slot], hrow, hist)
        else:
            magr[slot, :] = 0
            tops[slot] = 0
        rn = r - 1
        if rn >= r0:
            sp = (rn + 2) % 3
            sa = (rn + 3) % 3
            sn = (rn + 4) % 3
            if auto:
                _nms_row_mag(magr[sp], magr[sa], magr[sn], gxr[sa], gyr[sa], mapp[rn + 1],
                             nmsmag[rn])
            elif tops[sa] <= lo2:
                mapp[rn + 1, 1 : w + 1] = 0  # nothing above low: no NMS needed
            else:
                qn = _nms_row(magr[sp], magr[sa], magr[sn], gxr[sa], gyr[sa],
                              lo2, hi2, mapp[rn + 1], queue, qn, (rn + 1) * W + 1)
    return qn - qbase


@njit(cache=True, nogil=True)
def _finish(k, nb, h, w, auto, auto_params, lows, highs, mapp, queue, strong, nmsmag,
            hist, histsum, tmp, cnt, edges, points, used):
    """Per image: thresholds (auto), strong queue in raster order, hysteresis, output."""
    W = w + 2
    if auto:
        hs = histsum[k]
        hs[:] = 0
        for b in range(nb):
            for q in range(hist.shape[1]):
                for v in range(hist.shape[2]):
                    hs[v] += hist[k * nb + b, q, v]
        lo, hi = _auto_from_hist(hs, auto_params[0], auto_params[1],
                                 auto_params[2], auto_params[3], auto_params[4])
        used[k, 0] = lo
        used[k, 1] = hi
        lo2 = _sq_threshold(lo)
        hi2 = _sq_threshold(hi)
        qn = 0
        for r in range(h):
            qn = _classify_row(nmsmag[k, r], lo2, hi2, mapp[k, r + 1], queue[k], qn,
                               (r + 1) * W + 1)
    else:
        used[k, 0] = lows[k]
        used[k, 1] = highs[k]
        # band segments start at r0 * w; close the gaps, keeping raster order
        qn = 0
        for b in range(nb):
            r0 = (b * h) // nb
            src = r0 * w
            n = strong[k * nb + b]
            if src != qn:
                for i in range(n):
                    queue[k, qn + i] = queue[k, src + i]
            qn += n
    n = _hysteresis(mapp[k], queue[k], qn)
    return _emit(queue[k], n, W, edges[k], points[k], tmp[k], cnt[k])


@njit(cache=True, nogil=True)
def _band_task(t, nb, subs, bgl, bgr, offsets, use_bg, auto, lows, highs, subbuf, blurbuf,
               gxr, gyr, magr, tops, mapp, queue, nmsmag, hist, hrow, strong):
    k = t // nb
    b = t % nb
    h, w = subs.shape[1], subs.shape[2]
    r0 = (b * h) // nb
    r1 = ((b + 1) * h) // nb
    bg = bgl if k == 0 else bgr
    lo2 = _sq_threshold(lows[k])
    hi2 = _sq_threshold(highs[k])
    strong[t] = _band(subs[k], bg, offsets[k, 0], offsets[k, 1], use_bg, r0, r1,
                      subbuf[k], r0 + 6 * b, blurbuf[k], r0 + 4 * b,
                      gxr[t], gyr[t], magr[t], tops[t], auto, lo2, hi2, mapp[k], queue[k],
                      r0 * w, nmsmag[k], hist[t], hrow[t])


@njit(cache=True, nogil=True)
def _post_gates(k, gate_on, gsubs, gbgl, gbgr, goffs, tau9, gband, gmasks, ann_on, gates,
                edges, points, n):
    """The edge gates of image ``k`` after its Canny, in the order the pipeline applies
    them: the background-change boundary (:func:`~throwcli.stages.background._gate_points`),
    then the predicted annulus (:func:`~throwcli.stages.roi._annulus_filter`)."""
    if gate_on:
        bg = gbgl if k == 0 else gbgr
        n = _gate_points(gsubs[k], bg, goffs[k, 0], goffs[k, 1], tau9, points[k], n,
                         gmasks[k], edges[k], gband)
    if ann_on and gates[k, 3] > 0.0:
        n = _annulus_filter(points[k], n, edges[k], gates[k, 0], gates[k, 1], gates[k, 2],
                            gates[k, 3])
    return n


@njit(cache=True, nogil=True, parallel=True)
def _run(n_img, nb, subs, bgl, bgr, offsets, use_bg, auto, auto_params, lows, highs,
         subbuf, blurbuf, gxr, gyr, magr, tops, mapp, queue, nmsmag, hist, hrow, histsum,
         strong, tmp, cnt, edges, points, n_points, used,
         gate_on, gbgl, gbgr, goffs, tau9, gband, gmasks, ann_on, gates):
    """Background subtraction + Canny for ``n_img`` images (thesis 3.4, 3.5), then the
    optional edge gates of the pipeline per image (``gate_on``, ``ann_on``).

    One parallel region over the images when each image is one band; otherwise a region
    over (image, band) tasks and a second over images for the serial hysteresis. The
    gates run in the images' iterations: each touches only its own image's rows.
    """
    h, w = subs.shape[1], subs.shape[2]
    if nb == 1:
        for k in prange(n_img):
            _band_task(k, 1, subs, bgl, bgr, offsets, use_bg, auto, lows, highs, subbuf,
                       blurbuf, gxr, gyr, magr, tops, mapp, queue, nmsmag, hist, hrow, strong)
            n = _finish(k, 1, h, w, auto, auto_params, lows, highs, mapp, queue,
                        strong, nmsmag, hist, histsum, tmp, cnt, edges, points, used)
            n_points[k] = _post_gates(k, gate_on, subs, gbgl, gbgr, goffs, tau9, gband, gmasks,
                                      ann_on, gates, edges, points, n)
    else:
        for t in prange(n_img * nb):
            _band_task(t, nb, subs, bgl, bgr, offsets, use_bg, auto, lows, highs, subbuf,
                       blurbuf, gxr, gyr, magr, tops, mapp, queue, nmsmag, hist, hrow, strong)
        for k in prange(n_img):
            n = _finish(k, nb, h, w, auto, auto_params, lows, highs, mapp, queue,
                        strong, nmsmag, hist, histsum, tmp, cnt, edges, points, used)
            n_points[k] = _post_gates(k, gate_on, subs, gbgl, gbgr, goffs, tau9, gband, gmasks,
                                      ann_on, gates, edges, points, n)


# ----------------------------------------------------------------------------------------
# whole-image kernels behind the sub-step wrappers
# ----------------------------------------------------------------------------------------
@njit(cache=True, nogil=True)
def _gaussian_image(src, out):
    """Thesis 3.5.1 on a whole image (reflect-101 border)."""
    _blur_band(src, 0, src.shape[0], 0, src.shape[0], out, 0)


@njit(cache=True, nogil=True)
def _sobel_image(img, gx, gy, magp):
    """Thesis 3.5.2 on a whole image; ``magp`` (h+2, w+2) gets |G|^2 with a zero border."""
    h = img.shape[0]
    for r in range(h):
        _sobel_row(img[max(r - 1, 0)], img[r], img[min(r + 1, h - 1)], gx[r], gy[r],
                   magp[r + 1])


@njit(cache=True, nogil=True)
def _magnitude_image(gx, gy, magp):
    h, w = gx.shape
    for r in range(h):
        for j in range(w):
            x = gx[r, j]
            y = gy[r, j]
            magp[r + 1, j + 1] = x * x + y * y


@njit(cache=True, nogil=True)
def _nms_image(gx, gy, magp, lo2, hi2, mapp, queue):
    """Thesis 3.5.3 on whole-image gradients; returns the strong count."""
    h, w = gx.shape
    W = w + 2
    qn = 0
    for r in range(h):
        qn = _nms_row(magp[r], magp[r + 1], magp[r + 2], gx[r], gy[r], lo2, hi2,
                      mapp[r + 1], queue, qn, (r + 1) * W + 1)
    return qn


@njit(cache=True, nogil=True)
def _hist_image(magp, hrow, hist4, hist):
    hist4[:] = 0
    for r in range(1, magp.shape[0] - 1):
        _hist_row(magp[r], hrow, hist4)
    for v in range(hist.shape[0]):
        hist[v] = hist4[0, v] + hist4[1, v] + hist4[2, v] + hist4[3, v]


@njit(cache=True, nogil=True)
def _hist_values(values, hist):
    hist[:] = 0
    top = hist.shape[0] - 1
    for i in range(values.shape[0]):
        v = values[i]
        if v >= 1.0:
            hist[min(np.int64(v), top)] += 1
        else:
            hist[0] += 1


@njit(cache=True, nogil=True)
def _strong_from_map(mapp, queue):
    """Queue the strong pixels of a padded map in raster order."""
    h, W = mapp.shape
    qn = 0
    for r in range(1, h - 1):
        for c in range(1, W - 1):
            if mapp[r, c] == _EDGE:
                queue[qn] = r * W + c
                qn += 1
    return qn


# ----------------------------------------------------------------------------------------
# public API
# ----------------------------------------------------------------------------------------
@dataclass
class CannyResult:
    """Edges of one image.

    Attributes
    ----------
    edges : (h, w) uint8, 255 on edge pixels, 0 elsewhere
    points : (n, 2) int32, ``[x=col, y=row]`` of every edge pixel in raster (row-major) order
    low, high : float, the hysteresis thresholds on |G| that were used
    """

    edges: np.ndarray
    points: np.ndarray
    low: float
    high: float


class CannyWorkspace:
    """Buffers for background subtraction + Canny of up to ``n_images`` images of one size.

    Create once per flight and pass to every :func:`canny` / :func:`edges_pair` call: the
    per-frame path then allocates nothing. Arrays returned by those calls are views into
    this workspace, valid until its next use.
    """

    def __init__(self, height: int, width: int, n_images: int = 2, max_bands: int | None = None):
        h, w, n = int(height), int(width), int(n_images)
        if h < 3 or w < 3:
            raise ValueError(f"Canny needs images of at least 3x3 pixels, got {w}x{h}")
        if n < 1:
            raise ValueError("n_images must be at least 1")
        nb = config.CANNY_MAX_BANDS if max_bands is None else int(max_bands)
        # a band needs its own rows to exceed its 2-row halo to be worth it
        self.max_bands = max(1, min(nb, h // 8))
        self.height, self.width, self.n_images = h, w, n
        t = n * self.max_bands
        self.subbuf = np.zeros((n, h + 6 * self.max_bands, w), np.uint8)
        self.blurbuf = np.zeros((n, h + 4 * self.max_bands, w), np.uint8)
        self.gxr = np.zeros((t, 3, w), np.int32)
        self.gyr = np.zeros((t, 3, w), np.int32)
        self.magr = np.zeros((t, 3, w + 2), np.int32)  # padding columns stay 0
        self.mapp = np.zeros((n, h + 2, w + 2), np.uint8)  # border stays 0
        self.queue = np.zeros((n, h * w), np.int32)
        self.tmp = np.zeros((n, h * w), np.int32)
        self.cnt = np.zeros((n, max(h, w) + 1), np.int64)
        self.nmsmag = np.zeros((n, h, w), np.int32)
        self.tops = np.zeros((t, 3), np.int64)
        self.hist = np.zeros((t, 4, N_BINS), np.int64)
        self.hrow = np.zeros((t, w), np.int32)
        self.histsum = np.zeros((n, N_BINS), np.int64)
        self.strong = np.zeros(t, np.int64)
        self.edges = np.zeros((n, h, w), np.uint8)
        self.points = np.zeros((n, h * w, 2), np.int32)
        self.n_points = np.zeros(n, np.int64)
        self.used = np.zeros((n, 2), np.float64)
        self._dummy_bg = np.zeros((1, 1), np.uint8)
        self._zero_offsets = np.zeros((n, 2), np.int64)
        self._dummy_masks = np.zeros((n, 1, 1), np.uint8)
        self._no_gates = np.zeros((n, 4), np.float64)

    #: fixed number of bands per image (tests use it to show bands do not change results)
    force_bands: int | None = None

    def bands_for(self, n_img: int) -> int:
        """Row bands per image: enough tasks to occupy the threads Numba is using now."""
        if self.force_bands is not None:
            return max(1, min(self.max_bands, int(self.force_bands)))
        threads = numba.get_num_threads()
        return max(1, min(self.max_bands, threads // max(1, n_img)))


def _auto_params(percentile, factor, ratio, floor, noise_factor) -> np.ndarray:
    p = np.array([percentile, factor, ratio, floor, noise_factor], dtype=np.float64)
    if not np.all(np.isfinite(p)) or not (0.0 < p[0] <= 100.0) or np.any(p[1:] < 0):
        raise ValueError(f"invalid automatic-threshold parameters {p.tolist()}")
    return p


_AUTO_CACHE: dict = {}


def _auto_params_cached(values) -> np.ndarray:
    """:func:`_auto_params` memoised on the values (the per-frame path validates a tuple
    once per flight, not every frame); the array is shared: callers must not modify it."""
    key = tuple(float(v) for v in values)
    p = _AUTO_CACHE.get(key)
    if p is None:
        if len(_AUTO_CACHE) > 64:
            _AUTO_CACHE.clear()
        p = _AUTO_CACHE[key] = _auto_params(*key)
    return p


def _default_auto_params() -> np.ndarray:
    return _auto_params(config.AUTO_PERCENTILE, config.AUTO_HIGH_FACTOR, config.AUTO_LOW_RATIO,
                        config.AUTO_HIGH_FLOOR, config.AUTO_NOISE_FACTOR)


def _check_image(image, name="image") -> np.ndarray:
    a = np.asarray(image)
    if a.ndim != 2 or a.dtype != np.uint8:
        raise ValueError(f"{name} must be a 2-D uint8 array, got {a.ndim}-D {a.dtype}")
    if a.shape[0] < 3 or a.shape[1] < 3:
        raise ValueError(f"{name} must be at least 3x3 pixels, got {a.shape[1]}x{a.shape[0]}")
    return np.ascontiguousarray(a)


def _check_thresholds(low, high) -> tuple[float, float]:
    lo, hi = float(low), float(high)
    if not (math.isfinite(lo) and math.isfinite(hi)):
        raise ValueError(f"thresholds must be finite, got low={low!r} high={high!r}")
    if lo > hi:  # as cv2.Canny
        lo, hi = hi, lo
    return lo, hi


def _check_workspace(ws, h, w, n) -> CannyWorkspace:
    if ws is None:
        return CannyWorkspace(h, w, n)
    if not isinstance(ws, CannyWorkspace):
        raise TypeError("workspace must be a CannyWorkspace")
    if (ws.height, ws.width) != (h, w) or ws.n_images < n:
        raise ValueError(
            f"workspace is for {ws.n_images} image(s) of {ws.width}x{ws.height}, "
            f"got {n} of {w}x{h}"
        )
    return ws


def _call_run(ws, n, subs, bgl, bgr, offsets, use_bg, auto, lows, highs, params, post=None):
    nb = ws.bands_for(n)
    if post is None:
        post = (False, ws._dummy_bg, ws._dummy_bg, ws._zero_offsets, 0, 0, ws._dummy_masks,
                False, ws._no_gates)
    _run(n, nb, subs, bgl, bgr, offsets, use_bg, auto, params, lows, highs, ws.subbuf,
         ws.blurbuf, ws.gxr, ws.gyr, ws.magr, ws.tops, ws.mapp, ws.queue, ws.nmsmag,
         ws.hist, ws.hrow, ws.histsum, ws.strong, ws.tmp, ws.cnt, ws.edges, ws.points,
         ws.n_points, ws.used, *post)


def canny(image, low=None, high=None, *, auto=False, workspace=None,
          auto_params=None) -> CannyResult:
    """Canny edge detector (thesis 3.5) on one 8-bit grey image.

    Parameters
    ----------
    image : (h, w) uint8, h, w >= 3
    low, high : float, optional
        Hysteresis thresholds on |G| (``config.CANNY_LOW/HIGH`` when omitted; swapped if
        low > high, as OpenCV does). Ignored when ``auto``.
    auto : bool
        Derive the thresholds from this image's |G| distribution (see module docstring).
    workspace : CannyWorkspace, optional
        Reused buffers; when given, the returned arrays are views into it.
    auto_params : sequence of 5 floats, optional
        (percentile, factor, low ratio, floor, noise factor); defaults from config.

    Returns
    -------
    CannyResult
        Equal to ``cv2.Canny(cv2.GaussianBlur(image, (3, 3), 0), low, high,
        L2gradient=True)`` with points in raster order.
    """
    img = _check_image(image)
    h, w = img.shape
    given = workspace is not None
    ws = _check_workspace(workspace, h, w, 1)
    lo, hi = _check_thresholds(config.CANNY_LOW if low is None else low,
                               config.CANNY_HIGH if high is None else high)
    params = _default_auto_params() if auto_params is None else _auto_params(*auto_params)
    lows = np.array([lo], np.float64)
    highs = np.array([hi], np.float64)
    _call_run(ws, 1, img[np.newaxis], ws._dummy_bg, ws._dummy_bg, ws._zero_offsets, False,
              bool(auto), lows, highs, params)
    n = int(ws.n_points[0])
    edges, points = ws.edges[0], ws.points[0, :n]
    if not given:
        points = points.copy()
    return CannyResult(edges, points, float(ws.used[0, 0]), float(ws.used[0, 1]))


def edges_pair(subs, backgrounds, offsets, lows, highs, auto, workspace, auto_params=None,
               gate=None, annulus=None):
    """Background subtraction + Canny of a stereo pair in one parallel region.

    Parameters
    ----------
    subs : (2, h, w) uint8
        Left and right subimages.
    backgrounds : tuple of two (H, W) uint8 full frames, or None
        Backgrounds to subtract (thesis 3.4); None skips the subtraction.
    offsets : (2, 2) int
        ``[x_offset, y_offset]`` of each subimage in its full frame.
    lows, highs : (2,) float
        Per-image thresholds (ignored when ``auto``).
    auto : bool
        Automatic thresholds per image.
    workspace : CannyWorkspace
        Created for (h, w) with n_images >= 2.
    auto_params : sequence of 5 floats, optional
        As :func:`canny`.
    gate : tuple, optional
        ``(backgrounds, offsets, tau, band, masks)``: afterwards keep only the edges on the
        boundary of the changed region, exactly as
        :func:`~throwcli.stages.background.gate_edges_pair` with these arguments (``subs``
        being the unsubtracted images), inside the same parallel region.
    annulus : (2, 4) float64, optional
        Then drop the points outside each image's annulus, exactly as
        :func:`~throwcli.stages.roi.annulus_gate_pair` with these gates.

    Returns
    -------
    edges : (2, h, w) uint8 view
    points : (2, h*w, 2) int32 view; ``points[k, :n_points[k]]`` are image k's [x, y]
        edge points in raster order
    n_points : (2,) int64 view

    The thresholds used are in ``workspace.used`` ((2, 2): low, high per image).

    Raises
    ------
    ValueError
        Bad shapes or dtypes, or offsets that put a subimage outside its background.
    """
    subs = np.asarray(subs)
    if subs.ndim != 3 or subs.shape[0] != 2 or subs.dtype != np.uint8:
        raise ValueError(f"subs must be a (2, h, w) uint8 array, got {subs.shape} {subs.dtype}")
    if subs.shape[1] < 3 or subs.shape[2] < 3:
        raise ValueError(f"subimages must be at least 3x3 pixels, got {subs.shape[2]}x{subs.shape[1]}")
    subs = np.ascontiguousarray(subs)
    h, w = subs.shape[1], subs.shape[2]
    ws = _check_workspace(workspace, h, w, 2)
    offs = np.asarray(offsets)
    if offs.shape != (2, 2):
        raise ValueError(f"offsets must have shape (2, 2), got {offs.shape}")
    if backgrounds is None:
        use_bg = False
        bgl = bgr = ws._dummy_bg
        offs_i = ws._zero_offsets
    else:
        if len(backgrounds) != 2:
            raise ValueError("backgrounds must be a pair (left, right) or None")
        bgl = np.ascontiguousarray(backgrounds[0])
        bgr = np.ascontiguousarray(backgrounds[1])
        for name, b in (("left background", bgl), ("right background", bgr)):
            if b.ndim != 2 or b.dtype != np.uint8:
                raise ValueError(f"{name} must be a 2-D uint8 array, got {b.ndim}-D {b.dtype}")
        offs_i = np.empty((2, 2), np.int64)
        for k, b in enumerate((bgl, bgr)):
            offs_i[k] = check_offsets((h, w), b.shape, offs[k, 0], offs[k, 1])
        use_bg = True
    lows = np.asarray(lows, np.float64).reshape(-1)
    highs = np.asarray(highs, np.float64).reshape(-1)
    if lows.shape != (2,) or highs.shape != (2,):
        raise ValueError("lows and highs must have two entries (left, right)")
    if auto:
        # the thresholds are not used: skip their per-frame checks
        lo_a, hi_a = lows, highs
    else:
        lh = np.array([_check_thresholds(lows[k], highs[k]) for k in range(2)])
        lo_a, hi_a = np.ascontiguousarray(lh[:, 0]), np.ascontiguousarray(lh[:, 1])
    params = _auto_params_cached(
        (config.AUTO_PERCENTILE, config.AUTO_HIGH_FACTOR, config.AUTO_LOW_RATIO,
         config.AUTO_HIGH_FLOOR, config.AUTO_NOISE_FACTOR) if auto_params is None else auto_params)
    post = None
    if gate is not None or annulus is not None:
        post = _post_args(ws, subs, gate, annulus)
    _call_run(ws, 2, subs, bgl, bgr, offs_i, use_bg, bool(auto), lo_a, hi_a, params, post)
    return ws.edges[:2], ws.points[:2], ws.n_points[:2]


def _post_args(ws, subs, gate, annulus):
    """Validated kernel arguments of the optional edge gates of :func:`edges_pair`."""
    h, w = subs.shape[1], subs.shape[2]
    if gate is not None:
        bgs, goffs, tau, band, masks = gate
        goffs = np.ascontiguousarray(goffs, dtype=np.int64)
        if goffs.shape != (2, 2):
            raise ValueError(f"gate offsets must have shape (2, 2), got {goffs.shape}")
        gbgl = np.ascontiguousarray(bgs[0])
        gbgr = np.ascontiguousarray(bgs[1])
        for k, b in enumerate((gbgl, gbgr)):
            if b.ndim != 2 or b.dtype != np.uint8:
                raise ValueError(f"background {k} must be a 2-D uint8 array, got {b.ndim}-D {b.dtype}")
            check_offsets((h, w), b.shape, goffs[k, 0], goffs[k, 1])
        if not (isinstance(masks, np.ndarray) and masks.dtype == np.uint8 and masks.ndim == 3
                and masks.shape[0] >= 2 and masks.shape[1:] == (h, w) and masks.flags.c_contiguous):
            raise ValueError(f"gate masks must be a C-contiguous (2, {h}, {w}) uint8 array")
        gate_args = (True, gbgl, gbgr, goffs, int(round(9 * tau)), int(band), masks)
    else:
        gate_args = (False, ws._dummy_bg, ws._dummy_bg, ws._zero_offsets, 0, 0, ws._dummy_masks)
    if annulus is not None:
        g = np.ascontiguousarray(annulus, dtype=np.float64)
        if g.shape != (2, 4):
            raise ValueError(f"gates must be (2, 4), got {g.shape}")
        ann_args = (True, g)
    else:
        ann_args = (False, ws._no_gates)
    return gate_args + ann_args


# ---- sub-steps (thin wrappers over the same kernels, for tests and benchmarks) ----------
def gaussian3(img, out=None) -> np.ndarray:
    """3x3 Gaussian (thesis 3.5.1), reflect-101 border; equals cv2.GaussianBlur(img, (3,3), 0)."""
    img = _check_image(img, "img")
    if out is None:
        out = np.empty_like(img)
    elif out.shape != img.shape or out.dtype != np.uint8 or not out.flags.c_contiguous:
        raise ValueError(f"out must be a C-contiguous uint8 array of shape {img.shape}")
    _gaussian_image(img, out)
    return out


def sobel(img) -> tuple[np.ndarray, np.ndarray]:
    """Sobel gradients (thesis 3.5.2), replicated border: (gx, gy) int32, gy = down - up."""
    img = _check_image(img, "img")
    h, w = img.shape
    gx = np.empty((h, w), np.int32)
    gy = np.empty((h, w), np.int32)
    _sobel_image(img, gx, gy, np.zeros((h + 2, w + 2), np.int32))
    return gx, gy


def _check_gradients(gx, gy):
    gx = np.ascontiguousarray(gx, dtype=np.int32)
    gy = np.ascontiguousarray(gy, dtype=np.int32)
    if gx.ndim != 2 or gx.shape != gy.shape or min(gx.shape) < 3:
        raise ValueError("gx and gy must be 2-D arrays of the same shape, at least 3x3")
    if np.abs(gx).max() > 1020 or np.abs(gy).max() > 1020:
        raise ValueError("gradients exceed the Sobel range of an 8-bit image (|g| <= 1020)")
    return gx, gy


def nonmax_suppress(gx, gy, low, high) -> tuple[np.ndarray, int]:
    """NMS + threshold classification (thesis 3.5.3).

    Returns a (h, w) uint8 map (0 none, 1 weak: local maximum with low < |G| <= high,
    2 strong: |G| > high) and the number of strong pixels.
    """
    gx, gy = _check_gradients(gx, gy)
    lo, hi = _check_thresholds(low, high)
    h, w = gx.shape
    magp = np.zeros((h + 2, w + 2), np.int32)
    _magnitude_image(gx, gy, magp)
    mapp = np.zeros((h + 2, w + 2), np.uint8)
    queue = np.empty(h * w, np.int32)
    n = _nms_image(gx, gy, magp, _sq_threshold(lo), _sq_threshold(hi), mapp, queue)
    return mapp[1:-1, 1:-1].copy(), int(n)


def hysteresis(nms_map, return_points=False):
    """Hysteresis (thesis 3.5.4) on a map from :func:`nonmax_suppress`.

    Returns the (h, w) uint8 edge map (0/255), and with ``return_points`` also the
    [x, y] points in raster order.
    """
    m = np.asarray(nms_map)
    if m.ndim != 2 or min(m.shape) < 1 or m.dtype != np.uint8 or m.max(initial=0) > 2:
        raise ValueError("nms_map must be a 2-D uint8 map with values 0, 1, 2")
    h, w = m.shape
    mapp = np.zeros((h + 2, w + 2), np.uint8)
    mapp[1:-1, 1:-1] = m
    queue = np.empty(h * w, np.int32)
    ns = _strong_from_map(mapp, queue)
    n = _hysteresis(mapp, queue, ns)
    edges = np.empty((h, w), np.uint8)
    points = np.empty((n, 2), np.int32)
    _emit(queue, n, w + 2, edges, points, np.empty(n, np.int32),
          np.zeros(max(h, w) + 1, np.int64))
    return (edges, points) if return_points else edges


def gradient_magnitude(img) -> np.ndarray:
    """|G| (float64) of the blurred image, as Canny sees it (for inspection and tests)."""
    gx, gy = sobel(gaussian3(img))
    return np.sqrt(gx.astype(np.float64) ** 2 + gy.astype(np.float64) ** 2)


def auto_thresholds(magnitude_or_image, *, percentile=None, factor=None, ratio=None,
                    floor=None, noise_factor=None) -> tuple[float, float]:
    """Automatic Canny thresholds from a gradient-magnitude distribution.

    Parameters
    ----------
    magnitude_or_image : 2-D array
        A uint8 image (blurred and differentiated as :func:`canny` does) or an array of
        |G| values (any real dtype).
    percentile, factor, ratio, floor, noise_factor : float, optional
        Defaults ``config.AUTO_PERCENTILE``, ``AUTO_HIGH_FACTOR``, ``AUTO_LOW_RATIO``,
        ``AUTO_HIGH_FLOOR``, ``AUTO_NOISE_FACTOR``.

    Returns
    -------
    (low, high)
        ``high = max(floor, factor * P_percentile(|G| > 0), noise_factor * median |G|)``
        with |G| truncated to integers, ``low = ratio * high``; the rule ``canny(auto=True)``
        applies.
    """
    d = _default_auto_params()
    params = _auto_params(
        d[0] if percentile is None else percentile, d[1] if factor is None else factor,
        d[2] if ratio is None else ratio, d[3] if floor is None else floor,
        d[4] if noise_factor is None else noise_factor,
    )
    a = np.asarray(magnitude_or_image)
    hist = np.zeros(N_BINS, np.int64)
    if a.dtype == np.uint8 and a.ndim == 2:
        img = _check_image(a)
        h, w = img.shape
        blur = np.empty_like(img)
        _gaussian_image(img, blur)
        magp = np.zeros((h + 2, w + 2), np.int32)
        _sobel_image(blur, np.empty((h, w), np.int32), np.empty((h, w), np.int32), magp)
        _hist_image(magp, np.empty(w, np.int32), np.zeros((4, N_BINS), np.int64), hist)
    else:
        v = np.ascontiguousarray(a, dtype=np.float64).reshape(-1)
        if not np.all(np.isfinite(v)) or (v.size and v.min() < 0):
            raise ValueError("magnitudes must be finite and non-negative")
        _hist_values(v, hist)
    lo, hi = _auto_from_hist(hist, params[0], params[1], params[2], params[3], params[4])
    return float(lo), float(hi)
