"""The paper's published tables (numbers as printed) and our rows beside them.

Each :class:`PaperTable` lists the paper's tasks and rows; :data:`ROWS` says, per table, how each of
our rows is produced (a policy spec per task) or why it is not yet (a training the table needs).
:func:`side_by_side` renders ``ours (paper)`` cells from evaluator results
(:func:`dexsingrasp_ms.eval.runner.evaluate_task` dicts); ``scripts/paper_tables.py`` runs the
evaluations (cached) and writes the files.
"""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass, field

from dexsingrasp_ms.tasks import DENSE_TASKS, RANDOM_TASKS


@dataclass(frozen=True)
class PaperTable:
    name: str
    caption: str
    tasks: tuple[str, ...]
    sr: dict[str, tuple[int, ...]]
    """paper row -> SR (%) per task"""
    steps: dict[str, tuple[int, ...]] = field(default_factory=dict)
    """paper row -> AS per task (empty: the paper gives SR only)"""


DENSE, RANDOM = DENSE_TASKS, RANDOM_TASKS
TABLES = {
    "dense": PaperTable(
        "dense", "Evaluation on dense arrangements", DENSE,
        sr={"GraspReward-Only": (66, 40, 10), "Multi-Stage": (77, 76, 64), "Ours (Teacher)": (98, 99, 97),
            "Ours (Student)": (90, 92, 84)},
        steps={"GraspReward-Only": (202, 252, 292), "Multi-Stage": (199, 210, 235), "Ours (Teacher)": (100, 115, 138),
               "Ours (Student)": (122, 123, 159)},
    ),
    "random": PaperTable(
        "random", "Evaluation on random arrangements", RANDOM,
        sr={"GraspReward-Only": (73, 61, 33), "Multi-Stage": (88, 72, 78), "Ours (Teacher)": (97, 96, 94),
            "Ours (Student)": (91, 86, 88)},
        steps={"GraspReward-Only": (179, 207, 261), "Multi-Stage": (156, 170, 178), "Ours (Teacher)": (94, 95, 103),
               "Ours (Student)": (101, 113, 114)},
    ),
    "curriculum": PaperTable(
        "curriculum", "Evaluation on different curriculums (SR only)", DENSE + RANDOM,
        sr={"Training from scratch": (90, 75, 97, 74, 26, 0), "Random-to-dense": (96, 87, 81, 97, 92, 97),
            "Dense-to-random (Ours)": (98, 92, 97, 96, 96, 94)},
    ),
    "irregular": PaperTable(
        "irregular", "Evaluation on irregular clutters (50 test instances)", ("Irregular",),
        sr={"GraspReward-Only": (26,), "Multi-Stage": (53,), "Ours (Teacher, D-8 Finetuned)": (81,),
            "Ours (Student, D-8 Finetuned)": (60,)},
        steps={"GraspReward-Only": (271,), "Multi-Stage": (245,), "Ours (Teacher, D-8 Finetuned)": (211,),
               "Ours (Student, D-8 Finetuned)": (231,)},
    ),
    "dexterity": PaperTable(
        "dexterity", "Teacher policy with varying hand dexterity", DENSE + ("Irregular",),
        sr={"Low-DoF LEAP Hand": (82, 70, 71, 24), "Mid-DoF LEAP Hand": (91, 90, 87, 47),
            "Full-DoF LEAP Hand (Ours)": (98, 99, 97, 81)},
        steps={"Low-DoF LEAP Hand": (119, 153, 166, 272), "Mid-DoF LEAP Hand": (113, 135, 165, 245),
               "Full-DoF LEAP Hand (Ours)": (100, 115, 138, 211)},
    ),
}  # fmt: skip


@dataclass(frozen=True)
class Row:
    """One of our rows: ``paper`` is the paper row it stands beside (None: ours only); ``specs``
    the policy spec per task (a task missing: not available, see ``missing``)."""

    name: str
    paper: str | None
    specs: dict[str, str]
    note: str = ""
    missing: str = ""
    """what producing the row's missing cells needs"""


