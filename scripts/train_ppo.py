"""Train a DexSinGrasp policy with our PPO (defaults: the reference hyperparameters).

Examples::

    # CPU, one env (what a laptop can do)
    python scripts/train_ppo.py --env-id DexSinGrasp-SO --iterations 2000 --run-dir runs/so_cpu
    # GPU, thousands of envs (the paper's scale: 10k iterations per task)
    python scripts/train_ppo.py --env-id DexSinGrasp-D4 --sim-backend physx_cuda --num-envs 4096 \\
        --run-dir runs/d4 --init-from runs/so/checkpoints/best.pt
    # continue a killed run where it stopped
    python scripts/train_ppo.py --env-id DexSinGrasp-D4 --sim-backend physx_cuda --num-envs 4096 \\
        --run-dir runs/d4 --resume
    # GraspReward-Only reward (singulation term off)
    python scripts/train_ppo.py --env-kwargs '{"reward_config": {"singulation": false}}'
    # data-parallel over processes (torch.distributed): 2 ranks here, 1 CPU env each ...
    torchrun --nproc_per_node 2 scripts/train_ppo.py --env-id DexSinGrasp-SO --run-dir runs/so_ddp
    # ... or 8 GPUs, 4096 envs each (each rank steps physx_cuda:LOCAL_RANK)
    torchrun --nproc_per_node 8 scripts/train_ppo.py --sim-backend physx_cuda --num-envs 4096 --run-dir runs/d4

Logs: ``tensorboard --logdir RUN_DIR/tb``. Checkpoints: ``RUN_DIR/checkpoints/{latest,best}.pt``.
"""

import os

import tyro

from dexsingrasp_ms.rl import PPOConfig, train

if __name__ == "__main__":  # the guard is needed for several CPU envs (worker processes)
    result = train(tyro.cli(PPOConfig, description=__doc__))
    if int(os.environ.get("RANK", "0")) == 0:  # (under torchrun: rank 0 holds the run's results)
        print(f"done: iteration {result.iteration}; best {result.best} ({result.best_eval}); latest {result.latest}")
