"""Canny edge detector on the GPU (thesis 3.5), fused with background subtraction (3.4).

The same operations, borders and integer arithmetic as :mod:`throwcli.stages.canny`, so
the edge map and the raster-ordered point list are bit-identical to the CPU's:

``k_canny_tile`` (3.4, 3.5.1-3.5.3, with the first hysteresis queue of footnote 4)
    background subtraction, Gaussian, Sobel and non-maximum suppression fused: one thread
    per pixel in ``TILE x TILE`` blocks, from one shared-memory tile of the source with a
    three-pixel halo (one per stencil), each halo with its CPU stage's border rule
    (reflect-101 for the blur, replicated for Sobel, zero outside for NMS); ``(s + 8) >> 4``
    rounding, exact integer ``|G|^2``, OpenCV's four sectors in Q15 integers. Fixed
    thresholds: strong pixels are appended to the image's queue through an atomic counter;
    automatic: the local maxima's ``|G|^2`` are kept and the per-image ``|G|`` histogram is
    built with integer atomics (counts are order-independent, so it is deterministic).
``k_auto`` (automatic thresholds)
    one thread per image evaluates the CPU's histogram rule on the device, so no host
    round trip is needed between the passes; ``k_classify`` applies it.
``k_hysteresis`` (3.5.4)
    the thesis's iterative queue kernels, run as levels inside one block per image: each
    level's threads take the queued pixels, promote weak 8-neighbours with an atomic
    compare-and-swap (so each pixel is taken once and the loop ends) and follow them depth
    first on a private stack, appending only the overflow for the next level; a
    ``syncthreads`` separates levels instead of a kernel relaunch and a host read of the
    counter per level.
``k_gate``, ``k_emit``
    compaction in raster order over many blocks per image: ``k_gate`` (the detector's
    edge gates, when asked for) counts each block's edge pixels, ``k_emit`` starts each
    block at the sum of the earlier blocks' counts and scans its flags in shared memory,
    so the list does not depend on the (racy) queue order.

Both images of a stereo pair (or ``2B`` images of a batch) run in each launch, on the
grid's z axis (or one block each). The per-frame inputs go to the device in one copy and
the results (counts, thresholds, edge maps) come back in one, through the workspace's
page-locked packs (see :class:`CudaCannyWorkspace`).
"""

from __future__ import annotations

import math

import numpy as np
from numba import cuda

from throwcli import config
from throwcli.errors import ParameterError
from throwcli.stages.background import (
    check_background_pair,
    check_offsets,
    is_device_array,
)
from throwcli.stages.background_cuda import sub_px
from throwcli.stages.canny import (
    EDGE,
    N_BINS,
    TG22_Q15,
    WEAK,
    CannyResult,
    auto_params_or_default,
    check_image,
    check_subimages,
    check_threshold_pairs,
    check_thresholds,
    check_workspace,
    check_workspace_size,
    sq_threshold,
)
from throwcli.stages.cuda_common import (
    B1,
    I64,
    TILE,
    Packed,
    add_rn,
    arr,
    blocks1,
    grid2,
    kernel,
    mul_rn,
    standalone_workspace,
)

#: Edges of the fused kernel's shared tiles: source (3-pixel halo), blur (2), |G|^2 (1).
_H3, _H2, _H1 = TILE + 6, TILE + 4, TILE + 2
_EMIT_TPB = 256
_HYST_TPB = 256
#: Pixels a hysteresis thread follows depth first before it hands them to the next level.
_HYST_STACK = 16
_T2 = TILE * TILE
_AUTO_TPB = 32
_U8_3, _I32_2, _I32_3, _I64_2 = arr(np.uint8, 3), arr(np.int32, 2), arr(np.int32, 3), arr(np.int64, 2)
_F64_1, _F64_2, _U8_2 = arr(np.float64, 1), arr(np.float64, 2), arr(np.uint8, 2)


# ----------------------------------------------------------------------------------------
# kernels
# ----------------------------------------------------------------------------------------
@cuda.jit(device=True)
def _reflect101(r, n):
    if r < 0:
        r = -r
    if r >= n:
        r = 2 * n - 2 - r
    # cells far outside (partial tiles) only feed threads outside the image
    if r < 0:
        r = 0
    if r > n - 1:
        r = n - 1
    return r


@cuda.jit(device=True)
def _hist_quantile_d(hist, z, start, frac):
    """Twin of the CPU's ``hist_quantile`` (``_canny_thresholds``) on row ``z`` of ``hist``
    (a CUDA twin: the CPU rule calls another ``@njit`` function, which device code cannot)."""
    nb = hist.shape[1]
    n = 0
    for v in range(start, nb):
        n += hist[z, v]
    if n == 0:
        return 0.0
    need = max(1, np.int64(math.ceil(frac * n)))
    acc = 0
    for v in range(start, nb):
        acc += hist[z, v]
        if acc >= need:
            return np.float64(v)
    return np.float64(nb - 1)


