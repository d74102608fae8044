"""The CPU teacher trainer: its loss pieces against hand-computed values, expert-labelled rollouts,
a tiny SO run that learns, exact resume at a round boundary, and errors that name bad files."""

from __future__ import annotations

import math
import os
from dataclasses import replace

import pytest
import torch

from dexsingrasp_ms.policies.checkpoint import load_checkpoint
from dexsingrasp_ms.policies.networks import RunningMeanStd
from dexsingrasp_ms.rl import behaviour_cloning as bcl
from dexsingrasp_ms.rl import load_policy
from dexsingrasp_ms.rl.labelled_rollouts import (
    LabelledSteps,
    labelled_rollouts,
    load_steps,
    make_rollout_env,
    save_steps,
)
from dexsingrasp_ms.rl.teacher import TeacherConfig, train_teacher

# ------------------------------------------------------------------------------------ pure pieces


def test_bc_loss_is_summed_squared_error_averaged_over_samples():
    pred = torch.tensor([[1.0, 0.0], [0.5, -1.0]])
    label = torch.tensor([[0.0, 0.0], [0.0, 1.0]])
    # sample 0: 1^2 = 1; sample 1: 0.5^2 + 2^2 = 4.25; mean 2.625
    assert bcl.bc_loss(pred, label).item() == pytest.approx(2.625)
    with pytest.raises(ValueError, match="shape"):
        bcl.bc_loss(pred, label[:, :1])


def test_dagger_beta_schedule():
    assert bcl.dagger_beta(0, 0.5, 0.5) == 1.0  # round 0: the expert's own demonstrations
    assert [bcl.dagger_beta(r, 0.5, 0.5) for r in (1, 2, 3)] == [0.5, 0.25, 0.125]
    assert bcl.dagger_beta(4, 0.0, 0.5) == 0.0
    with pytest.raises(ValueError, match="round_index"):
        bcl.dagger_beta(-1, 0.5, 0.5)


def test_demo_batch_is_seeded_uniform_and_of_the_online_minibatch_size():
    obs = torch.arange(10.0)[:, None].repeat(1, 3)
    label = -obs[:, :2]
    a = bcl.sample_demo_batch(obs, label, 75, torch.Generator().manual_seed(3))
    b = bcl.sample_demo_batch(obs, label, 75, torch.Generator().manual_seed(3))
    assert a[0].shape == (75, 3) and a[1].shape == (75, 2)
    assert torch.equal(a[0], b[0]) and torch.equal(a[1], -a[0][:, :2])  # pairs stay aligned
    many = bcl.sample_demo_batch(obs, label, 20000, torch.Generator().manual_seed(0))[0][:, 0]
    counts = torch.bincount(many.long(), minlength=10).float() / 20000
    assert torch.allclose(counts, torch.full((10,), 0.1), atol=0.015)
    with pytest.raises(ValueError, match="empty"):
        bcl.sample_demo_batch(obs[:0], label[:0], 4, torch.Generator())


def test_fit_normalizer_sets_population_statistics():
    rms = RunningMeanStd(2)
    x = torch.tensor([[1.0, 10.0], [3.0, 10.0]])
    bcl.fit_normalizer(rms, x)
    assert rms.mean.tolist() == [2.0, 10.0] and rms.var.tolist() == [1.0, 0.0] and rms.count.item() == 2
    out = rms(torch.tensor([[3.0, 11.0]]))
    assert out[0, 0].item() == pytest.approx(1.0, abs=1e-6)  # (3 - 2) / 1
    assert out[0, 1].item() == pytest.approx(1.0)  # a constant feature is only centred


