"""Evaluation sweeps on a Ray cluster: policies x tasks x seed chunks, one Ray task each.

Episode ``i`` of a task has seed ``seed_offset + i`` wherever it runs, and on the CPU simulator every
round rebuilds the scene (:mod:`.runner`), so an episode's outcome depends on its seed only: a chunk
of episodes ``[start, start + count)`` run by any worker gives the same first-success steps as the
local run, and :func:`merge_chunks` joins the chunks of a task into exactly the local result (SR,
AS, per-episode lists; only ``wall_time_s`` is the sum of the chunks' times). A worker that dies
mid-chunk makes Ray re-run the chunk (:func:`dexsingrasp_ms.ray_jobs.run_jobs`); the merge checks
that every episode appears exactly once. Outputs are the local run's: ``OUT/<task>.json`` as soon as
a task's chunks are all in, then ``results.json`` (:func:`.runner.add_task_result`).

(On the GPU simulator without ``reconfigure`` an episode depends on the episodes before it in its
env, so chunking there changes results; the sweep is meant for CPU workers.)
"""

from __future__ import annotations

import os
import time
from dataclasses import asdict, dataclass

import torch

from dexsingrasp_ms.eval.report import write_json
from dexsingrasp_ms.eval.runner import EvalConfig, add_task_result, evaluate_task, new_run, task_result

DEFAULT_CHUNK = 10


@dataclass(frozen=True)
class Chunk:
    """Episodes ``[start, start + count)`` of ``task`` for the policy ``spec``."""

    method: str
    spec: str
    task: str
    start: int
    count: int


def plan_chunks(policies: list[tuple[str, str]], tasks: list[str], episodes: int, chunk_size: int) -> list[Chunk]:
    """The sweep's jobs: for each (method, spec) and task, ``episodes`` split into chunks."""
    if chunk_size < 1:
        raise ValueError(f"chunk_size must be >= 1, got {chunk_size}")
    if episodes < 1:
        raise ValueError(f"episodes must be >= 1, got {episodes}")
    return [
        Chunk(method, spec, task, start, min(chunk_size, episodes - start))
        for method, spec in policies
        for task in tasks
        for start in range(0, episodes, chunk_size)
    ]


def chunk_config(cfg: EvalConfig, chunk: Chunk) -> EvalConfig:
    return EvalConfig(**{**asdict(cfg), "episodes": chunk.count, "seed_offset": cfg.seed_offset + chunk.start,
                         "progress": False})  # fmt: skip


def run_chunk(chunk: Chunk, cfg: EvalConfig) -> dict:
    """Evaluate one chunk here (what each Ray task runs)."""
    return evaluate_task(chunk.task, chunk.spec, chunk_config(cfg, chunk), method=chunk.method)


def merge_chunks(parts: list[dict], cfg: EvalConfig, method: str, spec: str) -> dict:
    """One task's result from its chunks' results: every seed of ``seed_offset ..
    seed_offset + episodes - 1`` exactly once (else RuntimeError naming the seeds)."""
    parts = sorted(parts, key=lambda p: p["seeds"][0])
    seeds = [s for p in parts for s in p["seeds"]]
    want = list(range(cfg.seed_offset, cfg.seed_offset + cfg.episodes))
    if seeds != want:
        missing = sorted(set(want) - set(seeds))
        extra = sorted(s for s in set(seeds) if seeds.count(s) > 1 or s not in want)
        raise RuntimeError(f"sweep of {method} on {parts[0]['task']}: seeds missing {missing}, duplicated or "
                           f"foreign {extra}")  # fmt: skip
    first = torch.tensor([f for p in parts for f in p["first_success_step"]], dtype=torch.long)
    wall = sum(p["wall_time_s"] for p in parts)
    return task_result(parts[0]["task"], first, parts[0]["max_episode_steps"], cfg, method, spec, wall)


def _eval_chunk(chunk: Chunk, cfg: EvalConfig, cwd: str) -> dict:
    from dexsingrasp_ms.ray_jobs import enter_driver_cwd

    enter_driver_cwd(cwd)
    return run_chunk(chunk, cfg)


def evaluate_on_ray(
    policies: list[tuple[str, str]],
    tasks,
    cfg: EvalConfig,
    address: str | None = None,
    chunk_size: int = DEFAULT_CHUNK,
    out_dirs: dict[str, str] | None = None,
    max_retries: int = 3,
    log=print,
) -> list[dict]:
    """Evaluate every ``(method, spec)`` of ``policies`` on ``tasks`` with Ray; returns one run
    record per policy, as :func:`.runner.evaluate` would (``out_dirs[method]``: its output folder)."""
    from dexsingrasp_ms.policies.specs import make_policy
    from dexsingrasp_ms.ray_jobs import init_ray, run_jobs

    if cfg.video_episodes:
        raise ValueError("videos are recorded by the local evaluator only: drop --video or --ray")
    names = [m for m, _ in policies]
    if len(set(names)) != len(names):
        raise ValueError(f"each policy of a sweep needs its own method name, got {names}")
    for _method, spec in policies:  # a bad spec fails here, before any job is sent
        make_policy(spec, cfg.num_envs, device=cfg.device)
    runs, jobs = {}, []
    for method, spec in policies:
        run, runnable = new_run(method, spec, tasks, cfg, log)
        runs[method] = run
        jobs += plan_chunks([(method, spec)], runnable, cfg.episodes, chunk_size)
    ray = init_ray(address)
    gpus = 1 if ("cuda" in cfg.sim_backend or cfg.device.startswith("cuda")) else 0
    remote = ray.remote(num_cpus=1, num_gpus=gpus, max_retries=max_retries)(_eval_chunk)
    out_dirs = out_dirs or {}
    parts: dict[tuple[str, str], list[dict]] = {}
    t0 = time.time()
    for i, res in run_jobs(remote, jobs, (cfg, os.getcwd())):
        job = jobs[i]
        key = (job.method, job.task)
        parts.setdefault(key, []).append(res)
        if log:
            log(f"[sweep] {i + 1}/{len(jobs)} chunks: {job.method} {job.task} episodes {job.start}.."
                f"{job.start + job.count - 1} ({time.time() - t0:.0f} s)")  # fmt: skip
        if sum(p["episodes"] for p in parts[key]) == cfg.episodes:
            merged = merge_chunks(parts.pop(key), cfg, job.method, job.spec)
            add_task_result(runs[job.method], merged, out_dirs.get(job.method), log)
    if parts:
        raise RuntimeError(f"sweep ended with incomplete tasks: {sorted(parts)}")
    for method, run in runs.items():
        if method in out_dirs:
            write_json(os.path.join(out_dirs[method], "results.json"), run)
    return [runs[m] for m, _ in policies]