#: OpenCV's L2 threshold on the device: ``canny.sq_threshold``'s own Python body compiled as
#: a device function (it calls no other ``@njit`` function, so numba-cuda can compile it).
_sq_threshold_d = cuda.jit(device=True)(sq_threshold.py_func)


@kernel(_AUTO_TPB, [(_I32_2, _F64_1, _F64_2, _I64_2)])
def k_auto(hist, params, used, thr2):
    """Automatic thresholds (the CPU's rule, ``auto_from_hist`` of ``_canny_thresholds``),
    one thread per image."""
    z = cuda.grid(1)
    if z < hist.shape[0]:
        high = max(
            params[3],
            params[1] * _hist_quantile_d(hist, z, 1, params[0] / 100.0),
            params[4] * _hist_quantile_d(hist, z, 0, 0.5),
        )
        low = params[2] * high
        used[z, 0] = low
        used[z, 1] = high
        thr2[z, 0] = _sq_threshold_d(low)
        thr2[z, 1] = _sq_threshold_d(high)


@cuda.jit(device=True)
def _nms_keep_d(mp0, mp1, mp2, ma0, m, ma2, mn0, mn1, mn2, xs, ys):
    """The sector test of the CPU's ``nms_map_row`` (``_canny_kernels``) for one pixel
    (thesis 3.5.3): OpenCV's four sectors in Q15 integers."""
    x = np.int32(abs(xs))
    y = np.int32(abs(ys)) << 15
    tg22x = x * np.int32(TG22_Q15)
    tg67x = tg22x + (x << 16)
    horiz = y < tg22x
    vert = y > tg67x
    pos = (xs ^ ys) >= 0
    d_a = mp0 if pos else mp2
    d_b = mn2 if pos else mn0
    a = ma0 if horiz else (mp1 if vert else d_a)
    b = ma2 if horiz else (mn1 if vert else d_b)
    tie = 1 if (horiz or vert) else 0
    return m > a and m > b - tie


@cuda.jit(device=True)
def _sobel_d(t, cy, cx):
    """Sobel ``Gx, Gy`` at local ``(cy, cx)`` of a blurred tile whose halo already holds
    the replicated neighbours (the CPU's ``_sobel_px``)."""
    gxv = (
        (t[cy - 1, cx + 1] - t[cy - 1, cx - 1])
        + 2 * (t[cy, cx + 1] - t[cy, cx - 1])
        + (t[cy + 1, cx + 1] - t[cy + 1, cx - 1])
    )
    gyv = (
        (t[cy + 1, cx - 1] + 2 * t[cy + 1, cx] + t[cy + 1, cx + 1])
        - (t[cy - 1, cx - 1] + 2 * t[cy - 1, cx] + t[cy - 1, cx + 1])
    )
    return gxv, gyv


