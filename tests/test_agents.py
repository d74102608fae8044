"""LEAP hand agents in a bare ManiSkill scene on the CPU."""

import gymnasium as gym
import hand_env  # noqa: F401  (registers DexSinGraspTestHandOnly-v0)
import numpy as np
import pytest
import torch

from dexsingrasp_ms.agents import leap_hand as lh


def make(robot="floating_leap_hand", control_mode=None):
    kwargs = dict(num_envs=1, sim_backend="physx_cpu", render_backend="none", robot_uids=robot)
    if control_mode:
        kwargs["control_mode"] = control_mode
    env = gym.make("DexSinGraspTestHandOnly-v0", **kwargs)
    env.reset(seed=0)
    return env, env.unwrapped.agent


def steps(env, action, n):
    for _ in range(n):
        env.step(action)


@pytest.fixture(scope="module")
def floating():
    env, agent = make()
    yield env, agent
    env.close()


def palm_action(x=0.0, y=0.0, z=0.0, dim=22):
    a = torch.zeros(dim)
    a[:3] = torch.tensor([x, y, z])
    return a


def test_zero_action_drift_below_1mm(floating):
    env, agent = floating
    env.reset(seed=0)
    # a zero finger action targets mid-range: let the fingers settle first, then hold for 2 s
    steps(env, palm_action(), 60)
    p0 = agent.palm_link.pose.p.clone()
    steps(env, palm_action(), 120)  # 2 s at 60 Hz
    drift = (agent.palm_link.pose.p - p0).norm().item()
    assert drift < 1e-3, drift


def test_zero_action_from_start_palm_stays(floating):
    env, agent = floating
    env.reset(seed=0)
    p0 = agent.palm_link.pose.p.clone()
    steps(env, palm_action(), 120)
    assert (agent.palm_link.pose.p - p0).norm().item() < 1e-3


def test_palm_step_default_is_one_third_metre_and_palm_converges(floating):
    env, agent = floating
    env.reset(seed=0)
    palm = agent.controller.controllers["palm"]
    assert palm.translation_step == pytest.approx(20.0 / 60.0)
    q0 = agent.robot.get_qpos()[0, :3].clone()
    env.step(palm_action(x=0.3, z=-0.3))
    target = palm._target_qpos[0, :3]
    expected = q0 + torch.tensor([0.3, 0.0, -0.3]) * (20.0 / 60.0)
    assert torch.allclose(target, expected, atol=1e-6)
    p0 = agent.palm_link.pose.p.clone()
    steps(env, palm_action(), 150)  # 2.5 s
    moved = agent.palm_link.pose.p - p0
    assert torch.allclose(moved[0], torch.tensor([0.1, 0.0, -0.1]), atol=2e-3), moved


def test_palm_target_clamped_to_joint_limits(floating):
    env, agent = floating
    env.reset(seed=0)
    palm = agent.controller.controllers["palm"]
    steps(env, palm_action(x=1.0), 3)
    upper = agent.robot.get_qlimits()[0, 0, 1]
    assert palm._target_qpos[0, 0].item() == pytest.approx(upper.item())


def test_rotation_ignored_unless_enabled(floating):
    env, agent = floating
    env.reset(seed=0)
    a = torch.zeros(22)
    a[3:6] = 1.0
    env.step(a)
    assert torch.all(agent.controller.controllers["palm"]._target_qpos[0, 3:] == 0)
    cls = lh.FloatingLeapHand.with_action_config(enable_rotation=True, palm_step_scale=10.0)
    env2 = gym.make(
        "DexSinGraspTestHandOnly-v0", num_envs=1, sim_backend="physx_cpu", render_backend="none", robot_uids=cls
    )
    env2.reset(seed=0)
    palm2 = env2.unwrapped.agent.controller.controllers["palm"]
    assert palm2.translation_step == pytest.approx(10.0 / 60.0)
    env2.step(a)
    assert torch.allclose(palm2._target_qpos[0, 3:], torch.full((3,), 3.0 / 60.0))
    env2.close()


