"""The CUDA backend against the CPU backend, in Numba's CUDA simulator or on a real GPU.

Why a subprocess: ``NUMBA_ENABLE_CUDASIM`` is read once, when ``numba.cuda`` is first
imported, and whether the simulator is wanted depends on whether a GPU is usable, which
is itself a ``numba.cuda`` question. Running the comparisons in a child interpreter lets
this module (1) probe ``numba.cuda.is_available()`` in a clean child without the
simulator, (2) start the real child with the simulator forced only when that probe says
no GPU, and (3) leave the pytest process itself untouched (no other test can have
imported ``numba.cuda`` first, and nothing here imports it in-process). All checks run in
one child (one numba import and compilation), each reported as its own test.

``THROWCLI_CUDA_TEST_MODE``: ``auto`` (default, as above), ``sim`` (always simulate) or
``gpu`` (require a real GPU; scripts/gpu_check.sh uses it). Inputs are small (the simulator
runs every CUDA thread as a Python thread), except where hardware sizes are affordable: the
default 1,024 RANSAC trials (one block of 1,024 threads) and the k-NN at the 48 KiB
shared-memory boundary.

In the simulator the child also records, by monkeypatching the simulator's classes
(:class:`_Recorder`), every kernel launch (argument types, threads, dynamic shared memory),
host<->device copy and synchronisation: ``frame_counts`` holds one stereo frame per
background mode to :data:`FRAME_LIMITS`, and ``launch_signatures`` checks every launch
against the kernel registry that ``tests/test_cuda_resources.py`` compiles for real GPUs.
``python tests/test_cuda_sim.py --counts`` (with ``NUMBA_ENABLE_CUDASIM=1``) prints the
per-frame sequence documented in docs/cuda.md.

Run the child by hand: ``NUMBA_ENABLE_CUDASIM=1 python tests/test_cuda_sim.py --run``.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import traceback
from pathlib import Path

import pytest

pytestmark = pytest.mark.cudasim

HERE = Path(__file__).resolve()
REPO = HERE.parents[1]
CHECKS = ("rng_and_geometry", "background", "canny", "canny_batch", "hough", "ransac", "ransac_statuses",
          "knn", "detector", "warm_up", "frame_counts", "ransac_1024_trials", "knn_shared_boundary",
          "hysteresis_chains", "canny_borders", "device_triangulation", "standalone_buffers", "launch_signatures")
#: Per stereo frame in each mode (RANSAC, the default detector): most synchronisations,
#: host<->device copies and kernel launches (issue 16's targets: <= 3 and <= 4 in the
#: default gate mode; the edge gates run on the device, so every mode needs one copy each
#: way and one sync; blur, Sobel and NMS are one fused launch; automatic thresholds add
#: k_auto and k_classify; the circles and the 3D point are finished on the device by
#: k_finish_pair). docs/cuda.md's per-stage table lists them.
FRAME_LIMITS = {"gate": (1, 2, 7), "subtract": (1, 2, 9), "subtract-gate": (1, 2, 9)}
#: The kernels the fused tile replaced: no frame may launch them.
_UNFUSED = ("k_blur", "k_sobel", "k_nms")
_MARK = "CUDA-CHECK-RESULTS "


def _env() -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    env.setdefault("NUMBA_NUM_THREADS", "2")
    return env


def _child_env() -> dict:
    env = _env()
    mode = env.get("THROWCLI_CUDA_TEST_MODE", "auto").strip().lower()
    forced = env.get("NUMBA_ENABLE_CUDASIM", "").strip() not in ("", "0")
    if mode == "sim" or (mode == "auto" and forced):
        env["NUMBA_ENABLE_CUDASIM"] = "1"
        return env
    env.pop("NUMBA_ENABLE_CUDASIM", None)
    if mode == "gpu":
        return env
    probe = subprocess.run(
        [sys.executable, "-c", "from numba import cuda; print(int(bool(cuda.is_available())))"],
        env=env, capture_output=True, text=True, timeout=120,
    )
    if probe.stdout.strip().endswith("1"):
        return env
    env["NUMBA_ENABLE_CUDASIM"] = "1"
    return env


#: Checks run in a child of their own: each is seconds alone but minutes after the others in
#: one simulator process (state the simulator accumulates), and the two children share the
#: machine's two cores with the rest of the suite.
_ALONE = ("ransac_1024_trials", "device_triangulation")
#: The check children, once started: (process, stdout file, stderr file) each.
_CHILDREN: list = []


def start_checks() -> None:
    """Start the check children (once). ``conftest.py`` calls this right after collection and
    runs this module's tests last, so the children (minutes in the simulator) run beside the
    other tests instead of after them; the fixture below waits for them."""
    if _CHILDREN:
        return
    import tempfile

    env = _child_env()
    for names in (list(_ALONE), [c for c in CHECKS if c not in _ALONE]):
        out, err = tempfile.TemporaryFile(mode="w+"), tempfile.TemporaryFile(mode="w+")
        proc = subprocess.Popen(
            [sys.executable, "-W", "ignore::RuntimeWarning", str(HERE), "--run", *names],
            env=env, stdout=out, stderr=err, text=True, cwd=str(REPO),
        )
        _CHILDREN.append((proc, out, err))


def stop_checks() -> None:
    """Kill children still running when the session ends early (``-x``, an interrupt)."""
    for proc, _, _ in _CHILDREN:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


@pytest.fixture(scope="module")
def results() -> dict:
    start_checks()
    merged: dict = {"checks": {}, "counts": {}}
    for proc, out, err in _CHILDREN:
        try:
            rc = proc.wait(timeout=900)
        except subprocess.TimeoutExpired:
            stop_checks()
            pytest.fail("a CUDA check process ran over 900 s")
        out.seek(0)
        err.seek(0)
        stdout, stderr = out.read(), err.read()
        part = next((json.loads(line[len(_MARK):]) for line in stdout.splitlines() if line.startswith(_MARK)), None)
        if part is None:
            pytest.fail(f"a CUDA check process failed (rc {rc}):\n{stdout[-3000:]}\n{stderr[-6000:]}")
        merged["sim"] = part["sim"]
        merged["checks"].update(part["checks"])
        merged["counts"].update(part["counts"])
    return merged


@pytest.mark.parametrize("name", CHECKS)
def test_cuda_equals_cpu(results, name):
    r = results["checks"][name]
    assert r["ok"], f"[{'simulator' if results['sim'] else 'GPU'}] {r['msg']}"


def test_mode_is_as_requested(results):
    mode = os.environ.get("THROWCLI_CUDA_TEST_MODE", "auto").strip().lower()
    if mode == "gpu":
        assert not results["sim"], "THROWCLI_CUDA_TEST_MODE=gpu but the checks ran in the simulator"
    if mode == "sim":
        assert results["sim"]
    assert set(results["checks"]) == set(CHECKS)


# =========================================================================================
# the child: everything below runs only with --run
# =========================================================================================
class _Recorder:
    """Counts what the host asks of the (simulated) device: kernel launches with their
    argument types and block sizes, host<->device copies and synchronisations (explicit
    ones, and the implicit ones of a copy without a stream, into pageable memory, or of a
    host array passed to a kernel). Installed by monkeypatching the simulator's classes."""

    def __init__(self):
        self.launches = []  # (kernel name, arg types, threads per block, dynamic smem bytes)
        self.all_launches = []  # every launch since install (reset() keeps them)
        self.copies = []  # ("h2d" | "d2h", bytes)
        self.syncs = 0
        self.events = []  # in order: kernel short names, "h2d <bytes>", "d2h <bytes>", "sync"
        self._pinned = []

    def reset(self):
        self.launches, self.copies, self.syncs, self.events = [], [], 0, []

    def snapshot(self) -> dict:
        names = [n for n, *_ in self.launches]
        return {"launches": len(names), "kernels": names, "copies": len(self.copies),
                "bytes": sum(b for _, b in self.copies), "syncs": self.syncs,
                "args": sum(len(t) for _, t, *_ in self.launches), "events": list(self.events)}

    def _is_pinned(self, a) -> bool:
        while a is not None:
            if any(a is p for p in self._pinned):
                return True
            a = getattr(a, "base", None)
        return False

    def install(self):
        import numba
        import numpy as np
        from numba import cuda
        from numba.cuda.simulator import api as sim_api
        from numba.cuda.simulator import kernel as sim_kernel
        from numba.cuda.simulator.cudadrv import devicearray as sim_da

        rec = self
        call0 = sim_kernel.FakeCUDAKernel.__call__

        def call(kself, *args):
            if not kself._device and sim_kernel._kernel_context is None:
                name = f"{kself.fn.__module__}.{kself.fn.__name__}"
                types = tuple(numba.typeof(a) for a in args)
                bd = kself.block_dim
                threads = int(np.prod(bd if isinstance(bd, tuple) else (bd,)))
                rec.launches.append((name, types, threads, int(kself.dynshared_size or 0)))
                rec.all_launches.append(rec.launches[-1])
                rec.events.append(name.rsplit(".", 2)[-2].replace("_cuda", "") + "." + kself.fn.__name__)
                for a in args:
                    if isinstance(a, np.ndarray) and a.ndim > 0:  # implicit copies both ways
                        rec.copies += [("h2d", a.nbytes), ("d2h", a.nbytes)]
                        rec.syncs += 1
            return call0(kself, *args)

        sim_kernel.FakeCUDAKernel.__call__ = call
        to_host0 = sim_da.FakeCUDAArray.copy_to_host
        to_dev0 = sim_da.FakeCUDAArray.copy_to_device

        def copy_to_host(aself, ary=None, stream=0):
            rec.copies.append(("d2h", aself.nbytes))
            rec.events.append(f"d2h {aself.nbytes} B")
            if not stream or ary is None or not rec._is_pinned(ary):
                rec.syncs += 1
                rec.events.append("sync (implicit)")
            return to_host0(aself, ary, stream)

        def copy_to_device(aself, ary, stream=0):
            if not isinstance(ary, sim_da.FakeCUDAArray):
                rec.copies.append(("h2d", aself.nbytes))
                rec.events.append(f"h2d {aself.nbytes} B")
                if not stream:
                    rec.syncs += 1
                    rec.events.append("sync (implicit)")
            return to_dev0(aself, ary, stream)

        sim_da.FakeCUDAArray.copy_to_host = copy_to_host
        sim_da.FakeCUDAArray.copy_to_device = copy_to_device
        to_device0 = cuda.to_device

        def to_device(ary, stream=0, copy=True, to=None):
            if to is None:
                rec.copies.append(("h2d", np.asarray(ary).nbytes))
                if not stream:
                    rec.syncs += 1
            return to_device0(ary, stream=stream, copy=copy, to=to)

        cuda.to_device = to_device
        pinned0 = cuda.pinned_array

        def pinned_array(*a, **k):
            arr = pinned0(*a, **k)
            rec._pinned.append(arr)
            return arr

        cuda.pinned_array = pinned_array

        def synchronize(sself=None):
            rec.syncs += 1
            rec.events.append("sync")

        sim_api.stream.synchronize = synchronize
        cuda.synchronize = synchronize
        return self


