"""k-nearest-neighbour matching on the GPU (thesis 3.9.1, 3.9.2).

Mirrors :func:`throwcli.stages.knn.knn_match` (same signature, shift convention,
out-of-range rule, NaN handling, ordering and :class:`~throwcli.stages.knn.Matches`):

``k_knn``
    one block per reference trajectory (thesis eq. 3.9.6). The block first copies the
    observed sequence and its trajectory's elements (positions, or deltas for eq. 3.9.11)
    from global to shared memory, each thread loading every ``blockDim``-th element
    (thesis 3.9.1: the loads need as many threads as the longer of the two, eqs.
    3.9.9/3.9.10; a strided loop removes that constraint). Each thread then scores the
    shifts ``-(n-1) + tid, + blockDim, ...`` exactly (eq. 3.9.5, the same summation order
    as the CPU, products not fused), keeping its best (smallest distance, then smallest
    shift). The block minimum is found with an integer ``atomic.min`` on the distance's
    IEEE-754 bits: for non-negative doubles the bit pattern is an integer encoding that
    orders like the values and loses nothing (the thesis's fixed-point conversion made
    lossless), then a second ``atomic.min`` over the threads holding that distance picks
    the smallest shift.

The top k over trajectories (distance, then trajectory position) is picked on the host
from the per-trajectory bests; the CPU's exact prunings are not needed on the GPU, every
admissible shift is scored. The database is uploaded once and kept on the device.
"""

from __future__ import annotations

import math
import weakref

import numpy as np
from numba import cuda
from numba import float64 as nb_float64

from throwcli import config
from throwcli.errors import UsageError
from throwcli.io.database import ReferenceDB
from throwcli.stages import knn as _cpu
from throwcli.stages.cuda_common import TPB, add_rn, f64_bits, mul_rn
from throwcli.stages.knn import MODES, Matches

_INF_BITS = int(np.array([np.inf]).view(np.int64)[0])
_BIG = np.int64(2**62)
#: Shared memory of one block for the kernel's staged sequences (bytes).
_SHARED_LIMIT = 48 * 1024


@cuda.jit(device=True)
def _shift_range_d(s, m, lr, cnt, max_out):
    """Twin of ``knn._shift_range``: compared range [i0, i1) and count (0: inadmissible)."""
    i0 = -s if s < 0 else 0
    i1 = lr - s if lr - s < m else m
    if i1 <= i0:
        return i0, i1, 0
    n_cmp = cnt[i1] - cnt[i0]
    if cnt[m] - n_cmp > max_out:
        return i0, i1, 0
    return i0, i1, n_cmp


@cuda.jit(device=True)
def _dist(dx, dy, dz):
    return math.sqrt(add_rn(add_rn(mul_rn(dx, dx), mul_rn(dy, dy)), mul_rn(dz, dz)))


@cuda.jit(device=True)
def _score_shared(sm, valid, cnt, s, m, lr, max_out):
    """Mean distance of shift ``s`` (eq. 3.9.5) from the shared copies: observed at
    ``sm[0:3m]``, reference at ``sm[3m:]``. Returns (distance or inf, n compared)."""
    i0, i1, n_cmp = _shift_range_d(s, m, lr, cnt, max_out)
    if n_cmp == 0:
        return math.inf, 0
    acc = 0.0
    r0 = 3 * m
    for i in range(i0, i1):
        if valid[i]:
            j = r0 + 3 * (i + s)
            acc += _dist(sm[3 * i] - sm[j], sm[3 * i + 1] - sm[j + 1], sm[3 * i + 2] - sm[j + 2])
    return acc / n_cmp, n_cmp


@cuda.jit(device=True)
def _score_global(q, valid, cnt, elems, t, s, m, lr, max_out):
    """As :func:`_score_shared`, reading global memory (sequences too long for shared)."""
    i0, i1, n_cmp = _shift_range_d(s, m, lr, cnt, max_out)
    if n_cmp == 0:
        return math.inf, 0
    acc = 0.0
    for i in range(i0, i1):
        if valid[i]:
            j = i + s
            acc += _dist(q[3 * i] - elems[t, j, 0], q[3 * i + 1] - elems[t, j, 1], q[3 * i + 2] - elems[t, j, 2])
    return acc / n_cmp, n_cmp