def test_fit_bc_fits_a_linear_map_with_denormals_flushed():
    # another test in this process may have turned flushing on already: start from it off
    assert torch.set_flush_denormal(False) and torch.tensor([1e-40]).item() != 0.0
    torch.manual_seed(0)
    net = torch.nn.Linear(3, 2)
    w = torch.tensor([[1.0, -2.0, 0.5], [0.0, 1.0, 1.0]])
    x = torch.randn(256, 3)
    opt = torch.optim.Adam(net.parameters(), lr=0.05)
    loss = bcl.fit_bc(net, net, x, x @ w.T, 400, opt, 64, 0.05, 0.0, torch.Generator().manual_seed(0))
    assert loss < 1e-4 and torch.allclose(net.weight, w, atol=1e-2)
    # denormals (|x| < 1.2e-38) are flushed to zero: they made a trained teacher's backward pass 3x slower
    assert torch.tensor([1e-40]).item() == 0.0


# ------------------------------------------------------------------------------------ rollouts


class RecordingExpert:
    """Constant expert that remembers what it was told was executed."""

    def __init__(self, value: float):
        self.value, self.executed_actions = value, []

    def reset(self, env_idx=None):
        pass

    def executed(self, a):
        self.executed_actions.append(a.clone())

    def __call__(self, obs):
        return torch.full((obs.shape[0], 22), self.value)


class ConstLearner(RecordingExpert):
    pass


class GatedExpert(RecordingExpert):
    """Says its label holds on any state on every third call only."""

    def __init__(self, value: float):
        super().__init__(value)
        self.calls = 0

    def __call__(self, obs):
        self.calls += 1
        return super().__call__(obs)

    def state_determined(self):
        return torch.tensor([self.calls % 3 == 0])


@pytest.fixture(scope="module")
def so_env():
    env = make_rollout_env("SO")
    yield env
    env.close()


def test_rollouts_label_with_the_expert_and_execute_the_mixture(so_env):
    env = so_env
    expert, learner = RecordingExpert(0.0), ConstLearner(0.5)
    gen = torch.Generator().manual_seed(1)
    steps = labelled_rollouts(env, expert, [5], learner=learner, beta=0.3, generator=gen)
    assert len(steps) == 300 and not bool(steps.episode_success[0])  # neither policy lifts anything
    assert torch.all(steps.label == 0.0)  # every label is the expert's action
    executed = torch.cat(expert.executed_actions)
    from_expert = (executed == 0.0).all(-1)
    assert torch.all(from_expert | (executed == 0.5).all(-1))  # each step one of the two
    # the coin: a fraction ~beta of the executed steps are the expert's
    assert abs(from_expert.float().mean().item() - 0.3) < 0.1
    assert steps.episode.tolist() == [5] * 300 and steps.episode_beta.tolist() == [pytest.approx(0.3)]
    with pytest.raises(ValueError, match="learner"):
        labelled_rollouts(env, expert, [5], beta=0.5)


def test_gated_dagger_keeps_only_labels_that_hold_off_the_experts_path(so_env):
    expert, learner = GatedExpert(0.0), ConstLearner(0.5)
    gated = labelled_rollouts(so_env, expert, [5], learner=learner, beta=0.0, gate_labels=True)
    # the reset state (nobody drove yet) and calls 3, 6, ..., 300
    assert len(gated) == 101 and gated.episode.tolist() == [5] * 101
    # the expert driving (beta 1): its hidden state matches the trajectory, every label is kept
    assert len(labelled_rollouts(so_env, GatedExpert(0.0), [5], gate_labels=True)) == 300
    with pytest.raises(ValueError, match="state_determined"):
        labelled_rollouts(so_env, RecordingExpert(0.0), [5], learner=learner, beta=0.0, gate_labels=True)


def test_scripted_expert_is_state_determined_in_its_lift_phase_only(so_env):
    from dexsingrasp_ms.policies import SingulateGraspPolicy

    expert = SingulateGraspPolicy(1)
    obs, _ = so_env.reset(seed=3)
    expert.reset()
    seen = []
    for _ in range(80):
        a = expert(torch.as_tensor(obs).reshape(1, -1))
        seen.append((expert.phase()[0], bool(expert.state_determined()[0])))
        obs, *_ = so_env.step(a)
    assert any(det for _, det in seen) and any(not det for _, det in seen)
    # the flag describes the phase whose action was returned: before the lift it is off
    first_lift = next(i for i, (_, det) in enumerate(seen) if det)
    assert all(not det for _, det in seen[:first_lift]) and all(det for _, det in seen[first_lift:])


