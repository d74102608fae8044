"""Multi-Stage baseline: a pure-singulation policy (reward objective "singulation", trained on
D-8 by default) followed by the single-object grasp policy (SO, singulation term off); each env
switches to grasping once the mean target-neighbour distance exceeds 0.16 m (latched). Trains
both, then evaluates SR / AS on D-4/6/8 and R-4/6/8 (R-n skipped while their data is missing).

The defaults are a CPU smoke run (2 iterations per policy, 2 episodes per task). The paper's
budget, on a GPU::

    python baselines/multi_stage.py --run-dir runs/baselines/ms \\
        --sing.iterations 10000 --sing.num-envs 4096 --sing.sim-backend physx_cuda \\
        --sing.eval-every 100 --sing.eval-episodes 100 \\
        --grasp.iterations 10000 --grasp.num-envs 4096 --grasp.sim-backend physx_cuda \\
        --grasp.eval-every 100 --grasp.eval-episodes 100 \\
        --eval.episodes 100 --eval.num-envs 100 --eval.sim-backend physx_cuda --eval.device cuda

Reuse trained policies: ``--sing-checkpoint PATH`` / ``--grasp-checkpoint PATH`` (e.g. the
GraspReward-Only best.pt as the grasp policy). Results: RUN_DIR/results.{json,md}.
"""

import tyro

from dexsingrasp_ms.rl.baselines import MultiStageConfig, run_multi_stage

if __name__ == "__main__":
    run_multi_stage(tyro.cli(MultiStageConfig, description=__doc__))
