"""Seeded SR / AS evaluation of any policy on the DexSinGrasp tasks.

* **SR**: percentage of episodes whose target reached the goal (``info["success"]``, latched).
* **AS**: mean over episodes of the first success step (``info["first_success_step"]``); a failed
  episode counts as the episode limit (300 steps).

Episode ``i`` of a task is reset with seed ``seed_offset + i``. With ``num_envs > 1`` episodes run in
rounds of ``num_envs`` parallel envs (``reset(seed=[...])``, one seed per env; surplus envs of the
last round are ignored); a round stops once all its envs succeeded (success is latched and AS only
needs the first success step). The random (R-n) and irregular tasks use ``split="test"``
arrangements by default.

On the CPU simulator every round is **reconfigured** (the scene rebuilt) by default:
PhysX keeps contact state across a plain reset, so without it an episode's outcome depends on the
episodes run before it, and the same seed can end differently. The GPU simulator is not
reconfigured by default (``reconfigure=True`` forces it).

Every baseline, checkpoint and the scripted controller go through :func:`evaluate_task`, so their
numbers are comparable.
"""

from __future__ import annotations

import math
import os
import sys
import time
from dataclasses import asdict, dataclass, field

import gymnasium as gym
import torch

import dexsingrasp_ms.envs  # noqa: F401  (registers the tasks)
from dexsingrasp_ms import seeds
from dexsingrasp_ms.eval.report import write_json
from dexsingrasp_ms.hand_options import check_env
from dexsingrasp_ms.policies.dexterity import adapt_to_env
from dexsingrasp_ms.tasks import (  # noqa: F401  (re-exported: the eval layer's task vocabulary)
    ALL_TASKS,
    DEFAULT_TASKS,
    PRETTY,
    env_id,
    normalize_task,
    task_unavailable,
    uses_split,
)


@dataclass
class EvalConfig:
    episodes: int = 100
    seed_offset: int = seeds.TEST
    """episode ``i`` uses seed ``seed_offset + i``."""
    num_envs: int = 1
    sim_backend: str = "physx_cpu"
    device: str = "cpu"
    """device of the policy (observations are moved there, actions back to the simulator's)."""
    split: str = "test"
    """arrangement split of the random and irregular tasks."""
    reconfigure: bool | None = None
    """rebuild the scene at every round (None: on the CPU simulator only)."""
    video_episodes: int = 0
    """record videos (ManiSkill's RecordEpisode) of the first this many episodes."""
    video_dir: str | None = None
    progress: bool = True
    env_kwargs: dict = field(default_factory=dict)
    other_hand: bool = False
    """let ``env_kwargs`` move the policy to another hand than its own (a measurement of transfer); off: an env
    whose hand differs from the policy's is refused (:func:`dexsingrasp_ms.hand_options.check_env`)"""
    success_key: str = "success"
    """the info flag whose first True counts as the episode's success (e.g. ``"singulation_success"``
    for a singulation-only policy); AS counts the steps to it"""

    def resolved_reconfigure(self) -> bool:
        if self.reconfigure is not None:
            return bool(self.reconfigure)
        return not _is_gpu(self.sim_backend)


def _is_gpu(sim_backend: str) -> bool:
    return "cuda" in sim_backend or "gpu" in sim_backend


def make_env(task: str, cfg: EvalConfig, render: bool = False, policy_env_kwargs: dict | None = None):
    """The raw batched env (no auto-reset, no wrappers but gymnasium's) an evaluation runs on.

    ``policy_env_kwargs``: env options the policy needs (e.g. the student's point clouds, its palm);
    ``cfg.env_kwargs`` go over them, a dict value (``action_config``, ...) key by key."""
    task = normalize_task(task)
    # sparse: an evaluation reads success only, so the env computes no reward terms
    kwargs = dict(obs_mode="state", num_envs=cfg.num_envs, sim_backend=cfg.sim_backend, reward_mode="sparse")
    kwargs.update(policy_env_kwargs or {})
    needs_cameras = kwargs["obs_mode"] not in ("state", "state_dict", "none")
    if render:
        kwargs["render_mode"] = "rgb_array"
    if (render or needs_cameras) and not torch.cuda.is_available():
        kwargs["render_backend"] = "cpu"
    elif not (render or needs_cameras):
        kwargs["render_backend"] = "none"
    if uses_split(task):
        kwargs["split"] = cfg.split
    for k, v in cfg.env_kwargs.items():  # a dict option (action_config, ...) merges with the policy's key by key
        kwargs[k] = {**kwargs[k], **v} if isinstance(v, dict) and isinstance(kwargs.get(k), dict) else v
    return gym.make(env_id(task), **kwargs)


def _progress(total: int, desc: str, enabled: bool):
    if not enabled:
        return None
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover - tqdm ships with the project's environment
        return None
    return tqdm(total=total, desc=desc, unit="ep", file=sys.stderr, dynamic_ncols=True, leave=True)


