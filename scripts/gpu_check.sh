#!/usr/bin/env bash
# GPU check of the CUDA backend (numba-cuda), for a machine with an NVIDIA GPU.
#
#   bash scripts/gpu_check.sh [OUT_DIR] [FLIGHT]
#
# OUT_DIR defaults to $OUT (a lent machine's result folder), else results/gpu_check.
# Steps, each with its own timeout, all within a budget of GPU_CHECK_BUDGET_S=450 s (so at
# most 8 minutes, whatever hangs; a step with no time left is skipped and the check fails):
#   1. the GPU (nvidia-smi), numba-cuda's versions and library paths (NVVM, NVRTC,
#      libdevice), and throwcli's own probe; stops at once, exit 1, when no GPU is usable;
#   2. the CUDA tests on the GPU (THROWCLI_CUDA_TEST_MODE=gpu: CUDA = CPU without the
#      simulator), the static resource check and the probe tests;
#   2b. start-up of the CUDA detector in two fresh processes (cold, then from the kernel
#      cache), with its warm-up frame;
#   3. `throwcli bench FLIGHT --backend cuda,cpu` at 1,024 trials: both backends interleaved
#      in one process (the same frames, the same machine state);
#   4. batched throughput: B stereo frames per launch through Canny + RANSAC, frames/s;
#   5. the CUDA k-NN at 100,000 trajectories against the CPU matcher.
# Sizes for a quick try: GPU_CHECK_BATCHES="16 64 256", GPU_CHECK_BATCH_FRAMES=2048,
# GPU_CHECK_KNN_T=100000. Installs nothing: it uses the packages of .venv (or $PYTHON) and puts the repository on
# PYTHONPATH. Writes at most 8 files into OUT_DIR: gpu.txt, tests.txt, bench.txt,
# bench_summary.csv, batch.json, knn.json, summary.txt (and nothing else).
set -u -o pipefail

cd "$(dirname "$0")/.."
REPO=$(pwd)
OUTDIR=${1:-${OUT:-$REPO/results/gpu_check}}
FLIGHT=${2:-flights/sample_plain}
PY=${PYTHON:-}
if [ -z "$PY" ]; then
    if [ -x "$REPO/.venv/bin/python" ]; then PY="$REPO/.venv/bin/python"; else PY=$(command -v python3 || command -v python); fi
fi
export PYTHONPATH="$REPO${PYTHONPATH:+:$PYTHONPATH}"
export NUMBA_NUM_THREADS=${NUMBA_NUM_THREADS:-4}
unset NUMBA_ENABLE_CUDASIM
mkdir -p "$OUTDIR"
TMPD=$(mktemp -d)
trap 'rm -rf "$TMPD"' EXIT
SUMMARY="$OUTDIR/summary.txt"
: > "$SUMMARY"
status=0
START=$(date +%s)
note() { echo "$*" | tee -a "$SUMMARY"; }
# the whole check stays under 8 minutes whatever hangs: each step's timeout is cut to what is
# left of BUDGET (seconds from the start, kill grace included), and a step with under 15 s
# left is skipped
BUDGET=${GPU_CHECK_BUDGET_S:-450}
step() {  # step NAME SECONDS LOGFILE CMD...: run with a timeout, log, record the outcome
    local name=$1 secs=$2 log=$3; shift 3
    local t0=$(date +%s)
    local left=$(( BUDGET - (t0 - START) - 10 ))
    if [ "$left" -lt 15 ]; then
        note "$name: SKIPPED (the ${BUDGET} s budget is spent)"
        status=1
        : > "$log"
        return 1
    fi
    [ "$secs" -le "$left" ] || secs=$left
    echo "== $name (timeout ${secs}s)"
    timeout --kill-after=10 "$secs" "$@" 2>&1 | tee "$log"
    local rc=${PIPESTATUS[0]}
    note "$name: $([ "$rc" -eq 0 ] && echo ok || echo "FAILED (rc $rc)") in $(( $(date +%s) - t0 )) s"
    [ "$rc" -eq 0 ] || status=1
    return "$rc"
}

