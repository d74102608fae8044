"""Tables (Markdown, CSV) and a bar plot of evaluation results, in the layout of the paper's
Tables I / II: one row per method, per task a success rate (SR, %, higher is better) and an
average-steps (AS, lower is better) column. Several runs (one per method) merge into one table.

A *run* is the dict :func:`dexsingrasp_ms.eval.evaluate` returns (and writes as ``results.json``):
``{"method", "policy", "tasks": {task: result}, "skipped": {task: reason}, ...}``. A per-task result
file (``<task>.json``) loads as a run of one task. Every file is written atomically (a temporary
file in the same folder, then ``os.replace``).
"""

from __future__ import annotations

import csv
import io
import json
import os

from dexsingrasp_ms.io_utils import write_bytes_atomic, write_json_atomic
from dexsingrasp_ms.tasks import ALL_TASKS, PRETTY, normalize_task


# ------------------------------------------------------------------------------------------- I/O
def write_text(path: str, text: str) -> None:
    write_bytes_atomic(path, text.encode("utf-8"))


def write_json(path: str, obj) -> None:
    write_json_atomic(path, obj)


def load_runs(paths) -> list[dict]:
    """Runs from result files: a ``results.json`` of :func:`evaluate` (one method, several tasks), or
    a per-task ``<task>.json``. Per-task files of the same method merge into one run. Raises
    FileNotFoundError / ValueError naming a missing or unreadable file."""
    runs: list[dict] = []
    for path in paths:
        if not os.path.isfile(path):
            raise FileNotFoundError(f"results file {path!r} does not exist")
        try:
            with open(path) as f:
                data = json.load(f)
        except (OSError, json.JSONDecodeError) as e:
            raise ValueError(f"results file {path!r} is not readable JSON: {e}") from e
        if isinstance(data, dict) and "tasks" in data:
            run = dict(data)
        elif isinstance(data, dict) and "task" in data and "sr" in data:
            run = dict(method=data.get("method") or _stem(path), policy=data.get("policy"), tasks={data["task"]: data})
        else:
            raise ValueError(f"results file {path!r} holds neither a run nor a task result")
        run["method"] = run.get("method") or _stem(path)
        run.setdefault("skipped", {})
        same = next((r for r in runs if r["method"] == run["method"]), None)
        if same is None:
            runs.append(run)
        else:
            same["tasks"].update(run["tasks"])
    return runs


def _stem(path: str) -> str:
    return os.path.basename(os.path.dirname(os.path.abspath(path))) or os.path.splitext(os.path.basename(path))[0]


def table_tasks(runs: list[dict]) -> list[str]:
    """Tasks present in any run, in the paper's order."""
    present = {normalize_task(t) for r in runs for t in r.get("tasks", {})}
    return [t for t in ALL_TASKS if t in present]


def _cell(run: dict, task: str):
    res = {normalize_task(k): v for k, v in run.get("tasks", {}).items()}.get(task)
    return (None, None) if res is None else (float(res["sr"]), float(res["as"]))


# ---------------------------------------------------------------------------------------- tables
def markdown_table(runs: list[dict], tasks: list[str] | None = None) -> str:
    """The paper's layout: ``| Method | SO SR (%) | SO AS | D-4 SR (%) | ... |``; the best SR of each
    column is bold (highest SR, then lowest AS), missing entries are ``-``."""
    tasks = tasks or table_tasks(runs)
    head = ["Method"] + [f"{PRETTY.get(t, t)} {m}" for t in tasks for m in ("SR (%) ↑", "AS ↓")]
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join([":---"] + ["---:"] * (2 * len(tasks))) + "|"]
    best = {}
    for t in tasks:
        cells = [(_cell(r, t), i) for i, r in enumerate(runs)]
        cells = [(c, i) for c, i in cells if c[0] is not None]
        if cells and len(runs) > 1:
            best[t] = max(cells, key=lambda ci: (ci[0][0], -ci[0][1]))[1]
    for i, r in enumerate(runs):
        row = [str(r["method"])]
        for t in tasks:
            sr, as_ = _cell(r, t)
            if sr is None:
                row += ["-", "-"]
                continue
            s_sr, s_as = f"{sr:.1f}", f"{as_:.1f}"
            if best.get(t) == i:
                s_sr, s_as = f"**{s_sr}**", f"**{s_as}**"
            row += [s_sr, s_as]
        lines.append("| " + " | ".join(row) + " |")
    episodes = sorted({int(res["episodes"]) for r in runs for res in r.get("tasks", {}).values()})
    note = f"\nSR: success rate over {'/'.join(map(str, episodes))} seeded episodes per task; AS: average steps to the "
    limits = sorted({int(res.get("max_episode_steps", 300)) for r in runs for res in r.get("tasks", {}).values()})
    note += f"first success, a failed episode counting as {'/'.join(map(str, limits)) or 300}.\n"
    skipped = {t: why for r in runs for t, why in r.get("skipped", {}).items()}
    if skipped:
        note += "".join(f"Skipped {PRETTY.get(t, t)}: {why}.\n" for t, why in skipped.items())
    return "\n".join(lines) + "\n" + note