@kernel(_T2, [(_U8_3, _U8_2, _U8_2, _I64_2, B1, _I64_2, B1, _I32_3, _I32_2, _I32_2, _I32_3, _I32_2)])
def k_canny_tile(src, bgl, bgr, offs, use_bg, thr2, auto, mapp, queue, counters, nmsmag, hist):
    """Thesis 3.4 + 3.5.1-3.5.3 fused: background subtraction, Gaussian, Sobel and
    non-maximum suppression of one ``TILE x TILE`` tile of image ``z`` from one shared-memory
    tile with a three-pixel halo (one pixel per stencil), so no intermediate image is stored.

    The halo follows each CPU stage's own border rule: the subtracted source is read
    reflect-101 (the Gaussian's border), the blurred tile holds the blur at the clamped
    position (Sobel's replicated border) and ``|G|^2`` outside the image is 0 (the NMS's
    zero border). Fixed thresholds: writes 0 / weak / strong into the padded map and appends
    strong pixels to the image's queue (footnote 4); auto: keeps the local maxima's |G|^2
    for ``k_classify`` and counts every pixel's integer |G| into the histogram (integer
    atomics: deterministic). The histogram and the queue counter are cleared by
    ``k_hysteresis`` after their last reader, so the next frame starts from zero.
    """
    z = cuda.blockIdx.z
    h = src.shape[1]
    w = src.shape[2]
    W = w + 2
    tx = cuda.threadIdx.x
    ty = cuda.threadIdx.y
    tid = ty * TILE + tx
    ts = cuda.shared.array((_H3, _H3), dtype=np.int32)
    tb = cuda.shared.array((_H2, _H2), dtype=np.int32)
    tm = cuda.shared.array((_H1, _H1), dtype=np.int32)
    bx0 = cuda.blockIdx.x * TILE
    by0 = cuda.blockIdx.y * TILE
    xo = offs[z, 0]
    yo = offs[z, 1]
    # the (subtracted) source, reflect-101; ts[ly, lx] is pixel (by0 - 3 + ly, bx0 - 3 + lx)
    for idx in range(tid, _H3 * _H3, _T2):
        ly = idx // _H3
        lx = idx - ly * _H3
        r = _reflect101(by0 - 3 + ly, h)
        c = _reflect101(bx0 - 3 + lx, w)
        if use_bg:
            if z % 2 == 0:
                v = sub_px(src, z, r, c, bgl, xo, yo)
            else:
                v = sub_px(src, z, r, c, bgr, xo, yo)
        else:
            v = np.int32(src[z, r, c])
        ts[ly, lx] = v
    cuda.syncthreads()
    # the blur at the clamped position: tb[ly, lx] is blur(clamp(by0 - 2 + ly), clamp(...));
    # its 3x3 source neighbourhood always lies inside ts
    for idx in range(tid, _H2 * _H2, _T2):
        ly = idx // _H2
        lx = idx - ly * _H2
        cy = min(max(by0 - 2 + ly, 0), h - 1) - by0 + 3
        cx = min(max(bx0 - 2 + lx, 0), w - 1) - bx0 + 3
        s = (
            ts[cy - 1, cx - 1] + 2 * ts[cy - 1, cx] + ts[cy - 1, cx + 1]
            + 2 * (ts[cy, cx - 1] + 2 * ts[cy, cx] + ts[cy, cx + 1])
            + ts[cy + 1, cx - 1] + 2 * ts[cy + 1, cx] + ts[cy + 1, cx + 1]
        )
        tb[ly, lx] = (s + 8) >> 4
    cuda.syncthreads()
    # |G|^2 with the zero border: tm[ly, lx] is pixel (by0 - 1 + ly, bx0 - 1 + lx)
    for idx in range(tid, _H1 * _H1, _T2):
        ly = idx // _H1
        lx = idx - ly * _H1
        yy = by0 - 1 + ly
        xx = bx0 - 1 + lx
        m = 0
        if yy >= 0 and yy < h and xx >= 0 and xx < w:
            gxv, gyv = _sobel_d(tb, ly + 1, lx + 1)
            m = gxv * gxv + gyv * gyv
        tm[ly, lx] = m
    cuda.syncthreads()
    x = bx0 + tx
    y = by0 + ty
    if x < w and y < h:
        gxv, gyv = _sobel_d(tb, ty + 2, tx + 2)
        m = tm[ty + 1, tx + 1]
        keep = _nms_keep_d(
            tm[ty, tx], tm[ty, tx + 1], tm[ty, tx + 2],
            tm[ty + 1, tx], m, tm[ty + 1, tx + 2],
            tm[ty + 2, tx], tm[ty + 2, tx + 1], tm[ty + 2, tx + 2],
            gxv, gyv,
        )
        if auto:
            nmsmag[z, y, x] = m if keep else 0
            b = 0
            if m > 0:
                b = np.int64(math.sqrt(np.float64(m)))
            cuda.atomic.add(hist, (z, b), 1)
        else:
            v = 0
            if keep and m > thr2[z, 0]:
                v = 2 if m > thr2[z, 1] else 1
            mapp[z, y + 1, x + 1] = v
            if v == EDGE:
                slot = cuda.atomic.add(counters, (z, 0), 1)
                queue[z, slot] = (y + 1) * W + (x + 1)


@kernel(_T2, [(_I32_3, _I64_2, _I32_3, _I32_2, _I32_2)])
def k_classify(nmsmag, thr2, mapp, queue, counters):
    """Auto mode: the thresholds applied to the NMS |G|^2 (same output as ``k_nms``)."""
    z = cuda.blockIdx.z
    h = nmsmag.shape[1]
    w = nmsmag.shape[2]
    x, y = cuda.grid(2)
    if x < w and y < h:
        m = nmsmag[z, y, x]
        v = 0
        if m > thr2[z, 0]:
            v = 2 if m > thr2[z, 1] else 1
        mapp[z, y + 1, x + 1] = v
        if v == EDGE:
            slot = cuda.atomic.add(counters, (z, 0), 1)
            queue[z, slot] = (y + 1) * (w + 2) + (x + 1)


