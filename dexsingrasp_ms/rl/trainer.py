"""PPO training loop for the DexSinGrasp tasks (the whole loop in :func:`train`; the pieces are in
``networks``, ``ppo``, ``vec_env``, ``checkpoint``, ``evaluation`` and ``logger``).

One iteration: collect ``horizon`` steps from every env with the stochastic policy; compute GAE
advantages (time-outs bootstrapped with the critic's value of the final observation); run
``update_epochs`` epochs over ``num_minibatches`` shuffled minibatches of the clipped PPO loss,
adapting the learning rate to the KL of each minibatch; update the observation normaliser with the
iteration's observations; log; evaluate and checkpoint when due.

Run layout (``run_dir``)::

    config.json             the PPOConfig of the (latest) launch
    tb/                     TensorBoard events
    checkpoints/latest.pt   the newest checkpoint (``--resume`` reads it)
    checkpoints/iter_NNNNNN.pt  numbered copies (the last ``keep_checkpoints``)
    checkpoints/best.pt     the checkpoint with the best evaluation (SR, then AS)

Resume restores the iteration and step counters, network, normaliser, optimizer, learning rate,
best score and the Python / NumPy / torch RNG states; the simulator state is not saved, so the envs
start fresh episodes (reset with seed ``seed + iteration``).
"""

from __future__ import annotations

import json
import time
from collections import defaultdict, deque
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from dexsingrasp_ms.eval.runner import EvalConfig, evaluate_task, selection_metrics
from dexsingrasp_ms.hand_options import hand_to_record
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
from dexsingrasp_ms.rl import distributed, ppo
from dexsingrasp_ms.rl.config import PPOConfig
from dexsingrasp_ms.rl.distributed import SINGLE, Dist
from dexsingrasp_ms.rl.logger import Logger
from dexsingrasp_ms.rl.vec_env import make_vec_env
from dexsingrasp_ms.tasks import normalize_task


@dataclass
class TrainResult:
    run_dir: Path
    latest: Path
    best: Path
    iteration: int
    best_eval: dict | None


def seed_everything(seed: int) -> None:
    import random

    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)


def make_adam(params, lr: float) -> torch.optim.Adam:
    """Adam; the fused implementation where this torch has it (about 2x faster on the CPU)."""
    params = list(params)
    try:
        return torch.optim.Adam(params, lr=lr, fused=True)
    except (RuntimeError, TypeError, ValueError):
        return torch.optim.Adam(params, lr=lr)


def is_better(metrics: dict, best: dict | None) -> bool:
    """Higher success rate wins; equal success rates: fewer average steps."""
    if best is None:
        return True
    return (metrics["success_rate"], -metrics["avg_steps"]) > (best["success_rate"], -best["avg_steps"])


def start_run(run_dir: Path, latest_path: Path, resume: bool, stale: list[Path], load=load_checkpoint) -> dict | None:
    """The checkpoint to resume from (``resume``, read with ``load``; FileNotFoundError when there is none), or
    None for a fresh run, after refusing to overwrite an existing run and deleting its ``stale`` leftovers."""
    if resume:
        return load(latest_path)
    if latest_path.exists():
        raise FileExistsError(f"{run_dir} already holds a run ({latest_path}): pass --resume or another --run-dir")
    for path in stale:
        path.unlink(missing_ok=True)
    return None


def apply_warm_start(model: ActorCritic, warm: dict, path, obs_dim: int, act_dim: int) -> None:
    """Load a warm-start checkpoint's weights (and normaliser) into ``model``; mismatched dims or
    sizes: ValueError naming ``path``."""
    if (warm["obs_dim"], warm["act_dim"]) != (obs_dim, act_dim):
        raise ValueError(f"{path}: obs/act dims {warm['obs_dim']}/{warm['act_dim']} do not match the env")
    try:
        model.load_state_dict(warm["model"])
    except RuntimeError as e:
        raise ValueError(f"--init-from {path}: its network does not match this run's sizes: {e}") from e


