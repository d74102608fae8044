"""Actor-critic networks and the running observation normaliser.

* Actor and critic are separate MLPs (ELU), orthogonally initialised: hidden layers with gain
  sqrt(2), the actor's output layer with gain 0.01, the critic's with 1.0; biases zero.
* The action distribution is a diagonal Gaussian whose log-std is a learned, state-independent
  parameter (initial std ``init_std``).
* Observations pass through a running mean / std normaliser (buffers of the module, so they are
  saved with its ``state_dict``); it is updated by the trainer, never inside ``forward``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
from torch import nn
from torch.distributions import Normal


def mlp(in_dim: int, hidden: Sequence[int], out_dim: int, out_gain: float) -> nn.Sequential:
    """Linear-ELU stack with orthogonal init (gain sqrt 2), then a linear output layer (gain ``out_gain``)."""
    layers: list[nn.Module] = []
    last = in_dim
    for width in hidden:
        layer = nn.Linear(last, width)
        nn.init.orthogonal_(layer.weight, math.sqrt(2.0))
        nn.init.zeros_(layer.bias)
        layers += [layer, nn.ELU()]
        last = width
    out = nn.Linear(last, out_dim)
    nn.init.orthogonal_(out.weight, out_gain)
    nn.init.zeros_(out.bias)
    layers.append(out)
    return nn.Sequential(*layers)


class RunningMeanStd(nn.Module):
    """Per-feature running mean and variance (float64), merged batch by batch (Chan et al.).

    Before the first update it is the identity (mean 0, variance 1), apart from the clip. Features
    whose variance is below ``min_var`` are only centred, not scaled."""

    def __init__(self, dim: int, clip: float = 5.0, epsilon: float = 1e-8, min_var: float = 1e-6):
        super().__init__()
        self.clip = clip
        self.epsilon = epsilon
        self.min_var = min_var
        self.register_buffer("mean", torch.zeros(dim, dtype=torch.float64))
        self.register_buffer("var", torch.ones(dim, dtype=torch.float64))
        self.register_buffer("count", torch.zeros((), dtype=torch.float64))

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        x = x.reshape(-1, self.mean.shape[0]).to(torch.float64)
        n = x.shape[0]
        if n == 0:
            return
        batch_mean = x.mean(0)
        batch_var = x.var(0, unbiased=False)
        total = self.count + n
        delta = batch_mean - self.mean
        new_mean = self.mean + delta * (n / total)
        m2 = self.var * self.count + batch_var * n + delta.pow(2) * (self.count * n / total)
        self.mean.copy_(new_mean)
        self.var.copy_(m2 / total)
        self.count.copy_(total)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        # A feature that (almost) never varied in training (std < 1 mm-ish, e.g. the neighbour
        # distances on the single-object task) keeps its scale instead of being blown up by 1/std.
        std = torch.where(self.var < self.min_var, torch.ones_like(self.var), torch.sqrt(self.var + self.epsilon))
        std = std.to(x.dtype)
        return ((x - self.mean.to(x.dtype)) / std).clamp(-self.clip, self.clip)


class ActorCritic(nn.Module):
    """Gaussian policy (actor MLP + learned log-std) and value function (critic MLP)."""

    def __init__(
        self,
        obs_dim: int,
        act_dim: int,
        actor_hidden: Sequence[int] = (1024, 1024, 512, 512),
        critic_hidden: Sequence[int] = (1024, 1024, 512, 512),
        init_std: float = 0.8,
        normalize_obs: bool = True,
        obs_norm_clip: float = 5.0,
        obs_norm_min_var: float = 1e-6,
    ):
        super().__init__()
        self.obs_dim, self.act_dim = int(obs_dim), int(act_dim)
        self.normalize_obs = normalize_obs
        self.obs_rms = RunningMeanStd(obs_dim, clip=obs_norm_clip, min_var=obs_norm_min_var)
        self.actor = mlp(obs_dim, actor_hidden, act_dim, out_gain=0.01)
        self.critic = mlp(obs_dim, critic_hidden, 1, out_gain=1.0)
        self.log_std = nn.Parameter(torch.full((act_dim,), math.log(init_std)))

    def normalize(self, obs: torch.Tensor) -> torch.Tensor:
        return self.obs_rms(obs) if self.normalize_obs else obs

    def value(self, obs: torch.Tensor) -> torch.Tensor:
        """(B,) state values."""
        return self.critic(self.normalize(obs)).squeeze(-1)

    def distribution(self, obs: torch.Tensor) -> Normal:
        mean = self.actor(self.normalize(obs))
        return Normal(mean, self.log_std.exp().expand_as(mean))

    def mean_action(self, obs: torch.Tensor) -> torch.Tensor:
        return self.actor(self.normalize(obs))


class ResidualActorCritic(nn.Module):
    """A frozen base policy (an :class:`ActorCritic`, e.g. a behaviour clone) plus a learned correction:
    the mean action is ``base.mean_action(obs) + scale * residual(base.normalize(obs))``.

    The residual MLP's output layer starts at zero, so before training the policy *is* the base. The
    critic reads the base's normalised observation too; the base's weights and normaliser never change
    (:meth:`base_parameters` are excluded from :meth:`trainable_parameters`). ``mean_action`` /
    ``distribution`` / ``value`` follow :class:`ActorCritic`'s interface, so a file of it loads as any
    state policy (:func:`dexsingrasp_ms.policies.state_policy.model_from_checkpoint`)."""

    def __init__(
        self,
        base: ActorCritic,
        residual_hidden: Sequence[int] = (256, 256),
        critic_hidden: Sequence[int] = (256, 256),
        scale: float = 0.5,
        init_std: float = 0.05,
    ):
        super().__init__()
        if scale <= 0:
            raise ValueError(f"residual scale must be > 0, got {scale}")
        if init_std <= 0:
            raise ValueError(f"init_std must be > 0, got {init_std}")
        self.base = base
        for p in self.base.parameters():
            p.requires_grad_(False)
        self.obs_dim, self.act_dim = base.obs_dim, base.act_dim
        self.scale = float(scale)
        self.residual = mlp(self.obs_dim, residual_hidden, self.act_dim, out_gain=0.0)
        self.critic = mlp(self.obs_dim, critic_hidden, 1, out_gain=1.0)
        self.log_std = nn.Parameter(torch.full((self.act_dim,), math.log(init_std)))

    def train(self, mode: bool = True):
        super().train(mode)
        self.base.eval()  # the base is fixed, whatever mode the rest is in
        return self

    def trainable_parameters(self) -> list[nn.Parameter]:
        return [*self.residual.parameters(), *self.critic.parameters(), self.log_std]

    def normalize(self, obs: torch.Tensor) -> torch.Tensor:
        return self.base.normalize(obs)

    def mean_action(self, obs: torch.Tensor) -> torch.Tensor:
        x = self.base.normalize(obs)
        with torch.no_grad():
            base = self.base.actor(x)
        return base + self.scale * self.residual(x)

    def distribution(self, obs: torch.Tensor) -> Normal:
        mean = self.mean_action(obs)
        return Normal(mean, self.log_std.exp().expand_as(mean))

    def value(self, obs: torch.Tensor) -> torch.Tensor:
        return self.critic(self.base.normalize(obs)).squeeze(-1)
