"""The registered DexSinGrasp tasks on the CPU (physx_cpu, 1 env)."""

import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
import torch

import dexsingrasp_ms
from dexsingrasp_ms.clutter.layout import Layout
from dexsingrasp_ms.clutter.snc import certify_snc
from dexsingrasp_ms.envs.observation import OBS_PIECES, OBS_SLICES
from dexsingrasp_ms.envs.pointcloud import CropBox
from dexsingrasp_ms.policies import TopDownGraspPolicy

IDS = [f"DexSinGrasp-{k}" for k in dexsingrasp_ms.TASKS]  # the cuboid tasks (Irregular: test_irregular.py)
_CACHE = {}


def get_env(env_id, obs_mode="state", **kwargs):
    key = (env_id, obs_mode, repr(sorted(kwargs.items())))
    if key not in _CACHE:
        render = "none" if obs_mode in ("state", "state_dict") else "cpu"
        _CACHE[key] = gym.make(
            env_id, obs_mode=obs_mode, num_envs=1, sim_backend="physx_cpu", render_backend=render, **kwargs
        )
    return _CACHE[key]


@pytest.fixture(scope="module", autouse=True)
def _close_envs():
    yield
    for env in _CACHE.values():
        env.close()
    _CACHE.clear()


def random_actions(env, n, seed=0):
    rng = np.random.default_rng(seed)
    return [torch.as_tensor(rng.uniform(-1, 1, env.action_space.shape), dtype=torch.float32) for _ in range(n)]


def test_all_ids_registered():
    assert IDS == [f"DexSinGrasp-{k}" for k in ("SO", "D4", "D6", "D8", "R4", "R6", "R8")]
    assert dexsingrasp_ms.ENV_IDS == IDS + ["DexSinGrasp-Irregular"]
    for env_id in dexsingrasp_ms.ENV_IDS:
        assert gym.spec(env_id).max_episode_steps == 300