def resumed_rng(ckpt: dict, dist: Dist, seed: int) -> dict:
    """The RNG state this rank resumes with: its own from a torchrun checkpoint of the same world
    size; otherwise rank 0 takes the checkpoint's and the other ranks a state seeded by their rank."""
    rngs = ckpt.get("rank_rngs")
    if rngs is not None and len(rngs) == dist.world_size:
        return rngs[dist.rank]
    if dist.rank == 0:
        return ckpt["rng"]
    with torch.random.fork_rng():
        seed_everything(seed + dist.rank + 7919 * int(ckpt["iteration"]))
        return rng_state()


def train(cfg: PPOConfig, update_hook=None) -> TrainResult:
    """Run (or resume) the PPO run ``cfg`` describes. Under ``torchrun`` every rank calls this with
    the same ``cfg`` (see :mod:`dexsingrasp_ms.rl.distributed`). ``update_hook(phase, iteration,
    model, batch)``, if given, is called right before (``"before"``) and after (``"after"``) each
    iteration's update (tests and diagnostics)."""
    cfg.validate()
    if cfg.torch_threads > 0:
        torch.set_num_threads(cfg.torch_threads)
    elif cfg.sim_backend in ("physx_cpu", "cpu"):
        torch.set_num_threads(1)
    torch.set_flush_denormal(True)  # denormals slow the backward pass of trained weights 3x (bcl.fit_bc)
    dist = distributed.setup(cfg.dist_backend, use_cuda=cfg.torch_device().type == "cuda")
    try:
        return _train(cfg, dist, update_hook)
    finally:
        distributed.teardown(dist)


