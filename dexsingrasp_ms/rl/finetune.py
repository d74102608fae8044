"""Reinforcement learning past the demonstrator: PPO (stable-baselines3) that starts from a behaviour-cloned
teacher and improves it on the CPU simulator.

Two ways to start from the clone (``FinetuneConfig.method``):

* ``"residual"``: the clone is frozen and PPO learns a correction on top of it
  (:class:`~dexsingrasp_ms.policies.networks.ResidualActorCritic`: its output layer starts at zero, so the first
  policy is the clone itself, with exploration noise of std ``init_std``).
* ``"finetune"``: PPO trains the clone's own actor (a copy of it, with a fresh critic), at a small learning rate.

A file that is already such a residual (an earlier run's ``best.pt`` / ``final.pt``) is trained on from where it
stands: its clone, its residual (widths and scale from the file) and its critic are kept, so the first policy is
that file's; this is how a teacher of one task is carried to another (the D-8 teacher to irregular clutter).

Both keep the clone's observation normaliser fixed and give PPO a fresh critic, which is trained alone for the
first ``critic_warmup_steps`` env steps (the actor does not move until the critic has seen the clone's returns).

The reward (:class:`SpeedReward`) is the task's normalised unified reward minus one per step, plus a bonus on the
step of success: every step costs, so the sooner the target reaches the goal the higher the return. (The
unified reward alone is positive while the target is held, and ManiSkill ends an episode at success, so on its
own it pays for holding the target short of the goal.) ``shaping=False`` keeps only the success bonus and the
step cost.

A run is resumable: ``run_dir/latest.pt`` (written atomically after every rollout) holds PPO's model and
optimizer (SB3's zip), the episode counter that picks the next episode's seed, the RNG states, the best
checkpoint's score and the history; ``resume=True`` carries on from it with nothing lost but the rollout that
was running. Every ``eval_every`` env steps the deterministic policy is evaluated on the selection seeds
(``seeds.SELECTION``, train arrangements); the best by (SR, then AS) is written as a state-policy file
``run_dir/best.pt`` that :func:`~dexsingrasp_ms.policies.state_policy.load_policy` reads. TensorBoard logs go to
``run_dir/tb``, one line a rollout to the log, and ``run_dir/history.json`` holds the evaluations.
"""

from __future__ import annotations

import copy
import io
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.distributions import DiagGaussianDistribution
from stable_baselines3.common.policies import ActorCriticPolicy

from dexsingrasp_ms import seeds
from dexsingrasp_ms.io_utils import load_torch_file, torch_save_atomic, write_json_atomic
from dexsingrasp_ms.policies.checkpoint import FORMAT, load_checkpoint, rng_state, set_rng_state
from dexsingrasp_ms.policies.networks import ResidualActorCritic, mlp
from dexsingrasp_ms.policies.state_policy import StatePolicy, hand_env_kwargs, model_from_checkpoint, network_config
from dexsingrasp_ms.rl.trainer import is_better, start_run
from dexsingrasp_ms.tasks import task_spec

METHODS = ("residual", "finetune")


