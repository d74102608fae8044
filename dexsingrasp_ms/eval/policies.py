"""Policy specs for the evaluator: one string names any checkpoint or baseline.

=================================  =============================================================
spec                               policy
=================================  =============================================================
``scripted``                       :class:`~dexsingrasp_ms.policies.SingulateGraspPolicy` (tip the
                                   +x / -x neighbours over, then grasp; no training)
``topdown``                        :class:`~dexsingrasp_ms.policies.TopDownGraspPolicy` (straight
                                   top-down grasp, no singulation)
``scripted-singulation``           the tipping stages of ``scripted-locked`` only, then the palm
                                   hovers (the Multi-Stage baseline's singulation stage; locked palm)
``scripted-low``                   ``scripted`` with postures the low-dexterity hand can hold
                                   (``SingulateGraspParams.for_low``); runs on
                                   ``floating_leap_hand_low`` (its ``env_kwargs``)
``scripted-xarm``                  ``scripted`` with the press and timing model of the hand on the
                                   xArm6 (``SingulateGraspParams.for_arm``); runs on
                                   ``xarm6_leap_hand``
``scripted-fast``                  ``scripted`` with shorter phases (``SingulateGraspParams.fast``:
                                   the -x drag capped at 16 cm, faster close and lift)
``scripted-random``                ``scripted-fast`` with presses made for the R-n pieces
                                   (``SingulateGraspParams.for_random``: the ±x presses follow the
                                   side pieces' distances, a harder +x press)
``scripted-random-inner``          ``scripted-random`` with the +x press 1 cm further in (``xp_x``
                                   0.058): a 2 cm margin to where an outward error makes it fail
                                   (an R-4 probe, docs/teacher_training.md)
``scripted-random-turn``           ``scripted-random`` that turns the palm a quarter turn and tips
                                   the ±y pieces where a ±x piece lies radially and both ±y pieces
                                   along the target (``turn_to_y``); runs with the palm's rotation
                                   action on (``action_config={"enable_rotation": True}``)
``zero``                           all-zero actions (the hand holds still; never succeeds)
``ckpt:PATH``                      a PPO checkpoint through ``dexsingrasp_ms.rl.load_policy``
``multistage:SING.pt,GRASP.pt``    ``dexsingrasp_ms.rl.MultiStagePolicy`` of two checkpoints
                                   (``multistage:SING.pt,GRASP.pt,0.16`` sets the switch distance);
                                   a stage may also be another spec, e.g.
                                   ``multistage:scripted-singulation,GRASP.pt``
``student:PATH``                   a distilled point-cloud student
                                   (:class:`dexsingrasp_ms.distill.policy.StudentPolicy`)
=================================  =============================================================

Every policy follows the project's interface: ``reset(env_idx=None)`` and ``__call__(obs (B, 168))
-> action (B, 22)``, batched torch. The ``rl`` package is imported only for the specs that need it.
A policy that needs other env options than the 168-D state (the student: point clouds and its
encoder) says so in an ``env_kwargs`` attribute, which the evaluator applies.
"""

from __future__ import annotations

import copy
import os
import re

import torch

