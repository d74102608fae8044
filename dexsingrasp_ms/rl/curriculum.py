"""Clutter-arrangement curriculum: train stage after stage, each warm-started from the previous
stage's best checkpoint, and keep the D-8 and R-8 policies as the teachers.

Trainers (``--algo``): ``ppo`` (our PPO, :mod:`dexsingrasp_ms.rl.trainer`; the stage budget is
``--iterations``) or ``teacher`` (the CPU teacher trainer, :mod:`dexsingrasp_ms.rl.teacher`:
demonstrations and DAgger rounds; its settings are ``--teacher.*`` and ``--stage-iterations`` overrides
a stage's DAgger ``rounds``).

Orders (``--order``), for the paper's curriculum table:

* ``dense-to-random`` (the paper's): SO -> D-4 -> D-6 -> D-8 -> R-4 -> R-6 -> R-8
* ``random-to-dense``: SO -> R-4 -> R-6 -> R-8 -> D-4 -> D-6 -> D-8
* ``scratch``: D-4, D-6, D-8, R-4, R-6, R-8, each trained from scratch

Layout of ``run_dir``::

    curriculum_state.json   progress (written atomically after every stage)
    00_SO/ 01_D4/ ...       one PPO run per stage (see dexsingrasp_ms.rl.trainer)
    teacher_D8.pt           copy of the D-8 stage's best.pt
    teacher_R8.pt           copy of the R-8 stage's best.pt
    teacher_<STAGE>.pt      with ``--algo teacher``: a copy of every stage's best.pt

Running the same command again after an interruption skips the finished stages and resumes the
interrupted one from its ``checkpoints/latest.pt`` (iteration, optimizer, lr, RNG).
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Literal

from dexsingrasp_ms.io_utils import write_json_atomic
from dexsingrasp_ms.policies.checkpoint import atomic_copy
from dexsingrasp_ms.rl.config import PPOConfig
from dexsingrasp_ms.rl.teacher import TeacherConfig
from dexsingrasp_ms.tasks import CUBOID_TASKS, DENSE_TASKS, RANDOM_TASKS, TASK_SPECS, random_data_available  # noqa: F401

ORDERS: dict[str, tuple[str, ...]] = {
    "dense-to-random": ("SO", *DENSE_TASKS, *RANDOM_TASKS),
    "random-to-dense": ("SO", *RANDOM_TASKS, *DENSE_TASKS),
    "scratch": (*DENSE_TASKS, *RANDOM_TASKS),
}
TEACHERS = {"D8": "teacher_D8.pt", "R8": "teacher_R8.pt"}
STATE_FILE = "curriculum_state.json"


@dataclass
class CurriculumConfig:
    """Curriculum of PPO stages (defaults: the paper's dense-to-random order, 10k iterations each)."""

    run_dir: str = "runs/curriculum"
    """stage runs, the state file and the teachers go here"""
    order: Literal["dense-to-random", "random-to-dense", "scratch"] = "dense-to-random"
    """stage order: the paper's dense-to-random, random-to-dense, or each task from scratch"""
    stages: tuple[str, ...] | None = None
    """explicit stage list (task suffixes, e.g. SO D4 D6 D8) instead of the order's"""
    iterations: int = 10_000
    """PPO iterations per stage"""
    stage_iterations: dict[str, int] = field(default_factory=dict)
    """per-stage budgets overriding --iterations (with --algo teacher: --teacher.rounds), e.g.
    --stage-iterations D8 20000 R8 15000"""
    warm_start: bool | None = None
    """start each stage from the previous stage's best.pt (default: yes, except for --order scratch)"""
    init_from: str | None = None
    """checkpoint to start the first stage from (default: scratch)"""
    ppo: PPOConfig = field(default_factory=PPOConfig)
    """PPO settings shared by all stages (env_id, run_dir, iterations, init_from, resume are set per stage)"""
    algo: Literal["ppo", "teacher"] = "ppo"
    """stage trainer: our PPO, or the CPU teacher trainer (demonstrations + DAgger)"""
    teacher: TeacherConfig = field(default_factory=TeacherConfig)
    """teacher-trainer settings shared by all stages (with --algo teacher; --teacher.layout-side-pieces applies
    to the R-n stages only)"""

    def stage_list(self) -> tuple[str, ...]:
        stages = tuple(self.stages) if self.stages else ORDERS[self.order]
        for s in stages:
            if s not in CUBOID_TASKS:
                raise ValueError(f"unknown stage {s!r}; tasks are {list(CUBOID_TASKS)}")
        unknown = set(self.stage_iterations) - set(stages)
        if unknown:
            raise ValueError(f"--stage-iterations names stages not in the curriculum: {sorted(unknown)}")
        return stages

    def warm(self) -> bool:
        return self.order != "scratch" if self.warm_start is None else self.warm_start


def stage_dir(run_dir: Path, index: int, stage: str) -> Path:
    return run_dir / f"{index:02d}_{stage}"


def load_state(path: Path, stages: tuple[str, ...], order: str) -> dict:
    """The progress file, or a fresh state; a file made for another stage list is an error."""
    if not path.exists():
        return dict(order=order, stages=list(stages), completed={}, current=None)
    try:
        state = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"curriculum state file {path} is corrupted: {e}") from e
    if state.get("stages") != list(stages):
        raise ValueError(
            f"{path} belongs to a curriculum with stages {state.get('stages')}, not {list(stages)}: "
            "use another --run-dir or the same stages"
        )
    return state