def test_finger_targets_follow_smoothing_law(floating):
    env, agent = floating
    env.reset(seed=0)
    fingers = agent.controller.controllers["fingers"]
    limits = agent.robot.get_qlimits()[0, fingers.active_joint_indices]
    lo, hi = limits[:, 0], limits[:, 1]
    prev = fingers._target_qpos.clone()
    rng = np.random.default_rng(0)
    for _ in range(5):
        f = torch.as_tensor(rng.uniform(-1, 1, 16), dtype=torch.float32)
        env.step(torch.cat([torch.zeros(6), f]))
        mapped = lo + (f + 1) / 2 * (hi - lo)
        expected = 0.1 * mapped + 0.9 * prev
        assert torch.allclose(fingers._target_qpos, expected, atol=1e-5)
        prev = expected
    # and the joints follow their targets: hold one target for 1 s
    f = torch.full((16,), 0.2)
    steps(env, torch.cat([torch.zeros(6), f]), 90)
    q = agent.robot.get_qpos()[0, fingers.active_joint_indices]
    assert torch.allclose(q, fingers._target_qpos[0], atol=0.02)


@pytest.mark.parametrize(
    "uid,dim", [("floating_leap_hand", 22), ("floating_leap_hand_mid", 19), ("floating_leap_hand_low", 12)]
)
def test_dexterity_variants_action_dims_and_coupling(uid, dim):
    env, agent = make(uid)
    assert env.action_space.shape == (dim,)
    fingers = agent.controller.controllers["fingers"]
    idx = fingers.active_joint_indices
    limits = agent.robot.get_qlimits()[0, idx]
    a = torch.zeros(dim)
    a[6:] = torch.linspace(-0.8, 0.9, dim - 6)
    steps(env, a, 120)
    q = agent.robot.get_qpos()[0, idx]
    u = 2 * (q - limits[:, 0]) / (limits[:, 1] - limits[:, 0]) - 1  # normalised joint positions
    if uid.endswith("low"):
        for group in lh.FINGER_FLEXION_JOINTS + [[14, 15]]:
            assert u[group].max() - u[group].min() < 0.05, (group, u[group])
        assert not torch.allclose(u[[1, 2, 3]], u[[5, 6, 7]], atol=0.05)  # different actions differ
    if uid.endswith(("mid", "low")):
        assert torch.allclose(q[lh.ABDUCTION_JOINTS], torch.zeros(3), atol=0.02)
    env.close()


def test_coupling_matrix_shapes():
    assert lh.coupling_matrix("full").shape == (16, 16)
    assert lh.coupling_matrix("mid").shape == (16, 13)
    assert lh.coupling_matrix("low").shape == (16, 6)
    with pytest.raises(ValueError, match="dexterity"):
        lh.coupling_matrix("ultra")


def test_nan_action_raises(floating):
    env, _ = floating
    env.reset(seed=0)
    a = torch.zeros(22)
    a[7] = float("nan")
    with pytest.raises(ValueError, match="NaN"):
        env.step(a)


def test_pd_joint_pos_mode_reaches_absolute_target():
    env, agent = make(control_mode="pd_joint_pos")
    assert env.action_space.shape == (22,)
    a = torch.zeros(22)
    a[2] = 0.05  # z joint 5 cm up
    steps(env, a, 120)
    assert agent.robot.get_qpos()[0, 2].item() == pytest.approx(0.05, abs=5e-3)
    env.close()


@pytest.mark.parametrize("mode", ["pd_joint_delta_pos", "pd_joint_target_delta_pos"])
def test_delta_control_modes_move_the_joint(mode):
    env, agent = make(control_mode=mode)
    assert env.action_space.shape == (22,)
    a = torch.zeros(22)
    a[2] = 1.0  # +0.02 m a step on the z joint
    steps(env, a, 5)
    steps(env, torch.zeros(22), 120)
    z = agent.robot.get_qpos()[0, 2].item()
    if mode == "pd_joint_target_delta_pos":
        assert z == pytest.approx(0.1, abs=5e-3)  # 5 steps x 0.02, then holds
    else:
        assert 0.005 < z < 0.1  # delta from the current position: moves up, never past the target sum
    env.close()


