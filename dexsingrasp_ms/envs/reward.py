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

import functools
from dataclasses import asdict, dataclass
from types import SimpleNamespace

import torch

from dexsingrasp_ms.geometry import min_distances
from dexsingrasp_ms.scalars import scalar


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
    value = torch.linalg.vector_norm((neighbour_pos - neighbour_init_pos)[..., :2], dim=-1)
    value = torch.where(neighbour_mask, value, scalar(float("inf"), value.device))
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
    dev = min_s.device
    return (min_s >= scalar(cfg.sing_success_min, dev)) & (
        d_palm_raw.clamp(max=cfg.palm_cap) <= scalar(cfg.sing_palm_radius, dev)
    )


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
    return m * scalar(cfg.singulation_weight, m.device)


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
    """The unified reward and its terms, batched. Returns a dict with ``reward`` and every term (B,).

    Written for few tensor ops (a step runs it once per env step; on a CPU each op costs its dispatch,
    not its arithmetic): the capped distances are one (B, 3) row, the holding terms one (B, 4) row,
    and every constant is a tensor of :func:`_reward_constants` (a Python number is wrapped into a
    new tensor by every op that takes one).
    """
    c = _reward_constants(cfg, d_palm_raw.device)
    # [d_palm, d_tips, d_joints], each capped
    dist = torch.stack([d_palm_raw, d_tips_raw.sum(-1), d_hand_raw.sum(-1)], 1)
    dist = torch.minimum(dist * c.dist_scale, c.dist_cap)
    d_palm, d_tips, d_joints = dist.unbind(1)
    r_palm, r_tips, r_joints = (dist * c.dist_weight).unbind(1)  # -2 d_palm, -d_tips, -d_joints
    d_goal = torch.linalg.vector_norm(goal_pos - target_pos, dim=-1)
    holding = (d_joints <= c.hold_joints) & (d_palm <= c.hold_palm)
    lifted = (target_pos - target_init_pos)[:, 2] >= c.lifted_height
    if not cfg.singulation:
        r_sing = torch.zeros_like(r_sing)
    # the terms affine in d_goal: [r_goal, r_lift once lifted, the bonus's denominator 1 + 10 d_goal]
    r_goal, r_lifted, bonus_den = torch.addcmul(c.goal_offset, d_goal[:, None], c.goal_slope).unbind(1)
    r_lift = torch.where(lifted, r_lifted, torch.addcmul(c.lift_offset, action_up, c.lift_slope))
    r_bonus = torch.where(d_goal <= c.bonus_radius, bonus_den.reciprocal(), c.zero)
    # the terms that count only while holding (0 otherwise)
    held = torch.where(holding[:, None], torch.stack([r_tips, r_goal, r_lift, r_bonus], 1), c.zero)
    reward = r_palm + r_joints + r_sing + held.sum(1)
    h_tips, h_goal, h_lift, h_bonus = held.unbind(1)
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
        "r_tips": h_tips,
        "r_goal": h_goal,
        "r_lift": h_lift,
        "r_bonus": h_bonus,
        "r_sing": r_sing,
    }


@functools.lru_cache(maxsize=16)
def _reward_constants(cfg: RewardConfig, device: torch.device) -> SimpleNamespace:
    """:func:`unified_reward`'s constants as float32 tensors on ``device``, made once per config."""

    def t(*values: float) -> torch.Tensor:
        return torch.tensor(values if len(values) > 1 else values[0], dtype=torch.float32, device=device)

    w_lift = cfg.lift_weight
    return SimpleNamespace(
        dist_scale=t(1.0, 1.0, cfg.joints_scale),
        dist_cap=t(cfg.palm_cap, cfg.tips_cap, cfg.joints_cap),
        dist_weight=t(-cfg.palm_weight, -1.0, -1.0),
        hold_joints=t(cfg.hold_joints_threshold),
        hold_palm=t(cfg.hold_palm_threshold),
        lifted_height=t(cfg.lifted_height),
        # r_goal = -0.5 d + (0.9 - 2 d); r_lift (lifted) = 2 (0.2 + (0.2 - d)); bonus denominator 1 + 10 d
        goal_offset=t(cfg.goal_const, w_lift * (cfg.lifted_const + cfg.lifted_goal_const), 1.0),
        goal_slope=t(-(cfg.goal_dist_weight + cfg.goal_weight), -w_lift, cfg.bonus_scale),
        # r_lift (not lifted) = 2 (0.1 + 0.3 a_up)
        lift_offset=t(w_lift * cfg.lift_const),
        lift_slope=t(w_lift * cfg.lift_action_coef),
        bonus_radius=t(cfg.bonus_radius),
        zero=t(0.0),
    )
