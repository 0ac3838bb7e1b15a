"""Canny edge detector on the GPU (thesis 3.5), fused with background subtraction (3.4).

The same operations, borders and integer arithmetic as :mod:`throwcli.stages.canny`, so
the edge map and the raster-ordered point list are bit-identical to the CPU's:

``k_blur`` (3.5.1)
    one thread per pixel in ``TILE x TILE`` blocks; the block stages its tile plus a
    one-pixel halo in shared memory, subtracting the background on the way in, with the
    CPU's reflect-101 border rule for the halo. ``(s + 8) >> 4`` rounding.
``k_sobel`` (3.5.2)
    the blurred tile plus halo in shared memory, replicated border (``cv2.Canny``'s);
    ``Gx``, ``Gy`` and the exact integer ``|G|^2`` into a zero-bordered array. In
    automatic-threshold mode it also builds the per-image ``|G|`` histogram with integer
    atomics (counts are order-independent, so the histogram is deterministic).
``k_auto`` (automatic thresholds)
    one thread per image evaluates the CPU's histogram rule on the device, so no host
    round trip is needed between the passes.
``k_nms`` (3.5.3, with the first hysteresis queue of footnote 4)
    the ``|G|^2`` tile plus halo in shared memory, OpenCV's four sectors decided in Q15
    integers; strong pixels are appended to the image's queue through an atomic counter.
``k_hysteresis`` (3.5.4)
    the thesis's iterative queue kernels, run as levels inside one block per image: each
    level's threads take the queued pixels, promote weak 8-neighbours with an atomic
    compare-and-swap (so each pixel is queued once and the loop ends) and append them with
    an atomic counter; a ``syncthreads`` separates levels instead of a kernel relaunch and
    a host read of the counter per level.
``k_emit``
    compaction in raster order: per-row counts, a block prefix sum, and each thread
    writing its rows' points, so the list does not depend on the (racy) queue order.

Both images of a stereo pair (or ``2B`` images of a batch) run in each launch, on the
grid's z axis (or one block each). Host to device copies go through page-locked buffers on
the workspace's stream; only the small counters come back unless asked.
"""

from __future__ import annotations

import math

import numpy as np
from numba import cuda

from throwcli import config
from throwcli.errors import ParameterError
from throwcli.stages.background import check_background_pair, check_offsets, is_device_array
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
from throwcli.stages.cuda_common import TILE, blocks1, grid2, pinned

_TP = TILE + 2
_EMIT_TPB = 256
_HYST_TPB = 256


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


@cuda.jit
def k_blur(src, bgl, bgr, offs, use_bg, out, hist, counters):
    """Thesis 3.4 + 3.5.1: tiled 3x3 Gaussian of the background-subtracted image ``z``.

    Block (0, 0, z) also clears image z's histogram and queue counters for this frame
    (kernels on one stream run in order, so the later kernels see the cleared values).
    """
    z = cuda.blockIdx.z
    h = src.shape[1]
    w = src.shape[2]
    tx = cuda.threadIdx.x
    ty = cuda.threadIdx.y
    tid = ty * TILE + tx
    tile = cuda.shared.array((_TP, _TP), dtype=np.int32)
    x0 = cuda.blockIdx.x * TILE - 1
    y0 = cuda.blockIdx.y * TILE - 1
    if cuda.blockIdx.x == 0 and cuda.blockIdx.y == 0:
        for i in range(tid, hist.shape[1], TILE * TILE):
            hist[z, i] = 0
        if tid < counters.shape[1]:
            counters[z, tid] = 0
    xo = offs[z, 0]
    yo = offs[z, 1]
    for idx in range(tid, _TP * _TP, TILE * TILE):
        ly = idx // _TP
        lx = idx - ly * _TP
        r = _reflect101(y0 + ly, h)
        c = _reflect101(x0 + lx, w)
        if use_bg:
            if z % 2 == 0:
                v = sub_px(src, z, r, c, bgl, xo, yo)
            else:
                v = sub_px(src, z, r, c, bgr, xo, yo)
        else:
            v = np.int32(src[z, r, c])
        tile[ly, lx] = v
    cuda.syncthreads()
    x = x0 + 1 + tx
    y = y0 + 1 + ty
    if x < w and y < h:
        s = (
            tile[ty, tx] + 2 * tile[ty, tx + 1] + tile[ty, tx + 2]
            + 2 * (tile[ty + 1, tx] + 2 * tile[ty + 1, tx + 1] + tile[ty + 1, tx + 2])
            + tile[ty + 2, tx] + 2 * tile[ty + 2, tx + 1] + tile[ty + 2, tx + 2]
        )
        out[z, y, x] = np.uint8((s + 8) >> 4)