GRO = "ckpt:checkpoints/teacher_SO.pt"
MS = "multistage:scripted-singulation,checkpoints/teacher_SO.pt,0.16"
STUDENT = "student:checkpoints/student_locked.pt"
STUDENT_R = "student:checkpoints/student_R.pt"
_TEACHER_NOTE = (
    "per-task teachers checkpoints/teacher_<TASK>.pt on the default (locked) palm, cloned from scripted-locked "
    "(D-6 / D-8: 400 / 300 + 600 demonstrations), then improved by RL (PPO's residual on the clone, 491k / 901k env "
    "steps); D-4: the D-6 clone, which solves D-4 better than the D-4 clone on validation"
)
_COMPLIANT_NOTE = (
    "the compliant palm's curriculum, checkpoints/teacher_compliant_<TASK>.pt (D-n cloned from scripted-fast), "
    "so that the row compares with the others made on that palm"
)
_XARM_NOTE = (
    "no training; the hand on the xArm6 (robot_uids=xarm6_leap_hand, IK-driven palm), "
    "SingulateGraspParams.for_arm(): the same strategy as scripted, a press and timing model for the stiff palm"
)
ROWS: dict[str, list[Row]] = {
    "dense": [
        Row("GraspReward-Only", "GraspReward-Only", {t: GRO for t in DENSE},
            "checkpoints/teacher_SO.pt, our trainer on SO: grasp demonstrations of scripted-locked only, no "
            "singulation, RL off"),
        Row("Multi-Stage", "Multi-Stage", {t: MS for t in DENSE},
            "scripted-singulation (the scripted tipping stages, the upper bound of their clone), then the SO grasp, "
            "switched each step on a mean neighbour distance above 0.16 m (not latched); the tipping reaches 0.15 m "
            "on D-8 (research/multi_stage_switch.py)"),
        Row("Ours (Teacher)", "Ours (Teacher)", {t: f"ckpt:checkpoints/teacher_{t}.pt" for t in DENSE}, _TEACHER_NOTE),
        Row("Ours (Student)", "Ours (Student)", {t: STUDENT for t in DENSE},
            "checkpoints/student_locked.pt (point clouds, the mesh source), distilled from teacher_D4 (the D-4 clone "
            "of the time) / D6 / D8 (RL) in the paper's shares 1 : 2 : 2, on the default palm"),
        Row("Scripted controller (ours)", None, {t: "scripted" for t in DENSE}, "no training; the demonstrator"),
        Row("Scripted controller, fast (ours)", None, {t: "scripted-fast" for t in DENSE},
            "no training; SingulateGraspParams.fast(), the D-n teachers' demonstrator"),
        Row("Scripted controller, xArm6 (ours)", None, {t: "scripted-xarm" for t in DENSE}, _XARM_NOTE),
    ],
    "random": [
        Row("GraspReward-Only", "GraspReward-Only", {t: GRO for t in RANDOM}, "as in the dense table"),
        Row("Multi-Stage", "Multi-Stage", {t: MS for t in RANDOM}, "as in the dense table"),
        Row("Ours (Teacher)", "Ours (Teacher)", {t: f"ckpt:checkpoints/teacher_{t}.pt" for t in RANDOM},
            "checkpoints/teacher_<TASK>.pt on the default (locked) palm, each the default palm's teacher that solves "
            "its task best on 100 validation episodes: R-4 / R-6 PPO's residual on the D-6 clone trained on R-4 "
            "(success and speed reward, 500k env steps), R-8 the D-6 RL teacher (docs/results.md, \"R-n teachers\")"),
        Row("Ours (Teacher, rotation palm)", None, {t: f"ckpt:checkpoints/teacher_rotation_{t}.pt" for t in RANDOM},
            "the R-n stages cloned from scripted-random-turn (rotation action on; 400 demonstrations, RL off), "
            "R-8 warm-started twice from the R-8 stage before, R-4 from the first of these, R-6 from the second, all "
            "on the tight arrangements; their demonstrator is the quarter-turn row below "
            "(docs/notes/teacher_training.md, \"A quarter turn\")"),
        Row("Ours (Student)", "Ours (Student)", {t: STUDENT for t in RANDOM},
            "checkpoints/student_locked.pt, the default palm's student of the dense table, not distilled on R-n"),
        Row("Ours (Student, rotation palm)", None, {t: STUDENT_R for t in RANDOM},
            "checkpoints/student_R.pt (point clouds): a turn classifier on the first cloud routes each episode "
            "to the teachers' quarter turn and a student distilled from the R-n teachers (with a DAgger round on "
            "the layouts it turns), or to checkpoints/student.pt (docs/notes/student_dagger.md)"),
        Row("Scripted controller (ours)", None, {t: "scripted" for t in RANDOM}, "no training"),
        Row("Scripted controller, random (ours)", None, {t: "scripted-random" for t in RANDOM},
            "no training; SingulateGraspParams.for_random(), presses made for the R-n pieces"),
        Row("Scripted controller, quarter turn (ours)", None, {t: "scripted-random-turn" for t in RANDOM},
            "no training; for_random(turn_to_y=True), rotation action on: where a ±x piece lies radially and "
            "both ±y pieces along the target, the palm turns a quarter turn and tips the ±y pieces "
            "(docs/notes/teacher_training.md, \"A quarter turn\")"),
        Row("Scripted controller, xArm6 (ours)", None, {t: "scripted-xarm" for t in RANDOM},
            _XARM_NOTE + "; its stiff palm tips pieces the floating palm's ~9 N spring cannot "
            "(docs/notes/teacher_training.md, \"The R-n pieces on the xArm6\")"),
    ],
    "curriculum": [
        Row("Dense-to-random (Ours)", "Dense-to-random (Ours)",
            {**{t: f"ckpt:checkpoints/teacher_compliant_{t}.pt" for t in DENSE},
             **{t: f"ckpt:checkpoints/teacher_rotation_{t}.pt" for t in RANDOM}},
            "the compliant palm's curriculum stages, as the other rows' (D-4 / D-6 / D-8: teacher_compliant_<TASK>.pt, "
            "cloned from scripted-fast; R-4 / R-6 / R-8: teacher_rotation_<TASK>.pt, from scripted-random-turn; the "
            "other rows' stages from scripted)"),
        Row("Training from scratch", "Training from scratch",
            {t: f"ckpt:checkpoints/teacher_scratch_{t}.pt" for t in DENSE + RANDOM},
            "each task by the same trainer and per-stage budget, no warm start"),
        Row("Random-to-dense", "Random-to-dense", {t: f"ckpt:checkpoints/teacher_r2d_{t}.pt" for t in DENSE + RANDOM},
            "the curriculum SO -> R-4 -> R-6 -> R-8 -> D-4 -> D-6 -> D-8, same trainer and per-stage budget"),
    ],
    "irregular": [
        Row("GraspReward-Only", "GraspReward-Only", {"Irregular": GRO}, "as in the dense table"),
        Row("Multi-Stage", "Multi-Stage", {"Irregular": MS}, "as in the dense table"),
        Row("Ours (Teacher, D-8, zero-shot)", "Ours (Teacher, D-8 Finetuned)",
            {"Irregular": "ckpt:checkpoints/teacher_D8.pt"},
            "not fine-tuned on the 200 train instances (no demonstrator yet: at the pieces' density the scripted x "
            "pinch is within the hand's forces on 37 of these 50, research/pinch_reach.py, but none is built)",
            missing="the fine-tuning on the 200 train instances"),
        Row("Ours (Student, zero-shot)", "Ours (Student, D-8 Finetuned)", {"Irregular": STUDENT},
            "checkpoints/student_locked.pt, distilled from the D-n teachers, not fine-tuned on irregular clutter",
            missing="a fine-tuned teacher to distil"),
        Row("Scripted controller (ours)", None, {"Irregular": "scripted"}, "no training"),
    ],
    "dexterity": [
        Row("Full-DoF LEAP Hand (Ours)", "Full-DoF LEAP Hand (Ours)",
            {t: f"ckpt:checkpoints/teacher_compliant_{t}.pt" for t in DENSE}, _COMPLIANT_NOTE,
            missing="Irregular fine-tune"),
        Row("Mid-DoF LEAP Hand", "Mid-DoF LEAP Hand", {t: f"ckpt:checkpoints/teacher_mid_{t}.pt" for t in DENSE},
            "the same curriculum and trainer, floating_leap_hand_mid (19-D actions)", missing="Irregular fine-tune"),
        Row("Low-DoF LEAP Hand", "Low-DoF LEAP Hand", {t: f"ckpt:checkpoints/teacher_low_{t}.pt" for t in DENSE},
            "the same curriculum and trainer, floating_leap_hand_low (12-D actions), its own demonstrator "
            "(scripted-low)", missing="Irregular fine-tune"),
        Row("Scripted controller, low hand (ours)", None, {t: "scripted-low" for t in DENSE},
            "no training; the low hand's demonstrator (SingulateGraspParams.for_low)"),
    ],
}  # fmt: skip


