"""Distil a vision-based student from teacher data by behaviour cloning (MSE to the mean action).

    python scripts/train_student.py --data outputs/teacher_data --encoder runs/encoder/encoder.pt \\
        --out runs/student                                  # MLP student, 200 epochs, AdamW 1e-4
    python scripts/train_student.py ... --network transformer    # the per-group token transformer
    python scripts/evaluate.py --policy student:runs/student/best.pt --tasks D4 D6 D8

Checkpoints: ``OUT/last.pt`` (every ``--checkpoint-every`` epochs; the same command resumes from it)
and ``OUT/best.pt`` (lowest validation MSE). Each embeds the frozen encoder, so it is all the
evaluator and the env (``student_encoder=PATH``) need.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import torch

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from dexsingrasp_ms.distill.bc import BCConfig, train_student  # noqa: E402
from dexsingrasp_ms.distill.trajectories import DatasetError  # noqa: E402


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", required=True, nargs="+", help="teacher-data folder(s) (scripts/collect_teacher_data.py)")
    p.add_argument("--encoder", required=True, help="encoder checkpoint (scripts/pretrain_encoder.py)")
    p.add_argument("--out", default=os.path.join("runs", "student"))
    p.add_argument("--epochs", type=int, default=BCConfig.epochs)
    p.add_argument("--batch-trajectories", type=int, default=BCConfig.batch_trajectories)
    p.add_argument("--lr", type=float, default=BCConfig.lr)
    p.add_argument("--weight-decay", type=float, default=BCConfig.weight_decay)
    p.add_argument("--network", default="mlp", choices=["mlp", "transformer"])
    p.add_argument("--val-fraction", type=float, default=BCConfig.val_fraction)
    p.add_argument("--checkpoint-every", type=int, default=BCConfig.checkpoint_every)
    p.add_argument("--max-trajectories", type=int, default=None)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", default="cpu")
    p.add_argument("--no-resume", action="store_true")
    p.add_argument("--no-progress", action="store_true")
    a = p.parse_args(argv)
    if a.device == "cpu" and (os.cpu_count() or 1) <= 2:
        torch.set_num_threads(1)
    cfg = BCConfig(
        epochs=a.epochs, batch_trajectories=a.batch_trajectories, lr=a.lr, weight_decay=a.weight_decay,
        network=a.network, val_fraction=a.val_fraction, seed=a.seed, checkpoint_every=a.checkpoint_every,
        max_trajectories=a.max_trajectories, device=a.device, progress=not a.no_progress,
    )  # fmt: skip
    try:
        summary = train_student(a.data, a.encoder, a.out, cfg, resume=not a.no_resume)
    except (DatasetError, FileNotFoundError, ValueError) as e:
        print(f"train_student.py: {e}", file=sys.stderr)
        return 2
    print(json.dumps(summary, indent=2, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