def csv_table(runs: list[dict], tasks: list[str] | None = None) -> str:
    """Wide CSV: ``method,policy,SO_SR,SO_AS,SO_episodes,D4_SR,...`` (SR in %, empty when missing)."""
    tasks = tasks or table_tasks(runs)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["method", "policy"] + [f"{t}_{m}" for t in tasks for m in ("SR", "AS", "episodes")])
    for r in runs:
        row = [r["method"], r.get("policy") or ""]
        for t in tasks:
            res = {normalize_task(k): v for k, v in r.get("tasks", {}).items()}.get(t)
            row += ["", "", ""] if res is None else [f"{res['sr']:.2f}", f"{res['as']:.2f}", int(res["episodes"])]
        w.writerow(row)
    return buf.getvalue()


# ------------------------------------------------------------------------------------------ plot
def bar_plot(runs: list[dict], path: str, tasks: list[str] | None = None, title: str | None = None) -> None:
    """Grouped bars, one group per task and one bar per method: SR (top) and AS (bottom); PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    tasks = tasks or table_tasks(runs)
    m = max(len(runs), 1)
    x = np.arange(len(tasks))
    width = 0.8 / m
    fig, axes = plt.subplots(2, 1, figsize=(max(6.0, 1.2 * len(tasks) + 2.0), 6.5), sharex=True)
    for i, r in enumerate(runs):
        cells = [_cell(r, t) for t in tasks]
        sr = [np.nan if c[0] is None else c[0] for c in cells]
        as_ = [np.nan if c[1] is None else c[1] for c in cells]
        off = (i - (m - 1) / 2) * width
        bars = axes[0].bar(x + off, sr, width, label=str(r["method"]))
        axes[1].bar(x + off, as_, width, label=str(r["method"]))
        for b, v in zip(bars, sr, strict=True):
            if not np.isnan(v):
                axes[0].text(b.get_x() + b.get_width() / 2, v + 1, f"{v:.0f}", ha="center", va="bottom", fontsize=7)
    axes[0].set_ylabel("SR (%) ↑")
    axes[0].set_ylim(0, 110)
    axes[1].set_ylabel("AS (steps) ↓")
    axes[1].set_ylim(0, 310)
    axes[1].set_xticks(x)
    axes[1].set_xticklabels([PRETTY.get(t, t) for t in tasks])
    axes[0].legend(loc="upper right", fontsize=8)
    for ax in axes:
        ax.grid(axis="y", alpha=0.3)
    if title:
        axes[0].set_title(title)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110)
    plt.close(fig)
    write_bytes_atomic(path, buf.getvalue())


def write_reports(runs: list[dict], out_dir: str, stem: str = "table", title: str | None = None) -> dict:
    """``out_dir/{stem}.md``, ``{stem}.csv`` and ``{stem}.png`` of the merged runs; returns the paths."""
    paths = dict(
        markdown=os.path.join(out_dir, f"{stem}.md"),
        csv=os.path.join(out_dir, f"{stem}.csv"),
        plot=os.path.join(out_dir, f"{stem}.png"),
    )
    write_text(paths["markdown"], (f"## {title}\n\n" if title else "") + markdown_table(runs))
    write_text(paths["csv"], csv_table(runs))
    bar_plot(runs, paths["plot"], title=title)
    return paths