def test_noisy_demonstrations_keep_the_mean_label_and_stop_after_success(so_env):
    from dexsingrasp_ms.policies import SingulateGraspPolicy

    expert = SingulateGraspPolicy(1)
    steps = labelled_rollouts(so_env, expert, [11, 12], action_noise=0.1, noisy_every=2, post_success_steps=3,
                              generator=torch.Generator().manual_seed(0))  # fmt: skip
    assert steps.episode_success.tolist() == [True, True]
    firsts = steps.episode_first_success.tolist()
    counts = [int((steps.episode == s).sum()) for s in (11, 12)]
    assert counts == [f + 3 for f in firsts]  # each episode stops 3 steps after its first success
    # replaying episode 12 (clean, noisy_every=2) from the labels reproduces the labels: the
    # labels are the expert's mean actions and the clean episode executed them unchanged
    expert2 = SingulateGraspPolicy(1)
    obs, _ = so_env.reset(seed=12)
    expert2.reset()
    rows = steps.episode == 12
    assert torch.allclose(steps.obs[rows][0], torch.as_tensor(obs).reshape(-1))
    assert torch.allclose(expert2(torch.as_tensor(obs).reshape(1, -1)), steps.label[rows][:1], atol=1e-6)


def test_labelled_steps_files_round_trip_and_name_bad_files(tmp_path):
    s = LabelledSteps(torch.ones(3, 4), torch.zeros(3, 2), torch.tensor([7, 7, 8]), torch.tensor([7, 8]),
                      torch.tensor([True, False]), torch.tensor([2, -1]), torch.tensor([1.0, 1.0]))  # fmt: skip
    path = tmp_path / "round_000.pt"
    save_steps(path, s, dict(round=0))
    back, meta = load_steps(path)
    assert meta == dict(round=0) and torch.equal(back.obs, s.obs) and torch.equal(back.episode, s.episode)
    assert back.success_rate == 0.5 and len(LabelledSteps.cat([s, back])) == 6
    with pytest.raises(FileNotFoundError, match="nope.pt"):
        load_steps(tmp_path / "nope.pt")
    bad = tmp_path / "bad.pt"
    bad.write_bytes(b"garbage")
    with pytest.raises(ValueError, match="bad.pt"):
        load_steps(bad)
    torch.save(dict(format="other"), tmp_path / "other.pt")
    with pytest.raises(ValueError, match="other.pt"):
        load_steps(tmp_path / "other.pt")


# ------------------------------------------------------------------------------------ trainer


def tiny(tmp_path, **kw) -> TeacherConfig:
    base = dict(
        env_id="DexSinGrasp-SO", run_dir=str(tmp_path / "run"), demo_episodes=4, rounds=1, round_episodes=2,
        bc_steps=60, bc_round_steps=20, bc_batch=128, eval_episodes=2, progress=False, actor_hidden=(64, 64),
        critic_hidden=(64, 64), bc_ema=0.9,  # an average over ~10 of the few BC steps
    )  # fmt: skip
    base.update(kw)
    return TeacherConfig(**base)


