"""GraspReward-Only baseline: a policy trained on DexSinGrasp-SO only (grasp demonstrations, the
singulation reward term off), then evaluated SR / AS on D-4/6/8 and R-4/6/8, printed beside the
paper's numbers (its row of the dense and random tables).

The default is a meaningful CPU row: the CPU teacher trainer with the curriculum's SO-stage budget
(200 demonstrations, 3 DAgger rounds, 2 rollout workers; ~12 min on 2 cores), then 20 episodes per task (~5 min).
The shipped SO teacher was made by the same trainer and budget; evaluate it alone with::

    python baselines/grasp_reward_only.py --checkpoint checkpoints/teacher_SO.pt --eval.episodes 100

PPO instead (the paper's trainer; a 2-iteration smoke budget by default), the paper's budget on a GPU::

    python baselines/grasp_reward_only.py --algo ppo --run-dir runs/baselines/gro \\
        --ppo.iterations 10000 --ppo.num-envs 4096 --ppo.sim-backend physx_cuda \\
        --ppo.eval-every 100 --ppo.eval-episodes 100 \\
        --eval.episodes 100 --eval.num-envs 100 --eval.sim-backend physx_cuda --eval.device cuda

Results: RUN_DIR/results.json, RUN_DIR/table.{md,csv,png}.
"""

import tyro

from dexsingrasp_ms.rl.baselines import GraspRewardOnlyConfig, run_grasp_reward_only

if __name__ == "__main__":
    run_grasp_reward_only(tyro.cli(GraspRewardOnlyConfig, description=__doc__))