@cuda.jit
def k_knn(q, valid, cnt, elems, lens, active, m, max_out, use_shared, best_d, best_s, best_n):
    """Thesis 3.9.1: block ``t`` finds trajectory t's best shift (see module docstring).

    ``q`` (3m,) observed elements (NaN rows zeroed), ``elems`` (T, L, 3) reference
    elements, ``lens`` (T,) element counts; writes best_d/best_s/best_n[t].
    """
    t = cuda.blockIdx.x
    tid = cuda.threadIdx.x
    nt = cuda.blockDim.x
    lr = lens[t]
    sm = cuda.shared.array(0, dtype=nb_float64)
    mins = cuda.shared.array(2, dtype=np.int64)
    if use_shared:
        for i in range(tid, 3 * m, nt):
            sm[i] = q[i]
        for i in range(tid, 3 * lr, nt):
            j = i // 3
            sm[3 * m + i] = elems[t, j, i - 3 * j]
    if tid == 0:
        mins[0] = _INF_BITS
        mins[1] = _BIG
    cuda.syncthreads()
    bd = math.inf
    bs = _BIG
    bn = 0
    if active[t] != 0:
        s = -(m - 1) + tid
        while s < lr:
            if use_shared:
                d, n_cmp = _score_shared(sm, valid, cnt, s, m, lr, max_out)
            else:
                d, n_cmp = _score_global(q, valid, cnt, elems, t, s, m, lr, max_out)
            if d < bd:
                bd = d
                bs = s
                bn = n_cmp
            s += nt
    if bd < math.inf:
        cuda.atomic.min(mins, 0, f64_bits(bd))
    cuda.syncthreads()
    if bd < math.inf and f64_bits(bd) == mins[0]:
        cuda.atomic.min(mins, 1, bs)
    cuda.syncthreads()
    if mins[0] == _INF_BITS:
        if tid == 0:
            best_d[t] = math.inf
            best_s[t] = 0
            best_n[t] = 0
    elif bd < math.inf and f64_bits(bd) == mins[0] and bs == mins[1]:
        best_d[t] = bd
        best_s[t] = bs
        best_n[t] = bn


class _DeviceDB:
    """One database's reference elements resident on the device (per mode)."""

    def __init__(self, db: ReferenceDB):
        self.ref = weakref.ref(db)
        self.modes = {}

    def get(self, db, deltas: bool):
        if deltas not in self.modes:
            pos = db.positions
            if deltas:
                el = np.ascontiguousarray(pos[:, 1:] - pos[:, :-1]) if pos.shape[1] > 1 else np.zeros((pos.shape[0], 1, 3))
                lens = np.maximum(db.lengths - 1, 0)
            else:
                el = pos
                lens = db.lengths
            el = np.where(np.isfinite(el), el, 0.0)
            self.modes[deltas] = (cuda.to_device(np.ascontiguousarray(el)), cuda.to_device(lens.astype(np.int64)),
                                  int(lens.max(initial=0)))
        return self.modes[deltas]


_CACHE: dict[int, _DeviceDB] = {}


def _device_db(db: ReferenceDB) -> _DeviceDB:
    entry = _CACHE.get(id(db))
    if entry is None or entry.ref() is not db:
        entry = _DeviceDB(db)
        _CACHE[id(db)] = entry
        weakref.finalize(db, _CACHE.pop, id(db), None)
    return entry


