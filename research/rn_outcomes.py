"""Per-episode outcomes of a policy on an R-n task, beside each layout's neighbours: whether the target
was ever lifted (its highest centre), how far it slid, and which neighbours moved. What the notes on the
default palm's R-n teachers quote (docs/results.md, "R-n teachers").

    python research/rn_outcomes.py --task R4 --policy ckpt:checkpoints/teacher_R4.pt --seed 960000 --episodes 40
    python research/rn_outcomes.py --task R4 --policy topdown --env-kwargs '{"action_config": {"lock_rotation": true}}'

Prints one JSON line per episode, then a summary: successes, failures whose target never rose 1 cm (never
held), and failures that lifted and dropped it.
"""

from __future__ import annotations

import argparse
import json

import numpy as np
import torch

from dexsingrasp_ms import make_env_for
from dexsingrasp_ms.policies.specs import make_policy

REST_Z = 0.045  # a resting target's centre height (the 9 cm cube)


def run(task: str, spec: str, seed: int, episodes: int, env_kwargs: dict | None = None) -> list[dict]:
    policy = make_policy(spec, 1)
    if env_kwargs is not None:
        policy.env_kwargs = env_kwargs
    env = make_env_for(policy, task)
    u = env.unwrapped
    rows = []
    try:
        for i in range(episodes):
            obs, _ = env.reset(seed=seed + i)
            if hasattr(policy, "reset"):
                policy.reset()
            layout = u.layout_arrays()[0].cpu().numpy()  # target first; [x, y, yaw, type]
            t0, n0 = layout[0, :2].copy(), u.neighbour_positions()[0].cpu().numpy()
            max_z, success, steps = 0.0, False, 300
            for t in range(300):
                with torch.no_grad():
                    obs, _, term, trunc, info = env.step(policy(obs))
                max_z = max(max_z, float(u.target.pose.p[0, 2]))
                if bool(info["success"][0]):
                    success, steps = True, t + 1
                    break
                if bool(term[0]) or bool(trunc[0]):
                    break
            n1 = u.neighbour_positions()[0].cpu().numpy()
            neighbours = [
                dict(type=int(layout[k, 3]), dx=round(float(layout[k, 0] - t0[0]), 3),
                     dy=round(float(layout[k, 1] - t0[1]), 3), yaw=round(float(layout[k, 2]), 2),
                     moved=round(float(np.linalg.norm(n1[k - 1, :2] - n0[k - 1, :2])), 3))
                for k in range(1, layout.shape[0]) if layout[k, 3] >= 0
            ]  # fmt: skip
            slid = float(np.linalg.norm(u.target.pose.p[0, :2].cpu().numpy() - t0))
            rows.append(dict(seed=seed + i, success=success, steps=steps, max_z=round(max_z, 3),
                             target_slid=round(slid, 3), neighbours=neighbours))  # fmt: skip
            print(json.dumps(rows[-1]), flush=True)
    finally:
        env.close()
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--task", default="R4")
    ap.add_argument("--policy", default="ckpt:checkpoints/teacher_R4.pt")
    ap.add_argument("--seed", type=int, default=960000)
    ap.add_argument("--episodes", type=int, default=40)
    ap.add_argument("--env-kwargs", type=json.loads, default=None, help="the hand to run it on (default: its own)")
    args = ap.parse_args()
    rows = run(args.task, args.policy, args.seed, args.episodes, args.env_kwargs)
    failed = [r for r in rows if not r["success"]]
    never = sum(r["max_z"] < REST_Z + 0.01 for r in failed)
    print(f"{args.policy} on {args.task}: {len(rows) - len(failed)}/{len(rows)} solved; of the {len(failed)} failures "
          f"{never} never lifted the target 1 cm, {len(failed) - never} lifted and dropped it")  # fmt: skip


if __name__ == "__main__":
    main()
