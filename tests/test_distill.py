"""Distillation end to end on the CPU: collect scripted-teacher data on D-4, replay it with
ManiSkill's replay tool, pre-train the encoder, train the student, evaluate it; plus the student
observation, resume and corrupted-data checks."""

from __future__ import annotations

import glob
import os
import shutil

import gymnasium as gym
import h5py
import numpy as np
import pytest
import torch

import dexsingrasp_ms  # noqa: F401
from dexsingrasp_ms.distill import trajectories as tj
from dexsingrasp_ms.distill.collect import CollectConfig, collect, episode_targets
from dexsingrasp_ms.envs import observation as ob

SEED_OFFSET = 100_000


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory):
    out = str(tmp_path_factory.mktemp("teacher") / "d4")
    cfg = CollectConfig(out_dir=out, episodes=4, mix={"D4": 1.0}, chunk_size=2, progress=False)
    summary = collect(cfg)
    assert summary["D4"]["kept"] == 4
    return out


@pytest.fixture(scope="module")
def encoder_path(data_dir, tmp_path_factory):
    from dexsingrasp_ms.distill.dataset import load_clouds
    from dexsingrasp_ms.distill.pretrain import PretrainConfig, pretrain_autoencoder

    clouds = load_clouds(data_dir, stride=20)
    path = str(tmp_path_factory.mktemp("enc") / "encoder.pt")
    pretrain_autoencoder(clouds, path, PretrainConfig(epochs=1, batch_size=16), progress=False)
    return path


@pytest.fixture(scope="module")
def student_path(data_dir, encoder_path, tmp_path_factory):
    from dexsingrasp_ms.distill.bc import BCConfig, train_student

    out = str(tmp_path_factory.mktemp("student"))
    summary = train_student(data_dir, encoder_path, out, BCConfig(epochs=2, progress=False, val_fraction=0.25))
    assert summary["epochs"] == 2 and summary["dataset"]["trajectories"] == 4
    return summary["best"]


# ------------------------------------------------------------------------------------ collection
def test_episode_targets_follow_the_paper_mix():
    from dexsingrasp_ms.distill.collect import PAPER_MIX

    t = episode_targets(1000, PAPER_MIX)
    assert t == {"D4": 100, "D6": 200, "D8": 200, "R4": 100, "R6": 200, "R8": 200}
    assert sum(episode_targets(7, PAPER_MIX).values()) == 7
    with pytest.raises(ValueError, match="Q9"):
        episode_targets(10, {"Q9": 1.0})


def test_collected_files_are_maniskill_trajectories(data_dir):
    chunks = tj.find_chunks(data_dir)
    assert [os.path.basename(c) for c in chunks] == ["D4_000000.json", "D4_000002.json"]
    seen = []
    for path in chunks:
        meta = tj.read_chunk_meta(path)
        assert meta["env_info"]["env_id"] == "dexsingrasp_ms:DexSinGrasp-D4"
        assert meta["env_info"]["max_episode_steps"] == 300
        assert meta["env_info"]["env_kwargs"]["obs_mode"] == "pointcloud"
        for ep_meta, ep in zip(
            meta["episodes"], tj.read_chunk(path, obs_keys=("pointcloud", "student_state", "state")), strict=True
        ):
            assert ep_meta["reset_kwargs"]["seed"] == ep_meta["episode_seed"] == SEED_OFFSET + ep.episode_id
            t = ep.length
            assert ep.obs["pointcloud"].shape == (t + 1, 1024, 3) and ep.obs["pointcloud"].dtype == np.float16
            assert ep.obs["student_state"].shape == (t + 1, ob.STUDENT_STATE_DIM)
            assert ep.obs["state"].shape == (t + 1, ob.OBS_DIM)
            assert ep.teacher_mean_action.shape == (t, 22)
            np.testing.assert_array_equal(ep.actions, ep.teacher_mean_action)
            assert ep.success[-1] and ep.terminated[-1] and not ep.success[:-1].any()  # kept: successful only
            # the cloud is the clutter without the robot: nothing near the palm at 0.3 m at the start
            assert ep.obs["pointcloud"][0, :, 2].max() < 0.12
            seen.append(ep.seed)
    assert sorted(seen) == [SEED_OFFSET + i for i in range(4)]


