"""Collect teacher data for distillation (point clouds, student pieces, teacher mean actions).

    # the paper's set: 1000 successful episodes, D-4/R-4 10% each, D-6/D-8/R-6/R-8 20% each
    python scripts/collect_teacher_data.py --dense-teacher ckpt:runs/curriculum/teacher_D8.pt \\
        --random-teacher ckpt:runs/curriculum/teacher_R8.pt --out outputs/teacher_data
    # the scripted controller as a stand-in teacher, D-4 only (what a CPU laptop can do)
    python scripts/collect_teacher_data.py --mix D4=1 --episodes 200 --out outputs/teacher_data_d4
    # interrupted? run the same command again: it resumes without duplicating episodes
    # on a Ray cluster (one Ray task per chunk; the same files as the local run)
    python scripts/collect_teacher_data.py --mix D4=1 --episodes 200 --out outputs/teacher_data_d4 --ray auto
    # a DAgger round for a routed student's turn student: it drives (beta 0), its R-n teachers label,
    # only on the layouts its router turns (docs/notes/student_dagger.md)
    python scripts/collect_teacher_data.py --mix R4=1 R6=2 R8=2 --teacher R4=ckpt:checkpoints/teacher_rotation_R4.pt \
        R6=ckpt:checkpoints/teacher_rotation_R6.pt R8=ckpt:checkpoints/teacher_rotation_R8.pt --keep-failures \
        --learner checkpoints/student_R.pt --beta 0 --learner-route turned --episodes 100 \
        --max-attempts-factor 30 --seed-offset 520000 --out runs/student_R_turned/round_next

Files (ManiSkill's trajectory format, replayable with
``python -m mani_skill.trajectory.replay_trajectory --traj-path OUT/D4/D4_000000.h5``):
``OUT/<task>/<task>_<first attempt>.h5/.json`` per chunk of ``--chunk-size`` attempts, and
``OUT/collection.json`` with the settings. Attempt i of a task uses seed ``--seed-offset + i``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys

import torch

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

from dexsingrasp_ms.distill.collect import PAPER_MIX, ROUTES, CollectConfig, collect  # noqa: E402


def parse_mix(items: list[str]) -> dict[str, float]:
    mix = {}
    for item in items:
        task, sep, weight = item.partition("=")
        try:
            mix[task] = float(weight) if sep else 1.0
        except ValueError:
            raise SystemExit(f"collect_teacher_data.py: bad --mix entry {item!r} (expected TASK=WEIGHT)") from None
    return mix


def parse_teachers(items: list[str]) -> dict[str, str]:
    out = {}
    for item in items:
        task, sep, spec = item.partition("=")
        if not sep or not spec:
            raise SystemExit(f"collect_teacher_data.py: bad --teacher entry {item!r} (expected TASK=SPEC)")
        out[task] = spec
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", default=CollectConfig.out_dir)
    p.add_argument("--episodes", type=int, default=1000, help="episodes to keep in total")
    p.add_argument("--mix", nargs="+", default=[f"{k}={v}" for k, v in PAPER_MIX.items()], help="TASK=WEIGHT ...")
    p.add_argument("--dense-teacher", default="scripted", help="policy spec for D-n (the D-8 teacher)")
    p.add_argument("--random-teacher", default="scripted", help="policy spec for R-n (the R-8 teacher)")
    p.add_argument("--teacher", nargs="+", default=[], metavar="TASK=SPEC", help="per-task teacher (overrides)")
    p.add_argument("--keep-failures", action="store_true", help="keep unsuccessful episodes too")
    p.add_argument("--seed-offset", type=int, default=CollectConfig.seed_offset)
    p.add_argument("--chunk-size", type=int, default=CollectConfig.chunk_size, help="attempts per file")
    p.add_argument("--max-attempts-factor", type=float, default=CollectConfig.max_attempts_factor)
    p.add_argument("--num-points", type=int, default=1024)
    p.add_argument("--sampler", default="voxel", choices=["voxel", "fps"])
    p.add_argument("--action-noise", type=float, default=0.0, help="std of noise on executed actions (DART)")
    p.add_argument("--learner", default=None, help="a student checkpoint that drives the episodes (DAgger)")
    p.add_argument("--beta", type=float, default=CollectConfig.beta,
                   help="with --learner: probability that a step executes the teacher's action")
    p.add_argument("--learner-route", default=None, choices=ROUTES,
                   help="with a routed --learner: run only the attempts it routes this way")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--ray", nargs="?", const="local", default=None, metavar="ADDRESS",
                   help="run the chunks as Ray tasks (no ADDRESS: a local instance or $RAY_ADDRESS; auto: the cluster)")
    a = p.parse_args(argv)
    torch.set_num_threads(1)
    cfg = CollectConfig(
        out_dir=a.out, episodes=a.episodes, mix=parse_mix(a.mix), dense_teacher=a.dense_teacher,
        random_teacher=a.random_teacher, teachers=parse_teachers(a.teacher), keep_failures=a.keep_failures,
        seed_offset=a.seed_offset,
        chunk_size=a.chunk_size, max_attempts_factor=a.max_attempts_factor, num_points=a.num_points,
        sampler=a.sampler, action_noise=a.action_noise, learner=a.learner, beta=a.beta, learner_route=a.learner_route,
        progress=not a.no_progress,
    )  # fmt: skip
    try:
        if a.ray is not None:
            from dexsingrasp_ms.distill.collect import collect_on_ray

            summary = collect_on_ray(cfg, address=a.ray)
        else:
            summary = collect(cfg)
    except (ValueError, FileNotFoundError, ImportError) as e:
        print(f"collect_teacher_data.py: {e}", file=sys.stderr)
        return 2
    print(json.dumps(summary, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