def _run_round(env, policy, seeds: list[int], reconfigure: bool, max_steps: int, full: bool, key: str = "success"):
    """One round of ``len(seeds)`` parallel episodes -> first success step per env (-1: failed)."""
    base = env.unwrapped
    n = base.num_envs
    options = dict(reconfigure=True) if reconfigure else {}
    obs, _ = env.reset(seed=seeds if n > 1 else seeds[0], options=options)
    policy.reset()
    first = torch.full((n,), -1, dtype=torch.long)
    sim_device = base.device
    for t in range(max_steps):
        action = torch.as_tensor(policy(obs))
        obs, _, _, _, info = env.step(action.to(sim_device))
        succ = torch.as_tensor(info[key]).reshape(n).cpu().bool()
        if key == "success" and "first_success_step" in info:
            step = torch.as_tensor(info["first_success_step"]).reshape(n).cpu().long()
        else:
            step = torch.full((n,), t + 1, dtype=torch.long)
        first = torch.where((first < 0) & succ, step.clamp(min=1), first)
        if not full and bool((first >= 0).all()):
            break
    return first


def evaluate_task(task: str, policy, cfg: EvalConfig | None = None, method: str | None = None) -> dict:
    """Evaluate ``policy`` (an object with ``reset`` / ``__call__``, or a spec string for
    :func:`~dexsingrasp_ms.policies.specs.make_policy`) on one task; returns the per-task result dict
    (``sr`` in %, ``as`` in steps, per-episode ``seeds`` / ``success`` / ``first_success_step``).

    The caller's torch RNG streams are left as they were (a trainer's resume stays exact)."""
    devices = [torch.cuda.current_device()] if torch.cuda.is_available() else []
    with torch.random.fork_rng(devices=devices), torch.no_grad():
        return _evaluate_task(task, policy, cfg, method)


def selection_metrics(result: dict) -> dict:
    """The trainers' view of an :func:`evaluate_task` result: ``success_rate`` (0..1), ``avg_steps``,
    ``episodes``, ``successes`` (what best-checkpoint selection and the training logs read)."""
    return dict(
        success_rate=result["successes"] / result["episodes"],
        avg_steps=result["as"],
        episodes=result["episodes"],
        successes=result["successes"],
    )


def _evaluate_task(task: str, policy, cfg: EvalConfig | None, method: str | None) -> dict:
    from mani_skill.utils.gym_utils import find_max_episode_steps_value

    cfg = cfg or EvalConfig()
    task = normalize_task(task)
    if cfg.episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {cfg.episodes}")
    if cfg.num_envs < 1:
        raise ValueError(f"num_envs must be >= 1, got {cfg.num_envs}")
    if cfg.num_envs > 1 and not _is_gpu(cfg.sim_backend):
        raise ValueError(
            f"num_envs={cfg.num_envs} needs a GPU simulator (sim_backend='physx_cuda'); ManiSkill's CPU simulator "
            f"({cfg.sim_backend!r}) runs one env per process"
        )
    why = task_unavailable(task)
    if why:
        raise RuntimeError(f"task {task} cannot be evaluated: {why}")
    spec = policy if isinstance(policy, str) else None
    if spec is not None:
        from dexsingrasp_ms.policies.specs import make_policy

        policy = make_policy(spec, cfg.num_envs, device=cfg.device)
    n = cfg.num_envs
    rounds = math.ceil(cfg.episodes / n)
    video_rounds = math.ceil(max(0, cfg.video_episodes) / n) if cfg.video_episodes > 0 else 0
    reconfigure = cfg.resolved_reconfigure()
    firsts: list[torch.Tensor] = []
    bar = _progress(cfg.episodes, f"{method or spec or 'policy'} {PRETTY.get(task, task)}", cfg.progress)
    t0 = time.time()
    env = None
    try:
        for r in range(rounds):
            recording = r < video_rounds
            if env is None or (r == video_rounds and video_rounds > 0):
                if env is not None:
                    env.close()
                env = make_env(task, cfg, render=recording, policy_env_kwargs=getattr(policy, "env_kwargs", None))
                if not cfg.other_hand:
                    check_env(policy, env)
                policy = adapt_to_env(policy, env)  # a 22-D policy on a lower-dexterity hand
                if recording:
                    from mani_skill.utils.wrappers.record import RecordEpisode

                    video_dir = cfg.video_dir or os.path.join("outputs", "eval", "videos")
                    os.makedirs(video_dir, exist_ok=True)
                    env = RecordEpisode(
                        env, video_dir, save_trajectory=False, save_video=True, save_on_reset=False, video_fps=30
                    )
                max_steps = int(find_max_episode_steps_value(env))
            seeds = [cfg.seed_offset + r * n + j for j in range(n)]
            first = _run_round(env, policy, seeds, reconfigure, max_steps, recording, cfg.success_key)
            if recording:
                env.flush_video(name=f"{task}_seed{seeds[0]}" + (f"-{seeds[-1]}" if n > 1 else ""))
            keep = min(n, cfg.episodes - r * n)
            firsts.append(first[:keep])
            if bar is not None:
                done = torch.cat(firsts)
                bar.update(keep)
                bar.set_postfix(SR=f"{100.0 * float((done >= 0).float().mean()):.0f}%")
    finally:
        if bar is not None:
            bar.close()
        if env is not None:
            env.close()
    return task_result(task, torch.cat(firsts), max_steps, cfg, method, spec, time.time() - t0)


