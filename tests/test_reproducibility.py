"""Same seed, same episode, whatever ran before (physx_cpu): seed A after seed B equals seed A in a
fresh env, for 100 steps of a fixed policy, on every task."""

from __future__ import annotations

import gymnasium as gym
import pytest
import torch

import dexsingrasp_ms  # noqa: F401
from dexsingrasp_ms.policies import SingulateGraspPolicy

TASKS = ["SO", "D4", "D6", "D8", "R4", "R6", "R8", "Irregular"]


def make(task: str, **kw):
    return gym.make(f"DexSinGrasp-{task}", obs_mode="state", render_backend="none", sim_backend="physx_cpu", **kw)


def rollout(env, seed: int, steps: int = 100) -> torch.Tensor:
    obs, _ = env.reset(seed=seed)
    policy = SingulateGraspPolicy(1)
    policy.reset()
    out = [obs]
    for _ in range(steps):
        obs, *_ = env.step(policy(obs))
        out.append(obs)
    return torch.cat(out)


@pytest.mark.parametrize("task", TASKS)
def test_seed_after_another_episode_equals_fresh(task):
    env = make(task)
    try:
        fresh = rollout(env, 7)
    finally:
        env.close()
    env = make(task)
    try:
        rollout(env, 3)
        again = rollout(env, 7)
    finally:
        env.close()
    assert torch.equal(fresh, again)


def test_pose_only_resets_are_history_dependent():
    """Why the seeded reset rebuilds: without it (``rebuild_on_seeded_reset=False``) the same seed
    and actions after another episode match only until the fingers touch the cubes (D-6, seeds 7
    after 3: bitwise equal for 8 steps, then apart)."""
    env = make("D6")
    try:
        fresh = rollout(env, 7, 30)
    finally:
        env.close()
    env = make("D6", rebuild_on_seeded_reset=False)
    try:
        rollout(env, 3)
        again = rollout(env, 7, 30)
    finally:
        env.close()
    assert torch.equal(fresh[:5], again[:5]) and not torch.equal(fresh, again)
