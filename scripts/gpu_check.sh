#!/usr/bin/env bash
# GPU check for a lent CUDA machine (under 10 minutes in total):
#   1. env FPS of DexSinGrasp-D8 on physx_cuda with 1024 and 4096 envs (random actions);
#   2. 5 minutes of our PPO on DexSinGrasp-D4 with 4096 envs, then a 45 s --resume of that run.
# Logs (and the TensorBoard events) go to $OUT if set, else to ./gpu_check_out.
# Needs a CUDA build of torch in the Python it runs ($PYTHON, default .venv/bin/python).
# Usage: bash scripts/gpu_check.sh
set -uo pipefail
cd "$(dirname "${BASH_SOURCE[0]}")/.."
PY=${PYTHON:-.venv/bin/python}
OUT_DIR=${OUT:-gpu_check_out}
WORK=${GPU_CHECK_WORK:-/tmp/dexsingrasp_gpu_check}   # checkpoints stay here (large); logs go to OUT_DIR
mkdir -p "$OUT_DIR" "$WORK"
export MS_SKIP_ASSET_DOWNLOAD_PROMPT=1
SECONDS=0

{
  echo "== $(date -u +%FT%TZ)  $(hostname)"
  nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader 2>&1 || true
  "$PY" -c "import torch, sapien, mani_skill; print('torch', torch.__version__, 'cuda', torch.cuda.is_available(), \
'sapien', sapien.__version__, 'mani_skill', mani_skill.__version__)"
} 2>&1 | tee "$OUT_DIR/gpu_check.log"

# ---------------------------------------------------------------- 1. env FPS (one process per size)
for N in 1024 4096; do
  echo "== env FPS: DexSinGrasp-D8, physx_cuda, $N envs" | tee -a "$OUT_DIR/gpu_check.log"
  timeout 90 "$PY" - "$N" <<'EOF' 2>&1 | tee -a "$OUT_DIR/gpu_check.log" "$OUT_DIR/env_fps_$N.log"
import json, sys, time

import gymnasium as gym
import torch

import dexsingrasp_ms  # noqa: F401

n = int(sys.argv[1])
t0 = time.perf_counter()
env = gym.make("DexSinGrasp-D8", num_envs=n, obs_mode="state", sim_backend="physx_cuda", render_backend="none")
env.reset(seed=0)
created = time.perf_counter() - t0
low = torch.as_tensor(env.action_space.low, device="cuda")
high = torch.as_tensor(env.action_space.high, device="cuda")
def act():
    return low + (high - low) * torch.rand(n, low.shape[-1], device="cuda")
for _ in range(10):  # warm-up
    env.step(act())
torch.cuda.synchronize()
steps = 100
t0 = time.perf_counter()
for _ in range(steps):
    env.step(act())
torch.cuda.synchronize()
dt = time.perf_counter() - t0
result = dict(env="DexSinGrasp-D8", num_envs=n, create_s=round(created, 1), steps=steps,
              env_steps_per_s=round(n * steps / dt), ms_per_batched_step=round(1000 * dt / steps, 2),
              gpu_mem_gib=round(torch.cuda.max_memory_allocated() / 2**30, 2))
print(json.dumps(result))
EOF
done

# ---------------------------------------------------------------- 2. PPO on D-4, 4096 envs, 5 minutes
RUN="$WORK/ppo_d4"
rm -rf "$RUN"
echo "== PPO: DexSinGrasp-D4, physx_cuda, 4096 envs, 300 s (t=${SECONDS}s)" | tee -a "$OUT_DIR/gpu_check.log"
timeout 300 "$PY" scripts/train_ppo.py --env-id DexSinGrasp-D4 --sim-backend physx_cuda --num-envs 4096 \
  --iterations 100000 --checkpoint-every 20 --keep-checkpoints 0 --eval-every 50 --eval-episodes 64 \
  --run-dir "$RUN" --no-progress > "$OUT_DIR/ppo_d4.log" 2>&1
echo "train_ppo exit code $? (124 = stopped by the 300 s timeout, as planned)" | tee -a "$OUT_DIR/gpu_check.log"
echo "== PPO --resume for 45 s (t=${SECONDS}s)" | tee -a "$OUT_DIR/gpu_check.log"
timeout 45 "$PY" scripts/train_ppo.py --env-id DexSinGrasp-D4 --sim-backend physx_cuda --num-envs 4096 \
  --iterations 100000 --checkpoint-every 20 --keep-checkpoints 0 --eval-every 50 --eval-episodes 64 \
  --run-dir "$RUN" --no-progress --resume > "$OUT_DIR/ppo_d4_resume.log" 2>&1
echo "resume exit code $?" | tee -a "$OUT_DIR/gpu_check.log"
cp -r "$RUN/tb" "$OUT_DIR/ppo_d4_tb" 2>/dev/null || true

"$PY" - "$RUN" <<'EOF' 2>&1 | tee -a "$OUT_DIR/gpu_check.log"
import json, statistics, sys

from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

run = sys.argv[1]
ea = EventAccumulator(run + "/tb")
ea.Reload()
tags = ea.Tags()["scalars"]
def series(tag):
    return [e.value for e in ea.Scalars(tag)] if tag in tags else []
it_s = series("charts/iteration_seconds")
summary = dict(
    iterations_logged=len(it_s),
    iteration_s_median=round(statistics.median(it_s[2:] or it_s), 3) if it_s else None,
    fps_median=round(statistics.median(series("charts/fps")[2:] or [0])),
    collect_fps_median=round(statistics.median(series("charts/collect_fps")[2:] or [0])),
    last={t: round(series(t)[-1], 4) for t in ("charts/episode_return", "charts/success_rate", "charts/avg_steps",
                                               "charts/learning_rate", "losses/kl", "eval/success_rate",
                                               "eval/avg_steps") if series(t)},
)
try:
    import torch
    ck = torch.load(run + "/checkpoints/latest.pt", map_location="cpu", weights_only=True)
    summary["latest_checkpoint_iteration"] = ck["iteration"]
except Exception as e:  # noqa: BLE001
    summary["latest_checkpoint_iteration"] = f"unreadable: {e}"
print("PPO summary", json.dumps(summary))
EOF
echo "== done in ${SECONDS}s" | tee -a "$OUT_DIR/gpu_check.log"
