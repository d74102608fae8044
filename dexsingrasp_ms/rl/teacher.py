"""The CPU teacher trainer: a network policy on the 168-D state, learned from an expert's
demonstrations (with DART noise or DAgger rounds) and optionally refitted, on ``physx_cpu``. Why these
choices and what each measured: docs/notes/teacher_training.md. RL fine-tuning of a clone is
:mod:`dexsingrasp_ms.rl.finetune` (``scripts/finetune_teacher.py``).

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

After every round (and the refit) the deterministic policy is evaluated
with :func:`dexsingrasp_ms.eval.runner.evaluate_task` on ``eval_episodes`` seeds from
``eval_seed`` (train arrangements for R-n), and the best (SR, then AS) is kept as ``best.pt``.

Seeds (:mod:`dexsingrasp_ms.seeds`): round r's episode i resets with ``seed_offset + ROUND_STRIDE r + i``
(with ``layout_side_pieces``: the i-th seed from ``seed_offset + ROUND_STRIDE r`` whose layout matches);
selection uses ``eval_seed``.. (``SELECTION``); the test seeds are never trained on.

Run layout (``run_dir``)::

    config.json                 the TeacherConfig of the (latest) launch
    data/round_NNN.pt           labelled steps of each round (dexsingrasp_ms.rl.labelled_rollouts)
    checkpoints/latest.pt       newest checkpoint (``--resume``): after each collection, each BC round
                                and the refit
    checkpoints/best.pt         the best evaluated policy (loads with ``load_policy`` / ``ckpt:PATH``)
    history.json                per round / refit evaluation: SR, AS, env steps, wall seconds
    tb/                         TensorBoard scalars

Resume is exact at round boundaries (each round's rollout and minibatch generators are seeded from
``seed`` and the round index; the network, optimizer and RNG states are in the checkpoint).
"""

from __future__ import annotations

import json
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
from dexsingrasp_ms.rl.labelled_rollouts import (
    LabelledSteps,
    labelled_rollouts,
    load_steps,
    make_rollout_env,
    save_steps,
)
from dexsingrasp_ms.rl.logger import Logger
from dexsingrasp_ms.rl.trainer import TrainResult, apply_warm_start, is_better, make_adam, seed_everything, start_run
from dexsingrasp_ms.tasks import normalize_task

ALGO = "dagger"


@dataclass
class TeacherConfig:
    """Demonstrations (DART / DAgger rounds) and an optional refit on one task (CPU).

    Every field is a flag of scripts/train_teacher.py."""

    env_id: str = "DexSinGrasp-SO"
    """task id (``dexsingrasp_ms:`` prefix optional)"""
    env_kwargs: str = "{}"
    """JSON dict of extra ``gym.make`` kwargs for rollouts and evaluation"""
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
    """round r's episode i resets with seed seed_offset + 10000 r + i"""
    workers: int = 0
    """CPU worker processes for the rounds' rollouts and the selection evaluations. 0: all in this
    process, one RNG stream (coin, noise) per round, as the shipped teachers were made; N >= 1: N
    processes (dexsingrasp_ms.rl.rollout_workers), one RNG stream per episode, the same data for any N"""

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

    # ------------------------------------------------------------------ evaluation, checkpoints
    eval_episodes: int = 30
    eval_seed: int = seed_protocol.SELECTION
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
        for name in ("demo_episodes", "bc_batch"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")
        for name in ("rounds", "round_episodes", "bc_steps", "bc_round_steps", "refit_steps"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if not 0.0 <= self.beta0 <= 1.0:
            raise ValueError(f"beta0 must be in [0, 1], got {self.beta0}")
        bad = [r for r in self.refit_rounds if not 0 <= r <= self.rounds]
        if bad:
            raise ValueError(f"refit_rounds {bad} outside the rounds 0..{self.rounds}")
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
    env = run.env  # the rounds' rollouts run on it
    try:
        for r in range(run.st["trained"], cfg.rounds + 1):
            if run.st["collected"] <= r:
                run.collect_round(r, env)
            run.fit_round(r)
    finally:
        env.close()
    if cfg.refit_steps > 0 and not run.st["refit"]:
        run.refit()
    if not run.best_path.exists():
        atomic_copy(run.latest_path, run.best_path)
    run.logger.close()
    return TrainResult(run.run_dir, run.latest_path, run.best_path, run.st["trained"], run.best_eval)


class _TeacherRun:
    """One teacher run's state (network, optimizer, progress counters, history) and its stages. Every stage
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
        self.st = dict(collected=0, trained=0, refit=0, env_steps=0, wall=0.0)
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

    def _resume(self, resumed: dict) -> None:
        self.model.load_state_dict(resumed["model"])
        self.bc_opt.load_state_dict(resumed["bc_optimizer"])
        # the counters this trainer keeps; an older checkpoint's others (its RL stages') are ignored
        self.st = {k: resumed["progress"].get(k, v) for k, v in self.st.items()}
        self.best_eval, self.history = resumed.get("best"), list(resumed.get("history", []))
        set_rng_state(resumed["rng"])
        self.log(f"[teacher] resuming {self.run_dir}: {self.st}")

    def checkpoint(self, eval_metrics: dict | None = None) -> dict:
        st = self.st
        return dict(
            format=FORMAT, algo=ALGO, iteration=st["trained"], global_step=st["env_steps"],
            lr=self.cfg.bc_lr, config=self.cfg.to_dict(), obs_dim=self.obs_dim, act_dim=self.act_dim,
            model=self.model.state_dict(), bc_optimizer=self.bc_opt.state_dict(),
            rng=rng_state(), progress=dict(st), best=self.best_eval,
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
