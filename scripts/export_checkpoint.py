"""Strip a training checkpoint to its policy (no optimizer / RNG state) for shipping under checkpoints/.

    python scripts/export_checkpoint.py runs/cur_teacher/01_D4/checkpoints/best.pt checkpoints/teacher_D4.pt \\
        --command "python scripts/train_curriculum.py --algo teacher --run-dir runs/cur_teacher"
"""

import argparse

from dexsingrasp_ms.policies.checkpoint import export_policy

if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("src")
    ap.add_argument("dst")
    ap.add_argument("--command", default=None, help="the command that trained it (stored in the file)")
    args = ap.parse_args()
    extra = {"command": args.command} if args.command else {}
    print(f"wrote {export_policy(args.src, args.dst, **extra)}")
