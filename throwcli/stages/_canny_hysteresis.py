"""Canny's hysteresis and output kernels (thesis 3.5.4), private to
:mod:`throwcli.stages.canny`.

Hysteresis grows edges from a queue of the strong pixels (the thesis's footnote 4); a weak
pixel is marked an edge when it is queued, so each pixel enters the queue at most once and
the loop ends. The output is emitted in raster order by a two-pass counting sort, so it
never depends on how the queue was filled.

When only a box of the image can survive the pipeline's gates (the predicted annulus),
:func:`edges_in_box` finds exactly the box's edge pixels while classifying (NMS) little
more than the box: a pixel is an edge when its 8-connected component of weak and strong
pixels holds a strong one, so growing from the box's strong pixels, then searching the
components of the box's weak pixels that growth did not reach, with every pixel outside
the box classified when first touched, gives the box's pixels of the whole-image result.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from throwcli.stages._canny_kernels import EDGE, WEAK, nms_code, nms_sectors

#: Map codes of :func:`edges_in_box` besides 0, WEAK and EDGE: a pixel not classified yet,
#: and a weak pixel whose 8-connected component is being searched or holds no strong pixel.
UNKNOWN = 3
NO_EDGE = 4


@njit(cache=True, nogil=True)
def grow_edges(mapp, queue, n_strong):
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
        if flat[q] == WEAK:
            flat[q] = EDGE
            queue[tail] = q
            tail += 1
        q = p - W
        if flat[q] == WEAK:
            flat[q] = EDGE
            queue[tail] = q
            tail += 1
        q = p - W + 1
        if flat[q] == WEAK:
            flat[q] = EDGE
            queue[tail] = q
            tail += 1
        q = p - 1
        if flat[q] == WEAK:
            flat[q] = EDGE
            queue[tail] = q
            tail += 1
        q = p + 1
        if flat[q] == WEAK:
            flat[q] = EDGE
            queue[tail] = q
            tail += 1
        q = p + W - 1
        if flat[q] == WEAK:
            flat[q] = EDGE
            queue[tail] = q
            tail += 1
        q = p + W
        if flat[q] == WEAK:
            flat[q] = EDGE
            queue[tail] = q
            tail += 1
        q = p + W + 1
        if flat[q] == WEAK:
            flat[q] = EDGE
            queue[tail] = q
            tail += 1
    return tail


@njit(cache=True, nogil=True)
def emit_points(queue, n, W, edges, points, tmp, cnt):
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



@njit(cache=True, nogil=True)
def _classify(flat, mf, sv, p, W, lo, hi):
    """Thesis 3.5.3 for the not yet classified pixel ``p`` (padded index): its code,
    stored in ``flat``."""
    v = np.uint8(0)
    if mf[p] > lo:
        r = p // W - 1
        v = nms_code(mf, p, W, sv[r * (W - 2) + (p - (r + 1) * W - 1)], hi)
    flat[p] = v
    return v


@njit(cache=True, nogil=True)
def _grow_box(flat, mf, sv, W, lo, hi, queue, head, tail):
    """Thesis 3.5.4 as :func:`grow_edges`, pixels classified when first touched: a weak
    neighbour, or a strong one seen for the first time, is marked an edge and queued."""
    while head < tail:
        p = queue[head]
        head += 1
        for o in (-W - 1, -W, -W + 1, -1, 1, W - 1, W, W + 1):
            q = p + o
            v = flat[q]
            if v == UNKNOWN:
                v = _classify(flat, mf, sv, q, W, lo, hi)
                if v == EDGE:
                    queue[tail] = q
                    tail += 1
                    continue
            if v == WEAK:
                flat[q] = EDGE
                queue[tail] = q
                tail += 1
    return tail


@njit(cache=True, nogil=True)
def edges_in_box(magp, sectors, rowtop, lo2, hi2, r0, r1, c0, c1, mapp, queue, stack):
    """Thesis 3.5.3 + 3.5.4 for the rows ``[r0, r1)`` and columns ``[c0, c1)`` of one image
    in auto mode (see the module docstring): ``queue[:n]`` holds every edge pixel of the
    box, the ones of its components outside it, and nothing else; returns ``n``.

    ``magp`` (h+2, w+2) padded |G|^2, ``sectors`` (h, w), ``rowtop`` (h,) as for
    :func:`~throwcli.stages._canny_kernels.nms_sectors`; ``mapp`` the padded map (its
    border 0), ``stack`` (h * w,) scratch.
    """
    H, W = mapp.shape
    flat = mapp.reshape(-1)
    mf = magp.reshape(-1)
    sv = sectors.reshape(-1)
    lo = np.int32(lo2)
    hi = np.int32(hi2)
    mapp[1 : H - 1, 1 : W - 1] = UNKNOWN
    n = nms_sectors(magp, sectors, rowtop, lo2, hi2, r0, r1, c0, c1, mapp, queue, 0)
    n = _grow_box(flat, mf, sv, W, lo, hi, queue, 0, n)
    for r in range(r0, r1):
        base = (r + 1) * W + 1
        for c in range(c0, c1):
            if flat[base + c] != WEAK:
                continue
            # not reached from a strong pixel of the box: search its component
            flat[base + c] = NO_EDGE
            stack[0] = base + c
            head = 0
            top = 1
            strong = False
            while head < top:
                p = stack[head]
                head += 1
                for o in (-W - 1, -W, -W + 1, -1, 1, W - 1, W, W + 1):
                    q = p + o
                    v = flat[q]
                    if v == UNKNOWN:
                        v = _classify(flat, mf, sv, q, W, lo, hi)
                        if v == EDGE:  # strong, seen for the first time: joins
                            stack[top] = q
                            top += 1
                            strong = True
                            continue
                    if v == WEAK:
                        flat[q] = NO_EDGE
                        stack[top] = q
                        top += 1
                    elif v == EDGE:
                        strong = True
            if strong:  # the whole component (searched to its end) is edge
                for i in range(top):
                    flat[stack[i]] = EDGE
                    queue[n] = stack[i]
                    n += 1
    return n
