"""Strip a training checkpoint to its policy (no optimizer / RNG state) for shipping under checkpoints/.

    python scripts/export_checkpoint.py runs/cur_teacher/01_D4/checkpoints/best.pt checkpoints/teacher_D4.pt \\
        --command "python scripts/train_curriculum.py --algo teacher --run-dir runs/cur_teacher"
    # a policy made on one task, shipped for another it solves best (the manifest lists it under --task)
    python scripts/export_checkpoint.py runs/faithful_D6/checkpoints/best.pt checkpoints/teacher_R6.pt --task R6 \\
        --command "the D-6 clone, shipped for R-6: ..."
"""

import argparse

from dexsingrasp_ms.policies.checkpoint import export_policy
from dexsingrasp_ms.tasks import normalize_task

if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("src")
    ap.add_argument("dst")
    ap.add_argument("--command", default=None, help="the command that trained it (stored in the file)")
    ap.add_argument("--task", default=None, help="the task the file ships for, where it is not the one it was made on")
    args = ap.parse_args()
    extra = {"command": args.command} if args.command else {}
    if args.task:
        try:
            extra["task"] = normalize_task(args.task)
        except (KeyError, ValueError) as e:
            ap.error(f"--task {args.task!r}: {e}")
    print(f"wrote {export_policy(args.src, args.dst, **extra)}")
