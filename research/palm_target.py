"""The floating palm's translation target, rebuilt from one episode's 168-D observations.

The palm controller (``agents/controllers.PalmDeltaController``) starts its target at the palm's
position on reset and moves it by ``PALM_STEP * a`` a control step, clamped to the x / y / z joint
limits. The observation shows the palm's joint positions and the previous action, not that target,
although under load it runs 5-30 cm ahead of the palm (the press and drag force of its spring).
:class:`PalmTargetTracker` integrates it from the observations alone (exact to float rounding,
``tests/test_palm_target.py``), so a diagnosis or a policy input can use the target's lead over the palm.
"""

from __future__ import annotations

import torch

from dexsingrasp_ms.control import step_palm_target
from dexsingrasp_ms.envs.observation import OBS_CLIP, OBS_DIM, OBS_SLICES, unscale_joint_pos

_JOINT_POS, _PREV_ACTION, _TIME = OBS_SLICES["joint_pos"], OBS_SLICES["prev_action"], OBS_SLICES["time"]


class PalmTargetTracker:
    """Per env of a batch: the palm translation target, from the observations of every step since
    reset (a step-count feature of 0 starts an episode). ``lower`` / ``upper``: the palm x, y, z joint
    limits (3,), e.g. :meth:`for_env`."""

    def __init__(self, lower: torch.Tensor, upper: torch.Tensor):
        self.lower = torch.as_tensor(lower, dtype=torch.float32).reshape(3)
        self.upper = torch.as_tensor(upper, dtype=torch.float32).reshape(3)
        if not bool((self.upper > self.lower).all()):
            raise ValueError(f"palm joint limits must have lower < upper, got {self.lower} and {self.upper}")
        self.half_span = (self.upper - self.lower) / 2
        self.target: torch.Tensor | None = None

    @classmethod
    def for_env(cls, env) -> PalmTargetTracker:
        """The tracker of a floating-hand env (the limits of its first three joints)."""
        limits = env.unwrapped.agent.robot.get_qlimits()[0, :3].to(torch.float32).cpu()
        return cls(limits[:, 0], limits[:, 1])

    def reset(self) -> None:
        self.target = None

    def palm_position(self, obs: torch.Tensor) -> torch.Tensor:
        """(B, 3) palm x, y, z joint positions, un-scaled from the observation's [-1, 1]."""
        return unscale_joint_pos(obs[:, _JOINT_POS][:, :3], self.lower, self.half_span)

    def __call__(self, obs: torch.Tensor) -> torch.Tensor:
        """Advance by one observation (B, 168) and return the target's lead over the palm (B, 3), metres."""
        obs = torch.as_tensor(obs, dtype=torch.float32).reshape(-1, OBS_DIM)
        q = self.palm_position(obs)
        start = obs[:, _TIME][:, 0] == 0
        if self.target is None or self.target.shape != q.shape:
            self.target = q.clone()
        moved = step_palm_target(self.target, obs[:, _PREV_ACTION][:, :3], self.lower, self.upper)
        self.target = torch.where(start[:, None], q, moved)
        return self.target - q


def episode_leads(obs: torch.Tensor, episode: torch.Tensor, tracker: PalmTargetTracker) -> torch.Tensor:
    """(N, 3) leads of flat labelled steps (``LabelledSteps.obs`` / ``.episode``). Each episode's steps
    must be all of its steps from reset, in order (demonstrations and ungated rounds); a step-count
    feature that does not count 0, 1, 2, ... gives a ValueError naming the episode."""
    new = torch.ones(len(obs), dtype=torch.bool)
    new[1:] = episode[1:] != episode[:-1]
    index = torch.arange(len(obs))
    since_reset = index - torch.where(new, index, 0).cummax(0).values
    expected = since_reset.to(obs.dtype).clamp(max=OBS_CLIP)  # the step count a complete episode shows
    bad = (obs[:, _TIME][:, 0] - expected).abs() > 1e-4
    if bool(bad.any()):
        raise ValueError(f"episode {int(episode[bad.nonzero()[0, 0]])} is not complete from its reset: its palm target "
                         "cannot be rebuilt (a gated DAgger round drops steps)")
    tracker.reset()
    return torch.cat([tracker(obs[i : i + 1]) for i in range(len(obs))]) if len(obs) else torch.zeros(0, 3)
