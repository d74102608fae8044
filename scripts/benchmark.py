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
"""

from __future__ import annotations

import argparse
import csv
import sys
import time
from contextlib import contextmanager

import gymnasium as gym
import torch

import dexsingrasp_ms
from dexsingrasp_ms.io_utils import atomic_output
from dexsingrasp_ms.policies import TopDownGraspPolicy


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


def bench(env_id: str, obs_mode: str, steps: int, warmup: int, actions: str = "scripted") -> dict:
    render = "none" if obs_mode == "state" else "cpu"
    env = gym.make(env_id, obs_mode=obs_mode, num_envs=1, sim_backend="physx_cpu", render_backend=render)
    u = env.unwrapped
    physics, task, control = Timer(), Timer(), Timer()
    for name in ("evaluate", "_robot_pieces", "_get_obs_extra"):
        wrap(u, name, task)

    def wrap_scene():
        # a seeded reset rebuilds the scene and the agent on the CPU: time the new ones
        wrap(u.scene, "step", physics)
        wrap(u.agent, "set_action", control)
    state_env = gym.make(env_id, obs_mode="state", num_envs=1, sim_backend="physx_cpu", render_backend="none")

    gen = torch.Generator().manual_seed(0)

    def run(n):
        done = 0
        while done < n:
            obs, _ = env.reset(seed=done)
            wrap_scene()
            if actions == "scripted":
                sobs, _ = state_env.reset(seed=done)
                policy = TopDownGraspPolicy(1)
            for _ in range(min(300, n - done)):
                action = policy(sobs) if actions == "scripted" else torch.rand(1, 22, generator=gen) * 2 - 1
                obs, _, term, trunc, _ = env.step(action)
                if actions == "scripted":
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
    state_env.close()
    total = step_time.total
    return dict(
        task=env_id,
        obs_mode=obs_mode,
        actions=actions,
        steps_per_s=steps / total,
        step_ms=1e3 * total / steps,
        physics_ms=1e3 * physics.total / steps,
        task_ms=1e3 * task.total / steps,
        control_ms=1e3 * control.total / steps,
        rest_ms=1e3 * (total - physics.total - task.total - control.total) / steps,
        overhead=(task.total + control.total) / physics.total,
        ratio=total / physics.total,
    )


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--ids", nargs="+", default=[k for k in dexsingrasp_ms.TASKS], help="task suffixes, e.g. SO D8")
    parser.add_argument("--modes", nargs="+", default=["state", "pointcloud"], choices=["state", "pointcloud"])
    parser.add_argument("--steps", type=int, default=600)
    parser.add_argument("--warmup", type=int, default=30)
    parser.add_argument("--actions", default="scripted", choices=["scripted", "random"])
    parser.add_argument("--threads", type=int, default=1, help="torch threads (1 is fastest for 1 env)")
    parser.add_argument("--out", default=None, help="also write the table as CSV here")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    rows = []
    for suffix in args.ids:
        env_id = suffix if suffix.startswith("DexSinGrasp-") else f"DexSinGrasp-{suffix}"
        for mode in args.modes:
            row = bench(env_id, mode, args.steps, args.warmup, args.actions)
            rows.append(row)
            print(
                f"{row['task']:<16} {mode:<10} {row['steps_per_s']:7.1f} steps/s  physics {row['physics_ms']:.2f} ms"
                f"  task {row['task_ms']:.2f} ms  control {row['control_ms']:.2f} ms  overhead {row['overhead']:.0%}"
                f"  step/physics {row['ratio']:.1f}x",
                file=sys.stderr,
                flush=True,
            )
    header = (
        "| task | obs mode | actions | steps/s | step ms | physics ms | task ms | control ms | rest ms "
        "| overhead | step/physics |"
    )
    print(header)
    print("|" + "---|" * 11)
    for r in rows:
        print(
            f"| {r['task']} | {r['obs_mode']} | {r['actions']} | {r['steps_per_s']:.1f} | {r['step_ms']:.2f} | "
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
