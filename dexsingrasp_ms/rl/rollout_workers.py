"""CPU worker processes for the teacher trainer: its labelled rollouts and selection evaluations.

ManiSkill's CPU simulator runs one env per process, so the teacher trainer (``workers=N``) spreads
its episodes over ``N`` processes (``concurrent.futures`` with the ``forkserver`` context), each
holding one state-mode env and the expert, and joins the results in seed order:

* labelled rollouts (:meth:`RolloutWorkers.labelled`): contiguous chunks of a round's seeds, each
  episode with its own RNG stream (:func:`dexsingrasp_ms.rl.labelled_rollouts.episode_stream_seed`), so the
  round's steps are the same for any number of workers;
* evaluations (:meth:`RolloutWorkers.evaluate`): chunks of episodes through
  :func:`dexsingrasp_ms.eval.runner.evaluate_task`, joined by
  :func:`dexsingrasp_ms.eval.sweep.merge_chunks`, equal to the one-process evaluation (each CPU
  episode rebuilds its scene, so it depends on its seed only).

The learner goes to the workers as its network sizes and ``state_dict`` (plain tensors).
"""

from __future__ import annotations

import math
import multiprocessing
import os
import threading
import time
from concurrent.futures import ProcessPoolExecutor

import torch

from dexsingrasp_ms.policies.networks import ActorCritic
from dexsingrasp_ms.rl.labelled_rollouts import LabelledSteps

_WORKER: dict = {}  # per worker process: the env and the expert


def _init_worker(task: str, env_kwargs: dict, expert_spec: str, trainer_pid: int) -> None:
    torch.set_num_threads(1)
    torch.set_flush_denormal(True)  # as the trainer's process (teacher.py): the same actions for any worker count
    _WORKER.update(task=task, env_kwargs=env_kwargs, expert_spec=expert_spec)
    threading.Thread(target=_exit_with, args=(trainer_pid,), daemon=True).start()


def _exit_with(pid: int, period_s: float = 2.0) -> None:
    """End this worker once the trainer process is gone (killed without closing its pool: the
    forkserver's workers would otherwise live on, polling)."""
    while True:
        time.sleep(period_s)
        try:
            with open(f"/proc/{pid}/stat") as f:
                gone = f.read().rsplit(")", 1)[1].split()[0] in ("Z", "X")  # exited, not yet reaped
        except FileNotFoundError:
            gone = True
        except OSError:  # no /proc (not Linux): fall back to a signal probe
            try:
                os.kill(pid, 0)
                gone = False
            except ProcessLookupError:
                gone = True
        if gone:
            os._exit(1)


def _worker_env_and_expert():
    if "env" not in _WORKER:
        from dexsingrasp_ms.policies.specs import make_policy
        from dexsingrasp_ms.rl.labelled_rollouts import make_rollout_env

        _WORKER["env"] = make_rollout_env(_WORKER["task"], _WORKER["env_kwargs"])
        _WORKER["expert"] = make_policy(_WORKER["expert_spec"], 1, device="cpu")
    return _WORKER["env"], _WORKER["expert"]


def _model(arch: dict | None, state: dict | None):
    if arch is None:
        return None
    from dexsingrasp_ms.policies.state_policy import StatePolicy

    model = ActorCritic(**arch)
    model.load_state_dict(state)
    return StatePolicy(model, "cpu")


def _rollout_chunk(seeds: list[int], index_offset: int, arch, state, kwargs: dict) -> LabelledSteps:
    """Labelled rollouts here: the expert labels, with the network (if any) as learner."""
    from dexsingrasp_ms.rl.labelled_rollouts import labelled_rollouts

    env, expert = _worker_env_and_expert()
    return labelled_rollouts(env, expert, seeds, learner=_model(arch, state), index_offset=index_offset, **kwargs)


def _eval_chunk(task: str, arch, state, cfg):
    from dexsingrasp_ms.eval.runner import evaluate_task

    return evaluate_task(task, _model(arch, state), cfg)


def model_arch(model: ActorCritic) -> dict:
    """The constructor arguments that rebuild ``model`` in a worker."""
    return dict(
        obs_dim=model.obs_dim, act_dim=model.act_dim,
        actor_hidden=[m.out_features for m in model.actor if isinstance(m, torch.nn.Linear)][:-1],
        critic_hidden=[m.out_features for m in model.critic if isinstance(m, torch.nn.Linear)][:-1],
        normalize_obs=model.normalize_obs, obs_norm_clip=model.obs_rms.clip, obs_norm_min_var=model.obs_rms.min_var,
    )  # fmt: skip


def _cpu_state(model: ActorCritic) -> dict:
    return {k: v.detach().cpu() for k, v in model.state_dict().items()}


def split(items: list, parts: int) -> list[tuple[int, list]]:
    """``items`` as at most ``parts`` contiguous, near-equal chunks ``(start index, chunk)``."""
    size = max(1, math.ceil(len(items) / max(1, parts)))
    return [(i, items[i : i + size]) for i in range(0, len(items), size)]


class RolloutWorkers:
    """``workers`` processes running one task's rollouts and evaluations (a context manager)."""

    def __init__(self, task: str, env_kwargs: dict, expert_spec: str, workers: int):
        if workers < 1:
            raise ValueError(f"workers must be >= 1, got {workers}")
        self.workers = workers
        self.pool = ProcessPoolExecutor(
            max_workers=workers, mp_context=multiprocessing.get_context("forkserver"), initializer=_init_worker,
            initargs=(task, dict(env_kwargs), expert_spec, os.getpid()),
        )  # fmt: skip
        self.task = task

    def labelled(self, seeds: list[int], learner: ActorCritic | None, episode_rng_seed: int, **kwargs) -> LabelledSteps:
        """:func:`dexsingrasp_ms.rl.labelled_rollouts.labelled_rollouts` of ``seeds`` over the workers (per-episode
        RNG streams from ``episode_rng_seed``; ``kwargs``: its other options except ``generator``,
        ``progress``, ``index_offset``)."""
        kwargs = dict(kwargs, episode_rng_seed=episode_rng_seed)
        arch, state = (model_arch(learner), _cpu_state(learner)) if learner is not None else (None, None)
        futures = [
            self.pool.submit(_rollout_chunk, chunk, start, arch, state, kwargs)
            for start, chunk in split(list(seeds), 4 * self.workers)
        ]
        return LabelledSteps.cat([f.result() for f in futures])

    def evaluate(self, model: ActorCritic, cfg) -> dict:
        """:func:`dexsingrasp_ms.eval.runner.evaluate_task` of the deterministic ``model`` on
        ``cfg.episodes`` seeds, in chunks over the workers; the same result as in one process."""
        from dexsingrasp_ms.eval.sweep import Chunk, chunk_config, merge_chunks

        arch, state = model_arch(model), _cpu_state(model)
        chunks = [Chunk("", "", self.task, start, len(part))
                  for start, part in split(list(range(cfg.episodes)), self.workers)]  # fmt: skip
        futures = [self.pool.submit(_eval_chunk, self.task, arch, state, chunk_config(cfg, c)) for c in chunks]
        return merge_chunks([f.result() for f in futures], cfg, None, None)

    def close(self) -> None:
        self.pool.shutdown(wait=True, cancel_futures=True)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