@kernel(_HYST_TPB, [(_I32_3, _I32_2, _I32_2, _I32_2)])
def k_hysteresis(mapp, queue, counters, hist):
    """Thesis 3.5.4: growth from the strong queue, one block per image.

    Level ``[head, tail)`` of the queue is shared out among the threads. A weak neighbour is
    promoted by compare-and-swap (exactly one thread wins it, so each pixel is taken once
    and the loop ends); the winner follows it at once, depth first, on a private stack of
    ``_HYST_STACK`` pixels, so a thread walks along an edge chain within one level instead
    of one pixel per level and barrier; only what overflows the stack is appended at the
    shared tail for the next level. The set of promoted pixels (the closure of the strong
    pixels over weak 8-neighbours) does not depend on the order, and the points are emitted
    in raster order from the map, so the result is the CPU's. ``counters[z, 1]`` ends as
    the queue's length (strong pixels and overflow). The strong count ``counters[z, 0]``
    and the histogram ``hist[z]`` have had their last reader when this block starts
    (``k_auto`` ran before), so it clears them for the next frame: the fused kernel's
    blocks cannot clear what their neighbours are adding to.
    """
    z = cuda.blockIdx.x
    tid = cuda.threadIdx.x
    nt = cuda.blockDim.x
    W = mapp.shape[2]
    ht = cuda.shared.array(2, dtype=np.int32)  # ht[1]: the queue's tail
    stack = cuda.local.array(_HYST_STACK, dtype=np.int32)
    if tid == 0:
        ht[1] = counters[z, 0]
        counters[z, 0] = 0
    for i in range(tid, hist.shape[1], nt):
        hist[z, i] = 0
    cuda.syncthreads()
    # two barriers per level: every thread keeps the same head itself, so only the tail is
    # shared (read by all before anyone appends; appends all done before the next read)
    head = 0
    while True:
        tail = ht[1]
        cuda.syncthreads()  # everyone has read the level before it grows
        if head >= tail:
            break
        for i in range(head + tid, tail, nt):
            stack[0] = queue[z, i]
            sp = 1
            while sp > 0:
                sp -= 1
                p = stack[sp]
                pr = p // W
                pc = p - pr * W
                for dr in range(-1, 2):
                    for dc in range(-1, 2):
                        if dr == 0 and dc == 0:
                            continue
                        qr = pr + dr
                        qc = pc + dc
                        if mapp[z, qr, qc] == WEAK:
                            old = cuda.atomic.cas(mapp, (z, qr, qc), WEAK, EDGE)
                            if old == WEAK:
                                if sp < _HYST_STACK:
                                    stack[sp] = qr * W + qc
                                    sp += 1
                                else:
                                    slot = cuda.atomic.add(ht, 1, 1)
                                    queue[z, slot] = qr * W + qc
        head = tail
        cuda.syncthreads()  # the level's appends are in
    if tid == 0:
        counters[z, 1] = ht[1]


@cuda.jit(device=True)
def _changed_d(src, bg, z, yy, xx, xo, yo, tau9, h, w):
    """The foreground test of the CPU's ``background.gate_points`` for one pixel: the 3x3
    sums of frame and background (replicated border) differ by more than ``tau9``."""
    s = 0
    for dr in range(-1, 2):
        rr = min(max(yy + dr, 0), h - 1)
        for dc in range(-1, 2):
            cc = min(max(xx + dc, 0), w - 1)
            s += np.int32(src[z, rr, cc]) - np.int32(bg[yo + rr, xo + cc])
    return abs(s) > tau9


@cuda.jit(device=True)
def _on_boundary_d(src, bg, z, x, y, xo, yo, tau9, band, h, w):
    """Twin of ``background.gate_points``'s rule: a changed and an unchanged pixel within
    ``band`` px of edge pixel (x, y)."""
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
            if _changed_d(src, bg, z, yy, xx, xo, yo, tau9, h, w):
                fg = True
            else:
                un = True
            if fg and un:
                return True
    return False


@cuda.jit(device=True)
def _in_annulus_d(gates, z, x, y):
    """Twin of ``roi.annulus_filter``'s test (products rounded, never fused)."""
    rin = gates[z, 2]
    rin2 = mul_rn(rin, rin) if rin > 0.0 else 0.0
    rout2 = mul_rn(gates[z, 3], gates[z, 3])
    dx = x - gates[z, 0]
    dy = y - gates[z, 1]
    d2 = add_rn(mul_rn(dx, dx), mul_rn(dy, dy))
    return d2 >= rin2 and d2 <= rout2