BASELINE_SPECS = (
    "scripted", "scripted-singulation", "scripted-low", "scripted-xarm", "scripted-locked", "scripted-fast",
    "scripted-random", "scripted-random-inner", "scripted-random-turn", "topdown", "zero",
)  # fmt: skip
#: the palm the scripted controllers were tuned on, all but ``scripted-locked``: the compliant one (they were
#: made before the palm lock became the default; ``control.LOCK_ROTATION``). The lock does not apply to the xArm6
#: or to a palm with its rotation action on (``scripted-random-turn``): their specs do not state it.
_COMPLIANT = {"lock_rotation": False}
_LOCKED = {"lock_rotation": True}
#: the singulate-and-grasp controller's specs: spec -> (``SingulateGraspParams`` class method building its
#: parameters ("": the class itself), keyword arguments, the env options it is made for, its palm stated)
_SCRIPTED = {
    "scripted": ("", {}, {"action_config": _COMPLIANT}),
    "scripted-singulation": ("for_locked_palm", {"singulation_only": True}, {"action_config": _LOCKED}),
    "scripted-low": ("for_low", {}, {"robot_uids": "floating_leap_hand_low", "action_config": _COMPLIANT}),
    "scripted-xarm": ("for_arm", {}, {"robot_uids": "xarm6_leap_hand"}),  # no floating palm
    "scripted-locked": ("for_locked_palm", {}, {"action_config": _LOCKED}),
    "scripted-fast": ("fast", {}, {"action_config": _COMPLIANT}),
    "scripted-random": ("for_random", {}, {"action_config": _COMPLIANT}),
    "scripted-random-inner": ("for_random", {"xp_x": 0.058}, {"action_config": _COMPLIANT}),
    "scripted-random-turn": ("for_random", {"turn_to_y": True}, {"action_config": {"enable_rotation": True}}),
}  # fmt: skip
#: the top-down grasp, tuned on the compliant palm too
_TOPDOWN_ENV = {"action_config": _COMPLIANT}
SPEC_HELP = (
    "scripted | scripted-singulation | scripted-low | scripted-xarm | scripted-locked | scripted-fast | "
    "scripted-random | scripted-random-inner | scripted-random-turn | topdown | "
    "zero | ckpt:PATH | "
    "multistage:SING.pt,GRASP.pt[,THRESHOLD] | "
    "student:PATH"
)


class PolicySpecError(ValueError):
    """A policy spec that names no known policy (the message names the spec)."""


class ZeroPolicy:
    """All-zero actions: the palm target and the fingers stay where they are."""

    def __init__(self, num_envs: int, act_dim: int = 22, device="cpu"):
        self.num_envs, self.act_dim, self.device = num_envs, act_dim, torch.device(device)

    def reset(self, env_idx=None):
        pass

    def __call__(self, obs):
        obs = torch.as_tensor(obs)
        return torch.zeros(obs.shape[0], self.act_dim, device=obs.device)


def _import_rl(spec: str):
    try:
        import dexsingrasp_ms.rl as rl
    except ImportError as e:  # the RL package is written in parallel and may be absent
        raise PolicySpecError(
            f"policy spec {spec!r} needs dexsingrasp_ms.rl (load_policy / MultiStagePolicy), which cannot be "
            f"imported: {e}"
        ) from e
    return rl


def _checkpoint(spec: str, path: str, device):
    if not path:
        raise PolicySpecError(f"policy spec {spec!r}: no checkpoint path after 'ckpt:'")
    if not os.path.isfile(path):
        raise PolicySpecError(f"policy spec {spec!r}: checkpoint file {path!r} does not exist")
    rl = _import_rl(spec)
    try:
        return rl.load_policy(path, device=device, deterministic=True)
    except (FileNotFoundError, ValueError, KeyError, RuntimeError) as e:
        raise PolicySpecError(f"policy spec {spec!r}: cannot load checkpoint {path!r}: {e}") from e


def _stage_policy(spec: str, part: str, num_envs: int, device):
    """A Multi-Stage stage: a checkpoint path, or any other policy spec (``scripted-singulation``,
    ``ckpt:PATH``, ...)."""
    if part in BASELINE_SPECS or ":" in part:
        return make_policy(part, num_envs, device=device)
    return _checkpoint(spec, part, device)


def spec_env_kwargs(spec: str) -> dict:
    """The env options a scripted spec is made for, its palm lock stated (``scripted-low``: the low hand's
    ``robot_uids``; ``scripted-locked`` and ``scripted-singulation``: the locked palm; the others and
    ``topdown`` the compliant palm, ``lock_rotation`` False), {} for any other spec."""
    spec = spec.strip() if isinstance(spec, str) else spec
    if spec == "topdown":
        return copy.deepcopy(_TOPDOWN_ENV)
    entry = _SCRIPTED.get(spec)
    return copy.deepcopy(entry[2]) if entry else {}


def spec_robot_uids(spec: str) -> str | None:
    """The robot a scripted spec is made for (``scripted-low``: the low hand), None for any other."""
    return spec_env_kwargs(spec).get("robot_uids")


