"""Background subtraction (thesis 3.4, equation 3.4.1).

``P_S(x, y) = max(0, P_I(x, y) - P_BG(x + x_offset, y + y_offset))`` for a subimage ``P_I``
cut from the full camera frame at ``(x_offset, y_offset)`` and the full-frame background
``P_BG`` recorded without the ball. Negative differences are set to 0 rather than wrapped
around, as the thesis requires: a wrapped uint8 would read as a very bright pixel and make a
false edge.

The row kernel :func:`subtract_row` is shared with the fused background + blur pass of
:mod:`throwcli.stages.canny`, so the fused path and this wrapper cannot disagree. The
validation functions here (:func:`check_subtraction`, :func:`check_background_pair`,
:func:`check_offsets`) are shared by the CPU stage, its CUDA twin
(:mod:`throwcli.stages.background_cuda`) and the Canny stages that subtract on the way in.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit

from throwcli.errors import ParameterError


@njit(cache=True, nogil=True)
def subtract_row(src, bg, out):
    """One row of thesis eq. 3.4.1 with negative results clamped to 0."""
    for j in range(src.shape[0]):
        d = np.int32(src[j]) - np.int32(bg[j])
        out[j] = d if d > 0 else 0


@njit(cache=True, nogil=True)
def _subtract_image(src, bg, x_offset, y_offset, out):
    """Thesis eq. 3.4.1 over a whole subimage (offsets already validated)."""
    h, w = src.shape
    for r in range(h):
        subtract_row(src[r], bg[y_offset + r, x_offset : x_offset + w], out[r])


def check_offsets(sub_shape, bg_shape, x_offset, y_offset) -> tuple[int, int]:
    """Validate that a subimage of ``sub_shape`` at the offsets lies inside the background.

    Returns
    -------
    (int, int)
        The offsets as ints.

    Raises
    ------
    ParameterError
        ``offsets``: not integers, or the subimage does not lie inside the background
        (the message gives the sizes and the allowed offsets).
    """
    h, w = int(sub_shape[0]), int(sub_shape[1])
    bh, bw = int(bg_shape[0]), int(bg_shape[1])
    try:
        xo, yo = int(x_offset), int(y_offset)
    except (TypeError, ValueError, OverflowError):
        raise ParameterError("offsets", f"must be integers; got ({x_offset!r}, {y_offset!r})") from None
    if xo != x_offset or yo != y_offset:
        raise ParameterError("offsets", f"must be integers; got ({x_offset!r}, {y_offset!r})")
    if xo < 0 or yo < 0 or xo + w > bw or yo + h > bh:
        raise ParameterError(
            "offsets",
            f"put the subimage {w}x{h} at (x={xo}, y={yo}), which does not lie inside the "
            f"{bw}x{bh} background (needs 0 <= x <= {bw - w} and 0 <= y <= {bh - h})",
        )
    return xo, yo


def is_device_array(a) -> bool:
    """Whether ``a`` is a GPU array (by its interface, without importing ``numba.cuda``)."""
    return hasattr(a, "copy_to_host") or hasattr(a, "__cuda_array_interface__")


def check_gray_u8(a, name: str):
    """Validate a 2-D uint8 image; host arrays come back C-contiguous, device arrays as given.

    Raises
    ------
    ParameterError
        ``name`` is not a 2-D uint8 array.
    """
    if not is_device_array(a):
        a = np.asarray(a)
    if a.ndim != 2 or a.dtype != np.uint8:
        raise ParameterError(name, f"must be a 2-D uint8 array; got {a.ndim}-D {a.dtype}")
    return a if is_device_array(a) else np.ascontiguousarray(a)


def check_background_pair(backgrounds) -> tuple:
    """Validate a stereo pair of full-frame backgrounds (host or device arrays).

    Shared by the Canny stages that subtract on the way in (CPU and CUDA).

    Returns
    -------
    (left, right)
        Host arrays C-contiguous, device arrays as given.

    Raises
    ------
    ParameterError
        ``backgrounds`` is not a pair, or one of them is not a 2-D uint8 array.
    """
    if len(backgrounds) != 2:
        raise ParameterError("backgrounds", "must be a pair (left, right) or None")
    return (check_gray_u8(backgrounds[0], "left background"),
            check_gray_u8(backgrounds[1], "right background"))


def check_subtraction(sub, background, x_offset, y_offset, out):
    """Validate :func:`subtract_background`'s arguments (shared with the CUDA twin).

    Returns
    -------
    sub, background, x_offset, y_offset, out
        ``sub`` C-contiguous, ``background`` as :func:`check_gray_u8` returns it (a device
        array stays on the device), the offsets as ints, ``out`` a new array when None.

    Raises
    ------
    ParameterError
        A bad array (``sub``, ``background``, ``out``) or offsets outside the background.
    """
    sub = check_gray_u8(np.asarray(sub), "sub")
    background = check_gray_u8(background, "background")
    xo, yo = check_offsets(sub.shape, background.shape, x_offset, y_offset)
    if out is None:
        out = np.empty_like(sub)
    elif out.shape != sub.shape or out.dtype != np.uint8 or not out.flags.c_contiguous:
        raise ParameterError("out", f"must be a C-contiguous uint8 array of shape {sub.shape}")
    return sub, background, xo, yo, out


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
    ParameterError
        When an array is not 2-D uint8, or the offsets place the subimage (partly) outside
        the background (a ``ValueError``; the pipeline turns it into a per-frame status).
    """
    sub, background, xo, yo, out = check_subtraction(sub, background, x_offset, y_offset, out)
    _subtract_image(sub, background, xo, yo, out)
    return out