def test_maniskill_dataset_loader_reads_the_files(data_dir):
    from mani_skill.trajectory.dataset import ManiSkillTrajectoryDataset

    path = os.path.join(data_dir, "D4", "D4_000000.h5")
    ds = ManiSkillTrajectoryDataset(path, success_only=False, device="cpu")
    steps = sum(ep.length for ep in tj.read_chunk(path[:-3] + ".json"))
    assert len(ds) == steps
    item = ds[0]
    assert item["obs"]["pointcloud"].shape == (1024, 3) and item["action"].shape == (22,)


def test_replay_with_maniskill_reaches_the_same_final_state(data_dir, tmp_path):
    from mani_skill.trajectory import replay_trajectory as rt

    src = os.path.join(data_dir, "D4", "D4_000002")
    work = tmp_path / "replay"
    work.mkdir()
    for ext in (".h5", ".json"):
        shutil.copy(src + ext, work / ("D4_000002" + ext))
    rt.main(rt.Args(traj_path=str(work / "D4_000002.h5"), save_traj=True, count=1))
    out = [p for p in glob.glob(str(work / "D4_000002.*.h5"))]
    assert len(out) == 1
    first = tj.read_chunk_meta(src + ".json")["episodes"][0]["episode_id"]
    with h5py.File(src + ".h5") as a, h5py.File(out[0]) as b:
        ta, tb = a[f"traj_{first}"], b[sorted(b.keys())[0]]  # the replay numbers its episodes from 0
        assert ta["actions"].shape == tb["actions"].shape
        for group in ("actors", "articulations"):
            for name in ta["env_states"][group]:
                x = ta["env_states"][group][name][()]
                y = tb["env_states"][group][name][()]
                assert x.shape == y.shape
                np.testing.assert_allclose(x[-1], y[-1], atol=1e-5, err_msg=f"{group}/{name}")


def test_collection_resumes_without_duplicates(data_dir, tmp_path):
    out = str(tmp_path / "copy")
    shutil.copytree(data_dir, out)
    # an interrupted write leaves an .h5 without its .json: ignored, then overwritten
    open(os.path.join(out, "D4", "D4_000004.h5"), "wb").write(b"partial")
    cfg = CollectConfig(out_dir=out, episodes=4, mix={"D4": 1.0}, chunk_size=2, progress=False)
    assert collect(cfg)["D4"]["attempts_this_run"] == 0
    cfg.episodes = 5
    s = collect(cfg)["D4"]
    assert s["attempts_this_run"] == 1 and s["kept"] == 5
    ids = [ep["episode_id"] for p in tj.find_chunks(out) for ep in tj.read_chunk_meta(p)["episodes"]]
    assert ids == [0, 1, 2, 3, 4]
    cfg.seed_offset = 7
    with pytest.raises(ValueError, match="collection.json"):
        collect(cfg)


