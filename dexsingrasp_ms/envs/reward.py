"""The DexSinGrasp unified reward as pure batched torch functions.

Terms and weights follow the original implementation (``docs/reference_facts.md``, *Unified reward*):

* ``d_palm`` = min distance palm point -> target surface points, capped at 0.5.
* ``d_tips`` = sum over the 4 fingertip points of their min distance, capped at 3.
* ``d_joints`` = (5/21) * sum over the 21 hand points of their min distance, capped at 3.
* Holding once ``d_joints <= 0.20`` and ``d_palm <= 0.06``.
* Before holding: ``r = -2 d_palm - d_joints (+ r_sing)``.
* While holding: ``r = -d_joints - d_tips - 2 d_palm - 0.5 d_goal + (0.9 - 2 d_goal) + 2 r_lift
  + r_bonus (+ r_sing)`` with ``r_lift = 0.1 + 0.3 a_up`` until the target is lifted 0.19 m, then
  ``0.2 + (0.2 - d_goal)``, and ``r_bonus = 1 / (1 + 10 d_goal)`` once ``d_goal <= 0.05``.
* Singulation (``singulation_form="displacement"``, the code's): ``50 * clamp(min over neighbours
  of the neighbour's horizontal displacement from its start, 0, 0.02)`` (at most 1.0). The
  paper's table form (``"paper"``): ``50 * min over neighbours of ||p_target - p_i||``.

On the lifting term: the original code writes it ``0.1 - 0.3 a_z`` in its own action frame;
the paper's table writes ``+ a_z`` with ``a_z`` "palm translation along +z, corresponding to the
lifting motion", and the term exists to encourage lifting. We therefore define it on ``a_up``,
the palm action component that moves the palm up in our frame (our z action), so it rewards
lifting as both sources intend.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import torch

from dexsingrasp_ms.geometry import min_distances


@dataclass(frozen=True)
class RewardConfig:
    palm_weight: float = 2.0
    palm_cap: float = 0.5
    tips_cap: float = 3.0
    joints_scale: float = 5.0 / 21.0
    joints_cap: float = 3.0
    hold_joints_threshold: float = 0.20
    hold_palm_threshold: float = 0.06
    goal_dist_weight: float = 0.5
    goal_const: float = 0.9
    goal_weight: float = 2.0
    lift_weight: float = 2.0
    lift_const: float = 0.1
    lift_action_coef: float = 0.3
    lifted_height: float = 0.19
    lifted_const: float = 0.2
    lifted_goal_const: float = 0.2
    bonus_radius: float = 0.05
    bonus_scale: float = 10.0
    singulation: bool = True
    """False gives the GraspReward-Only baseline's reward."""
    singulation_form: str = "displacement"
    """``"displacement"`` (the original code's) or ``"paper"`` (the paper's table)."""
    singulation_weight: float = 50.0
    singulation_cap: float = 0.02
    max_reward: float = 4.0
    """Upper bound of the dense reward, used for ``normalized_dense``."""
    objective: str = "unified"
    """``"unified"`` (DexSinGrasp) or ``"singulation"`` (the Multi-Stage baseline's singulation stage)."""
    sing_push_weight: float = 15.0
    sing_bonus_weight: float = 50.0
    sing_bonus_min: float = 0.01
    sing_palm_radius: float = 0.03
    sing_success_min: float = 0.005

    def __post_init__(self):
        if self.singulation_form not in ("displacement", "paper"):
            raise ValueError(f"singulation_form must be 'displacement' or 'paper', got {self.singulation_form!r}")
        if self.objective not in ("unified", "singulation"):
            raise ValueError(f"objective must be 'unified' or 'singulation', got {self.objective!r}")

    def to_dict(self) -> dict:
        return asdict(self)


def hand_target_distances(
    palm_point: torch.Tensor,
    tip_points: torch.Tensor | None,
    hand_points: torch.Tensor,
    target_points: torch.Tensor,
    target_sq: torch.Tensor | None = None,
) -> dict[str, torch.Tensor]:
    """Per-point and aggregated hand-target distances.

    Args: palm_point (B, 3), tip_points (B, 4, 3), hand_points (B, 21, 3), target_points (B, P, 3),
    optionally their squared norms target_sq (B, P). ``tip_points`` None: the tips are the last four
    hand points (the env's 21 points end with the fingertips), whose distances are then read off the
    hand's instead of computed twice. Returns raw (uncapped) ``palm`` (B,), ``tips`` (B, 4) and
    ``hand`` (B, 21).
    """
    if tip_points is None:
        d = min_distances(torch.cat([palm_point[:, None], hand_points], dim=1), target_points, target_sq)
        return {"palm": d[:, 0], "tips": d[:, -4:], "hand": d[:, 1:]}
    queries = torch.cat([palm_point[:, None], tip_points, hand_points], dim=1)
    d = min_distances(queries, target_points, target_sq)
    return {"palm": d[:, 0], "tips": d[:, 1:5], "hand": d[:, 5:]}


def min_neighbour_displacement(
    neighbour_pos: torch.Tensor, neighbour_init_pos: torch.Tensor, neighbour_mask: torch.Tensor
) -> torch.Tensor:
    """min_s (B,): the smallest horizontal displacement of any active neighbour from its start
    (0 where a scene has no neighbours)."""
    value = (neighbour_pos[..., :2] - neighbour_init_pos[..., :2]).norm(dim=-1)
    value = torch.where(neighbour_mask, value, float("inf"))  # (scalar fills: no constant tensors per step)
    return value.amin(dim=1).nan_to_num(posinf=0.0)