def _train(cfg: PPOConfig, dist: Dist, update_hook) -> TrainResult:
    device = cfg.torch_device(dist.local_rank if dist.enabled else None)
    sim_backend = cfg.rank_sim_backend(dist.local_rank if dist.enabled else None)
    run_dir = Path(cfg.run_dir)
    ckpt_dir = run_dir / "checkpoints"
    latest_path, best_path = ckpt_dir / "latest.pt", ckpt_dir / "best.pt"
    env_kwargs = cfg.env_kwargs_dict()

    stale = [best_path, *ckpt_dir.glob("iter_*.pt")] if dist.is_main else []
    resumed = start_run(run_dir, latest_path, cfg.resume, stale)
    dist.barrier()  # rank 0 has cleared a fresh run's leftovers before any rank goes on
    warm = load_checkpoint(cfg.init_from) if (cfg.init_from and resumed is None) else None
    seed_everything(cfg.seed)

    envs = make_vec_env(cfg.env_id, cfg.num_envs, sim_backend, env_kwargs, cfg.ignore_terminations, device)
    model, optimizer, (lr, start_iter, global_step, best_eval) = _start_model(cfg, envs, resumed, warm, dist, device)

    def checkpoint(iteration: int, eval_metrics: dict | None = None, rngs: list | None = None) -> dict:
        return dict(
            format=FORMAT, iteration=iteration, global_step=global_step, lr=lr, config=cfg.to_dict(),
            obs_dim=envs.obs_dim, act_dim=envs.act_dim, model=model.state_dict(),
            optimizer=optimizer.state_dict(), rng=rng_state(), best=best_eval, eval=eval_metrics,
            init_from=cfg.init_from, hand_env_kwargs=hand_to_record(env_kwargs),
            **(dict(rank_rngs=rngs, world_size=dist.world_size) if dist.enabled else {}),
        )  # fmt: skip

    if dist.is_main:
        run_dir.mkdir(parents=True, exist_ok=True)
        (run_dir / "config.json").write_text(json.dumps(cfg.to_dict(), indent=2))
    logger = Logger(run_dir / "tb", purge_step=start_iter if resumed is not None else None) if dist.is_main else None
    eval_task = normalize_task(cfg.eval_env_id or cfg.env_id)
    eval_n = cfg.eval_num_envs or (1 if cfg.sim_backend in ("physx_cpu", "cpu") else min(cfg.eval_episodes, 256))
    # selection episodes: fixed seeds, train arrangements (the test split is never selected on)
    eval_cfg = EvalConfig(
        episodes=max(1, cfg.eval_episodes), seed_offset=cfg.eval_seed, num_envs=eval_n, sim_backend=sim_backend,
        device=str(device), split="train", progress=False, env_kwargs=env_kwargs, success_key=cfg.eval_success_key,
    )  # fmt: skip

    batch_size = cfg.horizon * cfg.num_envs
    rollout = ppo.Rollout.empty(cfg.horizon, cfg.num_envs, envs.obs_dim, envs.act_dim, device)
    recent = dict(ret=deque(maxlen=100), success=deque(maxlen=100), steps=deque(maxlen=100))
    obs = envs.reset(seed=cfg.seed + start_iter + dist.rank * distributed.RANK_SEED_STRIDE)

    bar = tqdm(range(start_iter, cfg.iterations), initial=start_iter, total=cfg.iterations,
               disable=not (cfg.progress and dist.is_main))  # fmt: skip
    for iteration in bar:
        t_start = time.perf_counter()
        obs, term_sums = collect_rollout(model, envs, rollout, obs, cfg.horizon, cfg.gamma, cfg.bootstrap_timeouts,
                                         recent, device)  # fmt: skip
        global_step += batch_size * dist.world_size
        t_collect = time.perf_counter() - t_start

        # ------------------------------------------------------------- advantages
        with torch.no_grad():
            next_value = model.value(obs)
        advantages, returns = ppo.compute_gae(
            rollout.rewards, rollout.values, rollout.dones, next_value, cfg.gamma, cfg.gae_lambda
        )
        b = rollout.flat(advantages, returns)

        # ------------------------------------------------------------- PPO update
        it = iteration + 1
        if update_hook is not None:
            update_hook("before", it, model, b)
        lr, stats = ppo_update(model, optimizer, b, cfg, lr, dist)
        if update_hook is not None:
            update_hook("after", it, model, b)
        t_iter = time.perf_counter() - t_start

        scalars = _iteration_scalars(cfg, model, rollout, stats, term_sums, recent, lr, global_step,
                                     batch_size * dist.world_size / t_iter, batch_size / max(t_collect, 1e-9), t_iter)
        if logger is not None:
            logger.log(scalars, it)
        bar.set_postfix(
            ret=f"{scalars.get('charts/episode_return', float('nan')):.1f}",
            sr=f"{scalars.get('charts/success_rate', float('nan')):.2f}",
            kl=f"{scalars['losses/kl']:.4f}",
            fps=f"{scalars['charts/fps']:.0f}",
        )

        # ------------------------------------------------------------- evaluate, checkpoint (rank 0)
        last = it == cfg.iterations
        eval_metrics = None
        due_eval = cfg.eval_episodes > 0 and ((cfg.eval_every > 0 and it % cfg.eval_every == 0) or last)
        if due_eval and dist.is_main:
            eval_metrics = selection_metrics(evaluate_task(eval_task, StatePolicy(model, device), eval_cfg))
            model.train()
            logger.log({f"eval/{k}": v for k, v in eval_metrics.items()}, it)
            if is_better(eval_metrics, best_eval):
                best_eval = dict(eval_metrics, iteration=it)
                atomic_save(checkpoint(it, eval_metrics), best_path)
        if last or (cfg.checkpoint_every > 0 and it % cfg.checkpoint_every == 0):
            rngs = dist.gather_objects(rng_state()) if dist.enabled else None  # (a collective: every rank)
            if not dist.is_main:
                continue
            atomic_save(checkpoint(it, eval_metrics, rngs), latest_path)
            if cfg.keep_checkpoints > 0:
                atomic_copy(latest_path, ckpt_dir / f"iter_{it:06d}.pt")
                for old in sorted(ckpt_dir.glob("iter_*.pt"))[: -cfg.keep_checkpoints]:
                    old.unlink()
    bar.close()

    if dist.is_main:
        if not latest_path.exists():  # zero iterations requested: still leave a loadable checkpoint
            atomic_save(checkpoint(start_iter), latest_path)
        if not best_path.exists():  # no evaluation ran: the final policy is the best we know
            atomic_copy(latest_path, best_path)
        logger.close()
    dist.barrier()  # the other ranks return once rank 0's files are in place
    envs.close()
    return TrainResult(run_dir, latest_path, best_path, max(start_iter, cfg.iterations), best_eval)


