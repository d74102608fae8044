"""Write ``checkpoints/MANIFEST.json``: one entry per shipped policy file.

Each entry: ``file``, ``sha256``, ``kind`` (teacher / student), ``task`` (a teacher's task; a student's
first), ``tasks`` (a student's mix), ``hand`` (the env options of its hand, ``hand_env_kwargs``), ``palm``
(``locked``: the env default; ``compliant``; ``rotation``: the rotation action on; ``xarm``: the arm),
``default_hand`` (whether ``gym.make(task)`` with no options is its env), ``observation``, ``command``
(how it was made), ``teachers`` (a student's), ``test`` (task -> SR % / AS / episodes on the test seeds,
from the evaluator's ``results.json``).

The file's own facts are read from each checkpoint; ``test`` entries are kept from the manifest already
there for a file of the same content (under any name), and replaced by ``--results``
(``scripts/evaluate.py`` outputs, test seeds from 0 only)::

    python scripts/write_manifest.py
    python scripts/evaluate.py --policy ckpt:checkpoints/teacher_D8.pt --tasks D8 --out outputs/eval
    python scripts/write_manifest.py --results outputs/eval/*/results.json
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch

from dexsingrasp_ms.hand_options import hand_of_options
from dexsingrasp_ms.io_utils import atomic_output, file_sha256
from dexsingrasp_ms.policies.state_policy import hand_env_kwargs
from dexsingrasp_ms.tasks import normalize_task

MANIFEST_FORMAT = "dexsingrasp_ms.manifest/1"
ROOT = Path(__file__).resolve().parent.parent
CHECKPOINTS = ROOT / "checkpoints"


def palm_of(hand: dict) -> str:
    h = hand_of_options(hand)
    if h["robot_uids"].startswith("xarm"):
        return "xarm"
    if h["enable_rotation"]:
        return "rotation"
    return "locked" if h["lock_rotation"] else "compliant"


def describe(path: Path) -> dict:
    """The entry of one checkpoint file, from the file alone (``test`` left empty)."""
    ckpt = torch.load(path, map_location="cpu", weights_only=False)
    if ckpt.get("kind") == "student" or "network" in ckpt and "encoder_config" in ckpt:
        hand = dict(ckpt.get("hand_env_kwargs", {}))
        dagger = (ckpt.get("dagger") or {}).get("config") or {}
        teachers = dict(dagger.get("teachers") or {})
        tasks = list(dagger.get("mix") or ckpt.get("tasks") or teachers)
        entry = dict(kind="student", observation="pointcloud", tasks=tasks, task=tasks[0] if tasks else None)
        entry["teachers"] = teachers
        entry["spec"] = f"student:checkpoints/{path.name}"
    else:
        hand = hand_env_kwargs(ckpt)
        cfg = ckpt["config"]
        # the task the file ships for where it says one (a policy made on another task that solves this one best),
        # else the task it was made on (the teacher trainer: env id; the RL fine-tune: task)
        task = normalize_task(ckpt.get("task") or cfg.get("env_id") or cfg["task"])
        entry = dict(kind="teacher", observation="state", task=task, tasks=[task], teachers={})
        entry["spec"] = f"ckpt:checkpoints/{path.name}"
    palm = palm_of(hand)
    default = hand_of_options(hand) == hand_of_options({})
    return dict(
        file=f"checkpoints/{path.name}", sha256=file_sha256(path), **entry, hand=hand, palm=palm, default_hand=default,
        command=ckpt.get("command"), test={},
    )  # fmt: skip


def test_results(paths: list[str]) -> dict[str, dict[str, dict]]:
    """file -> task -> {sr, as, episodes} from evaluator runs on the test seeds."""
    out: dict[str, dict[str, dict]] = {}
    for p in paths:
        run = json.loads(Path(p).read_text())
        spec, cfg = str(run.get("policy") or ""), run.get("config", {})
        if ":" not in spec:
            continue
        if cfg.get("seed_offset", 0) != 0 or cfg.get("split", "test") != "test":
            raise ValueError(
                f"{p}: not a test-seed run (seed_offset {cfg.get('seed_offset')}, split {cfg.get('split')})"
            )
        file = "checkpoints/" + Path(spec.split(":", 1)[1]).name
        for task, res in run.get("tasks", {}).items():
            out.setdefault(file, {})[task] = dict(sr=round(res["sr"], 1), avg_steps=round(res["as"], 1),
                                                  episodes=res["episodes"])  # fmt: skip
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--results", nargs="*", default=[], help="evaluator results.json files (test seeds)")
    ap.add_argument("--out", default=str(CHECKPOINTS / "MANIFEST.json"))
    args = ap.parse_args(argv)
    old = {}
    if Path(args.out).exists():
        old = {e["sha256"]: e for e in json.loads(Path(args.out).read_text())["files"]}
    new_tests = test_results(args.results)
    entries = []
    for path in sorted(CHECKPOINTS.glob("*.pt")):
        e = describe(path)
        kept = old.get(e["sha256"], {}).get("test", {})  # by content: a renamed file keeps its numbers
        e["test"] = {**kept, **new_tests.get(e["file"], {})}
        entries.append(e)
    # a task's default-hand policies first: "the teacher of D8" is the first entry of that task
    entries.sort(key=lambda e: (not e["default_hand"], e["kind"], e["file"]))
    with atomic_output(args.out) as tmp:
        Path(tmp).write_text(json.dumps(dict(format=MANIFEST_FORMAT, files=entries), indent=1) + "\n")
    print(f"{args.out}: {len(entries)} files, {sum(e['default_hand'] for e in entries)} on the env defaults")
    return 0


if __name__ == "__main__":
    sys.exit(main())
