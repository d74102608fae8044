"""A full-hand policy on the dexterity table's mid / low hands (policies.dexterity)."""

import gymnasium as gym
import pytest
import torch

import dexsingrasp_ms  # noqa: F401
from dexsingrasp_ms.agents.leap_hand import ABDUCTION_JOINTS, coupling_matrix
from dexsingrasp_ms.policies import SingulateGraspPolicy, TopDownGraspPolicy
from dexsingrasp_ms.policies.dexterity import ReducedHandPolicy, adapt_to_env


class _Recorder:
    def __init__(self, action):
        self.action, self.seen = action, []

    def reset(self, env_idx=None):
        pass

    def __call__(self, obs):
        return self.action

    def executed(self, a):
        self.seen.append(a)


def _wrap(dexterity, action, fixed=0.25):
    c = torch.as_tensor(coupling_matrix(dexterity))
    actuated = c.abs().sum(1) > 0
    return ReducedHandPolicy(_Recorder(action), c, actuated, torch.full((16,), fixed))


def test_mid_hand_drops_the_abduction_actions_and_reports_them_fixed():
    g = torch.Generator().manual_seed(0)
    a = torch.rand(3, 22, generator=g) * 2 - 1
    pol = _wrap("mid", a)
    out = pol(torch.zeros(3, 168))
    keep = [6 + j for j in range(16) if j not in ABDUCTION_JOINTS]
    assert pol.act_dim == 19 and out.shape == (3, 19)
    assert torch.equal(out, torch.cat([a[:, :6], a[:, keep]], -1))
    pol.executed(out)
    full = pol.policy.seen[0]
    want = a.clone()
    want[:, [6 + j for j in ABDUCTION_JOINTS]] = 0.25  # the fixed joints at their fixed target
    assert torch.allclose(full, want)


def test_low_hand_sends_the_least_squares_action_of_a_coupled_target():
    c = torch.as_tensor(coupling_matrix("low"))
    g = torch.Generator().manual_seed(1)
    k = torch.rand(2, c.shape[1], generator=g) * 2 - 1
    u = (k @ c.T).clamp(-1, 1)  # a target the low hand can reach exactly
    a = torch.cat([torch.zeros(2, 6), u], -1)
    u[:, (c.abs().sum(1) == 0)] = 0.25
    pol = _wrap("low", a)
    out = pol(torch.zeros(2, 168))
    assert out.shape == (2, 12) and torch.allclose(out[:, 6:], k, atol=1e-5)
    # one knuckle alone (the scripted press) becomes the group's mean
    a = torch.zeros(1, 22)
    a[0, 6 + 1] = 0.9  # motor 1: index MCP flexion
    out = _wrap("low", a)(torch.zeros(1, 168))
    group = c[:, 0].nonzero().flatten().tolist()
    assert 1 in group and out[0, 6].item() == pytest.approx(0.9 / len(group), abs=1e-6)


def test_executed_is_offered_exactly_when_the_wrapped_policy_has_it():
    c = torch.as_tensor(coupling_matrix("mid"))
    wrapped = ReducedHandPolicy(TopDownGraspPolicy(1), c, c.abs().sum(1) > 0, torch.zeros(16))
    assert hasattr(TopDownGraspPolicy(1), "executed") == hasattr(wrapped, "executed")
    assert hasattr(_wrap("mid", torch.zeros(1, 22)), "executed")


def test_adapt_to_env_wraps_only_where_the_hand_takes_fewer_actions():
    full = gym.make("DexSinGrasp-SO", obs_mode="state", num_envs=1, render_backend="none")
    mid = gym.make("DexSinGrasp-SO", obs_mode="state", num_envs=1, render_backend="none",
                   robot_uids="floating_leap_hand_mid")
    expert = SingulateGraspPolicy(1)
    assert adapt_to_env(expert, full) is expert
    wrapped = adapt_to_env(expert, mid)
    assert isinstance(wrapped, ReducedHandPolicy) and adapt_to_env(wrapped, mid) is wrapped
    obs, _ = mid.reset(seed=0)
    wrapped.reset()
    for _ in range(3):
        a = wrapped(obs)
        wrapped.executed(a)
        obs, *_ = mid.step(a)  # a 19-D action the mid hand takes
    assert a.shape == (1, 19)


