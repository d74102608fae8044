"""A small, self-contained evaluator for training and the baselines: success rate (SR) and average
steps (AS) over a fixed set of seeded episodes.

* SR: fraction of episodes in which the target reached the goal (``info["success"]``, latched).
* AS: mean over episodes of the steps taken until the first success, a failed episode counting as
  the episode limit (300).

Episodes run in rounds of ``num_envs`` parallel envs (``env_kwargs["num_envs"]``, default 1); round
``r`` resets with seeds ``seed + r * num_envs + j``, so a given (seed, num_envs) always gives the
same episodes. Episodes never reset early: a successful episode keeps running (success is latched)
until every env of its round has succeeded or the limit is reached.
"""

from __future__ import annotations

import math

import gymnasium as gym
import torch

import dexsingrasp_ms  # noqa: F401  (registers the tasks)

EVAL_ENV_DEFAULTS = dict(obs_mode="state", num_envs=1, sim_backend="physx_cpu", render_backend="none")


def make_eval_env(env_id: str, env_kwargs: dict | None = None):
    """The raw (no auto-reset) env :func:`rollout_metrics` runs on; build it once to reuse it.
    (Built inside ``fork_rng``: creating it does not move the caller's torch RNG.)"""
    with torch.random.fork_rng(devices=_cuda_devices()):
        return gym.make(env_id, **dict(EVAL_ENV_DEFAULTS, **(env_kwargs or {})))


def _cuda_devices() -> list[int]:
    return [torch.cuda.current_device()] if torch.cuda.is_available() else []


def rollout_metrics(
    env_id: str,
    policy,
    episodes: int = 100,
    seed: int = 0,
    env_kwargs: dict | None = None,
    env=None,
    success_key: str = "success",
) -> dict:
    """Run ``policy`` for ``episodes`` seeded episodes of ``env_id``; returns ``success_rate`` (0..1),
    ``avg_steps`` (AS), ``episodes`` and ``successes``. ``env``: reuse an env from
    :func:`make_eval_env` (then ``env_id`` / ``env_kwargs`` only label the call). ``success_key``:
    the info flag that counts as success (its first True; e.g. ``"singulation_success"``). The
    caller's RNG streams are left untouched."""
    from mani_skill.utils.gym_utils import find_max_episode_steps_value

    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    own_env = env is None
    if own_env:
        env = make_eval_env(env_id, env_kwargs)
    try:
        base = env.unwrapped
        n = base.num_envs
        max_steps = int(find_max_episode_steps_value(env))
        steps_all: list[torch.Tensor] = []
        success_all: list[torch.Tensor] = []
        with torch.random.fork_rng(devices=_cuda_devices()), torch.no_grad():
            for r in range(math.ceil(episodes / n)):
                seeds = [seed + r * n + j for j in range(n)]
                obs, _ = env.reset(seed=seeds if n > 1 else seeds[0])
                policy.reset()
                first = torch.full((n,), -1, dtype=torch.long)
                for t in range(max_steps):
                    obs, _, _, _, info = env.step(policy(obs))
                    succ = torch.as_tensor(info[success_key]).reshape(n).cpu().bool()
                    first = torch.where((first < 0) & succ, torch.full_like(first, t + 1), first)
                    if bool((first >= 0).all()):
                        break
                keep = min(n, episodes - r * n)
                ok = first[:keep] >= 0
                success_all.append(ok)
                steps_all.append(torch.where(ok, first[:keep], torch.full_like(first[:keep], max_steps)).float())
        success = torch.cat(success_all)
        steps = torch.cat(steps_all)
        return dict(
            success_rate=float(success.float().mean()),
            avg_steps=float(steps.mean()),
            episodes=int(success.numel()),
            successes=int(success.sum()),
        )
    finally:
        if own_env:
            env.close()
