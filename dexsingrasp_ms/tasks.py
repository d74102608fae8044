"""The task registry: every DexSinGrasp task's id, display name, layout, neighbour count, split and
data file, in one place. Environments register from it, and evaluation, training, the curriculum,
the baselines and data collection read it; nothing else lists the tasks.

Importing this module is cheap (no simulator): the env classes import it, not the other way round.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

ENV_PREFIX = "DexSinGrasp-"
MAX_EPISODE_STEPS = 300
"""Episode limit of every task (the paper's); AS counts a failed episode as this many steps."""

RANDOM_DATA = Path(__file__).resolve().parent / "clutter" / "data" / "random_arrangements.npz"
"""The shipped random arrangements (R-n, train and test splits): the loose ones, the tasks' default."""
TIGHT_RANDOM_DATA = RANDOM_DATA.with_name("random_arrangements_tight.npz")
"""The tight random arrangements (every target side filled first, all gaps 1.0-1.8 cm): a harder
variant beyond the paper, ``gym.make("DexSinGrasp-R4", arrangements="tight")``."""
ARRANGEMENT_SETS = {"loose": RANDOM_DATA, "tight": TIGHT_RANDOM_DATA}
"""Named random-arrangement files, the ``arrangements=`` option of the R-n tasks."""


def arrangement_file(arrangements: str) -> Path:
    """The file of an ``arrangements=`` option: a name of :data:`ARRANGEMENT_SETS` or a path to an
    ``.npz`` written by ``scripts/generate_random_arrangements.py``."""
    if arrangements in ARRANGEMENT_SETS:
        return ARRANGEMENT_SETS[arrangements]
    if str(arrangements).endswith(".npz"):
        return Path(arrangements)
    raise ValueError(
        f"arrangements must be one of {sorted(ARRANGEMENT_SETS)} or a path to an .npz, got {arrangements!r}"
    )


@dataclass(frozen=True)
class TaskSpec:
    name: str
    """id suffix and table key, e.g. ``"D4"``"""
    pretty: str
    """the paper's name, e.g. ``"D-4"``"""
    layout: str
    """``"dense"``, ``"random"`` or ``"irregular"``"""
    num_neighbours: int
    """neighbours around the target (the irregular block: 6 pieces around the central one)"""

    @property
    def env_id(self) -> str:
        return ENV_PREFIX + self.name

    @property
    def uses_split(self) -> bool:
        """Whether the task has train / test arrangements (``split=`` of the env)."""
        return self.layout in ("random", "irregular")

    @property
    def data_file(self) -> Path | None:
        """The data file the task needs (None: generated at run time)."""
        return RANDOM_DATA if self.layout == "random" else None


_SPECS = [
    TaskSpec("SO", "SO", "dense", 0),
    TaskSpec("D4", "D-4", "dense", 4),
    TaskSpec("D6", "D-6", "dense", 6),
    TaskSpec("D8", "D-8", "dense", 8),
    TaskSpec("R4", "R-4", "random", 4),
    TaskSpec("R6", "R-6", "random", 6),
    TaskSpec("R8", "R-8", "random", 8),
    TaskSpec("Irregular", "Irregular", "irregular", 6),
]
TASK_SPECS: dict[str, TaskSpec] = {t.name: t for t in _SPECS}
CUBOID_TASKS = tuple(t.name for t in _SPECS if t.layout != "irregular")
"""The cuboid tasks (one env class, :class:`~dexsingrasp_ms.envs.DexSinGraspEnv`)."""
DEFAULT_TASKS = CUBOID_TASKS
"""The tasks of the paper's tables, in their order (Irregular only when asked for)."""
ALL_TASKS = tuple(TASK_SPECS)
DENSE_TASKS = tuple(t.name for t in _SPECS if t.layout == "dense" and t.num_neighbours > 0)
RANDOM_TASKS = tuple(t.name for t in _SPECS if t.layout == "random")
PRETTY = {t.name: t.pretty for t in _SPECS}


def normalize_task(task: str) -> str:
    """``"D-8"``, ``"d8"``, ``"DexSinGrasp-D8"``, ``"dexsingrasp_ms:DexSinGrasp-D8"`` -> ``"D8"``;
    ``"irregular"`` -> ``"Irregular"``; anything else raises ValueError naming it."""
    t = str(task).strip().split(":")[-1]
    if t.startswith(ENV_PREFIX):
        t = t[len(ENV_PREFIX) :]
    t = "Irregular" if t.lower() == "irregular" else t.replace("-", "").upper()
    if t not in TASK_SPECS:
        raise ValueError(f"unknown task {task!r}; expected one of {', '.join(ALL_TASKS)}")
    return t


def task_spec(task: str) -> TaskSpec:
    return TASK_SPECS[normalize_task(task)]


def env_id(task: str) -> str:
    return task_spec(task).env_id


def uses_split(task: str) -> bool:
    return task_spec(task).uses_split


def random_data_available() -> bool:
    """Whether the shipped random arrangements (needed by the R-n tasks) exist."""
    return RANDOM_DATA.is_file()


def task_unavailable(task: str) -> str | None:
    """Why a task cannot run here (None if it can): a missing data file."""
    spec = task_spec(task)
    if spec.data_file is not None and not os.path.isfile(spec.data_file):
        return f"random arrangements {spec.data_file} are missing (scripts/generate_random_arrangements.py)"
    return None
