"""Canny's hysteresis and output kernels (thesis 3.5.4), private to
:mod:`throwcli.stages.canny`.

Hysteresis grows edges from a queue of the strong pixels (the thesis's footnote 4); a weak
pixel is marked an edge when it is queued, so each pixel enters the queue at most once and
the loop ends. The output is emitted in raster order by a two-pass counting sort, so it
never depends on how the queue was filled.
"""

from __future__ import annotations

from numba import njit

from throwcli.stages._canny_kernels import EDGE, WEAK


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

