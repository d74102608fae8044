"""Evaluate checkpoints and baselines on the DexSinGrasp tasks: SR (%) and AS (average steps to the
first success, failures counting 300) over seeded episodes, written as the paper's tables.

    python scripts/evaluate.py --policy scripted                       # all tasks, 100 episodes each
    python scripts/evaluate.py --policy topdown --tasks SO D4 --episodes 20
    python scripts/evaluate.py --policy ckpt:runs/d8/best.pt --policy scripted --out outputs/eval
    python scripts/evaluate.py --policy multistage:runs/ms/sing/best.pt,runs/ms/grasp/best.pt
    python scripts/evaluate.py --policy student:runs/student/best.pt --policy scripted --tasks D4 --episodes 50
    python scripts/evaluate.py --compare outputs/eval/Scripted/results.json outputs/eval/TopDown/results.json
    python scripts/evaluate.py --policy scripted --tasks D8 --episodes 4096 --num-envs 1024 \\
        --sim-backend physx_cuda --device cuda                         # on a GPU
    python scripts/evaluate.py --policy scripted --policy ckpt:checkpoints/teacher_D8.pt --ray   # local Ray
    python scripts/evaluate.py --policy scripted --ray auto --chunk-size 5   # a running Ray cluster

``--ray [ADDRESS]`` runs one Ray task per (policy, task, chunk of ``--chunk-size`` seeds) on a Ray
cluster (no ADDRESS: a local instance, or ``RAY_ADDRESS``) and merges them into the same files and
tables as the local run, with the same numbers (``dexsingrasp_ms.eval.sweep``; needs
``pip install -e '.[distributed]'``).

Policies (``--policy``, repeatable): any policy spec; ``--list-specs`` prints them all (the table is
``dexsingrasp_ms.policies.specs``). Episode ``i`` uses seed ``--seed-offset + i`` (the test seeds from 0:
``dexsingrasp_ms.seeds``); R-n and Irregular use ``--split`` (test) arrangements; R-n is skipped when its data
file is missing. Irregular runs only when named in ``--tasks``.

Outputs (atomic writes): ``OUT/<method>/<task>.json`` as each task finishes, ``OUT/<method>/results.json``,
``OUT/<method>/table.{md,csv,png}``, and, for several methods or ``--compare``, the merged
``OUT/table.{md,csv,png}``; videos (``--video N``: the first N episodes of each task, ManiSkill's
RecordEpisode) in ``OUT/<method>/videos/``.
"""

from __future__ import annotations

import argparse
import os
import re
import sys

import torch

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from dexsingrasp_ms.eval import (  # noqa: E402
    ALL_TASKS,
    DEFAULT_TASKS,
    EvalConfig,
    PolicySpecError,
    evaluate,
    load_runs,
    make_policy,
    normalize_task,
    policy_label,
    write_reports,
)
from dexsingrasp_ms.policies.specs import spec_table  # noqa: E402