# 1. the GPU ------------------------------------------------------------------------------
{
    echo "== GPU"
    if command -v nvidia-smi >/dev/null 2>&1; then
        nvidia-smi --query-gpu=name,driver_version,memory.total,compute_cap --format=csv,noheader || nvidia-smi -L
    else
        echo "nvidia-smi not found"
    fi
} 2>&1 | tee "$OUTDIR/gpu.txt"
if ! timeout 180 "$PY" - >>"$OUTDIR/gpu.txt" 2>&1 <<'EOF'
import importlib.metadata as md
for d in ("numba", "numba-cuda", "cuda-bindings", "cuda-toolkit", "nvidia-cuda-nvrtc-cu12", "nvidia-nvvm", "nvidia-cuda-nvrtc"):
    try:
        print(f"{d} {md.version(d)}")
    except md.PackageNotFoundError:
        pass
try:
    from numba.cuda import cuda_paths
    for k, v in cuda_paths.get_cuda_paths().items():
        print(f"path {k}: {v}")
except Exception as exc:
    print(f"numba-cuda library paths: {type(exc).__name__}: {exc}")
from throwcli.backends import cuda_status, probe_gpu
st = probe_gpu()  # not the cached answer: prove it now
print("throwcli probe:", "ok" if st.ok else "NO", "-", st.reason)
raise SystemExit(0 if st.ok else 1)
EOF
then
    cat "$OUTDIR/gpu.txt"
    note "no usable GPU for numba-cuda (see gpu.txt); nothing else run"
    note "GPU check FAILED"
    exit 1
fi
cat "$OUTDIR/gpu.txt"
note "GPU: $(grep -m1 'throwcli probe' "$OUTDIR/gpu.txt")"

# 2. tests on the GPU ----------------------------------------------------------------------
THROWCLI_CUDA_TEST_MODE=gpu step "CUDA tests on the GPU" 180 "$OUTDIR/tests.txt" \
    "$PY" -m pytest -q -p no:cacheprovider tests/test_cuda_sim.py tests/test_cuda_resources.py tests/test_cuda_backends.py

# 2b. warm start: a new process builds the CUDA detector (compile or cache, warm-up frame) ---
for run in cold warm; do
    step "CUDA detector start-up ($run)" 90 "$TMPD/start_$run.log" "$PY" - "$FLIGHT" <<'EOF'
import sys, time
t0 = time.perf_counter()
from throwcli.config import DetectParams
from throwcli.detect.frame import FrameDetector
from throwcli.io.flight import load_flight
fl = load_flight(sys.argv[1])
t1 = time.perf_counter()
det = FrameDetector(fl, DetectParams(backend="cuda"), "cuda")
f = fl.frames[0]
left, right = fl.load_pair(f)
t2 = time.perf_counter()
det.detect(f, left, right)  # builds the CUDA detector (kernels compiled or cached, warm-up frame)
t3 = time.perf_counter()
det.detect(fl.frames[1], *fl.load_pair(fl.frames[1]))
t4 = time.perf_counter()
print(f"start-up: imports + flight {t1 - t0:.2f} s, first frame (detector built, warmed) {t3 - t2:.2f} s, "
      f"second frame {1e3 * (t4 - t3):.2f} ms")
EOF
    grep -h "start-up" "$TMPD/start_$run.log" | sed "s/^/$run /" >> "$SUMMARY"
done

# 3. bench, both backends interleaved in one process ---------------------------------------
if [ -d "$FLIGHT" ]; then
    BTMP="$TMPD/bench"
    step "bench $FLIGHT --backend cuda,cpu (1,024 trials)" 150 "$OUTDIR/bench.txt" \
        "$PY" -m throwcli bench "$FLIGHT" --backend cuda,cpu --trials 1024 --repeat 3 --warmup 1 \
        --no-opencv --no-plots --out "$BTMP"
    [ -f "$BTMP/summary.csv" ] && cp "$BTMP/summary.csv" "$OUTDIR/bench_summary.csv"
else
    note "bench: flight $FLIGHT not found"
    status=1
fi

# 4. batched throughput --------------------------------------------------------------------
step "batched throughput (Canny + RANSAC, B frames per launch)" 90 "$TMPD/batch.log" "$PY" - "$FLIGHT" "$OUTDIR/batch.json" <<'EOF'
import json, sys, time
import numpy as np
from throwcli import config
from throwcli.io.flight import load_flight
from throwcli.stages import canny_cuda as cc
from throwcli.stages import ransac_cuda as rc
fl = load_flight(sys.argv[1])
subs, offs = [], []
for f in fl.frames:
    e = fl.entries[f]
    try:
        l, r = fl.load_pair(f)
    except Exception:
        continue
    subs.append((l, r))
    offs.append((e.left_offset, e.right_offset))