def test_tiny_so_run_learns_the_expert_and_loads_as_a_policy(tmp_path):
    """The tiny run's network imitates the expert on states of an episode it never saw: its action
    error there falls below a quarter of an untrained network's. (A closed-loop lift from 4
    demonstrations and 60 BC steps is a lottery that CPU models' float differences decide: on one
    machine the run lifted the cube on both selection episodes, on another on neither.)"""
    from dexsingrasp_ms.eval.runner import EvalConfig, evaluate_task
    from dexsingrasp_ms.policies.networks import ActorCritic
    from dexsingrasp_ms.policies.state_policy import StatePolicy

    cfg = tiny(tmp_path)
    ecfg = EvalConfig(episodes=2, seed_offset=cfg.eval_seed, split="train", progress=False)
    untrained = StatePolicy(ActorCritic(168, 22, cfg.actor_hidden, cfg.critic_hidden))
    assert evaluate_task("SO", untrained, ecfg)["sr"] == 0.0  # an untrained network lifts nothing
    result = train_teacher(cfg, log=lambda *_: None)
    assert 0.0 <= result.best_eval["success_rate"] <= 1.0 and result.best_eval["episodes"] == 2
    policy = load_policy(result.best)  # a plain PPO-format checkpoint: ckpt:PATH works
    from dexsingrasp_ms.policies import SingulateGraspPolicy
    from dexsingrasp_ms.rl.labelled_rollouts import labelled_rollouts, make_rollout_env

    env = make_rollout_env("SO")  # an expert episode on a seed no trainer uses
    try:
        steps = labelled_rollouts(env, SingulateGraspPolicy(1), [7000])
    finally:
        env.close()
    policies = (("trained", policy), ("init", untrained))
    err = {n: (p(steps.obs) - steps.label).square().mean().item() for n, p in policies}
    assert err["trained"] < 0.25 * err["init"], err
    assert evaluate_task("SO", policy, ecfg)["sr"] == 100.0 * result.best_eval["success_rate"]
    # the shippable export: no optimizer or RNG state, the same actions
    from dexsingrasp_ms.policies.checkpoint import export_policy

    shipped = export_policy(result.best, tmp_path / "teacher_SO.pt", command="train_teacher ...")
    small = load_checkpoint(shipped)
    assert "bc_optimizer" not in small and "rng" not in small and small["command"] == "train_teacher ..."
    obs = torch.randn(5, 168)
    assert torch.equal(load_policy(shipped)(obs), policy(obs))
    ckpt = load_checkpoint(result.latest)
    assert ckpt["progress"]["trained"] == 2 and ckpt["progress"]["env_steps"] > 0
    assert result.iteration == 2 and ckpt["iteration"] == 2 and ckpt["algo"] == "dagger"  # rounds 0 and 1 trained
    hist = ckpt["history"]
    assert [h["kind"] for h in hist] == ["round", "round"] and hist[1]["labelled_steps"] > hist[0]["labelled_steps"]
    # demonstration seeds never overlap the evaluator's default test seeds (0..99) or selection seeds
    seeds = cfg.round_seeds(0) + cfg.round_seeds(1)
    assert min(seeds) >= 100 and len(set(seeds)) == len(seeds)
    assert not any(cfg.eval_seed <= s < cfg.eval_seed + 10_000 for s in seeds)


def test_resume_after_a_kill_continues_exactly(tmp_path, monkeypatch):
    import dexsingrasp_ms.rl.teacher as teacher_mod

    straight = train_teacher(tiny(tmp_path / "a", eval_episodes=0), log=lambda *_: None)
    real_fit = teacher_mod.bc_fit
    calls = []

    def killed_in_round_1(model, data, steps, *args):
        calls.append(steps)
        if len(calls) == 2:
            raise KeyboardInterrupt  # killed while training round 1
        return real_fit(model, data, steps, *args)

    cfg = tiny(tmp_path / "b", eval_episodes=0)
    monkeypatch.setattr(teacher_mod, "bc_fit", killed_in_round_1)
    with pytest.raises(KeyboardInterrupt):
        train_teacher(cfg, log=lambda *_: None)
    monkeypatch.setattr(teacher_mod, "bc_fit", real_fit)
    resumed = train_teacher(replace(cfg, resume=True), log=lambda *_: None)
    a, b = load_checkpoint(straight.latest), load_checkpoint(resumed.latest)
    for k in a["model"]:
        assert torch.equal(a["model"][k], b["model"][k]), k
    for k in ("bc_optimizer",):
        sa, sb = a[k]["state"], b[k]["state"]
        assert all(torch.equal(sa[i]["exp_avg"], sb[i]["exp_avg"]) for i in sa)
    # the labelled data of both rounds is identical (round 1 was collected before the kill, not redone)
    for r in (0, 1):
        da = load_steps(tmp_path / "a" / "run" / "data" / f"round_{r:03d}.pt")[0]
        db = load_steps(tmp_path / "b" / "run" / "data" / f"round_{r:03d}.pt")[0]
        assert torch.equal(da.obs, db.obs) and torch.equal(da.label, db.label)