def run_curriculum(
    cfg: CurriculumConfig,
    train_fn: Callable[[PPOConfig], object] | None = None,
    require_random_data: bool = True,
) -> dict:
    """Run (or resume) the curriculum; returns the final state dict. ``train_fn`` (default: our PPO
    ``train``, or ``train_teacher`` with ``algo="teacher"``) takes the stage's :class:`PPOConfig` /
    :class:`TeacherConfig` and returns an object with ``best`` (path of the stage's best
    checkpoint), ``iteration`` and ``best_eval``."""
    teacher = cfg.algo == "teacher"
    if train_fn is None:
        if teacher:
            from dexsingrasp_ms.rl.teacher import train_teacher as train_fn
        else:
            from dexsingrasp_ms.rl.trainer import train as train_fn
    stages = cfg.stage_list()
    missing = sorted({str(f) for s in stages if (f := TASK_SPECS[s].data_file) is not None and not f.is_file()})
    if require_random_data and missing:
        raise FileNotFoundError(
            f"the R-n stages need the random arrangements {', '.join(missing)} "
            "(scripts/generate_random_arrangements.py); or pass --stages SO D4 D6 D8"
        )
    run_dir = Path(cfg.run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    state_path = run_dir / STATE_FILE
    state = load_state(state_path, stages, cfg.order)
    previous_best = cfg.init_from
    for index, stage in enumerate(stages):
        done = state["completed"].get(stage)
        if done is not None:
            previous_best = done["best"]
            continue
        sdir = stage_dir(run_dir, index, stage)
        init = previous_best if (cfg.warm() or index == 0) else None
        common = dict(
            env_id=TASK_SPECS[stage].env_id, run_dir=str(sdir), init_from=init,
            resume=(sdir / "checkpoints" / "latest.pt").exists(),
        )  # fmt: skip
        if teacher:
            budget = cfg.stage_iterations.get(stage, cfg.teacher.rounds)
            # --teacher.layout-side-pieces picks R-n layouts: the other stages run on every layout
            sides = cfg.teacher.layout_side_pieces if TASK_SPECS[stage].layout == "random" else ()
            stage_cfg = replace(cfg.teacher, rounds=budget, layout_side_pieces=sides, **common)
        else:
            budget = cfg.stage_iterations.get(stage, cfg.iterations)
            stage_cfg = replace(cfg.ppo, iterations=budget, **common)
        state["current"] = stage
        write_json_atomic(state_path, state)
        how = "resuming" if stage_cfg.resume else (f"warm start from {init}" if init else "from scratch")
        unit = "DAgger rounds" if teacher else "iterations"
        print(f"[curriculum] stage {index + 1}/{len(stages)} {stage} ({cfg.algo}): {budget} {unit}, {how}")
        result = train_fn(stage_cfg)
        best = str(result.best)
        state["completed"][stage] = dict(
            best=best, run_dir=str(sdir), iteration=int(result.iteration), init_from=init,
            best_eval=getattr(result, "best_eval", None),
        )  # fmt: skip
        name = f"teacher_{stage}.pt" if teacher else TEACHERS.get(stage)
        if name is not None:
            state.setdefault("teachers", {})[stage] = str(atomic_copy(best, run_dir / name))
        state["current"] = None
        write_json_atomic(state_path, state)
        previous_best = best
    return state
