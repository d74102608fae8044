"""Expert-labelled state-mode rollouts for the CPU teacher trainer (demonstrations and DAgger).

One rollout runs the task in state mode with a *learner* (a network policy, or nobody) and an
*expert* (a policy spec, by default the scripted singulate-and-grasp controller) side by side.
At every step the expert labels the observation with its mean action; the executed action is the
expert's with probability ``beta`` (per env and step), else the learner's, plus optional Gaussian
noise. The expert is told what was executed (``expert.executed(a)``: the scripted controller
integrates its own commands), so it keeps tracking the controllers' real targets and its labels
stay the corrections it would make from the visited state:

* ``beta = 1``, noise 0: plain demonstrations; ``beta = 1``, noise > 0: DART-style noisy
  demonstrations (executed = mean + noise, label = mean);
* ``beta < 1``: DAgger (Ross et al., 2011): states visited by the learner, labelled by the expert.
  With ``gate_labels`` a step is kept only if the expert drove every step of its episode so far
  (its hidden phase state then matches the trajectory) or the expert says its label holds on any
  state (``expert.state_determined()``, e.g. the scripted controller's lift servo): labels of a
  stateful expert on learner-driven states otherwise contradict its demonstrations.

An episode stops ``post_success_steps`` after its first success (nothing after the first success
counts for SR / AS) or at the episode limit. A round's steps are a :class:`LabelledSteps`, stored as
a ``weights_only``-loadable ``.pt`` file (:func:`save_steps`, :func:`load_steps`).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, fields

import gymnasium as gym
import torch

import dexsingrasp_ms.envs  # noqa: F401  (registers the tasks)
from dexsingrasp_ms.io_utils import load_torch_file, torch_save_atomic
from dexsingrasp_ms.tasks import env_id, normalize_task, uses_split

STEPS_FORMAT = "dexsingrasp_ms.rl.labelled_rollouts/1"


@dataclass
class LabelledSteps:
    """Flat labelled steps: ``obs`` (N, 168), expert ``label`` (N, 22), the ``episode`` (N,) each
    step belongs to (its reset seed), and per episode (E,): ``episode_seed``, ``episode_success``,
    ``episode_first_success`` (step of the first success, -1 when failed) and ``episode_beta``."""

    obs: torch.Tensor
    label: torch.Tensor
    episode: torch.Tensor
    episode_seed: torch.Tensor
    episode_success: torch.Tensor
    episode_first_success: torch.Tensor
    episode_beta: torch.Tensor

    def __len__(self) -> int:
        return int(self.obs.shape[0])

    @property
    def success_rate(self) -> float:
        return float(self.episode_success.float().mean()) if self.episode_success.numel() else 0.0

    @staticmethod
    def cat(parts: list[LabelledSteps]) -> LabelledSteps:
        if not parts:
            raise ValueError("no labelled steps to concatenate")
        return LabelledSteps(**{f.name: torch.cat([getattr(p, f.name) for p in parts]) for f in fields(LabelledSteps)})


def save_steps(path: str | os.PathLike, steps: LabelledSteps, meta: dict | None = None) -> None:
    """Write ``steps`` (and a JSON-able ``meta`` dict) atomically."""
    torch_save_atomic(dict(format=STEPS_FORMAT, meta=meta or {}, **vars(steps)), path)


def load_steps(path: str | os.PathLike) -> tuple[LabelledSteps, dict]:
    """Read a file written by :func:`save_steps`. Missing: FileNotFoundError naming it; corrupted or
    not a labelled-steps file: ValueError naming it."""
    d = load_torch_file(path, weights_only=True)
    names = [f.name for f in fields(LabelledSteps)]
    if d.get("format") != STEPS_FORMAT or any(k not in d for k in names):
        raise ValueError(f"{path} is not a labelled-steps file (format {d.get('format')!r}, expected {STEPS_FORMAT!r})")
    steps = LabelledSteps(**{k: d[k] for k in names})
    n = len(steps)
    if steps.label.shape[0] != n or steps.episode.shape[0] != n:
        raise ValueError(f"{path}: obs, label and episode have different lengths")
    return steps, d.get("meta", {})


def episode_stream_seed(base: int, episode_seed: int) -> int:
    """The seed of one episode's own RNG stream (coin and noise) in :func:`labelled_rollouts`."""
    return (int(base) * 1_000_003 + int(episode_seed)) % (2**63)


def make_rollout_env(task: str, env_kwargs: dict | None = None):
    """The raw state-mode CPU env rollouts run on (no rendering, no auto-reset; ``reward_mode="sparse"``:
    the rollouts read observations and success, so the env computes no reward terms)."""
    task = normalize_task(task)
    kwargs = dict(obs_mode="state", num_envs=1, sim_backend="physx_cpu", render_backend="none", reward_mode="sparse")
    if uses_split(task):
        kwargs["split"] = "train"
    kwargs.update(env_kwargs or {})
    return gym.make(env_id(task), **kwargs)


