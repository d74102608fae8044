"""The CPU teacher trainer: a network policy on the 168-D state, learned from an expert's
demonstrations (with DART noise or DAgger rounds), optionally refitted, self-imitated or fine-tuned by
demo-augmented policy gradient (DAPG), on ``physx_cpu``. Why these choices and what each measured:
docs/notes/teacher_training.md.

1. **Round 0, demonstrations**: ``demo_episodes`` expert episodes, every ``demo_noisy_every``-th
   one executed with Gaussian action noise ``demo_noise`` and labelled with the expert's mean
   action; behaviour cloning (``bc_steps`` Adam steps, MSE to the mean action).
2. **Rounds 1..``rounds``**: ``round_episodes`` episodes in which each step executes the expert's
   action with probability ``beta_r = beta0 * beta_decay^(r-1)`` (1, 0.5, 0.25 by default), else
   the current network's, plus noise ``round_noise``; the visited states are labelled by the
   expert (gated, see above); the labelled steps of all rounds are aggregated and the network is
   trained ``bc_round_steps`` more steps.
3. **Refit** (``refit_steps``, 0 to skip): a freshly initialised actor is cloned on the aggregated
   steps of ``refit_rounds`` (all by default), so that it does not inherit what the first rounds'
   weights learnt from labels the later rounds contradict; evaluated like a round.
4. **Self-imitation** (``sil_rounds``, 0 to skip): the network drives its own episodes on new
   training seeds, once clean and ``sil_samples`` times with small action noise; per seed the
   fastest noisy success that beats the clean episode is kept with its executed actions as labels,
   and the actor trains on minibatches mixing a ``sil_fraction`` of those with the expert's steps.
   Evaluated like a round (kind ``sil``, after a ``sil_start`` evaluation of the starting network on
   the same selection seeds).
5. **DAPG fine-tuning** (``rl_iterations``, 0 to skip): PPO on the task's own reward (one CPU env,
   ``rl_horizon`` steps an iteration, time-outs bootstrapped), the actor's loss plus
   ``lambda0 * lambda1^k`` times the BC loss on a minibatch of the aggregated labelled steps; the
   critic is trained alone for the first ``rl_critic_warmup`` iterations; the observation
   normaliser stays the one fitted to the round-0 demonstrations. Off by default.

After every round (and every ``eval_every`` RL iterations) the deterministic policy is evaluated
with :func:`dexsingrasp_ms.eval.runner.evaluate_task` on ``eval_episodes`` seeds from
``eval_seed`` (train arrangements for R-n), and the best (SR, then AS) is kept as ``best.pt``.

Seeds (:mod:`dexsingrasp_ms.seeds`): round r's episode i resets with ``seed_offset + ROUND_STRIDE r + i``
(with ``layout_side_pieces``: the i-th seed from ``seed_offset + ROUND_STRIDE r`` whose layout matches); RL
episodes start from seed ``seed_offset + TEACHER_RL``; selection uses ``eval_seed``.. (``SELECTION``); the test
seeds are never trained on.

Run layout (``run_dir``)::

    config.json                 the TeacherConfig of the (latest) launch
    data/round_NNN.pt           labelled steps of each round (dexsingrasp_ms.rl.labelled_rollouts)
    checkpoints/latest.pt       newest checkpoint (``--resume``): after each collection, each BC round
                                and every ``checkpoint_every`` RL iterations
    checkpoints/best.pt         the best evaluated policy (loads with ``load_policy`` / ``ckpt:PATH``)
    checkpoints/sil_NNN.pt      the network after self-imitation round NNN
    data/sil_NNN.pt             the episodes self-imitation round NNN kept
    history.json                per round / RL evaluation: SR, AS, env steps, wall seconds
    tb/                         TensorBoard scalars

Resume is exact at round boundaries (each round's rollout and minibatch generators are seeded from
``seed`` and the round index; the network, optimizers and RNG states are in the checkpoint); in the
RL phase the simulator state is not saved, so the env starts a fresh episode.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from dexsingrasp_ms import seeds as seed_protocol
from dexsingrasp_ms.hand_options import hand_to_record, parse_env_kwargs
from dexsingrasp_ms.io_utils import write_json_atomic
from dexsingrasp_ms.policies.checkpoint import (
    FORMAT,
    atomic_copy,
    atomic_save,
    load_checkpoint,
    rng_state,
    set_rng_state,
)
from dexsingrasp_ms.policies.networks import ActorCritic
from dexsingrasp_ms.policies.state_policy import StatePolicy
from dexsingrasp_ms.rl import behaviour_cloning as bcl
from dexsingrasp_ms.rl import ppo
from dexsingrasp_ms.rl.labelled_rollouts import (
    LabelledSteps,
    labelled_rollouts,
    load_steps,
    make_rollout_env,
    save_steps,
)
from dexsingrasp_ms.rl.logger import Logger
from dexsingrasp_ms.rl.trainer import (
    TrainResult,
    apply_warm_start,
    collect_rollout,
    is_better,
    make_adam,
    seed_everything,
    start_run,
)  # fmt: skip
from dexsingrasp_ms.tasks import normalize_task, uses_split

ALGO = "dagger+dapg"


@dataclass
class TeacherConfig:
    """Demonstrations (DART / DAgger rounds) + DAPG on one task (CPU).

    Every field is a flag of scripts/train_teacher.py."""

    env_id: str = "DexSinGrasp-SO"
    """task id (``dexsingrasp_ms:`` prefix optional)"""
    env_kwargs: str = "{}"
    """JSON dict of extra ``gym.make`` kwargs for rollouts, RL and evaluation"""
    run_dir: str = "runs/teacher"
    resume: bool = False
    """continue the run in run_dir from checkpoints/latest.pt"""
    init_from: str | None = None
    """warm start: network weights from this checkpoint (e.g. the previous curriculum stage's best.pt)"""
    seed: int = 0
    expert: str = "scripted-locked"
    """policy spec of the expert that labels states (must follow executed actions for DAgger); the default is
    the demonstrator of the default (locked) palm, and the run takes the expert's hand"""
    seed_offset: int = seed_protocol.TEACHER_DEMOS
    """round r's episode i resets with seed seed_offset + 10000 r + i; RL from seed_offset + 500000"""
    workers: int = 0
    """CPU worker processes for the rounds' rollouts and the selection evaluations. 0: all in this
    process, one RNG stream (coin, noise) per round, as the shipped teachers were made; N >= 1: N
    processes (dexsingrasp_ms.rl.rollout_workers), one RNG stream per episode, the same data for any N"""
    rl_num_envs: int = 1
    """envs of the DAPG phase (> 1: that many CPU env worker processes, gymnasium's AsyncVectorEnv)"""

    # ------------------------------------------------------------------ demonstrations, DAgger
    demo_episodes: int = 200
    demo_noise: float = 0.1
    """std of the action noise of the noisy demonstrations (label: the expert's mean action)"""
    demo_noisy_every: int = 2
    """every n-th demonstration is noisy (2: half of them)"""
    rounds: int = 3
    round_episodes: int = 150
    beta0: float = 1.0
    """probability that a step of round 1 executes the expert's action (1: noisy demonstrations)"""
    beta_decay: float = 0.5
    """round r >= 1 uses beta0 * beta_decay^(r-1)"""
    round_noise: float = 0.1
    """std of the executed-action noise in rounds >= 1"""
    gate_labels: bool = True
    """with beta < 1, keep a learner-driven step's label only where the expert says it holds on any state
    (``state_determined``; the scripted controller: its lift servo)"""
    post_success_steps: int = 10
    """an episode of labelled data stops this many steps after its first success"""
    layout_side_pieces: tuple[str, ...] = ()
    """R-n only: every round's episodes (demonstrations and DAgger) use only layouts whose +x and -x side
    pieces are of one of these type pairs, written PLUS/MINUS (e.g. ``1x1/1x1 1x2/1x1``): round r's
    episodes are the first matching seeds from seed_offset + 10000 r. Empty: every layout. The scripted
    presses tip only 1x1 side pieces and a 1x2 along +x, so its episodes on other layouts fail whatever it
    does; selection and evaluation still run on every layout"""

    # ------------------------------------------------------------------ behaviour cloning
    bc_steps: int = 8000
    """Adam steps after the demonstrations (round 0)"""
    bc_round_steps: int = 8000
    """Adam steps after each DAgger round, on all labelled steps so far"""
    bc_batch: int = 512
    bc_lr: float = 1e-3
    """per round: cosine decay from bc_lr to bc_lr / 10"""
    bc_ema: float = 0.999
    """the actor kept after a round is the exponential moving average of its weights over that round's
    steps (decay per step; 0: the last weights): closed-loop success of cloned policies varies a lot
    between neighbouring weights, the average is steadier"""
    refit_steps: int = 0
    """after the rounds: a freshly initialised actor is fitted on the aggregated steps for this many Adam
    steps (with ``bc_ema``) and evaluated like a round (kind ``refit``); 0 skips it. Continued rounds
    inherit the first rounds' weights and whatever their contradicting labels taught; a refit does not"""
    refit_rounds: tuple[int, ...] = ()
    """rounds whose steps the refit uses (empty: all rounds 0..``rounds``)"""

    # ------------------------------------------------------------------ self-imitation of faster episodes
    sil_rounds: int = 0
    """after the rounds and the refit: rounds of self-imitation on the task's success time (0: none).
    Each round runs the network on ``sil_episodes`` new training seeds once without noise and
    ``sil_samples`` times with action noise ``sil_noise``; of each seed the fastest successful noisy
    episode that reaches success sooner than the clean one (or succeeds where it failed) is kept, its
    executed actions as labels; the actor then trains ``sil_steps`` more steps on minibatches whose
    ``sil_fraction`` share comes from all kept episodes so far and the rest from the labelled steps of
    the rounds (the expert's). Evaluated like a round (kind ``sil``)"""
    sil_episodes: int = 100
    sil_samples: int = 2
    sil_noise: float = 0.1
    sil_steps: int = 5000
    sil_fraction: float = 0.5
    sil_lr: float = 3e-4
    """Adam learning rate of the self-imitation steps (cosine to a tenth, like bc_lr)"""

    # ------------------------------------------------------------------ DAPG fine-tuning
    rl_iterations: int = 0
    rl_horizon: int = 300
    rl_epochs: int = 5
    rl_minibatches: int = 4
    rl_actor_lr: float = 3e-5
    rl_critic_lr: float = 3e-4
    rl_critic_warmup: int = 5
    rl_init_std: float = 0.1
    """action std of the exploration at the start of fine-tuning (the demonstrations' noise level)"""
    gamma: float = 0.96
    gae_lambda: float = 0.95
    clip_coef: float = 0.2
    max_grad_norm: float = 1.0
    target_kl: float = 0.02
    """an epoch loop stops early once a minibatch's KL exceeds 1.5 x this"""
    demo_lambda0: float = 1.0
    demo_lambda1: float = 0.99
    """demonstration-loss weight lambda0 * lambda1^k at RL iteration k (DAPG)"""

    # ------------------------------------------------------------------ evaluation, checkpoints
    eval_episodes: int = 30
    eval_seed: int = seed_protocol.SELECTION
    eval_every: int = 25
    """RL iterations between evaluations"""
    checkpoint_every: int = 5
    """RL iterations between latest.pt writes"""
    progress: bool = True

    # ------------------------------------------------------------------ networks
    actor_hidden: tuple[int, ...] = (512, 512, 256)
    critic_hidden: tuple[int, ...] = (512, 512, 256)
    init_std: float = 0.1
    normalize_obs: bool = True
    obs_norm_clip: float = 5.0
    obs_norm_min_var: float = 1e-6
    """observation features whose training variance is below this are only centred, not scaled (on a
    locked palm the palm's rotation features vary by ~1e-5 and 1 / std blows their solver jitter up)"""

    def env_kwargs_dict(self) -> dict:
        """``env_kwargs`` as a dict, with the expert's palm lock where they do not choose one (an expert tuned on
        the compliant palm, e.g. ``--expert scripted-fast``, runs on it)."""
        from dexsingrasp_ms.policies.specs import spec_env_kwargs

        kw = parse_env_kwargs(self.env_kwargs)
        lock = (spec_env_kwargs(self.expert).get("action_config") or {}).get("lock_rotation")
        if lock is not None:
            kw["action_config"] = dict(kw.get("action_config") or {})
            kw["action_config"].setdefault("lock_rotation", lock)
        return kw

    def to_dict(self) -> dict:
        d = asdict(self)
        d["actor_hidden"] = list(self.actor_hidden)
        d["critic_hidden"] = list(self.critic_hidden)
        d["algo"] = ALGO
        return d

    def validate(self) -> None:
        if self.workers < 0:
            raise ValueError(f"workers must be >= 0, got {self.workers}")
        for name in ("demo_episodes", "bc_batch", "rl_horizon", "rl_epochs", "rl_minibatches", "eval_every",
                     "rl_num_envs"):  # fmt: skip
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        if not 0.0 < self.sil_fraction < 1.0:
            raise ValueError(f"sil_fraction must be in (0, 1), got {self.sil_fraction}")
        for name in ("rounds", "round_episodes", "bc_steps", "bc_round_steps", "rl_iterations", "refit_steps",
                     "sil_rounds", "sil_episodes", "sil_samples", "sil_steps"):  # fmt: skip
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if not 0.0 <= self.beta0 <= 1.0:
            raise ValueError(f"beta0 must be in [0, 1], got {self.beta0}")
        bad = [r for r in self.refit_rounds if not 0 <= r <= self.rounds]
        if bad:
            raise ValueError(f"refit_rounds {bad} outside the rounds 0..{self.rounds}")
        if self.rl_minibatches > self.rl_horizon:
            raise ValueError(f"rl_minibatches ({self.rl_minibatches}) > rl_horizon ({self.rl_horizon})")
        if self.round_episodes >= seed_protocol.ROUND_STRIDE or self.demo_episodes >= seed_protocol.ROUND_STRIDE:
            raise ValueError("at most 9999 episodes a round (round seeds are 10000 apart)")
        normalize_task(self.env_id)
        self.side_piece_pairs()
        from dexsingrasp_ms.agents.leap_hand import DEFAULT_ROBOT_UID, resolve_robot_uid
        from dexsingrasp_ms.policies.specs import spec_env_kwargs, spec_robot_uids

        made_for = spec_robot_uids(self.expert)
        kw = self.env_kwargs_dict()
        runs_on = resolve_robot_uid(kw.get("robot_uids", DEFAULT_ROBOT_UID), kw.get("dexterity"))
        if made_for is not None and made_for != runs_on:
            raise ValueError(
                f"expert {self.expert!r} is made for robot_uids={made_for!r}, but the env runs {runs_on!r}; "
                f"pass --env-kwargs '{{\"robot_uids\": \"{made_for}\"}}'"
            )
        needs = spec_env_kwargs(self.expert).get("action_config", {})
        has = kw.get("action_config") or {}
        if any(has.get(k) != v for k, v in needs.items()):
            raise ValueError(
                f"expert {self.expert!r} is made for action_config {needs}, but the env has {has}; "
                f"pass --env-kwargs '{{\"action_config\": {json.dumps(needs)}}}'"
            )

    @property
    def task(self) -> str:
        return normalize_task(self.env_id)

    def sil_seeds(self, k: int) -> list[int]:
        """Training seeds of self-imitation round k (disjoint from the rounds', RL's and selection's)."""
        start = self.seed_offset + seed_protocol.TEACHER_SIL + seed_protocol.ROUND_STRIDE * k
        return [start + i for i in range(self.sil_episodes)]

    def side_piece_pairs(self) -> list[tuple[int, int]]:
        """``layout_side_pieces`` as (+x type, -x type) index pairs; a bad entry or task is a ValueError."""
        if not self.layout_side_pieces:
            return []
        from dexsingrasp_ms.clutter.specs import TYPE_NAMES
        from dexsingrasp_ms.tasks import TASK_SPECS

        layout = TASK_SPECS[self.task].layout
        if layout != "random":
            raise ValueError(f"layout_side_pieces selects R-n layouts; {self.env_id}'s layout is {layout!r}")
        pairs = []
        for entry in self.layout_side_pieces:
            names = entry.split("/")
            if len(names) != 2 or any(n not in TYPE_NAMES for n in names):
                raise ValueError(f"layout_side_pieces entry {entry!r} is not PLUS/MINUS with types in {TYPE_NAMES}")
            pairs.append((TYPE_NAMES.index(names[0]), TYPE_NAMES.index(names[1])))
        return pairs

    def round_seeds(self, r: int, env=None) -> list[int]:
        """Round r's episode seeds. With ``layout_side_pieces`` the first seeds from seed_offset + 10000 r
        whose layout (``env.unwrapped.episode_layout``, ``env`` a single env of the task) matches."""
        n = self.demo_episodes if r == 0 else self.round_episodes
        base = self.seed_offset + seed_protocol.ROUND_STRIDE * r
        pairs = self.side_piece_pairs()
        if not pairs:
            return [base + i for i in range(n)]
        if env is None:
            raise ValueError("layout_side_pieces needs the task's env to read the seeds' layouts")
        from dexsingrasp_ms.clutter.layout import side_piece_types

        seeds = []
        for seed in range(base, base + seed_protocol.ROUND_STRIDE):
            xy, _yaw, types = env.unwrapped.episode_layout(seed)
            if tuple(side_piece_types(xy, types)[0].tolist()) in pairs:
                seeds.append(seed)
                if len(seeds) == n:
                    return seeds
        raise ValueError(
            f"only {len(seeds)} of the 10000 seeds of round {r} ({base}+) have side pieces in "
            f"{list(self.layout_side_pieces)}; {n} needed"
        )


def bc_fit(
    model: ActorCritic,
    data: LabelledSteps,
    steps: int,
    optimizer: torch.optim.Optimizer,
    cfg: TeacherConfig,
    generator: torch.Generator,
) -> float:
    """``steps`` Adam steps of :func:`bcl.bc_loss` on uniform minibatches of ``data`` (cosine lr from ``bc_lr`` to
    ``bc_lr / 10``); with ``bc_ema`` the actor ends as the moving average of its weights (torch's
    ``AveragedModel``). Returns the mean loss of the last 10% of steps."""
    model.train()
    return bcl.fit_bc(
        model.actor, model.mean_action, data.obs, data.label, steps, optimizer, cfg.bc_batch, cfg.bc_lr, cfg.bc_ema,
        generator,
    )  # fmt: skip


def evaluate_policy(model: ActorCritic, cfg: TeacherConfig, workers=None) -> dict:
    """SR (0..1) / AS of the deterministic policy on the selection seeds (train arrangements), in
    this process or on ``workers`` (:class:`~dexsingrasp_ms.rl.rollout_workers.RolloutWorkers`)."""
    from dexsingrasp_ms.eval.runner import EvalConfig, evaluate_task, selection_metrics

    ecfg = EvalConfig(
        episodes=cfg.eval_episodes, seed_offset=cfg.eval_seed, split="train", progress=False,
        env_kwargs=cfg.env_kwargs_dict(),
    )  # fmt: skip
    if workers is not None:
        res = workers.evaluate(model, ecfg)
    else:
        res = evaluate_task(cfg.task, StatePolicy(model, "cpu"), ecfg)
    model.train()
    return selection_metrics(res)


def train_teacher(cfg: TeacherConfig, log=print) -> TrainResult:
    cfg.validate()
    workers = None
    if cfg.workers > 0:
        from dexsingrasp_ms.rl.rollout_workers import RolloutWorkers

        workers = RolloutWorkers(cfg.task, cfg.env_kwargs_dict(), cfg.expert, cfg.workers)
    try:
        return _train_teacher(cfg, workers, log)
    finally:
        if workers is not None:
            workers.close()


def _train_teacher(cfg: TeacherConfig, workers, log) -> TrainResult:
    torch.set_num_threads(1)  # physx_cpu shares the cores; more threads only contend
    torch.set_flush_denormal(True)  # denormals slow the backward pass of trained weights 3x (bcl.fit_bc)
    run = _TeacherRun(cfg, workers, log)
    env = run.env  # the rounds' rollouts run on it; closed before DAPG
    try:
        for r in range(run.st["trained"], cfg.rounds + 1):
            if run.st["collected"] <= r:
                run.collect_round(r, env)
            run.fit_round(r)
    finally:
        env.close()
    if cfg.refit_steps > 0 and not run.st["refit"]:
        run.refit()
    run.self_imitate()
    if run.st["rl"] < cfg.rl_iterations:
        data = run.rounds_upto(cfg.rounds + 1)
        _dapg(run.model, data, cfg, run.st, run.actor_opt, run.critic_opt, run.demo_gen, run.logger, run.record,
              run.checkpoint, run.latest_path, log)  # fmt: skip
    if not run.best_path.exists():
        atomic_copy(run.latest_path, run.best_path)
    run.logger.close()
    return TrainResult(run.run_dir, run.latest_path, run.best_path, run.st["trained"] + run.st["rl"], run.best_eval)


class _TeacherRun:
    """One teacher run's state (network, optimizers, progress counters, history) and its stages. Every stage
    ends with ``latest.pt`` written, so a killed run resumes at the stage it was in."""

    def __init__(self, cfg: TeacherConfig, workers, log):
        self.cfg, self.workers, self.log = cfg, workers, log
        self.run_dir = Path(cfg.run_dir)
        self.ckpt_dir, self.data_dir = self.run_dir / "checkpoints", self.run_dir / "data"
        self.latest_path, self.best_path = self.ckpt_dir / "latest.pt", self.ckpt_dir / "best.pt"
        self.env_kwargs = cfg.env_kwargs_dict()
        resumed = start_run(self.run_dir, self.latest_path, cfg.resume,
                            [self.best_path, *self.data_dir.glob("round_*.pt")])  # fmt: skip
        warm = load_checkpoint(cfg.init_from) if (cfg.init_from and resumed is None) else None  # bad files fail here
        seed_everything(cfg.seed)
        self.env = make_rollout_env(cfg.task, self.env_kwargs)
        self.obs_dim = int(np.prod(self.env.unwrapped.single_observation_space.shape))
        self.act_dim = int(np.prod(self.env.unwrapped.single_action_space.shape))
        self.model = ActorCritic(
            self.obs_dim, self.act_dim, cfg.actor_hidden, cfg.critic_hidden, cfg.init_std, cfg.normalize_obs,
            cfg.obs_norm_clip, cfg.obs_norm_min_var,
        )  # fmt: skip
        self.bc_opt = make_adam(self.model.actor.parameters(), cfg.bc_lr)
        self.actor_opt = make_adam([*self.model.actor.parameters(), self.model.log_std], cfg.rl_actor_lr)
        self.critic_opt = make_adam(self.model.critic.parameters(), cfg.rl_critic_lr)
        self.demo_gen = torch.Generator().manual_seed(cfg.seed * 7919 + 17)
        self.st = dict(collected=0, trained=0, refit=0, sil=0, rl=0, env_steps=0, wall=0.0)
        self.best_eval, self.history = None, []
        if resumed is not None:
            self._resume(resumed)
        elif warm is not None:
            apply_warm_start(self.model, warm, cfg.init_from, self.obs_dim, self.act_dim)
        self.run_dir.mkdir(parents=True, exist_ok=True)
        (self.run_dir / "config.json").write_text(json.dumps(cfg.to_dict(), indent=2))
        self.logger = Logger(self.run_dir / "tb")
        self.t_launch = time.perf_counter() - self.st["wall"]
        self.rounds: list[LabelledSteps] = []  # each round file is read once
        self.sil_kept: list[LabelledSteps] = []

    def _resume(self, resumed: dict) -> None:
        self.model.load_state_dict(resumed["model"])
        self.bc_opt.load_state_dict(resumed["bc_optimizer"])
        self.actor_opt.load_state_dict(resumed["actor_optimizer"])
        self.critic_opt.load_state_dict(resumed["critic_optimizer"])
        self.demo_gen.set_state(resumed["demo_generator"])
        self.st = dict(resumed["progress"])
        self.best_eval, self.history = resumed.get("best"), list(resumed.get("history", []))
        set_rng_state(resumed["rng"])
        self.log(f"[teacher] resuming {self.run_dir}: {self.st}")

    def checkpoint(self, eval_metrics: dict | None = None) -> dict:
        st = self.st
        return dict(
            format=FORMAT, algo=ALGO, iteration=st["trained"] + st["rl"], global_step=st["env_steps"],
            lr=self.cfg.bc_lr, config=self.cfg.to_dict(), obs_dim=self.obs_dim, act_dim=self.act_dim,
            model=self.model.state_dict(), bc_optimizer=self.bc_opt.state_dict(),
            actor_optimizer=self.actor_opt.state_dict(), critic_optimizer=self.critic_opt.state_dict(),
            demo_generator=self.demo_gen.get_state(), rng=rng_state(), progress=dict(st), best=self.best_eval,
            eval=eval_metrics, history=self.history, init_from=self.cfg.init_from,
            hand_env_kwargs=hand_to_record(self.env_kwargs),
        )  # fmt: skip

    def save_latest(self) -> None:
        atomic_save(self.checkpoint(), self.latest_path)

    def record(self, kind: str, index: int, extra: dict) -> None:
        """Evaluate the network on the selection seeds, keep it as ``best.pt`` if it is the best so far, and
        append the entry to ``history.json``."""
        cfg = self.cfg
        self.st["wall"] = time.perf_counter() - self.t_launch
        metrics = evaluate_policy(self.model, cfg, self.workers) if cfg.eval_episodes > 0 else None
        entry = dict(kind=kind, index=index, env_steps=self.st["env_steps"], wall_s=round(self.st["wall"], 1), **extra)
        if metrics is not None:
            entry.update(sr=metrics["success_rate"], avg_steps=metrics["avg_steps"])
            self.logger.log({f"eval/{k}": v for k, v in metrics.items()}, len(self.history))
            if is_better(metrics, self.best_eval):
                self.best_eval = dict(metrics, kind=kind, index=index)
                atomic_save(self.checkpoint(metrics), self.best_path)
        self.history.append(entry)
        write_json_atomic(self.run_dir / "history.json", self.history)
        self.log(f"[teacher] {cfg.task} {kind} {index}: " + ", ".join(f"{k}={v}" for k, v in entry.items()))

    def rounds_upto(self, n: int) -> LabelledSteps:
        while len(self.rounds) < n:
            self.rounds.append(load_steps(self.data_dir / f"round_{len(self.rounds):03d}.pt")[0])
        return LabelledSteps.cat(self.rounds[:n])

    def collect_round(self, r: int, env) -> None:
        """Round ``r``'s labelled episodes (round 0: the expert's demonstrations; then DAgger), saved."""
        cfg, model = self.cfg, self.model
        expert = _make_expert(cfg.expert)
        beta = bcl.dagger_beta(r, cfg.beta0, cfg.beta_decay)
        episode_seeds = cfg.round_seeds(r, env)
        t0 = time.perf_counter()
        opts = dict(
            beta=beta, action_noise=cfg.demo_noise if r == 0 else cfg.round_noise,
            post_success_steps=cfg.post_success_steps, noisy_every=cfg.demo_noisy_every if r == 0 else 1,
            gate_labels=cfg.gate_labels and beta < 1.0,
        )  # fmt: skip
        if self.workers is not None:  # one RNG stream per episode (the same steps for any worker count)
            steps = self.workers.labelled(episode_seeds, model if r > 0 else None, cfg.seed * 1000 + r, **opts)
        else:
            steps = labelled_rollouts(
                env, expert, episode_seeds, learner=StatePolicy(model, "cpu") if r > 0 else None,
                generator=torch.Generator().manual_seed(cfg.seed * 1000 + r),
                progress=_progress_printer(self.log, f"{cfg.task} round {r} (beta {beta:.2f})", cfg.progress),
                **opts,
            )  # fmt: skip
        model.train()
        meta = dict(round=r, beta=beta, seeds=[episode_seeds[0], episode_seeds[-1]], task=cfg.task)
        save_steps(self.data_dir / f"round_{r:03d}.pt", steps, meta)
        self.st["collected"], self.st["env_steps"] = r + 1, self.st["env_steps"] + len(steps)
        self.st["wall"] = time.perf_counter() - self.t_launch
        self.save_latest()
        self.log(f"[teacher] {cfg.task} round {r}: {len(steps)} steps, {len(episode_seeds)} episodes, "
                 f"executed-policy SR {steps.success_rate:.2f}, {time.perf_counter() - t0:.0f} s")  # fmt: skip

    def fit_round(self, r: int) -> None:
        """Behaviour cloning on rounds 0..r (round 0 also fits the observation normaliser), then evaluation."""
        cfg = self.cfg
        data = self.rounds_upto(r + 1)
        if r == 0 and cfg.normalize_obs:
            bcl.fit_normalizer(self.model.obs_rms, data.obs)
        t0 = time.perf_counter()
        loss = bc_fit(
            self.model, data, cfg.bc_steps if r == 0 else cfg.bc_round_steps, self.bc_opt, cfg,
            torch.Generator().manual_seed(cfg.seed * 1000 + 500 + r),
        )  # fmt: skip
        self.st["trained"] = r + 1
        self.logger.log({"bc/loss": loss, "bc/steps": len(data)}, r)
        bc_s = round(time.perf_counter() - t0)
        self.record("round", r, dict(bc_loss=round(loss, 5), labelled_steps=len(data), bc_s=bc_s))
        self.save_latest()

    def refit(self) -> None:
        """A freshly initialised actor cloned on the chosen rounds' steps (the normaliser stays round 0's)."""
        cfg, model = self.cfg, self.model
        chosen = list(cfg.refit_rounds) or list(range(cfg.rounds + 1))
        self.rounds_upto(cfg.rounds + 1)
        data = LabelledSteps.cat([self.rounds[r] for r in chosen])
        with torch.random.fork_rng():
            torch.manual_seed(cfg.seed * 1000 + 900)
            fresh = ActorCritic(self.obs_dim, self.act_dim, cfg.actor_hidden, cfg.critic_hidden, cfg.init_std,
                                cfg.normalize_obs)  # fmt: skip
        model.actor.load_state_dict(fresh.actor.state_dict())
        self.bc_opt = make_adam(model.actor.parameters(), cfg.bc_lr)
        t0 = time.perf_counter()
        loss = bc_fit(model, data, cfg.refit_steps, self.bc_opt, cfg,
                      torch.Generator().manual_seed(cfg.seed * 1000 + 901))  # fmt: skip
        self.st["refit"] = 1
        self.logger.log({"bc/refit_loss": loss}, cfg.rounds + 1)
        extra = dict(bc_loss=round(loss, 5), labelled_steps=len(data), rounds_used=chosen,
                     bc_s=round(time.perf_counter() - t0))  # fmt: skip
        self.record("refit", cfg.rounds + 1, extra)
        self.save_latest()

    def self_imitate(self) -> None:
        """The self-imitation rounds still to run (``sil_rounds``), after a ``sil_start`` evaluation."""
        cfg = self.cfg
        if cfg.sil_rounds > 0 and self.st["sil"] == 0 and not any(h["kind"] == "sil_start" for h in self.history):
            self.record("sil_start", 0, {})  # the starting network on this run's selection seeds, for comparison
            self.save_latest()
        while self.st["sil"] < cfg.sil_rounds:
            self._self_imitation_round(self.st["sil"])

    def _self_imitation_round(self, k: int) -> None:
        cfg, model = self.cfg, self.model
        t0 = time.perf_counter()
        kept, info = sil_collect(model, cfg, k, self.workers)
        save_steps(self.data_dir / f"sil_{k:03d}.pt", kept, dict(sil_round=k, **info))
        self.st["env_steps"] += info["rollout_steps"]
        while len(self.sil_kept) < k:  # (after a resume: the earlier rounds' kept episodes, read once)
            self.sil_kept.append(load_steps(self.data_dir / f"sil_{len(self.sil_kept):03d}.pt")[0])
        self.sil_kept.append(kept)
        elite = LabelledSteps.cat(self.sil_kept)
        expert = self.rounds_upto(cfg.rounds + 1)
        sil_opt = make_adam(model.actor.parameters(), cfg.sil_lr)
        gen = torch.Generator().manual_seed(cfg.seed * 1000 + 950 + k)
        loss = bcl.fit_bc(
            model.actor, model.mean_action, expert.obs, expert.label, cfg.sil_steps, sil_opt, cfg.bc_batch,
            cfg.sil_lr, cfg.bc_ema, gen, sample=mixture_sampler(expert, elite, cfg.sil_fraction),
        ) if len(elite) else None  # fmt: skip
        self.st["sil"] = k + 1
        extra = dict(bc_loss=None if loss is None else round(loss, 5), elite_steps=len(elite), **info,
                     sil_s=round(time.perf_counter() - t0))  # fmt: skip
        self.record("sil", k, extra)
        self.save_latest()
        atomic_copy(self.latest_path, self.ckpt_dir / f"sil_{k:03d}.pt")  # each round's network, for a later choice


def _dapg(model, data, cfg, st, actor_opt, critic_opt, demo_gen, logger, record, checkpoint, latest_path, log):
    """PPO on the task's reward with the decaying demonstration term (see the module docstring)."""
    from dexsingrasp_ms.rl.vec_env import make_vec_env

    env_kwargs = cfg.env_kwargs_dict()
    if uses_split(cfg.task):
        env_kwargs.setdefault("split", "train")
    envs = make_vec_env(cfg.env_id, cfg.rl_num_envs, "physx_cpu", env_kwargs, True, "cpu")
    if st["rl"] == 0:
        with torch.no_grad():
            model.log_std.fill_(math.log(cfg.rl_init_std))
    horizon = cfg.rl_horizon
    n_envs = envs.num_envs
    batch = horizon * n_envs
    mb = batch // cfg.rl_minibatches
    rollout = ppo.Rollout.empty(horizon, n_envs, envs.obs_dim, envs.act_dim, "cpu")
    obs = envs.reset(seed=cfg.seed_offset + seed_protocol.TEACHER_RL + st["rl"])
    seen = dict(ret=[], success=[], steps=[])  # finished episodes
    try:
        while st["rl"] < cfg.rl_iterations:
            k = st["rl"]
            t0 = time.perf_counter()
            obs, _ = collect_rollout(model, envs, rollout, obs, horizon, cfg.gamma, True, seen, "cpu")
            st["env_steps"] += batch
            with torch.no_grad():
                next_value = model.value(obs)
            adv, ret = ppo.compute_gae(
                rollout.rewards, rollout.values, rollout.dones, next_value, cfg.gamma, cfg.gae_lambda
            )
            b = rollout.flat(adv, ret)
            lam = bcl.demo_weight(k, cfg.demo_lambda0, cfg.demo_lambda1)
            stats: dict[str, list] = dict(policy=[], value=[], demo=[], kl=[])
            actor_on = k >= cfg.rl_critic_warmup
            for _ in range(cfg.rl_epochs):
                perm = torch.randperm(batch)
                stop = False
                for s in range(0, mb * cfg.rl_minibatches, mb):
                    idx = perm[s : s + mb]
                    v_loss = ppo.value_loss(model.value(b["obs"][idx]), b["returns"][idx])
                    critic_opt.zero_grad(set_to_none=True)
                    v_loss.backward()
                    torch.nn.utils.clip_grad_norm_(model.critic.parameters(), cfg.max_grad_norm)
                    critic_opt.step()
                    stats["value"].append(v_loss.item())
                    if not actor_on:
                        continue
                    dist = model.distribution(b["obs"][idx])
                    new_logp = dist.log_prob(b["actions"][idx]).sum(-1)
                    with torch.no_grad():
                        kl = ppo.gaussian_kl(b["mu"][idx], b["std"][idx], dist.mean, dist.stddev).mean().item()
                    if kl > 1.5 * cfg.target_kl:
                        stop = True
                        break
                    adv_mb = ppo.normalize(b["advantages"][idx])
                    pg, _ = ppo.clipped_policy_loss(new_logp, b["logp"][idx], adv_mb, cfg.clip_coef)
                    d_obs, d_label = bcl.sample_demo_batch(data.obs, data.label, mb, demo_gen)
                    demo = bcl.bc_loss(model.mean_action(d_obs), d_label)
                    actor_opt.zero_grad(set_to_none=True)
                    (pg + lam * demo).backward()
                    torch.nn.utils.clip_grad_norm_([*model.actor.parameters(), model.log_std], cfg.max_grad_norm)
                    actor_opt.step()
                    stats["policy"].append(pg.item())
                    stats["demo"].append(demo.item())
                    stats["kl"].append(kl)
                if stop:
                    break
            st["rl"] = k + 1
            scalars = {f"rl/{n}": float(np.mean(v)) for n, v in stats.items() if v}
            scalars.update({"rl/demo_weight": lam, "rl/step_reward": rollout.rewards.mean().item(),
                            "rl/fps": batch / (time.perf_counter() - t0),
                            "rl/action_std": model.log_std.exp().mean().item()})  # fmt: skip
            if seen["ret"]:
                scalars["rl/episode_return"] = float(np.mean(seen["ret"][-20:]))
                scalars["rl/success_rate"] = float(np.mean(seen["success"][-20:]))
            logger.log(scalars, st["rl"])
            if cfg.progress and st["rl"] % 5 == 0:
                log(f"[teacher] {cfg.task} rl {st['rl']}/{cfg.rl_iterations}: "
                    + ", ".join(f"{n.split('/')[1]}={v:.4g}" for n, v in scalars.items()))  # fmt: skip
            if st["rl"] % cfg.eval_every == 0 or st["rl"] == cfg.rl_iterations:
                record("rl", st["rl"], dict(demo_weight=round(lam, 4)))
            if st["rl"] % cfg.checkpoint_every == 0 or st["rl"] == cfg.rl_iterations:
                atomic_save(checkpoint(), latest_path)
    finally:
        envs.close()


def mixture_sampler(a: LabelledSteps, b: LabelledSteps, fraction_b: float):
    """Minibatches with ``round(fraction_b * n)`` uniform samples of ``b`` and the rest of ``a``."""

    def sample(n: int, gen: torch.Generator):
        nb = min(n, max(1, round(fraction_b * n)))
        ia = torch.randint(len(a), (n - nb,), generator=gen)
        ib = torch.randint(len(b), (nb,), generator=gen)
        return torch.cat([a.obs[ia], b.obs[ib]]), torch.cat([a.label[ia], b.label[ib]])

    return sample


def sil_select(clean: LabelledSteps, noisy: list[LabelledSteps]) -> tuple[LabelledSteps, dict]:
    """Of each seed, the steps of the fastest successful noisy episode that beats the clean one (a
    success where the clean one failed, or an earlier first success). Returns them and counts."""
    best: dict[int, tuple[int, int]] = {}  # seed -> (first success, sample index)
    base = dict(zip(clean.episode_seed.tolist(), clean.episode_first_success.tolist(), strict=True))
    for j, part in enumerate(noisy):
        for seed, first in zip(part.episode_seed.tolist(), part.episode_first_success.tolist(), strict=True):
            ref = base[seed]
            if first >= 0 and (ref < 0 or first < ref) and (seed not in best or first < best[seed][0]):
                best[seed] = (first, j)
    parts = [select_episodes(noisy[j], [seed]) for seed, (_first, j) in sorted(best.items())]
    gain = [base[s] - f for s, (f, _) in best.items() if base[s] >= 0]
    info = dict(kept_episodes=len(parts), clean_sr=clean.success_rate,
                steps_saved=round(float(np.mean(gain)), 2) if gain else 0.0)  # fmt: skip
    return (LabelledSteps.cat(parts) if parts else select_episodes(clean, [])), info


def select_episodes(steps: LabelledSteps, seeds: list[int]) -> LabelledSteps:
    """The steps and episode records of the episodes whose reset seed is in ``seeds``."""
    wanted = torch.as_tensor(seeds, dtype=torch.long)
    m, e = torch.isin(steps.episode, wanted), torch.isin(steps.episode_seed, wanted)
    return LabelledSteps(steps.obs[m], steps.label[m], steps.episode[m], steps.episode_seed[e],
                         steps.episode_success[e], steps.episode_first_success[e], steps.episode_beta[e])  # fmt: skip


def sil_collect(model: ActorCritic, cfg: TeacherConfig, k: int, workers=None) -> tuple[LabelledSteps, dict]:
    """Self-imitation round ``k``'s rollouts (one clean and ``sil_samples`` noisy passes over its
    seeds, per-episode RNG streams) and the kept episodes (:func:`sil_select`)."""
    seeds = cfg.sil_seeds(k)
    opts = dict(post_success_steps=cfg.post_success_steps)
    env = make_rollout_env(cfg.task, cfg.env_kwargs_dict()) if workers is None else None
    passes = []
    try:
        for j in range(cfg.sil_samples + 1):
            noise = 0.0 if j == 0 else cfg.sil_noise
            rng = cfg.seed * 1000 + 700 + 37 * k + j
            if workers is not None:
                passes.append(workers.own_rollouts(seeds, model, rng, action_noise=noise, **opts))
            else:
                passes.append(labelled_rollouts(env, StatePolicy(model, "cpu"), seeds, action_noise=noise,
                                                episode_rng_seed=rng, label_executed=True, **opts))  # fmt: skip
    finally:
        if env is not None:
            env.close()
    model.train()
    kept, info = sil_select(passes[0], passes[1:])
    info["rollout_steps"] = int(sum(len(p) for p in passes))
    return kept, info


def _make_expert(spec: str):
    from dexsingrasp_ms.policies.specs import make_policy

    return make_policy(spec, 1, device="cpu")


def _progress_printer(log, desc: str, enabled: bool):
    if not enabled:
        return None
    t0 = time.perf_counter()

    def show(done: int, total: int, successes: int) -> None:
        if done % 10 == 0 or done == total:
            log(f"[teacher] {desc}: {done}/{total} episodes, {successes} successful, {time.perf_counter() - t0:.0f} s")

    return show
