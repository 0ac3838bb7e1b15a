"""Canny's fused pass (thesis 3.4 + 3.5), private to :mod:`throwcli.stages.canny`.

The work runs in row bands: a band recomputes the two blurred rows and one gradient row
above and below it (its halo) instead of reading another band's results, so bands never
share writable memory and the output does not depend on the number of bands or threads.
Per band: subtract -> blur into a band buffer, then Sobel + magnitude + NMS streaming
through three-row ring buffers; per image: thresholds (auto), hysteresis, output, and the
pipeline's optional edge gates, all inside one parallel region. With automatic thresholds
the bands keep the image's |G|^2 and NMS sectors and build the histogram; NMS and
hysteresis follow per image once the thresholds are known, on the predicted annulus' box
alone when the annulus gate follows (the same points: :mod:`throwcli.stages._canny_hysteresis`).
"""

from __future__ import annotations


from numba import njit, prange

from throwcli.stages._canny_hysteresis import edges_in_box, emit_points, grow_edges
from throwcli.stages._canny_kernels import (
    blur_band,
    hist_row,
    nms_row,
    nms_sectors,
    sobel_row,
    sobel_sector_row,
)
from throwcli.stages._canny_thresholds import auto_from_hist, sq_threshold
from throwcli.stages.background import gate_points, subtract_row
from throwcli.stages.jit import twin
from throwcli.stages.roi import annulus_box, annulus_filter


@njit(cache=True, nogil=True)
def band(src, bg, xo, yo, use_bg, r0, r1, subbuf, soffb, blurbuf, boff,
         gxr, gyr, magr, tops, auto, lo2, hi2, mapp, queue, qbase, magp, sectors, rowtop,
         hist, hrow):
    """Fused thesis 3.4 + 3.5.1-3.5.3 for image rows [r0, r1) of one image.

    Background subtraction and blur fill a band buffer (with a 2-row halo). Fixed
    thresholds: Sobel, |G|^2 and NMS stream through 3-row rings, writing map rows and
    queueing strong pixels at ``queue[qbase:]``. Auto: the thresholds are known only after
    the whole histogram, so Sobel writes the band's rows of the image's NMS sectors
    (``sectors``), padded |G|^2 (``magp``) and row maxima (``rowtop``), and adds them
    to the band's |G| histogram; NMS runs afterwards on the pixels above the low threshold
    alone (:func:`finish_image`). Touches only its own rows of shared arrays. Returns the
    strong count (0 in auto mode).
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
        for r in range(r0, r1):
            ru = max(r - 1, 0) - b0 + boff
            rd = min(r + 1, h - 1) - b0 + boff
            rowtop[r] = sobel_sector_row(blurbuf[ru], blurbuf[r - b0 + boff], blurbuf[rd],
                                         sectors[r], magp[r + 1])
            hist_row(magp[r + 1], hrow, hist)
        return 0
    W = w + 2
    qn = qbase
    for r in range(r0 - 1, r1 + 1):
        slot = (r + 3) % 3
        if r >= 0 and r < h:
            ru = max(r - 1, 0) - b0 + boff
            rd = min(r + 1, h - 1) - b0 + boff
            tops[slot] = sobel_row(blurbuf[ru], blurbuf[r - b0 + boff], blurbuf[rd],
                                   gxr[slot], gyr[slot], magr[slot])
        else:
            magr[slot, :] = 0
            tops[slot] = 0
        rn = r - 1
        if rn >= r0:
            sp = (rn + 2) % 3
            sa = (rn + 3) % 3
            sn = (rn + 4) % 3
            if tops[sa] <= lo2:
                mapp[rn + 1, 1 : w + 1] = 0  # nothing above low: no NMS needed
            else:
                qn = nms_row(magr[sp], magr[sa], magr[sn], gxr[sa], gyr[sa],
                             lo2, hi2, mapp[rn + 1], queue, qn, (rn + 1) * W + 1)
    return qn - qbase


@njit(cache=True, nogil=True)
def finish_image(k, nb, h, w, auto, auto_params, lows, highs, mapp, queue, strong, magp,
                 sectors, rowtop, hist, histsum, tmp, cnt, edges, points, used, ann_on, gates):
    """Per image: thresholds (auto), strong queue in raster order, hysteresis, output.

    In auto mode with an annulus gate (``ann_on`` and ``gates[k]``) NMS and hysteresis
    run on the annulus' box (:func:`~throwcli.stages.roi.annulus_box`,
    :func:`~throwcli.stages._canny_hysteresis.edges_in_box`): the points the annulus then
    keeps are exactly the whole image's.
    """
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
        r0, r1, c0, c1 = annulus_box(gates[k], h, w)
        if ann_on and r0 >= 0:
            n = edges_in_box(magp[k], sectors[k], rowtop[k], lo2, hi2, r0, r1, c0, c1,
                             mapp[k], queue[k], tmp[k])
            return emit_points(queue[k], n, W, edges[k], points[k], tmp[k], cnt[k])
        qn = nms_sectors(magp[k], sectors[k], rowtop[k], lo2, hi2, 0, h, 0, w, mapp[k],
                        queue[k], 0)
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
              gxr, gyr, magr, tops, mapp, queue, magp, sectors, rowtop, hist, hrow, strong):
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
                     r0 * w, magp[k], sectors[k], rowtop[k], hist[t], hrow[t])


@njit(cache=True, nogil=True)
def post_gates(k, gate_on, gsubs, gbgl, gbgr, goffs, tau9, gband, gmasks, ann_on, gates,
               edges, points, n):
    """The edge gates of image ``k`` after its Canny: the points and edges of the
    background-change boundary (:func:`~throwcli.stages.background.gate_points`) followed
    by the predicted annulus (:func:`~throwcli.stages.roi.annulus_filter`), the order the
    pipeline defines. Each gate keeps a point on a test of that point alone and keeps the
    raster order, so the annulus runs first: the same points and edges, and the costly
    gate sees only the few points near the prediction instead of the whole frame's."""
    if ann_on and gates[k, 3] > 0.0:
        n = annulus_filter(points[k], n, edges[k], gates[k, 0], gates[k, 1], gates[k, 2],
                           gates[k, 3])
    if gate_on:
        bg = gbgl if k % 2 == 0 else gbgr
        n = gate_points(gsubs[k], bg, goffs[k, 0], goffs[k, 1], tau9, points[k], n,
                        gmasks[k], edges[k], gband)
    return n