@kernel(_EMIT_TPB, [(_U8_3, _U8_2, _U8_2, _I64_2, _I32_3, I64, I64, B1, _F64_2, B1, _I32_2)])
def k_gate(src, bgl, bgr, offs, mapp, tau9, band, foreground, gates, annulus, bcount):
    """The CPU detector's edge gates on the device and the first pass of the compaction,
    between hysteresis and :func:`k_emit`. Block ``b`` of image ``z = blockIdx.y`` takes
    raster pixels ``[b * blockDim, (b + 1) * blockDim)``, one per thread.

    An edge pixel stays when it lies on the boundary of the region that differs from the
    background (``foreground``; ``background.gate_edges_pair``, beyond thesis 3.4) and
    inside image z's annulus when ``gates[z, 3] > 0`` (``annulus``; ``roi.annulus_gate_pair``,
    beyond 3.6). Each pixel's tests read only the frame, the background and its own cell,
    so the result is the CPU's (both keep a point iff both predicates hold) and race-free.
    With both gates off it only counts. ``bcount[z, b]``: the block's edge pixels after the
    gates (a shared-memory integer sum, so order-independent)."""
    z = cuda.blockIdx.y
    b = cuda.blockIdx.x
    tid = cuda.threadIdx.x
    h = src.shape[1]
    w = src.shape[2]
    cnt = cuda.shared.array(1, dtype=np.int32)
    if tid == 0:
        cnt[0] = 0
    cuda.syncthreads()
    p = b * cuda.blockDim.x + tid
    if p < h * w:
        y = p // w
        x = p - y * w
        if mapp[z, y + 1, x + 1] == EDGE:
            keep = True
            if annulus and gates[z, 3] > 0.0:
                keep = _in_annulus_d(gates, z, x, y)
            if keep and foreground:
                xo = offs[z, 0]
                yo = offs[z, 1]
                if z % 2 == 0:
                    keep = _on_boundary_d(src, bgl, z, x, y, xo, yo, tau9, band, h, w)
                else:
                    keep = _on_boundary_d(src, bgr, z, x, y, xo, yo, tau9, band, h, w)
            if keep:
                cuda.atomic.add(cnt, 0, 1)
            else:
                mapp[z, y + 1, x + 1] = 0
    cuda.syncthreads()
    if tid == 0:
        bcount[z, b] = cnt[0]


@kernel(_EMIT_TPB, [(_I32_3, _I32_2, _U8_3, _I32_3, arr(np.int64, 1))])
def k_emit(mapp, bcount, edges, points, npts):
    """Edge map (0/255) and points ``[x, y]`` in raster order: the second pass of a
    multi-block compaction (the first is :func:`k_gate`'s per-block counts).

    Block ``b`` of image ``z = blockIdx.y`` owns raster pixels ``[b * blockDim, (b + 1) *
    blockDim)``, one per thread. Its first output slot is the sum of the earlier blocks'
    counts (each thread adds a strided share, one integer atomic each into shared memory);
    a Hillis-Steele scan of the edge flags in shared memory gives each pixel its slot within
    the block. The list is therefore in raster order whatever the (racy) order of the
    hysteresis queue, and equals the CPU's; the last block writes the image's count.
    """
    z = cuda.blockIdx.y
    b = cuda.blockIdx.x
    tid = cuda.threadIdx.x
    nt = cuda.blockDim.x
    h = edges.shape[1]
    w = edges.shape[2]
    scan = cuda.shared.array(_EMIT_TPB, dtype=np.int32)
    base = cuda.shared.array(1, dtype=np.int32)
    if tid == 0:
        base[0] = 0
    p = b * nt + tid
    y = 0
    x = 0
    mine = 0
    if p < h * w:
        y = p // w
        x = p - y * w
        if mapp[z, y + 1, x + 1] == EDGE:
            mine = 1
    scan[tid] = mine
    cuda.syncthreads()  # base cleared and every flag in place
    acc = 0
    for j in range(tid, b, nt):
        acc += bcount[z, j]
    if acc != 0:
        cuda.atomic.add(base, 0, acc)
    off = 1
    while off < nt:
        v = 0
        if tid >= off:
            v = scan[tid - off]
        cuda.syncthreads()
        scan[tid] += v
        cuda.syncthreads()
        off *= 2
    cuda.syncthreads()  # the base's atomics are in (nt == 1 runs no scan step)
    if p < h * w:
        if mine == 1:
            k = base[0] + scan[tid] - 1
            points[z, k, 0] = x
            points[z, k, 1] = y
            edges[z, y, x] = 255
        else:
            edges[z, y, x] = 0
    if b == cuda.gridDim.x - 1 and tid == nt - 1:
        npts[z] = base[0] + scan[tid]