@cuda.jit
def k_sobel(blur, gx, gy, magp, auto, hist):
    """Thesis 3.5.2: tiled Sobel (replicated border), exact integer |G|^2 into ``magp``
    (zero border of one pixel), and in auto mode the integer-|G| histogram."""
    z = cuda.blockIdx.z
    h = blur.shape[1]
    w = blur.shape[2]
    tx = cuda.threadIdx.x
    ty = cuda.threadIdx.y
    tid = ty * TILE + tx
    tile = cuda.shared.array((_TP, _TP), dtype=np.int32)
    x0 = cuda.blockIdx.x * TILE - 1
    y0 = cuda.blockIdx.y * TILE - 1
    for idx in range(tid, _TP * _TP, TILE * TILE):
        ly = idx // _TP
        lx = idx - ly * _TP
        r = min(max(y0 + ly, 0), h - 1)
        c = min(max(x0 + lx, 0), w - 1)
        tile[ly, lx] = np.int32(blur[z, r, c])
    cuda.syncthreads()
    x = x0 + 1 + tx
    y = y0 + 1 + ty
    if x < w and y < h:
        # halo columns/rows already hold the replicated neighbours
        gxv = (
            (tile[ty, tx + 2] - tile[ty, tx])
            + 2 * (tile[ty + 1, tx + 2] - tile[ty + 1, tx])
            + (tile[ty + 2, tx + 2] - tile[ty + 2, tx])
        )
        gyv = (
            (tile[ty + 2, tx] + 2 * tile[ty + 2, tx + 1] + tile[ty + 2, tx + 2])
            - (tile[ty, tx] + 2 * tile[ty, tx + 1] + tile[ty, tx + 2])
        )
        gx[z, y, x] = gxv
        gy[z, y, x] = gyv
        m = gxv * gxv + gyv * gyv
        magp[z, y + 1, x + 1] = m
        if auto:
            b = 0
            if m > 0:
                b = np.int64(math.sqrt(np.float64(m)))
            cuda.atomic.add(hist, (z, b), 1)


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


@cuda.jit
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


@cuda.jit
def k_nms(gx, gy, magp, thr2, auto, mapp, queue, counters, nmsmag):
    """Thesis 3.5.3 on a tile of |G|^2 (halo from the zero-bordered array: outside counts
    as 0). Fixed thresholds: writes 0 / weak / strong into the padded map and appends
    strong pixels to the image's queue (footnote 4); auto: keeps the local maxima's |G|^2."""
    z = cuda.blockIdx.z
    h = gx.shape[1]
    w = gx.shape[2]
    W = w + 2
    tx = cuda.threadIdx.x
    ty = cuda.threadIdx.y
    tid = ty * TILE + tx
    tile = cuda.shared.array((_TP, _TP), dtype=np.int32)
    px0 = cuda.blockIdx.x * TILE
    py0 = cuda.blockIdx.y * TILE
    for idx in range(tid, _TP * _TP, TILE * TILE):
        ly = idx // _TP
        lx = idx - ly * _TP
        tile[ly, lx] = magp[z, min(py0 + ly, h + 1), min(px0 + lx, w + 1)]
    cuda.syncthreads()
    x = px0 + tx
    y = py0 + ty
    if x < w and y < h:
        m = tile[ty + 1, tx + 1]
        keep = _nms_keep_d(
            tile[ty, tx], tile[ty, tx + 1], tile[ty, tx + 2],
            tile[ty + 1, tx], m, tile[ty + 1, tx + 2],
            tile[ty + 2, tx], tile[ty + 2, tx + 1], tile[ty + 2, tx + 2],
            gx[z, y, x], gy[z, y, x],
        )
        if auto:
            nmsmag[z, y, x] = m if keep else 0
        else:
            v = 0
            if keep and m > thr2[z, 0]:
                v = 2 if m > thr2[z, 1] else 1
            mapp[z, y + 1, x + 1] = v
            if v == EDGE:
                slot = cuda.atomic.add(counters, (z, 0), 1)
                queue[z, slot] = (y + 1) * W + (x + 1)


@cuda.jit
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


