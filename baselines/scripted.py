"""Scripted baseline: the hand-written singulate-and-grasp controller, no training.

:class:`~dexsingrasp_ms.policies.SingulateGraspPolicy` tips the +x and -x neighbours of the target
over (pressing on their tops near the outer edge and dragging outward), then grasps the target top-down
and lifts it, acting only on the 168-D state observation. It shows that the tasks are solvable and
is a cheap teacher for the distillation pipeline.

Evaluates it (and, with ``--with-topdown``, the straight top-down grasp for comparison) through the
shared evaluator, so the numbers match ``scripts/evaluate.py --policy scripted``::

    python baselines/scripted.py                                   # SO, D-4/6/8, R-4/6/8, 100 episodes each
    python baselines/scripted.py --tasks D8 --episodes 10 --video 2 --with-topdown

Results: OUT/Scripted/{results.json, <task>.json, table.md, table.csv, table.png} (OUT defaults to
outputs/eval/scripted); with ``--with-topdown`` also OUT/TopDown/ and the merged OUT/table.*.
"""

from __future__ import annotations

import argparse
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from dexsingrasp_ms.eval.runner import DEFAULT_TASKS  # noqa: E402
from dexsingrasp_ms.policies import SingulateGraspParams, SingulateGraspPolicy  # noqa: E402,F401

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "scripts"))
import evaluate as evaluate_cli  # noqa: E402


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tasks", nargs="+", default=list(DEFAULT_TASKS))
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--seed-offset", type=int, default=0)
    p.add_argument("--video", type=int, default=0, metavar="N")
    p.add_argument("--with-topdown", action="store_true", help="also evaluate the straight top-down grasp")
    p.add_argument("--out", default=os.path.join("outputs", "eval", "scripted"))
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args(argv)
    cli = ["--policy", "scripted"] + (["--policy", "topdown"] if args.with_topdown else [])
    cli += ["--tasks", *args.tasks, "--episodes", str(args.episodes), "--seed-offset", str(args.seed_offset)]
    cli += ["--video", str(args.video), "--out", args.out] + (["--no-progress"] if args.no_progress else [])
    return evaluate_cli.main(cli)


if __name__ == "__main__":
    sys.exit(main())
