"""One batched torch interface over the two ways of running several DexSinGrasp envs.

* :class:`ManiSkillBatchEnv`: one ManiSkill env holding all sub-scenes (``physx_cuda`` with
  thousands of envs, or ``physx_cpu`` with one), wrapped in ManiSkill's ``ManiSkillVectorEnv``.
* :class:`AsyncCPUEnvs`: several ``physx_cpu`` envs in worker processes (gymnasium's
  ``AsyncVectorEnv`` over ManiSkill's ``CPUGymWrapper``, ``forkserver`` context, same-step reset).

Both auto-reset finished envs in the same step and return :class:`Step` with torch tensors on the
training device: the next observation (reset states where an episode ended), the reward, the
termination / truncation flags, the true final observation of ended episodes (for time-out
bootstrapping), the step's reward terms (``info["reward_terms"]``, taken before any reset), and the
statistics of the episodes that ended (return, success, steps to success for the AS metric).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import gymnasium as gym
import numpy as np
import torch

import dexsingrasp_ms.envs  # noqa: F401  (registers the tasks)

DEFAULT_ENV_KWARGS = dict(obs_mode="state", render_backend="none")


@dataclass
class Step:
    obs: torch.Tensor
    reward: torch.Tensor
    terminated: torch.Tensor
    truncated: torch.Tensor
    final_obs: torch.Tensor | None
    """(B, D): the observation that ended each episode (rows of unfinished envs: their next obs)"""
    reward_terms: dict[str, torch.Tensor]
    episodes: dict[str, torch.Tensor] | None
    """for the envs whose episode ended: ``return``, ``success`` (bool) and ``steps`` (first success
    step, or the episode limit on failure), each (E,); None when none ended"""


def episode_steps(success: torch.Tensor, first_success_step: torch.Tensor, max_steps: int) -> torch.Tensor:
    """Steps of an episode for the AS metric: the first success step, or ``max_steps`` on failure."""
    return torch.where(
        success, first_success_step.to(torch.float32), torch.full_like(success, max_steps, dtype=torch.float32)
    )


def _init_spaces(vec, num_envs: int, device) -> None:
    """Set the size, device, observation/action dims and action bounds of a vector env wrapper."""
    vec.num_envs = num_envs
    vec.device = torch.device(device)
    vec.obs_dim = int(np.prod(vec.env.single_observation_space.shape))
    vec.act_dim = int(np.prod(vec.env.single_action_space.shape))
    space = vec.env.single_action_space
    vec.action_low = torch.as_tensor(space.low, dtype=torch.float32, device=vec.device)
    vec.action_high = torch.as_tensor(space.high, dtype=torch.float32, device=vec.device)


class ManiSkillBatchEnv:
    """A single ManiSkill env with ``num_envs`` sub-scenes (GPU), or one CPU env."""

    def __init__(
        self, env_id: str, num_envs: int, sim_backend: str, env_kwargs: dict, ignore_terminations: bool, device
    ):
        from mani_skill.utils.gym_utils import find_max_episode_steps_value
        from mani_skill.vector.wrappers.gymnasium import ManiSkillVectorEnv

        kwargs = dict(DEFAULT_ENV_KWARGS, **env_kwargs)
        env = gym.make(env_id, num_envs=num_envs, sim_backend=sim_backend, **kwargs)
        self.max_episode_steps = int(find_max_episode_steps_value(env))
        self.env = ManiSkillVectorEnv(
            env, auto_reset=True, ignore_terminations=ignore_terminations, record_metrics=True
        )
        _init_spaces(self, num_envs, device)

    def _t(self, x, dtype=torch.float32) -> torch.Tensor:
        return torch.as_tensor(x).to(device=self.device, dtype=dtype).reshape(self.num_envs, -1).squeeze(-1)

    def reset(self, seed: int | None = None) -> torch.Tensor:
        obs, _ = self.env.reset(seed=seed)
        return self._t(obs).reshape(self.num_envs, -1)

    def step(self, action: torch.Tensor) -> Step:
        action = action.to(self.env.device)
        obs, reward, terminated, truncated, info = self.env.step(action)
        done = torch.logical_or(terminated, truncated)
        final_obs, step_info, episodes = None, info, None
        if "final_info" in info:  # some env ended: `final_info` holds the step's info of ALL envs
            step_info = info["final_info"]
            final_obs = self._t(info["final_observation"]).reshape(self.num_envs, -1)
            mask = done.to(self.env.device)
            success = step_info["success"][mask].to(self.device)
            episodes = dict(
                **{"return": step_info["episode"]["return"][mask].to(self.device, torch.float32)},
                success=success,
                steps=episode_steps(
                    success, step_info["first_success_step"][mask].to(self.device), self.max_episode_steps
                ),
            )
        terms = {k: self._t(v) for k, v in step_info.get("reward_terms", {}).items()}
        return Step(
            obs=self._t(obs).reshape(self.num_envs, -1),
            reward=self._t(reward),
            terminated=self._t(terminated, torch.bool),
            truncated=self._t(truncated, torch.bool),
            final_obs=final_obs,
            reward_terms=terms,
            episodes=episodes,
        )

    def close(self):
        self.env.close()


def _make_cpu_env(env_id: str, env_kwargs: dict, ignore_terminations: bool):
    """Worker-side constructor (module level so that it pickles for ``forkserver``; unpickling it
    imports this module, which registers the tasks in the worker)."""
    from mani_skill.utils.wrappers.gymnasium import CPUGymWrapper

    torch.set_num_threads(1)  # one env per process: more torch threads only contend for the cores
    kwargs = dict(DEFAULT_ENV_KWARGS, **env_kwargs)
    env = gym.make(env_id, num_envs=1, sim_backend="physx_cpu", **kwargs)
    return CPUGymWrapper(env, ignore_terminations=ignore_terminations, record_metrics=True)


class AsyncCPUEnvs:
    """``num_envs`` CPU envs in worker processes (needs an ``if __name__ == "__main__"`` guard)."""

    def __init__(self, env_id: str, num_envs: int, env_kwargs: dict, ignore_terminations: bool, device):
        from gymnasium.vector import AsyncVectorEnv, AutoresetMode

        fn = functools.partial(_make_cpu_env, env_id, env_kwargs, ignore_terminations)
        self.env = AsyncVectorEnv([fn] * num_envs, context="forkserver", autoreset_mode=AutoresetMode.SAME_STEP)
        probe = fn()  # episode limit and spaces, read once in this process
        from mani_skill.utils.gym_utils import find_max_episode_steps_value

        self.max_episode_steps = int(find_max_episode_steps_value(probe.env))
        probe.close()
        _init_spaces(self, num_envs, device)

    def _t(self, x, dtype=torch.float32) -> torch.Tensor:
        return torch.as_tensor(np.asarray(x)).to(device=self.device, dtype=dtype)

    def reset(self, seed: int | None = None) -> torch.Tensor:
        obs, _ = self.env.reset(seed=seed)
        return self._t(obs).reshape(self.num_envs, -1)

    def step(self, action: torch.Tensor) -> Step:
        obs, reward, terminated, truncated, info = self.env.step(action.detach().cpu().numpy())
        done = np.logical_or(terminated, truncated)
        final_obs, episodes = None, None
        raw_terms = info.get("reward_terms", {})
        terms = {k: np.asarray(v, dtype=np.float64) for k, v in raw_terms.items() if not k.startswith("_")}
        if done.any():
            fin = info["final_info"]
            rows = np.nonzero(done)[0]
            final = np.array(obs, dtype=np.float32, copy=True)
            for i in rows:
                final[i] = info["final_obs"][i]
            final_obs = self._t(final)
            for k in terms:  # the ended envs' terms are in final_info (their info now is the reset's)
                terms[k][rows] = np.asarray(fin["reward_terms"][k], dtype=np.float64)[rows]
            success = self._t(np.asarray(fin["success"])[rows], torch.bool)
            episodes = dict(
                **{"return": self._t(np.asarray(fin["episode"]["return"])[rows])},
                success=success,
                steps=episode_steps(
                    success, self._t(np.asarray(fin["first_success_step"])[rows]), self.max_episode_steps
                ),
            )
        return Step(
            obs=self._t(obs).reshape(self.num_envs, -1),
            reward=self._t(reward),
            terminated=self._t(terminated, torch.bool),
            truncated=self._t(truncated, torch.bool),
            final_obs=final_obs,
            reward_terms={k: self._t(v) for k, v in terms.items()},
            episodes=episodes,
        )

    def close(self):
        self.env.close()


def make_vec_env(
    env_id: str,
    num_envs: int = 1,
    sim_backend: str = "physx_cpu",
    env_kwargs: dict | None = None,
    ignore_terminations: bool = True,
    device="cpu",
):
    """The batched env for training: ManiSkill's own batching on the GPU or for one CPU env, worker
    processes for several CPU envs."""
    env_kwargs = dict(env_kwargs or {})
    for key in ("num_envs", "sim_backend"):
        if key in env_kwargs:
            raise ValueError(f"pass {key} as its own flag, not inside env_kwargs")
    if sim_backend in ("physx_cpu", "cpu") and num_envs > 1:
        return AsyncCPUEnvs(env_id, num_envs, env_kwargs, ignore_terminations, device)
    return ManiSkillBatchEnv(env_id, num_envs, sim_backend, env_kwargs, ignore_terminations, device)
