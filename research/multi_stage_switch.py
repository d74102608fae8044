"""How far the Multi-Stage baseline's singulation stage spreads the clutter: the largest mean
target-neighbour centre distance (the switch's quantity, threshold 0.16 m) that a singulation policy
reaches in an episode, per task, on selection seeds (900000+). Usage::

    python research/multi_stage_switch.py --spec scripted-singulation --episodes 10
"""

import argparse

import torch

from dexsingrasp_ms.hand_options import make_env_for
from dexsingrasp_ms.policies.multi_stage import mean_neighbour_distance
from dexsingrasp_ms.policies.specs import make_policy

ap = argparse.ArgumentParser()
ap.add_argument("--spec", default="scripted-singulation")
ap.add_argument("--tasks", nargs="+", default=["D4", "D6", "D8", "R4", "R6", "R8"])
ap.add_argument("--episodes", type=int, default=10)
ap.add_argument("--seed", type=int, default=900000)
args = ap.parse_args()
torch.set_num_threads(1)
policy = make_policy(args.spec, 1)
for task in args.tasks:
    env = make_env_for(policy, task, obs_mode="state", render_backend="none")
    start, best, over = [], [], 0
    for i in range(args.episodes):
        obs, _ = env.reset(seed=args.seed + i)
        policy.reset()
        d0 = float(mean_neighbour_distance(obs)[0])
        top = d0
        for _ in range(300):
            obs, *_ = env.step(policy(obs))
            top = max(top, float(mean_neighbour_distance(obs)[0]))
        start.append(d0)
        best.append(top)
        over += top > 0.16
    env.close()
    print(f"{task}: mean distance at start {sum(start) / len(start):.3f} m, largest in episode "
          f"{sum(best) / len(best):.3f} m (max {max(best):.3f}); above 0.16 m in {over}/{args.episodes}")