def _start_model(cfg: PPOConfig, envs, resumed: dict | None, warm: dict | None, dist: Dist, device):
    """The network and its optimizer: restored from ``resumed``, warm-started from ``warm`` or fresh. Returns them
    and the run's progress ``(lr, start_iter, global_step, best_eval)``."""
    model = ActorCritic(
        envs.obs_dim, envs.act_dim, cfg.actor_hidden, cfg.critic_hidden, cfg.init_std, cfg.normalize_obs,
        cfg.obs_norm_clip,
    ).to(device)  # fmt: skip
    optimizer = make_adam(model.parameters(), cfg.learning_rate)
    if resumed is not None:
        model.load_state_dict(resumed["model"])
        optimizer.load_state_dict(resumed["optimizer"])
        set_rng_state(resumed_rng(resumed, dist, cfg.seed))
        return model, optimizer, (resumed["lr"], resumed["iteration"], resumed["global_step"], resumed.get("best"))
    if warm is not None:
        apply_warm_start(model, warm, cfg.init_from, envs.obs_dim, envs.act_dim)
    dist.broadcast_module(model)  # (identical already: same seed; this makes it certain)
    if dist.rank > 0:  # each rank samples its own actions; rank 0 keeps a 1-process run's stream
        seed_everything(cfg.seed + dist.rank)
    return model, optimizer, (cfg.learning_rate, 0, 0, None)


def collect_rollout(model: ActorCritic, envs, rollout, obs, horizon: int, gamma: float, bootstrap: bool,
                    recent: dict, device):  # fmt: skip
    """Fill ``rollout`` with ``horizon`` steps of the current policy from ``obs`` (time-outs bootstrapped with
    ``gamma`` where ``bootstrap``); finished episodes' return, success and steps are appended to ``recent``'s
    ``ret`` / ``success`` / ``steps``. Returns the last observation and the sums over the steps of each reward
    term's mean."""
    term_sums: dict[str, torch.Tensor] = defaultdict(lambda: torch.zeros((), device=device))
    for t in range(horizon):
        with torch.no_grad():
            pi = model.distribution(obs)
            action = pi.sample()
            value = model.value(obs)
        step = envs.step(action.clamp(envs.action_low, envs.action_high))
        reward = step.reward
        if bootstrap and step.final_obs is not None:
            timeout = (step.truncated & ~step.terminated).float()
            with torch.no_grad():
                reward = reward + gamma * model.value(step.final_obs) * timeout
        rollout.obs[t], rollout.actions[t], rollout.values[t] = obs, action, value
        rollout.logp[t] = pi.log_prob(action).sum(-1)
        rollout.mu[t], rollout.std[t] = pi.mean, pi.stddev
        rollout.rewards[t] = reward
        rollout.dones[t] = (step.terminated | step.truncated).float()
        for name, v in step.reward_terms.items():
            term_sums[name] += v.float().mean()
        if step.episodes is not None:
            recent["ret"].extend(step.episodes["return"].tolist())
            recent["success"].extend(step.episodes["success"].float().tolist())
            recent["steps"].extend(step.episodes["steps"].tolist())
        obs = step.obs
    return obs, term_sums