def test_a_checkpoint_names_its_hand_for_the_evaluator(tmp_path):
    import json

    from dexsingrasp_ms.policies.state_policy import hand_env_kwargs

    # a file that does not state its hand was made on its trainer's env options (none: the defaults)
    mid = {"robot_uids": "floating_leap_hand_mid"}
    assert hand_env_kwargs({"config": {"env_kwargs": json.dumps(mid)}}) == mid
    assert hand_env_kwargs({"config": {"env_kwargs": "{}"}}) == {}
    assert hand_env_kwargs({"config": {}}) == {}
    arm = {"robot_uids": "xarm6_leap_hand"}
    assert hand_env_kwargs({"config": {"env_kwargs": json.dumps(arm)}}) == arm  # no floating palm to lock


def _normalised(q):
    from dexsingrasp_ms.policies.scripted import finger_action

    return finger_action(torch.as_tensor(q, dtype=torch.float32))


def test_low_expert_postures_are_ones_the_low_hand_can_hold():
    from dexsingrasp_ms.policies.singulate import SingulateGraspParams

    c = torch.as_tensor(coupling_matrix("low"))
    proj = c @ torch.linalg.pinv(c)
    actuated = c.sum(1) > 0
    low, full = SingulateGraspParams.for_low(), SingulateGraspParams()
    for name in ("xp_fingers", "xm_fingers", "grasp_open", "grasp_close", "rest_fingers"):
        u = _normalised(getattr(low, name))
        assert torch.allclose((proj @ u)[actuated], u[actuated], atol=1e-5), name
        assert torch.all(torch.as_tensor(getattr(low, name))[~actuated] == 0.0), name  # held at 0 rad
    # the default press (one knuckle bent, the rest straight) is off the coupling, by a lot
    u = _normalised(full.xp_fingers)
    assert (proj @ u - u)[actuated].abs().max() > 0.3
    # the low press curls each finger evenly (one normalised target per finger)
    u = _normalised(low.xp_fingers)
    for group in ([1, 2, 3], [5, 6, 7], [9, 10, 11]):
        assert torch.allclose(u[group], torch.full((3,), -0.45), atol=1e-5)


def test_scripted_low_spec_runs_on_the_low_hand_and_reaches_its_finger_goals():
    from dexsingrasp_ms.policies.specs import make_policy, policy_label

    expert = make_policy("scripted-low", 1)
    assert expert.env_kwargs == {"robot_uids": "floating_leap_hand_low", "action_config": {"lock_rotation": False}}
    assert policy_label("scripted-low") == "ScriptedLow"
    env = gym.make("DexSinGrasp-SO", obs_mode="state", num_envs=1, render_backend="none", **expert.env_kwargs)
    errors = {}
    for spec in ("scripted-low", "scripted"):
        pol = adapt_to_env(make_policy(spec, 1), env)
        obs, _ = env.reset(seed=0)
        pol.reset()
        for _ in range(20):  # SO: straight to grasp_approach, fingers open
            a = pol(obs)
            pol.executed(a)
            obs, *_ = env.step(a)
        assert pol.phase()[0] in ("grasp_approach", "grasp_descend")  # fingers open in both
        # the expert tracks the controllers' targets; how far are they from what it asked for?
        errors[spec] = (pol.policy.finger_target[0] - torch.tensor(pol.policy.p.grasp_open)).abs().max().item()
    assert errors["scripted-low"] < 0.02  # reached
    assert errors["scripted"] > 0.1  # a goal off the coupling is never reached
