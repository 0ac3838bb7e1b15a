"""Background subtraction (thesis 3.4, equation 3.4.1).

``P_S(x, y) = max(0, P_I(x, y) - P_BG(x + x_offset, y + y_offset))`` for a subimage ``P_I``
cut from the full camera frame at ``(x_offset, y_offset)`` and the full-frame background
``P_BG`` recorded without the ball. Negative differences are set to 0 rather than wrapped
around, as the thesis requires: a wrapped uint8 would read as a very bright pixel and make a
false edge.

The row kernel :func:`_subtract_row` is shared with the fused background + blur pass of
:mod:`throwcli.stages.canny`, so the fused path and this wrapper cannot disagree.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True, nogil=True)
def _subtract_row(src, bg, out):
    """One row of thesis eq. 3.4.1 with negative results clamped to 0."""
    for j in range(src.shape[0]):
        d = np.int32(src[j]) - np.int32(bg[j])
        out[j] = d if d > 0 else 0


@njit(cache=True, nogil=True)
def _subtract_image(src, bg, x_offset, y_offset, out):
    """Thesis eq. 3.4.1 over a whole subimage (offsets already validated)."""
    h, w = src.shape
    for r in range(h):
        _subtract_row(src[r], bg[y_offset + r, x_offset : x_offset + w], out[r])


def check_offsets(sub_shape, bg_shape, x_offset, y_offset) -> tuple[int, int]:
    """Validate that a subimage of ``sub_shape`` at the offsets lies inside the background.

    Returns the offsets as ints; raises ValueError with the sizes and offsets otherwise.
    """
    h, w = int(sub_shape[0]), int(sub_shape[1])
    bh, bw = int(bg_shape[0]), int(bg_shape[1])
    try:
        xo, yo = int(x_offset), int(y_offset)
    except (TypeError, ValueError, OverflowError):
        raise ValueError(f"offsets must be integers, got ({x_offset!r}, {y_offset!r})") from None
    if xo != x_offset or yo != y_offset:
        raise ValueError(f"offsets must be integers, got ({x_offset!r}, {y_offset!r})")
    if xo < 0 or yo < 0 or xo + w > bw or yo + h > bh:
        raise ValueError(
            f"subimage {w}x{h} at offset (x={xo}, y={yo}) does not lie inside the "
            f"{bw}x{bh} background (needs 0 <= x <= {bw - w} and 0 <= y <= {bh - h})"
        )
    return xo, yo


def _as_gray_u8(a, name: str) -> np.ndarray:
    a = np.asarray(a)
    if a.ndim != 2 or a.dtype != np.uint8:
        raise ValueError(f"{name} must be a 2-D uint8 array, got {a.ndim}-D {a.dtype}")
    return np.ascontiguousarray(a)


def subtract_background(sub, background, x_offset, y_offset, out=None) -> np.ndarray:
    """Subtract the full-frame background from a subimage (thesis eq. 3.4.1).

    Parameters
    ----------
    sub : (h, w) uint8
        The subimage ``P_I``.
    background : (H, W) uint8
        The full camera frame without the ball ``P_BG``.
    x_offset, y_offset : int
        Position of the subimage's top-left pixel in the full frame (column, row).
    out : (h, w) uint8, optional
        Destination; a new array when omitted. May be ``sub`` itself.

    Returns
    -------
    (h, w) uint8
        ``max(0, sub - background[y_offset:y_offset+h, x_offset:x_offset+w])``.

    Raises
    ------
    ValueError
        When an array is not 2-D uint8, or the offsets place the subimage (partly) outside
        the background. The pipeline turns this into a per-frame status.
    """
    sub = _as_gray_u8(sub, "sub")
    background = _as_gray_u8(background, "background")
    xo, yo = check_offsets(sub.shape, background.shape, x_offset, y_offset)
    if out is None:
        out = np.empty_like(sub)
    elif out.shape != sub.shape or out.dtype != np.uint8 or not out.flags.c_contiguous:
        raise ValueError(f"out must be a C-contiguous uint8 array of shape {sub.shape}")
    _subtract_image(sub, background, xo, yo, out)
    return out


# --- foreground gating (beyond the thesis) ---------------------------------------------------
# Subtraction (eq. 3.4.1) leaves the background's own structure inside the ball (ball minus
# books) and erases the ball where the background is brighter. Gating instead keeps the edges
# of the *unsubtracted* image that lie on the boundary of the changed region: the ball's
# silhouette survives wherever it has contrast, clutter edges and the ball's interior go.


@njit(cache=True, nogil=True)
def _changed(src, bg, xo, yo, tau9, mask, r, c):
    """Is pixel (r, c) changed: |3x3 sum of frame - 3x3 sum of background| > 9 tau?

    Evaluated on demand and memoised in ``mask`` (0 unknown, 1 unchanged, 2 changed):
    only the pixels around edge points are ever needed, a few percent of the image.
    """
    m = mask[r, c]
    if m != 0:
        return m == 2
    h, w = src.shape
    s = 0
    for dr in range(-1, 2):
        rr = min(max(r + dr, 0), h - 1)
        for dc in range(-1, 2):
            cc = min(max(c + dc, 0), w - 1)
            s += np.int32(src[rr, cc]) - np.int32(bg[yo + rr, xo + cc])
    ch = abs(s) > tau9
    mask[r, c] = 2 if ch else 1
    return ch


@njit(cache=True, nogil=True)
def _gate_points(src, bg, xo, yo, tau9, points, n, mask, edges, band):
    """Keep edge points with both a changed and an unchanged pixel within ``band`` px.

    Compacts ``points[:n]`` in place (raster order is preserved) and clears the dropped
    pixels in ``edges``; returns the new count. The memoised test of :func:`_changed` is
    written out here: a call per neighbour passed three arrays, and their reference-count
    round trips cost about four times the test itself.
    """
    h, w = mask.shape
    mask[:, :] = 0
    k = 0
    for i in range(n):
        x = points[i, 0]
        y = points[i, 1]
        fg = False
        un = False
        for dy in range(-band, band + 1):
            yy = y + dy
            if yy < 0 or yy >= h:
                continue
            for dx in range(-band, band + 1):
                xx = x + dx
                if xx < 0 or xx >= w:
                    continue
                m = mask[yy, xx]
                if m == 0:
                    s = 0
                    for dr in range(-1, 2):
                        rr = min(max(yy + dr, 0), h - 1)
                        for dc in range(-1, 2):
                            cc = min(max(xx + dc, 0), w - 1)
                            s += np.int32(src[rr, cc]) - np.int32(bg[yo + rr, xo + cc])
                    m = 2 if abs(s) > tau9 else 1
                    mask[yy, xx] = m
                if m == 2:
                    fg = True
                else:
                    un = True
                if fg and un:
                    break
            if fg and un:
                break
        if fg and un:
            points[k, 0] = x
            points[k, 1] = y
            k += 1
        else:
            edges[y, x] = 0
    return k


@njit(cache=True, nogil=True)
def _gate_pair(subs, bgl, bgr, offsets, tau9, band, masks, edges, points, n_points):
    # two images of a few hundred edge points each: a parallel region would cost more
    # than it saves
    for i in range(2):
        bg = bgl if i == 0 else bgr
        n_points[i] = _gate_points(subs[i], bg, offsets[i, 0], offsets[i, 1], tau9, points[i], n_points[i], masks[i], edges[i], band)


def gate_edges_pair(subs, backgrounds, offsets, edges, points, n_points, tau: float, band: int, masks) -> None:
    """Keep only the edges of a stereo pair that lie on the boundary of the changed region.

    Parameters
    ----------
    subs : (2, h, w) uint8
        The unsubtracted left and right subimages.
    backgrounds : pair of (H, W) uint8
    offsets : (2, 2) int
    edges, points, n_points
        Canny's outputs for ``subs`` (modified in place).
    tau : float
        Grey-level change (3x3 mean) that counts as foreground.
    band : int
        Half-width in px of the boundary band an edge must lie in.
    masks : (2, h, w) uint8
        Workspace for the memoised change tests (0 unknown, 1 unchanged, 2 changed).
    """
    offs = np.ascontiguousarray(offsets, dtype=np.int64)
    for k in range(2):
        check_offsets(subs[k].shape, backgrounds[k].shape, offs[k, 0], offs[k, 1])
    _gate_pair(subs, backgrounds[0], backgrounds[1], offs, int(round(9 * tau)), int(band), masks, edges, points, n_points)
