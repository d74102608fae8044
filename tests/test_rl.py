"""Our PPO: the math on hand-computed tensors, two real iterations on DexSinGrasp-SO through the CLI,
checkpoint round trips, exact resume, and clear errors for missing / corrupted checkpoints."""

import math
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest
import torch

from dexsingrasp_ms.policies.checkpoint import FORMAT, atomic_save, load_checkpoint
from dexsingrasp_ms.policies.networks import ActorCritic, RunningMeanStd
from dexsingrasp_ms.policies.state_policy import StatePolicy
from dexsingrasp_ms.rl import PPOConfig, load_policy, ppo, train

ROOT = Path(__file__).resolve().parents[1]
TINY = dict(actor_hidden=(32, 32), critic_hidden=(32, 32), horizon=4, progress=False, eval_episodes=0)


# ----------------------------------------------------------------------------- math
def test_gae_hand_computed():
    rewards = torch.tensor([[1.0, 0.0], [2.0, 1.0], [3.0, 1.0]])
    values = torch.tensor([[0.5, 0.0], [1.0, 0.0], [1.5, 0.0]])
    dones = torch.tensor([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    next_value = torch.tensor([2.0, 5.0])
    adv, ret = ppo.compute_gae(rewards, values, dones, next_value, gamma=0.9, lam=0.8)
    # env 0: t=2 delta = 3 + 0.9*2 - 1.5 = 3.3; t=1 ends an episode: delta = 2 - 1 = 1, no carry;
    #        t=0: delta = 1 + 0.9*1.0 - 0.5 = 1.4, A = 1.4 + 0.9*0.8*1.0 = 2.12
    # env 1: t=2 ends: A = 1; t=1: delta = 1, A = 1 + 0.72*1 = 1.72; t=0: A = 0 + 0.72*1.72 = 1.2384
    expected = torch.tensor([[2.12, 1.2384], [1.0, 1.72], [3.3, 1.0]])
    torch.testing.assert_close(adv, expected)
    torch.testing.assert_close(ret, expected + values)


def test_clipped_losses_hand_computed():
    old = torch.zeros(3)
    new = torch.log(torch.tensor([1.5, 0.5, 1.1]))
    adv = torch.tensor([1.0, 1.0, -2.0])
    loss, clip_frac = ppo.clipped_policy_loss(new, old, adv, clip_coef=0.2)
    # per sample max(-A r, -A clip(r)): max(-1.5, -1.2) = -1.2; max(-0.5, -0.8) = -0.5; max(2.2, 2.2) = 2.2
    assert loss.item() == pytest.approx((-1.2 - 0.5 + 2.2) / 3, abs=1e-6)
    assert clip_frac.item() == pytest.approx(2 / 3)

    assert ppo.value_loss(torch.tensor([1.0, 2.0]), torch.tensor([0.0, 4.0])).item() == pytest.approx(2.5)
    # clipped form: v_clip = old + clip(v - old, +-0.2) = [0.2, 3.0]; max((v-R)^2, (v_clip-R)^2) = [0.49, 0]
    v = ppo.value_loss(torch.tensor([1.0, 3.0]), torch.tensor([0.9, 3.0]), torch.tensor([0.0, 3.0]), 0.2)
    assert v.item() == pytest.approx(0.245, abs=1e-6)


def test_gaussian_kl_and_adaptive_lr():
    kl = ppo.gaussian_kl(torch.tensor([[0.0, 0.0]]), torch.tensor([[1.0, 1.0]]), torch.tensor([[1.0, 0.0]]),
                         torch.tensor([[2.0, 1.0]]))  # fmt: skip
    assert kl.item() == pytest.approx(math.log(2.0) + 2.0 / 8.0 - 0.5, abs=1e-6)
    args = dict(target=0.016, factor=1.5, lr_min=1e-5, lr_max=1e-2)
    assert ppo.adapt_learning_rate(3e-4, 0.05, **args) == pytest.approx(2e-4)
    assert ppo.adapt_learning_rate(3e-4, 0.001, **args) == pytest.approx(4.5e-4)
    assert ppo.adapt_learning_rate(3e-4, 0.016, **args) == pytest.approx(3e-4)
    assert ppo.adapt_learning_rate(1.2e-5, 1.0, **args) == pytest.approx(1e-5)
    assert ppo.adapt_learning_rate(9e-3, 0.0, **args) == pytest.approx(1e-2)


def test_networks_follow_the_reference_init():
    model = ActorCritic(168, 22)
    assert [m.out_features for m in model.actor if isinstance(m, torch.nn.Linear)] == [1024, 1024, 512, 512, 22]
    assert isinstance(model.actor[1], torch.nn.ELU)
    torch.testing.assert_close(model.log_std.exp(), torch.full((22,), 0.8))
    w_out = model.actor[-1].weight  # orthogonal rows scaled by 0.01
    torch.testing.assert_close(w_out @ w_out.T, 1e-4 * torch.eye(22), atol=1e-7, rtol=0)
    rms = RunningMeanStd(3)
    x = torch.randn(1000, 3) * torch.tensor([2.0, 0.5, 0.0]) + 1.0
    rms.update(x[:400])
    rms.update(x[400:])
    torch.testing.assert_close(rms.mean.float(), x.mean(0), atol=1e-5, rtol=0)
    torch.testing.assert_close(rms.var.float(), x.var(0, unbiased=False), atol=1e-4, rtol=1e-4)
    assert rms(torch.full((1, 3), 1.5))[0, 2].item() == pytest.approx(0.5)  # constant feature: centred, not scaled


# ----------------------------------------------------------------------------- training
@pytest.fixture(scope="module")
def cli_run(tmp_path_factory):
    """Two PPO iterations on DexSinGrasp-SO (1 CPU env) through scripts/train_ppo.py."""
    run_dir = tmp_path_factory.mktemp("ppo_cli")
    cmd = [
        sys.executable, str(ROOT / "scripts" / "train_ppo.py"), "--env-id", "DexSinGrasp-SO", "--iterations", "2",
        "--horizon", "4", "--actor-hidden", "32", "32", "--critic-hidden", "32", "32", "--run-dir", str(run_dir),
        "--checkpoint-every", "1", "--eval-episodes", "1", "--eval-every", "2", "--no-progress",
        "--env-kwargs", '{"max_episode_steps": 8}', "--torch-threads", "1",
    ]  # fmt: skip
    out = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=300)
    assert out.returncode == 0, out.stderr[-3000:]
    return run_dir


def test_two_iterations_end_to_end(cli_run):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    latest = load_checkpoint(cli_run / "checkpoints" / "latest.pt")
    assert latest["iteration"] == 2 and latest["global_step"] == 8
    assert latest["config"]["horizon"] == 4 and latest["config"]["actor_hidden"] == [32, 32]
    assert "state" in latest["optimizer"] and latest["rng"]["torch"].dtype == torch.uint8
    best = load_checkpoint(cli_run / "checkpoints" / "best.pt")
    assert best["best"]["iteration"] == 2 and best["eval"]["episodes"] == 1
    assert (cli_run / "checkpoints" / "iter_000001.pt").exists()
    events = EventAccumulator(str(cli_run / "tb"))
    events.Reload()
    tags = set(events.Tags()["scalars"])
    for tag in ("losses/kl", "charts/fps", "charts/learning_rate", "reward_terms/r_palm", "reward_terms/d_goal",
                "charts/episode_return", "charts/success_rate", "charts/avg_steps", "eval/success_rate",
                "eval/avg_steps"):  # fmt: skip
        assert tag in tags, (tag, sorted(tags))
    assert [e.step for e in events.Scalars("losses/kl")] == [1, 2]
    assert events.Scalars("charts/avg_steps")[-1].value == 8.0  # one failed 8-step episode


def test_checkpoint_round_trip_gives_identical_actions(tmp_path, cli_run):
    model = ActorCritic(168, 22, (32, 16), (32, 16))
    model.obs_rms.update(torch.randn(50, 168) * 3 + 1)
    with torch.no_grad():
        model.log_std.fill_(-0.3)
    cfg = replace(PPOConfig(), actor_hidden=(32, 16), critic_hidden=(32, 16)).to_dict()
    ckpt = dict(format=FORMAT, iteration=0, config=cfg, obs_dim=168, act_dim=22, model=model.state_dict())
    atomic_save(ckpt, tmp_path / "p.pt")
    obs = torch.randn(7, 168) * 2
    loaded = load_policy(tmp_path / "p.pt")
    assert (loaded.obs_dim, loaded.act_dim) == (168, 22)
    assert torch.equal(loaded(obs), StatePolicy(model)(obs))
    assert loaded(obs[0]).shape == (22,)
    # the trainer's own checkpoint: loading twice (and the numbered copy) acts identically
    a = load_policy(cli_run / "checkpoints" / "latest.pt")(obs)
    assert torch.equal(a, load_policy(cli_run / "checkpoints" / "iter_000002.pt")(obs))
    assert a.abs().max() <= 1.0


def test_resume_continues_exactly(tmp_path):
    """On SO (a deterministic reset) with episodes of exactly one horizon, 2 + resume-to-3 iterations
    equal 3 uninterrupted iterations, weights, optimizer and lr included."""
    base = PPOConfig(iterations=3, checkpoint_every=1, env_kwargs='{"max_episode_steps": 4}', **TINY)
    straight = train(replace(base, run_dir=str(tmp_path / "a")))
    assert straight.iteration == 3
    first = train(replace(base, iterations=2, run_dir=str(tmp_path / "b")))
    assert load_checkpoint(first.latest)["iteration"] == 2
    resumed = train(replace(base, run_dir=str(tmp_path / "b"), resume=True))
    a, b = load_checkpoint(straight.latest), load_checkpoint(resumed.latest)
    assert b["iteration"] == 3 and b["global_step"] == 3 * 4
    assert a["lr"] == b["lr"]
    for k in a["model"]:
        torch.testing.assert_close(a["model"][k], b["model"][k], rtol=0, atol=1e-6, msg=k)
    torch.testing.assert_close(a["optimizer"]["state"][0]["exp_avg"], b["optimizer"]["state"][0]["exp_avg"],
                               rtol=0, atol=1e-6)  # fmt: skip
    with pytest.raises(FileExistsError, match="--resume"):
        train(replace(base, run_dir=str(tmp_path / "b")))


def test_missing_and_corrupted_checkpoints_name_the_file(tmp_path):
    missing = tmp_path / "nope" / "best.pt"
    with pytest.raises(FileNotFoundError, match=str(missing)):
        load_policy(missing)
    with pytest.raises(FileNotFoundError, match="latest.pt"):
        train(PPOConfig(run_dir=str(tmp_path / "empty"), resume=True, **TINY))
    garbage = tmp_path / "garbage.pt"
    garbage.write_bytes(b"this is not a checkpoint")
    with pytest.raises(ValueError, match=str(garbage)):
        load_policy(garbage)
    model = ActorCritic(168, 22, (8,), (8,))
    good = tmp_path / "good.pt"
    cfg = replace(PPOConfig(), actor_hidden=(8,), critic_hidden=(8,)).to_dict()
    atomic_save(dict(format=FORMAT, iteration=0, config=cfg, obs_dim=168, act_dim=22, model=model.state_dict()), good)
    truncated = tmp_path / "truncated.pt"
    truncated.write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(ValueError, match=str(truncated)):
        load_policy(truncated)
    other = tmp_path / "other.pt"
    torch.save({"weights": torch.zeros(3)}, other)
    with pytest.raises(ValueError, match=str(other)):
        load_policy(other)


@pytest.mark.slow
def test_several_cpu_envs_through_async_vector_env(tmp_path):
    result = train(PPOConfig(num_envs=2, iterations=1, run_dir=str(tmp_path), env_kwargs='{"max_episode_steps": 4}',
                             **TINY))  # fmt: skip
    ckpt = load_checkpoint(result.latest)
    assert ckpt["global_step"] == 8