def singulation_stage_reward(
    cfg: RewardConfig, d_palm_raw: torch.Tensor, d_hand_raw: torch.Tensor, min_s: torch.Tensor
):
    """The Multi-Stage baseline's pure-singulation reward and its success flag, batched:
    ``r = -2 d_palm - d_joints + 15 clamp(min_s, 0, 0.02) + (50 min_s if min_s >= 0.01 and d_palm <= 0.03)``;
    success when ``min_s >= 0.005`` and ``d_palm <= 0.03``."""
    d_palm = d_palm_raw.clamp(max=cfg.palm_cap)
    d_joints = (cfg.joints_scale * d_hand_raw.sum(-1)).clamp(max=cfg.joints_cap)
    near = d_palm <= cfg.sing_palm_radius
    bonus = torch.where((min_s >= cfg.sing_bonus_min) & near, cfg.sing_bonus_weight * min_s, torch.zeros_like(min_s))
    reward = -cfg.palm_weight * d_palm - d_joints + cfg.sing_push_weight * min_s.clamp(0.0, cfg.singulation_cap) + bonus
    return reward, (min_s >= cfg.sing_success_min) & near


def singulation_stage_success(cfg: RewardConfig, d_palm_raw: torch.Tensor, min_s: torch.Tensor) -> torch.Tensor:
    """The success flag of :func:`singulation_stage_reward` alone (for tasks that do not use its reward)."""
    return (min_s >= cfg.sing_success_min) & (d_palm_raw.clamp(max=cfg.palm_cap) <= cfg.sing_palm_radius)


def singulation_term(
    cfg: RewardConfig,
    target_pos: torch.Tensor,
    neighbour_pos: torch.Tensor,
    neighbour_init_pos: torch.Tensor,
    neighbour_mask: torch.Tensor,
    min_s: torch.Tensor | None = None,
) -> torch.Tensor:
    """r_sing (B,) over the active neighbours (mask (B, 8)); 0 where a scene has none.

    ``min_s``: :func:`min_neighbour_displacement` of the same arguments, if the caller has it.
    """
    if cfg.singulation_form == "displacement":
        if min_s is None:
            min_s = min_neighbour_displacement(neighbour_pos, neighbour_init_pos, neighbour_mask)
        m = min_s.clamp(0.0, cfg.singulation_cap)
    else:
        value = (neighbour_pos - target_pos[:, None]).norm(dim=-1)
        value = torch.where(neighbour_mask, value, torch.full_like(value, float("inf")))
        m = value.min(dim=1).values
        m = torch.where(torch.isfinite(m), m, torch.zeros_like(m))
    return cfg.singulation_weight * m


def unified_reward(
    cfg: RewardConfig,
    d_palm_raw: torch.Tensor,
    d_tips_raw: torch.Tensor,
    d_hand_raw: torch.Tensor,
    target_pos: torch.Tensor,
    target_init_pos: torch.Tensor,
    goal_pos: torch.Tensor,
    action_up: torch.Tensor,
    r_sing: torch.Tensor,
) -> dict[str, torch.Tensor]:
    """The unified reward and its terms, batched. Returns a dict with ``reward`` and every term (B,)."""
    d_palm = d_palm_raw.clamp(max=cfg.palm_cap)
    d_tips = d_tips_raw.sum(-1).clamp(max=cfg.tips_cap)
    d_joints = (cfg.joints_scale * d_hand_raw.sum(-1)).clamp(max=cfg.joints_cap)
    d_goal = (goal_pos - target_pos).norm(dim=-1)
    holding = (d_joints <= cfg.hold_joints_threshold) & (d_palm <= cfg.hold_palm_threshold)
    lifted = (target_pos[:, 2] - target_init_pos[:, 2]) >= cfg.lifted_height

    r_palm = -cfg.palm_weight * d_palm
    r_joints = -d_joints
    r_tips = -d_tips
    r_goal = -cfg.goal_dist_weight * d_goal + (cfg.goal_const - cfg.goal_weight * d_goal)
    r_lift = cfg.lift_weight * torch.where(
        lifted,
        cfg.lifted_const + (cfg.lifted_goal_const - d_goal),
        cfg.lift_const + cfg.lift_action_coef * action_up,
    )  # weighted once, for the sum and the reported term
    r_bonus = torch.where(d_goal <= cfg.bonus_radius, 1.0 / (1.0 + cfg.bonus_scale * d_goal), 0.0)
    if not cfg.singulation:
        r_sing = torch.zeros_like(r_sing)
    zero = 0.0  # torch.where fills with a scalar: no zero tensor per step
    approach = r_palm + r_joints + r_sing
    hold = r_joints + r_tips + r_palm + r_goal + r_lift + r_bonus + r_sing
    reward = torch.where(holding, hold, approach)
    return {
        "reward": reward,
        "d_palm": d_palm,
        "d_tips": d_tips,
        "d_joints": d_joints,
        "d_goal": d_goal,
        "holding": holding,
        "lifted": lifted,
        "r_palm": r_palm,
        "r_joints": r_joints,
        "r_tips": torch.where(holding, r_tips, zero),
        "r_goal": torch.where(holding, r_goal, zero),
        "r_lift": torch.where(holding, r_lift, zero),
        "r_bonus": torch.where(holding, r_bonus, zero),
        "r_sing": r_sing,
    }
