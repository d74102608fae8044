"""Physics domain randomisation (hand / table friction, finger drive gains): draws, application to
the PhysX shapes and joints, the observation's drive forces, reproducibility, bad input."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import sapien
import torch
from mani_skill.envs.utils.randomization.batched_rng import BatchedRNG

import dexsingrasp_ms  # noqa: F401
from dexsingrasp_ms.agents.leap_hand import HAND_JOINTS
from dexsingrasp_ms.envs.domain_randomization import PAPER_PHYSICS_DR, check_ranges, sample_physics


def make(dr=None, **kw):
    return gym.make("DexSinGrasp-D4", obs_mode="state", render_backend="none", domain_randomization=dr, **kw)


def test_draws_are_per_sub_scene_in_range_and_seeded():
    ranges = check_ranges(PAPER_PHYSICS_DR)
    seeds = list(range(100, 164))
    draws = sample_physics(BatchedRNG.from_seeds(seeds), ranges, 64)
    assert sorted(draws) == sorted(PAPER_PHYSICS_DR)
    for key, (lo, hi) in PAPER_PHYSICS_DR.items():
        v = draws[key]
        assert v.shape == (64,) and bool(((v >= lo) & (v <= hi)).all())
        assert v.std() > 0.15 * (hi - lo)  # spread over the range, not one value repeated
    # sub-scene i's values depend on its own seed only
    alone = sample_physics(BatchedRNG.from_seeds([seeds[5]]), ranges, 1)
    for key in draws:
        assert alone[key][0] == draws[key][5]
    # disabled keys draw nothing (and the others are unchanged by their absence only in order)
    only = sample_physics(BatchedRNG.from_seeds(seeds), check_ranges({"table_friction": (0.4, 1.3)}), 64)
    assert list(only) == ["table_friction"]


def test_bad_ranges_name_the_key():
    for bad in ({"hand_friction": 1.0}, {"hand_friction": (1.5, 0.7)}, {"table_friction": (-0.1, 1.0)}):
        key = next(iter(bad))
        with pytest.raises(ValueError, match=key):
            check_ranges(bad)
    with pytest.raises(ValueError, match="hand_frictoin"):
        make({"hand_frictoin": (0.7, 1.8)})


def _frictions(actor_or_links) -> set[float]:
    out = set()
    for wrapped in actor_or_links:
        for obj in wrapped._objs:
            comp = (
                obj
                if hasattr(obj, "collision_shapes")
                else obj.find_component_by_type(sapien.physx.PhysxRigidBaseComponent)
            )
            out |= {round(s.physical_material.static_friction, 5) for s in comp.collision_shapes}
    return out


def test_values_reach_physx_and_the_observation():
    nominal = make()
    try:
        nominal.reset(seed=0)
        base = {
            j.name: (float(j.stiffness[0]), float(j.damping[0])) for j in nominal.unwrapped.agent.robot.active_joints
        }
        assert nominal.unwrapped.physics_draws == {}
        assert "physics_draws" not in nominal.step(torch.zeros(22))[-1]
        assert _frictions(nominal.unwrapped.agent.robot.links) == {1.0}
    finally:
        nominal.close()
    env = make(PAPER_PHYSICS_DR)
    try:
        seen = []
        for seed in (0, 1):
            obs, _ = env.reset(seed=seed)
            u = env.unwrapped
            d = {k: float(v[0]) for k, v in u.physics_draws.items()}
            seen.append(d)
            assert _frictions(u.agent.robot.links) == {round(d["hand_friction"], 5)}
            assert _frictions([u.table]) == {round(d["table_friction"], 5)}
            for j in u.agent.robot.active_joints:
                k0, d0 = base[j.name]
                ks, ds = (d["joint_stiffness_scale"], d["joint_damping_scale"]) if j.name in HAND_JOINTS else (1, 1)
                assert float(j.stiffness[0]) == pytest.approx(k0 * ks, rel=1e-5)
                assert float(j.damping[0]) == pytest.approx(d0 * ds, rel=1e-5)
            # the observation's drive forces use the randomised gains
            obs, *_, info = env.step(torch.full((22,), 0.3))
            # an evaluation loop sees the episode's draws in info
            assert {k: float(v[0]) for k, v in info["physics_draws"].items()} == d
            assert {k: float(v[0]) for k, v in env.reset(seed=seed)[1]["physics_draws"].items()} == d
            robot, idx = u.agent.robot, u.agent.obs_joint_indices
            q, qd = robot.get_qpos()[:, idx], robot.get_qvel()[:, idx]
            k = torch.tensor([float(robot.active_joints[i].stiffness[0]) for i in idx.tolist()])
            dm = torch.tensor([float(robot.active_joints[i].damping[0]) for i in idx.tolist()])
            lim = torch.tensor([float(robot.active_joints[i].force_limit[0]) for i in idx.tolist()])
            want = torch.maximum(torch.minimum(k * (u.agent.drive_targets() - q) - dm * qd, lim), -lim)
            torch.testing.assert_close(u.joint_drive_forces(), want, atol=1e-4, rtol=1e-5)
        assert seen[0] != seen[1]
        env.reset(seed=0)
        assert {k: float(v[0]) for k, v in env.unwrapped.physics_draws.items()} == seen[0]
    finally:
        env.close()


def test_same_seed_same_randomised_episode():
    def run(env, seed):
        obs, _ = env.reset(seed=seed)
        g = torch.Generator().manual_seed(seed)
        out = [obs]
        for _ in range(30):
            obs, *_ = env.step(torch.rand(22, generator=g) * 2 - 1)
            out.append(obs)
        return torch.cat(out)

    env = make(PAPER_PHYSICS_DR)
    try:
        a = run(env, 4)
        run(env, 9)
        b = run(env, 4)
    finally:
        env.close()
    assert torch.equal(a, b)
    np.testing.assert_array_equal(a.numpy(), b.numpy())