@dataclass
class FinetuneConfig:
    init_from: str
    """the behaviour-cloned teacher to start from (a state-policy file), or an RL residual file to train on"""
    task: str = "D4"
    method: str = "residual"
    """``residual`` (frozen clone + learned correction) or ``finetune`` (the clone's own actor trained)"""
    run_dir: str = "runs/finetune_D4"
    resume: bool = False
    total_steps: int = 1_000_000
    """env steps of training"""
    seed: int = 0
    seed_offset: int = seeds.FINETUNE
    """training episode ``i`` uses seed ``seed_offset + i``"""
    env_kwargs: dict = field(default_factory=dict)
    """env options beside the clone's hand (the clone's own hand options are always applied)"""
    n_steps: int = 8192
    """env steps per PPO rollout (about 40 episodes: fewer, larger, less noisy updates)"""
    batch_size: int = 1024
    n_epochs: int = 5
    learning_rate: float = 3e-4
    """actor learning rate (the critic's is ``critic_lr``)"""
    critic_lr: float = 3e-4
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_range: float = 0.2
    target_kl: float | None = 0.03
    max_grad_norm: float = 0.5
    init_std: float = 0.1
    """exploration std; with ``target_kl`` it sets how far one update can move the mean action (about
    ``init_std * sqrt(2 target_kl / act_dim)`` per dimension)"""
    learn_std: bool = False
    """learn the exploration std (False: it stays ``init_std``, so the rollouts' noise never grows)"""
    residual_scale: float = 0.2
    weight_decay: float = 0.0
    """decoupled weight decay (AdamW) of the actor's trainable weights: for a residual it pulls the correction
    back towards zero (towards the clone)"""
    residual_hidden: tuple[int, ...] = (256, 256)
    critic_hidden: tuple[int, ...] = (256, 256)
    critic_warmup_steps: int = 40_000
    success_bonus: float = 10.0
    shaping: bool = True
    """keep the task's unified reward in the reward (False: success and speed only, ``bonus`` on success and -1
    a step: the shaping terms no longer pay a policy that fails for moving the pieces)"""
    eval_every: int = 40_000
    """env steps between evaluations (rounded up to whole rollouts)"""
    eval_episodes: int = 30
    eval_seed: int = seeds.SELECTION
    torch_threads: int = 1
    progress: bool = True

    def validate(self) -> None:
        if self.method not in METHODS:
            raise ValueError(f"method must be one of {METHODS}, got {self.method!r}")
        task_spec(self.task)  # raises on an unknown task
        for name in ("total_steps", "n_steps", "batch_size", "n_epochs", "eval_every", "eval_episodes"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.weight_decay < 0:
            raise ValueError(f"weight_decay must be >= 0, got {self.weight_decay}")
        if self.weight_decay > 0 and self.method != "residual":
            raise ValueError(f"weight_decay pulls a residual towards the clone; method {self.method!r} has none")
        for name in ("learning_rate", "critic_lr", "init_std", "residual_scale"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.critic_warmup_steps < 0:
            raise ValueError(f"critic_warmup_steps must be >= 0, got {self.critic_warmup_steps}")
        if not Path(self.init_from).is_file():
            raise FileNotFoundError(f"init_from: no such policy file: {self.init_from}")

    def to_dict(self) -> dict:
        d = asdict(self)
        d["residual_hidden"], d["critic_hidden"] = list(self.residual_hidden), list(self.critic_hidden)
        return d


# ------------------------------------------------------------------------------------------------ the env
class SpeedReward(gym.Wrapper):
    """Reward ``normalized_dense - 1`` per step plus ``bonus`` on the step an env first succeeds (batched torch
    over ``num_envs``; wrap the ManiSkill env before :class:`CPUGymWrapper`). The env must use
    ``reward_mode="normalized_dense"`` (so the unified reward is at most 1 and every step costs).
    ``shaping=False`` drops the unified reward: ``-1`` per step plus ``bonus`` on success."""

    def __init__(self, env: gym.Env, bonus: float, shaping: bool = True):
        super().__init__(env)
        base = env.unwrapped
        if base._reward_mode != "normalized_dense":
            raise ValueError(f"SpeedReward needs reward_mode='normalized_dense', the env has {base._reward_mode!r}")
        self.bonus = float(bonus)
        self.shaping = bool(shaping)
        self._succeeded = torch.zeros(base.num_envs, dtype=torch.bool, device=base.device)

    def reset(self, *, seed=None, options=None):
        obs, info = self.env.reset(seed=seed, options=options)
        idx = (options or {}).get("env_idx")
        if idx is None:
            self._succeeded.zero_()
        else:
            self._succeeded[torch.as_tensor(idx, device=self._succeeded.device)] = False
        return obs, info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        newly = info["success"] & ~self._succeeded
        self._succeeded |= info["success"]
        if not self.shaping:
            reward = torch.zeros_like(reward)
        reward = reward - 1.0 + self.bonus * newly.to(reward.dtype)
        return obs, reward, terminated, truncated, info


class SeededEpisodes(gym.Wrapper):
    """Episode ``i`` (counted by this wrapper, across resets) resets with seed ``start + i``, whatever seed the
    caller passes; ``episodes`` is saved and restored with the run so a resumed run continues the sequence."""

    def __init__(self, env: gym.Env, start: int):
        super().__init__(env)
        self.start = int(start)
        self.episodes = 0

    def reset(self, *, seed=None, options=None):
        seed = self.start + self.episodes
        self.episodes += 1
        return self.env.reset(seed=seed, options=options)


def make_train_env(cfg: FinetuneConfig, hand: dict) -> SeededEpisodes:
    """One physx_cpu env of the task with the clone's hand, state observations and :class:`SpeedReward`, in
    the numpy single-env interface SB3 expects (ManiSkill's ``CPUGymWrapper``)."""
    from mani_skill.utils.wrappers.gymnasium import CPUGymWrapper

    import dexsingrasp_ms.envs  # noqa: F401  (registers the tasks)

    kwargs = dict(cfg.env_kwargs, **hand)
    if task_spec(cfg.task).uses_split:
        kwargs.setdefault("split", "train")  # the test arrangements are never trained on
    env = gym.make(task_spec(cfg.task).env_id, obs_mode="state", reward_mode="normalized_dense",
                   sim_backend="physx_cpu", **kwargs)  # fmt: skip
    env = CPUGymWrapper(SpeedReward(env, cfg.success_bonus, shaping=cfg.shaping))
    return SeededEpisodes(env, cfg.seed_offset)


# ------------------------------------------------------------------------------------------- the policy
class ClonePolicy(ActorCriticPolicy):
    """SB3's actor-critic interface around a network that starts as the clone: a
    :class:`ResidualActorCritic` (``method="residual"``) or a copy of the clone's :class:`ActorCritic` with a
    fresh critic (``"finetune"``). ``base_state`` is the clone file's network (its ``obs_dim``, ``act_dim``,
    ``config`` and ``model``); SB3 saves it with the policy's kwargs, so a saved run rebuilds the same network."""

    def __init__(self, observation_space, action_space, lr_schedule, *, base_state: dict, method: str,
                 init_std: float, residual_scale: float, residual_hidden, critic_hidden, critic_lr: float,
                 learn_std: bool = False, weight_decay: float = 0.0, **kwargs):  # fmt: skip
        self._net_args = dict(base_state=base_state, method=method, init_std=init_std,
                              residual_scale=residual_scale, residual_hidden=tuple(residual_hidden),
                              critic_hidden=tuple(critic_hidden), critic_lr=critic_lr, learn_std=learn_std,
                              weight_decay=weight_decay)  # fmt: skip
        super().__init__(observation_space, action_space, lr_schedule, **kwargs)

    def _build(self, lr_schedule) -> None:
        a = self._net_args
        base = model_from_checkpoint(a["base_state"])
        if isinstance(base, ResidualActorCritic):  # an earlier run's residual: trained on from where it stands
            if a["method"] != "residual":
                raise ValueError(f"a residual policy file is continued by method 'residual', not {a['method']!r}")
            with torch.no_grad():
                base.log_std.fill_(math.log(a["init_std"]))
            self.net = base
            actor_params = list(base.residual.parameters())
        elif a["method"] == "residual":
            self.net = ResidualActorCritic(base, a["residual_hidden"], a["critic_hidden"], a["residual_scale"],
                                           a["init_std"])  # fmt: skip
            actor_params = list(self.net.residual.parameters())
        else:
            net = copy.deepcopy(base)
            net.critic = mlp(net.obs_dim, a["critic_hidden"], 1, out_gain=1.0)
            with torch.no_grad():
                net.log_std.fill_(math.log(a["init_std"]))
            net.obs_rms.requires_grad_(False)
            self.net = net
            actor_params = list(net.actor.parameters())
        self.net.log_std.requires_grad_(a["learn_std"])
        self.action_dist = DiagGaussianDistribution(self.net.act_dim)
        self.actor_params = actor_params + ([self.net.log_std] if a["learn_std"] else [])
        groups = [dict(params=actor_params, lr=lr_schedule(1), weight_decay=a["weight_decay"]),
                  dict(params=list(self.net.critic.parameters()), lr=a["critic_lr"], weight_decay=0.0, fixed_lr=True)]
        if a["learn_std"]:
            groups.append(dict(params=[self.net.log_std], lr=lr_schedule(1), weight_decay=0.0))
        self.optimizer = torch.optim.AdamW(groups, eps=1e-5)

    def _distribution(self, obs: torch.Tensor):
        return self.action_dist.proba_distribution(self.net.mean_action(obs), self.net.log_std)

    def forward(self, obs, deterministic: bool = False):
        dist = self._distribution(obs)
        actions = dist.get_actions(deterministic=deterministic)
        return actions, self.net.value(obs)[:, None], dist.log_prob(actions)

    def evaluate_actions(self, obs, actions):
        dist = self._distribution(obs)
        return self.net.value(obs)[:, None], dist.log_prob(actions), dist.entropy()

    def get_distribution(self, obs):
        return self._distribution(obs)

    def predict_values(self, obs):
        return self.net.value(obs)[:, None]

    def _predict(self, observation, deterministic: bool = False):
        return self._distribution(observation).get_actions(deterministic=deterministic)

    def set_actor_frozen(self, frozen: bool) -> None:
        for p in self.actor_params:
            p.requires_grad_(not frozen)


class _FixedCriticLR(PPO):
    """SB3's PPO, except that a parameter group marked ``fixed_lr`` keeps its own learning rate (the critic's)
    when PPO applies its schedule to the actor's."""

    def _update_learning_rate(self, optimizers) -> None:
        lr = self.lr_schedule(self._current_progress_remaining)
        self.logger.record("train/learning_rate", lr)
        for group in self.policy.optimizer.param_groups:
            if not group.get("fixed_lr"):
                group["lr"] = lr


# --------------------------------------------------------------------------------------------- the run
def policy_file(model: PPO, clone: dict, cfg: FinetuneConfig, step: int, eval_metrics: dict | None) -> dict:
    """The state-policy file of the current network (what :func:`load_policy` reads)."""
    net = model.policy.net
    prev = clone.get("network") or {}
    continued = prev.get("kind") == "residual"
    start = "continuing an RL residual on a behaviour clone" if continued else "from a behaviour clone"
    out = dict(
        format=FORMAT, algo=f"ppo-{cfg.method} (stable-baselines3), {start}",
        iteration=step // cfg.n_steps, global_step=step, obs_dim=net.obs_dim, act_dim=net.act_dim,
        model={k: v.detach().clone() for k, v in net.state_dict().items()},
        hand_env_kwargs=hand_env_kwargs(clone), init_from=cfg.init_from, eval=eval_metrics,
        # every file this one descends from, the clone last
        init_chain=[cfg.init_from, *clone.get("init_chain", [clone.get("init_from")] if continued else [])],
    )  # fmt: skip
    base_cfg = dict(prev["base"]) if continued else network_config(clone["config"])
    out["config"] = dict(cfg.to_dict(), **base_cfg)  # the widths model_from_checkpoint rebuilds the base with
    if cfg.method == "residual":
        out["network"] = dict(kind="residual", base=base_cfg, residual_hidden=list(cfg.residual_hidden),
                              critic_hidden=list(cfg.critic_hidden), scale=cfg.residual_scale,
                              init_std=cfg.init_std)  # fmt: skip
    else:  # the clone's actor with this run's fresh critic
        out["config"]["critic_hidden"] = list(cfg.critic_hidden)
    return out


def evaluate_network(net, cfg: FinetuneConfig, hand: dict) -> dict:
    """SR (0..1) / AS of the deterministic policy on the selection seeds (train arrangements)."""
    from dexsingrasp_ms.eval.runner import EvalConfig, evaluate_task, selection_metrics

    policy = StatePolicy(net, "cpu")
    policy.env_kwargs = dict(hand)
    ecfg = EvalConfig(episodes=cfg.eval_episodes, seed_offset=cfg.eval_seed, split="train", progress=False,
                      env_kwargs=dict(cfg.env_kwargs))  # fmt: skip
    res = evaluate_task(cfg.task, policy, ecfg)
    net.train()
    return selection_metrics(res)


class _RunKeeper(BaseCallback):
    """After every rollout: a progress line, TensorBoard scalars, the warm-up switch, ``latest.pt``; every
    ``eval_every`` steps an evaluation, ``history.json`` and, when it is the best so far, ``best.pt``."""

    def __init__(self, run: FinetuneRun):
        super().__init__()
        self.run = run
        self.t0 = time.time()
        self.step0 = run.model.num_timesteps

    def _on_step(self) -> bool:
        # SB3's Monitor reports each finished episode; it ends at success (ManiSkill's termination) or at the time
        # limit, so its length is the episode's steps to success, or the limit for a failure (AS's convention)
        for info in self.locals.get("infos", ()):
            if "episode" in info:
                end = dict(success=bool(info.get("success", False)), steps=int(info["episode"]["l"]))
                self.run.state["recent"] = [*self.run.state["recent"][-49:], end]
        return True

    def _on_rollout_start(self) -> None:
        self.run.model.policy.set_actor_frozen(self.run.model.num_timesteps < self.run.cfg.critic_warmup_steps)

    def _on_rollout_end(self) -> None:
        run, step = self.run, self.run.model.num_timesteps
        recent = run.state["recent"]
        if recent:
            sr = float(np.mean([e["success"] for e in recent]))
            as_ = float(np.mean([e["steps"] for e in recent]))
            self.logger.record("rollout/success_rate", sr)
            self.logger.record("rollout/avg_steps", as_)
        if step - run.state["last_eval"] >= run.cfg.eval_every or step >= run.cfg.total_steps:
            run.evaluate(step)
        run.save_latest()
        if run.cfg.progress:
            fps = (step - self.step0) / max(time.time() - self.t0, 1e-6)
            tail = f" | train SR {sr:.0%} AS {as_:.0f} (last {len(recent)})" if recent else ""
            best = run.state["best"]
            btxt = f" | best SR {best['success_rate']:.0%} AS {best['avg_steps']:.0f}" if best else ""
            run.log(f"[{step}/{run.cfg.total_steps}] {fps:.0f} steps/s{tail}{btxt}")


class FinetuneRun:
    """One fine-tuning run: builds (or resumes) PPO on the clone and trains it to ``cfg.total_steps``."""

    def __init__(self, cfg: FinetuneConfig, log=print):
        cfg.validate()
        self.cfg, self.log = cfg, log
        self.dir = Path(cfg.run_dir)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.latest = self.dir / "latest.pt"
        torch.set_num_threads(cfg.torch_threads)
        self.clone = load_checkpoint(cfg.init_from)
        self.hand = hand_env_kwargs(self.clone)
        prev = self.clone.get("network") or {}
        if prev.get("kind") == "residual":  # continued: the file's residual and critic shapes, not the defaults
            if cfg.method != "residual":
                raise ValueError(f"init_from {cfg.init_from} is a residual policy: it is continued by method "
                                 f"'residual', not {cfg.method!r}")  # fmt: skip
            cfg.residual_hidden, cfg.critic_hidden = tuple(prev["residual_hidden"]), tuple(prev["critic_hidden"])
            cfg.residual_scale = float(prev["scale"])
            log(f"continuing the residual of {cfg.init_from} (residual {list(cfg.residual_hidden)}, "
                f"scale {cfg.residual_scale}, its critic kept)")
        self.seeded = make_train_env(cfg, self.hand)
        env = self.seeded
        resumed = start_run(self.dir, self.latest, cfg.resume, [self.dir / n for n in ("best.pt", "final.pt")],
                            load=lambda path: load_torch_file(path, weights_only=False))  # fmt: skip
        self._mark = time.perf_counter()  # wall seconds of training are summed over launches
        if resumed is None:
            self.model = self._new_model(env)
            self.state = dict(last_eval=-cfg.eval_every, best=None, history=[], recent=[], config=cfg.to_dict())
        else:
            self.model = _FixedCriticLR.load(io.BytesIO(resumed["sb3"]), env=env, device="cpu",
                                             tensorboard_log=str(self.dir / "tb"))  # fmt: skip
            self.seeded.episodes = resumed["episodes"]
            self.state = resumed["state"]
            set_rng_state(resumed["rng"])
            self.model.set_random_seed(None)
            log(f"resumed {self.latest} at step {self.model.num_timesteps} (episode {self.seeded.episodes})")

    def _new_model(self, env) -> PPO:
        cfg = self.cfg
        base_state = {k: self.clone[k] for k in ("obs_dim", "act_dim", "config", "model", "network") if k in self.clone}
        model = _FixedCriticLR(
            ClonePolicy, env, learning_rate=cfg.learning_rate, n_steps=cfg.n_steps, batch_size=cfg.batch_size,
            n_epochs=cfg.n_epochs, gamma=cfg.gamma, gae_lambda=cfg.gae_lambda, clip_range=cfg.clip_range,
            ent_coef=0.0, vf_coef=0.5, max_grad_norm=cfg.max_grad_norm, target_kl=cfg.target_kl,
            tensorboard_log=str(self.dir / "tb"), seed=cfg.seed, device="cpu", verbose=0,
            policy_kwargs=dict(base_state=base_state, method=cfg.method, init_std=cfg.init_std,
                               residual_scale=cfg.residual_scale, residual_hidden=cfg.residual_hidden,
                               critic_hidden=cfg.critic_hidden, critic_lr=cfg.critic_lr, learn_std=cfg.learn_std,
                               weight_decay=cfg.weight_decay),
        )  # fmt: skip
        return model

    def evaluate(self, step: int) -> dict:
        m = evaluate_network(self.model.policy.net, self.cfg, self.hand)
        m.update(step=step, wall_s=round(self._tick(), 1))
        self.state["last_eval"] = step
        self.state["history"].append(m)
        if getattr(self.model, "_logger", None) is not None:  # (none before learn(): a run resumed at its end)
            self.model.logger.record("eval/success_rate", m["success_rate"])
            self.model.logger.record("eval/avg_steps", m["avg_steps"])
        if is_better(m, self.state["best"]):
            self.state["best"] = m
            torch_save_atomic(policy_file(self.model, self.clone, self.cfg, step, m), self.dir / "best.pt")
        write_json_atomic(self.dir / "history.json", self.state["history"])
        self.log(f"eval at step {step}: SR {m['success_rate']:.0%} AS {m['avg_steps']:.1f}"
                 f" ({m['episodes']} selection episodes)")  # fmt: skip
        return m

    def _tick(self) -> float:
        """The run's wall seconds so far (summed over launches)."""
        now = time.perf_counter()
        self.state["wall"] = self.state.get("wall", 0.0) + now - self._mark
        self._mark = now
        return self.state["wall"]

    def save_latest(self) -> None:
        self._tick()
        buf = io.BytesIO()
        self.model.save(buf)
        torch_save_atomic(dict(sb3=buf.getvalue(), episodes=self.seeded.episodes, state=self.state, rng=rng_state()),
                          self.latest)  # fmt: skip

    def train(self) -> dict:
        left = self.cfg.total_steps - self.model.num_timesteps
        if left > 0:
            self.model.learn(total_timesteps=left, callback=_RunKeeper(self), reset_num_timesteps=False,
                             tb_log_name="ppo")  # fmt: skip
        if not self.state["history"] or self.state["history"][-1]["step"] != self.model.num_timesteps:
            self.evaluate(self.model.num_timesteps)
            self.save_latest()
        torch_save_atomic(policy_file(self.model, self.clone, self.cfg, self.model.num_timesteps,
                                      self.state["history"][-1]), self.dir / "final.pt")  # fmt: skip
        return dict(best=self.state["best"], steps=self.model.num_timesteps, run_dir=str(self.dir))


def finetune(cfg: FinetuneConfig, log=print) -> dict:
    """Train (or resume) a fine-tuning run; returns the best evaluation, the steps done and the run dir."""
    return FinetuneRun(cfg, log).train()


__all__ = ["FinetuneConfig", "FinetuneRun", "SpeedReward", "SeededEpisodes", "ClonePolicy", "finetune",
           "make_train_env"]
