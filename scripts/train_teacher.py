"""Train a state-based teacher on the CPU: expert demonstrations, then DAgger rounds
(see dexsingrasp_ms/rl/teacher.py for the method and the run layout).

Examples::

    # SO from scratch, then D-4 warm-started from it
    python scripts/train_teacher.py --env-id DexSinGrasp-SO --run-dir runs/teacher_so
    python scripts/train_teacher.py --env-id DexSinGrasp-D4 --run-dir runs/teacher_d4 \\
        --init-from runs/teacher_so/checkpoints/best.pt
    # continue a killed run where it stopped
    python scripts/train_teacher.py --env-id DexSinGrasp-D4 --run-dir runs/teacher_d4 --resume
    # 15 worker processes for the rollouts and evaluations (a 16-core workstation)
    python scripts/train_teacher.py --env-id DexSinGrasp-D4 --workers 15 --run-dir runs/teacher_d4_w15
    # RL fine-tuning of the trained clone: scripts/finetune_teacher.py (dexsingrasp_ms.rl.finetune)
    python scripts/finetune_teacher.py --init-from runs/teacher_d4/checkpoints/best.pt --task D4 --run-dir runs/ft_d4

The best checkpoint (RUN_DIR/checkpoints/best.pt) is a plain network on the 168-D state that
loads with ``dexsingrasp_ms.rl.load_policy`` and ``scripts/evaluate.py --policy ckpt:PATH``.
"""

import tyro

from dexsingrasp_ms.rl.teacher import TeacherConfig, train_teacher

if __name__ == "__main__":
    result = train_teacher(tyro.cli(TeacherConfig, description=__doc__))
    print(f"done: best {result.best} ({result.best_eval}); latest {result.latest}")
