"""Plain-numpy references for background subtraction and Canny (thesis 3.4, 3.5).

Written for clarity, whole-array at a time, with no code shared with
``throwcli.stages.canny``: hysteresis here is repeated 8-neighbour dilation restricted to
the weak pixels (a fixed point), not a stack, so it checks the stack kernel independently.
"""

from __future__ import annotations

import numpy as np

#: tan(22.5 deg) in Q15, as OpenCV's ``TG22`` (canny.cpp).
TG22_Q15 = int(0.4142135623730950488016887242097 * (1 << 15) + 0.5)


def naive_subtract(sub, background, x_offset, y_offset):
    h, w = sub.shape
    bg = background[y_offset : y_offset + h, x_offset : x_offset + w].astype(np.int32)
    return np.maximum(sub.astype(np.int32) - bg, 0).astype(np.uint8)


def naive_gaussian3(img):
    """(1 2 1)^T (1 2 1) / 16, rounded as (s + 8) >> 4, reflect-101 border (numpy 'reflect')."""
    p = np.pad(img.astype(np.int32), 1, mode="reflect")
    k = np.array([1, 2, 1])
    h, w = img.shape
    s = np.zeros((h, w), dtype=np.int32)
    for di in range(3):
        for dj in range(3):
            s += k[di] * k[dj] * p[di : di + h, dj : dj + w]
    return ((s + 8) >> 4).astype(np.uint8)


def naive_sobel(img):
    """Sobel 3x3 with replicated border (numpy 'edge'); gy = lower row minus upper row."""
    p = np.pad(img.astype(np.int32), 1, mode="edge")
    h, w = img.shape
    k = np.array([1, 2, 1])
    gx = np.zeros((h, w), dtype=np.int32)
    gy = np.zeros((h, w), dtype=np.int32)
    for t in range(3):
        gx += k[t] * (p[t : t + h, 2 : 2 + w] - p[t : t + h, 0:w])
        gy += k[t] * (p[2 : 2 + h, t : t + w] - p[0:h, t : t + w])
    return gx, gy


def squared_threshold(t):
    """OpenCV's L2 threshold: floor(t*t) for t > 0, compared with ``m > T``."""
    return int(np.floor(float(t) * float(t))) if t > 0 else 0


def naive_nms(gx, gy, low, high):
    """Non-maximum suppression with OpenCV's 4-sector quantisation.

    Returns a map with 0 (no edge), 1 (weak: local maximum with low < |G| <= high),
    2 (strong: |G| > high) and the strong count.
    """
    if low > high:
        low, high = high, low
    lo2, hi2 = squared_threshold(low), squared_threshold(high)
    gx = gx.astype(np.int64)
    gy = gy.astype(np.int64)
    h, w = gx.shape
    m = gx * gx + gy * gy
    p = np.pad(m, 1, mode="constant")  # magnitudes outside the image are 0

    def nb(di, dj):
        return p[1 + di : 1 + di + h, 1 + dj : 1 + dj + w]

    ax = np.abs(gx)
    ay = np.abs(gy) << 15
    tg22x = ax * TG22_Q15
    tg67x = tg22x + (ax << 16)
    horiz = ay < tg22x
    vert = (~horiz) & (ay > tg67x)
    diag = ~(horiz | vert)
    s = np.where((gx ^ gy) < 0, -1, 1)
    keep_h = (m > nb(0, -1)) & (m >= nb(0, 1))
    keep_v = (m > nb(-1, 0)) & (m >= nb(1, 0))
    # diagonal: previous row at column j - s, next row at column j + s
    prev_pos, prev_neg = nb(-1, -1), nb(-1, 1)
    next_pos, next_neg = nb(1, 1), nb(1, -1)
    keep_d = np.where(s > 0, (m > prev_pos) & (m > next_pos), (m > prev_neg) & (m > next_neg))
    keep = (m > lo2) & ((horiz & keep_h) | (vert & keep_v) | (diag & keep_d))
    out = np.zeros((h, w), dtype=np.uint8)
    out[keep] = 1
    out[keep & (m > hi2)] = 2
    return out, int(np.count_nonzero(out == 2))


def naive_hysteresis(nms_map):
    """Strong pixels plus every weak pixel 8-connected to one through weak pixels."""
    edge = nms_map == 2
    weak = nms_map >= 1
    h, w = nms_map.shape
    while True:
        p = np.pad(edge, 1)
        grown = np.zeros_like(edge)
        for di in range(3):
            for dj in range(3):
                grown |= p[di : di + h, dj : dj + w]
        grown &= weak
        if np.array_equal(grown, edge):
            break
        edge = grown
    return (edge * 255).astype(np.uint8)


def naive_canny(img, low, high):
    """Blur, Sobel, NMS, hysteresis; returns (edges 0/255, points [x, y] raster order)."""
    gx, gy = naive_sobel(naive_gaussian3(img))
    nms, _ = naive_nms(gx, gy, low, high)
    edges = naive_hysteresis(nms)
    rows, cols = np.nonzero(edges)  # row-major order
    return edges, np.stack([cols, rows], axis=1).astype(np.int32)


def naive_magnitude(img):
    gx, gy = naive_sobel(naive_gaussian3(img))
    return np.sqrt(gx.astype(np.float64) ** 2 + gy.astype(np.float64) ** 2)


def naive_auto_thresholds(magnitude, percentile, factor, ratio, floor, noise_factor):
    """The automatic rule written directly on |G| values (see docs/canny.md).

    With v = floor(|G|) over all pixels:
    high = max(floor, factor * P_percentile(v > 0), noise_factor * median(v)),
    low = ratio * high; P_p is the smallest value whose cumulative count reaches
    ceil(p/100 * n) (no interpolation).
    """
    v = np.floor(np.asarray(magnitude, dtype=np.float64)).astype(np.int64).ravel()

    def q(srt, p):
        if srt.size == 0:
            return 0.0
        k = max(1, int(np.ceil(p / 100.0 * srt.size)))
        return float(srt[k - 1])

    high = max(floor, factor * q(np.sort(v[v > 0]), percentile),
               noise_factor * q(np.sort(v), 50.0))
    return ratio * high, high