def _dirname(label: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", label).strip("_") or "policy"


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--policy", action="append", default=[], help="policy spec (repeatable), see above")
    p.add_argument("--name", action="append", default=[], help="method name for each --policy (table row)")
    p.add_argument("--tasks", nargs="+", default=list(DEFAULT_TASKS), help=f"tasks of {', '.join(ALL_TASKS)}")
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--seed-offset", type=int, default=0, help="episode i uses seed OFFSET + i")
    p.add_argument("--num-envs", type=int, default=1, help="parallel envs (episodes run in rounds)")
    p.add_argument("--sim-backend", default="physx_cpu", help="physx_cpu (default) or physx_cuda")
    p.add_argument("--device", default="cpu", help="policy device")
    p.add_argument("--split", default="test", choices=["train", "test"], help="R-n / Irregular arrangements")
    g = p.add_mutually_exclusive_group()
    g.add_argument(
        "--reconfigure",
        dest="reconfigure",
        action="store_true",
        default=None,
        help="rebuild the scene every round (default on the CPU simulator)",
    )
    g.add_argument("--no-reconfigure", dest="reconfigure", action="store_false")
    p.add_argument("--env-kwargs", type=_json_dict, default={}, metavar="JSON",
                   help="extra gym.make options over the policy's own (dict values merge key by key), e.g. "
                   "'{\"action_config\": {\"lock_rotation\": true}}' (with --other-hand: a policy on another palm)")
    p.add_argument("--other-hand", action="store_true",
                   help="let --env-kwargs change the policy's hand (without it, an env on another hand is refused)")
    p.add_argument("--video", type=int, default=0, metavar="N", help="record the first N episodes of each task")
    p.add_argument("--compare", nargs="+", default=[], metavar="RESULTS.json", help="merge earlier results")
    p.add_argument("--out", default=os.path.join("outputs", "eval"), help="output folder")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--list-specs", action="store_true", help="print every policy spec and exit")
    p.add_argument("--ray", nargs="?", const="local", default=None, metavar="ADDRESS",
                   help="sweep on Ray (no ADDRESS: a local instance or $RAY_ADDRESS; auto: the running cluster)")
    p.add_argument("--chunk-size", type=int, default=10, help="--ray: episodes per Ray task")
    return p.parse_args(argv)


def _json_dict(text: str) -> dict:
    """``--env-kwargs``: the trainers' parser (:func:`dexsingrasp_ms.rl.config.parse_env_kwargs`), its error
    worded for argparse."""
    from dexsingrasp_ms.hand_options import parse_env_kwargs

    try:
        return parse_env_kwargs(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from e


def main(argv=None) -> int:
    args = parse_args(argv)
    torch.set_num_threads(1)
    if args.list_specs:
        print(spec_table())
        return 0
    if not args.policy and not args.compare:
        print("evaluate.py: nothing to do: give --policy SPEC and/or --compare RESULTS.json", file=sys.stderr)
        return 2
    if args.name and len(args.name) != len(args.policy):
        print(f"evaluate.py: {len(args.name)} --name for {len(args.policy)} --policy", file=sys.stderr)
        return 2
    try:
        if args.episodes < 1:
            raise ValueError(f"--episodes must be >= 1, got {args.episodes}")
        tasks = [normalize_task(t) for t in args.tasks]
        compared = load_runs(args.compare) if args.compare else []
        for spec in args.policy:  # fail fast on a bad spec, before any simulation
            make_policy(spec, 1, device=args.device)
    except (PolicySpecError, ValueError, FileNotFoundError) as e:
        print(f"evaluate.py: {e}", file=sys.stderr)
        return 2
    cfg = EvalConfig(
        episodes=args.episodes,
        seed_offset=args.seed_offset,
        num_envs=args.num_envs,
        sim_backend=args.sim_backend,
        device=args.device,
        split=args.split,
        reconfigure=args.reconfigure,
        video_episodes=args.video,
        progress=not args.no_progress,
        env_kwargs=args.env_kwargs,
        other_hand=args.other_hand,
    )
    methods = [(args.name[i] if args.name else policy_label(spec), spec) for i, spec in enumerate(args.policy)]
    outs = {method: os.path.join(args.out, _dirname(method)) for method, _ in methods}
    if args.ray is not None:
        from dexsingrasp_ms.eval.sweep import evaluate_on_ray

        try:
            runs = evaluate_on_ray(methods, tasks, cfg, address=args.ray, chunk_size=args.chunk_size, out_dirs=outs)
        except (ImportError, ValueError) as e:
            print(f"evaluate.py: {e}", file=sys.stderr)
            return 2
    else:
        try:  # (a policy refused on the env's hand, a task option out of range: the message names it)
            runs = [evaluate(spec, tasks, cfg, method=method, out_dir=outs[method]) for method, spec in methods]
        except ValueError as e:
            print(f"evaluate.py: {e}", file=sys.stderr)
            return 2
    for run in runs:
        method, out = run["method"], outs[run["method"]]
        paths = write_reports([run], out, title=method)
        print(f"[evaluate] {method}: {out}/results.json, {paths['markdown']}, {paths['csv']}, {paths['plot']}")
    merged = compared + runs
    if len(merged) > 1 or args.compare:
        paths = write_reports(merged, args.out, title="DexSinGrasp evaluation")
        print(f"[evaluate] merged table of {len(merged)} methods: {paths['markdown']}, {paths['csv']}, {paths['plot']}")
        with open(paths["markdown"]) as f:
            print(f.read())
    elif runs:
        with open(os.path.join(args.out, _dirname(runs[0]["method"]), "table.md")) as f:
            print(f.read())
    return 0


if __name__ == "__main__":
    sys.exit(main())
