"""Canny's fused pass (thesis 3.4 + 3.5), private to :mod:`throwcli.stages.canny`.

The work runs in row bands: a band recomputes the two blurred rows and one gradient row
above and below it (its halo) instead of reading another band's results, so bands never
share writable memory and the output does not depend on the number of bands or threads.
Per band: subtract -> blur into a band buffer, then Sobel + magnitude + NMS streaming
through three-row ring buffers; per image: thresholds (auto), hysteresis, output, and the
pipeline's optional edge gates, all inside one parallel region.
"""

from __future__ import annotations


from numba import njit, prange

from throwcli.stages._canny_hysteresis import emit_points, grow_edges
from throwcli.stages._canny_kernels import (
    blur_band,
    classify_row,
    hist_row,
    nms_row,
    nms_row_mag,
    sobel_row,
)
from throwcli.stages._canny_thresholds import auto_from_hist, sq_threshold
from throwcli.stages.background import gate_points, subtract_row
from throwcli.stages.jit import twin
from throwcli.stages.roi import annulus_filter


@njit(cache=True, nogil=True)
def band(src, bg, xo, yo, use_bg, r0, r1, subbuf, soffb, blurbuf, boff,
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
            subtract_row(src[r], bg[yo + r, xo : xo + w], subbuf[soffb + r - s0])
        blur_band(subbuf, s0 - soffb, h, b0, b1, blurbuf, boff)
    else:
        blur_band(src, 0, h, b0, b1, blurbuf, boff)
    if auto:
        hist[:] = 0
    W = w + 2
    qn = qbase
    for r in range(r0 - 1, r1 + 1):
        slot = (r + 3) % 3
        if r >= 0 and r < h:
            ru = max(r - 1, 0) - b0 + boff
            rd = min(r + 1, h - 1) - b0 + boff
            tops[slot] = sobel_row(blurbuf[ru], blurbuf[r - b0 + boff], blurbuf[rd],
                                   gxr[slot], gyr[slot], magr[slot])
            if auto and r >= r0 and r < r1:
                hist_row(magr[slot], hrow, hist)
        else:
            magr[slot, :] = 0
            tops[slot] = 0
        rn = r - 1
        if rn >= r0:
            sp = (rn + 2) % 3
            sa = (rn + 3) % 3
            sn = (rn + 4) % 3
            if auto:
                nms_row_mag(magr[sp], magr[sa], magr[sn], gxr[sa], gyr[sa], mapp[rn + 1],
                            nmsmag[rn])
            elif tops[sa] <= lo2:
                mapp[rn + 1, 1 : w + 1] = 0  # nothing above low: no NMS needed
            else:
                qn = nms_row(magr[sp], magr[sa], magr[sn], gxr[sa], gyr[sa],
                             lo2, hi2, mapp[rn + 1], queue, qn, (rn + 1) * W + 1)
    return qn - qbase


@njit(cache=True, nogil=True)
def finish_image(k, nb, h, w, auto, auto_params, lows, highs, mapp, queue, strong, nmsmag,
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
        lo, hi = auto_from_hist(hs, auto_params[0], auto_params[1],
                                auto_params[2], auto_params[3], auto_params[4])
        used[k, 0] = lo
        used[k, 1] = hi
        lo2 = sq_threshold(lo)
        hi2 = sq_threshold(hi)
        qn = 0
        for r in range(h):
            qn = classify_row(nmsmag[k, r], lo2, hi2, mapp[k, r + 1], queue[k], qn,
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
    n = grow_edges(mapp[k], queue[k], qn)
    return emit_points(queue[k], n, W, edges[k], points[k], tmp[k], cnt[k])


@njit(cache=True, nogil=True)
def band_task(t, nb, subs, bgl, bgr, offsets, use_bg, auto, lows, highs, subbuf, blurbuf,
              gxr, gyr, magr, tops, mapp, queue, nmsmag, hist, hrow, strong):
    k = t // nb
    b = t % nb
    h, w = subs.shape[1], subs.shape[2]
    r0 = (b * h) // nb
    r1 = ((b + 1) * h) // nb
    bg = bgl if k % 2 == 0 else bgr  # images alternate left, right (pairs of stereo frames)
    lo2 = sq_threshold(lows[k])
    hi2 = sq_threshold(highs[k])
    strong[t] = band(subs[k], bg, offsets[k, 0], offsets[k, 1], use_bg, r0, r1,
                     subbuf[k], r0 + 6 * b, blurbuf[k], r0 + 4 * b,
                     gxr[t], gyr[t], magr[t], tops[t], auto, lo2, hi2, mapp[k], queue[k],
                     r0 * w, nmsmag[k], hist[t], hrow[t])


@njit(cache=True, nogil=True)
def post_gates(k, gate_on, gsubs, gbgl, gbgr, goffs, tau9, gband, gmasks, ann_on, gates,
               edges, points, n):
    """The edge gates of image ``k`` after its Canny, in the order the pipeline applies
    them: the background-change boundary (:func:`~throwcli.stages.background.gate_points`),
    then the predicted annulus (:func:`~throwcli.stages.roi.annulus_filter`)."""
    if gate_on:
        bg = gbgl if k % 2 == 0 else gbgr
        n = gate_points(gsubs[k], bg, goffs[k, 0], goffs[k, 1], tau9, points[k], n,
                        gmasks[k], edges[k], gband)
    if ann_on and gates[k, 3] > 0.0:
        n = annulus_filter(points[k], n, edges[k], gates[k, 0], gates[k, 1], gates[k, 2],
                           gates[k, 3])
    return n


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
            band_task(k, 1, subs, bgl, bgr, offsets, use_bg, auto, lows, highs, subbuf,
                      blurbuf, gxr, gyr, magr, tops, mapp, queue, nmsmag, hist, hrow, strong)
            n = finish_image(k, 1, h, w, auto, auto_params, lows, highs, mapp, queue,
                             strong, nmsmag, hist, histsum, tmp, cnt, edges, points, used)
            n_points[k] = post_gates(k, gate_on, subs, gbgl, gbgr, goffs, tau9, gband, gmasks,
                                     ann_on, gates, edges, points, n)
    else:
        for t in prange(n_img * nb):
            band_task(t, nb, subs, bgl, bgr, offsets, use_bg, auto, lows, highs, subbuf,
                      blurbuf, gxr, gyr, magr, tops, mapp, queue, nmsmag, hist, hrow, strong)
        for k in prange(n_img):
            n = finish_image(k, nb, h, w, auto, auto_params, lows, highs, mapp, queue,
                             strong, nmsmag, hist, histsum, tmp, cnt, edges, points, used)
            n_points[k] = post_gates(k, gate_on, subs, gbgl, gbgr, goffs, tau9, gband, gmasks,
                                     ann_on, gates, edges, points, n)


#: the pass in one parallel region (images, or (image, band) tasks, over Numba's threads)
run = twin(_run, "run", True, nogil=True)
#: the same pass on the calling thread alone: no region to start, nothing to wait for
run_serial = twin(_run, "run_serial", False, nogil=True)
