#!/usr/bin/env bash
# The prepared GPU check (benchmarks/README.md, "GPU check"): on a bare machine with CUDA, Python 3.12, torch and numpy, install
# the other dependencies from the wheels in benchmarks/gpu_wheels/, then time the updates on CUDA (both algorithms,
# both inputs) and a 20K-step TactileMNIST-v0 AppleCrossQ training on the paper's 5M-step schedule. Everything goes
# to one log, in under 8 minutes.
#
#   bash benchmarks/gpu_check.sh [LOG]                   # default LOG: $OUT/gpu_check.log, else ./gpu_check.log
#   GPU_CHECK_DEVICE=cpu bash benchmarks/gpu_check.sh    # every step on the CPU, shortened: tests the script
set -euo pipefail
cd "$(dirname "$0")/.."
root=$PWD
device=${GPU_CHECK_DEVICE:-cuda}
log=${1:-${OUT:-$root}/gpu_check.log}
prepared=$root/benchmarks/gpu_wheels
if [ "$device" = cuda ]; then seconds=8 env_steps=400 train_steps=20000; else seconds=2 env_steps=20 train_steps=400; fi
exec > >(tee "$log") 2>&1

echo "== gpu_check on $device, $(date -u '+%Y-%m-%d %H:%M UTC'), commit $(git rev-parse --short HEAD 2>/dev/null || echo '?')"
python3 -c 'import sys, torch; print("python", sys.version.split()[0], "| torch", torch.__version__, "| CUDA", torch.version.cuda, "| available:", torch.cuda.is_available())'
command -v nvidia-smi > /dev/null && nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader
grep -m1 "model name" /proc/cpuinfo || true
if [ "$device" = cuda ] && ! python3 -c 'import torch, sys; sys.exit(not torch.cuda.is_available())'; then
    echo "torch sees no CUDA device; GPU_CHECK_DEVICE=cpu runs the check on the CPU" >&2
    exit 1
fi

echo "== dependencies"
python3 -c 'import numpy' 2> /dev/null || { echo "numpy is missing: add its wheel to $prepared/wheels" >&2; exit 1; }
if ! python3 -c 'import gymnasium, stable_baselines3, sb3_contrib, trimesh, shapely, mapbox_earcut, cv2' 2> /dev/null; then
    if ! compgen -G "$prepared/wheels/*.whl" > /dev/null; then
        echo "no wheels in $prepared/wheels: download them first (README, 'GPU check')" >&2
        exit 1
    fi
    # --no-deps: the wheels are the complete set (their other requirements are imported only by plots and tools).
    python3 -m pip install --quiet --no-index --no-deps "$prepared"/wheels/*.whl
fi
python3 -c 'import gymnasium, stable_baselines3, sb3_contrib, cv2; print("gymnasium", gymnasium.__version__, "| SB3", stable_baselines3.__version__, "| sb3-contrib", sb3_contrib.__version__, "| OpenCV", cv2.__version__)'
export PYTHONPATH=$root${PYTHONPATH:+:$PYTHONPATH}
export APPLE_ENVS_CACHE=$prepared/cache  # the tactile objects, built beforehand (building needs scikit-image)

echo "== update throughput (fixed batch, then learn() at the final UTD)"
timeout 300 python3 benchmarks/update_throughput.py --devices "$device" --methods crossq sac --inputs glimpse tactile \
    --threads 1 --seconds "$seconds" --env-steps "$env_steps"

echo "== TactileMNIST-v0 AppleCrossQ, $train_steps env steps of the 5M-step schedule"
timeout 240 python3 - "$device" "$train_steps" << 'EOF'
import sys
import time

import apple_envs  # noqa: F401
from sb3_apple import AppleCrossQ
from sb3_apple.common.metrics import summarize_episode_metrics

device, steps = sys.argv[1], int(sys.argv[2])
model = AppleCrossQ("TactileMNIST-v0", device=device, seed=0, schedule_horizon=5_000_000,
                    learning_starts=min(5000, steps // 2))
start = time.perf_counter()
model.learn(steps)
seconds = time.perf_counter() - start
print(f"{model.num_timesteps} env steps in {seconds:.1f} s: {model.num_timesteps / seconds:.1f} env steps/s, "
      f"{model.n_critic_updates} critic updates ({model.n_critic_updates / seconds:.1f}/s over the whole run)")
summary = summarize_episode_metrics(list(model.episode_metrics))
print(f"training accuracy over the last {len(model.episode_metrics)} episodes: final {summary['accuracy_final']:.3f}, "
      f"average {summary['accuracy_avg']:.3f}")
EOF
echo "== done, $(date -u '+%H:%M UTC')"
