"""The paper's two RL baselines, train then evaluate (CLIs: ``baselines/grasp_reward_only.py``,
``baselines/multi_stage.py``).

* **GraspReward-Only**: a policy trained on the single-object task only, with the singulation reward
  term off (``reward_config={"singulation": False}``), evaluated on D-n and R-n. Default trainer: the
  CPU teacher trainer (:mod:`dexsingrasp_ms.rl.teacher`) with the curriculum's SO-stage budget, whose
  expert on SO has no neighbours to tip, so it demonstrates grasps only; ``--algo ppo``: our PPO.
* **Multi-Stage**: a pure-singulation policy (``reward_config={"objective": "singulation"}``, best
  checkpoint chosen by ``singulation_success``) followed by the single-object grasp policy, switched
  per env once the mean target-neighbour distance exceeds 0.16 m (:class:`MultiStagePolicy`). Either
  stage may be a policy spec instead of a training (``--sing-spec scripted-singulation``: the
  scripted controller's tipping stages; ``--grasp-checkpoint checkpoints/teacher_SO.pt``).

Defaults: GraspReward-Only trains and evaluates a meaningful CPU row (~12 min of training and
~5 min of evaluation on 2 cores, 20 episodes per task); Multi-Stage's default evaluates the
scripted singulation stages with the shipped SO teacher (no training, ~5 min); the PPO paths
default to smoke budgets, and the paper's budgets are in each config's help. Evaluation is the
one of ``scripts/evaluate.py`` (:func:`dexsingrasp_ms.eval.runner.evaluate`: seeds from 0, scene
rebuilt per episode on the CPU, ``split="test"`` arrangements on R-n), so a baseline's row is
comparable with every other table row; the R-n tasks are skipped with a notice while the
arrangement data file is missing.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Literal

from dexsingrasp_ms.eval.report import write_reports
from dexsingrasp_ms.eval.runner import EvalConfig, evaluate
from dexsingrasp_ms.io_utils import write_json_atomic
from dexsingrasp_ms.policies.multi_stage import MultiStagePolicy
from dexsingrasp_ms.policies.state_policy import load_policy
from dexsingrasp_ms.rl.config import PPOConfig
from dexsingrasp_ms.rl.teacher import TeacherConfig
from dexsingrasp_ms.tasks import DENSE_TASKS, RANDOM_TASKS

EVAL_TASKS = (*DENSE_TASKS, *RANDOM_TASKS)
SMOKE = dict(iterations=2, eval_every=0, eval_episodes=1, checkpoint_every=50)


def smoke_ppo(**overrides) -> PPOConfig:
    """A PPOConfig with the CPU smoke budget (2 iterations, 1 evaluation episode at the end)."""
    return PPOConfig(**dict(SMOKE, **overrides))


def merge_env_kwargs(cfg: PPOConfig | TeacherConfig, **reward_config) -> PPOConfig | TeacherConfig:
    """``cfg`` (PPO or teacher-trainer settings) with ``reward_config`` entries forced into its env kwargs."""
    kwargs = cfg.env_kwargs_dict()
    kwargs["reward_config"] = dict(kwargs.get("reward_config", {}), **reward_config)
    return replace(cfg, env_kwargs=json.dumps(kwargs))


def baseline_eval(episodes: int = 20) -> EvalConfig:
    """The baselines' evaluation: the evaluator of ``scripts/evaluate.py`` (test seeds from 0, test
    arrangements for R-n), ``episodes`` per task (default 20, a CPU row; the paper: 100)."""
    return EvalConfig(episodes=episodes, progress=False)


def evaluate_baseline(name: str, policy, tasks: tuple[str, ...], cfg: EvalConfig, run_dir: Path, extra: dict) -> dict:
    """Evaluate ``policy`` on ``tasks`` with the shared evaluator; writes ``run_dir/eval/<task>.json``,
    ``run_dir/results.json`` (the evaluator's run record plus ``extra``) and ``run_dir/table.{md,csv,png}``
    (the paper's layout, the same writer as ``scripts/evaluate.py``). Returns the run record; tasks that
    cannot run here (missing random arrangements) are listed under ``skipped``."""
    run = evaluate(policy, tasks, cfg, method=name, out_dir=str(run_dir / "eval"), log=print)
    run.update(extra)
    write_json_atomic(run_dir / "results.json", run)
    paths = write_reports([run], str(run_dir), title=name)
    print(Path(paths["markdown"]).read_text())
    from dexsingrasp_ms.eval.paper import paper_numbers

    for line in paper_numbers(name, run["tasks"]):  # where this row lands beside the paper's
        print(f"[{name}] ours (paper), {line}")
    return run


def _train_or_reuse(cfg: PPOConfig | TeacherConfig, checkpoint: str | None, train_fn) -> str:
    """``checkpoint`` if given, else the best checkpoint of a training of ``cfg`` (``train_fn``, default
    the trainer its type names: PPO or the CPU teacher trainer)."""
    if checkpoint:
        return checkpoint
    if train_fn is None and isinstance(cfg, TeacherConfig):
        from dexsingrasp_ms.rl.teacher import train_teacher as train_fn
    elif train_fn is None:
        from dexsingrasp_ms.rl.trainer import train as train_fn
    return str(train_fn(cfg).best)


# ------------------------------------------------------------------------------ GraspReward-Only
@dataclass
class GraspRewardOnlyConfig:
    """GraspReward-Only baseline: a policy trained on DexSinGrasp-SO only with the singulation reward off,
    evaluated on D-n and R-n. Default: the CPU teacher trainer with the curriculum's SO-stage budget
    (~12 min on 2 cores; its expert demonstrates grasps only: SO has no neighbours), then 20 episodes
    per task. --algo ppo trains our PPO instead (a smoke budget by default; the paper's: 10k
    iterations x 1000+ envs, 100 evaluation episodes per task, e.g.
    --ppo.iterations 10000 --ppo.num-envs 4096 --ppo.sim-backend physx_cuda --ppo.eval-every 100
    --ppo.eval-episodes 100 --eval.episodes 100 --eval.num-envs 100 --eval.sim-backend physx_cuda --eval.device cuda).
    """

    run_dir: str = "runs/baselines/grasp_reward_only"
    checkpoint: str | None = None
    """skip training and evaluate this checkpoint (e.g. checkpoints/teacher_SO.pt, made by the same trainer)"""
    algo: Literal["teacher", "ppo"] = "teacher"
    """trainer: the CPU teacher trainer (--teacher.*) or our PPO (--ppo.*)"""
    teacher: TeacherConfig = field(default_factory=lambda: TeacherConfig(env_id="DexSinGrasp-SO", workers=2))
    """teacher training (env_id and reward_config.singulation are forced: SO, False; 2 rollout worker
    processes, as on a 2-core machine)"""
    ppo: PPOConfig = field(default_factory=lambda: smoke_ppo(env_id="DexSinGrasp-SO"))
    """PPO training (env_id and reward_config.singulation are forced: SO, False)"""
    tasks: tuple[str, ...] = EVAL_TASKS
    """tasks to evaluate on"""
    eval: EvalConfig = field(default_factory=baseline_eval)


def run_grasp_reward_only(cfg: GraspRewardOnlyConfig, train_fn=None) -> dict:
    run_dir = Path(cfg.run_dir)
    train_cfg = cfg.teacher if cfg.algo == "teacher" else cfg.ppo
    train_cfg = merge_env_kwargs(
        replace(train_cfg, env_id="DexSinGrasp-SO", run_dir=str(run_dir / "train")), singulation=False
    )
    best = _train_or_reuse(train_cfg, cfg.checkpoint, train_fn)
    policy = load_policy(best, device=cfg.eval.device)
    run = evaluate_baseline("GraspReward-Only", policy, cfg.tasks, cfg.eval, run_dir, dict(checkpoint=best))
    return dict(checkpoint=best, results=run["tasks"], skipped=run["skipped"])


# ------------------------------------------------------------------------------ Multi-Stage
@dataclass
class MultiStageConfig:
    """Multi-Stage baseline: a singulation policy (reward objective "singulation"), then the
    single-object grasp policy (SO, singulation reward off), switched when the mean target-neighbour
    distance exceeds --threshold. Default: no training; the scripted controller's tipping stages and
    the shipped SO teacher, 20 episodes per task (~5 min). To train both with PPO: --sing-spec None
    --grasp-checkpoint None (a smoke budget by default). The paper's budget: 10k iterations
    x 1000+ envs for each policy, 100 evaluation episodes per task, e.g.
    --sing.iterations 10000 --sing.num-envs 4096 --sing.sim-backend physx_cuda --sing.eval-every 100
    --sing.eval-episodes 100 (the same for --grasp.*) --eval.episodes 100 --eval.num-envs 100
    --eval.sim-backend physx_cuda --eval.device cuda. A trained GraspReward-Only checkpoint can serve
    as the grasp policy: --grasp-checkpoint runs/baselines/grasp_reward_only/train/checkpoints/best.pt
    """

    run_dir: str = "runs/baselines/multi_stage"
    threshold: float = 0.16
    """switch to grasping when the mean target-neighbour centre distance exceeds this (m)"""
    sing_spec: str | None = "scripted-singulation"
    """the singulation stage as a policy spec (scripts/evaluate.py's vocabulary; default: the scripted
    controller's tipping stages); None: train it (--sing.*) or use --sing-checkpoint"""
    sing_checkpoint: str | None = None
    """skip training the singulation policy; use this checkpoint (with --sing-spec None)"""
    grasp_checkpoint: str | None = "checkpoints/teacher_SO.pt"
    """the grasp policy's checkpoint (default: the shipped SO teacher, the GraspReward-Only policy);
    None: train it (--grasp.*)"""
    sing: PPOConfig = field(
        default_factory=lambda: smoke_ppo(env_id="DexSinGrasp-D8", eval_success_key="singulation_success")
    )
    """singulation-policy training (reward_config.objective is forced to "singulation")"""
    grasp: PPOConfig = field(default_factory=lambda: smoke_ppo(env_id="DexSinGrasp-SO"))
    """grasp-policy training (env_id and reward_config.singulation are forced: SO, False)"""
    tasks: tuple[str, ...] = EVAL_TASKS
    """tasks to evaluate on"""
    eval: EvalConfig = field(default_factory=baseline_eval)


def run_multi_stage(cfg: MultiStageConfig, train_fn=None) -> dict:
    run_dir = Path(cfg.run_dir)
    sing_cfg = merge_env_kwargs(replace(cfg.sing, run_dir=str(run_dir / "singulation")), objective="singulation")
    grasp_cfg = merge_env_kwargs(
        replace(cfg.grasp, env_id="DexSinGrasp-SO", run_dir=str(run_dir / "grasp")), singulation=False
    )
    if cfg.sing_spec:
        from dexsingrasp_ms.policies.specs import make_policy

        sing_best, sing_policy = cfg.sing_spec, make_policy(cfg.sing_spec, cfg.eval.num_envs, device=cfg.eval.device)
    else:
        sing_best = _train_or_reuse(sing_cfg, cfg.sing_checkpoint, train_fn)
        sing_policy = load_policy(sing_best, device=cfg.eval.device)
    grasp_best = _train_or_reuse(grasp_cfg, cfg.grasp_checkpoint, train_fn)
    policy = MultiStagePolicy(sing_policy, load_policy(grasp_best, device=cfg.eval.device), cfg.threshold)
    extra = dict(singulation_checkpoint=sing_best, grasp_checkpoint=grasp_best, threshold=cfg.threshold)
    run = evaluate_baseline("Multi-Stage", policy, cfg.tasks, cfg.eval, run_dir, extra)
    return dict(extra, results=run["tasks"], skipped=run["skipped"])