@cuda.jit
def k_hysteresis(mapp, queue, counters):
    """Thesis 3.5.4: breadth-first growth from the strong queue, one block per image.

    Level ``[head, tail)`` of the queue is processed by all threads; a weak neighbour is
    promoted by compare-and-swap (exactly one thread wins it) and appended at the shared
    tail. Afterwards ``queue[z, :counters[z, 1]]`` holds every edge pixel once.
    """
    z = cuda.blockIdx.x
    tid = cuda.threadIdx.x
    nt = cuda.blockDim.x
    W = mapp.shape[2]
    ht = cuda.shared.array(2, dtype=np.int32)
    if tid == 0:
        ht[0] = 0
        ht[1] = counters[z, 0]
    cuda.syncthreads()
    while True:
        head = ht[0]
        tail = ht[1]
        cuda.syncthreads()  # everyone has read the level before it grows
        if head >= tail:
            break
        for i in range(head + tid, tail, nt):
            p = queue[z, i]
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
                            slot = cuda.atomic.add(ht, 1, 1)
                            queue[z, slot] = qr * W + qc
        cuda.syncthreads()
        if tid == 0:
            ht[0] = tail
        cuda.syncthreads()
    if tid == 0:
        counters[z, 1] = ht[1]


@cuda.jit
def k_emit(mapp, edges, points, npts):
    """Edge map (0/255) and points ``[x, y]`` in raster order, one block per image.

    Thread t owns a contiguous run of rows: it counts their edge pixels, a Hillis-Steele
    scan in shared memory turns the counts into offsets, then it writes its rows in order.
    """
    z = cuda.blockIdx.x
    tid = cuda.threadIdx.x
    nt = cuda.blockDim.x
    h = edges.shape[1]
    w = edges.shape[2]
    scan = cuda.shared.array(_EMIT_TPB, dtype=np.int32)
    rp = (h + nt - 1) // nt
    r0 = min(h, tid * rp)
    r1 = min(h, r0 + rp)
    mine = 0
    for r in range(r0, r1):
        for c in range(w):
            if mapp[z, r + 1, c + 1] == EDGE:
                mine += 1
    scan[tid] = mine
    cuda.syncthreads()
    off = 1
    while off < nt:
        v = 0
        if tid >= off:
            v = scan[tid - off]
        cuda.syncthreads()
        scan[tid] += v
        cuda.syncthreads()
        off *= 2
    k = scan[tid] - mine
    for r in range(r0, r1):
        for c in range(w):
            if mapp[z, r + 1, c + 1] == EDGE:
                points[z, k, 0] = c
                points[z, k, 1] = r
                k += 1
                edges[z, r, c] = 255
            else:
                edges[z, r, c] = 0
    if tid == nt - 1:
        npts[z] = scan[tid]


