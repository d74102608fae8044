"""Scripted LEAP-hand policies, batched over envs, driven only by the 168-D state observation.

:class:`TopDownGraspPolicy` is the straight top-down close-and-lift: hover over the target with
the thumb swung under the palm, descend until the palm is just above the target's top, close the
fingers on the target's +x face and the thumb on its -x face, then lift slowly to the goal. It
never pushes neighbours aside, so in singulation-necessary clutter it cannot get its thumb and
fingers past the neighbours (a 2 cm fingertip does not fit a 1 cm gap) and fails.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from dexsingrasp_ms import control as ctl
from dexsingrasp_ms.envs.observation import OBS_SLICES
from dexsingrasp_ms.robot_description import HAND_JOINT_LIMITS

#: palm reference point minus palm_lower origin with the palm down (identity orientation)
PALM_POINT_OFFSET = torch.tensor(ctl.PALM_POINT_OFFSET)
_LIMITS = torch.tensor(HAND_JOINT_LIMITS, dtype=torch.float32)


def finger_action(qpos: torch.Tensor) -> torch.Tensor:
    """Finger actions in [-1, 1] (..., 16) that target the joint angles ``qpos`` (..., 16)."""
    lo, hi = _LIMITS[:, 0].to(qpos.device), _LIMITS[:, 1].to(qpos.device)
    return (2.0 * (qpos - lo) / (hi - lo) - 1.0).clamp(-1.0, 1.0)


@dataclass
class TopDownGraspParams:
    palm_offset_xy: tuple[float, float] = (0.0, 0.015)
    """palm_lower origin minus target centre (x, y) during the grasp."""
    hover_height: float = 0.25
    grasp_height: float = 0.135
    """palm_lower origin height above the table when closing (its grasp surface 1 cm above the cube)."""
    lift_height: float = 0.46
    mcp_flexion: float = 0.7
    pip_flexion: float = 1.2
    dip_flexion: float = 1.0
    thumb_swing: float = 1.6
    thumb_flexion: float = 1.0
    gain: float = 0.5
    lift_speed: float = 0.03
    hover_steps: int = 50
    descend_steps: int = 50
    close_steps: int = 50


class TopDownGraspPolicy:
    """Open-loop-in-phase, closed-loop-in-position top-down grasp; call ``reset`` at episode start."""

    def __init__(self, num_envs: int, params: TopDownGraspParams | None = None, device="cpu"):
        self.p = params or TopDownGraspParams()
        self.device = torch.device(device)
        self.t = torch.zeros(num_envs, dtype=torch.long, device=self.device)
        self.target_xy = torch.zeros(num_envs, 2, device=self.device)
        p = self.p
        q_open = torch.zeros(16)
        q_open[12] = p.thumb_swing
        q_close = q_open.clone()
        q_close[[1, 5, 9]] = p.mcp_flexion
        q_close[[2, 6, 10]] = p.pip_flexion
        q_close[[3, 7, 11]] = p.dip_flexion
        q_close[[14, 15]] = p.thumb_flexion
        self.open_action = finger_action(q_open).to(self.device)
        self.close_action = finger_action(q_close).to(self.device)

    def reset(self, env_idx: torch.Tensor | None = None):
        if env_idx is None:
            self.t[:] = 0
        else:
            self.t[env_idx] = 0

    def __call__(self, obs: torch.Tensor) -> torch.Tensor:
        obs = obs.to(self.device)
        p = self.p
        b = obs.shape[0]
        palm_origin = obs[:, OBS_SLICES["palm_pos"]] - PALM_POINT_OFFSET.to(self.device)
        target = obs[:, OBS_SLICES["object_pos"]]
        first = self.t == 0
        self.target_xy = torch.where(first[:, None], target[:, :2], self.target_xy)
        xy = self.target_xy + torch.tensor(p.palm_offset_xy, device=self.device)
        t = self.t
        t1, t2, t3 = p.hover_steps, p.hover_steps + p.descend_steps, p.hover_steps + p.descend_steps + p.close_steps
        z = torch.where(t < t1, p.hover_height, torch.where(t < t3, p.grasp_height, p.lift_height))
        z = torch.as_tensor(z, dtype=torch.float32, device=self.device)
        goal = torch.cat([xy, z[:, None]], dim=1)
        a_palm = ((goal - palm_origin) * p.gain / ctl.PALM_STEP).clamp(-1.0, 1.0)
        lifting = (t >= t3)[:, None]
        a_palm = torch.where(lifting, a_palm.clamp(-p.lift_speed, p.lift_speed), a_palm)
        closing = (t >= t2)[:, None]
        fingers = torch.where(closing, self.close_action.expand(b, 16), self.open_action.expand(b, 16))
        self.t = self.t + 1
        return torch.cat([a_palm, torch.zeros(b, 3, device=self.device), fingers], dim=1)


class ZeroPolicy:
    """All-zero actions: the palm target and the fingers stay where they are."""

    def __init__(self, num_envs: int, act_dim: int = 22, device="cpu"):
        self.num_envs, self.act_dim, self.device = num_envs, act_dim, torch.device(device)

    def reset(self, env_idx=None):
        pass

    def __call__(self, obs):
        obs = torch.as_tensor(obs)
        return torch.zeros(obs.shape[0], self.act_dim, device=obs.device)