def _iteration_scalars(cfg: PPOConfig, model: ActorCritic, rollout, stats: dict, term_sums: dict, recent: dict,
                       lr: float, global_step: int, fps: float, collect_fps: float, t_iter: float) -> dict:
    """One iteration's TensorBoard scalars: losses, reward terms, charts and the recent episodes' means."""
    scalars = {f"losses/{k}": float(np.mean(v)) for k, v in stats.items()}
    scalars.update({f"reward_terms/{k}": (v / cfg.horizon).item() for k, v in term_sums.items()})
    scalars.update({
        "charts/learning_rate": lr,
        "charts/action_std": model.log_std.exp().mean().item(),
        "charts/step_reward": rollout.rewards.mean().item(),
        "charts/fps": fps,
        "charts/collect_fps": collect_fps,
        "charts/iteration_seconds": t_iter,
        "charts/global_step": global_step,
    })  # fmt: skip
    if recent["ret"]:  # (under torchrun: the episodes of rank 0's envs)
        scalars["charts/episode_return"] = float(np.mean(recent["ret"]))
        scalars["charts/success_rate"] = float(np.mean(recent["success"]))
        scalars["charts/avg_steps"] = float(np.mean(recent["steps"]))
    return scalars


def ppo_update(model: ActorCritic, optimizer, b: dict, cfg: PPOConfig, lr: float, dist: Dist = SINGLE):
    """One iteration's update on the flat batch ``b`` (:meth:`ppo.Rollout.flat`): ``update_epochs``
    epochs over ``num_minibatches`` shuffled minibatches of the clipped PPO loss (adaptive lr from
    each minibatch's KL), then the observation normaliser's update. Returns (lr, per-loss lists).

    Under ``torch.distributed`` (``dist``) each rank passes its own batch; gradients, the KL and the
    advantage normalisation are taken over all ranks' minibatches together and the normaliser
    sees every rank's observations, so the step equals one process's on the concatenated batch."""
    batch_size = b["obs"].shape[0]
    minibatch_size = batch_size // cfg.num_minibatches
    params = list(model.parameters())
    stats = defaultdict(list)
    for _epoch in range(cfg.update_epochs):
        perm = torch.randperm(batch_size, device=b["obs"].device)
        for start in range(0, minibatch_size * cfg.num_minibatches, minibatch_size):
            idx = perm[start : start + minibatch_size]
            dist_new = model.distribution(b["obs"][idx])
            new_logp = dist_new.log_prob(b["actions"][idx]).sum(-1)
            with torch.no_grad():
                kl = ppo.gaussian_kl(b["mu"][idx], b["std"][idx], dist_new.mean, dist_new.stddev).mean().item()
            kl = dist.mean(kl)
            if cfg.lr_schedule == "adaptive":
                lr = ppo.adapt_learning_rate(lr, kl, cfg.target_kl, cfg.lr_factor, cfg.lr_min, cfg.lr_max)
                for group in optimizer.param_groups:
                    group["lr"] = lr
            adv = b["advantages"][idx]
            if cfg.normalize_advantages:
                adv = dist.normalize(adv)
            pg_loss, clip_frac = ppo.clipped_policy_loss(new_logp, b["logp"][idx], adv, cfg.clip_coef)
            v_loss = ppo.value_loss(
                model.value(b["obs"][idx]), b["returns"][idx], b["values"][idx] if cfg.value_clip else None,
                cfg.clip_coef if cfg.value_clip else None,
            )  # fmt: skip
            entropy = dist_new.entropy().sum(-1).mean()
            loss = pg_loss + cfg.value_coef * v_loss - cfg.entropy_coef * entropy
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            dist.average_gradients(params)
            grad_norm = torch.nn.utils.clip_grad_norm_(params, cfg.max_grad_norm)
            optimizer.step()
            for k, v in dict(policy=pg_loss, value=v_loss, entropy=entropy, clip_frac=clip_frac).items():
                stats[k].append(v.item())
            stats["kl"].append(kl)
            stats["grad_norm"].append(float(grad_norm))
    if cfg.normalize_obs:
        model.obs_rms.update(dist.gather_cat(b["obs"]))
    return lr, stats
