#!/usr/bin/env bash
# The GPU path, checked in one go (about 10 minutes on one GPU): a venv with `.[cuda12,test]`, the
# device JAX sees, the update and end-to-end throughput benchmarks of SimbaV2 and BRC at the
# paper's sizes (the `gpu` presets; short windows), a 20k-step training run, and a summary.
#
#   bash benchmarks/gpu_check.sh [OUT_DIR]          # default OUT_DIR: gpu_check/
#   GPU_CHECK_PYTHON=/path/to/python bash benchmarks/gpu_check.sh   # use an existing environment
#
# Every result is a file under OUT_DIR (JSON from the benchmarks, logs, the run directory) and
# OUT_DIR/summary.md. Without a visible GPU it stops at once with exit code 1.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
OUT="$(mkdir -p "${1:-gpu_check}" && cd "${1:-gpu_check}" && pwd)"
cd "$ROOT"

fail() { echo "gpu_check: $*" >&2; exit 1; }
step() { echo; echo "== $* ($(date -u +%H:%M:%S))"; }

step "GPU"
command -v nvidia-smi >/dev/null || fail "no GPU visible: nvidia-smi is not on PATH (install the NVIDIA driver or run on a GPU machine)"
nvidia-smi -L | tee "$OUT/nvidia-smi.txt" | grep -q GPU || fail "no GPU visible: nvidia-smi lists none"

if [[ -n "${GPU_CHECK_PYTHON:-}" ]]; then
    PY="$GPU_CHECK_PYTHON"
else
    step "venv with .[cuda12,test] in $OUT/venv"
    python3 -m venv "$OUT/venv"
    "$OUT/venv/bin/pip" install --quiet --upgrade pip
    "$OUT/venv/bin/pip" install --quiet ".[cuda12,test]" 2>&1 | tee "$OUT/pip.log" \
        || fail "pip install '.[cuda12,test]' failed (see $OUT/pip.log)"
    PY="$OUT/venv/bin/python"
fi

step "device JAX uses"
"$PY" -c "import jax; print(jax.__version__, jax.default_backend(), jax.devices())" | tee "$OUT/device.txt"
"$PY" -c "import jax, sys; sys.exit(jax.default_backend() != 'gpu')" \
    || fail "JAX does not see the GPU (backend $(cut -d' ' -f2 "$OUT/device.txt")): check the CUDA wheels in $OUT/pip.log"

export PYTHONPATH="$ROOT${PYTHONPATH:+:$PYTHONPATH}"
run() {  # run NAME CMD...: the command's output in OUT/NAME.log, stopped on the first failure
    local name="$1"; shift
    "$@" >"$OUT/$name.log" 2>&1 || { tail -20 "$OUT/$name.log" >&2; fail "$name failed (see $OUT/$name.log)"; }
    tail -3 "$OUT/$name.log"
}

step "SimbaV2 update throughput (paper size: critic 2 x 512, batch 256 and 256 + 256)"
run simbav2_update "$PY" benchmarks/update_throughput.py --preset gpu --seconds 4 --rounds 2 \
    --only baseline-256 rcrl-256+256 baseline-256-2q-loop baseline-256-2q-vmap --out "$OUT/simbav2_update.json"

step "BRC update throughput (paper size: critic 2 x 4096, actor 256, batch 2048 = 1024 + 1024)"
run brc_update "$PY" benchmarks/brc_update_throughput.py --batch 2048 --critic-width 4096 --critic-depth 2 \
    --actor-width 256 --seconds 4 --rounds 2 --only brc brc-mt brc-mt-arc brc-loop brc-vmap \
    --out "$OUT/brc_update.json"

step "SimbaV2 end-to-end throughput (cheetah-run, preset gpu, baseline vs RCRL-PRC)"
run simbav2_train_throughput "$PY" benchmarks/train_throughput.py --preset gpu --window 200 --rounds 4 \
    --json "$OUT/simbav2_train_throughput.json"

step "BRC end-to-end throughput (cheetah-run, preset gpu, baseline vs RCRL-PRC)"
run brc_train_throughput "$PY" benchmarks/train_throughput.py --agent brc --preset gpu --window 200 --rounds 4 \
    --json "$OUT/brc_train_throughput.json"

step "20k-step training run (SimbaV2+RCRL-PRC, cheetah-run, preset gpu)"
run train "$PY" -c "from rewardlang.cli import main; main()" train specs/dmc/cheetah_run.rew --family prc \
    --preset gpu --steps 20000 --eval-every 10000 --eval-episodes 5 --out "$OUT/run" --force

step "summary ($OUT/summary.md)"
"$PY" benchmarks/gpu_check_summary.py "$OUT" | tee "$OUT/summary.md"
