"""The PPO pieces as small pure functions: GAE, the clipped losses, the Gaussian KL, the adaptive
learning rate, and the rollout storage."""

from __future__ import annotations

from dataclasses import dataclass

import torch


def compute_gae(
    rewards: torch.Tensor,
    values: torch.Tensor,
    dones: torch.Tensor,
    next_value: torch.Tensor,
    gamma: float,
    lam: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Generalised advantage estimation over a rollout of T steps and B envs.

    Args:
        rewards, values: (T, B); ``values[t]`` = V(obs_t).
        dones: (T, B), 1 where the episode ended with step t (its successor is a reset state, so
            nothing is bootstrapped across it; time-out bootstrapping goes into ``rewards``).
        next_value: (B,) V of the observation after the last step.
    Returns:
        advantages (T, B) and returns = advantages + values (T, B).
    """
    steps = rewards.shape[0]
    advantages = torch.zeros_like(rewards)
    last = torch.zeros_like(next_value)
    for t in reversed(range(steps)):
        not_done = 1.0 - dones[t].to(rewards.dtype)
        following = next_value if t == steps - 1 else values[t + 1]
        delta = rewards[t] + gamma * following * not_done - values[t]
        last = delta + gamma * lam * not_done * last
        advantages[t] = last
    return advantages, advantages + values


def clipped_policy_loss(
    new_logp: torch.Tensor, old_logp: torch.Tensor, advantages: torch.Tensor, clip_coef: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """PPO's clipped surrogate, as a loss to minimise: mean(max(-A r, -A clip(r, 1-c, 1+c))), with
    r = exp(new_logp - old_logp). Also returns the fraction of samples where the clip is active."""
    ratio = torch.exp(new_logp - old_logp)
    unclipped = -advantages * ratio
    clipped = -advantages * ratio.clamp(1.0 - clip_coef, 1.0 + clip_coef)
    clip_frac = ((ratio - 1.0).abs() > clip_coef).float().mean()
    return torch.maximum(unclipped, clipped).mean(), clip_frac


def value_loss(
    new_values: torch.Tensor,
    returns: torch.Tensor,
    old_values: torch.Tensor | None = None,
    clip_coef: float | None = None,
) -> torch.Tensor:
    """Mean squared error to the returns; with ``old_values`` and ``clip_coef`` the PPO clipped
    form mean(max((v - R)^2, (v_old + clip(v - v_old, -c, c) - R)^2))."""
    err = (new_values - returns).pow(2)
    if old_values is not None and clip_coef is not None:
        v_clipped = old_values + (new_values - old_values).clamp(-clip_coef, clip_coef)
        err = torch.maximum(err, (v_clipped - returns).pow(2))
    return err.mean()


def gaussian_kl(
    mu_old: torch.Tensor, std_old: torch.Tensor, mu_new: torch.Tensor, std_new: torch.Tensor
) -> torch.Tensor:
    """KL(old || new) of diagonal Gaussians, summed over the last (action) dim: (B,)."""
    kl = torch.log(std_new / std_old) + (std_old.pow(2) + (mu_old - mu_new).pow(2)) / (2.0 * std_new.pow(2)) - 0.5
    return kl.sum(-1)


def adapt_learning_rate(lr: float, kl: float, target: float, factor: float, lr_min: float, lr_max: float) -> float:
    """Adaptive schedule: divide by ``factor`` when kl > 2 target, multiply when kl < target / 2,
    keep otherwise; always within [lr_min, lr_max]."""
    if kl > 2.0 * target:
        lr = lr / factor
    elif kl < 0.5 * target:
        lr = lr * factor
    return min(max(lr, lr_min), lr_max)


def normalize(x: torch.Tensor, eps: float = 1e-8) -> torch.Tensor:
    """(x - mean) / (std + eps); a single element becomes 0."""
    if x.numel() < 2:
        return x - x.mean()
    return (x - x.mean()) / (x.std() + eps)


@dataclass
class Rollout:
    """Storage of one iteration's rollout, (T, B, ...) tensors on the training device."""

    obs: torch.Tensor
    actions: torch.Tensor
    logp: torch.Tensor
    values: torch.Tensor
    rewards: torch.Tensor
    dones: torch.Tensor
    mu: torch.Tensor
    std: torch.Tensor

    @classmethod
    def empty(cls, horizon: int, num_envs: int, obs_dim: int, act_dim: int, device) -> Rollout:
        def z(*shape):
            return torch.zeros(horizon, num_envs, *shape, device=device)

        return cls(z(obs_dim), z(act_dim), z(), z(), z(), z(), z(act_dim), z(act_dim))

    def flat(self, advantages: torch.Tensor, returns: torch.Tensor) -> dict[str, torch.Tensor]:
        """The batch as (T * B, ...) tensors, with advantages and returns."""
        fields = dict(vars(self), advantages=advantages, returns=returns)
        return {k: v.reshape(-1, *v.shape[2:]) for k, v in fields.items()}
