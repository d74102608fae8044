"""Ray, the optional engine of the cluster sweeps (``pip install -e '.[distributed]'``).

Ray is imported only here and only when a sweep runs (``scripts/evaluate.py --ray``,
``scripts/collect_teacher_data.py --ray``). :func:`init_ray` joins a running cluster (``ADDRESS``:
``auto``, ``HOST:6379`` or ``ray://HOST:10001``; or the ``RAY_ADDRESS`` variable) or starts a local
instance. The workers must be able to import ``dexsingrasp_ms`` (the same virtual environment on
every node) and, for checkpoints given as relative paths, see the driver's working directory
(a shared filesystem); each job changes into it when it exists on its node.

:func:`run_jobs` runs one remote function over a list of jobs, at most ``window`` in flight, and
hands results back **in job order** as soon as the next one is ready. A job whose worker process
dies (killed, out of memory, node lost) is re-executed by Ray (``max_retries``); a job is
identified by its index, so a retried job can neither duplicate nor drop a result.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator


def import_ray():
    try:
        import ray
    except ImportError as e:
        raise ImportError(
            "the --ray sweeps need Ray, an optional extra: pip install -e '.[distributed]'"
        ) from e
    return ray


def init_ray(address: str | None = None, num_cpus: int | None = None):
    """Ray, connected: reuses an initialised session; ``address`` None (or "local", what the
    scripts' bare ``--ray`` gives) starts a local instance (or joins ``RAY_ADDRESS``), else joins
    that cluster."""
    ray = import_ray()
    if not ray.is_initialized():
        kwargs = dict(include_dashboard=False, log_to_driver=True)
        if address in (None, "", "local"):
            if num_cpus is not None:
                kwargs["num_cpus"] = num_cpus
            ray.init(**kwargs)
        else:
            ray.init(address=address, **kwargs)
    return ray


def enter_driver_cwd(cwd: str) -> None:
    """In a worker: work in the driver's directory when this node has it (relative paths then mean
    what they meant to the driver), and use one torch thread (one job per CPU)."""
    import torch

    torch.set_num_threads(1)
    if cwd and os.path.isdir(cwd):
        os.chdir(cwd)


def run_jobs(
    remote_fn, jobs: list, args: tuple = (), window: int | None = None, cancel: Callable[[], bool] | None = None
) -> Iterator[tuple[int, object]]:
    """Run ``remote_fn.remote(job, *args)`` for every job and yield ``(index, result)`` in job order.

    At most ``window`` jobs are in flight (default: twice the cluster's CPUs). After each yield,
    ``cancel()`` returning True stops the sweep: jobs not yet yielded are cancelled, none is
    submitted any more (e.g. a collection that has kept enough episodes)."""
    ray = import_ray()
    if window is None:
        window = max(1, 2 * int(ray.cluster_resources().get("CPU", 1)))
    pending: dict = {}  # ObjectRef -> index
    done: dict[int, object] = {}
    submitted = 0
    next_out = 0
    try:
        while next_out < len(jobs):
            while submitted < len(jobs) and len(pending) < window:
                pending[remote_fn.remote(jobs[submitted], *args)] = submitted
                submitted += 1
            while next_out not in done:
                ready, _ = ray.wait(list(pending), num_returns=1)
                for ref in ready:
                    done[pending.pop(ref)] = ray.get(ref)
            while next_out in done:
                yield next_out, done.pop(next_out)
                next_out += 1
                if cancel is not None and cancel():
                    return
    finally:
        for ref in pending:
            ray.cancel(ref, force=True)
