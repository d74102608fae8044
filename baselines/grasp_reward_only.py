"""GraspReward-Only baseline: train PPO on DexSinGrasp-SO with the singulation reward term off,
then evaluate SR / AS on D-4/6/8 and R-4/6/8 (R-n skipped while their data file is missing).

The defaults are a CPU smoke run (2 iterations, 2 episodes per task, a few minutes). The paper's
budget, on a GPU::

    python baselines/grasp_reward_only.py --run-dir runs/baselines/gro \\
        --ppo.iterations 10000 --ppo.num-envs 4096 --ppo.sim-backend physx_cuda \\
        --ppo.eval-every 100 --ppo.eval-episodes 100 \\
        --eval.episodes 100 --eval.num-envs 100 --eval.sim-backend physx_cuda --eval.device cuda

Evaluate an existing checkpoint only: ``--checkpoint PATH``. Results: RUN_DIR/results.{json,md}.
"""

import tyro

from dexsingrasp_ms.rl.baselines import GraspRewardOnlyConfig, run_grasp_reward_only

if __name__ == "__main__":
    run_grasp_reward_only(tyro.cli(GraspRewardOnlyConfig, description=__doc__))
