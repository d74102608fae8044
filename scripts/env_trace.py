"""Record, or check against a recording, every number the state-mode env produces.

A guard for speed work on the env: for each task and seed, a freshly built one-env physx_cpu env
runs ``--random`` steps of seeded random actions, then resets and runs ``--scripted`` steps of the
singulate-and-grasp policy; every step's observation, reward, success, reward terms and the
trainer/evaluator info keys are stored. ``--check`` replays the same and reports the largest
difference per quantity (a change that keeps the env's numbers shows 0, or ~1e-7 where a float
sum changed order).

    python scripts/env_trace.py --record /tmp/ref.pt
    python scripts/env_trace.py --check /tmp/ref.pt
"""

from __future__ import annotations

import argparse
import sys

import gymnasium as gym
import torch

import dexsingrasp_ms  # noqa: F401  (registers the envs)
from dexsingrasp_ms.policies import SingulateGraspPolicy

INFO_KEYS = ("success", "fail", "first_success_step", "elapsed_steps", "singulation_success")


def _flat(x) -> torch.Tensor:
    return torch.as_tensor(x).detach().reshape(-1).to(torch.float64).clone()


def _record_step(obs, reward, info) -> dict[str, torch.Tensor]:
    row = {"obs": _flat(obs), "reward": _flat(reward)}
    for k in INFO_KEYS:
        if k in info:
            row[k] = _flat(info[k])
    for k, v in info["reward_terms"].items():
        row[f"term/{k}"] = _flat(v)
    return row


def trace(env_id: str, seed: int, n_random: int, n_scripted: int) -> list[dict]:
    env = gym.make(env_id, obs_mode="state", num_envs=1, sim_backend="physx_cpu", render_backend="none")
    rows = []
    obs, info = env.reset(seed=seed)
    rows.append({"obs": _flat(obs)})
    gen = torch.Generator().manual_seed(1000 + seed)
    for _ in range(n_random):
        a = torch.rand(1, 22, generator=gen) * 2 - 1
        obs, reward, _, _, info = env.step(a)
        rows.append(_record_step(obs, reward, info))
    obs, info = env.reset(seed=seed + 1)
    rows.append({"obs": _flat(obs)})
    policy = SingulateGraspPolicy(1)
    for _ in range(n_scripted):
        obs, reward, _, _, info = env.step(policy(obs))
        rows.append(_record_step(obs, reward, info))
    env.close()
    return rows


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    group = parser.add_mutually_exclusive_group(required=True)
    group.add_argument("--record", metavar="PATH")
    group.add_argument("--check", metavar="PATH")
    parser.add_argument("--ids", nargs="+", default=["SO", "D4", "D8", "R4", "Irregular"])
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1])
    parser.add_argument("--random", type=int, default=120)
    parser.add_argument("--scripted", type=int, default=120)
    parser.add_argument("--tol", type=float, default=1e-6)
    args = parser.parse_args()
    torch.set_num_threads(1)
    runs = {}
    for suffix in args.ids:
        for seed in args.seeds:
            runs[f"{suffix}/{seed}"] = trace(f"DexSinGrasp-{suffix}", seed, args.random, args.scripted)
            print(f"traced {suffix} seed {seed}", file=sys.stderr, flush=True)
    if args.record:
        torch.save(runs, args.record)
        return
    ref = torch.load(args.check)
    worst = 0.0
    for name, rows in runs.items():
        if name not in ref:
            print(f"{name}: not in the recording")
            continue
        diffs: dict[str, float] = {}
        for i, (a, b) in enumerate(zip(rows, ref[name], strict=True)):
            if a.keys() != b.keys():
                raise SystemExit(f"{name} step {i}: keys differ: {sorted(a)} vs {sorted(b)}")
            for k in a:
                d = float((a[k] - b[k]).abs().max()) if a[k].numel() else 0.0
                diffs[k] = max(diffs.get(k, 0.0), d)
        m = max(diffs.values())
        worst = max(worst, m)
        bad = {k: v for k, v in diffs.items() if v > 0}
        print(f"{name}: max diff {m:.3g}" + (f"  nonzero: {bad}" if bad else ""))
    print(f"worst {worst:.3g}")
    sys.exit(0 if worst <= args.tol else 1)


if __name__ == "__main__":
    main()
