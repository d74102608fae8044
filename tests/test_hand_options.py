"""A policy runs on the hand it was made on: make_env_for builds that env, check_env refuses another."""

import types

import gymnasium as gym
import pytest

import dexsingrasp_ms
from dexsingrasp_ms.hand_options import check_env, hand_of_env, hand_of_options, hand_to_record, make_env_for


def _policy(env_kwargs, path="my_policy.pt"):
    return types.SimpleNamespace(env_kwargs=env_kwargs, path=path)


def test_the_defaults_are_one_hand_however_they_are_written():
    default = hand_of_options({})
    assert default == hand_of_options({"action_config": {"lock_rotation": True}})
    assert default == hand_of_options(hand_to_record({"reward_mode": "sparse"}))
    assert default["lock_rotation"] is True and default["robot_uids"] == "floating_leap_hand"
    # where the palm lock does not act (rotation on, the xArm) it is not part of the hand
    assert hand_of_options({"action_config": {"enable_rotation": True, "lock_rotation": False}}) == hand_of_options(
        {"action_config": {"enable_rotation": True}}
    )
    with pytest.raises(ValueError, match="palm_stiffness"):
        hand_of_options({"action_config": {"palm_stiffness": 3}})


def test_check_env_refuses_another_palm_naming_both_and_make_env_for_builds_the_right_one():
    env = gym.make("DexSinGrasp-SO", obs_mode="state", render_backend="none")
    try:
        check_env(_policy({}), env)
        check_env(_policy({"action_config": {"lock_rotation": True}}), env)
        compliant = _policy({"action_config": {"lock_rotation": False}}, "compliant.pt")
        with pytest.raises(ValueError, match=r"compliant\.pt.*lock_rotation': \(True, False\).*make_env_for"):
            check_env(compliant, env)
        with pytest.raises(ValueError, match="body_damping"):
            check_env(_policy({"action_config": {"body_damping": 100.0}}), env)
    finally:
        env.close()
    made = dexsingrasp_ms.make_env_for(compliant, "SO", obs_mode="state", render_backend="none")
    try:
        assert made.unwrapped.agent.action_config.lock_rotation is False
        check_env(compliant, made)
        assert hand_of_env(made) == hand_of_options(compliant.env_kwargs)
    finally:
        made.close()
    with pytest.raises(ValueError, match="action_config"):
        make_env_for(compliant, "SO", action_config={"lock_rotation": True})


def test_load_policy_and_the_student_loader_check_a_given_env(tmp_path):
    import torch

    from dexsingrasp_ms.policies.checkpoint import atomic_save, load_checkpoint
    from dexsingrasp_ms.policies.state_policy import load_policy

    root = "checkpoints"
    ckpt = load_checkpoint(f"{root}/teacher_D4.pt")
    other = dict(ckpt, hand_env_kwargs={"action_config": {"lock_rotation": False}})
    atomic_save(other, tmp_path / "other.pt")
    env = gym.make("DexSinGrasp-SO", obs_mode="state", render_backend="none")
    try:
        assert load_policy(f"{root}/teacher_D4.pt", env=env).env_kwargs == {
            "action_config": {"lock_rotation": True}
        }
        with pytest.raises(ValueError, match="other.pt"):
            load_policy(tmp_path / "other.pt", env=env)
        files = (tmp_path / "other.pt", f"{root}/teacher_D4.pt")
        weights = [load_policy(p).model.actor[0].weight for p in files]
        assert torch.equal(*weights)  # the same network either way
    finally:
        env.close()
