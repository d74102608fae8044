#!/usr/bin/env python
"""Probe: choose the loose generator's gap range by the paper's direct-grasp behaviour.

For each candidate ``gap_max``, draws R-4 and R-6 layouts from the selection seed stream
``[seed, n, 2]`` (disjoint from the shipped train ``[seed, n, 0]`` and test ``[seed, n, 1]``),
keeps those that pass the settle check, writes them to a temporary arrangement file and runs the
``topdown`` direct grasp on them through ``scripts/evaluate.py`` (selection seeds 900000+), beside
D-4 / D-6 on the same seeds. Prints one SR row per candidate.

    python research/loose_gap_selection.py --gap-max 0.03 0.04 0.05 --episodes 40
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "scripts"))

from generate_random_arrangements import SELECTION_STREAM, build_set  # noqa: E402

from dexsingrasp_ms import tasks  # noqa: E402
from dexsingrasp_ms.clutter.loose_layout import LooseLayoutParams, loose_layout  # noqa: E402


def evaluate(policy, task_list, episodes, seed_offset, env_kwargs, out):
    cmd = [sys.executable, str(ROOT / "scripts/evaluate.py"), "--policy", policy, "--tasks", *task_list,
           "--episodes", str(episodes), "--seed-offset", str(seed_offset), "--out", str(out), "--no-progress",
           "--env-kwargs", json.dumps(env_kwargs), "--split", "train"]
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
    res = json.loads(next(Path(out).glob("*/results.json")).read_text())
    return {task: r["sr"] for task, r in res["tasks"].items()}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--gap-max", type=float, nargs="+", default=[0.03, 0.04, 0.05])
    ap.add_argument("--episodes", type=int, default=40)
    ap.add_argument("--layouts", type=int, default=100)
    ap.add_argument("--seed-offset", type=int, default=900000)
    ap.add_argument("--policy", default="topdown")
    ap.add_argument("--skip-dense", action="store_true")
    args = ap.parse_args()
    tight = np.load(tasks.TIGHT_RANDOM_DATA)
    tmp = Path(tempfile.mkdtemp())
    if not args.skip_dense:
        print("dense SR (%)", evaluate(args.policy, ["D4", "D6"], args.episodes, args.seed_offset, {}, tmp / "dense"),
              flush=True)
    for gmax in args.gap_max:
        params = replace(LooseLayoutParams(), gap_max=gmax)
        arrays = {k: tight[k] for k in ("R8_train", "R8_test")}
        for n in (4, 6):
            arr, _ = build_set(n, args.layouts, [0, n, SELECTION_STREAM], loose_layout, params, 40, 0.005,
                               100, f"R{n} gap_max {gmax}")
            arrays[f"R{n}_train"] = arrays[f"R{n}_test"] = arr
        path = tmp / f"sel_{gmax}.npz"
        np.savez(path, meta=np.array(json.dumps({})), **arrays)
        res = evaluate(args.policy, ["R4", "R6"], args.episodes, args.seed_offset, {"arrangements": str(path)},
                       tmp / f"g{gmax}")
        print("gap_max", gmax, "SR (%)", res, flush=True)


if __name__ == "__main__":
    main()