# ----------------------------------------------------------------------------------------
# workspace and host wrappers
# ----------------------------------------------------------------------------------------
class CudaCannyWorkspace:
    """Device buffers, page-locked host buffers and a stream for ``n_images`` images.

    Create once per flight (``n_images = 2`` for a stereo pair, ``2B`` for batches of B
    frames). The padded maps are allocated zeroed and only their interior is written, so
    their one-pixel zero border holds for the life of the workspace.
    """

    def __init__(self, height: int, width: int, n_images: int = 2):
        h, w, n = check_workspace_size(height, width, n_images)
        self.height, self.width, self.n_images = h, w, n
        self.stream = cuda.stream()
        s = self.stream
        self.h_src = pinned((n, h, w), np.uint8)
        self.h_offs = pinned((n, 2), np.int64)
        self.h_thr2 = pinned((n, 2), np.int64)
        self.h_used = pinned((n, 2), np.float64)
        self.h_npts = pinned((n,), np.int64)
        self.h_params = pinned((5,), np.float64)
        self.d_src = cuda.device_array((n, h, w), np.uint8, stream=s)
        self.d_offs = cuda.to_device(np.zeros((n, 2), np.int64), stream=s)
        self.d_blur = cuda.device_array((n, h, w), np.uint8, stream=s)
        self.d_gx = cuda.device_array((n, h, w), np.int32, stream=s)
        self.d_gy = cuda.device_array((n, h, w), np.int32, stream=s)
        self.d_magp = cuda.to_device(np.zeros((n, h + 2, w + 2), np.int32), stream=s)
        self.d_mapp = cuda.to_device(np.zeros((n, h + 2, w + 2), np.int32), stream=s)
        self.d_nmsmag = cuda.device_array((n, h, w), np.int32, stream=s)
        self.d_queue = cuda.device_array((n, h * w), np.int32, stream=s)
        self.d_counters = cuda.to_device(np.zeros((n, 2), np.int32), stream=s)
        self.d_hist = cuda.to_device(np.zeros((n, N_BINS), np.int32), stream=s)
        self.d_thr2 = cuda.to_device(np.zeros((n, 2), np.int64), stream=s)
        self.d_used = cuda.to_device(np.zeros((n, 2), np.float64), stream=s)
        self.d_params = cuda.to_device(np.zeros(5, np.float64), stream=s)
        self.d_edges = cuda.device_array((n, h, w), np.uint8, stream=s)
        self.d_points = cuda.device_array((n, h * w, 2), np.int32, stream=s)
        self.d_npts = cuda.to_device(np.zeros(n, np.int64), stream=s)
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
    def launch(self, n: int, use_bg: bool, auto: bool, auto_params: np.ndarray) -> None:
        """Queue all Canny kernels for images ``0..n-1`` of ``d_src`` (inputs, offsets and
        thresholds already uploaded). Nothing is synchronised."""
        h, w, s = self.height, self.width, self.stream
        grid, block = grid2(h, w, n)
        if use_bg:
            bgl, bgr = self.bg
        else:
            bgl = bgr = self._dummy_bg
        k_blur[grid, block, s](self.d_src, bgl, bgr, self.d_offs, use_bg, self.d_blur, self.d_hist, self.d_counters)
        k_sobel[grid, block, s](self.d_blur, self.d_gx, self.d_gy, self.d_magp, auto, self.d_hist)
        if auto:
            self.h_params[:] = auto_params
            self.d_params.copy_to_device(self.h_params, stream=s)
            k_auto[blocks1(n, 32), 32, s](self.d_hist[:n], self.d_params, self.d_used, self.d_thr2)
        k_nms[grid, block, s](self.d_gx, self.d_gy, self.d_magp, self.d_thr2, auto, self.d_mapp,
                              self.d_queue, self.d_counters, self.d_nmsmag)
        if auto:
            k_classify[grid, block, s](self.d_nmsmag, self.d_thr2, self.d_mapp, self.d_queue, self.d_counters)
        k_hysteresis[n, _HYST_TPB, s](self.d_mapp, self.d_queue, self.d_counters)
        k_emit[n, _EMIT_TPB, s](self.d_mapp, self.d_edges, self.d_points, self.d_npts)

    def upload(self, subs, offsets, lows, highs, auto: bool) -> int:
        """Copy images (and offsets, fixed thresholds) through the pinned buffers; returns n."""
        n = subs.shape[0]
        s = self.stream
        self.h_src[:n] = subs
        self.d_src[:n].copy_to_device(self.h_src[:n], stream=s)
        self.h_offs[:n] = offsets
        self.d_offs.copy_to_device(self.h_offs, stream=s)
        if not auto:
            for k in range(n):
                self.h_thr2[k, 0] = sq_threshold(float(lows[k]))
                self.h_thr2[k, 1] = sq_threshold(float(highs[k]))
                self.h_used[k, 0] = lows[k]
                self.h_used[k, 1] = highs[k]
            self.d_thr2.copy_to_device(self.h_thr2, stream=s)
            self.d_used.copy_to_device(self.h_used, stream=s)
        return n

    def fetch_counts(self) -> tuple[np.ndarray, np.ndarray]:
        """Synchronise and return (n_points, used thresholds) host copies (pinned views)."""
        s = self.stream
        self.d_npts.copy_to_host(self.h_npts, stream=s)
        self.d_used.copy_to_host(self.h_used, stream=s)
        s.synchronize()
        return self.h_npts, self.h_used

    def fetch_points(self, k: int, n: int) -> np.ndarray:
        """Host copy of image k's first n points (synchronous)."""
        out = np.empty((n, 2), np.int32)
        if n:
            self.d_points[k, :n].copy_to_host(out, stream=self.stream)
        self.stream.synchronize()
        return out

    def replace_results(self, edges, points, npts) -> None:
        """Upload host-modified edges/points/counts (e.g. after a host-side gate)."""
        s = self.stream
        n = edges.shape[0]
        self.d_edges[:n].copy_to_device(np.ascontiguousarray(edges), stream=s)
        for k in range(n):
            m = int(npts[k])
            if m:
                self.d_points[k, :m].copy_to_device(np.ascontiguousarray(points[k, :m]), stream=s)
        self.h_npts[:n] = npts
        self.d_npts.copy_to_device(self.h_npts, stream=s)
        s.synchronize()

    def fetch_edges(self, n: int) -> np.ndarray:
        out = np.empty((n, self.height, self.width), np.uint8)
        self.d_edges[:n].copy_to_host(out, stream=self.stream)
        self.stream.synchronize()
        return out


