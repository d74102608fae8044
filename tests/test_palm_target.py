"""The palm target rebuilt from observations equals the controller's own, through clamps and resets."""

from __future__ import annotations

import gymnasium as gym
import pytest
import torch

import dexsingrasp_ms  # noqa: F401
from dexsingrasp_ms.envs.observation import OBS_SLICES
from dexsingrasp_ms.rl.palm_target import PalmTargetTracker, episode_leads


def test_tracker_follows_the_palm_controllers_target_through_its_limits_and_a_reset():
    env = gym.make("DexSinGrasp-SO", obs_mode="state", render_backend="none", reward_mode="sparse")
    tracker = PalmTargetTracker.for_env(env)
    gen = torch.Generator().manual_seed(0)
    worst, hit_limit, obs_log, episodes, live = 0.0, False, [], [], []
    for seed in (3, 4):  # a second reset restarts the target at the palm
        obs, _ = env.reset(seed=seed)
        for _ in range(40):
            lead = tracker(obs)
            palm = env.unwrapped.agent.controller.controllers["palm"]  # (a reset may rebuild the controllers)
            target = palm._target_qpos[:, :3].to(torch.float32)
            worst = max(worst, float((tracker.target - target).abs().max()))
            q = tracker.palm_position(torch.as_tensor(obs))
            assert torch.allclose(lead, target - q, atol=1e-6)
            hit_limit |= bool(((target - tracker.upper).abs() < 1e-6).any())
            obs_log.append(torch.as_tensor(obs).reshape(1, -1))
            live.append(lead)
            episodes.append(seed)
            # x pushed to its joint limit (the clamp), y and z random
            action = torch.rand(1, 22, generator=gen) * 2 - 1
            action[0, 0] = 1.0
            obs, *_ = env.step(action)
    env.close()
    assert worst < 1e-6 and hit_limit
    # the same leads from the flat steps, as the probes read a run's data
    flat = torch.cat(obs_log)
    leads = episode_leads(flat, torch.tensor(episodes), PalmTargetTracker(tracker.lower, tracker.upper))
    assert torch.equal(leads, torch.cat(live)) and leads[40].abs().max() < 1e-6  # the reset
    assert leads[1, 0] > 0.2  # one step of a_x = 1: the target leads the palm by most of the 1/3 m it moved


def test_episode_leads_refuses_steps_with_a_gap():
    obs = torch.zeros(4, 168)
    obs[:, OBS_SLICES["time"].start] = torch.tensor([0.0, 1.0, 3.0, 4.0])  # step 2 was dropped
    with pytest.raises(ValueError, match="episode 7 is not complete"):
        episode_leads(obs, torch.full((4,), 7), PalmTargetTracker(-torch.ones(3), torch.ones(3)))
    with pytest.raises(ValueError, match="lower < upper"):
        PalmTargetTracker(torch.ones(3), torch.ones(3))