RECORDER = _Recorder()


def _cc_sim() -> bool:
    from numba import config as nbconfig

    return bool(nbconfig.ENABLE_CUDASIM)


def _run_checks(only=None) -> dict:  # noqa: C901 - one place for all comparisons
    import numpy as np
    from numba import cuda as _cuda_module

    if _cc_sim():
        RECORDER.install()

    from throwcli.errors import UsageError
    from throwcli.stages import cuda_common as _cc

    # kernels read these as module globals (the simulator swaps the global `cuda` per launch)
    globals()["cuda"] = _cuda_module
    globals()["cc"] = _cc

    rng = np.random.default_rng(7)

    def same_error(calls, param, what):
        """Both twins raise the shared validation's ParameterError naming ``param``."""
        from throwcli.errors import ParameterError

        for call in calls:
            try:
                call()
            except ParameterError as err:
                assert err.param == param, f"{what}: {err.param!r} named instead of {param!r}"
                continue
            raise AssertionError(f"{what}: no ParameterError")

    def eq(a, b, what):
        a = np.asarray(a)
        b = np.asarray(b)
        assert a.shape == b.shape and np.array_equal(a, b, equal_nan=True), f"{what}: CPU {a!r} != CUDA {b!r}"

    def disc_image(h, w, cx, cy, r, base=40, amp=150, noise=25, bg=None, off=(0, 0)):
        yy, xx = np.mgrid[:h, :w]
        img = base + amp * (((xx - cx) ** 2 + (yy - cy) ** 2) < r * r) + rng.integers(0, noise + 1, (h, w))
        if bg is not None:
            img = img + bg[off[1]: off[1] + h, off[0]: off[0] + w]
        return np.clip(img, 0, 255).astype(np.uint8)

    # ---------------------------------------------------------------------------------
    def rng_and_geometry():
        from throwcli.stages.circle_draw import count_circle_hits
        from throwcli.stages.ransac import circumcircle
        from throwcli.stages.rng import mix64, random_index, seed_to_u64, stream_key

        @cuda.jit
        def k_mix(zs, out):
            i = cuda.grid(1)
            if i < zs.shape[0]:
                out[i] = cc.mix64_d(zs[i])

        zs = np.array([0, 1, 12345, 2**63 + 5, 2**64 - 1, 0x9E3779B97F4A7C15], np.uint64)
        mixed = np.zeros(zs.shape[0], np.uint64)
        k_mix[1, 32](zs, mixed)
        eq(np.array([mix64(z) for z in zs], np.uint64), mixed, "mix64 (rng's body on the device)")

        @cuda.jit
        def k_idx(keys, n, out):
            i = cuda.grid(1)
            if i < out.shape[0]:
                out[i] = cc.random_index_d(keys[i % keys.shape[0]], i // keys.shape[0], n)

        keys = np.array([stream_key(seed_to_u64(s), np.uint64(st)) for s, st in ((0, 0), (12345, 1), (-7, 0))],
                        np.uint64)
        out = np.zeros(96, np.int64)
        k_idx[3, 32](keys, 1000, out)
        ref = np.array([random_index(keys[i % 3], i // 3, 1000) for i in range(96)])
        eq(ref, out, "random_index")

        @cuda.jit
        def k_hits(circ, method, mask, out, cir):
            i = cuda.grid(1)
            if i < circ.shape[0]:
                out[i] = cc.count_circle_hits_d(circ[i, 0], circ[i, 1], circ[i, 2], method, mask, 0)
                x, y, r, ok = cc.circumcircle_r_d(circ[i, 3], circ[i, 4], circ[i, 5], circ[i, 6], circ[i, 7], circ[i, 8])
                cir[i, 0] = x
                cir[i, 1] = y
                cir[i, 2] = r

        mask = (rng.random((1, 30, 30)) < 0.5).astype(np.uint8)
        circ = np.zeros((40, 9))
        circ[:, 0:2] = rng.uniform(-3, 33, (40, 2))
        circ[:, 2] = rng.uniform(0.5, 20, 40)
        circ[:, 3:9] = rng.integers(0, 30, (40, 6))
        for method in (0, 1):
            hits = np.zeros(40, np.int64)
            cir = np.zeros((40, 3))
            k_hits[2, 32](circ, method, mask, hits, cir)
            eq([count_circle_hits(c[0], c[1], c[2], method, mask[0], np.uint8(1)) for c in circ], hits,
               f"count_circle_hits method {method}")
            ref = np.array([circumcircle(*c[3:9])[:3] for c in circ])
            eq(ref, cir, "circumcircle")

    # ---------------------------------------------------------------------------------
    def background():
        from throwcli.stages import background as B
        from throwcli.stages import background_cuda as G

        bg = rng.integers(0, 256, (30, 40)).astype(np.uint8)
        sub = rng.integers(0, 256, (12, 15)).astype(np.uint8)
        for xo, yo in ((0, 0), (25, 18), (7, 3)):
            eq(B.subtract_background(sub, bg, xo, yo), G.subtract_background(sub, bg, xo, yo), f"offset {xo},{yo}")
        for bad in ((26, 0), (-1, 0), (0, 19)):
            for mod in (B, G):
                try:
                    mod.subtract_background(sub, bg, *bad)
                except ValueError:
                    continue
                raise AssertionError(f"{mod.__name__} accepted offsets {bad}")
        same_error([lambda m=m: m.subtract_background(sub, bg, 26, 0) for m in (B, G)], "offsets", "offsets")
        same_error([lambda m=m: m.subtract_background(sub.astype(np.int16), bg, 0, 0) for m in (B, G)], "sub",
                   "sub dtype")

    # ---------------------------------------------------------------------------------
    def canny():
        from throwcli.stages import canny as C
        from throwcli.stages import canny_cuda as G

        h, w = 18, 20
        bgl = rng.integers(0, 50, (34, 40)).astype(np.uint8)
        bgr = rng.integers(0, 50, (34, 40)).astype(np.uint8)
        offs = np.array([[4, 6], [11, 2]])
        subs = np.stack([disc_image(h, w, 9.3, 8.6, 5.2, bg=bgl, off=offs[0]),
                         disc_image(h, w, 10.1, 8.8, 4.7, bg=bgr, off=offs[1])])
        wc = C.CannyWorkspace(h, w, 2)
        wg = G.CudaCannyWorkspace(h, w, 2)
        for auto, bgs in ((False, (bgl, bgr)), (True, (bgl, bgr)), (True, None)):
            if True:
                a = C.edges_pair(subs, bgs, offs, [20.0, 25.0], [45.0, 60.0], auto, wc)
                b = G.edges_pair(subs, bgs, offs, [20.0, 25.0], [45.0, 60.0], auto, wg)
                tag = f"edges_pair auto={auto} bg={bgs is not None}"
                eq(a[0], b[0], tag + " edges")
                eq(a[2], b[2], tag + " n_points")
                for k in range(2):
                    eq(a[1][k, : a[2][k]], b[1][k, : b[2][k]], tag + f" points[{k}]")
                eq(wc.used[:2], wg.h_used[:2], tag + " thresholds")
                assert a[2].min() > 0, tag + ": no edges (test image too weak)"
        # single image, and a constant image (degenerate: no edges, floor thresholds)
        img = subs[0][:12, :14]
        for auto in (True,):
            a = C.canny(img, 15, 40, auto=auto)
            b = G.canny(img, 15, 40, auto=auto)
            eq(a.edges, b.edges, f"canny auto={auto}")
            eq(a.points, b.points, f"canny points auto={auto}")
            eq([a.low, a.high], [b.low, b.high], f"canny thresholds auto={auto}")
        flat = np.full((9, 11), 77, np.uint8)
        a = C.canny(flat, auto=True)
        b = G.canny(flat, auto=True)
        eq(a.edges, b.edges, "constant image")
        eq([a.low, a.high], [b.low, b.high], "constant image thresholds")
        assert b.points.shape == (0, 2)
        same_error([lambda m=m: m.canny(img, np.nan, 40) for m in (C, G)], "low", "nan threshold")
        same_error([lambda m=m: m.canny(img[:2], 15, 40) for m in (C, G)], "image", "2-row image")
        same_error([lambda m=m, ws=ws: m.edges_pair(subs, bgs, offs + [[0, 30], [0, 0]], [20.0, 25.0], [45.0, 60.0],
                                                      False, ws)
                    for m, ws, bgs in ((C, wc, (bgl, bgr)), (G, wg, (bgl, bgr)))], "offsets", "offsets outside")

    def canny_batch():
        from throwcli.stages import canny as C
        from throwcli.stages import canny_cuda as G

        h, w, B = 14, 16, 2
        bgl = rng.integers(0, 40, (24, 30)).astype(np.uint8)
        bgr = rng.integers(0, 40, (24, 30)).astype(np.uint8)
        offs = rng.integers(0, 8, (B, 2, 2))
        subs = np.stack([np.stack([disc_image(h, w, 7 + b, 6.5, 4.1, bg=bgl, off=offs[b, 0]),
                                   disc_image(h, w, 8 - b, 7.2, 3.8, bg=bgr, off=offs[b, 1])]) for b in range(B)])
        lows = np.full((B, 2), 20.0)
        highs = np.full((B, 2), 50.0)
        edges, points, npts, used = G.edges_batch(subs, (bgl, bgr), offs, lows, highs, True)
        wc = C.CannyWorkspace(h, w, 2)
        for b in range(B):
            e, p, n = C.edges_pair(subs[b], (bgl, bgr), offs[b], lows[b], highs[b], True, wc)
            eq(e, edges[b], f"batch frame {b} edges")
            eq(n, npts[b], f"batch frame {b} counts")
            for k in range(2):
                eq(p[k, : n[k]], points[b][k], f"batch frame {b} points {k}")
            eq(wc.used[:2], used[b], f"batch frame {b} thresholds")

    # ---------------------------------------------------------------------------------
    def hough():
        from throwcli.stages import canny as C
        from throwcli.stages import hough as H
        from throwcli.stages import hough_cuda as G

        h = w = 16
        e = C.canny(disc_image(h, w, 7.4, 8.2, 4.4, noise=10), 20, 50).edges
        for st in H.STRATEGIES:
            eq(H.hough_votes(e, 4, 5, strategy=st), G.hough_votes(e, 4, 5, strategy=st), f"votes {st}")
        eq(H.hough_votes(e, 4, 4, draw="trig"), G.hough_votes(e, 4, 4, draw="trig"), "votes trig")
        for st, ms in (("edge-queue", "global"), ("straightforward", "shared"), ("inverse", "shared")):
            a = H.hough_circle(e, 4, 5, strategy=st)
            b = G.hough_circle(e, 4, 5, strategy=st, max_search=ms)
            assert a == b, f"hough_circle {st}/{ms}: CPU {a} != CUDA {b}"
            assert a.ok
        # ties: a symmetric pattern with several equal maxima -> the first in C order
        tie = np.zeros((h, w), np.uint8)
        tie[4, 4] = tie[4, 11] = tie[11, 4] = tie[11, 11] = 255
        for ms in G.MAX_SEARCHES:
            a = H.hough_circle(tie, 3, 4, refine=False)
            b = G.hough_circle(tie, 3, 4, refine=False, max_search=ms)
            assert a == b, f"tie-break {ms}: CPU {a} != CUDA {b}"
        empty = np.zeros((h, w), np.uint8)
        two = empty.copy()
        two[3, 3] = two[9, 9] = 255
        for name, img, lo, hi in (("empty", empty, 4, 5), ("two points", two, 4, 5), ("window", e, 0.5, 0.8),
                                  ("too large", e, 9, 12)):
            a = H.hough_circle(img, lo, hi)
            b = G.hough_circle(img, lo, hi)
            assert a.status == b.status and not b.ok, f"{name}: CPU {a.status} != CUDA {b.status}"
        same_error([lambda m=m: m.hough_circle(e, 4, 5, strategy="fast") for m in (H, G)], "strategy", "strategy")
        same_error([lambda m=m: m.hough_circle(e, 4, 5, draw="bresenham") for m in (H, G)], "draw", "draw")
        same_error([lambda m=m: m.hough_circle(e[0], 4, 5) for m in (H, G)], "edges", "1-D edges")
        same_error([lambda m=m: m.hough_circle(e, 4, 5, points=np.array([[0, 99]])) for m in (H, G)], "points",
                   "points outside")
        same_error([lambda m=m: m.hough_votes(e, 5, 4) for m in (H, G)], "rmin", "empty window")

    # ---------------------------------------------------------------------------------
    def ransac():
        from throwcli.stages import canny as C
        from throwcli.stages import ransac as R
        from throwcli.stages import ransac_cuda as G

        h, w = 22, 24
        r0 = C.canny(disc_image(h, w, 11.6, 10.3, 6.3), 20, 50)
        r1 = C.canny(disc_image(h, w, 12.2, 11.1, 5.8), 20, 50)
        wc = R.RansacWorkspace((h, w), 40, 1)
        wg = G.CudaRansacWorkspace((h, w), 40, 1)
        for draw in ("pythagoras", "trig"):
            for tol in (0.0, 1.0):
                a = R.ransac_circle(r0.points, r0.edges, 4, 9, trials=40, seed=11, draw=draw, inlier_tol=tol, workspace=wc)
                b = G.ransac_circle(r0.points, r0.edges, 4, 9, trials=40, seed=11, draw=draw, inlier_tol=tol, workspace=wg)
                sa, sb = wc.scores[:40], wg.d_scores.copy_to_host()[0, :40]
                if draw == "trig" and not _cc.SIM:
                    # libdevice asin/cos may differ from libm in the last bit (products are
                    # not fused, mul_rn): a drawn pixel can move where a value is within an ulp
                    # of a rounding boundary, so compare with a tolerance on hardware
                    assert a.ok and b.ok and abs(a.x - b.x) < 1e-3 and abs(a.y - b.y) < 1e-3 and abs(a.r - b.r) < 1e-3, \
                        f"ransac trig tol={tol}: CPU {a} vs CUDA {b}"
                    assert np.mean(sa == sb) >= 0.95 and np.max(np.abs(sa - sb)) <= 2, f"trig scores: {sa} vs {sb}"
                    continue
                assert a == b and a.ok, f"ransac {draw} tol={tol}: CPU {a} != CUDA {b}"
                eq(sa, sb, f"trial scores {draw} tol={tol}")
        n = max(r0.points.shape[0], r1.points.shape[0])
        pts = np.zeros((2, n, 2), np.int32)
        pts[0, : len(r0.points)] = r0.points
        pts[1, : len(r1.points)] = r1.points
        npts = [len(r0.points), len(r1.points)]
        edges = np.stack([r0.edges, r1.edges])
        a = R.ransac_pair(pts, npts, edges, [4, 4], [9, 9], trials=48, seed=5)
        b = G.ransac_pair(pts, npts, edges, [4, 4], [9, 9], trials=48, seed=5)
        eq(a, b, "ransac_pair")
        x = G.ransac_circle(r0.points, r0.edges, 4, 9, trials=64, seed=1, rng="xoroshiro")
        assert x.ok and abs(x.x - 11.6) < 1.0 and abs(x.y - 10.3) < 1.0, f"xoroshiro: {x}"

    def ransac_statuses():
        from throwcli.stages import ransac as R
        from throwcli.stages import ransac_cuda as G

        e = np.zeros((16, 16), np.uint8)
        line = np.stack([np.arange(2, 14), np.full(12, 7)], axis=1).astype(np.int32)
        cases = (("no edges", np.zeros((0, 2), np.int32), 3, 6), ("too few", line[:2], 3, 6),
                 ("bad window", line, 0.5, 6), ("window too large", line, 9, 12), ("collinear", line, 3, 6))
        for name, p, lo, hi in cases:
            a = R.ransac_circle(p, e, lo, hi, trials=16)
            b = G.ransac_circle(p, e, lo, hi, trials=16)
            assert a.status == b.status and not b.ok, f"{name}: CPU {a.status} != CUDA {b.status}"

    # ---------------------------------------------------------------------------------
    def knn():
        from throwcli.io.database import ReferenceDB
        from throwcli.stages import knn as K
        from throwcli.stages import knn_cuda as G

        T, L = 6, 12
        lens = rng.integers(5, L + 1, T)
        pos = np.full((T, L, 3), np.nan)
        for t in range(T):
            tt = np.arange(lens[t]) * 0.01
            pos[t, : lens[t]] = np.stack([1 + 0.3 * t + 3 * tt, 0.1 * t + tt, 1 + 4 * tt - 4.9 * tt ** 2], 1)
            pos[t, : lens[t]] += rng.normal(0, 0.002, (lens[t], 3))
        # an exact duplicate: equal distances must be broken by trajectory position
        pos[5] = pos[1]
        lens[5] = lens[1]
        db = ReferenceDB([f"t{i}" for i in range(T)], pos, lens)
        obs = pos[1, 1:6] + 0.0005
        obs_nan = obs.copy()
        obs_nan[2] = np.nan
        for o in (obs, obs_nan):
            for mode in K.MODES:
                for ex, pct in ((None, 20.0), ([1], 0.0), (None, 60.0)):
                    a = K.knn_match(o, db, k=3, mode=mode, exclude=ex, out_of_range_pct=pct)
                    b = G.knn_match(o, db, k=3, mode=mode, exclude=ex, out_of_range_pct=pct)
                    tag = f"knn {mode} exclude={ex} pct={pct} nan={bool(np.isnan(o).any())}"
                    eq(a.traj, b.traj, tag + " trajectories")
                    eq(a.shift, b.shift, tag + " shifts")
                    eq(a.n_compared, b.n_compared, tag + " n_compared")
                    assert np.allclose(a.distance, b.distance, rtol=0, atol=1e-6), f"{tag}: {a.distance} vs {b.distance}"
                    assert a.ids == b.ids
        # one DeviceMatcher (the database uploaded once) answers every observation as the CPU does
        for mode in K.MODES:
            dm = G.DeviceMatcher(db, k=3, mode=mode, out_of_range_pct=20.0)
            cm = K.KnnMatcher(db, k=3, mode=mode, out_of_range_pct=20.0)
            for o in (obs, obs_nan, obs[:3], obs):
                a, b = cm.match(o), dm.match(o)
                eq(a.traj, b.traj, f"DeviceMatcher {mode} trajectories")
                eq(a.shift, b.shift, f"DeviceMatcher {mode} shifts")
        # the predictor of --backend cuda: its matcher on the device, the same forecast
        from dataclasses import replace as _replace

        from throwcli.config import PredictParams
        from throwcli.predict.predictor import Predictor
        from throwcli.stages.knn_cuda import CudaKnnMatcher

        for mode in K.MODES:
            pp = _replace(PredictParams(), mode=mode, k=2, min_observed=3)
            pc, pg = Predictor(db, 100.0, pp), Predictor(db, 100.0, pp, backend="cuda")
            assert isinstance(pg.matcher, CudaKnnMatcher)
            for o in (obs, obs_nan, obs):
                a, b = pc.query(o, o.shape[0]), pg.query(o, o.shape[0])
                eq(a.matches.traj, b.matches.traj, f"Predictor {mode} trajectories")
                eq(a.matches.shift, b.matches.shift, f"Predictor {mode} shifts")
                eq(a.index, b.index, f"Predictor {mode} horizon")
                assert np.allclose(a.positions, b.positions, rtol=0, atol=1e-9), f"Predictor {mode} positions"
        for bad, exc in (((obs, db), {"k": 7}), ((np.full((4, 3), np.nan), db), {"k": 1})):
            errs = []
            for mod in (K, G):
                try:
                    mod.knn_match(*bad, **exc)
                    errs.append(None)
                except (UsageError, ValueError) as err:
                    errs.append(type(err))
            assert errs[0] is not None and errs[0] == errs[1], f"degenerate k-NN: {errs}"

    # ---------------------------------------------------------------------------------
    def detector():
        from throwcli.camera import Camera, StereoCalibration
        from throwcli.config import DetectParams
        from throwcli.detect.base import FrameSetup
        from throwcli.detect.cpu import CpuImpl
        from throwcli.detect.cuda import CudaImpl
        from throwcli.stages.stereo import StereoRig

        h, w = 16, 18
        bgl = rng.integers(0, 50, (30, 36)).astype(np.uint8)
        bgr = rng.integers(0, 50, (30, 36)).astype(np.uint8)
        L = disc_image(h, w, 8.2, 7.7, 4.6, base=0, noise=6, bg=bgl, off=(5, 7))
        R = disc_image(h, w, 9.1, 7.2, 4.3, base=0, noise=6, bg=bgr, off=(9, 3))
        ann = np.array([[8.0, 8.0, 2.0, 7.0], [9.0, 7.0, 2.0, 7.0]])
        # circles and candidates never triangulate; a small pinhole pair fills the set-up
        K = np.array([[20.0, 0.0, 17.5], [0.0, 20.0, 14.5], [0.0, 0.0, 1.0]])
        calib = StereoCalibration((36, 30), Camera(K, np.zeros(5)), Camera(K, np.zeros(5)), np.eye(3), np.array([-0.1, 0.0, 0.0]))
        for kind, th, win, mode, gates in (("ransac", (20.0, 50.0), ((3, 7), (3, 7)), "gate", None),
                                           ("hough", (20.0, 50.0), ((4, 5), (4, 5)), "subtract", None),
                                           ("ransac", None, ((3, 7), (3, 7)), "subtract", None),
                                           ("ransac", None, ((3, 7), (3, 7)), "subtract-gate", ann)):
            p = DetectParams(detector=kind, trials=48)
            if hasattr(p, "background_mode"):
                p.background_mode = mode
            setup = FrameSetup(params=p, rig=StereoRig(calib), method="dlt", ball_radius=0.0335, sphere_bias=True,
                               backgrounds=(bgl, bgr), calibration=calib, shape=(h, w))
            cpu = CpuImpl(setup)
            gpu = CudaImpl(setup)
            a = cpu.circles(3, L, R, (5, 7), (9, 3), th, win, gates, None)
            if _cc.SIM:
                RECORDER.reset()
            b = gpu.circles(3, L, R, (5, 7), (9, 3), th, win, gates, {})
            if _cc.SIM and kind == "ransac":
                counts_out[mode] = RECORDER.snapshot()
                gpu.edge_maps()  # the quality columns' edge support: no extra copy
                assert RECORDER.snapshot()["copies"] == counts_out[mode]["copies"], f"{mode}: edge_maps copied"
            assert a == b, f"{kind} {mode}: CPU {a} != CUDA {b}"
            assert a[0][0].ok and a[0][1].ok, f"{kind}: detection failed on the test pair: {a}"
            for k in range(2):
                eq(cpu.last_edges()[k], gpu.last_edges()[k], f"{kind} last_edges[{k}]")
            if kind == "ransac" and hasattr(cpu, "candidates"):
                ca, cb = cpu.candidates(3, 4), gpu.candidates(3, 4)
                assert (ca is None) == (cb is None), f"candidates: CPU {ca} vs CUDA {cb}"
                for k in range(len(ca or ())):
                    eq(ca[k], cb[k], f"{kind} candidates[{k}]")
            if gates is not None:
                # a tight annulus that cuts the outline: the device's annulus gate drops the
                # CPU's pixels (the results need not be circles)
                full = sum(int(e.astype(bool).sum()) for e in cpu.last_edges())
                tight = np.array([[8.2, 7.7, 4.1, 4.9], [9.1, 7.2, 3.8, 4.6]])
                a = cpu.circles(3, L, R, (5, 7), (9, 3), th, win, tight, None)
                b = gpu.circles(3, L, R, (5, 7), (9, 3), th, win, tight, {})
                assert a == b, f"tight annulus: CPU {a} != CUDA {b}"
                for k in range(2):
                    eq(cpu.last_edges()[k], gpu.last_edges()[k], f"tight annulus last_edges[{k}]")
                assert 0 < sum(int(e.astype(bool).sum()) for e in cpu.last_edges()) < full, "the annulus cut nothing"

    # ---------------------------------------------------------------------------------
    def stereo_setup(h, w, mode, trials=48, detector="ransac"):
        from throwcli.camera import Camera, StereoCalibration
        from throwcli.config import DetectParams
        from throwcli.detect.base import FrameSetup
        from throwcli.stages.stereo import StereoRig

        bgl = rng.integers(0, 50, (h + 14, w + 18)).astype(np.uint8)
        bgr = rng.integers(0, 50, (h + 14, w + 18)).astype(np.uint8)
        K = np.array([[20.0, 0.0, (w + 17) / 2], [0.0, 20.0, (h + 13) / 2], [0.0, 0.0, 1.0]])
        calib = StereoCalibration((w + 18, h + 14), Camera(K, np.zeros(5)), Camera(K, np.zeros(5)), np.eye(3),
                                  np.array([-0.1, 0.0, 0.0]))
        p = DetectParams(detector=detector, trials=trials)
        p.background_mode = mode
        setup = FrameSetup(params=p, rig=StereoRig(calib), method="dlt", ball_radius=0.0335, sphere_bias=True,
                           backgrounds=(bgl, bgr), calibration=calib, shape=(h, w))
        return setup, bgl, bgr

    def frame_images(h, w, bgl, bgr, f):
        r = min(h, w) / 4.0
        L = disc_image(h, w, w / 2 - 0.3 + 0.4 * f, h / 2 + 0.2, r, base=0, noise=6, bg=bgl, off=(5, 7))
        R = disc_image(h, w, w / 2 + 0.6 - 0.3 * f, h / 2 - 0.4, r * 0.95, base=0, noise=6, bg=bgr, off=(9, 3))
        win = ((r - 3, r + 3), (r - 3, r + 3))
        return L, R, win

    def warm_up():
        """The warm-up frame of a new CUDA detector runs and leaves no frame behind."""
        from throwcli.detect.cpu import CpuImpl
        from throwcli.detect.cuda import CudaImpl

        for detector in ("hough",):
            setup, bgl, bgr = stereo_setup(14, 16, "gate", 32, detector)
            gpu = CudaImpl(setup, warm_up=False)
            gpu.warm_up()
            assert gpu._last_n is None and gpu.candidates(0, 3) is None
            L, R, win = frame_images(14, 16, bgl, bgr, 0)
            a = CpuImpl(setup).circles(1, L, R, (5, 7), (9, 3), None, win, None, None)
            b = gpu.circles(1, L, R, (5, 7), (9, 3), None, win, None, None)
            assert a == b, f"after warm-up ({detector}): CPU {a} != CUDA {b}"

    counts_out = {}

    def frame_counts():
        """Copies and synchronisations of one stereo frame per mode (recorded by ``detector``)."""
        if not _cc.SIM:
            return
        assert set(counts_out) == set(FRAME_LIMITS), f"modes counted: {sorted(counts_out)}"
        for mode, snap in counts_out.items():
            syncs, copies, launches = FRAME_LIMITS[mode]
            assert snap["syncs"] <= syncs and snap["copies"] <= copies, f"{mode}: {snap}"
            assert snap["launches"] <= launches, f"{mode}: {snap['launches']} launches > {launches}: {snap}"
            assert sum(k.endswith(".k_canny_tile") for k in snap["kernels"]) == 1, f"{mode}: {snap['kernels']}"
            assert not [k for k in snap["kernels"] if k.endswith(_UNFUSED)], f"{mode}: {snap['kernels']}"

    def ransac_1024_trials():
        """The default trial count: one block of 1,024 threads per image, as on hardware."""
        from throwcli import config
        from throwcli.stages import canny as C
        from throwcli.stages import ransac as R
        from throwcli.stages import ransac_cuda as G

        trials = config.RANSAC_TRIALS
        assert trials == 1024 and G.threads_for(trials) == 1024
        h, w = 30, 32
        r0 = C.canny(disc_image(h, w, 15.6, 14.3, 8.3), 20, 50)
        r1 = C.canny(disc_image(h, w, 16.2, 15.1, 7.8), 20, 50)
        n = max(r0.points.shape[0], r1.points.shape[0])
        pts = np.zeros((2, n, 2), np.int32)
        pts[0, : len(r0.points)] = r0.points
        pts[1, : len(r1.points)] = r1.points
        npts = [len(r0.points), len(r1.points)]
        edges = np.stack([r0.edges, r1.edges])
        wg = G.CudaRansacWorkspace((h, w), trials, 2)
        a = R.ransac_pair(pts, npts, edges, [5, 5], [11, 11], trials=trials, seed=9)
        b = G.ransac_pair(pts, npts, edges, [5, 5], [11, 11], trials=trials, seed=9, workspace=wg)
        eq(a, b, "ransac_pair at 1,024 trials")
        assert np.all(a[:, 4] == 0), f"no circle found: {a}"
        if _cc.SIM:
            launches = [x for x in RECORDER.launches if x[0].endswith(".k_ransac")]
            assert launches and launches[-1][2] == 1024, f"k_ransac block: {launches[-1:]}"

    def knn_shared_boundary():
        """k-NN on both sides of the 48 KiB shared-memory limit (static part included)."""
        from throwcli.io.database import ReferenceDB
        from throwcli.stages import knn as K
        from throwcli.stages import knn_cuda as G

        m = 5
        per = 3 * 8
        lmax_shared = G.SHARED_LIMIT // per - m  # the longest reference that still stages in shared memory
        assert per * (m + lmax_shared) <= 48 * 1024 - G.STATIC_SMEM < per * (m + lmax_shared + 1)
        for L in (lmax_shared, lmax_shared + 1):
            T = 2
            tt = np.arange(L) * 0.002
            pos = np.zeros((T, L, 3))
            for t in range(T):
                pos[t] = np.stack([1 + 0.2 * t + 3 * tt, 0.05 * t + tt, 1 + 4 * tt - 4.9 * tt ** 2], 1)
            lens = np.array([L, L - 7])
            pos[1, L - 7:] = np.nan
            db = ReferenceDB(["a", "b"], pos, lens)
            obs = pos[0, 900: 900 + m] + 0.0004
            RECORDER.reset()
            a = K.knn_match(obs, db, k=2)
            b = G.knn_match(obs, db, k=2)
            eq(a.traj, b.traj, f"L={L} trajectories")
            eq(a.shift, b.shift, f"L={L} shifts")
            assert np.allclose(a.distance, b.distance, rtol=0, atol=1e-9), f"L={L}: {a.distance} vs {b.distance}"
            if _cc.SIM:
                dyn = [x[3] for x in RECORDER.launches if x[0].endswith(".k_knn")]
                want = per * (m + L) if L == lmax_shared else 0
                assert dyn == [want], f"L={L}: dynamic shared memory {dyn}, expected {want}"

    def hysteresis_chains():
        """A long weak arc reachable only through one strong end: the device's hysteresis
        follows the chain (depth first, and through the queue when its private stack
        overflows: a stack of one pixel, in the simulator) to the CPU's edge map."""
        from throwcli.stages import canny as C
        from throwcli.stages import canny_cuda as G

        h, w = 30, 32
        yy, xx = np.mgrid[:h, :w]
        # a wavy step edge, strong (200 grey levels) for x < 4 and weak (120) after it
        img = np.clip(40 + np.where(xx < 4, 200, 120) * (yy > 13 + 4 * np.sin(xx / 4.0)), 0, 255).astype(np.uint8)
        lo, hi = 150.0, 550.0
        ref = C.canny(img, lo, hi)
        strong = C.canny(img, hi, hi)
        assert ref.points.shape[0] > strong.points.shape[0] + 30, "test image: the weak arc is not reached"
        stacks = (G._HYST_STACK, 1) if _cc.SIM else (G._HYST_STACK,)
        saved = G._HYST_STACK
        try:
            for depth in stacks:
                G._HYST_STACK = depth  # the simulator reads module globals at run time
                got = G.canny(img, lo, hi)
                eq(ref.edges, got.edges, f"hysteresis stack {depth}: edges")
                eq(ref.points, got.points, f"hysteresis stack {depth}: points")
        finally:
            G._HYST_STACK = saved

    def canny_borders():
        """The fused blur + Sobel + NMS tile at the image and tile borders: noise has edges
        everywhere, so each halo's border rule (reflect-101 source, replicated blur, zero
        |G|^2 outside) and every partial tile shows in the edge map; 2 x 2 tiles and two
        compaction blocks per image."""
        from throwcli.stages import canny as C
        from throwcli.stages import canny_cuda as G

        h, w = 17, 18
        bgl = rng.integers(0, 60, (h + 4, w + 6)).astype(np.uint8)
        bgr = rng.integers(0, 60, (h + 4, w + 6)).astype(np.uint8)
        offs = np.array([[3, 1], [0, 4]])
        subs = rng.integers(0, 256, (2, h, w)).astype(np.uint8)
        wc = C.CannyWorkspace(h, w, 2)
        wg = G.CudaCannyWorkspace(h, w, 2)
        assert wg.emit_blocks >= 2
        for auto, bgs in ((False, None), (True, (bgl, bgr))):
            a = C.edges_pair(subs, bgs, offs, [60.0, 90.0], [160.0, 240.0], auto, wc)
            b = G.edges_pair(subs, bgs, offs, [60.0, 90.0], [160.0, 240.0], auto, wg)
            tag = f"noise auto={auto} bg={bgs is not None}"
            eq(a[0], b[0], tag + " edges")
            eq(a[2], b[2], tag + " n_points")
            for k in range(2):
                eq(a[1][k, : a[2][k]], b[1][k, : b[2][k]], tag + f" points[{k}]")
            eq(wc.used[:2], wg.h_used[:2], tag + " thresholds")
            if not auto:
                border = np.concatenate([a[0][:, :2].ravel(), a[0][:, -2:].ravel(), a[0][:, :, :2].ravel()])
                assert border.any(), tag + ": no edges at the borders"

    def device_triangulation():
        """The frame's final pair triangulated on the device (``stereo_cuda``) against the
        CPU's ``StereoRig.triangulate_one``: the bundled flights' true centre pairs (with a
        disparity error, so the residual is not 0) through their calibrations, and lenses
        the flights do not have (rational with tilt, fisheye), both methods, with and without
        the sphere bias, positions within 1e-9 m and residuals within 1e-8 px; then the detector's own frame: the
        point that came back with the frame's copy is the CPU's."""
        import csv

        from throwcli.camera import Camera, StereoCalibration
        from throwcli.io.flight import load_flight
        from throwcli.stages import stereo_cuda as S
        from throwcli.stages.stereo import StereoRig

        @cuda.jit
        def k_tri(uv, mats, dists, method, radius, out):
            i = cuda.grid(1)
            if i < uv.shape[0]:
                S.triangulate_one_d(uv[i, 0], uv[i, 1], uv[i, 2], uv[i, 3], mats[0], dists[0], mats[1], mats[2],
                                    mats[3], dists[1], mats[4], mats[5], mats[6], mats[8, 0], mats[7], method, radius,
                                    out[i])

        cases = []
        for name in ("sample_plain", "sample_clutter"):
            fl = load_flight(REPO / "flights" / name)
            with open(REPO / "flights" / name / "truth.csv") as fh:
                # a few pairs across each flight: every device call of the sphere-bias fit is
                # a Python call in the simulator (the whole check must stay affordable in make test)
                rows = list(csv.DictReader(fh))[::22]
            uv = np.array([[float(r[k]) for k in ("left_u", "left_v", "right_u", "right_v")] for r in rows])
            uv[:, 2] += 0.37
            cases.append((name, fl.calibration, uv, fl.settings.ball_radius_m))
        base = cases[0][1]
        K1, K2 = base.left.K, base.right.K
        rat = np.array([-0.2, 0.05, 0.001, -0.0005, 0.01, 0.02, -0.01, 0.003, 0.0, 0.0, 0.0, 0.0, 0.002, -0.001])
        fish = np.array([0.05, -0.01, 0.002, -0.0004])
        for tag, cl, cr in (("rational+tilt", Camera(K1, rat), Camera(K2, rat[:8])),
                            ("fisheye", Camera(K1, fish, "fisheye"), Camera(K2, fish * 0.8, "fisheye"))):
            calib = StereoCalibration(base.image_size, cl, cr, base.R, base.T, T_world_left=base.T_world_left)
            cases.append((tag, calib, cases[0][2][:2], cases[0][3]))
        for tag, calib, uv, radius in cases:
            rig = StereoRig(calib)
            mats, dists = S.rig_arrays(rig)
            for method, mname in ((0, "dlt"), (1, "midpoint")):
                for rad in (0.0, radius):
                    out = np.zeros((uv.shape[0], 7))
                    k_tri[1, 32](uv, mats, dists, method, rad, out)
                    for i in range(uv.shape[0]):
                        p = rig.triangulate_one(*uv[i], mname, rad)
                        ref = np.r_[p.X_left, p.X_world, p.residual]
                        assert np.all(np.isfinite(ref)), f"{tag}: reference not finite"
                        err = np.abs(out[i, :6] - ref[:6]).max()
                        assert err <= 1e-9, f"{tag} {mname} r={rad} pair {i}: CUDA {out[i]} vs CPU {ref} ({err:.3g} m)"
                        # the residual (px) carries the sphere-bias fit's rounding (its normal
                        # equations in pixel units are ill-conditioned on the CPU too)
                        assert abs(out[i, 6] - ref[6]) <= 1e-8, f"{tag} {mname} r={rad} pair {i}: residual"
        # the detector: the device point of the frame's own pair is what triangulate returns
        from throwcli.detect.cpu import CpuImpl
        from throwcli.detect.cuda import CudaImpl

        from dataclasses import replace

        setup, bgl, bgr = stereo_setup(16, 18, "subtract")
        # the right camera 0.1 m to the right (the test discs' disparity puts the ball in
        # front of both cameras), and a world transform
        c0 = setup.calibration
        world = np.eye(4)
        world[:3, 3] = (0.5, -0.2, 1.0)
        calib = StereoCalibration(c0.image_size, c0.left, c0.right, c0.R, np.array([0.1, 0.0, 0.0]), T_world_left=world)
        setup = replace(setup, rig=StereoRig(calib), calibration=calib)
        L, R, win = frame_images(16, 18, bgl, bgr, 1)
        cpu, gpu = CpuImpl(setup), CudaImpl(setup)
        a = cpu.circles(2, L, R, (5, 7), (9, 3), None, win, None, None)
        b = gpu.circles(2, L, R, (5, 7), (9, 3), None, win, None, None)
        assert a == b and a[0][0].ok and a[0][1].ok, f"CPU {a} vs CUDA {b}"
        (fl_, fr_), _ = b
        uvs = (fl_.x + 5, fl_.y + 7, fr_.x + 9, fr_.y + 3)
        assert gpu._dev_point is not None and gpu._dev_point[0] == uvs, "no device point for the frame's pair"
        p, q = cpu.triangulate(*uvs), gpu.triangulate(*uvs)
        assert np.abs(p.X_left - q.X_left).max() <= 1e-9 and abs(p.residual - q.residual) <= 1e-9, f"{p} vs {q}"
        assert gpu.triangulate(uvs[0] + 1.0, *uvs[1:]) is not None and gpu._dev_point[0] == uvs
        if hasattr(cpu, "check_pair"):  # the detector's stereo check on the device's point
            from throwcli.stages.stereo import CHECK_OUT, check_limits

            limits = check_limits(2.0, 0.35, 1.5, 0.5)
            for pred in (np.array([np.nan] * 4 + [0.0]), np.r_[p.X_left + 0.01, 1.0, 1.0]):
                oa, ob = np.full(CHECK_OUT, np.nan), np.full(CHECK_OUT, np.nan)
                va = cpu.check_pair(uvs[0], uvs[1], fl_.r, uvs[2], uvs[3], fr_.r, limits, pred, oa)
                vb = gpu.check_pair(uvs[0], uvs[1], fl_.r, uvs[2], uvs[3], fr_.r, limits, pred, ob)
                assert va == vb and np.abs(oa[:6] - ob[:6]).max() <= 1e-9, f"check_pair: {va} {oa} vs {vb} {ob}"
                assert va >= 0 and np.all(np.isfinite(ob[:7])), f"test pair not judged: {va} {ob}"
                assert abs(oa[6] - ob[6]) <= 1e-8, f"check_pair residual: {oa[6]} vs {ob[6]}"
            # and it is the device's point that the check judges (marked here)
            key, pt = gpu._dev_point
            gpu._dev_point = (key, pt._replace(X_left=pt.X_left + 1.0))
            gpu.check_pair(uvs[0], uvs[1], fl_.r, uvs[2], uvs[3], fr_.r, limits, pred, ob)
            assert abs(ob[0] - oa[0] - 1.0) < 1e-9, "check_pair did not use the device's point"

    def standalone_buffers():
        """The standalone calls without a workspace (``canny``, ``hough_circle``,
        ``ransac_circle``) pin and upload nothing after their first call of a size: the
        second call is one copy up (its inputs) into the cached workspace."""
        if not _cc.SIM:
            return
        from throwcli.stages import canny as C
        from throwcli.stages import canny_cuda as G
        from throwcli.stages import hough_cuda as HG
        from throwcli.stages import ransac_cuda as RG

        img = disc_image(12, 14, 6.2, 5.9, 3.6, noise=8)
        ref = C.canny(img, 20, 50)
        calls = (("canny", lambda: G.canny(img, 20, 50)), ("hough_circle", lambda: HG.hough_circle(ref.edges, 3, 4)),
                 ("ransac_circle", lambda: RG.ransac_circle(ref.points, ref.edges, 3, 4, trials=32)))
        for name, call in calls:
            first = call()
            pinned = len(RECORDER._pinned)
            RECORDER.reset()
            again = call()
            up = [c for c in RECORDER.copies if c[0] == "h2d"]
            assert len(RECORDER._pinned) == pinned, f"{name}: pinned new buffers on the second call"
            assert len(up) == 1, f"{name}: second call copies up {up}"
            if name == "canny":
                eq(first.points, again.points, name)
            else:
                assert first == again and first.ok, f"{name}: {first} then {again}"

    def launch_signatures():
        """Every launch so far used a registered signature, within the registered threads
        and dynamic shared memory (what tests/test_cuda_resources.py compiles and checks)."""
        if not _cc.SIM:
            return
        from throwcli.stages.cuda_common import KERNELS

        bad = set()
        seen = set()
        for name, types, threads, dyn in RECORDER.all_launches:
            if not name.startswith("throwcli."):
                continue
            spec = KERNELS.get(name)
            if spec is None:
                bad.add(f"{name}: not registered")
                continue
            seen.add(name)
            if types not in spec.signatures:
                bad.add(f"{name}: launched with {types}, registered {spec.signatures}")
            if threads > spec.threads:
                bad.add(f"{name}: {threads} threads > launch bound {spec.threads}")
            if dyn > spec.dynamic_smem:
                bad.add(f"{name}: {dyn} B dynamic shared memory > {spec.dynamic_smem}")
        assert not bad, "\n".join(sorted(bad))
        missing = {n for n in KERNELS if n.startswith("throwcli.")} - seen
        assert not missing, f"registered kernels never launched by the checks: {sorted(missing)}"

    out = {"sim": _cc.SIM, "checks": {}, "counts": counts_out}
    import time

    checks = locals()
    import gc

    for name in only or CHECKS:
        # the simulator allocates a Python thread and frames per simulated thread; with the
        # compiler's objects of a cold Numba cache alive, every cyclic collection walks them
        # all (observed: a check 25x slower after the others than alone): freeze what exists
        gc.collect()
        gc.freeze()
        t0 = time.perf_counter()
        try:
            checks[name]()
            out["checks"][name] = {"ok": True, "msg": ""}
        except Exception as exc:  # report every failure, not just the first
            out["checks"][name] = {"ok": False, "msg": f"{exc!r}\n{traceback.format_exc()[-2500:]}"}
        out["checks"][name]["s"] = round(time.perf_counter() - t0, 2)
    return out


if __name__ == "__main__" and len(sys.argv) > 1 and sys.argv[1] == "--counts":
    # docs/cuda.md's per-frame table: NUMBA_ENABLE_CUDASIM=1 PYTHONPATH=. python tests/test_cuda_sim.py --counts
    res = _run_checks(["detector", "frame_counts"])
    for mode, snap in res["counts"].items():
        print(f"{mode}: {snap['launches']} launches ({snap['args']} arguments), {snap['copies']} copies "
              f"({snap['bytes']} B at 16x18 px), {snap['syncs']} synchronisations")
        print("   " + " -> ".join(snap["events"]))
    assert all(c["ok"] for c in res["checks"].values()), res["checks"]

if __name__ == "__main__" and len(sys.argv) > 1 and sys.argv[1] == "--run":
    res = _run_checks(sys.argv[2:] or None)  # by hand: --run CHECK ... runs only those
    print(_MARK + json.dumps(res))
