"""Which hand a policy runs on, and the env made for it.

A policy's hand is the env options that choose the hand and its control (:data:`HAND_KWARGS`:
``robot_uids``, ``dexterity``, ``action_config``). Every policy object carries them as ``env_kwargs``
(a checkpoint stores them as ``hand_env_kwargs``, a scripted spec in its registry entry); ``{}`` means the
tasks' defaults: the floating full hand, palm rotation locked (``ActionConfig``).

* :func:`make_env_for` makes a task's env on the policy's hand (the demo and the research probes use it;
  the evaluator merges the same ``env_kwargs`` into its own env options).
* :func:`check_env` refuses an env whose hand differs from the policy's, with an error naming both;
  the evaluator calls it on every env it makes, ``load_policy(path, env=env)`` and the student loader
  on a user's own env.
"""

from __future__ import annotations

import json
from dataclasses import asdict, replace

import gymnasium as gym

from dexsingrasp_ms.agents.leap_hand import DEFAULT_ROBOT_UID, ActionConfig, resolve_robot_uid
from dexsingrasp_ms.tasks import env_id, normalize_task

#: the env options that choose the hand (and with it the action size) and its control
HAND_KWARGS = ("robot_uids", "dexterity", "action_config")


def hand_kwargs(env_kwargs: dict) -> dict:
    """The :data:`HAND_KWARGS` entries of a dict of env options."""
    return {k: env_kwargs[k] for k in HAND_KWARGS if k in env_kwargs}


def with_palm_lock(hand: dict, lock: bool) -> dict:
    """A copy of ``hand`` with ``action_config["lock_rotation"]`` set to ``lock`` where it is not given and
    where it applies: a floating hand (not the xArm6) with its rotation action off."""
    cfg = dict(hand.get("action_config") or {})
    if str(hand.get("robot_uids", "")).startswith("xarm") or cfg.get("enable_rotation") or "lock_rotation" in cfg:
        return dict(hand)
    return dict(hand, action_config=dict(cfg, lock_rotation=lock))


def hand_to_record(env_kwargs: dict) -> dict:
    """The hand a policy trained with env options ``env_kwargs`` records: :func:`hand_kwargs`, with the palm
    lock stated, so that a later change of the default leaves the record's meaning alone."""
    return with_palm_lock(hand_kwargs(env_kwargs), ActionConfig().lock_rotation)


def resolved_hand(robot_uids: str, action_config: ActionConfig) -> dict:
    """A hand as one comparable dict: the robot uid and every ``ActionConfig`` field that acts on it (the
    palm lock only where it applies)."""
    cfg = asdict(action_config)
    if robot_uids.startswith("xarm") or cfg["enable_rotation"]:
        cfg.pop("lock_rotation")
    return dict(robot_uids=robot_uids, **cfg)


def hand_of_options(env_kwargs: dict) -> dict:
    """The :func:`resolved_hand` that env options ``env_kwargs`` give (bad values raise, naming them)."""
    uid = resolve_robot_uid(env_kwargs.get("robot_uids", DEFAULT_ROBOT_UID), env_kwargs.get("dexterity"))
    try:
        cfg = replace(ActionConfig(), **(env_kwargs.get("action_config") or {}))
    except TypeError as e:
        raise ValueError(f"bad action_config {env_kwargs.get('action_config')!r}: {e}") from None
    return resolved_hand(uid, cfg)


def hand_of_env(env) -> dict:
    """The :func:`resolved_hand` of a DexSinGrasp env (wrapped or not)."""
    u = env.unwrapped
    return resolved_hand(u.robot_uids, u.agent.action_config)


def _name(policy) -> str:
    return str(getattr(policy, "path", None) or getattr(policy, "name", None) or type(policy).__name__)


def check_env(policy, env) -> None:
    """ValueError, naming both hands and how to make the right env, where ``env``'s hand is not the one
    ``policy`` (its ``env_kwargs``) was made on, or its observation mode is not the one the policy reads (a
    student: ``obs_mode="pointcloud"``). A policy without ``env_kwargs`` (None: a bare network inside a
    trainer, which knows the hand itself) is not checked."""
    if getattr(policy, "env_kwargs", None) is None:
        return
    want_obs, have_obs = policy.env_kwargs.get("obs_mode"), getattr(env.unwrapped, "obs_mode", None)
    if want_obs is not None and want_obs != have_obs:
        raise ValueError(
            f"{_name(policy)} reads obs_mode={want_obs!r}; this env has obs_mode={have_obs!r}. Make its env with "
            f"dexsingrasp_ms.make_env_for(policy, task) or gym.make(task_id, **policy.env_kwargs)"
        )
    want = hand_of_options(policy.env_kwargs)
    have = hand_of_env(env)
    if want != have:
        diff = {k: (have.get(k), want.get(k)) for k in sorted(set(want) | set(have)) if want.get(k) != have.get(k)}
        raise ValueError(
            f"{_name(policy)} was made on the hand {hand_kwargs(policy.env_kwargs) or 'of the env defaults'}; "
            f"this env differs in (env, policy) {diff}. Make its env with "
            f"dexsingrasp_ms.make_env_for(policy, task) or gym.make(task_id, **policy.env_kwargs)"
        )


def make_env_for(policy, task: str, **kwargs) -> gym.Env:
    """``gym.make`` of ``task`` (``"D8"``, ``"DexSinGrasp-D8"``, ...) with the env options ``policy`` needs
    (its ``env_kwargs``: hand, observation mode, encoder) and ``kwargs``. ``kwargs`` that contradict the
    policy's options raise ValueError naming both."""
    need = dict(getattr(policy, "env_kwargs", None) or {})
    clash = {k: (kwargs[k], need[k]) for k in need.keys() & kwargs.keys() if kwargs[k] != need[k]}
    if clash:
        raise ValueError(f"{_name(policy)} needs the env options {need}; (given, needed): {clash}")
    return gym.make(env_id(normalize_task(task)), **{**kwargs, **need})


def parse_env_kwargs(text: str) -> dict:
    """The ``--env-kwargs`` JSON object as a dict (empty text: {}); anything else: ValueError naming it."""
    try:
        kwargs = json.loads(text) if text else {}
    except json.JSONDecodeError as e:
        raise ValueError(f"--env-kwargs must be a JSON object, got {text!r}: {e}") from e
    if not isinstance(kwargs, dict):
        raise ValueError(f"--env-kwargs must be a JSON object, got {text!r}")
    return kwargs
