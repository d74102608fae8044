"""Pre-train the point-cloud encoder as an autoencoder (Chamfer loss) on clouds of our tasks.

    python scripts/pretrain_encoder.py --data outputs/teacher_data --out runs/encoder/encoder.pt
    python scripts/pretrain_encoder.py --data outputs/teacher_data --out runs/encoder/encoder.pt --epochs 100  # resumes

The clouds are the teacher data's per-step clouds (``scripts/collect_teacher_data.py``), every
``--stride``-th step, at most ``--max-clouds``. The checkpoint is written atomically every epoch;
running the same command again continues from it up to ``--epochs``. The encoder is then frozen:
``scripts/train_student.py --encoder runs/encoder/encoder.pt``. Nothing is downloaded.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import torch

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from dexsingrasp_ms.distill.dataset import load_clouds  # noqa: E402
from dexsingrasp_ms.distill.pretrain import PretrainConfig, pretrain_autoencoder  # noqa: E402
from dexsingrasp_ms.distill.trajectories import DatasetError  # noqa: E402


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", required=True, nargs="+", help="teacher-data folder(s)")
    p.add_argument("--out", default=os.path.join("runs", "encoder", "encoder.pt"))
    p.add_argument("--epochs", type=int, default=PretrainConfig.epochs)
    p.add_argument("--batch-size", type=int, default=PretrainConfig.batch_size)
    p.add_argument("--lr", type=float, default=PretrainConfig.lr)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--stride", type=int, default=5, help="use every STRIDE-th step's cloud")
    p.add_argument("--max-clouds", type=int, default=20000)
    p.add_argument("--val-fraction", type=float, default=PretrainConfig.val_fraction)
    p.add_argument("--device", default="cpu")
    p.add_argument("--no-resume", action="store_true", help="start over even if --out exists")
    p.add_argument("--no-progress", action="store_true")
    a = p.parse_args(argv)
    torch.set_num_threads(1 if a.device == "cpu" and (os.cpu_count() or 1) <= 2 else torch.get_num_threads())
    try:
        clouds = load_clouds(a.data, max_clouds=a.max_clouds, stride=a.stride, seed=a.seed).to(a.device)
        print(f"[pretrain] {len(clouds)} clouds of {clouds.shape[1]} points from {a.data}")
        cfg = PretrainConfig(
            epochs=a.epochs, batch_size=a.batch_size, lr=a.lr, seed=a.seed, val_fraction=a.val_fraction
        )
        summary = pretrain_autoencoder(clouds, a.out, cfg, resume=not a.no_resume, progress=not a.no_progress)
    except (DatasetError, FileNotFoundError, ValueError) as e:
        print(f"pretrain_encoder.py: {e}", file=sys.stderr)
        return 2
    print(json.dumps(summary, indent=2, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