def test_link_constants_exist_on_robot(floating):
    _, agent = floating
    names = {link.name for link in agent.robot.get_links()}
    assert set(lh.HAND_LINKS) <= names and set(lh.FINGERTIP_LINKS) <= names
    assert len(lh.REWARD_POINT_NAMES) == 21
    palm, points = agent.hand_keypoints()
    assert points.shape == (1, 21, 3) and palm.shape == (1, 3)


def test_hand_gravity_is_off(floating):
    _, agent = floating
    assert all(bool(link.disable_gravity.all()) for link in agent.robot.get_links())


def test_xarm_rest_pose_puts_palm_above_table_and_palm_action_moves_it():
    env, agent = make("xarm6_leap_hand")
    assert env.action_space.shape == (22,)
    p = agent.palm_link.pose
    assert torch.allclose(p.p[0], torch.tensor([0.0, 0.0, 0.3]), atol=2e-3), p.p
    assert abs(abs(p.q[0, 0].item()) - 1.0) < 1e-3  # identity orientation: palm down, fingers +x
    steps(env, palm_action(), 60)
    assert (agent.palm_link.pose.p - p.p).norm().item() < 2e-3
    p0 = agent.palm_link.pose.p.clone()
    env.step(palm_action(z=0.3, dim=22))
    steps(env, palm_action(), 120)
    moved = agent.palm_link.pose.p - p0
    assert moved[0, 2].item() == pytest.approx(0.1, abs=0.01), moved
    env.close()


def _max_palm_rotation(env, tip: str, force) -> float:
    """Largest root rotation (rad) of the still-commanded hand over 1.5 s while ``force`` (N, world)
    pushes on the fingertip point of ``tip`` (the load a press on a block puts there)."""
    import numpy as np

    from dexsingrasp_ms.agents.leap_hand import FINGERTIP_POINT_OFFSET

    u = env.unwrapped
    env.reset(seed=0)
    comp = u.agent.robot.links_map[tip]._objs[0]

    def push():
        pose = comp.entity_pose
        point = pose.p + pose.to_transformation_matrix()[:3, :3] @ FINGERTIP_POINT_OFFSET
        comp.add_force_at_point(np.asarray(force, float), point)

    u._before_simulation_step = push
    worst = 0.0
    for _ in range(90):
        env.step(torch.zeros(1, 22))
        worst = max(worst, float(u.agent.robot.get_qpos()[0, 3:6].abs().max()))
    return worst


def test_the_default_palm_holds_its_orientation_under_a_10_newton_fingertip_load():
    """Issue: with rotation disabled the palm tilted ~0.09 rad under 4 N on a tip. Measured here:
    the root drives alone tilt it by 0.1-0.3 rad under 10 N; the default (``lock_rotation``) holds it
    within 0.01, and ``lock_rotation=False`` (the compliant palm the shipped policies were made on) does not."""
    import gymnasium as gym

    forces = ([0, 0, 10], [0, 0, -10], [10, 0, 0], [-10, 0, 0])
    loads = [(tip, f) for tip in ("fingertip", "thumb_fingertip") for f in forces]
    locked = gym.make("DexSinGrasp-SO", obs_mode="state")
    assert locked.unwrapped.agent.action_config.lock_rotation
    for tip, f in loads:
        assert _max_palm_rotation(locked, tip, f) < 0.01, (tip, f)
    obs = locked.unwrapped.get_obs()
    assert torch.isfinite(obs).all()  # the observation scales by the nominal limits, not the locked [0, 0]
    compliant = gym.make("DexSinGrasp-SO", obs_mode="state", action_config={"lock_rotation": False})
    assert _max_palm_rotation(compliant, "fingertip", [0, 0, 10]) > 0.1
