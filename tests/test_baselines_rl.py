"""The Multi-Stage switch on synthetic states, the SR / AS evaluator, and tiny end-to-end runs of the
GraspReward-Only and Multi-Stage baselines."""

import json
from dataclasses import replace

import pytest
import torch

from dexsingrasp_ms import OBS_SLICES
from dexsingrasp_ms.eval.runner import EvalConfig, evaluate_task, selection_metrics
from dexsingrasp_ms.policies.multi_stage import mean_neighbour_distance
from dexsingrasp_ms.rl import MultiStagePolicy, PPOConfig
from dexsingrasp_ms.rl.baselines import (
    GraspRewardOnlyConfig,
    MultiStageConfig,
    run_grasp_reward_only,
    run_multi_stage,
)

SING = OBS_SLICES["singulation_dist"]


class Constant:
    """A policy that always returns ``value``; records its resets."""

    def __init__(self, value: float):
        self.value, self.resets = value, []
        self.obs_dim, self.act_dim = 168, 22

    def reset(self, env_idx=None):
        self.resets.append(env_idx)

    def __call__(self, obs):
        return torch.full((obs.shape[0], 22), self.value)


def states(*rows):
    obs = torch.zeros(len(rows), 168)
    for i, d in enumerate(rows):
        obs[i, SING.start : SING.start + len(d)] = torch.tensor(d)
    return obs


def test_mean_distance_ignores_the_zero_padding():
    d = mean_neighbour_distance(states([0.2, 0.1], [0.1, 0.1, 0.1414, 0.1414], []))
    torch.testing.assert_close(d[:2], torch.tensor([0.15, 0.1207]))
    assert d[2] == float("inf")


def test_switch_fires_exactly_when_the_distance_criterion_is_met():
    sing, grasp = Constant(-1.0), Constant(1.0)
    policy = MultiStagePolicy(sing, grasp, threshold=0.16, latched=True)
    dense8 = [0.1, 0.1, 0.1, 0.1, 0.1414, 0.1414, 0.1414, 0.1414]
    # env 0: D-8 start (mean 0.12); env 1: mean 0.17; env 2: mean exactly 0.16 (not > 0.16);
    # env 3: no neighbours; env 4: [0.3, 0.01] mean 0.155 (would be 0.04 if the padding counted)
    obs = states(dense8, [0.17, 0.17], [0.16, 0.16], [], [0.3, 0.01])
    a = policy(obs)
    assert a[:, 0].tolist() == [-1.0, 1.0, -1.0, 1.0, -1.0]
    assert policy.criterion(obs).tolist() == [False, True, False, True, False]
    # next step: env 0 pushed apart (0.2 each) switches; env 1 drops back to 0.1 but stays latched;
    # env 2 just above the threshold switches
    a = policy(states([0.2] * 8, [0.1, 0.1], [0.1601, 0.16], [], [0.3, 0.01]))
    assert a[:, 0].tolist() == [1.0, 1.0, 1.0, 1.0, -1.0]
    assert policy.switched.tolist() == [True, True, True, True, False]
    # per-env reset: env 1 starts over with the singulation policy
    policy.reset(env_idx=torch.tensor([1]))
    assert sing.resets[-1].tolist() == [1] and grasp.resets[-1].tolist() == [1]
    a = policy(states(dense8, dense8, dense8, [], [0.3, 0.01]))
    assert a[:, 0].tolist() == [1.0, -1.0, 1.0, 1.0, -1.0]
    policy.reset()
    a = policy(states(dense8, dense8))  # a new batch size after a full reset
    assert a[:, 0].tolist() == [-1.0, -1.0]


def test_by_default_the_switch_follows_the_distance_each_step_as_the_original():
    policy = MultiStagePolicy(Constant(-1.0), Constant(1.0), threshold=0.16)
    assert policy.env_kwargs == {}
    assert policy(states([0.17, 0.17], [0.1, 0.1]))[:, 0].tolist() == [1.0, -1.0]
    # env 0's neighbour closes in again: back to singulation; env 1 pushed apart: grasp
    assert policy(states([0.1, 0.17], [0.2, 0.2]))[:, 0].tolist() == [-1.0, 1.0]


def test_both_stages_must_be_made_on_one_hand():
    sing, grasp = Constant(-1.0), Constant(1.0)
    sing.env_kwargs = {"action_config": {"lock_rotation": False}}
    with pytest.raises(ValueError, match="lock_rotation"):
        MultiStagePolicy(sing, grasp)
    grasp.env_kwargs = {"action_config": {"lock_rotation": False}}
    assert MultiStagePolicy(sing, grasp).env_kwargs == grasp.env_kwargs


def test_selection_metrics_count_failures_as_the_episode_limit():
    """The trainers' selection numbers are the shared evaluator's, in the trainers' units."""
    from dexsingrasp_ms.policies import TopDownGraspPolicy

    quick = EvalConfig(episodes=2, progress=False, env_kwargs={"max_episode_steps": 5})
    m = selection_metrics(evaluate_task("SO", Constant(0.0), quick))
    assert m == dict(success_rate=0.0, avg_steps=5.0, episodes=2, successes=0)
    res = evaluate_task("SO", TopDownGraspPolicy(1), EvalConfig(episodes=1, progress=False))
    m = selection_metrics(res)
    # the scripted top-down grasp lifts a lone cube: AS = its first success step
    assert m["successes"] == 1 and 150 < m["avg_steps"] < 300 and m["avg_steps"] == res["first_success_step"][0]


