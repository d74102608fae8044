"""Steps per second of every DexSinGrasp task on this machine, and our overhead over raw physics.

For each task and observation mode, runs the scripted top-down grasp (real contacts, real
lifting) for ``--steps`` control steps after a warm-up, and splits ``env.step`` time into

* physics: the ``scene.step()`` calls (2 physics substeps per control step), timed in place;
* task: our per-step code (``evaluate`` = distances, reward terms, success; and observations);
* rest: everything else (controllers, ManiSkill's bookkeeping, rendering in point-cloud mode).

``overhead`` = (task + controller time) / physics time: the cost we add on top of PhysX; ``ratio`` =
env.step time / physics time (the whole step, ManiSkill's bookkeeping included). ``--actions``
picks the scripted grasp (``scripted``, real contacts) or seeded uniform random actions
(``random``, the RL regime early in training). Prints a Markdown table; ``--out`` also writes it
as CSV.

    python scripts/benchmark.py                      # all tasks, state and pointcloud
    python scripts/benchmark.py --ids D8 --modes state --steps 300 --actions random
    # the default (locked) palm against the compliant one, under the singulation presses
    python scripts/benchmark.py --ids D4 --modes state --actions singulate \
        --action-config '{}' '{"lock_rotation": false}'
    python scripts/benchmark.py --ids D8 --workers 1 2 4 --steps 600   # CPU env worker processes
    # the two ratios side by side: point-cloud step / state step (rendered and mesh sources) and
    # state step / PhysX, on D-8, R-8 and Irregular beside ManiSkill's RotateSingleObjectInHandLevel0-v1
    python scripts/benchmark.py --ratios

``--workers N ...`` measures instead the training env of ``--num-envs N`` on ``physx_cpu``: N worker
processes (gymnasium's AsyncVectorEnv, forkserver, what the trainers use), state mode, seeded
random actions, with auto-reset; it prints env steps/s over all workers, one env stepped in this
process for comparison, and the throughput predicted from the cost of one worker: the workers step
in lockstep while the learner waits, so with a free core for each worker N workers give N times
the 1-worker rate; with C cores at most C workers run at once.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
import time
from contextlib import contextmanager

import gymnasium as gym
import torch

import dexsingrasp_ms
from dexsingrasp_ms.io_utils import atomic_output
from dexsingrasp_ms.policies import SingulateGraspPolicy, TopDownGraspPolicy


class Timer:
    def __init__(self):
        self.total = 0.0

    @contextmanager
    def __call__(self):
        t = time.perf_counter()
        try:
            yield
        finally:
            self.total += time.perf_counter() - t


def wrap(obj, name, timer):
    """Time ``obj.name`` into ``timer`` (once: wrapping a wrapped method is a no-op)."""
    fn = getattr(obj, name)
    if getattr(fn, "_timed", False):
        return

    def timed(*args, **kwargs):
        with timer():
            return fn(*args, **kwargs)

    timed._timed = True
    setattr(obj, name, timed)


#: ``--modes``: the observation mode and, for point clouds, their source
MODES = {"state": ("state", {}), "pointcloud": ("pointcloud", {}),
         "pointcloud-mesh": ("pointcloud", {"pointcloud_source": "mesh"})}  # fmt: skip
#: ``--ratios``: our tasks, and ManiSkill's in-hand rotation task for reference (1 env, random actions)
RATIO_TASKS = ("DexSinGrasp-D8", "DexSinGrasp-R8", "DexSinGrasp-Irregular", "RotateSingleObjectInHandLevel0-v1")


def bench(
    env_id: str, obs_mode: str, steps: int, warmup: int, actions: str = "scripted", reward_mode: str = "dense",
    action_config: dict | None = None,
) -> dict:
    mode, source = MODES[obs_mode]
    ours = env_id.startswith("DexSinGrasp-")
    render = "none" if mode == "state" or source.get("pointcloud_source") == "mesh" else "cpu"
    hand = dict(action_config=action_config or {}) if ours else {}
    env = gym.make(
        env_id, obs_mode=mode, num_envs=1, sim_backend="physx_cpu", render_backend=render, reward_mode=reward_mode,
        **hand, **source,
    )
    u = env.unwrapped
    physics, task, control = Timer(), Timer(), Timer()
    for name in ("evaluate", "_robot_pieces", "_get_obs_extra"):
        if hasattr(u, name):
            wrap(u, name, task)

    def wrap_scene():
        # a seeded reset rebuilds the scene and the agent on the CPU: time the new ones
        wrap(u.scene, "step", physics)
        wrap(u.agent, "set_action", control)
    state_env = None
    if actions != "random":
        state_env = gym.make(env_id, obs_mode="state", num_envs=1, sim_backend="physx_cpu", render_backend="none",
                             **hand)  # fmt: skip

    gen = torch.Generator().manual_seed(0)

    def run(n):
        done = 0
        while done < n:
            obs, _ = env.reset(seed=done)
            wrap_scene()
            if actions != "random":
                sobs, _ = state_env.reset(seed=done)
                policy = TopDownGraspPolicy(1) if actions == "scripted" else SingulateGraspPolicy(1)
            for _ in range(min(300, n - done)):
                if actions != "random":
                    action = policy(sobs)
                else:
                    action = torch.rand(1, *env.action_space.shape[-1:], generator=gen) * 2 - 1
                obs, _, term, trunc, _ = env.step(action)
                if actions != "random":
                    sobs, *_ = state_env.step(action)
                done += 1
                if term.any() or trunc.any():
                    break

    run(warmup)
    physics.total = task.total = control.total = 0.0
    # time env.step alone: the state twin that drives the policy is stepped outside the clock
    step_time = Timer()
    wrap(env, "step", step_time)
    run(steps)
    env.close()
    if state_env is not None:
        state_env.close()
    total = step_time.total
    return dict(
        task=env_id,
        obs_mode=obs_mode,
        actions=actions,
        reward_mode=reward_mode,
        action_config=json.dumps(action_config or {}),
        steps_per_s=steps / total,
        step_ms=1e3 * total / steps,
        physics_ms=1e3 * physics.total / steps,
        task_ms=1e3 * task.total / steps,
        control_ms=1e3 * control.total / steps,
        rest_ms=1e3 * (total - physics.total - task.total - control.total) / steps,
        overhead=(task.total + control.total) / physics.total,
        ratio=total / physics.total,
    )


def bench_workers(env_id: str, workers: int, steps: int, warmup: int) -> dict:
    """Env steps/s of ``workers`` CPU envs in worker processes (``workers`` 0: one env in this process)."""
    import os

    from dexsingrasp_ms.rl.vec_env import AsyncCPUEnvs, ManiSkillBatchEnv

    if workers == 0:
        envs = ManiSkillBatchEnv(env_id, 1, "physx_cpu", {}, True, "cpu")
    else:
        envs = AsyncCPUEnvs(env_id, workers, {}, True, "cpu")
    gen = torch.Generator().manual_seed(0)
    n = max(1, workers)
    envs.reset(seed=0)
    for _ in range(warmup):
        envs.step(torch.rand(n, envs.act_dim, generator=gen) * 2 - 1)
    t = time.perf_counter()
    for _ in range(steps):
        envs.step(torch.rand(n, envs.act_dim, generator=gen) * 2 - 1)
    total = time.perf_counter() - t
    envs.close()
    return dict(task=env_id, workers=workers, env_steps=n * steps, seconds=total, steps_per_s=n * steps / total,
                cores=os.cpu_count())  # fmt: skip


def main_workers(args) -> None:
    rows = []
    for suffix in args.ids:
        env_id = suffix if suffix.startswith("DexSinGrasp-") else f"DexSinGrasp-{suffix}"
        base = bench_workers(env_id, 0, args.steps, args.warmup)
        rows.append(dict(base, predicted=float("nan")))
        one = None
        for w in sorted(set(args.workers) | {1}):
            row = bench_workers(env_id, w, args.steps, args.warmup)
            one = one or row["steps_per_s"]
            row["predicted"] = min(w, row["cores"]) * one
            rows.append(row)
            print(f"{env_id} {w} workers: {row['steps_per_s']:.0f} env steps/s", file=sys.stderr, flush=True)
    print(f"| task | workers | env steps/s | predicted: min(N, {rows[0]['cores']} cores) x 1-worker rate | "
          "vs in-process |")  # fmt: skip
    print("|---|---|---|---|---|")
    for r in rows:
        base = next(b for b in rows if b["task"] == r["task"] and b["workers"] == 0)
        label = "in-process" if r["workers"] == 0 else str(r["workers"])
        print(f"| {r['task']} | {label} | {r['steps_per_s']:.0f} | {r['predicted']:.0f} | "
              f"{r['steps_per_s'] / base['steps_per_s']:.2f}x |")  # fmt: skip
    if args.out:
        with atomic_output(args.out) as tmp, open(tmp, "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(rows[0]))
            writer.writeheader()
            writer.writerows(rows)


def main_ratios(args) -> None:
    """One run, both ratios side by side (random actions, 1 env, this process)."""
    rows = []
    for env_id in RATIO_TASKS:
        ours = env_id.startswith("DexSinGrasp-")
        r = {m: bench(env_id, m, args.steps, args.warmup, "random", args.reward_mode)
             for m in (("state", "pointcloud", "pointcloud-mesh") if ours else ("state", "pointcloud"))}  # fmt: skip
        rows.append((env_id, r))
        line = ", ".join(f"{m} {x['step_ms']:.2f} ms" for m, x in r.items())
        print(f"{env_id}: {line}", file=sys.stderr, flush=True)
    print("| task | state step ms | physics ms | state step / PhysX | rendered cloud step ms | rendered / state "
          "| mesh cloud step ms | mesh / state |")
    print("|" + "---|" * 8)
    for env_id, r in rows:
        st, pc, mesh = r["state"], r["pointcloud"], r.get("pointcloud-mesh")
        tail = f"{mesh['step_ms']:.2f} | {mesh['step_ms'] / st['step_ms']:.1f}x |" if mesh else "- | - |"
        print(f"| {env_id} | {st['step_ms']:.2f} | {st['physics_ms']:.2f} | {st['ratio']:.1f}x | {pc['step_ms']:.2f} | "
              f"{pc['step_ms'] / st['step_ms']:.1f}x | " + tail)


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--ids", nargs="+", default=[k for k in dexsingrasp_ms.TASKS], help="task suffixes, e.g. SO D8")
    parser.add_argument("--modes", nargs="+", default=["state", "pointcloud"], choices=list(MODES),
                        help="pointcloud: the rendered cloud; pointcloud-mesh: the cloud without rendering")
    parser.add_argument("--steps", type=int, default=600)
    parser.add_argument("--warmup", type=int, default=30)
    parser.add_argument("--actions", default="scripted", choices=["scripted", "singulate", "random"],
                        help="scripted: the top-down grasp; singulate: the singulate-and-grasp controller (the "
                        "fingertip presses on the neighbours); random: seeded uniform actions")
    parser.add_argument("--action-config", type=json.loads, nargs="+", default=[{}], metavar="JSON",
                        help='the hand\'s action_config, one row each, e.g. \'{}\' \'{"lock_rotation": false}\' '
                        "(the default locked palm against the compliant one)")
    parser.add_argument("--reward-mode", default="dense", choices=["dense", "normalized_dense", "sparse", "none"],
                        help="sparse / none: no reward terms are computed (what the imitation trainers and the "
                        "evaluator use)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (1 is fastest for 1 env)")
    parser.add_argument("--out", default=None, help="also write the table as CSV here")
    parser.add_argument("--ratios", action="store_true",
                        help="the two ratios (point-cloud / state step, state step / PhysX) on D-8, R-8, Irregular "
                        "and ManiSkill's RotateSingleObjectInHandLevel0-v1, random actions")
    parser.add_argument("--workers", nargs="+", type=int, default=None, metavar="N",
                        help="benchmark N CPU env worker processes instead (state mode, random actions)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    if args.workers:
        if any(w < 1 for w in args.workers):
            parser.error(f"--workers must be >= 1, got {args.workers}")
        return main_workers(args)
    if args.ratios:
        return main_ratios(args)
    rows = []
    for suffix in args.ids:
        env_id = suffix if suffix.startswith("DexSinGrasp-") else f"DexSinGrasp-{suffix}"
        for mode, action_config in ((m, a) for m in args.modes for a in args.action_config):
            row = bench(env_id, mode, args.steps, args.warmup, args.actions, args.reward_mode, action_config)
            rows.append(row)
            print(
                f"{row['task']:<16} {mode:<10} {row['action_config']} {row['steps_per_s']:7.1f} steps/s"
                f"  physics {row['physics_ms']:.2f} ms"
                f"  task {row['task_ms']:.2f} ms  control {row['control_ms']:.2f} ms  overhead {row['overhead']:.0%}"
                f"  step/physics {row['ratio']:.1f}x",
                file=sys.stderr,
                flush=True,
            )
    header = (
        "| task | obs mode | actions | reward | action_config | steps/s | step ms | physics ms | task ms | control ms "
        "| rest ms | overhead | step/physics |"
    )
    print(header)
    print("|" + "---|" * 13)
    for r in rows:
        print(
            f"| {r['task']} | {r['obs_mode']} | {r['actions']} | {r['reward_mode']} | `{r['action_config']}` | "
            f"{r['steps_per_s']:.1f} | "
            f"{r['step_ms']:.2f} | "
            f"{r['physics_ms']:.2f} | {r['task_ms']:.2f} | {r['control_ms']:.2f} | {r['rest_ms']:.2f} | "
            f"{r['overhead']:.0%} | {r['ratio']:.1f}x |"
        )
    if args.out:
        with atomic_output(args.out) as tmp, open(tmp, "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(rows[0]))
            writer.writeheader()
            writer.writerows(rows)


if __name__ == "__main__":
    main()
