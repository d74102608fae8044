"""RL fine-tuning of a cloned teacher (dexsingrasp_ms.rl.finetune): the residual network starts as the clone,
its file loads as any state policy, the speed reward is batched and pays for finishing sooner, episodes take
their seeds in sequence across a resume, and a killed run resumes with nothing lost."""

from __future__ import annotations

import io
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import gymnasium as gym
import pytest
import torch
from stable_baselines3 import PPO

from dexsingrasp_ms.policies.checkpoint import load_checkpoint
from dexsingrasp_ms.policies.networks import ActorCritic, ResidualActorCritic
from dexsingrasp_ms.policies.state_policy import load_policy, model_from_checkpoint
from dexsingrasp_ms.rl.finetune import FinetuneConfig, SeededEpisodes, SpeedReward

ROOT = Path(__file__).resolve().parents[1]
CLONE = ROOT / "checkpoints" / "teacher_D4.pt"


def _base(obs_dim=12, act_dim=5) -> ActorCritic:
    torch.manual_seed(0)
    base = ActorCritic(obs_dim, act_dim, (32, 32), (32,), init_std=0.1)
    base.obs_rms.update(torch.randn(100, obs_dim) * 3 + 1)
    return base


def test_residual_starts_as_the_base_and_never_moves_it():
    base = _base()
    net = ResidualActorCritic(base, (16, 16), (16,), scale=0.5, init_std=0.05)
    obs = torch.randn(64, 12) * 3
    assert torch.equal(net.mean_action(obs), base.mean_action(obs))
    before = {k: v.clone() for k, v in base.state_dict().items()}
    opt = torch.optim.Adam(net.trainable_parameters(), lr=1e-2)
    for _ in range(5):
        loss = (net.distribution(obs).log_prob(torch.ones(64, 5)).sum(-1)).mean().neg() + net.value(obs).pow(2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert all(torch.equal(before[k], v) for k, v in base.state_dict().items())
    assert not torch.allclose(net.mean_action(obs), base.mean_action(obs))  # the residual learned something
    assert all(p.grad is None for p in base.parameters())


def test_residual_file_loads_as_a_state_policy(tmp_path):
    base = _base()
    net = ResidualActorCritic(base, (16, 16), (16,), scale=0.5, init_std=0.05)
    with torch.no_grad():
        net.residual[-1].bias.fill_(0.1)
    cfg = dict(actor_hidden=[32, 32], critic_hidden=[32], init_std=0.1)
    ckpt = dict(format="dexsingrasp_ms.rl.ppo/1", model=net.state_dict(), config=cfg, obs_dim=12, act_dim=5,
                iteration=0, hand_env_kwargs={},
                network=dict(kind="residual", base=cfg, residual_hidden=[16, 16], critic_hidden=[16], scale=0.5,
                             init_std=0.05))  # fmt: skip
    torch.save(ckpt, tmp_path / "r.pt")
    policy = load_policy(tmp_path / "r.pt")
    obs = torch.randn(7, 12)
    want = (base.mean_action(obs) + 0.05).clamp(-1, 1)
    assert torch.allclose(policy(obs), want, atol=1e-6)
    assert isinstance(model_from_checkpoint(load_checkpoint(tmp_path / "r.pt")), ResidualActorCritic)


class _FakeManiSkill(gym.Env):
    """A batched env of ``n`` sub-envs returning torch tensors, success when the action's first entry > 0."""

    def __init__(self, n: int):
        self.num_envs, self.device, self._reward_mode = n, torch.device("cpu"), "normalized_dense"
        self.action_space = gym.spaces.Box(-1, 1, (n, 1))

    def reset(self, *, seed=None, options=None):
        return torch.zeros(self.num_envs, 1), {}

    def step(self, action):
        action = torch.as_tensor(action)
        success = action[:, 0] > 0
        info = dict(success=success)
        return torch.zeros(self.num_envs, 1), torch.full((self.num_envs,), 0.25), success, success & False, info


def test_speed_reward_is_batched_and_pays_once_per_success():
    env = SpeedReward(_FakeManiSkill(8), bonus=10.0)
    env.reset()
    a = torch.tensor([[1.0], [-1.0]] * 4)
    _, r1, *_ = env.step(a)
    assert torch.allclose(r1, torch.tensor([9.25, -0.75] * 4))  # 0.25 - 1 (+ 10 on the first success)
    _, r2, *_ = env.step(torch.ones(8, 1))
    assert torch.allclose(r2, torch.tensor([-0.75, 9.25] * 4))  # the earlier successes are not paid again
    env.reset(options=dict(env_idx=torch.tensor([0])))
    _, r3, *_ = env.step(torch.ones(8, 1))
    assert r3[0] == pytest.approx(9.25) and torch.all(r3[1:] == -0.75)


def test_without_shaping_only_success_and_time_pay():
    env = SpeedReward(_FakeManiSkill(4), bonus=100.0, shaping=False)
    env.reset()
    _, r, *_ = env.step(torch.tensor([[1.0], [-1.0], [1.0], [-1.0]]))
    assert torch.equal(r, torch.tensor([99.0, -1.0, 99.0, -1.0]))  # the env's 0.25 of unified reward is not paid
    _, r, *_ = env.step(torch.ones(4, 1))
    assert torch.equal(r, torch.tensor([-1.0, 99.0, -1.0, 99.0]))


def test_speed_reward_needs_normalized_dense():
    env = _FakeManiSkill(2)
    env._reward_mode = "dense"
    with pytest.raises(ValueError, match="normalized_dense"):
        SpeedReward(env, 1.0)


class _Recorder(gym.Env):
    observation_space = gym.spaces.Box(-1, 1, (1,))
    action_space = gym.spaces.Box(-1, 1, (1,))

    def __init__(self):
        self.seeds = []

    def reset(self, *, seed=None, options=None):
        self.seeds.append(seed)
        return torch.zeros(1).numpy(), {}


def test_seeded_episodes_continue_after_restore():
    rec = _Recorder()
    env = SeededEpisodes(rec, 500)
    env.reset(seed=3)
    env.reset()
    again = SeededEpisodes(rec, 500)
    again.episodes = env.episodes  # what a resumed run restores
    again.reset()
    assert rec.seeds == [500, 501, 502]


def test_config_rejects_bad_values(tmp_path):
    with pytest.raises(ValueError, match="'dapg'"):
        FinetuneConfig(init_from=str(CLONE), method="dapg").validate()
    with pytest.raises(FileNotFoundError, match="nope.pt"):
        FinetuneConfig(init_from=str(tmp_path / "nope.pt")).validate()
    with pytest.raises(ValueError, match="init_std"):
        FinetuneConfig(init_from=str(CLONE), init_std=0.0).validate()


def _args(run_dir: Path, *extra: str) -> list[str]:
    return [sys.executable, str(ROOT / "scripts" / "finetune_teacher.py"), "--init-from", str(CLONE), "--task", "D4",
            "--run-dir", str(run_dir), "--total-steps", "192", "--n-steps", "64", "--batch-size", "32",
            "--n-epochs", "1", "--eval-every", "100000", "--eval-episodes", "1", "--critic-warmup-steps", "1000",
            *extra]  # fmt: skip


def test_killed_run_resumes_and_warmup_keeps_the_clone(tmp_path):
    """Kill a run (SIGKILL) once its first rollout is saved, resume it to the end: the steps add up, the
    episode seeds continue instead of restarting, and, the whole run being critic warm-up, the policy it
    writes acts exactly as the clone it started from."""
    run_dir = tmp_path / "run"
    log = open(tmp_path / "log.txt", "w")
    proc = subprocess.Popen(_args(run_dir), stdout=log, stderr=subprocess.STDOUT, cwd=ROOT)
    latest = run_dir / "latest.pt"
    deadline = time.time() + 240
    while time.time() < deadline and proc.poll() is None:
        if latest.exists() and torch.load(latest, weights_only=False)["state"]["last_eval"] >= 0:
            break
        time.sleep(0.5)
    assert proc.poll() is None, (tmp_path / "log.txt").read_text()
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    killed = torch.load(latest, weights_only=False)
    assert killed["episodes"] >= 1
    with pytest.raises(subprocess.CalledProcessError):  # an existing run is not overwritten without --resume
        subprocess.run(_args(run_dir), check=True, capture_output=True, cwd=ROOT)
    out = subprocess.run(_args(run_dir, "--resume"), check=True, capture_output=True, text=True, cwd=ROOT)
    assert "resumed" in out.stdout
    done = torch.load(latest, weights_only=False)
    assert done["episodes"] > killed["episodes"]
    assert [h["step"] for h in done["state"]["history"]] == [64, 192]  # the first evaluation survived the kill
    assert PPO.load(io.BytesIO(done["sb3"]), device="cpu").num_timesteps == 192
    final = load_policy(run_dir / "final.pt")
    clone = load_policy(CLONE)
    obs = torch.randn(32, clone.obs_dim)
    assert torch.equal(final(obs), clone(obs))
    assert final.env_kwargs == clone.env_kwargs
    assert "ppo-residual" in load_checkpoint(run_dir / "final.pt")["algo"]


def test_a_run_evaluates_before_any_training(tmp_path):
    """A run resumed at (or past) its total steps evaluates and writes its final policy without training, so
    nothing may need SB3's logger, which only ``learn()`` sets up (a killed run resumed with a smaller
    ``--total-steps`` ended in an AttributeError)."""
    from dexsingrasp_ms.rl.finetune import FinetuneRun

    cfg = FinetuneConfig(init_from=str(CLONE), task="D4", run_dir=str(tmp_path / "run"), total_steps=64, n_steps=64,
                         batch_size=32, n_epochs=1, eval_episodes=1)  # fmt: skip
    run = FinetuneRun(cfg, log=lambda *a: None)
    m = run.evaluate(0)
    assert m["episodes"] == 1 and run.state["history"][-1]["step"] == 0
    assert (tmp_path / "run" / "best.pt").exists()


def test_a_residual_file_is_continued_from_where_it_stands(tmp_path):
    """Starting from an RL residual file (the D-8 teacher on another task): the run keeps the file's clone, its
    residual (widths and scale from the file, whatever the config's defaults) and its critic, so its first policy
    acts exactly as the file; the file it writes names the whole chain back to the clone; and the clone's own actor
    cannot be "fine-tuned" out of a residual."""
    from dexsingrasp_ms.rl.finetune import FinetuneRun

    clone = load_checkpoint(CLONE)
    base = model_from_checkpoint(clone)
    net = ResidualActorCritic(base, (16, 16), (16,), scale=0.5, init_std=0.05)
    with torch.no_grad():
        net.residual[-1].bias.fill_(0.1)
        net.critic[-1].bias.fill_(3.0)
    base_cfg = dict(actor_hidden=clone["config"]["actor_hidden"], critic_hidden=clone["config"]["critic_hidden"],
                    init_std=0.1)  # fmt: skip
    ckpt = dict(clone, model=net.state_dict(), init_from="the_clone.pt", algo="ppo-residual",
                network=dict(kind="residual", base=base_cfg, residual_hidden=[16, 16], critic_hidden=[16], scale=0.5,
                             init_std=0.05))  # fmt: skip
    torch.save(ckpt, tmp_path / "rl.pt")
    with pytest.raises(ValueError, match="'finetune'"):
        FinetuneRun(FinetuneConfig(init_from=str(tmp_path / "rl.pt"), method="finetune", run_dir=str(tmp_path / "f")))
    cfg = FinetuneConfig(init_from=str(tmp_path / "rl.pt"), task="D6", run_dir=str(tmp_path / "run"), total_steps=64,
                         n_steps=64, batch_size=32, n_epochs=1, eval_episodes=1, critic_warmup_steps=1000)
    result = FinetuneRun(cfg, log=lambda *a: None).train()
    assert result["steps"] == 64
    out = load_checkpoint(tmp_path / "run" / "final.pt")
    assert out["network"]["residual_hidden"] == [16, 16] and out["network"]["scale"] == 0.5
    assert out["init_chain"] == [str(tmp_path / "rl.pt"), "the_clone.pt"]
    assert "continuing an RL residual" in out["algo"]
    obs = torch.randn(32, clone["obs_dim"])
    assert torch.equal(load_policy(tmp_path / "run" / "final.pt")(obs), load_policy(tmp_path / "rl.pt")(obs))
    kept = model_from_checkpoint(out)
    assert torch.allclose(kept.critic[-1].bias, torch.tensor([3.0]), atol=0.05)  # the critic went on from the file's
