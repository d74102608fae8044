"""Plot teacher-training curves from the ``history.json`` of teacher runs (selection SR and AS after
every DAgger round and refit) and of RL fine-tuning runs (``scripts/finetune_teacher.py``: after every
evaluation), against env steps, one line per run.

    python scripts/plot_teacher.py runs/cur_teacher --out docs/teacher_curriculum.png   # every stage of a curriculum
    python scripts/plot_teacher.py runs/d4_dagger runs/d4_liftdagger --out docs/teacher_d4_methods.png
    python scripts/plot_teacher.py runs/ft_D4_residual runs/ft_D4_finetune --out docs/finetune_D4.png

A folder holding ``history.json`` is one run; a folder whose sub-folders hold it (a curriculum) gives
one run per stage. Prints the table of the plotted points as Markdown too.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from dexsingrasp_ms.io_utils import atomic_output  # noqa: E402


def find_runs(paths: list[str]) -> list[tuple[str, list[dict]]]:
    runs = []
    for p in map(Path, paths):
        hist = [p / "history.json"] if (p / "history.json").is_file() else sorted(p.glob("*/history.json"))
        if not hist:
            raise FileNotFoundError(f"no history.json in {p} or its sub-folders")
        for h in hist:
            try:
                runs.append((h.parent.name, json.loads(h.read_text())))
            except json.JSONDecodeError as e:
                raise ValueError(f"{h} is not valid JSON: {e}") from e
    return runs


def points(hist: list[dict]) -> list[dict]:
    """The evaluated entries of a history as (label, env_steps, wall_s, sr, avg_steps): a teacher run's
    (``kind``, ``index``, ``sr``) or a fine-tuning run's (``step``, ``success_rate``) entries."""
    out = []
    for h in hist:
        if "sr" in h:
            out.append(dict(label=f"{h['kind']} {h['index']}", env_steps=h["env_steps"], wall_s=h["wall_s"],
                            sr=h["sr"], avg_steps=h["avg_steps"]))  # fmt: skip
        elif "success_rate" in h:
            out.append(dict(label="eval", env_steps=h["step"], wall_s=h.get("wall_s", ""), sr=h["success_rate"],
                            avg_steps=h["avg_steps"]))  # fmt: skip
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", nargs="+")
    ap.add_argument("--out", default="docs/teacher_training.png")
    args = ap.parse_args()
    runs = find_runs(args.runs)
    fig, (ax_sr, ax_as) = plt.subplots(1, 2, figsize=(11, 4))
    print("| run | point | env steps | wall (s) | SR (selection seeds) | AS |\n|---|---|---|---|---|---|")
    for name, hist in runs:
        pts = points(hist)
        x = [h["env_steps"] for h in pts]
        ax_sr.plot(x, [100 * h["sr"] for h in pts], marker="o", label=name)
        ax_as.plot(x, [h["avg_steps"] for h in pts], marker="o", label=name)
        for h in pts:
            print(f"| {name} | {h['label']} | {h['env_steps']} | {h['wall_s']} | {100 * h['sr']:.0f}% "
                  f"| {h['avg_steps']:.1f} |")  # fmt: skip
    ax_sr.set(xlabel="env steps", ylabel="SR (%)", title="selection SR after each evaluation")
    ax_as.set(xlabel="env steps", ylabel="AS (steps)", title="selection AS")
    ax_sr.legend(fontsize=8)
    ax_sr.grid(alpha=0.3)
    ax_as.grid(alpha=0.3)
    fig.tight_layout()
    with atomic_output(args.out) as tmp:
        fig.savefig(tmp, dpi=100, format="png")
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