def test_corrupted_or_truncated_files_name_the_file(data_dir, tmp_path):
    base = tmp_path / "bad"
    shutil.copytree(os.path.join(data_dir, "D4"), base)
    h5 = str(base / "D4_000000.h5")
    js = str(base / "D4_000000.json")
    data = open(h5, "rb").read()
    open(h5, "wb").write(data[: len(data) // 2])
    with pytest.raises(tj.DatasetError, match="D4_000000.h5"):
        tj.read_chunk(js)
    open(js, "w").write("{not json")
    with pytest.raises(tj.DatasetError, match="D4_000000.json"):
        tj.read_chunk(js)
    h5b, jsb = str(base / "D4_000002.h5"), str(base / "D4_000002.json")
    with h5py.File(h5b, "a") as f:
        del f[sorted(f.keys())[0]]["teacher_mean_action"]
    with pytest.raises(tj.DatasetError, match=r"D4_000002.h5 \[traj_2\].*teacher_mean_action"):
        tj.read_chunk(jsb)
    with pytest.raises(FileNotFoundError, match="nowhere"):
        tj.find_chunks(str(tmp_path / "nowhere"))


# ------------------------------------------------------------------------------ student observation
def test_student_state_matches_a_per_env_reference_on_a_batch():
    g = torch.Generator().manual_seed(0)
    b, n = 16, 64
    robot = {name: torch.randn(b, k, generator=g) for name, k in ob.STUDENT_STATE_PIECES[:6]}
    time = ob.time_encoding(torch.arange(b))
    hand = torch.rand(b, 21, 3, generator=g)
    xyz = torch.rand(b, n, 3, generator=g)
    valid = torch.rand(b, n, generator=g) > 0.3
    valid[3] = False  # an empty cloud
    out = ob.student_state(robot, time, hand, xyz, valid, table_height=0.1)
    assert out.shape == (b, 147)
    s = ob.STUDENT_STATE_SLICES
    for i in range(b):
        pts = xyz[i][valid[i]]
        if len(pts) == 0:
            assert torch.all(out[i, s["cloud_centroid"]] == 0)
            assert torch.all(out[i, s["hand_cloud_dist"]] == ob.OBS_CLIP)
            continue
        c = pts.mean(0) - torch.tensor([0, 0, 0.1])
        torch.testing.assert_close(out[i, s["cloud_centroid"]], c)
        d = torch.stack([(pts - h).norm(dim=-1).min() for h in hand[i]])
        torch.testing.assert_close(out[i, s["hand_cloud_dist"]], d, atol=1e-4, rtol=0)
        torch.testing.assert_close(out[i, s["time"]], time[i].clamp(-5, 5))  # clipped like the teacher's


def test_env_student_observation(encoder_path):
    from dexsingrasp_ms.cloud_encoder import load_encoder

    env = gym.make("DexSinGrasp-D4", obs_mode="pointcloud", student_encoder=encoder_path, render_backend="cpu")
    try:
        obs, _ = env.reset(seed=3)
        for _ in range(3):
            obs, *_ = env.step(torch.zeros(1, 22))
        base = env.unwrapped
        assert obs["student"].shape == (1, ob.STUDENT_DIM) == (1, 275)
        assert env.observation_space["student"].shape == (1, 275)
        torch.testing.assert_close(obs["student"][:, :147], obs["student_state"])
        s = ob.STUDENT_STATE_SLICES
        xyzw = obs["pointcloud"]["xyzw"][0]
        pts = xyzw[xyzw[:, 3] > 0.5, :3].double()
        centroid = pts.mean(0)
        torch.testing.assert_close(obs["student_state"][0, s["cloud_centroid"]].double(), centroid, atol=1e-5, rtol=0)
        _, hand = base.agent.hand_keypoints()
        d = torch.cdist(hand[0].double(), pts).min(dim=1).values
        torch.testing.assert_close(obs["student_state"][0, s["hand_cloud_dist"]].double(), d, atol=1e-4, rtol=0)
        robot_ids = torch.cat([link.per_scene_id for link in base.agent.robot.links])
        assert not torch.isin(obs["pointcloud"]["segmentation"][0, :, 0].long(), robot_ids).any()
        feat = load_encoder(encoder_path)(obs["pointcloud"]["xyzw"][..., :3])
        torch.testing.assert_close(obs["student"][:, 147:], feat, atol=1e-5, rtol=0)
        # the shared pieces are the teacher's
        torch.testing.assert_close(
            obs["student_state"][:, :94], torch.cat([obs["agent"][k] for k, _ in ob.OBS_PIECES[:6]], 1)
        )
    finally:
        env.close()


def test_student_options_check_their_input(tmp_path):
    with pytest.raises(ValueError, match="student_obs"):
        gym.make("DexSinGrasp-D4", obs_mode="state", student_obs=True, render_backend="none")
    with pytest.raises(FileNotFoundError, match="no_encoder.pt"):
        gym.make("DexSinGrasp-D4", obs_mode="pointcloud", student_encoder=str(tmp_path / "no_encoder.pt"))


# ------------------------------------------------------------------------------------ training
def test_student_trains_and_evaluates_like_a_teacher(student_path):
    from dexsingrasp_ms.eval import EvalConfig, evaluate_task

    res = evaluate_task("D4", f"student:{student_path}", EvalConfig(episodes=1, progress=False))
    assert res["episodes"] == 1 and res["as"] <= 300 and res["policy"] == f"student:{student_path}"


def test_bc_resume_equals_a_straight_run(data_dir, encoder_path, tmp_path):
    from dexsingrasp_ms.distill.bc import BCConfig, train_student
    from dexsingrasp_ms.policies.student import load_student_checkpoint

    kw = dict(progress=False, network="transformer", checkpoint_every=1, val_fraction=0.25)
    train_student(data_dir, encoder_path, str(tmp_path / "a"), BCConfig(epochs=3, **kw))
    train_student(data_dir, encoder_path, str(tmp_path / "b"), BCConfig(epochs=2, **kw))
    train_student(data_dir, encoder_path, str(tmp_path / "b"), BCConfig(epochs=3, **kw))
    a = load_student_checkpoint(str(tmp_path / "a" / "last.pt"))
    b = load_student_checkpoint(str(tmp_path / "b" / "last.pt"))
    assert a["epoch"] == b["epoch"] == 3
    for k in a["model"]:
        torch.testing.assert_close(a["model"][k], b["model"][k], atol=1e-6, rtol=0)
    assert a["history"][-1]["train_mse"] < a["history"][0]["train_mse"]


def test_student_checkpoint_errors_name_the_file(tmp_path):
    from dexsingrasp_ms.policies.specs import PolicySpecError, make_policy
    from dexsingrasp_ms.policies.student import load_student_checkpoint

    bad = tmp_path / "broken.pt"
    bad.write_bytes(b"\x00garbage")
    with pytest.raises(ValueError, match="broken.pt"):
        load_student_checkpoint(str(bad))
    with pytest.raises(PolicySpecError, match="missing.pt"):
        make_policy(f"student:{tmp_path / 'missing.pt'}", 1)
    with pytest.raises(PolicySpecError, match="broken.pt"):
        make_policy(f"student:{bad}", 1)


def test_action_noise_executes_noisy_actions_and_labels_the_mean():
    from dexsingrasp_ms.distill.collect import make_collection_env, run_episode
    from dexsingrasp_ms.policies.specs import ZeroPolicy

    env, _ = make_collection_env("D4", CollectConfig())
    try:
        eps = [
            run_episode(env, ZeroPolicy(1), seed=5, episode_id=0, teacher="zero", action_noise=0.1) for _ in range(2)
        ]
    finally:
        env.close()
    ep = eps[0]
    assert np.all(ep.teacher_mean_action == 0) and not np.all(ep.actions == 0)
    assert 0.08 < float(ep.actions[:, :3].std()) < 0.12 and np.abs(ep.actions).max() <= 1.0
    np.testing.assert_array_equal(ep.actions, eps[1].actions)  # the noise is seeded by the episode seed


def test_scripted_teacher_follows_the_executed_actions():
    """The scripted controller integrates its own commands; told the executed (noisy) action, its
    palm and finger targets stay equal to the controllers' real targets."""
    from dexsingrasp_ms.policies import SingulateGraspPolicy

    env = gym.make("DexSinGrasp-D4", obs_mode="state", render_backend="none")
    try:
        obs, _ = env.reset(seed=1)
        pol = SingulateGraspPolicy(1)
        pol.reset()
        g = torch.Generator().manual_seed(0)
        for _ in range(40):
            a = (pol(obs) + 0.1 * torch.randn(1, 22, generator=g)).clamp(-1, 1)
            pol.executed(a)
            obs, *_ = env.step(a)
        ctrl = env.unwrapped.get_state_dict()["controller"]
        torch.testing.assert_close(pol.palm_target, ctrl["palm"]["target_qpos"][:, :3], atol=1e-5, rtol=0)
        torch.testing.assert_close(pol.finger_target, ctrl["fingers"]["target_qpos"], atol=1e-4, rtol=0)
    finally:
        env.close()


def test_student_states_the_cloud_source_it_learned_on(tmp_path):
    """A student trained on the mesh cloud source carries it in its env options (the evaluator and make_env_for
    then run it on that source); one trained on the rendered clouds states nothing (the env default)."""
    from dexsingrasp_ms.policies.student import StudentPolicy

    shipped = os.path.join(os.path.dirname(__file__), "..", "checkpoints", "student.pt")
    assert "pointcloud_source" not in StudentPolicy(shipped).env_kwargs
    ckpt = torch.load(shipped, map_location="cpu", weights_only=False)
    ckpt["pointcloud_source"] = "mesh"
    torch.save(ckpt, tmp_path / "mesh_student.pt")
    assert StudentPolicy(tmp_path / "mesh_student.pt").env_kwargs["pointcloud_source"] == "mesh"