h, w = subs[0][0].shape
out = {"flight": fl.name, "shape": [h, w], "trials": config.RANSAC_TRIALS, "runs": []}
import os
for B in [int(b) for b in os.environ.get("GPU_CHECK_BATCHES", "16 64 256").split()]:
    n = 2 * B
    ws = cc.CudaCannyWorkspace(h, w, n)
    ws.set_backgrounds(fl.backgrounds())
    rws = rc.CudaRansacWorkspace((h, w), config.RANSAC_TRIALS, n, stream=ws.stream, best=(ws.pout.h["best"], ws.pout.d["best"]))
    idx = [i % len(subs) for i in range(B)]
    stack = np.ascontiguousarray(np.stack([subs[i][k] for i in idx for k in (0, 1)]))
    o = np.array([offs[i][k] for i in idx for k in (0, 1)], np.int64)
    rmin = np.full(n, 5.0)
    rmax = np.full(n, 40.0)
    zeros = np.zeros(n)
    def one():
        rc.fill_inputs(ws.h_rwin, ws.h_keys, rmin, rmax, 7, tuple(range(n)))
        cc.run_pair_device(stack, "resident", o, zeros, zeros, True, ws)
        rc.launch_device(rws, ws.d_edges, ws.d_points, ws.d_npts, ws.d_rwin, ws.d_keys, n, config.RANSAC_TRIALS, 7,
                         config.RANSAC_INLIER_TOL_PX, config.CIRCLE_DRAW)
        ws.fetch_frame(n)
    one()
    reps = max(3, int(os.environ.get("GPU_CHECK_BATCH_FRAMES", "2048")) // B)
    t0 = time.perf_counter()
    for _ in range(reps):
        one()
    dt = (time.perf_counter() - t0) / reps
    run = {"batch_frames": B, "ms_per_batch": round(dt * 1e3, 3), "stereo_frames_per_s": round(B / dt, 1)}
    print(run)
    out["runs"].append(run)
json.dump(out, open(sys.argv[2], "w"), indent=1)
EOF

# 5. the CUDA k-NN at 100,000 trajectories -------------------------------------------------
step "CUDA k-NN at 100,000 trajectories" 120 "$TMPD/knn.log" "$PY" - "$OUTDIR/knn.json" <<'EOF'
import json, os, sys, time
import numpy as np
from throwcli.io.database import ReferenceDB
from throwcli.stages.knn import KnnMatcher
from throwcli.stages.knn_cuda import DeviceMatcher
rng = np.random.default_rng(3)
T, L = int(os.environ.get("GPU_CHECK_KNN_T", "100000")), 120
t = np.arange(L) / 110.0
v0 = rng.normal([-6.0, 0.0, 4.0], [0.8, 0.5, 0.8], (T, 3))
p0 = rng.normal([8.0, 0.0, 1.5], [0.3, 0.3, 0.2], (T, 3))
pos = p0[:, None, :] + v0[:, None, :] * t[None, :, None]
pos[:, :, 2] -= 0.5 * 9.81 * t[None, :] ** 2
lens = rng.integers(60, L + 1, T)
for i in range(T):
    pos[i, lens[i]:] = np.nan
db = ReferenceDB([f"r{i}" for i in range(T)], pos, lens)
obs = pos[123 % T, 5:25] + rng.normal(0, 0.003, (20, 3))
res = {"trajectories": T, "length": L, "observed": 20}
for name, m in (("cuda", DeviceMatcher(db, k=min(10, T))), ("cpu", KnnMatcher(db, k=min(10, T), max_observed=32))):
    m.match(obs)
    times = []
    for _ in range(5):
        t0 = time.perf_counter()
        r = m.match(obs)
        times.append(time.perf_counter() - t0)
    res[name] = {"ms_median": round(1e3 * float(np.median(times)), 3), "traj": r.traj.tolist(), "shift": r.shift.tolist()}
    print(name, res[name]["ms_median"], "ms")
res["same_matches"] = res["cuda"]["traj"] == res["cpu"]["traj"] and res["cuda"]["shift"] == res["cpu"]["shift"]
res["cpu_over_cuda"] = round(res["cpu"]["ms_median"] / res["cuda"]["ms_median"], 2)
json.dump(res, open(sys.argv[1], "w"), indent=1)
raise SystemExit(0 if res["same_matches"] else 1)
EOF

note "total $(( $(date +%s) - START )) s"
if [ $status -eq 0 ]; then note "GPU check PASSED"; else note "GPU check FAILED"; fi
exit $status
