"""The paper's tables regenerated on this machine, our numbers beside the published ones.

    python scripts/paper_tables.py --table dense            # one table
    python scripts/paper_tables.py --table all --ray --docs  # every table, on a local Ray, docs/paper_tables.md
    python scripts/paper_tables.py --table dense --import outputs/eval/Scripted/results.json

Rows and the policy each cell evaluates are in ``dexsingrasp_ms/eval/paper.py`` (``ROWS``): the
shipped teachers and student, the scripted controller, GraspReward-Only (our trainer's SO stage: SO
grasp demonstrations only, RL off) and Multi-Stage (the scripted singulation stages, then the SO
grasp). Rows that need a training this project has not run yet show "—" and say what is missing.

Every cell is one :func:`dexsingrasp_ms.eval.runner.evaluate_task` run (``--episodes`` seeded test
episodes from seed 0, 50 for Irregular; test arrangements) cached in ``--cache`` under a key of the
policy spec, the SHA-256 of every file it names, the task, the episodes and the split: an
interrupted run resumes, and a retrained checkpoint is re-evaluated. ``--import`` adds results of
``scripts/evaluate.py`` runs (their ``results.json``) to the cache, keyed by today's files
(recorded as imported). ``--fresh`` ignores the cache. Outputs: ``OUT/<table>.md`` / ``.csv``.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from dexsingrasp_ms.eval.paper import ROWS, TABLES, csv_text, markdown  # noqa: E402
from dexsingrasp_ms.eval.report import write_text  # noqa: E402
from dexsingrasp_ms.io_utils import file_sha256, write_json_atomic  # noqa: E402
from dexsingrasp_ms.policies.specs import SCRIPTED_SPECS  # noqa: E402

IRREGULAR_EPISODES = 50


def spec_files(spec: str) -> list[str]:
    """The files a policy spec reads (checkpoints), in order."""
    kind, sep, rest = spec.partition(":")
    if not sep:
        return []
    if kind == "multistage":
        parts = [p.strip() for p in rest.split(",")[:2]]
        return [f for p in parts for f in (spec_files(p) if (p in SCRIPTED_SPECS or ":" in p) else [p])]
    return [rest]


def cell_key(spec: str, task: str, episodes: int, split: str = "test") -> str:
    """The cache key of one evaluation: the spec with every file it names replaced by the file's
    SHA-256 (so a file's results follow its content, not its path), the task, the episodes and the
    split. A missing file raises FileNotFoundError naming it."""
    content = spec
    for path in spec_files(spec):
        content = content.replace(path, file_sha256(path))
    blob = json.dumps(dict(spec=content, task=task, episodes=episodes, seed_offset=0, split=split,
                           scene=task_fingerprint(task)), sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:24]


def task_fingerprint(task: str) -> list[str]:
    """SHA-256 of what makes a task's episodes besides the policy: the scene's physical constants
    (``scene_config.py``) and the task's data file (the R-n arrangements), so that a cell cached
    before either changed is evaluated again."""
    from dexsingrasp_ms import scene_config, tasks

    data = tasks.task_spec(task).data_file
    return [file_sha256(scene_config.__file__)] + ([file_sha256(data)] if data is not None else [])


def episodes_for(task: str, episodes: int) -> int:
    return min(episodes, IRREGULAR_EPISODES) if task == "Irregular" else episodes


def import_results(paths: list[str], cache: str) -> int:
    """Cache the task results of evaluate.py run records (seeds from 0). A result older than a file
    its spec names (by modification time) is skipped: it was made from an earlier version."""
    import time

    n = 0
    for path in paths:
        if not os.path.isfile(path):
            raise SystemExit(f"--import: no results file {path!r} (pass evaluate.py's OUT/<method>/results.json)")
        try:
            with open(path) as f:
                run = json.load(f)
        except (json.JSONDecodeError, UnicodeDecodeError) as e:
            raise SystemExit(f"--import: {path!r} is not a results JSON file ({e})") from e
        created = time.mktime(time.strptime(run["created"], "%Y-%m-%dT%H:%M:%S")) if "created" in run else 0.0
        for task, res in run.get("tasks", {}).items():
            spec = res.get("policy") or run.get("policy")
            if not spec or res.get("seeds") != list(range(res["episodes"])):
                continue
            stale = [f for f in spec_files(spec) if os.path.getmtime(f) > created]
            if stale:
                print(f"[paper_tables] not importing {path} {task}: older than {stale}")
                continue
            key = cell_key(spec, task, res["episodes"], res.get("split") or "test")
            write_json_atomic(os.path.join(cache, f"{key}.json"), dict(res, imported_from=path))
            n += 1
    return n


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--table", default="all", choices=[*TABLES, "all"])
    p.add_argument("--episodes", type=int, default=100, help="episodes per cell (Irregular: at most 50)")
    p.add_argument("--out", default=os.path.join("outputs", "paper_tables"))
    p.add_argument("--cache", default=os.path.join("outputs", "paper_tables", "cache"))
    p.add_argument("--import", dest="imports", nargs="+", default=[], metavar="RESULTS.json")
    p.add_argument("--fresh", action="store_true", help="re-evaluate every cell")
    p.add_argument("--ray", nargs="?", const="local", default=None, metavar="ADDRESS", help="evaluate on Ray")
    p.add_argument("--skip", nargs="+", default=[], metavar="ROW", help="rows not to evaluate now")
    p.add_argument("--docs", action="store_true", help="also write docs/paper_tables.md")
    a = p.parse_args(argv)
    import torch

    from dexsingrasp_ms.eval.runner import EvalConfig, evaluate_task

    torch.set_num_threads(1)
    os.makedirs(a.cache, exist_ok=True)
    if a.imports:
        print(f"[paper_tables] imported {import_results(a.imports, a.cache)} task results")
    tables = list(TABLES) if a.table == "all" else [a.table]
    cells: dict[tuple[str, str], tuple[str, str, int]] = {}  # (row, task) -> (spec, key, episodes)
    results: dict[tuple[str, str], dict] = {}
    todo: dict[tuple[str, int], list[str]] = {}  # (spec, episodes) -> tasks
    try:
        for table in tables:
            for row in ROWS[table]:
                for task, spec in row.specs.items():
                    n = episodes_for(task, a.episodes)
                    key = cell_key(spec, task, n)
                    cells[(row.name, task)] = (spec, key, n)
                    path = os.path.join(a.cache, f"{key}.json")
                    if os.path.isfile(path) and not a.fresh:
                        with open(path) as f:
                            results[(row.name, task)] = json.load(f)
                    elif row.name not in a.skip and task not in todo.setdefault((spec, n), []):
                        todo[(spec, n)].append(task)
    except FileNotFoundError as e:
        print(f"paper_tables.py: {e}", file=sys.stderr)
        return 2
    for (spec, n), tasks in todo.items():
        cfg = EvalConfig(episodes=n, progress=False)
        print(f"[paper_tables] evaluating {spec} on {', '.join(tasks)} ({n} episodes each)", flush=True)
        if a.ray is not None:
            from dexsingrasp_ms.eval.sweep import evaluate_on_ray

            run = evaluate_on_ray([(spec, spec)], tasks, cfg, address=a.ray, log=None)[0]
            done = run["tasks"]
        else:
            done = {t: evaluate_task(t, spec, cfg, method=spec) for t in tasks}
        for task, res in done.items():
            key = cell_key(spec, task, n)
            write_json_atomic(os.path.join(a.cache, f"{key}.json"), res)
            for (row, t), (s, k, _) in cells.items():
                if k == key and t == task and s == spec:
                    results[(row, t)] = res
            print(f"[paper_tables]   {task}: SR {res['sr']:.0f}%  AS {res['as']:.1f}", flush=True)
    parts = []
    for table in tables:
        text = markdown(table, results)
        write_text(os.path.join(a.out, f"{table}.md"), text)
        write_text(os.path.join(a.out, f"{table}.csv"), csv_text(table, results))
        print(text)
        parts.append(text)
    if a.docs:
        head = ("# The paper's tables, regenerated\n\n`python scripts/paper_tables.py --table all --ray --docs` "
                f"({a.episodes} test episodes per cell from seed 0, 50 on Irregular). "
                "See `scripts/paper_tables.py`.\n\n")
        write_text(os.path.join("docs", "paper_tables.md"), head + "\n".join(parts))
    return 0


if __name__ == "__main__":
    sys.exit(main())
