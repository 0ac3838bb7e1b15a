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
NMS streaming through three-row ring buffers (automatic thresholds: Sobel, |G|^2, the NMS
sector and the histogram per band, then NMS per image once the thresholds are known, only
in the annulus gate's box when one follows, with the same surviving points). Edge points are emitted in raster order by a
two-pass counting sort of the queue (col, then row), which is O(n) in the edge count.

Layout (as scikit-image's ``hough_transform.py`` over ``_hough_transform.pyx``): this
module validates and calls private kernel modules that see only arrays and scalars:
``_canny_kernels`` (3.5.1-3.5.3 row and whole-image kernels), ``_canny_hysteresis``
(3.5.4 and the raster-ordered output), ``_canny_thresholds`` (L2 thresholds, automatic
rule) and ``_canny_fused`` (the banded parallel pass). The validation functions here
(:func:`check_image`, :func:`check_thresholds`, :func:`check_auto_params`,
:func:`check_subimages`, :func:`check_threshold_pairs`, :func:`check_workspace`) are
shared with the CUDA twin :mod:`throwcli.stages.canny_cuda`.

Automatic thresholds (no profile needed) come from the frame's integer-|G| histogram:
``high = max(AUTO_HIGH_FLOOR, AUTO_HIGH_FACTOR * P(AUTO_PERCENTILE) of |G| > 0,
AUTO_NOISE_FACTOR * median |G|)``, ``low = AUTO_LOW_RATIO * high``. The percentile term
follows the ball's contrast (it changes ~3x over a flight); the median term (the noise level)
keeps high above the noise when the ball is small; the floor handles constant frames.
See docs/canny.md for the measured agreement with OpenCV and timings.
"""

from __future__ import annotations

import functools

import math
from dataclasses import dataclass

import numba
import numpy as np

from throwcli import config
from throwcli.errors import ParameterError
from throwcli.stages import _canny_fused, _canny_hysteresis, _canny_kernels, _canny_thresholds
from throwcli.stages._canny_kernels import EDGE, TG22_Q15, WEAK
from throwcli.stages._canny_thresholds import N_BINS, sq_threshold
from throwcli.stages.background import check_background_pair, check_gate, check_offsets
from throwcli.stages.roi import check_gates

__all__ = [
    "EDGE", "N_BINS", "TG22_Q15", "WEAK", "CannyResult", "CannyWorkspace",
    "auto_params_or_default", "auto_thresholds", "canny", "check_auto_params", "check_image",
    "check_subimages", "check_threshold_pairs", "check_thresholds", "check_workspace",
    "check_workspace_size", "default_auto_params", "edges_pair", "gaussian3", "hysteresis",
    "nonmax_suppress", "sobel", "sq_threshold",
]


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


#: Pixels (all images of one call) from which the fused pass runs in a parallel region.
#: ``python scripts/bench_load.py --stages`` on 2 shared cores (load average 7-11), 2
#: threads, median per stereo pair: 300x300 serial 1.5 ms, parallel 22 ms (53 ms beside 2
#: busy processes, serial 1.5 ms); 150x150 serial 0.44, parallel 15 ms; 600x600 serial 38 ms,
#: parallel 29 ms. A region pays only for images well above the bundled 300x300.
PARALLEL_MIN_PIXELS = 500_000


class CannyWorkspace:
    """Buffers for background subtraction + Canny of up to ``n_images`` images of one size.

    Create once per flight and pass to every :func:`canny` / :func:`edges_pair` call: the
    per-frame path then allocates nothing. Arrays returned by those calls are views into
    this workspace, valid until its next use.
    """

    def __init__(self, height: int, width: int, n_images: int = 2, max_bands: int | None = None):
        h, w, n = check_workspace_size(height, width, n_images)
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
        # auto mode: the whole image's NMS sectors, padded |G|^2 (border stays 0), row maxima
        self.magp = np.zeros((n, h + 2, w + 2), np.int32)
        self.sectors = np.zeros((n, h, w), np.uint8)
        self.rowtop = np.zeros((n, h), np.int64)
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
    #: force the parallel (True) or serial (False) pass; None: :meth:`use_parallel` decides
    parallel: bool | None = None

    def use_parallel(self, n_img: int) -> bool:
        """Whether the pass over ``n_img`` images runs in a parallel region: with more than
        one thread in use and at least :data:`PARALLEL_MIN_PIXELS` pixels in all (below it
        the region's start and join cost more than the threads save, and a descheduled
        worker on a busy machine stalls the whole region)."""
        if self.parallel is not None:
            return bool(self.parallel)
        if self.force_bands is not None:  # bands exist in the parallel pass only
            return True
        return numba.get_num_threads() > 1 and n_img * self.height * self.width >= PARALLEL_MIN_PIXELS

    def bands_for(self, n_img: int) -> int:
        """Row bands per image: enough tasks to occupy the threads Numba is using now."""
        if self.force_bands is not None:
            return max(1, min(self.max_bands, int(self.force_bands)))
        threads = numba.get_num_threads()
        return max(1, min(self.max_bands, threads // max(1, n_img)))



# ----------------------------------------------------------------------------------------
# validation (shared with throwcli.stages.canny_cuda)
# ----------------------------------------------------------------------------------------
def check_image(image, name: str = "image") -> np.ndarray:
    """Validate one 8-bit grey image for Canny: C-contiguous (h, w) uint8, h, w >= 3.

    Raises
    ------
    ParameterError
        ``name`` is not 2-D uint8 or smaller than 3x3.
    """
    a = np.asarray(image)
    if a.ndim != 2 or a.dtype != np.uint8:
        raise ParameterError(name, f"must be a 2-D uint8 array; got {a.ndim}-D {a.dtype}")
    if a.shape[0] < 3 or a.shape[1] < 3:
        raise ParameterError(name, f"must be at least 3x3 pixels; got {a.shape[1]}x{a.shape[0]}")
    return np.ascontiguousarray(a)


def check_thresholds(low, high) -> tuple[float, float]:
    """Validate one pair of hysteresis thresholds; swapped when ``low > high`` (as cv2.Canny).

    Raises
    ------
    ParameterError
        ``low`` or ``high`` is not finite.
    """
    lo, hi = float(low), float(high)
    if not (math.isfinite(lo) and math.isfinite(hi)):
        raise ParameterError("low" if not math.isfinite(lo) else "high",
                             f"must be finite; got low={low!r} high={high!r}")
    if lo > hi:  # as cv2.Canny
        lo, hi = hi, lo
    return lo, hi


def check_threshold_pairs(lows, highs, n: int, auto: bool) -> tuple[np.ndarray, np.ndarray]:
    """Validate per-image thresholds ``lows, highs`` (n,) as :func:`check_thresholds`.

    With ``auto`` the thresholds are not used and only their number is checked (the
    per-frame path skips the per-image checks).

    Returns
    -------
    (lows, highs) : two C-contiguous (n,) float64 arrays
    """
    lows = np.asarray(lows, np.float64).reshape(-1)
    highs = np.asarray(highs, np.float64).reshape(-1)
    if lows.shape != (n,) or highs.shape != (n,):
        raise ParameterError("lows", f"and highs must have {n} entries (one per image)")
    if auto:
        return lows, highs
    lh = np.array([check_thresholds(lows[k], highs[k]) for k in range(n)]).reshape(n, 2)
    return np.ascontiguousarray(lh[:, 0]), np.ascontiguousarray(lh[:, 1])


def check_auto_params(percentile, factor, ratio, floor, noise_factor) -> np.ndarray:
    """The automatic-threshold parameters as the (5,) float64 array the kernels take.

    Raises
    ------
    ParameterError
        ``auto_params``: not finite, percentile outside (0, 100], or a negative term.
    """
    p = np.array([percentile, factor, ratio, floor, noise_factor], dtype=np.float64)
    if not np.all(np.isfinite(p)) or not (0.0 < p[0] <= 100.0) or np.any(p[1:] < 0):
        raise ParameterError("auto_params", f"are invalid: {p.tolist()} (need 0 < percentile "
                             "<= 100, the other terms finite and >= 0)")
    return p


@functools.lru_cache(maxsize=64)
def _auto_params_for(key: tuple[float, ...]) -> np.ndarray:
    return check_auto_params(*key)


def _auto_params_cached(values) -> np.ndarray:
    """:func:`check_auto_params` memoised on the values (the per-frame path validates a
    tuple once per flight, not every frame); the array is shared: callers must not modify it
    (it stays writable so that the kernels see one array type)."""
    return _auto_params_for(tuple(float(v) for v in values))


def default_auto_params() -> np.ndarray:
    """The automatic-threshold parameters from ``config`` (``AUTO_*``) as a (5,) array."""
    return check_auto_params(config.AUTO_PERCENTILE, config.AUTO_HIGH_FACTOR,
                             config.AUTO_LOW_RATIO, config.AUTO_HIGH_FLOOR,
                             config.AUTO_NOISE_FACTOR)


def auto_params_or_default(auto_params) -> np.ndarray:
    """``auto_params`` (a sequence of 5 floats) validated, or the defaults when None."""
    return default_auto_params() if auto_params is None else check_auto_params(*auto_params)


def check_subimages(subs, n: int | None = None) -> np.ndarray:
    """Validate a stack of subimages: C-contiguous (n, h, w) uint8 with h, w >= 3.

    Parameters
    ----------
    subs : array
    n : int, optional
        Required number of images (2 for a stereo pair); any when None.

    Raises
    ------
    ParameterError
        ``subs`` has the wrong shape or dtype.
    """
    subs = np.asarray(subs)
    if subs.ndim != 3 or subs.dtype != np.uint8 or (n is not None and subs.shape[0] != n):
        want = f"({n}, h, w)" if n is not None else "(n, h, w)"
        raise ParameterError("subs", f"must be a {want} uint8 array; got {subs.shape} {subs.dtype}")
    if subs.shape[1] < 3 or subs.shape[2] < 3:
        raise ParameterError("subs", f"images must be at least 3x3 pixels; got {subs.shape[2]}x{subs.shape[1]}")
    return np.ascontiguousarray(subs)


def check_workspace_size(height, width, n_images) -> tuple[int, int, int]:
    """Validate a Canny workspace's size (CPU and CUDA): ``(h, w, n)`` as ints."""
    h, w, n = int(height), int(width), int(n_images)
    if h < 3 or w < 3:
        raise ParameterError("workspace", f"needs images of at least 3x3 pixels; got {w}x{h}")
    if n < 1:
        raise ParameterError("n_images", f"must be at least 1; got {n}")
    return h, w, n


def check_workspace(ws, cls, h: int, w: int, n: int):
    """``ws`` if it is a ``cls`` for ``n`` images of ``h x w``; a new one when None.

    Raises
    ------
    TypeError
        ``ws`` is not a ``cls``.
    ParameterError
        ``workspace`` is for another size or fewer images.
    """
    if ws is None:
        return cls(h, w, n)
    if not isinstance(ws, cls):
        raise TypeError(f"workspace must be a {cls.__name__}")
    if (ws.height, ws.width) != (h, w) or ws.n_images < n:
        raise ParameterError(
            "workspace",
            f"is for {ws.n_images} image(s) of {ws.width}x{ws.height}; got {n} of {w}x{h}",
        )
    return ws


def _call_run(ws, n, subs, bgl, bgr, offsets, use_bg, auto, lows, highs, params, post=None):
    """One call of the fused pass over images ``0..n-1`` of ``subs`` (parallel or serial:
    :meth:`CannyWorkspace.use_parallel`; the same output either way)."""
    par = ws.use_parallel(n)
    nb = ws.bands_for(n) if par else 1
    if post is None:
        post = (False, ws._dummy_bg, ws._dummy_bg, ws._zero_offsets, 0, 0, ws._dummy_masks,
                False, ws._no_gates)
    (_canny_fused.run if par else _canny_fused.run_serial)(n, nb, subs, bgl, bgr, offsets, use_bg, auto, params, lows, highs,
                     ws.subbuf, ws.blurbuf, ws.gxr, ws.gyr, ws.magr, ws.tops, ws.mapp,
                     ws.queue, ws.magp, ws.sectors, ws.rowtop, ws.hist, ws.hrow, ws.histsum,
                     ws.strong, ws.tmp,
                     ws.cnt, ws.edges, ws.points, ws.n_points, ws.used, *post)


# ----------------------------------------------------------------------------------------
# public API
# ----------------------------------------------------------------------------------------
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

    Raises
    ------
    ParameterError
        A bad image, thresholds, workspace or automatic-threshold parameters.
    """
    img = check_image(image)
    h, w = img.shape
    given = workspace is not None
    ws = check_workspace(workspace, CannyWorkspace, h, w, 1)
    lo, hi = check_thresholds(config.CANNY_LOW if low is None else low,
                              config.CANNY_HIGH if high is None else high)
    params = auto_params_or_default(auto_params)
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
    gate : ForegroundGate, optional
        :class:`~throwcli.stages.background.ForegroundGate` (or the same 5-tuple
        ``(backgrounds, offsets, tau, band, masks)``): afterwards keep only the edges on
        the boundary of the changed region, exactly as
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
    ParameterError
        Bad shapes or dtypes, or offsets that put a subimage outside its background.
    """
    subs = check_subimages(subs, 2)
    h, w = subs.shape[1], subs.shape[2]
    ws = check_workspace(workspace, CannyWorkspace, h, w, 2)
    offs = np.asarray(offsets)
    if offs.shape != (2, 2):
        raise ParameterError("offsets", f"must have shape (2, 2); got {offs.shape}")
    if backgrounds is None:
        use_bg = False
        bgl = bgr = ws._dummy_bg
        offs_i = ws._zero_offsets
    else:
        bgl, bgr = check_background_pair(backgrounds)
        offs_i = np.empty((2, 2), np.int64)
        for k, b in enumerate((bgl, bgr)):
            offs_i[k] = check_offsets((h, w), b.shape, offs[k, 0], offs[k, 1])
        use_bg = True
    lo_a, hi_a = check_threshold_pairs(lows, highs, 2, bool(auto))
    params = _auto_params_cached(
        (config.AUTO_PERCENTILE, config.AUTO_HIGH_FACTOR, config.AUTO_LOW_RATIO,
         config.AUTO_HIGH_FLOOR, config.AUTO_NOISE_FACTOR) if auto_params is None else auto_params)
    post = None
    if gate is not None or annulus is not None:
        post = _post_args(ws, h, w, gate, annulus)
    _call_run(ws, 2, subs, bgl, bgr, offs_i, use_bg, bool(auto), lo_a, hi_a, params, post)
    return ws.edges[:2], ws.points[:2], ws.n_points[:2]


def edges_frames(subs, backgrounds, offsets, lows, highs, auto, workspace, auto_params=None,
                 gate=None, annulus=None):
    """:func:`edges_pair` for many stereo frames of one flight in one kernel call (the
    throughput mode): images ``2 s`` and ``2 s + 1`` are frame ``s``'s left and right.

    Parameters
    ----------
    subs : (2 n, h, w) uint8
    backgrounds : pair of (H, W) uint8 or None
        The flight's (left, right) backgrounds, subtracted from the even and odd images.
    offsets : (2 n, 2) int
        Each subimage's offset in its full frame.
    lows, highs : (2 n,) float
    auto : bool
    workspace : CannyWorkspace
        For (h, w) with ``n_images >= 2 n``.
    auto_params
        As :func:`edges_pair`.
    gate : ((left, right) backgrounds, tau, band, masks (2 n, h, w) uint8), optional
        The foreground gate (at ``offsets``), as :func:`edges_pair`'s for every frame.
    annulus : (2 n, 4) float64, optional
        Per image as :func:`edges_pair`'s (a row with ``r_out <= 0`` keeps every point).

    Returns
    -------
    edges : (2 n, h, w) uint8 view, points : (2 n, h*w, 2) int32 view, n_points : (2 n,) int64 view
        Image ``k``'s are exactly :func:`edges_pair`'s for its frame.

    Raises
    ------
    ParameterError
        Bad shapes or dtypes, an odd number of images, or offsets that put a subimage
        outside its background.
    """
    subs = check_subimages(subs)
    m, h, w = subs.shape
    if m % 2:
        raise ParameterError("subs", f"must hold stereo pairs (an even number of images); got {m}")
    ws = check_workspace(workspace, CannyWorkspace, h, w, m)
    offs = np.ascontiguousarray(offsets, dtype=np.int64)
    if offs.shape != (m, 2):
        raise ParameterError("offsets", f"must have shape ({m}, 2); got {offs.shape}")
    lo_a, hi_a = check_threshold_pairs(lows, highs, m, bool(auto))
    params = _auto_params_cached(
        (config.AUTO_PERCENTILE, config.AUTO_HIGH_FACTOR, config.AUTO_LOW_RATIO,
         config.AUTO_HIGH_FLOOR, config.AUTO_NOISE_FACTOR) if auto_params is None else auto_params)
    if backgrounds is None:
        use_bg, bgl, bgr, offs_bg = False, ws._dummy_bg, ws._dummy_bg, ws._zero_offsets
    else:
        bgl, bgr = check_background_pair(backgrounds)
        for k in range(m):
            check_offsets((h, w), (bgl, bgr)[k % 2].shape, offs[k, 0], offs[k, 1])
        use_bg, offs_bg = True, offs
    if gate is not None:
        gbgs, tau, band, masks = gate
        gl, gr = check_background_pair(gbgs)
        for k in range(m):
            check_offsets((h, w), (gl, gr)[k % 2].shape, offs[k, 0], offs[k, 1])
        if not (isinstance(masks, np.ndarray) and masks.dtype == np.uint8 and masks.ndim == 3
                and masks.shape[0] >= m and masks.shape[1:] == (h, w) and masks.flags.c_contiguous):
            raise ParameterError("gate", f"masks must be a C-contiguous ({m}, {h}, {w}) uint8 array")
        gate_args = (True, gl, gr, offs, int(round(9 * tau)), int(band), masks)
    else:
        gate_args = (False, ws._dummy_bg, ws._dummy_bg, ws._zero_offsets, 0, 0, ws._dummy_masks)
    ann_args = (True, check_gates(annulus, m)) if annulus is not None else (False, ws._no_gates)
    _call_run(ws, m, subs, bgl, bgr, offs_bg, use_bg, bool(auto), lo_a, hi_a, params, gate_args + ann_args)
    return ws.edges[:m], ws.points[:m], ws.n_points[:m]


def _post_args(ws, h, w, gate, annulus):
    """Validated kernel arguments of the optional edge gates of :func:`edges_pair`."""
    if gate is not None:
        gate_args = (True, *check_gate(gate, h, w))
    else:
        gate_args = (False, ws._dummy_bg, ws._dummy_bg, ws._zero_offsets, 0, 0, ws._dummy_masks)
    if annulus is not None:
        ann_args = (True, check_gates(annulus, 2))
    else:
        ann_args = (False, ws._no_gates)
    return gate_args + ann_args


# ---- sub-steps (thin wrappers over the same kernels, for tests and benchmarks) ----------
def gaussian3(img, out=None) -> np.ndarray:
    """3x3 Gaussian (thesis 3.5.1), reflect-101 border.

    Parameters
    ----------
    img : (h, w) uint8, h, w >= 3
    out : (h, w) uint8, optional
        C-contiguous destination.

    Returns
    -------
    (h, w) uint8
        Equal to ``cv2.GaussianBlur(img, (3, 3), 0)``.
    """
    img = check_image(img, "img")
    if out is None:
        out = np.empty_like(img)
    elif out.shape != img.shape or out.dtype != np.uint8 or not out.flags.c_contiguous:
        raise ParameterError("out", f"must be a C-contiguous uint8 array of shape {img.shape}")
    _canny_kernels.gaussian_image(img, out)
    return out


def sobel(img) -> tuple[np.ndarray, np.ndarray]:
    """Sobel gradients (thesis 3.5.2), replicated border.

    Parameters
    ----------
    img : (h, w) uint8, h, w >= 3

    Returns
    -------
    gx, gy : (h, w) int32
        ``gy`` is the lower row minus the upper row (image rows grow downwards).
    """
    img = check_image(img, "img")
    h, w = img.shape
    gx = np.empty((h, w), np.int32)
    gy = np.empty((h, w), np.int32)
    _canny_kernels.sobel_image(img, gx, gy, np.zeros((h + 2, w + 2), np.int32))
    return gx, gy


def _check_gradients(gx, gy):
    gx = np.ascontiguousarray(gx, dtype=np.int32)
    gy = np.ascontiguousarray(gy, dtype=np.int32)
    if gx.ndim != 2 or gx.shape != gy.shape or min(gx.shape) < 3:
        raise ParameterError("gx", "and gy must be 2-D arrays of the same shape, at least 3x3")
    if np.abs(gx).max() > 1020 or np.abs(gy).max() > 1020:
        raise ParameterError("gx", "and gy exceed the Sobel range of an 8-bit image (|g| <= 1020)")
    return gx, gy


def nonmax_suppress(gx, gy, low, high) -> tuple[np.ndarray, int]:
    """NMS + threshold classification (thesis 3.5.3).

    Parameters
    ----------
    gx, gy : (h, w) int
        Sobel gradients as :func:`sobel` returns them.
    low, high : float
        Hysteresis thresholds on |G|.

    Returns
    -------
    nms_map : (h, w) uint8
        0 none, 1 weak (local maximum with low < |G| <= high), 2 strong (|G| > high).
    n_strong : int
        The number of strong pixels.
    """
    gx, gy = _check_gradients(gx, gy)
    lo, hi = check_thresholds(low, high)
    h, w = gx.shape
    magp = np.zeros((h + 2, w + 2), np.int32)
    _canny_kernels.magnitude_image(gx, gy, magp)
    mapp = np.zeros((h + 2, w + 2), np.uint8)
    queue = np.empty(h * w, np.int32)
    n = _canny_kernels.nms_image(gx, gy, magp, sq_threshold(lo), sq_threshold(hi), mapp, queue)
    return mapp[1:-1, 1:-1].copy(), int(n)


def hysteresis(nms_map, return_points=False):
    """Hysteresis (thesis 3.5.4) on a map from :func:`nonmax_suppress`.

    Parameters
    ----------
    nms_map : (h, w) uint8
        Values 0, 1 (weak), 2 (strong).
    return_points : bool
        Also return the edge points.

    Returns
    -------
    edges : (h, w) uint8
        255 on edge pixels, 0 elsewhere.
    points : (n, 2) int32, only with ``return_points``
        ``[x, y]`` of the edge pixels in raster order.
    """
    m = np.asarray(nms_map)
    if m.ndim != 2 or min(m.shape) < 1 or m.dtype != np.uint8 or m.max(initial=0) > 2:
        raise ParameterError("nms_map", "must be a 2-D uint8 map with values 0, 1, 2")
    h, w = m.shape
    mapp = np.zeros((h + 2, w + 2), np.uint8)
    mapp[1:-1, 1:-1] = m
    queue = np.empty(h * w, np.int32)
    ns = _canny_kernels.strong_from_map(mapp, queue)
    n = _canny_hysteresis.grow_edges(mapp, queue, ns)
    edges = np.empty((h, w), np.uint8)
    points = np.empty((n, 2), np.int32)
    _canny_hysteresis.emit_points(queue, n, w + 2, edges, points, np.empty(n, np.int32),
                                  np.zeros(max(h, w) + 1, np.int64))
    return (edges, points) if return_points else edges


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
    d = default_auto_params()
    params = check_auto_params(
        d[0] if percentile is None else percentile, d[1] if factor is None else factor,
        d[2] if ratio is None else ratio, d[3] if floor is None else floor,
        d[4] if noise_factor is None else noise_factor,
    )
    a = np.asarray(magnitude_or_image)
    hist = np.zeros(N_BINS, np.int64)
    if a.dtype == np.uint8 and a.ndim == 2:
        img = check_image(a, "magnitude_or_image")
        h, w = img.shape
        blur = np.empty_like(img)
        _canny_kernels.gaussian_image(img, blur)
        magp = np.zeros((h + 2, w + 2), np.int32)
        _canny_kernels.sobel_image(blur, np.empty((h, w), np.int32), np.empty((h, w), np.int32), magp)
        _canny_kernels.hist_image(magp, np.empty(w, np.int32), np.zeros((4, N_BINS), np.int64), hist)
    else:
        v = np.ascontiguousarray(a, dtype=np.float64).reshape(-1)
        if not np.all(np.isfinite(v)) or (v.size and v.min() < 0):
            raise ParameterError("magnitude_or_image", "magnitudes must be finite and non-negative")
        _canny_thresholds.hist_values(v, hist)
    lo, hi = _canny_thresholds.auto_from_hist(hist, params[0], params[1], params[2], params[3], params[4])
    return float(lo), float(hi)
