"""Policy specs: one string names any policy, for the evaluator, the trainers and the scripts.

:data:`SCRIPTED_SPECS` is the one table of the named (hand-written) specs, :data:`FILE_SPECS` the kinds that
name a file (``ckpt:PATH``, ``student:PATH``, ``multistage:SING,GRASP``); ``python scripts/evaluate.py
--list-specs`` prints both. :func:`make_policy` builds the policy a spec names.

Every policy follows the project's interface: ``reset(env_idx=None)`` and ``__call__(obs (B, 168))
-> action (B, 22)``, batched torch. A policy states the env options it is made for in an ``env_kwargs``
attribute (the student: point clouds and its encoder; a teacher: its hand), which the evaluator applies.
"""

from __future__ import annotations

import copy
import os
import re
from dataclasses import dataclass, field

from dexsingrasp_ms.policies.multi_stage import MultiStagePolicy
from dexsingrasp_ms.policies.scripted import TopDownGraspPolicy, ZeroPolicy
from dexsingrasp_ms.policies.singulate import SingulateGraspParams, SingulateGraspPolicy
from dexsingrasp_ms.policies.state_policy import load_policy
from dexsingrasp_ms.policies.student import StudentPolicy

#: the palm lock a scripted controller was tuned on, stated in its spec's env options (the lock does not apply to
#: the xArm6 or to a palm with its rotation action on: their specs do not state it)
_COMPLIANT = {"lock_rotation": False}
_LOCKED = {"lock_rotation": True}


@dataclass(frozen=True)
class ScriptedSpec:
    """One hand-written policy spec: its table label, how it is built, the env options it is made for."""

    label: str
    help: str
    builder: str = "singulate"
    """``singulate`` (:class:`SingulateGraspPolicy`), ``topdown`` or ``zero``"""
    params: str = ""
    """the :class:`SingulateGraspParams` class method building its parameters ("": the class itself)"""
    kwargs: dict = field(default_factory=dict)
    env_kwargs: dict = field(default_factory=dict)


#: every named (hand-written) spec, the one table of their names
SCRIPTED_SPECS: dict[str, ScriptedSpec] = {
    "scripted": ScriptedSpec(
        "Scripted", "tip the +x / -x neighbours over, then grasp (compliant palm)",
        env_kwargs={"action_config": _COMPLIANT}),
    "scripted-locked": ScriptedSpec(
        "ScriptedLocked", "``scripted`` made for the default (locked) palm: the default teachers' demonstrator",
        params="for_locked_palm", env_kwargs={"action_config": _LOCKED}),
    "scripted-singulation": ScriptedSpec(
        "ScriptedSingulation", "the tipping stages of ``scripted-locked`` only, then the palm hovers (the "
        "Multi-Stage baseline's singulation stage)",
        params="for_locked_palm", kwargs={"singulation_only": True}, env_kwargs={"action_config": _LOCKED}),
    "scripted-fast": ScriptedSpec(
        "ScriptedFast", "``scripted`` with shorter phases (the -x drag capped at 16 cm, faster close and lift): "
        "the compliant palm's teachers' demonstrator", params="fast", env_kwargs={"action_config": _COMPLIANT}),
    "scripted-random": ScriptedSpec(
        "ScriptedRandom", "``scripted-fast`` with presses made for the R-n pieces (the +-x presses follow the side "
        "pieces' distances, a harder +x press)", params="for_random", env_kwargs={"action_config": _COMPLIANT}),
    "scripted-random-turn": ScriptedSpec(
        "ScriptedRandomTurn", "``scripted-random`` that turns the palm a quarter turn and tips the +-y pieces where "
        "a +-x piece lies radially (palm rotation action on): the R-n teachers' demonstrator",
        params="for_random", kwargs={"turn_to_y": True}, env_kwargs={"action_config": {"enable_rotation": True}}),
    "scripted-low": ScriptedSpec(
        "ScriptedLow", "``scripted`` with postures the low-dexterity hand can hold",
        params="for_low", env_kwargs={"robot_uids": "floating_leap_hand_low", "action_config": _COMPLIANT}),
    "scripted-xarm": ScriptedSpec(
        "ScriptedXArm", "``scripted`` with the press and timing model of the hand on the xArm6",
        params="for_arm", env_kwargs={"robot_uids": "xarm6_leap_hand"}),
    "topdown": ScriptedSpec(
        "TopDown", "a straight top-down grasp, no singulation", builder="topdown",
        env_kwargs={"action_config": _COMPLIANT}),
    "zero": ScriptedSpec("Zero", "all-zero actions (the hand holds still; never succeeds)", builder="zero"),
}  # fmt: skip
#: the spec kinds that name a file
FILE_SPECS = {
    "ckpt:PATH": "a trained state policy (a teacher), loaded by policies.state_policy.load_policy",
    "student:PATH": "a distilled point-cloud student (policies.student.StudentPolicy)",
    "multistage:SING,GRASP[,THRESHOLD]": "the Multi-Stage baseline (policies.multi_stage): two stages, each a "
    "checkpoint path or another spec, switched at a mean neighbour distance of THRESHOLD (0.16 m)",
}
SPEC_HELP = " | ".join([*SCRIPTED_SPECS, *FILE_SPECS])