def test_bad_inputs_name_the_problem(tmp_path):
    with pytest.raises(FileNotFoundError, match="latest.pt"):
        train_teacher(tiny(tmp_path, resume=True), log=lambda *_: None)
    with pytest.raises(ValueError, match="beta0"):
        train_teacher(tiny(tmp_path, beta0=1.5), log=lambda *_: None)
    with pytest.raises(ValueError, match="unknown task"):
        train_teacher(tiny(tmp_path, env_id="DexSinGrasp-X9"), log=lambda *_: None)
    bad = tmp_path / "broken.pt"
    bad.write_bytes(b"\x00not a checkpoint")
    with pytest.raises(ValueError, match="broken.pt"):
        train_teacher(tiny(tmp_path, init_from=str(bad)), log=lambda *_: None)
    # a corrupted round file met on resume is named
    cfg = tiny(tmp_path / "c", rounds=1, eval_episodes=0)
    train_teacher(cfg, log=lambda *_: None)
    (tmp_path / "c" / "run" / "data" / "round_001.pt").write_bytes(b"truncated")
    with pytest.raises(ValueError, match="round_001.pt"):
        train_teacher(replace(cfg, resume=True, rounds=2), log=lambda *_: None)


def test_refit_starts_a_fresh_actor_on_the_chosen_rounds_and_runs_once(tmp_path):
    cfg = tiny(tmp_path, eval_episodes=0)
    first = train_teacher(cfg, log=lambda *_: None)
    before = load_checkpoint(first.latest)
    # a checkpoint of the trainer that had RL stages: their counters and optimizers are ignored on resume
    old = dict(before, progress=dict(before["progress"], sil=0, rl=3), actor_optimizer=before["bc_optimizer"],
               critic_optimizer=before["bc_optimizer"], demo_generator=torch.Generator().get_state())  # fmt: skip
    torch.save(old, first.latest)
    refit = replace(cfg, resume=True, refit_steps=15, refit_rounds=(1,))
    out = train_teacher(refit, log=lambda *_: None)
    ckpt = load_checkpoint(out.latest)
    assert out.iteration == 2 and not {"sil", "rl"} & set(ckpt["progress"]) and "actor_optimizer" not in ckpt
    entry = ckpt["history"][-1]
    round1 = load_steps(tmp_path / "run" / "data" / "round_001.pt")[0]
    assert entry["kind"] == "refit" and entry["rounds_used"] == [1] and entry["labelled_steps"] == len(round1)
    assert ckpt["progress"]["refit"] == 1 and ckpt["progress"]["trained"] == 2  # no round redone
    # the actor changed, the observation normaliser (fitted to round 0) did not
    changed = [k for k in before["model"] if not torch.equal(before["model"][k], ckpt["model"][k])]
    assert changed and all(k.startswith("actor.") for k in changed)
    # the fresh actor is seeded: the same refit elsewhere gives the same weights
    other = train_teacher(replace(cfg, run_dir=str(tmp_path / "again")), log=lambda *_: None)
    again = load_checkpoint(train_teacher(replace(refit, run_dir=other.run_dir.as_posix()), log=lambda *_: None).latest)
    assert all(torch.equal(again["model"][k], ckpt["model"][k]) for k in ckpt["model"])
    # done once: resuming again changes nothing
    same = load_checkpoint(train_teacher(refit, log=lambda *_: None).latest)
    assert all(torch.equal(same["model"][k], ckpt["model"][k]) for k in ckpt["model"])
    with pytest.raises(ValueError, match="refit_rounds"):
        train_teacher(replace(refit, refit_rounds=(7,)), log=lambda *_: None)