def _run(n_img, nb, subs, bgl, bgr, offsets, use_bg, auto, auto_params, lows, highs,
        subbuf, blurbuf, gxr, gyr, magr, tops, mapp, queue, magp, sectors, rowtop, hist, hrow,
        histsum, strong, tmp, cnt, edges, points, n_points, used,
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
                      blurbuf, gxr, gyr, magr, tops, mapp, queue, magp, sectors, rowtop, hist, hrow,
                      strong)
            n = finish_image(k, 1, h, w, auto, auto_params, lows, highs, mapp, queue,
                             strong, magp, sectors, rowtop, hist, histsum, tmp, cnt, edges,
                             points, used, ann_on, gates)
            n_points[k] = post_gates(k, gate_on, subs, gbgl, gbgr, goffs, tau9, gband, gmasks,
                                     ann_on, gates, edges, points, n)
    else:
        for t in prange(n_img * nb):
            band_task(t, nb, subs, bgl, bgr, offsets, use_bg, auto, lows, highs, subbuf,
                      blurbuf, gxr, gyr, magr, tops, mapp, queue, magp, sectors, rowtop, hist, hrow,
                      strong)
        for k in prange(n_img):
            n = finish_image(k, nb, h, w, auto, auto_params, lows, highs, mapp, queue,
                             strong, magp, sectors, rowtop, hist, histsum, tmp, cnt, edges,
                             points, used, ann_on, gates)
            n_points[k] = post_gates(k, gate_on, subs, gbgl, gbgr, goffs, tau9, gband, gmasks,
                                     ann_on, gates, edges, points, n)


#: the pass in one parallel region (images, or (image, band) tasks, over Numba's threads)
run = twin(_run, "run", True, nogil=True)
#: the same pass on the calling thread alone: no region to start, nothing to wait for
run_serial = twin(_run, "run_serial", False, nogil=True)