# --- foreground gating (beyond the thesis) ---------------------------------------------------
# Subtraction (eq. 3.4.1) leaves the background's own structure inside the ball (ball minus
# books) and erases the ball where the background is brighter. Gating instead keeps the edges
# of the *unsubtracted* image that lie on the boundary of the changed region: the ball's
# silhouette survives wherever it has contrast, clutter edges and the ball's interior go.


@njit(cache=True, nogil=True)
def gate_points(src, bg, xo, yo, tau9, points, n, mask, edges, band):
    """Keep edge points with both a changed and an unchanged pixel within ``band`` px.

    Compacts ``points[:n]`` in place (raster order is preserved) and clears the dropped
    pixels in ``edges``; returns the new count.

    A pixel is changed when ``|3x3 sum of frame - 3x3 sum of background| > 9 tau``
    (``tau9``), evaluated on demand and memoised in ``mask`` (0 unknown, 1 unchanged,
    2 changed): only the pixels around edge points are ever needed, a few percent of the
    image. The test is written out inline: a call per neighbour passed three arrays, and
    their reference-count round trips cost about four times the test itself.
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
        n_points[i] = gate_points(subs[i], bg, offsets[i, 0], offsets[i, 1], tau9, points[i], n_points[i], masks[i], edges[i], band)


class ForegroundGate(NamedTuple):
    """The foreground gate's inputs for one stereo pair (see :func:`gate_edges_pair`).

    A named tuple, so a positional ``(backgrounds, offsets, tau, band, masks)`` tuple is
    read the same way.

    Attributes
    ----------
    backgrounds : pair of (H, W) uint8
        Full-frame backgrounds (left, right).
    offsets : (2, 2) int
        ``[x_offset, y_offset]`` of each subimage in its full frame.
    tau : float
        Grey-level change (3x3 mean) that counts as foreground.
    band : int
        Half-width in px of the boundary band an edge must lie in.
    masks : (2, h, w) uint8
        Workspace for the memoised change tests (C-contiguous).
    """

    backgrounds: tuple
    offsets: np.ndarray
    tau: float
    band: int
    masks: np.ndarray


def check_gate(gate, h: int, w: int) -> tuple:
    """Validate a :class:`ForegroundGate` (or the same 5-tuple) for ``h x w`` subimages.

    Returns
    -------
    (left background, right background, offsets (2, 2) int64, tau9 int, band int, masks)
        The kernel arguments; ``tau9 = round(9 tau)`` is the 3x3-sum threshold.

    Raises
    ------
    ParameterError
        ``gate``: bad offsets, backgrounds or masks.
    """
    g = ForegroundGate(*gate)
    offs = np.ascontiguousarray(g.offsets, dtype=np.int64)
    if offs.shape != (2, 2):
        raise ParameterError("gate", f"offsets must have shape (2, 2); got {offs.shape}")
    bgl, bgr = check_background_pair(g.backgrounds)
    for k, b in enumerate((bgl, bgr)):
        check_offsets((h, w), b.shape, offs[k, 0], offs[k, 1])
    m = g.masks
    if not (isinstance(m, np.ndarray) and m.dtype == np.uint8 and m.ndim == 3
            and m.shape[0] >= 2 and m.shape[1:] == (h, w) and m.flags.c_contiguous):
        raise ParameterError("gate", f"masks must be a C-contiguous (2, {h}, {w}) uint8 array")
    return bgl, bgr, offs, int(round(9 * g.tau)), int(g.band), m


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
    bgl, bgr, offs, tau9, band, masks = check_gate(
        ForegroundGate(backgrounds, offsets, tau, band, masks), subs.shape[1], subs.shape[2])
    _gate_pair(subs, bgl, bgr, offs, tau9, band, masks, edges, points, n_points)
