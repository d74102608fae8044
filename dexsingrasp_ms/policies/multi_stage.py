"""The Multi-Stage baseline's policy: a singulation policy until the target is singulated, then a
single-object grasp policy.

Each step, per env, the grasp policy acts where the mean target-neighbour centre distance
(``obs[:, OBS_SLICES["singulation_dist"]]``, averaged over its non-zero entries, i.e. over the
neighbours that exist) exceeds ``threshold`` (0.16 m), and the singulation policy elsewhere: not
latched, as the original (a neighbour that closes in again hands the env back to singulation).
``latched=True`` keeps an env with the grasp policy from its first switch until ``reset``. A scene
without neighbours (all entries zero) counts as singulated and goes to the grasp policy at once.

Both stages run on one env, so they must be made on one hand: the policy's ``env_kwargs`` are theirs
(ValueError naming both where they differ).
"""

from __future__ import annotations

import torch

from dexsingrasp_ms.envs.observation import OBS_SLICES
from dexsingrasp_ms.hand_options import hand_of_options


def mean_neighbour_distance(obs: torch.Tensor) -> torch.Tensor:
    """(B,) mean of the non-zero singulation distances; +inf where there is no neighbour."""
    d = obs[:, OBS_SLICES["singulation_dist"]]
    present = d != 0
    count = present.sum(-1)
    total = torch.where(present, d, torch.zeros_like(d)).sum(-1)
    return torch.where(count > 0, total / count.clamp(min=1), torch.full_like(total, float("inf")))


class MultiStagePolicy:
    """Batched: ``sing`` and ``grasp`` follow the policy interface (``reset(env_idx=None)``,
    ``__call__(obs) -> action``); both are called every step on the whole batch, so their own
    per-env state stays consistent, and each env's action is taken from its current stage."""

    def __init__(self, sing, grasp, threshold: float = 0.16, latched: bool = False):
        self.sing, self.grasp, self.threshold, self.latched = sing, grasp, float(threshold), bool(latched)
        hands = [dict(getattr(p, "env_kwargs", None) or {}) for p in (sing, grasp)]
        if hand_of_options(hands[0]) != hand_of_options(hands[1]):
            raise ValueError(f"the singulation policy was made on the hand {hands[0]}, the grasp policy on {hands[1]}")
        self.env_kwargs = hands[0]
        self.obs_dim = getattr(sing, "obs_dim", None)
        self.act_dim = getattr(sing, "act_dim", None)
        self.switched: torch.Tensor | None = None  # (B,) bool; sized at the first call

    def reset(self, env_idx=None) -> None:
        if env_idx is None:
            self.switched = None
        elif self.switched is not None:
            self.switched[torch.as_tensor(env_idx, device=self.switched.device)] = False
        self.sing.reset(env_idx)
        self.grasp.reset(env_idx)

    def criterion(self, obs: torch.Tensor) -> torch.Tensor:
        """(B,) bool: the switching condition on this observation alone (not latched)."""
        return mean_neighbour_distance(obs) > self.threshold

    @torch.no_grad()
    def __call__(self, obs) -> torch.Tensor:
        obs = torch.as_tensor(obs)
        if self.switched is None or self.switched.shape[0] != obs.shape[0]:
            self.switched = torch.zeros(obs.shape[0], dtype=torch.bool, device=obs.device)
        now = self.criterion(obs).to(self.switched.device)
        self.switched = self.switched | now if self.latched else now
        a_sing = torch.as_tensor(self.sing(obs)).to(obs.device)
        a_grasp = torch.as_tensor(self.grasp(obs)).to(obs.device)
        return torch.where(self.switched.to(obs.device)[:, None], a_grasp, a_sing)
