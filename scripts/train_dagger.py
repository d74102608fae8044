"""Distil the point-cloud student from the learned teachers by DAgger (see
dexsingrasp_ms/distill/dagger.py for the method and the run layout).

Examples::

    # D-4, D-6 and D-8 (1 : 2 : 2, the paper's shares), each labelled by its own shipped teacher:
    # round 0 = 160 noisy teacher episodes, then 3 rounds of 120 student-driven episodes (beta 0.5, 0, 0)
    python scripts/train_dagger.py --out-dir runs/student
    # killed? the same command resumes (finished chunks, the encoder and round students are kept)
    python scripts/train_dagger.py --out-dir runs/student
    # evaluate the result on the test seeds
    python scripts/evaluate.py --policy student:runs/student/student.pt --tasks D4 D8
    # the R-n student: R-4 / R-6 / R-8 (1 : 2 : 2, the paper's shares) labelled by the shipped R-n teachers,
    # on their palm with the rotation action; the encoder of checkpoints/student.pt
    python scripts/train_dagger.py --preset random --out-dir runs/student_R

The student (RUN/student.pt) embeds its frozen encoder: ``student:PATH`` is all the evaluator needs.
A preset only sets defaults: every option still overrides it (``--preset random --rounds 3``).
"""

import argparse
import os
import sys

import torch
import tyro

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from dexsingrasp_ms.distill.dagger import PRESETS, train_dagger  # noqa: E402

if __name__ == "__main__":
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--preset", choices=sorted(PRESETS), default="dense")
    known, rest = pre.parse_known_args()
    cfg = tyro.cli(type(PRESETS[known.preset]), default=PRESETS[known.preset], args=rest, description=__doc__)
    if (os.cpu_count() or 1) <= 2:
        torch.set_num_threads(1)
    result = train_dagger(cfg)
    for h in result["history"]:
        print(
            f"round {h['round']}: beta {h['beta']:g}, {h['episodes']} episodes, {h['labelled_steps']} steps, "
            f"rollout SR {100 * h['rollout_sr']:.0f}%"
        )
    print(f"student: {result['student']}")