# ----------------------------------------------------------------------------------------
# workspace and host wrappers
# ----------------------------------------------------------------------------------------
class CudaCannyWorkspace:
    """Device buffers, page-locked host buffers and a stream for ``n_images`` images.

    Create once per flight (``n_images = 2`` for a stereo pair, ``2B`` for batches of B
    frames). The padded maps are allocated zeroed and only their interior is written, so
    their one-pixel zero border holds for the life of the workspace.

    The small per-frame arrays travel in two :class:`~throwcli.stages.cuda_common.Packed`
    buffers, one copy each: ``pin`` (to the device: offsets, squared fixed thresholds,
    automatic-threshold parameters, a consumer's radius windows, RANSAC stream keys,
    annulus gates and the frame's full-frame offsets, and the images last, so a copy of the
    first ``n`` images is one prefix) and ``pout`` (back: edge counts, thresholds used, a
    consumer's packed RANSAC winners, finished circles and triangulated point, edge maps
    last).
    """

    def __init__(self, height: int, width: int, n_images: int = 2):
        h, w, n = check_workspace_size(height, width, n_images)
        self.height, self.width, self.n_images = h, w, n
        self.stream = cuda.stream()
        s = self.stream
        self.pin = Packed([("offs", (n, 2), np.int64), ("thr2", (n, 2), np.int64), ("params", 5, np.float64),
                           ("rwin", (2, n), np.float64), ("keys", n, np.uint64), ("gates", (n, 4), np.float64),
                           ("frame_offs", (n, 2), np.int64), ("src", (n, h, w), np.uint8)], s)
        self.pout = Packed([("npts", n, np.int64), ("used", (n, 2), np.float64), ("best", n, np.int64),
                            ("fits", (n, 5), np.float64), ("tri", 7, np.float64), ("edges", (n, h, w), np.uint8)], s)
        self.h_src, self.h_offs, self.h_thr2 = self.pin.h["src"], self.pin.h["offs"], self.pin.h["thr2"]
        self.h_params, self.h_rwin, self.h_keys = self.pin.h["params"], self.pin.h["rwin"], self.pin.h["keys"]
        self.d_src, self.d_offs, self.d_thr2 = self.pin.d["src"], self.pin.d["offs"], self.pin.d["thr2"]
        self.d_params, self.d_rwin, self.d_keys = self.pin.d["params"], self.pin.d["rwin"], self.pin.d["keys"]
        self.h_gates, self.d_gates = self.pin.h["gates"], self.pin.d["gates"]
        self.h_npts, self.h_used, self.h_edges = self.pout.h["npts"], self.pout.h["used"], self.pout.h["edges"]
        self.d_npts, self.d_used, self.d_edges = self.pout.d["npts"], self.pout.d["used"], self.pout.d["edges"]
        self._fixed_used = np.zeros((n, 2), np.float64)
        self._auto = True
        self.d_mapp = cuda.to_device(np.zeros((n, h + 2, w + 2), np.int32), stream=s)
        self.d_nmsmag = cuda.device_array((n, h, w), np.int32, stream=s)
        self.d_queue = cuda.device_array((n, h * w), np.int32, stream=s)
        self.d_counters = cuda.to_device(np.zeros((n, 2), np.int32), stream=s)
        self.d_hist = cuda.to_device(np.zeros((n, N_BINS), np.int32), stream=s)
        self.d_points = cuda.device_array((n, h * w, 2), np.int32, stream=s)
        #: blocks of the compaction per image (k_gate counts, k_emit writes)
        self.emit_blocks = blocks1(h * w, _EMIT_TPB)
        self.d_bcount = cuda.device_array((n, self.emit_blocks), np.int32, stream=s)
        self._dummy_bg = cuda.to_device(np.zeros((1, 1), np.uint8), stream=s)
        self.bg = None  # (left, right) device backgrounds, see set_backgrounds
        self._bg_shapes = None
        s.synchronize()

    def set_backgrounds(self, backgrounds) -> None:
        """Upload the flight's full-frame backgrounds once (None: no subtraction)."""
        if backgrounds is None:
            self.bg = None
            self._bg_shapes = None
            return
        dev = []
        for b in check_background_pair(backgrounds):  # device arrays come back as they are
            dev.append(b if is_device_array(b) else cuda.to_device(b, stream=self.stream))
        self.bg = (dev[0], dev[1])
        self._bg_shapes = (tuple(dev[0].shape), tuple(dev[1].shape))

    # -- the device pipeline ----------------------------------------------------------
    def launch(self, n: int, use_bg: bool, auto: bool, gate=None, annulus: bool = False) -> None:
        """Queue all Canny kernels for images ``0..n-1`` of ``d_src`` (inputs, offsets and
        thresholds already uploaded by :meth:`upload`, which also took the automatic
        parameters and the annulus gates). ``gate``: ``(tau9, band)`` of the foreground gate
        (``background.check_gate``'s values) or None; ``annulus``: apply ``h_gates``.
        Nothing is synchronised."""
        h, w, s = self.height, self.width, self.stream
        grid, block = grid2(h, w, n)
        if use_bg:
            bgl, bgr = self.bg
        else:
            bgl = bgr = self._dummy_bg
        k_canny_tile[grid, block, s](self.d_src, bgl, bgr, self.d_offs, use_bg, self.d_thr2, auto, self.d_mapp,
                                     self.d_queue, self.d_counters, self.d_nmsmag, self.d_hist)
        if auto:
            k_auto[blocks1(n, _AUTO_TPB), _AUTO_TPB, s](self.d_hist[:n] if n < self.n_images else self.d_hist,
                                                        self.d_params, self.d_used, self.d_thr2)
            k_classify[grid, block, s](self.d_nmsmag, self.d_thr2, self.d_mapp, self.d_queue, self.d_counters)
        k_hysteresis[n, _HYST_TPB, s](self.d_mapp, self.d_queue, self.d_counters, self.d_hist)
        tau9, band = gate if gate is not None else (0, 0)
        bgl_g = bgl if self.bg is None else self.bg[0]
        bgr_g = bgr if self.bg is None else self.bg[1]
        egrid = (self.emit_blocks, n)
        k_gate[egrid, _EMIT_TPB, s](self.d_src, bgl_g, bgr_g, self.d_offs, self.d_mapp, tau9, band, gate is not None,
                                    self.d_gates, bool(annulus), self.d_bcount)
        k_emit[egrid, _EMIT_TPB, s](self.d_mapp, self.d_bcount, self.d_edges, self.d_points, self.d_npts)

    def upload(self, subs, offsets, lows, highs, auto: bool, auto_params=None, gates=None) -> int:
        """Fill the input pack (images, offsets, thresholds or automatic-threshold
        parameters, and whatever a consumer put in ``h_rwin``/``h_keys``) and queue its one
        copy; returns n."""
        n = subs.shape[0]
        self.h_src[:n] = subs
        self.h_offs[:n] = offsets
        if gates is not None:
            self.h_gates[:n] = gates
        self._auto = bool(auto)
        if auto:
            self.h_params[:] = auto_params_or_default(auto_params)
        else:
            for k in range(n):
                self.h_thr2[k, 0] = sq_threshold(float(lows[k]))
                self.h_thr2[k, 1] = sq_threshold(float(highs[k]))
                self._fixed_used[k, 0] = lows[k]
                self._fixed_used[k, 1] = highs[k]
        self.pin.upload(self.pin.end("src", (n, self.height, self.width)))
        return n

    def _after_download(self) -> None:
        if not self._auto:  # fixed thresholds are the host's own values: nothing to fetch
            self.h_used[:] = self._fixed_used

    def fetch_counts(self) -> tuple[np.ndarray, np.ndarray]:
        """Synchronise and return (n_points, used thresholds) host copies (pinned views):
        one copy of the output pack's counters."""
        self.pout.download(self.pout.end("used"))
        self.stream.synchronize()
        self._after_download()
        return self.h_npts, self.h_used

    def fetch_frame(self, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Synchronise; (n_points, used thresholds, edge maps) of the first ``n`` images
        from one copy of the output pack (pinned views, valid until the next frame)."""
        self.pout.download(self.pout.end("edges", (n, self.height, self.width)))
        self.stream.synchronize()
        self._after_download()
        return self.h_npts, self.h_used, self.h_edges[:n]

    def fetch_points(self, k: int, n: int) -> np.ndarray:
        """Host copy of image k's first n points (synchronous)."""
        out = np.empty((n, 2), np.int32)
        if n:
            self.d_points[k, :n].copy_to_host(out, stream=self.stream)
            self.stream.synchronize()
        return out

    def fetch_edges(self, n: int) -> np.ndarray:
        """Host copy of the first ``n`` edge maps (synchronous)."""
        return self.fetch_frame(n)[2].copy()


def _workspace(ws, h, w, n):
    """``ws`` checked, or the standalone calls' cached workspace for ``n`` images of h x w."""
    if ws is None:
        ws = standalone_workspace("canny", (h, w, n), lambda: CudaCannyWorkspace(h, w, n))
    return check_workspace(ws, CudaCannyWorkspace, h, w, n)


def canny(image, low=None, high=None, *, auto=False, workspace=None, auto_params=None) -> CannyResult:
    """Canny edge detector (thesis 3.5) on one 8-bit grey image, on the GPU.

    Parameters and result as :func:`throwcli.stages.canny.canny` (bit-identical edges,
    points in raster order, the same thresholds); ``workspace`` is a
    :class:`CudaCannyWorkspace`. The returned arrays are host copies.
    """
    img = check_image(image)
    h, w = img.shape
    ws = _workspace(workspace, h, w, 1)
    lo, hi = check_thresholds(config.CANNY_LOW if low is None else low, config.CANNY_HIGH if high is None else high)
    params = auto_params_or_default(auto_params)
    ws.upload(img[np.newaxis], np.zeros((1, 2), np.int64), [lo], [hi], bool(auto), params)
    ws.launch(1, False, bool(auto))
    npts, used, edges = ws.fetch_frame(1)
    n = int(npts[0])
    lo_u, hi_u = float(used[0, 0]), float(used[0, 1])
    return CannyResult(edges[0].copy(), ws.fetch_points(0, n), lo_u, hi_u)


def _validated_offsets(ws, offsets, n, h, w) -> np.ndarray:
    offs = np.asarray(offsets)
    if offs.shape != (n, 2):
        raise ParameterError("offsets", f"must have shape ({n}, 2); got {offs.shape}")
    out = np.empty((n, 2), np.int64)
    for k in range(n):
        out[k] = check_offsets((h, w), ws._bg_shapes[k % 2], offs[k, 0], offs[k, 1])
    return out


def run_pair_device(subs, backgrounds, offsets, lows, highs, auto, workspace, auto_params=None, subtract=True,
                    gate=None, gates=None):
    """Queue background subtraction + Canny of ``n`` images (a pair: n = 2) on the device.

    Like :func:`edges_pair` but leaves every result on the device (``workspace.d_edges``,
    ``d_points``, ``d_npts``, ``d_used``) and does not synchronise; ``backgrounds`` may be
    ``"resident"`` to reuse what :meth:`CudaCannyWorkspace.set_backgrounds` uploaded;
    ``subtract=False`` skips the subtraction but keeps resident backgrounds. ``gate``:
    ``(tau9, band)`` of the foreground gate on the unsubtracted images and the backgrounds
    (as ``background.check_gate`` returns them); ``gates``: ``(n, 4)`` annulus gates (as
    ``roi.annulus_gate_pair``). Returns ``n``.
    """
    subs = check_subimages(subs)
    n, h, w = subs.shape
    ws = _workspace(workspace, h, w, n)
    if not (isinstance(backgrounds, str) and backgrounds == "resident"):
        ws.set_backgrounds(backgrounds)
    use_bg = ws.bg is not None and subtract
    if gate is not None and ws.bg is None:
        raise ParameterError("gate", "the foreground gate needs the backgrounds")
    offs = _validated_offsets(ws, offsets, n, h, w) if (use_bg or gate is not None) else np.zeros((n, 2), np.int64)
    lo_a, hi_a = check_threshold_pairs(lows, highs, n, bool(auto))
    ws.upload(subs, offs, lo_a, hi_a, bool(auto), auto_params, gates)
    ws.launch(n, use_bg, bool(auto), gate, gates is not None)
    return n


def edges_pair(subs, backgrounds, offsets, lows, highs, auto, workspace, auto_params=None):
    """Background subtraction + Canny of a stereo pair on the GPU, in one launch per kernel.

    Parameters and returns as :func:`throwcli.stages.canny.edges_pair` (``workspace`` a
    :class:`CudaCannyWorkspace` for n_images >= 2): ``edges (2, h, w)``, ``points
    (2, N, 2)`` with ``points[k, :n_points[k]]`` in raster order, ``n_points (2,)``; the
    thresholds used are in ``workspace.h_used``. All are host arrays.
    """
    subs = check_subimages(subs, 2)
    run_pair_device(subs, backgrounds, offsets, lows, highs, auto, workspace, auto_params)
    ws = workspace
    npts, _, edges = ws.fetch_frame(2)
    edges = edges.copy()
    npts = npts[:2].copy()
    points = np.zeros((2, max(int(npts.max()), 1), 2), np.int32)
    for k in range(2):
        points[k, : int(npts[k])] = ws.fetch_points(k, int(npts[k]))
    return edges, points, npts


def edges_batch(subs, backgrounds, offsets, lows, highs, auto, workspace=None, auto_params=None):
    """Canny of ``B`` stereo frames at once (throughput mode): every kernel covers all
    ``2B`` images in one launch.

    Parameters
    ----------
    subs : (B, 2, h, w) uint8
    backgrounds : pair of (H, W) uint8, None, or "resident"
    offsets : (B, 2, 2) int
    lows, highs : (B, 2) float (ignored when ``auto``)
    auto : bool
    workspace : CudaCannyWorkspace for at least 2B images, optional

    Returns
    -------
    edges : (B, 2, h, w) uint8
    points : list of B pairs of (n, 2) int32 arrays in raster order
    n_points : (B, 2) int64
    used : (B, 2, 2) float64 thresholds (low, high)
    """
    subs = np.asarray(subs)
    if subs.ndim != 4 or subs.shape[1] != 2 or subs.dtype != np.uint8:
        raise ParameterError("subs", f"must be a (B, 2, h, w) uint8 array; got {subs.shape} {subs.dtype}")
    B, _, h, w = subs.shape
    n = 2 * B
    ws = _workspace(workspace, h, w, n)
    run_pair_device(
        np.ascontiguousarray(subs.reshape(n, h, w)), backgrounds, np.asarray(offsets).reshape(n, 2),
        np.asarray(lows, np.float64).reshape(n), np.asarray(highs, np.float64).reshape(n), auto, ws, auto_params,
    )
    npts, used, edges = ws.fetch_frame(n)
    edges = edges.reshape(B, 2, h, w).copy()
    points = [tuple(ws.fetch_points(2 * b + c, int(npts[2 * b + c])) for c in range(2)) for b in range(B)]
    return edges, points, npts[:n].reshape(B, 2).copy(), used[:n].reshape(B, 2, 2).copy()
