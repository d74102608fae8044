"""Multi-Stage baseline: a pure-singulation policy followed by the single-object grasp policy (SO,
singulation term off); each env switches to grasping once the mean target-neighbour distance
exceeds 0.16 m (latched). Evaluates SR / AS on D-4/6/8 and R-4/6/8 and prints the row beside the
paper's.

The default needs no training (~5 min on 2 cores, 20 episodes per task): the singulation stage is
the scripted controller's tipping stages (``--sing-spec scripted-singulation``, the demonstrator a
learned singulation policy would imitate, so an upper bound of it), the grasp stage the shipped
SO teacher (``--grasp-checkpoint checkpoints/teacher_SO.pt``, the GraspReward-Only policy).

Both stages trained by PPO instead (a 2-iteration smoke budget by default); the paper's budget on
a GPU::

    python baselines/multi_stage.py --run-dir runs/baselines/ms --sing-spec None --grasp-checkpoint None \\
        --sing.iterations 10000 --sing.num-envs 4096 --sing.sim-backend physx_cuda \\
        --sing.eval-every 100 --sing.eval-episodes 100 \\
        --grasp.iterations 10000 --grasp.num-envs 4096 --grasp.sim-backend physx_cuda \\
        --grasp.eval-every 100 --grasp.eval-episodes 100 \\
        --eval.episodes 100 --eval.num-envs 100 --eval.sim-backend physx_cuda --eval.device cuda

Results: RUN_DIR/results.json, RUN_DIR/table.{md,csv,png}.
"""

import tyro

from dexsingrasp_ms.rl.baselines import MultiStageConfig, run_multi_stage

if __name__ == "__main__":
    run_multi_stage(tyro.cli(MultiStageConfig, description=__doc__))