def task_result(task: str, first: torch.Tensor, max_steps: int, cfg: EvalConfig, method, spec, wall_s: float) -> dict:
    """The per-task result dict from the first success step of each episode (-1: failed), episode
    ``i`` having seed ``cfg.seed_offset + i`` (the one place SR and AS are computed)."""
    first = torch.as_tensor(first, dtype=torch.long).reshape(-1)
    ok = first >= 0
    steps = torch.where(ok, first, torch.full_like(first, max_steps))
    return dict(
        task=task,
        env_id=env_id(task),
        method=method,
        policy=spec,
        episodes=int(first.numel()),
        successes=int(ok.sum()),
        sr=100.0 * int(ok.sum()) / int(ok.numel()),
        **{"as": float(steps.double().mean())},
        max_episode_steps=max_steps,
        seeds=[cfg.seed_offset + i for i in range(int(first.numel()))],
        success=[bool(x) for x in ok.tolist()],
        first_success_step=[int(x) for x in first.tolist()],
        split=cfg.split if uses_split(task) else None,
        num_envs=cfg.num_envs,
        sim_backend=cfg.sim_backend,
        reconfigure=cfg.resolved_reconfigure(),
        wall_time_s=round(wall_s, 2),
        success_key=cfg.success_key,
    )


def evaluate(
    policy,
    tasks=DEFAULT_TASKS,
    cfg: EvalConfig | None = None,
    method: str | None = None,
    out_dir: str | None = None,
    log=print,
) -> dict:
    """Evaluate one policy (spec string or object) on several tasks; tasks that cannot run here
    (e.g. missing random arrangements) are skipped and listed under ``skipped``. With ``out_dir``
    each task's result is written to ``out_dir/<task>.json`` as soon as it is done and the whole
    run to ``out_dir/results.json`` (atomically)."""
    from dexsingrasp_ms.policies.specs import make_policy, policy_label

    cfg = cfg or EvalConfig()
    spec = policy if isinstance(policy, str) else None
    method = method or (policy_label(spec) if spec else type(policy).__name__)
    if spec is not None:  # fail on a bad spec before any env is built
        policy = make_policy(spec, cfg.num_envs, device=cfg.device)
    run, runnable = new_run(method, spec, tasks, cfg, log)
    for task in runnable:
        task_cfg = cfg
        if cfg.video_episodes and cfg.video_dir is None and out_dir is not None:
            task_cfg = EvalConfig(**{**asdict(cfg), "video_dir": os.path.join(out_dir, "videos")})
        add_task_result(run, evaluate_task(task, policy, task_cfg, method=method), out_dir, log)
    if out_dir is not None:
        write_json(os.path.join(out_dir, "results.json"), run)
    return run


def new_run(method: str, spec: str | None, tasks, cfg: EvalConfig, log=print) -> tuple[dict, list[str]]:
    """An empty run record of one policy, and the tasks of ``tasks`` that can run here (the others
    are listed under ``run["skipped"]`` with the reason)."""
    run = dict(method=method, policy=spec, created=time.strftime("%Y-%m-%dT%H:%M:%S"), config=_cfg_dict(cfg))
    run["tasks"], run["skipped"] = {}, {}
    runnable = []
    for task in [normalize_task(t) for t in tasks]:
        why = task_unavailable(task)
        if why:
            run["skipped"][task] = why
            if log:
                log(f"[evaluate] skipping {task}: {why}")
        else:
            runnable.append(task)
    return run, runnable


def add_task_result(run: dict, res: dict, out_dir: str | None = None, log=print) -> None:
    """Put one task's result into ``run`` (and, with ``out_dir``, write ``<task>.json`` and the
    run's ``results.json`` so far, atomically)."""
    res["policy"] = run["policy"]
    run["tasks"][res["task"]] = res
    if log:
        log(f"[evaluate] {run['method']} {PRETTY.get(res['task'], res['task'])}: SR {res['sr']:.1f}%  "
            f"AS {res['as']:.1f}  ({res['successes']}/{res['episodes']}, {res['wall_time_s']:.0f} s)")  # fmt: skip
    if out_dir is not None:
        write_json(os.path.join(out_dir, f"{res['task']}.json"), res)
        write_json(os.path.join(out_dir, "results.json"), run)


def _cfg_dict(cfg: EvalConfig) -> dict:
    d = asdict(cfg)
    d["reconfigure"] = cfg.resolved_reconfigure()
    return d