def test_the_evaluator_leaves_the_callers_rng_alone():
    torch.manual_seed(5)
    expected = torch.rand(3)
    torch.manual_seed(5)
    evaluate_task("SO", Constant(0.0), EvalConfig(episodes=1, progress=False, env_kwargs={"max_episode_steps": 2}))
    assert torch.equal(torch.rand(3), expected)


def test_success_key_counts_another_info_flag():
    """A singulation-only policy is selected on ``singulation_success``: the key replaces ``success``.
    The top-down grasp succeeds on this episode (test above); counted on ``fail`` (never True) it fails."""
    from dexsingrasp_ms.policies import TopDownGraspPolicy

    res = evaluate_task("SO", TopDownGraspPolicy(1), EvalConfig(episodes=1, progress=False, success_key="fail"))
    assert res["success_key"] == "fail" and res["successes"] == 0 and res["as"] == 300.0


TINY = PPOConfig(iterations=1, horizon=2, num_minibatches=1, update_epochs=1, actor_hidden=(16,), critic_hidden=(16,),
                 eval_episodes=0, progress=False)  # fmt: skip
QUICK_EVAL = EvalConfig(episodes=1, progress=False, env_kwargs={"max_episode_steps": 5})


def test_grasp_reward_only_trains_on_so_without_singulation_then_evaluates(tmp_path):
    cfg = GraspRewardOnlyConfig(
        run_dir=str(tmp_path), algo="ppo", ppo=replace(TINY, env_id="DexSinGrasp-D8"), tasks=("D4",), eval=QUICK_EVAL
    )
    out = run_grasp_reward_only(cfg)
    train_cfg = json.loads((tmp_path / "train" / "config.json").read_text())
    assert train_cfg["env_id"] == "DexSinGrasp-SO"  # forced
    assert json.loads(train_cfg["env_kwargs"])["reward_config"] == {"singulation": False}
    d4 = out["results"]["D4"]
    assert (d4["sr"], d4["as"], d4["episodes"], d4["seeds"]) == (0.0, 5.0, 1, [0])  # the evaluator's record
    saved = json.loads((tmp_path / "results.json").read_text())
    assert saved["method"] == "GraspReward-Only" and "D4" in saved["tasks"] and saved["checkpoint"] == out["checkpoint"]
    assert "D-4 SR (%)" in (tmp_path / "table.md").read_text()  # the paper's table, the shared writer


def test_grasp_reward_only_default_trainer_is_the_teacher_trainer_on_so(tmp_path):
    from dexsingrasp_ms.rl.teacher import TeacherConfig

    teacher = TeacherConfig(
        env_id="DexSinGrasp-D8", demo_episodes=2, rounds=0, bc_steps=5, bc_batch=32, eval_episodes=1,
        progress=False, actor_hidden=(16,), critic_hidden=(16,),
    )  # fmt: skip
    cfg = GraspRewardOnlyConfig(run_dir=str(tmp_path), teacher=teacher, tasks=("D4",), eval=QUICK_EVAL)
    assert GraspRewardOnlyConfig().algo == "teacher"
    out = run_grasp_reward_only(cfg)
    ckpt = torch.load(out["checkpoint"], map_location="cpu", weights_only=True)
    assert ckpt["config"]["env_id"] == "DexSinGrasp-SO"  # forced: grasp demonstrations from SO only
    assert json.loads(ckpt["config"]["env_kwargs"])["reward_config"] == {"singulation": False}
    assert out["results"]["D4"]["episodes"] == 1


def test_multi_stage_default_is_the_scripted_singulation_then_the_shipped_so_teacher(tmp_path):
    cfg = MultiStageConfig()
    assert (cfg.sing_spec, cfg.grasp_checkpoint) == ("scripted-singulation", "checkpoints/teacher_SO.pt")
    out = run_multi_stage(replace(cfg, run_dir=str(tmp_path), tasks=("D4",), eval=QUICK_EVAL))
    assert out["singulation_checkpoint"] == "scripted-singulation" and not (tmp_path / "singulation").exists()
    assert out["results"]["D4"]["episodes"] == 1


def test_multi_stage_trains_both_policies_then_evaluates(tmp_path):
    cfg = MultiStageConfig(
        run_dir=str(tmp_path),
        sing=replace(TINY, env_id="DexSinGrasp-D4", eval_success_key="singulation_success"),
        grasp=TINY,
        sing_spec=None,
        grasp_checkpoint=None,
        tasks=("D4",),
        eval=QUICK_EVAL,
    )
    out = run_multi_stage(cfg)
    sing_cfg = json.loads((tmp_path / "singulation" / "config.json").read_text())
    grasp_cfg = json.loads((tmp_path / "grasp" / "config.json").read_text())
    assert json.loads(sing_cfg["env_kwargs"])["reward_config"] == {"objective": "singulation"}
    assert grasp_cfg["env_id"] == "DexSinGrasp-SO"
    assert json.loads(grasp_cfg["env_kwargs"])["reward_config"] == {"singulation": False}
    assert out["threshold"] == pytest.approx(0.16) and out["results"]["D4"]["episodes"] == 1
    # reuse both trained policies without training again
    again = run_multi_stage(
        replace(
            cfg,
            run_dir=str(tmp_path / "reuse"),
            sing_checkpoint=out["singulation_checkpoint"],
            grasp_checkpoint=out["grasp_checkpoint"],
        )  # fmt: skip
    )
    outcome = lambda r: {t: (v["seeds"], v["success"], v["first_success_step"]) for t, v in r["results"].items()}  # noqa: E731
    assert outcome(again) == outcome(out)
    assert not (tmp_path / "reuse" / "singulation").exists()