def spec_table() -> str:
    """The specs as text (what ``scripts/evaluate.py --list-specs`` prints)."""
    rows = [(name, s.help) for name, s in SCRIPTED_SPECS.items()] + list(FILE_SPECS.items())
    width = max(len(n) for n, _ in rows)
    return "\n".join(f"{n.ljust(width)}  {h}" for n, h in rows)


class PolicySpecError(ValueError):
    """A policy spec that names no known policy (the message names the spec)."""


def _checkpoint(spec: str, path: str, device):
    if not path:
        raise PolicySpecError(f"policy spec {spec!r}: no checkpoint path after 'ckpt:'")
    if not os.path.isfile(path):
        raise PolicySpecError(f"policy spec {spec!r}: checkpoint file {path!r} does not exist")
    try:
        return load_policy(path, device=device, deterministic=True)
    except (FileNotFoundError, ValueError, KeyError, RuntimeError) as e:
        raise PolicySpecError(f"policy spec {spec!r}: cannot load checkpoint {path!r}: {e}") from e


def _stage_policy(spec: str, part: str, num_envs: int, device):
    """A Multi-Stage stage: a checkpoint path, or any other policy spec (``scripted-singulation``,
    ``ckpt:PATH``, ...)."""
    if part in SCRIPTED_SPECS or ":" in part:
        return make_policy(part, num_envs, device=device)
    return _checkpoint(spec, part, device)


def spec_env_kwargs(spec: str) -> dict:
    """The env options a named spec is made for (its palm lock stated), {} for any other spec."""
    entry = SCRIPTED_SPECS.get(spec.strip() if isinstance(spec, str) else spec)
    return copy.deepcopy(entry.env_kwargs) if entry else {}


def spec_robot_uids(spec: str) -> str | None:
    """The robot a named spec is made for (``scripted-low``: the low hand), None for any other."""
    return spec_env_kwargs(spec).get("robot_uids")


def policy_label(spec: str) -> str:
    """A short method name for tables: the named spec's label, the checkpoint's file stem..."""
    if spec in SCRIPTED_SPECS:
        return SCRIPTED_SPECS[spec].label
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


def _named_policy(spec: str, num_envs: int, device):
    entry = SCRIPTED_SPECS[spec]
    if entry.builder == "zero":
        return ZeroPolicy(num_envs, device=device)
    if entry.builder == "topdown":
        policy = TopDownGraspPolicy(num_envs, device=device)
    else:
        params = (getattr(SingulateGraspParams, entry.params) if entry.params else SingulateGraspParams)(**entry.kwargs)
        policy = SingulateGraspPolicy(num_envs, params, device=device)
    policy.env_kwargs = spec_env_kwargs(spec)  # the evaluator runs the hand it is made for
    return policy


def make_policy(spec: str, num_envs: int, device="cpu"):
    """The policy a spec names, for ``num_envs`` parallel envs. Raises :class:`PolicySpecError`
    (a ValueError naming the spec) for an unknown spec, a missing file or a broken checkpoint."""
    if not isinstance(spec, str) or not spec.strip():
        raise PolicySpecError(f"empty policy spec {spec!r}; expected {SPEC_HELP}")
    spec = spec.strip()
    if spec in SCRIPTED_SPECS:
        return _named_policy(spec, num_envs, device)
    kind, sep, rest = spec.partition(":")
    if sep and kind == "ckpt":
        return _checkpoint(spec, rest, device)
    if sep and kind == "student":
        if not rest:
            raise PolicySpecError(f"policy spec {spec!r}: no checkpoint path after 'student:'")
        if not os.path.isfile(rest):
            raise PolicySpecError(f"policy spec {spec!r}: student checkpoint {rest!r} does not exist")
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
        try:  # (its env_kwargs: the hand both stages were made on)
            return MultiStagePolicy(sing, grasp, threshold=threshold)
        except ValueError as e:
            raise PolicySpecError(f"policy spec {spec!r}: its stages run on other hands: {e}") from e
    raise PolicySpecError(f"unknown policy spec {spec!r}; expected {SPEC_HELP}")