def _threads(n_shifts: int) -> int:
    return max(32, min(TPB, ((n_shifts + 31) // 32) * 32))


def per_trajectory(q_clean, valid, cnt, db, deltas, max_out, active):
    """Best (distance, shift, n_compared) of every trajectory, computed on the device."""
    m = q_clean.shape[0]
    d_el, d_len, lmax = _device_db(db).get(db, deltas)
    T = db.n_trajectories
    nt = _threads(lmax + m)
    shared_bytes = 8 * 3 * (m + lmax)
    use_shared = shared_bytes <= _SHARED_LIMIT
    stream = cuda.stream()
    d_q = cuda.to_device(np.ascontiguousarray(q_clean).reshape(-1), stream=stream)
    d_v = cuda.to_device(valid.astype(np.uint8), stream=stream)
    d_c = cuda.to_device(cnt.astype(np.int64), stream=stream)
    d_a = cuda.to_device(active.astype(np.uint8), stream=stream)
    d_bd = cuda.device_array(T, np.float64, stream=stream)
    d_bs = cuda.device_array(T, np.int64, stream=stream)
    d_bn = cuda.device_array(T, np.int64, stream=stream)
    k_knn[T, nt, stream, shared_bytes if use_shared else 0](d_q, d_v, d_c, d_el, d_len, d_a, m, max_out, use_shared,
                                                            d_bd, d_bs, d_bn)
    out = (d_bd.copy_to_host(stream=stream), d_bs.copy_to_host(stream=stream), d_bn.copy_to_host(stream=stream))
    stream.synchronize()
    return out


def knn_match(observed, db: ReferenceDB, k: int = config.KNN_K, mode: str = "positions",
              out_of_range_pct: float = config.KNN_OUT_OF_RANGE_PCT, exclude=None) -> Matches:
    """Find the k reference trajectories closest to an observed flight, on the GPU.

    Parameters, errors and result as :func:`throwcli.stages.knn.knn_match` (the same
    trajectories and shifts; distances equal to rounding).
    """
    if mode not in MODES:
        raise UsageError(f"--mode must be one of {', '.join(MODES)}; got '{mode}'")
    if not (0.0 <= float(out_of_range_pct) <= 100.0):
        raise UsageError(f"--out-of-range must be between 0 and 100; got {out_of_range_pct}")
    k = int(k)
    n_traj = db.n_trajectories
    active = np.ones(n_traj, np.uint8)
    if exclude is not None:
        ex = np.asarray(exclude)
        excluded = np.flatnonzero(ex) if ex.dtype == bool else np.unique(ex.astype(np.int64).ravel())
        if len(excluded) and (excluded.min() < 0 or excluded.max() >= n_traj):
            raise ValueError("exclude names a trajectory outside the database")
        active[excluded] = 0
    n_active = int(active.sum())
    if k < 1:
        raise UsageError(f"--k must be at least 1; got {k}")
    if k > n_active:
        raise UsageError(f"--k {k} is larger than the number of reference trajectories ({n_active})")
    obs = np.asarray(observed, dtype=np.float64)
    if obs.ndim != 2 or obs.shape[1] != 3:
        raise ValueError(f"observed must have shape (n, 3); got {obs.shape}")
    deltas = mode == "deltas"
    q = np.ascontiguousarray(obs[1:] - obs[:-1] if deltas else obs)
    valid, cnt, q_clean, _ = _cpu._prepare(q)
    n_valid = int(cnt[-1])
    if n_valid < 1:
        raise ValueError(f"nothing to compare: no finite observed {'position' if mode == 'positions' else 'delta'}")
    max_out = int(np.floor(float(out_of_range_pct) / 100.0 * n_valid + 1e-9))
    best_d, best_s, best_n = per_trajectory(q_clean, valid, cnt, db, deltas, max_out, active)
    order = np.lexsort((np.arange(n_traj), best_d))
    sel = np.array([t for t in order if np.isfinite(best_d[t])][:k], dtype=np.int64)
    return Matches(
        traj=sel.copy(),
        shift=best_s[sel].copy(),
        distance=best_d[sel].copy(),
        n_compared=best_n[sel].copy(),
        ids=[db.ids[i] for i in sel],
        mode=mode,
    )