def test_prefixed_id_works_without_import():
    code = (
        "import gymnasium as gym; "
        "env = gym.make('dexsingrasp_ms:DexSinGrasp-D8', num_envs=1, sim_backend='physx_cpu', render_backend='none'); "
        "obs, _ = env.reset(seed=0); print(tuple(obs.shape))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, check=False)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "(1, 168)" in out.stdout


@pytest.mark.parametrize("env_id", IDS)
@pytest.mark.parametrize("obs_mode", ["state", "state_dict", "pointcloud"])
def test_make_reset_step(env_id, obs_mode):
    env = get_env(env_id, obs_mode)
    obs, info = env.reset(seed=3)
    for a in random_actions(env, 5):
        obs, rew, term, trunc, info = env.step(a)
        assert torch.isfinite(rew).all()
    assert env.action_space.shape == (22,)
    if obs_mode == "state":
        assert obs.shape == (1, 168)
        assert (obs.abs() <= 5.0).all()
    elif obs_mode == "state_dict":
        names = [n for n, _ in OBS_PIECES]
        flat = {**obs["agent"], **obs["extra"]}
        assert sorted(flat) == sorted(names)
    else:
        assert obs["pointcloud"]["xyzw"].shape == (1, 1024, 4)
    for key in ("success", "fail", "elapsed_steps", "first_success_step", "reward_terms"):
        assert key in info
    assert int(info["elapsed_steps"][0]) == 5


@pytest.mark.parametrize("env_id", IDS)
def test_seeded_reset_is_deterministic_and_state_round_trips(env_id):
    env = get_env(env_id)
    obs_a, _ = env.reset(seed=11)
    obs_b, _ = env.reset(seed=12)
    obs_c, _ = env.reset(seed=11)
    assert torch.equal(obs_a, obs_c)
    if env_id != "DexSinGrasp-SO":
        assert not torch.equal(obs_a, obs_b)  # a different layout
    u = env.unwrapped
    for a in random_actions(env, 3, seed=1):
        env.step(a)
    state = u.get_state()
    acts = random_actions(env, 4, seed=2)
    first = [env.step(a)[0] for a in acts]
    u.set_state(state)
    second = [env.step(a)[0] for a in acts]
    # PhysX does not restore its solver warm-start cache, so replayed steps agree to ~1e-5 in
    # positions; the 10x-scaled joint forces then differ by up to ~2e-4
    for x, y in zip(first, second, strict=False):
        assert torch.allclose(x, y, atol=1e-3)


def test_state_and_state_dict_agree():
    a = get_env("DexSinGrasp-D6", "state").reset(seed=5)[0]
    d = get_env("DexSinGrasp-D6", "state_dict").reset(seed=5)[0]
    flat = {**d["agent"], **d["extra"]}
    for name, _ in OBS_PIECES:
        assert torch.allclose(a[:, OBS_SLICES[name]], flat[name]), name


def test_nan_action_raises():
    env = get_env("DexSinGrasp-D4")
    env.reset(seed=0)
    a = torch.zeros(22)
    a[3] = float("nan")
    with pytest.raises(ValueError, match="NaN"):
        env.step(a)


def test_bad_arguments_name_the_bad_value():
    with pytest.raises(gym.error.Error, match="DexSinGrasp-D9"):
        gym.make("DexSinGrasp-D9")
    with pytest.raises(ValueError, match="rgbx"):
        gym.make("DexSinGrasp-D8", obs_mode="rgbx", sim_backend="physx_cpu")
    with pytest.raises(ValueError, match="split"):
        gym.make("DexSinGrasp-R8", split="val", sim_backend="physx_cpu")
    with pytest.raises(ValueError, match="dexterity"):
        gym.make("DexSinGrasp-D8", dexterity="ultra", sim_backend="physx_cpu")
    with pytest.raises(ValueError, match="crowded"):
        gym.make("DexSinGrasp-R4", arrangements="crowded", sim_backend="physx_cpu")
    with pytest.raises(ValueError, match=r"palm_step_scale .*-3\.5"):
        gym.make("DexSinGrasp-D8", action_config={"palm_step_scale": -3.5}, sim_backend="physx_cpu")
    with pytest.raises(ValueError, match="finger_smoothing"):
        gym.make("DexSinGrasp-D8", action_config={"finger_smoothing": 0.0}, sim_backend="physx_cpu")
    with pytest.raises(ValueError, match="num_points .* 0"):
        gym.make("DexSinGrasp-D8", obs_mode="pointcloud", num_points=0, sim_backend="physx_cpu")


def test_piece_masses_are_the_originals():
    """Every 1x1 cube, the target and the 1x1 neighbours alike, weighs 0.365 kg (500 kg/m^3, 9 cm);
    the 1x2 and 1x3 pieces are at 1000 kg/m^3 (1.458 and 2.187 kg)."""
    u = get_env("DexSinGrasp-R4").unwrapped
    assert float(u.target.get_mass()[0]) == pytest.approx(0.3645, rel=1e-5)
    for row in u.pieces:
        masses = [float(actor.get_mass()[0]) for actor in row]
        assert masses == pytest.approx([0.3645, 2 * 0.729, 3 * 0.729], rel=1e-5)
    d = get_env("DexSinGrasp-D8").unwrapped
    assert {round(float(row[0].get_mass()[0]), 4) for row in d.pieces} == {0.3645}


def test_hand_body_damping_is_an_option_on_every_floating_hand_link():
    """``body_damping`` sets the original's linear and angular damping on all the floating hand's links;
    the default leaves PhysX's (0.05 angular; what the shipped policies were made on)."""
    from dexsingrasp_ms import scene_config as sc

    damped = get_env("DexSinGrasp-SO", action_config={"body_damping": sc.ORIGINAL_HAND_BODY_DAMPING}).unwrapped
    links = damped.agent.robot.links
    assert len(links) > 17  # the 6 dummy root links too
    for link in links:
        assert float(link._objs[0].linear_damping) == 100.0 and float(link._objs[0].angular_damping) == 100.0
    plain = get_env("DexSinGrasp-SO").unwrapped
    assert all(float(link._objs[0].linear_damping) < 1.0 for link in plain.agent.robot.links)


def test_arrangement_sets_are_selectable():
    """R-n draws the loose arrangements by default and the tight ones with ``arrangements="tight"``."""
    from dexsingrasp_ms.clutter.arrangements import load_random_arrangements
    from dexsingrasp_ms.tasks import TIGHT_RANDOM_DATA

    assert np.array_equal(get_env("DexSinGrasp-R4").unwrapped._arrangements_np, load_random_arrangements(4, "train"))
    tight = get_env("DexSinGrasp-R4", arrangements="tight").unwrapped
    assert np.array_equal(tight._arrangements_np, load_random_arrangements(4, "train", TIGHT_RANDOM_DATA))


def _layouts(env, seeds):
    u = env.unwrapped
    out = []
    for s in seeds:
        env.reset(seed=s)
        arr = u.layout_arrays()[0].numpy()
        keep = arr[:, 3] >= 0
        keep[0] = True
        out.append(
            Layout(xy=arr[keep, :2], yaw=arr[keep, 2], types=np.where(arr[keep, 3] < 0, 0, arr[keep, 3]).astype(int))
        )
    return out


@pytest.mark.parametrize("env_id", ["DexSinGrasp-D8", "DexSinGrasp-R8"])
def test_every_8_neighbour_layout_is_singulation_necessary(env_id):
    for layout in _layouts(get_env(env_id), range(12)):
        report = certify_snc(layout)
        assert report.ok, report.reason


@pytest.mark.parametrize("n", [4, 6, 8])
def test_dense_gaps_are_one_centimetre(n):
    from dexsingrasp_ms.clutter.geometry import polygon_distance
    from dexsingrasp_ms.clutter.layout import footprints

    for layout in _layouts(get_env(f"DexSinGrasp-D{n}"), range(6)):
        assert len(layout.xy) == n + 1
        polys = footprints(layout)
        gaps = [
            polygon_distance(polys[0], p)
            for p, (x, y) in zip(polys[1:], layout.xy[1:], strict=False)
            if abs(x) < 1e-3 or abs(y) < 1e-3
        ]
        assert gaps and all(abs(g - 0.01) <= 1e-3 for g in gaps), gaps


@pytest.mark.parametrize("env_id", IDS[1:])
def test_no_two_objects_overlap_at_reset(env_id):
    from dexsingrasp_ms.clutter.geometry import polygons_overlap
    from dexsingrasp_ms.clutter.layout import footprints

    for layout in _layouts(get_env(env_id), range(6)):
        polys = footprints(layout)
        for i in range(len(polys)):
            for j in range(i + 1, len(polys)):
                assert not polygons_overlap(polys[i], polys[j]), (i, j)


@pytest.mark.parametrize("env_id", IDS)
def test_zero_hand_action_moves_no_object(env_id):
    env = get_env(env_id)
    env.reset(seed=7)
    u = env.unwrapped
    p0 = torch.cat([u.target.pose.p[:, None], u.neighbour_positions()], dim=1).clone()
    for _ in range(60):
        env.step(torch.zeros(22))
    p1 = torch.cat([u.target.pose.p[:, None], u.neighbour_positions()], dim=1)
    moved = (p1 - p0).norm(dim=-1).max().item()
    assert moved < 2e-3, moved


def topdown_success_rate(env_id, seeds):
    env = get_env(env_id)
    wins = 0
    for s in seeds:
        obs, _ = env.reset(seed=s)
        policy = TopDownGraspPolicy(1)
        for _ in range(300):
            obs, _, term, trunc, info = env.step(policy(obs))
            if term.any() or trunc.any():
                break
        wins += int(info["success"][0])
    return wins / len(seeds)


def test_target_is_not_graspable_without_singulation(capsys):
    so = topdown_success_rate("DexSinGrasp-SO", range(4))
    d8 = topdown_success_rate("DexSinGrasp-D8", range(8))
    with capsys.disabled():
        print(f"\n[top-down close-and-lift] SO success {so:.0%}, D-8 success {d8:.0%}")
    assert so >= 0.75
    assert d8 <= 0.125


@pytest.mark.slow
def test_a_direct_grasp_succeeds_more_often_on_the_loose_random_arrangements_than_on_the_dense_grid(capsys):
    """The paper's ordering of its direct-grasp baseline ("looser gaps allow direct grasps"): R-n above
    D-n at n = 4 and 6, R-8 (singulation-necessary too) at least D-8; selection seeds, not test seeds."""
    seeds = range(900000, 900030)
    sr = {t: topdown_success_rate(f"DexSinGrasp-{t}", seeds) for t in ("D4", "R4", "D6", "R6", "D8", "R8")}
    with capsys.disabled():
        print(f"\n[top-down close-and-lift, {len(seeds)} episodes] " + ", ".join(f"{t} {v:.0%}" for t, v in sr.items()))
    assert sr["R4"] > sr["D4"] and sr["R6"] > sr["D6"] and sr["R8"] >= sr["D8"]


def test_success_latches_and_records_first_step():
    env = get_env("DexSinGrasp-SO")
    obs, _ = env.reset(seed=0)
    u = env.unwrapped
    policy = TopDownGraspPolicy(1)
    first = None
    for t in range(300):
        obs, rew, term, _, info = env.step(policy(obs))
        if info["success"][0] and first is None:
            first = t + 1
            assert int(info["first_success_step"][0]) == first
            break
    assert first is not None
    # move the target away from the goal: success stays latched
    state = u.get_state_dict()
    u.target.set_pose(u.target.pose.__class__.create_from_pq(torch.tensor([[0.3, 0.3, 0.045]])))
    info = u.get_info()
    assert bool(info["success"][0]) and int(info["first_success_step"][0]) == first
    u.set_state_dict(state)


@pytest.mark.parametrize("mode", ["dense", "normalized_dense", "sparse"])
def test_reward_modes(mode):
    env = get_env("DexSinGrasp-D4", reward_mode=mode)
    env.reset(seed=0)
    _, rew, *_ = env.step(torch.zeros(22))
    if mode == "sparse":
        assert rew.item() == 0.0
    elif mode == "dense":
        assert -5.0 < rew.item() < 0.0  # approach stage: negative distances
    else:
        assert -1.5 < rew.item() < 0.0


@pytest.mark.parametrize("env_id", ["DexSinGrasp-R4", "DexSinGrasp-SO"])
def test_sparse_reward_mode_skips_the_reward_terms_and_keeps_every_other_number(env_id):
    """The imitation trainers and the evaluator run reward_mode="sparse": the env computes no reward
    terms then, and its observations, success and singulation numbers equal the dense env's."""
    from dexsingrasp_ms.policies import SingulateGraspPolicy

    runs = {}
    for mode in ("dense", "sparse"):
        env = get_env(env_id, reward_mode=mode)
        policy = SingulateGraspPolicy(1)
        obs, _ = env.reset(seed=3)
        rows = []
        for _ in range(40):
            obs, rew, _, _, info = env.step(policy(obs))
            rows.append((obs.clone(), info["success"].clone(), info["singulation_success"].clone(),
                         info["min_neighbour_displacement"].clone(), info["singulation_dist"].clone(), rew))
        runs[mode] = (rows, info)
    (dense, dense_info), (sparse, sparse_info) = runs["dense"], runs["sparse"]
    assert "reward_terms" in dense_info and "reward_terms" not in sparse_info
    for d, s in zip(dense, sparse, strict=True):
        for a, b in zip(d[:5], s[:5], strict=True):
            assert torch.equal(a, b)
        assert s[5].item() == float(s[1].item())  # sparse reward: success (the tasks never fail)


def test_singulation_reward_can_be_switched_off():
    on = get_env("DexSinGrasp-D8")
    off = get_env("DexSinGrasp-D8", reward_config=dict(singulation=False))
    for env in (on, off):
        env.reset(seed=0)
        u = env.unwrapped
        # push one neighbour 3 cm sideways: r_sing needs *every* neighbour moved, so move all
        for row in u.pieces:
            a = row[0]
            p = a.pose.p.clone()
            p[:, :2] *= 1.3
            a.set_pose(a.pose.__class__.create_from_pq(p, a.pose.q))
    r_on = on.unwrapped.get_info()["reward_terms"]["r_sing"].item()
    r_off = off.unwrapped.get_info()["reward_terms"]["r_sing"].item()
    assert r_on == pytest.approx(1.0, abs=1e-4) and r_off == 0.0


@pytest.mark.parametrize("env_id", ["DexSinGrasp-D8", "DexSinGrasp-R6", "DexSinGrasp-SO"])
def test_point_cloud_is_cropped_table_free_and_sees_the_clutter(env_id):
    env = get_env(env_id, "pointcloud")
    obs, _ = env.reset(seed=2)
    u = env.unwrapped
    pc = obs["pointcloud"]
    xyz, seg = pc["xyzw"][0, :, :3], pc["segmentation"][0, :, 0].long()
    assert xyz.shape == (1024, 3) and (pc["xyzw"][0, :, 3] == 1).all()
    box = CropBox()
    assert (xyz[:, 0] >= box.x[0]).all() and (xyz[:, 0] <= box.x[1]).all()
    assert (xyz[:, 1] >= box.y[0]).all() and (xyz[:, 1] <= box.y[1]).all()
    assert (xyz[:, 2] >= box.z[0]).all() and (xyz[:, 2] <= box.z[1]).all()
    assert not (seg == int(u.table.per_scene_id[0])).any()
    assert (seg == int(u.target.per_scene_id[0])).sum() >= 20
    mask = u._slot_type[0] >= 0
    types = u.piece_types
    for s in torch.nonzero(mask).flatten().tolist():
        actor = u.pieces[s][types.index(int(u._slot_type[0, s]))]
        assert (seg == int(actor.per_scene_id[0])).sum() >= 5, f"neighbour {s} not seen"
    assert len(torch.unique(xyz, dim=0)) >= 1000  # distinct points, not one point repeated
    assert env.observation_space["pointcloud"]["xyzw"].shape == (1, 1024, 4)


def test_hand_pressed_down_does_not_tunnel_into_the_clutter():
    env = get_env("DexSinGrasp-D8")
    env.reset(seed=0)
    u = env.unwrapped
    down = torch.zeros(22)
    down[2] = -1.0  # full-speed descent onto the 3x3 block, fingers at mid-range
    lowest = 1.0
    for _ in range(90):
        env.step(down)
        _, points = u.agent.hand_keypoints()
        lowest = min(lowest, points[0, :, 2].min().item())
    # the cubes' tops are at 9 cm: every hand point stays above them, the palm joint stopped far
    # above its -0.32 m limit, and no cube was pushed into the table
    assert lowest > 0.09, lowest
    assert u.agent.robot.get_qpos()[0, 2].item() > -0.15
    z = torch.cat([u.target.pose.p[:, None], u.neighbour_positions()], dim=1)[0, :, 2]
    assert (z > 0.044).all(), z


@pytest.mark.parametrize(
    "kwargs,dim", [({"robot_uids": "xarm6_leap_hand"}, 22), ({"dexterity": "mid"}, 19), ({"dexterity": "low"}, 12)]
)
def test_robot_variants_in_the_task(kwargs, dim):
    env = get_env("DexSinGrasp-D8", **kwargs)
    obs, _ = env.reset(seed=1)
    u = env.unwrapped
    assert env.action_space.shape == (dim,) and obs.shape == (1, 168)
    assert torch.allclose(u.agent.palm_link.pose.p[0], torch.tensor([0.0, 0.0, 0.3]), atol=3e-3)
    p0 = torch.cat([u.target.pose.p[:, None], u.neighbour_positions()], dim=1).clone()
    for _ in range(60):
        obs, *_ = env.step(torch.zeros(dim))
    p1 = torch.cat([u.target.pose.p[:, None], u.neighbour_positions()], dim=1)
    assert (p1 - p0).norm(dim=-1).max().item() < 2e-3
    assert (obs[:, OBS_SLICES["prev_action"]][0, dim:] == 0).all()  # zero-padded to 22


def _physx_drive_targets(u) -> torch.Tensor:
    robot = u.agent.robot
    joints = [robot.active_joints[i]._objs[0] for i in u.agent.obs_joint_indices.tolist()]
    return torch.from_numpy(np.concatenate([j.get_drive_target() for j in joints]))[None]


@pytest.mark.parametrize("kwargs", [{}, {"dexterity": "low"}, {"robot_uids": "xarm6_leap_hand"}])
def test_drive_targets_and_target_velocities_equal_what_physx_holds(kwargs):
    """The step path's shortcuts read the same float32s as PhysX: the drive targets (the floating
    hands' controllers keep them; the xArm's arm joints are read from PhysX) after resets, steps and
    a state restore, and the target's velocities (ManiSkill's properties)."""
    env = get_env("DexSinGrasp-D4", **kwargs)
    u = env.unwrapped
    assert bool(u.agent._held_target_controllers()) == ("robot_uids" not in kwargs)
    checked = 0
    for seed in (3, 4):
        env.reset(seed=seed)
        assert torch.equal(u.agent.drive_targets(), _physx_drive_targets(u))
        for i, a in enumerate(random_actions(env, 25, seed=seed)):
            env.step(a)
            if i == 10:
                state = u.get_state()
            assert torch.equal(u.agent.drive_targets(), _physx_drive_targets(u))
            lin, ang = u._target_velocities()
            assert torch.equal(lin, u.target.linear_velocity) and torch.equal(ang, u.target.angular_velocity)
            checked += int(lin.abs().sum() > 0)
        u.set_state(state)
        assert torch.equal(u.agent.drive_targets(), _physx_drive_targets(u))
    assert checked > 0  # the target moved in some steps: the velocities compared were not all zero


def test_episode_layout_is_what_the_seeded_reset_places_without_touching_the_env():
    """``episode_layout(seed)`` (the trainer's ``--layout-side-pieces`` reads layouts with it) equals the
    layout that ``reset(seed=seed)`` places, pose noise included, and leaves torch's RNG as it was."""
    env = get_env("DexSinGrasp-R4", domain_randomization=dict(object_pos_noise=0.01, object_yaw_noise=0.1))
    u = env.unwrapped
    env.reset(seed=0)
    for seed in (5, 1_100_007, 5):
        torch.manual_seed(123)
        expected = torch.rand(1)
        torch.manual_seed(123)
        xy, _yaw, types = u.episode_layout(seed)
        assert torch.equal(torch.rand(1), expected)  # the caller's torch RNG stream is untouched
        env.reset(seed=seed)
        assert torch.equal(xy, u._neigh_init[:, :, :2]) and torch.equal(types, u._slot_type)
        active = types[0] >= 0
        assert (xy[0, active].norm(dim=-1) > 0.09).all()  # neighbours, not the target at the origin


def test_time_encoding_of_the_env_is_the_encoding_of_its_step_count_also_past_the_table():
    from dexsingrasp_ms.envs import observation as ob

    env = get_env("DexSinGrasp-D4")
    env.reset(seed=0)
    u = env.unwrapped
    for count in (0, 5, 299, 1200, 1201, 5000):  # the table ends at 4 x 300 steps
        u._elapsed_steps[:] = count
        assert torch.equal(u._time_encoding(), ob.time_encoding(torch.tensor([count]))), count
    env.reset(seed=0)


@pytest.mark.parametrize("env_id", ["DexSinGrasp-D8", "DexSinGrasp-Irregular"])
def test_packed_pose_reads_equal_each_body_read_alone(env_id):
    """The CPU pose reader takes every body's pose from one ``pack_poses`` of the scene: the same
    float32s as each SAPIEN handle's own pose, after a reset and after steps that move the bodies."""
    env = get_env(env_id)
    u = env.unwrapped
    gen = torch.Generator().manual_seed(3)
    for seed in (0, 1):
        env.reset(seed=seed)
        for step in range(12):
            for reader in (u._pose_reader, u.agent._pose_reader):
                got = reader()
                assert reader._packed is not None  # (the packed path, not the per-body fallback)
                assert torch.equal(got, torch.from_numpy(reader._read_each())[None]), (seed, step)
            env.step(torch.rand(1, 22, generator=gen) * 2 - 1)


def test_pose_reader_falls_back_to_each_body_once_the_packed_rows_cannot_be_found(monkeypatch):
    from dexsingrasp_ms.pose_reader import PoseReader

    env = get_env("DexSinGrasp-D4")
    env.reset(seed=0)
    u = env.unwrapped
    reader = PoseReader(u.scene, [u.target, *u.agent.hand_links])
    calls = []
    monkeypatch.setattr(PoseReader, "_locate", lambda self: calls.append(1))  # (returns None: not packable)
    for _ in range(3):
        assert torch.equal(reader(), torch.from_numpy(reader._read_each())[None])
        env.step(torch.zeros(1, 22))
    assert len(calls) == 1 and reader._packed is False
