"""Improve a behaviour-cloned teacher by reinforcement learning on the CPU (PPO from stable-baselines3, starting
from the clone: a residual on the frozen clone, or the clone's own actor; see dexsingrasp_ms/rl/finetune.py).

Examples::

    # a residual on the shipped D-4 clone, 1M env steps (about 40 minutes per 300k steps on one core)
    python scripts/finetune_teacher.py --init-from checkpoints/teacher_D4.pt --task D4 --run-dir runs/ft_D4
    # the clone's own actor instead
    python scripts/finetune_teacher.py --init-from checkpoints/teacher_D4.pt --task D4 --method finetune \\
        --learning-rate 3e-5 --run-dir runs/ft_D4_actor
    # an RL teacher (a residual file) trained further on another task: its clone, residual and critic carried on
    python scripts/finetune_teacher.py --init-from checkpoints/teacher_D8.pt --task Irregular --run-dir runs/ft_Irr
    # continue a killed run where it stopped
    python scripts/finetune_teacher.py --init-from checkpoints/teacher_D4.pt --task D4 --run-dir runs/ft_D4 --resume
    # curves
    tensorboard --logdir runs/ft_D4/tb

RUN_DIR/best.pt (best on the selection seeds) and RUN_DIR/final.pt are state-policy files:
``dexsingrasp_ms.rl.load_policy(path)`` and ``scripts/evaluate.py --policy ckpt:PATH`` read them.
"""

import tyro

from dexsingrasp_ms.rl.finetune import FinetuneConfig, finetune

if __name__ == "__main__":
    result = finetune(tyro.cli(FinetuneConfig, description=__doc__))
    print(f"done: {result['steps']} steps, best {result['best']} in {result['run_dir']}")