def test_worker_processes_give_the_same_rounds_and_selections_for_any_count(tmp_path):
    """workers=1 and workers=2 collect identical rounds (one RNG stream per episode), select identically,
    and a pool's evaluation equals the in-process one."""
    from dexsingrasp_ms.eval.runner import EvalConfig, evaluate_task
    from dexsingrasp_ms.policies.state_policy import StatePolicy
    from dexsingrasp_ms.rl.rollout_workers import RolloutWorkers

    runs = {n: train_teacher(tiny(tmp_path / f"w{n}", workers=n), log=lambda *_: None) for n in (1, 2)}
    for r in (0, 1):
        a, b = (load_steps(tmp_path / f"w{n}" / "run" / "data" / f"round_{r:03d}.pt")[0] for n in (1, 2))
        assert len(a) > 0 and torch.equal(a.obs, b.obs) and torch.equal(a.label, b.label)
        assert torch.equal(a.episode_seed, b.episode_seed) and torch.equal(a.episode_success, b.episode_success)
    h1, h2 = (load_checkpoint(runs[n].latest)["history"] for n in (1, 2))
    assert [(h["sr"], h["avg_steps"]) for h in h1] == [(h["sr"], h["avg_steps"]) for h in h2]

    model = load_policy(runs[2].best).model
    ecfg = EvalConfig(episodes=3, seed_offset=900_000, split="train", progress=False)
    here = evaluate_task("SO", StatePolicy(model), ecfg)
    with RolloutWorkers("SO", {}, "scripted", 2) as pool:
        there = pool.evaluate(model, ecfg)
    for k in ("seeds", "first_success_step", "sr", "as", "episodes"):
        assert here[k] == there[k], k


