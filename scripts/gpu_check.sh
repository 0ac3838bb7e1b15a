#!/usr/bin/env bash
# GPU check for the CUDA backend (numba-cuda), to run on a machine with an NVIDIA GPU.
#
#   bash scripts/gpu_check.sh [FLIGHT] [REPEAT]
#
# 1. prints the GPU (nvidia-smi) and the numba-cuda view of it;
# 2. runs tests/test_cuda_sim.py on the real GPU (THROWCLI_CUDA_TEST_MODE=gpu: no simulator;
#    every CUDA stage must equal the CPU stage bit for bit);
# 3. times `throwcli bench FLIGHT` with --backend cuda and --backend cpu and prints both
#    summaries side by side.
# Uses only what is installed (numba, numba-cuda, opencv, typer, rich, pandas, ...); the
# repository is put on PYTHONPATH instead of being installed. Budget: about 5 minutes.
set -u -o pipefail

cd "$(dirname "$0")/.."
REPO=$(pwd)
FLIGHT=${1:-flights/sample_plain}
REPEAT=${2:-3}
PY=${PYTHON:-}
if [ -z "$PY" ]; then
    if [ -x "$REPO/.venv/bin/python" ]; then PY="$REPO/.venv/bin/python"; else PY=$(command -v python3 || command -v python); fi
fi
export PYTHONPATH="$REPO${PYTHONPATH:+:$PYTHONPATH}"
unset NUMBA_ENABLE_CUDASIM
OUT=${OUT:-$REPO/results/gpu_check}
mkdir -p "$OUT"
status=0

echo "== GPU"
if command -v nvidia-smi >/dev/null 2>&1; then
    nvidia-smi --query-gpu=name,driver_version,memory.total,compute_cap --format=csv,noheader || nvidia-smi -L
else
    echo "nvidia-smi not found"
fi
timeout 120 "$PY" - <<'EOF' || status=1
from numba import cuda
ok = cuda.is_available()
print("numba-cuda sees a GPU:", ok)
if ok:
    d = cuda.get_current_device()
    print("device:", d.name.decode() if isinstance(d.name, bytes) else d.name, "cc", d.compute_capability)
else:
    raise SystemExit("no usable GPU for numba-cuda")
EOF
[ $status -eq 0 ] || { echo "GPU check FAILED: no usable GPU"; exit 1; }

echo "== CUDA == CPU tests on the GPU"
THROWCLI_CUDA_TEST_MODE=gpu timeout 200 "$PY" -m pytest -q -p no:cacheprovider tests/test_cuda_sim.py || status=1

echo "== bench $FLIGHT (repeat $REPEAT)"
if [ ! -d "$FLIGHT" ]; then
    echo "flight $FLIGHT not found (make it with: $PY -m throwcli simulate flights)"
    status=1
else
    for B in cuda cpu; do
        echo "-- backend $B"
        timeout 120 "$PY" -m throwcli bench "$FLIGHT" --backend "$B" --repeat "$REPEAT" --warmup 1 --no-plots --out "$OUT/$B" || status=1
    done
    timeout 60 "$PY" - "$OUT" <<'EOF' || status=1
import sys
from pathlib import Path
import pandas as pd
out = Path(sys.argv[1])
frames = []
for b in ("cuda", "cpu"):
    f = out / b / "timings.csv"
    if f.exists():
        frames.append(pd.read_csv(f))
    else:
        print(f"missing {f}")
if frames:
    t = pd.concat(frames)
    med = t.groupby(["stage", "backend"])["ms"].median().unstack("backend")
    print("median ms per frame and stage:")
    print(med.round(3).to_string())
    if {"cpu", "cuda"} <= set(med.columns):
        print("cpu / cuda ratio:")
        print((med["cpu"] / med["cuda"]).round(2).to_string())
EOF
fi

if [ $status -eq 0 ]; then echo "GPU check PASSED"; else echo "GPU check FAILED"; fi
exit $status
