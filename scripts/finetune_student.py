"""Continue a trained student with its point-cloud encoder trained end to end (or frozen, the
control arm with the same budget); see dexsingrasp_ms/distill/finetune.py.

    R=runs/student/rounds
    # the shipped checkpoints/student.pt: the DAgger run's student (runs/student/student.pt) continued
    python scripts/finetune_student.py --data $R/round_000 $R/round_001 $R/round_002 $R/round_003 $R/round_004 \\
        --out runs/finetune/e2e.pt
    python scripts/finetune_student.py --data ... --no-end-to-end --out runs/finetune/frozen.pt
    python scripts/evaluate.py --policy student:runs/finetune/e2e.pt --tasks D4 D8 --split train \\
        --seed-offset 950000 --episodes 30          # dexsingrasp_ms.seeds.ROUTER_SELECTION
"""

import os
import sys

import torch
import tyro

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from dexsingrasp_ms.distill.finetune import FinetuneConfig, finetune_student  # noqa: E402

if __name__ == "__main__":
    cfg = tyro.cli(FinetuneConfig, description=__doc__)
    if (os.cpu_count() or 1) <= 2:
        torch.set_num_threads(1)
    finetune_student(cfg)