@torch.no_grad()
def labelled_rollouts(
    env,
    expert,
    seeds: list[int],
    learner=None,
    beta: float = 1.0,
    action_noise: float = 0.0,
    post_success_steps: int = 10,
    generator: torch.Generator | None = None,
    noisy_every: int = 1,
    progress=None,
    gate_labels: bool = False,
    episode_rng_seed: int | None = None,
    index_offset: int = 0,
) -> LabelledSteps:
    """Run one episode per seed (one env; ``env.reset(seed=s)``) and label every visited state.

    ``beta``: probability that a step executes the expert's action (1 without a learner).
    ``action_noise``: std of the Gaussian noise added to the executed action (then clipped), on
    the episodes whose index is a multiple of ``noisy_every`` (``noisy_every=2``: every other
    episode is clean). ``generator`` drives the beta coin and the noise, one stream through all the
    episodes; with ``episode_rng_seed`` instead each episode has its own stream, seeded by
    ``episode_rng_seed`` and its reset seed, so that any split of ``seeds`` over processes gives the
    same steps (``index_offset``: the index of ``seeds[0]`` in the whole list, for ``noisy_every``).
    ``gate_labels``: see the module docstring (needs ``expert.state_determined``)."""
    if not 0.0 <= beta <= 1.0:
        raise ValueError(f"beta must be in [0, 1], got {beta}")
    if learner is None and beta < 1.0:
        raise ValueError(f"beta={beta} < 1 needs a learner policy")
    if beta < 1.0 and not hasattr(expert, "executed"):
        raise ValueError(f"the expert {type(expert).__name__} cannot follow executed actions (no .executed)")
    if gate_labels and not hasattr(expert, "state_determined"):
        raise ValueError(f"gate_labels needs an expert with .state_determined(); {type(expert).__name__} has none")
    from mani_skill.utils.gym_utils import find_max_episode_steps_value

    from dexsingrasp_ms.policies.dexterity import adapt_to_env

    expert = adapt_to_env(expert, env)  # the full-hand expert on a lower-dexterity hand
    gen = generator if generator is not None else torch.Generator().manual_seed(0)
    max_steps = int(find_max_episode_steps_value(env))
    obs_all, label_all, ep_all = [], [], []
    success, first_success = [], []
    for i, seed in enumerate(seeds, start=index_offset):
        if episode_rng_seed is not None:
            gen = torch.Generator().manual_seed(episode_stream_seed(episode_rng_seed, int(seed)))
        obs, _ = env.reset(seed=int(seed))
        obs = torch.as_tensor(obs, dtype=torch.float32).reshape(1, -1)
        expert.reset()
        if learner is not None:
            learner.reset()
        noise = action_noise if (i % max(1, noisy_every) == 0) else 0.0
        first, stop_at, kept = -1, max_steps, 0
        expert_drove = True  # every executed step of this episode so far was the expert's
        for t in range(max_steps):
            label = torch.as_tensor(expert(obs), dtype=torch.float32).reshape(1, -1)
            action = label
            keep = True
            if beta < 1.0:
                mine = torch.as_tensor(learner(obs), dtype=torch.float32).reshape(1, -1)
                use_expert = torch.rand(1, 1, generator=gen) < beta
                action = torch.where(use_expert, label, mine)
                if gate_labels:
                    keep = expert_drove or bool(expert.state_determined().reshape(-1)[0])
                expert_drove = expert_drove and bool(use_expert.all())
            if noise > 0:
                action = (action + noise * torch.randn(action.shape, generator=gen)).clamp(-1.0, 1.0)
            if (noise > 0 or beta < 1.0) and hasattr(expert, "executed"):
                expert.executed(action)
            if keep:
                obs_all.append(obs)
                label_all.append(label)
                kept += 1
            obs, _, _, _, info = env.step(action)
            obs = torch.as_tensor(obs, dtype=torch.float32).reshape(1, -1)
            if first < 0 and bool(torch.as_tensor(info["success"]).reshape(-1)[0]):
                first = t + 1
                stop_at = min(max_steps, t + 1 + post_success_steps)
            if t + 1 >= stop_at:
                break
        ep_all.append(torch.full((kept,), int(seed), dtype=torch.long))
        success.append(first >= 0)
        first_success.append(first)
        if progress is not None:
            progress(i + 1 - index_offset, len(seeds), sum(success))
    empty = (torch.zeros(0, env.unwrapped.single_observation_space.shape[-1]),
             torch.zeros(0, env.unwrapped.single_action_space.shape[-1]))
    return LabelledSteps(
        obs=torch.cat(obs_all) if obs_all else empty[0],
        label=torch.cat(label_all) if label_all else empty[1],
        episode=torch.cat(ep_all),
        episode_seed=torch.as_tensor(list(seeds), dtype=torch.long),
        episode_success=torch.as_tensor(success, dtype=torch.bool),
        episode_first_success=torch.as_tensor(first_success, dtype=torch.long),
        episode_beta=torch.full((len(seeds),), float(beta)),
    )
