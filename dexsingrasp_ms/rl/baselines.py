"""The paper's two RL baselines, train then evaluate (CLIs: ``baselines/grasp_reward_only.py``,
``baselines/multi_stage.py``).

* **GraspReward-Only**: PPO on the single-object task with the singulation reward term off
  (``reward_config={"singulation": False}``), evaluated on D-n and R-n.
* **Multi-Stage**: a pure-singulation policy (``reward_config={"objective": "singulation"}``, best
  checkpoint chosen by ``singulation_success``) followed by the single-object grasp policy, switched
  per env once the mean target-neighbour distance exceeds 0.16 m (:class:`MultiStagePolicy`).

Defaults are CPU smoke budgets (a few iterations, a few evaluation episodes); the paper's budgets
are in each config's help. Evaluation on R-n uses the held-out ``split="test"`` arrangements; the
R-n tasks are skipped with a notice while the arrangement data file is missing.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field, replace
from pathlib import Path

from dexsingrasp_ms.rl.config import PPOConfig
from dexsingrasp_ms.rl.curriculum import RANDOM_DATA, random_data_available
from dexsingrasp_ms.rl.evaluation import rollout_metrics
from dexsingrasp_ms.rl.multi_stage import MultiStagePolicy
from dexsingrasp_ms.rl.policy import load_policy

EVAL_TASKS = ("D4", "D6", "D8", "R4", "R6", "R8")
SMOKE = dict(iterations=2, eval_every=0, eval_episodes=1, checkpoint_every=50)


def smoke_ppo(**overrides) -> PPOConfig:
    """A PPOConfig with the CPU smoke budget (2 iterations, 1 evaluation episode at the end)."""
    return PPOConfig(**dict(SMOKE, **overrides))


def merge_env_kwargs(cfg: PPOConfig, **reward_config) -> PPOConfig:
    """``cfg`` with ``reward_config`` entries forced into its env kwargs."""
    kwargs = cfg.env_kwargs_dict()
    kwargs["reward_config"] = dict(kwargs.get("reward_config", {}), **reward_config)
    return replace(cfg, env_kwargs=json.dumps(kwargs))


@dataclass
class EvalConfig:
    tasks: tuple[str, ...] = EVAL_TASKS
    """tasks (suffixes) to evaluate on"""
    episodes: int = 2
    """episodes per task (the paper: 100)"""
    seed: int = 0
    """seed of the first episode (fixed, so methods see the same episodes)"""
    num_envs: int = 1
    """parallel eval envs (on physx_cuda e.g. 100)"""
    sim_backend: str = "physx_cpu"
    device: str = "cpu"
    """torch device of the evaluated policies"""
    max_episode_steps: int | None = None
    """episode limit override (None: the task's 300; only for quick checks)"""


def evaluate_tasks(policy, cfg: EvalConfig) -> dict[str, dict]:
    """SR / AS of ``policy`` on each task; R-n tasks are skipped (with a notice) if their data is missing."""
    results = {}
    for task in cfg.tasks:
        kwargs = dict(num_envs=cfg.num_envs, sim_backend=cfg.sim_backend)
        if cfg.max_episode_steps is not None:
            kwargs["max_episode_steps"] = cfg.max_episode_steps
        if task.startswith("R"):
            if not random_data_available():
                print(f"[baseline] skipping {task}: random arrangements missing ({RANDOM_DATA})")
                continue
            kwargs["split"] = "test"
        results[task] = rollout_metrics(f"DexSinGrasp-{task}", policy, cfg.episodes, cfg.seed, kwargs)
        print(f"[baseline] {task}: SR {100 * results[task]['success_rate']:.0f}%  AS {results[task]['avg_steps']:.0f}")
    return results


def format_table(name: str, results: dict[str, dict]) -> str:
    """A markdown row block: SR (%) and AS per task, plus their averages."""
    tasks = list(results)
    if not tasks:
        return f"{name}: no task evaluated"
    sr = [100 * results[t]["success_rate"] for t in tasks]
    avg_steps = [results[t]["avg_steps"] for t in tasks]
    head = "| method | " + " | ".join(f"SR {t}" for t in tasks) + " | SR avg | " + " | ".join(f"AS {t}" for t in tasks)
    head += " | AS avg |"
    row = f"| {name} | " + " | ".join(f"{v:.0f}" for v in sr) + f" | {sum(sr) / len(sr):.0f} | "
    row += " | ".join(f"{v:.0f}" for v in avg_steps) + f" | {sum(avg_steps) / len(avg_steps):.0f} |"
    return "\n".join([head, "|" + "---|" * (head.count("|") - 1), row])


def _write_results(run_dir: Path, name: str, results: dict, extra: dict) -> Path:
    run_dir.mkdir(parents=True, exist_ok=True)
    path = run_dir / "results.json"
    path.write_text(json.dumps(dict(method=name, results=results, **extra), indent=2))
    table = format_table(name, results)
    (run_dir / "results.md").write_text(table + "\n")
    print(table)
    return path


def _train_or_reuse(cfg: PPOConfig, checkpoint: str | None, train_fn) -> str:
    if checkpoint:
        return checkpoint
    if train_fn is None:
        from dexsingrasp_ms.rl.trainer import train as train_fn
    return str(train_fn(cfg).best)


# ------------------------------------------------------------------------------ GraspReward-Only
@dataclass
class GraspRewardOnlyConfig:
    """GraspReward-Only baseline: PPO on DexSinGrasp-SO with the singulation reward off, evaluated
    on D-n and R-n. Defaults are a CPU smoke budget. The paper's budget: 10k iterations x 1000+ envs,
    100 evaluation episodes per task, e.g.
    --ppo.iterations 10000 --ppo.num-envs 4096 --ppo.sim-backend physx_cuda --ppo.eval-every 100
    --ppo.eval-episodes 100 --eval.episodes 100 --eval.num-envs 100 --eval.sim-backend physx_cuda --eval.device cuda
    """

    run_dir: str = "runs/baselines/grasp_reward_only"
    checkpoint: str | None = None
    """skip training and evaluate this checkpoint"""
    ppo: PPOConfig = field(default_factory=lambda: smoke_ppo(env_id="DexSinGrasp-SO"))
    """training (env_id and reward_config.singulation are forced: SO, False)"""
    eval: EvalConfig = field(default_factory=EvalConfig)


def run_grasp_reward_only(cfg: GraspRewardOnlyConfig, train_fn=None) -> dict:
    run_dir = Path(cfg.run_dir)
    ppo_cfg = merge_env_kwargs(
        replace(cfg.ppo, env_id="DexSinGrasp-SO", run_dir=str(run_dir / "train")), singulation=False
    )
    best = _train_or_reuse(ppo_cfg, cfg.checkpoint, train_fn)
    results = evaluate_tasks(load_policy(best, device=cfg.eval.device), cfg.eval)
    _write_results(run_dir, "GraspReward-Only", results, dict(checkpoint=best))
    return dict(checkpoint=best, results=results)


# ------------------------------------------------------------------------------ Multi-Stage
@dataclass
class MultiStageConfig:
    """Multi-Stage baseline: a singulation policy (reward objective "singulation"), then the
    single-object grasp policy (SO, singulation reward off), switched when the mean target-neighbour
    distance exceeds --threshold. Defaults are a CPU smoke budget. The paper's budget: 10k iterations
    x 1000+ envs for each policy, 100 evaluation episodes per task, e.g.
    --sing.iterations 10000 --sing.num-envs 4096 --sing.sim-backend physx_cuda --sing.eval-every 100
    --sing.eval-episodes 100 (the same for --grasp.*) --eval.episodes 100 --eval.num-envs 100
    --eval.sim-backend physx_cuda --eval.device cuda. A trained GraspReward-Only checkpoint can serve
    as the grasp policy: --grasp-checkpoint runs/baselines/grasp_reward_only/train/checkpoints/best.pt
    """

    run_dir: str = "runs/baselines/multi_stage"
    threshold: float = 0.16
    """switch to grasping when the mean target-neighbour centre distance exceeds this (m)"""
    sing_checkpoint: str | None = None
    """skip training the singulation policy; use this checkpoint"""
    grasp_checkpoint: str | None = None
    """skip training the grasp policy; use this checkpoint"""
    sing: PPOConfig = field(
        default_factory=lambda: smoke_ppo(env_id="DexSinGrasp-D8", eval_success_key="singulation_success")
    )
    """singulation-policy training (reward_config.objective is forced to "singulation")"""
    grasp: PPOConfig = field(default_factory=lambda: smoke_ppo(env_id="DexSinGrasp-SO"))
    """grasp-policy training (env_id and reward_config.singulation are forced: SO, False)"""
    eval: EvalConfig = field(default_factory=EvalConfig)


def run_multi_stage(cfg: MultiStageConfig, train_fn=None) -> dict:
    run_dir = Path(cfg.run_dir)
    sing_cfg = merge_env_kwargs(replace(cfg.sing, run_dir=str(run_dir / "singulation")), objective="singulation")
    grasp_cfg = merge_env_kwargs(
        replace(cfg.grasp, env_id="DexSinGrasp-SO", run_dir=str(run_dir / "grasp")), singulation=False
    )
    sing_best = _train_or_reuse(sing_cfg, cfg.sing_checkpoint, train_fn)
    grasp_best = _train_or_reuse(grasp_cfg, cfg.grasp_checkpoint, train_fn)
    policy = MultiStagePolicy(
        load_policy(sing_best, device=cfg.eval.device), load_policy(grasp_best, device=cfg.eval.device), cfg.threshold
    )
    results = evaluate_tasks(policy, cfg.eval)
    extra = dict(singulation_checkpoint=sing_best, grasp_checkpoint=grasp_best, threshold=cfg.threshold)
    _write_results(run_dir, "Multi-Stage", results, extra)
    return dict(extra, results=results)