def test_worker_processes_end_when_the_trainer_is_killed(tmp_path):
    """A trainer killed without closing its pool leaves no worker behind (they poll for it)."""
    import os
    import subprocess
    import sys
    import time

    script = tmp_path / "die.py"
    script.write_text(
        "import os, time\n"
        "from dexsingrasp_ms.rl.rollout_workers import RolloutWorkers\n"
        "if __name__ == '__main__':\n"
        "    w = RolloutWorkers('SO', {}, 'scripted', 1)\n"
        "    w.pool.submit(time.sleep, 0.1).result()\n"
        "    open(os.environ['PID_FILE'], 'w').write(str(list(w.pool._processes)[0]))\n"
        "    os._exit(0)\n"
    )
    pid_file = tmp_path / "pid"
    env = dict(os.environ, PID_FILE=str(pid_file))
    subprocess.run([sys.executable, str(script)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env,
                   timeout=120, check=True)  # fmt: skip
    pid = int(pid_file.read_text())
    deadline = time.time() + 15
    while time.time() < deadline and os.path.exists(f"/proc/{pid}"):
        time.sleep(0.25)
    assert not os.path.exists(f"/proc/{pid}") or open(f"/proc/{pid}/stat").read().split()[2] == "Z"


def test_an_expert_made_for_another_hand_must_run_on_that_hand(tmp_path):
    with pytest.raises(ValueError, match="floating_leap_hand_low"):
        tiny(tmp_path, expert="scripted-low").validate()  # the env runs the full floating hand
    with pytest.raises(ValueError, match="xarm6_leap_hand"):
        tiny(tmp_path, expert="scripted-xarm", env_kwargs='{"robot_uids": "floating_leap_hand"}').validate()
    tiny(tmp_path, expert="scripted-low", env_kwargs='{"robot_uids": "floating_leap_hand_low"}').validate()
    tiny(tmp_path, expert="scripted-low", env_kwargs='{"dexterity": "low"}').validate()  # the env's other way to say it
    tiny(tmp_path, expert="scripted").validate()


def test_the_trainer_runs_the_palm_its_expert_was_made_for(tmp_path):
    """The scripted controllers were tuned on the compliant palm, ``scripted-locked`` on the locked one (today's
    default): where ``--env-kwargs`` does not choose the palm the trainer runs the expert's; a palm chosen
    against the expert is refused, naming the option."""
    assert tiny(tmp_path, expert="scripted-locked").env_kwargs_dict() == {"action_config": {"lock_rotation": True}}
    assert tiny(tmp_path, expert="scripted-fast").env_kwargs_dict() == {"action_config": {"lock_rotation": False}}
    turn = tiny(tmp_path, expert="scripted-random-turn", env_kwargs='{"action_config": {"enable_rotation": true}}')
    assert turn.env_kwargs_dict() == {"action_config": {"enable_rotation": True}}  # the lock does not apply
    with pytest.raises(ValueError, match="lock_rotation"):
        tiny(tmp_path, expert="scripted-locked", env_kwargs='{"action_config": {"lock_rotation": false}}').validate()
    with pytest.raises(ValueError, match="lock_rotation"):
        tiny(tmp_path, expert="scripted", env_kwargs='{"action_config": {"lock_rotation": true}}').validate()
    tiny(tmp_path, expert="scripted-locked").validate()
    tiny(tmp_path, expert="scripted").validate()


def test_a_checkpoint_trained_with_an_action_config_is_evaluated_with_it():
    """A checkpoint states its palm (``hand_env_kwargs``); one that does not was made on its trainer's env options
    (none: the env defaults)."""
    from dexsingrasp_ms.hand_options import hand_to_record
    from dexsingrasp_ms.policies.state_policy import hand_env_kwargs

    cfg = {"env_kwargs": '{"action_config": {"lock_rotation": false}, "reward_mode": "sparse"}'}
    assert hand_env_kwargs({"config": cfg}) == {"action_config": {"lock_rotation": False}}
    assert hand_env_kwargs({"config": {"env_kwargs": "{}"}}) == {}
    new = {"config": {"env_kwargs": "{}"}, "hand_env_kwargs": hand_to_record({"reward_mode": "sparse"})}
    assert hand_env_kwargs(new) == {"action_config": {"lock_rotation": True}}  # today's default, stated
    low = hand_to_record({"robot_uids": "floating_leap_hand_low", "action_config": {"lock_rotation": False}})
    assert hand_env_kwargs({"config": {}, "hand_env_kwargs": low}) == low


def test_obs_norm_min_var_only_centres_near_constant_features_and_travels_with_the_checkpoint():
    """A feature that barely varies in training (a locked palm's rotation: variance ~1e-5) is only
    centred under ``obs_norm_min_var`` 1e-4, not blown up by 1 / std; the setting is rebuilt from a
    checkpoint's config."""
    from dexsingrasp_ms.policies.networks import ActorCritic
    from dexsingrasp_ms.policies.state_policy import model_from_checkpoint

    x = torch.zeros(1000, 3)
    x[:, 0] = torch.linspace(-1.0, 1.0, 1000)  # variance ~0.33: scaled
    x[:, 1] = torch.linspace(-0.006, 0.006, 1000)  # variance ~1.2e-5
    out = {}
    for min_var in (1e-6, 1e-4):
        model = ActorCritic(3, 2, (8,), (8,), obs_norm_min_var=min_var)
        model.obs_rms.update(x)
        out[min_var] = model.normalize(torch.tensor([[0.5, 0.006, 0.0]]))[0]
        ckpt = {"config": {"actor_hidden": [8], "critic_hidden": [8], "obs_norm_min_var": min_var},
                "obs_dim": 3, "act_dim": 2, "model": model.state_dict()}  # fmt: skip
        rebuilt = model_from_checkpoint(ckpt)
        assert rebuilt.obs_rms.min_var == min_var
        probe = torch.tensor([[0.5, 0.006, 0.0]])
        assert torch.equal(rebuilt.normalize(probe), model.normalize(probe))
    assert out[1e-6][1].item() == pytest.approx(0.006 / math.sqrt(1.2e-5), rel=0.01)  # ~1.7: 1 / std
    assert out[1e-4][1].item() == pytest.approx(0.006, abs=1e-6)  # centred only
    assert out[1e-6][0].item() == pytest.approx(out[1e-4][0].item())  # a varying feature is scaled either way


def test_layout_side_pieces_pick_the_first_seeds_whose_reset_places_those_side_pieces():
    """``--layout-side-pieces``: round r's seeds are the first ones from its band whose layout, as a real
    seeded reset places it, has a wanted (+x, -x) pair of side-piece types; the others are skipped."""
    from dexsingrasp_ms.clutter import side_piece_types

    cfg = TeacherConfig(env_id="DexSinGrasp-R4", demo_episodes=3, round_episodes=2, layout_side_pieces=("1x1/1x1",))
    env = make_rollout_env("R4")
    try:
        seeds = cfg.round_seeds(0, env) + cfg.round_seeds(1, env)
        u = env.unwrapped
        first, last = seeds[0], seeds[2]
        for seed in range(first, last + 1):  # every seed of round 0's span: kept iff its reset's side pieces match
            env.reset(seed=seed)
            sides = side_piece_types(u._neigh_init[:, :, :2], u._slot_type)[0].tolist()
            assert (seed in seeds) == (sides == [0, 0]), seed
        assert seeds[0] >= cfg.seed_offset and seeds[3] >= cfg.seed_offset + 10_000 and len(set(seeds)) == 5
        plain = TeacherConfig(env_id="DexSinGrasp-R4", demo_episodes=3)
        assert plain.round_seeds(0) == [1_000_000, 1_000_001, 1_000_002]  # no filter: the band's first seeds
        with pytest.raises(ValueError, match="needs the task's env"):
            cfg.round_seeds(0)
    finally:
        env.close()
    with pytest.raises(ValueError, match="'1x1-1x2'"):
        replace(cfg, layout_side_pieces=("1x1-1x2",)).validate()
    with pytest.raises(ValueError, match="'1x4/1x1'"):
        replace(cfg, layout_side_pieces=("1x4/1x1",)).validate()
    with pytest.raises(ValueError, match="R-n layouts.*'dense'"):
        replace(cfg, env_id="DexSinGrasp-D4").validate()


def test_the_shipped_dense_teachers_are_made_on_the_default_palm_and_solve_where_the_compliant_one_fails():
    """``teacher_D*.pt`` and ``teacher_R*.pt`` were made on the default (locked) palm from ``scripted-locked`` (a
    clone of it, or RL on top of such a clone: a residual file, which carries the clone) and say so (an R-n file
    names the task it ships for, not the one it was made on);
    ``teacher_compliant_D4.pt`` was made on the compliant palm and, moved to the locked one, fails D-4 selection
    seed 900000, which the default D-4 teacher solves."""
    from dexsingrasp_ms.eval.runner import EvalConfig, evaluate_task
    from dexsingrasp_ms.policies.specs import make_policy

    root = os.path.join(os.path.dirname(__file__), "..", "checkpoints")
    for task in ("SO", "D4", "D6", "D8", "R4", "R6", "R8"):
        ckpt = load_checkpoint(os.path.join(root, f"teacher_{task}.pt"))
        assert "scripted-locked" in ckpt["command"]
        assert task in ("SO", "D6", "D8") or ckpt["task"] == task
        if ckpt.get("network", {}).get("kind") == "residual":  # RL-improved: PPO's residual on the clone
            assert ckpt["algo"].startswith("ppo-residual") and "finetune_teacher.py" in ckpt["command"]
        else:
            assert ckpt["config"]["expert"] == "scripted-locked"
        assert make_policy(f"ckpt:{os.path.join(root, f'teacher_{task}.pt')}", 1).env_kwargs == {
            "action_config": {"lock_rotation": True}
        }
    seed = EvalConfig(episodes=1, seed_offset=900000, progress=False)
    assert evaluate_task("D4", make_policy(f"ckpt:{os.path.join(root, 'teacher_D4.pt')}", 1), seed)["success"] == [True]
    moved = EvalConfig(episodes=1, seed_offset=900000, progress=False,
                       env_kwargs={"action_config": {"lock_rotation": True}}, other_hand=True)
    compliant = make_policy(f"ckpt:{os.path.join(root, 'teacher_compliant_D4.pt')}", 1)
    assert evaluate_task("D4", compliant, moved)["success"] == [False]