def policy_label(spec: str) -> str:
    """A short method name for tables: ``scripted``, ``topdown``, the checkpoint's file stem..."""
    if spec in BASELINE_SPECS:
        return {"scripted": "Scripted", "scripted-singulation": "ScriptedSingulation", "scripted-low": "ScriptedLow",
                "scripted-xarm": "ScriptedXArm", "scripted-locked": "ScriptedLocked", "scripted-fast": "ScriptedFast",
                "scripted-random": "ScriptedRandom", "scripted-random-inner": "ScriptedRandomInner",
                "scripted-random-turn": "ScriptedRandomTurn", "topdown": "TopDown",
                "zero": "Zero"}[spec]  # fmt: skip
    kind, _, rest = spec.partition(":")
    if kind == "ckpt":
        p = os.path.normpath(rest)
        parent = os.path.basename(os.path.dirname(p))
        stem = os.path.splitext(os.path.basename(p))[0]
        return f"{parent}/{stem}" if parent else stem
    if kind == "multistage":
        return "Multi-Stage"
    if kind == "student":
        p = os.path.normpath(rest)
        parent = os.path.basename(os.path.dirname(p))
        return f"Student ({parent})" if parent else "Student"
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", spec)


def make_policy(spec: str, num_envs: int, device="cpu"):
    """The policy a spec names, for ``num_envs`` parallel envs. Raises :class:`PolicySpecError`
    (a ValueError naming the spec) for an unknown spec, a missing file or a broken checkpoint."""
    if not isinstance(spec, str) or not spec.strip():
        raise PolicySpecError(f"empty policy spec {spec!r}; expected {SPEC_HELP}")
    spec = spec.strip()
    if spec in _SCRIPTED:
        from dexsingrasp_ms.policies import SingulateGraspPolicy
        from dexsingrasp_ms.policies.singulate import SingulateGraspParams

        build, kwargs, env_kwargs = _SCRIPTED[spec]
        params = (getattr(SingulateGraspParams, build) if build else SingulateGraspParams)(**kwargs)
        policy = SingulateGraspPolicy(num_envs, params, device=device)
        policy.env_kwargs = spec_env_kwargs(spec)  # the evaluator runs the hand it is made for
        return policy
    if spec == "topdown":
        from dexsingrasp_ms.policies import TopDownGraspPolicy

        policy = TopDownGraspPolicy(num_envs, device=device)
        policy.env_kwargs = spec_env_kwargs(spec)
        return policy
    if spec == "zero":
        return ZeroPolicy(num_envs, device=device)
    kind, sep, rest = spec.partition(":")
    if sep and kind == "ckpt":
        return _checkpoint(spec, rest, device)
    if sep and kind == "student":
        if not rest:
            raise PolicySpecError(f"policy spec {spec!r}: no checkpoint path after 'student:'")
        if not os.path.isfile(rest):
            raise PolicySpecError(f"policy spec {spec!r}: student checkpoint {rest!r} does not exist")
        from dexsingrasp_ms.distill.policy import StudentPolicy

        try:
            return StudentPolicy(rest, device=device)
        except (FileNotFoundError, ValueError, KeyError, RuntimeError) as e:
            raise PolicySpecError(f"policy spec {spec!r}: cannot load student {rest!r}: {e}") from e
    if sep and kind == "multistage":
        parts = [s.strip() for s in rest.split(",")]
        if len(parts) not in (2, 3) or not all(parts[:2]):
            raise PolicySpecError(f"policy spec {spec!r}: expected multistage:SING.pt,GRASP.pt[,THRESHOLD]")
        threshold = 0.16
        if len(parts) == 3:
            try:
                threshold = float(parts[2])
            except ValueError as e:
                raise PolicySpecError(f"policy spec {spec!r}: switch threshold {parts[2]!r} is not a number") from e
        sing, grasp = (_stage_policy(spec, part, num_envs, device) for part in parts[:2])
        rl = _import_rl(spec)
        try:  # (its env_kwargs: the hand both stages were made on)
            return rl.MultiStagePolicy(sing, grasp, threshold=threshold)
        except ValueError as e:
            raise PolicySpecError(f"policy spec {spec!r}: its stages run on other hands: {e}") from e
    raise PolicySpecError(f"unknown policy spec {spec!r}; expected {SPEC_HELP}")