def paper_numbers(method: str, results: dict[str, dict]) -> list[str]:
    """For a method the paper reports (e.g. "GraspReward-Only"), one line per table: each task of
    ``results`` (task -> evaluator result) as ``ours (paper)`` SR / AS, where the paper has the task."""
    lines = []
    for t in TABLES.values():
        if method not in t.sr:
            continue
        cells = []
        for i, task in enumerate(t.tasks):
            if task in results:
                r = results[task]
                paper_as = f" ({t.steps[method][i]})" if method in t.steps else ""
                cells.append(f"{task} SR {r['sr']:.0f} ({t.sr[method][i]}) AS {r['as']:.0f}{paper_as}")
        if cells:
            lines.append(f"{t.caption}: " + ", ".join(cells))
    return lines


def _cell(ours: dict | None, paper: int | None, key: str) -> str:
    mine = "—" if ours is None else f"{ours[key]:.0f}"
    return f"{mine} ({paper})" if paper is not None else mine


def side_by_side(table: str, results: dict[tuple[str, str], dict]) -> list[dict]:
    """Rows of ``table`` with ``ours (paper)`` SR and AS cells per task; ``results[(row name, task)]``
    is an evaluator result dict (missing: "—")."""
    t = TABLES[table]
    out = []
    for row in ROWS[table]:
        sr = t.sr.get(row.paper) if row.paper else None
        st = t.steps.get(row.paper) if row.paper else None
        cells = {"method": row.name}
        for i, task in enumerate(t.tasks):
            res = results.get((row.name, task))
            cells[f"{task} SR"] = _cell(res, sr[i] if sr else None, "sr")
            if t.steps:
                cells[f"{task} AS"] = _cell(res, st[i] if st else None, "as")
        out.append(cells)
    for name in t.sr:  # paper rows we have no row for
        if not any(r.paper == name for r in ROWS[table]):
            out.append({"method": f"{name} (paper only)", **{k: "" for k in out[0] if k != "method"}})
    return out


def markdown(table: str, results: dict[tuple[str, str], dict]) -> str:
    t = TABLES[table]
    rows = side_by_side(table, results)
    cols = list(rows[0])
    lines = [f"### {t.caption}", "", "| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(r[c] for c in cols) + " |" for r in rows]
    lines += ["", "Cells: ours (paper). SR in %, AS in steps (a failure counts 300). Rows:", ""]
    for row in ROWS[table]:
        text = "; ".join(x for x in (row.note, f"missing: {row.missing}" if row.missing else "") if x)
        lines.append(f"* **{row.name}**: {text}")
    return "\n".join(lines) + "\n"


def csv_text(table: str, results: dict[tuple[str, str], dict]) -> str:
    rows = side_by_side(table, results)
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(rows[0]))
    writer.writeheader()
    writer.writerows(rows)
    return buf.getvalue()
