"""Clutter-arrangement curriculum with our PPO: SO -> D-4 -> D-6 -> D-8 -> R-4 -> R-6 -> R-8, each
stage warm-started from the previous stage's best checkpoint; writes teacher_D8.pt and
teacher_R8.pt into --run-dir. Run the same command again to resume after an interruption.

Examples::

    # the paper's budget on a GPU (10k iterations per stage, 4096 envs)
    python scripts/train_curriculum.py --run-dir runs/curriculum \\
        --ppo.sim-backend physx_cuda --ppo.num-envs 4096
    # other orders, for the curriculum table
    python scripts/train_curriculum.py --order random-to-dense --run-dir runs/cur_r2d ...
    python scripts/train_curriculum.py --order scratch --run-dir runs/cur_scratch ...
    # the CPU teacher trainer (demonstrations, DAgger rounds; --stage-iterations sets a stage's rounds), dense stages
    python scripts/train_curriculum.py --algo teacher --stages SO D4 D6 D8 --run-dir runs/cur_teacher
    # per-stage budgets, dense stages only (e.g. before the R-n data exists)
    python scripts/train_curriculum.py --stages SO D4 D6 D8 --iterations 2000 --stage-iterations D8 4000
"""

import json

import tyro

from dexsingrasp_ms.rl.curriculum import CurriculumConfig, run_curriculum

if __name__ == "__main__":
    state = run_curriculum(tyro.cli(CurriculumConfig, description=__doc__))
    print(json.dumps({k: state[k] for k in ("completed", "teachers") if k in state}, indent=2))