def canny(image, low=None, high=None, *, auto=False, workspace=None, auto_params=None) -> CannyResult:
    """Canny edge detector (thesis 3.5) on one 8-bit grey image, on the GPU.

    Parameters and result as :func:`throwcli.stages.canny.canny` (bit-identical edges,
    points in raster order, the same thresholds); ``workspace`` is a
    :class:`CudaCannyWorkspace`. The returned arrays are host copies.
    """
    img = check_image(image)
    h, w = img.shape
    ws = check_workspace(workspace, CudaCannyWorkspace, h, w, 1)
    lo, hi = check_thresholds(config.CANNY_LOW if low is None else low, config.CANNY_HIGH if high is None else high)
    params = auto_params_or_default(auto_params)
    ws.upload(img[np.newaxis], np.zeros((1, 2), np.int64), [lo], [hi], bool(auto))
    ws.launch(1, False, bool(auto), params)
    npts, used = ws.fetch_counts()
    n = int(npts[0])
    lo_u, hi_u = float(used[0, 0]), float(used[0, 1])
    return CannyResult(ws.fetch_edges(1)[0], ws.fetch_points(0, n), lo_u, hi_u)


def _validated_offsets(ws, offsets, n, h, w) -> np.ndarray:
    offs = np.asarray(offsets)
    if offs.shape != (n, 2):
        raise ParameterError("offsets", f"must have shape ({n}, 2); got {offs.shape}")
    out = np.empty((n, 2), np.int64)
    for k in range(n):
        out[k] = check_offsets((h, w), ws._bg_shapes[k % 2], offs[k, 0], offs[k, 1])
    return out


def run_pair_device(subs, backgrounds, offsets, lows, highs, auto, workspace, auto_params=None, subtract=True):
    """Queue background subtraction + Canny of ``n`` images (a pair: n = 2) on the device.

    Like :func:`edges_pair` but leaves every result on the device (``workspace.d_edges``,
    ``d_points``, ``d_npts``, ``d_used``) and does not synchronise; ``backgrounds`` may be
    ``"resident"`` to reuse what :meth:`CudaCannyWorkspace.set_backgrounds` uploaded;
    ``subtract=False`` skips the subtraction but keeps resident backgrounds. Returns ``n``.
    """
    subs = check_subimages(subs)
    n, h, w = subs.shape
    ws = check_workspace(workspace, CudaCannyWorkspace, h, w, n)
    if not (isinstance(backgrounds, str) and backgrounds == "resident"):
        ws.set_backgrounds(backgrounds)
    use_bg = ws.bg is not None and subtract
    offs = _validated_offsets(ws, offsets, n, h, w) if use_bg else np.zeros((n, 2), np.int64)
    lo_a, hi_a = check_threshold_pairs(lows, highs, n, bool(auto))
    ws.upload(subs, offs, lo_a, hi_a, bool(auto))
    ws.launch(n, use_bg, bool(auto), auto_params_or_default(auto_params))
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
    npts, _ = ws.fetch_counts()
    nmax = int(npts[:2].max())
    points = np.zeros((2, max(nmax, 1), 2), np.int32)
    for k in range(2):
        points[k, : int(npts[k])] = ws.fetch_points(k, int(npts[k]))
    return ws.fetch_edges(2), points, npts[:2].copy()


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
    ws = check_workspace(workspace, CudaCannyWorkspace, h, w, n)
    run_pair_device(
        np.ascontiguousarray(subs.reshape(n, h, w)), backgrounds, np.asarray(offsets).reshape(n, 2),
        np.asarray(lows, np.float64).reshape(n), np.asarray(highs, np.float64).reshape(n), auto, ws, auto_params,
    )
    npts, used = ws.fetch_counts()
    edges = ws.fetch_edges(n).reshape(B, 2, h, w)
    points = [tuple(ws.fetch_points(2 * b + c, int(npts[2 * b + c])) for c in range(2)) for b in range(B)]
    return edges, points, npts[:n].reshape(B, 2).copy(), used[:n].reshape(B, 2, 2).copy()
