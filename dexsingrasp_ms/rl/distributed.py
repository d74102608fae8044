"""Data-parallel training over several processes with ``torch.distributed`` (DDP semantics).

Launch any trainer script under ``torchrun`` and every rank runs the same loop on its own envs::

    torchrun --nproc_per_node 2 scripts/train_ppo.py --env-id DexSinGrasp-SO --run-dir runs/so_ddp
    torchrun --nnodes 2 --nproc_per_node 8 --rdzv-backend c10d --rdzv-endpoint HOST:29400 \\
        scripts/train_ppo.py --sim-backend physx_cuda --num-envs 4096 ...

:func:`setup` reads the variables torchrun sets (``RANK``, ``WORLD_SIZE``, ``LOCAL_RANK``) and joins
the process group (``nccl`` when the networks are on CUDA, ``gloo`` otherwise); without them it
returns the single-process :data:`SINGLE` and every method below is the identity, so a plain
``python scripts/train_ppo.py`` is unchanged.

What the ranks share, so that a step of N ranks on local batches b_1..b_N is the step of one
process on their concatenation (equal local batch sizes):

* gradients: averaged over ranks after ``backward`` (:meth:`Dist.average_gradients`), so the
  gradient of the mean loss over the union of the local minibatches;
* statistics the update reads: per-minibatch advantage normalisation over the union
  (:meth:`Dist.normalize`), the KL that drives the adaptive learning rate (:meth:`Dist.mean`);
* the observation normaliser's update (on the gathered observations, rank order);
* the initial weights (broadcast from rank 0).

Each rank steps its own envs with its own seeds; rank 0 alone logs, evaluates and writes
checkpoints (which keep every rank's RNG state, so a resume restores each rank's stream).
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import torch

from dexsingrasp_ms import seeds

#: env seeds of rank r start at ``seed + r * RANK_SEED_STRIDE`` (disjoint from rank 0's episodes)
RANK_SEED_STRIDE = seeds.RANK_STRIDE


@dataclass(frozen=True)
class Dist:
    """This process's place in the process group (``world_size == 1``: no group)."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0

    @property
    def enabled(self) -> bool:
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    # ------------------------------------------------------------------ collectives
    def average_gradients(self, params) -> None:
        """Replace each parameter's gradient by its mean over ranks (one flat all-reduce)."""
        if not self.enabled:
            return
        grads = [p.grad for p in params if p.grad is not None]
        if not grads:
            return
        flat = torch.cat([g.reshape(-1) for g in grads])
        torch.distributed.all_reduce(flat)
        flat /= self.world_size
        offset = 0
        for g in grads:
            g.copy_(flat[offset : offset + g.numel()].view_as(g))
            offset += g.numel()

    def mean(self, value: float) -> float:
        """The mean of a Python number over ranks."""
        if not self.enabled:
            return value
        t = torch.tensor([float(value)], dtype=torch.float64, device=self._device())
        torch.distributed.all_reduce(t)
        return float(t.item()) / self.world_size

    def normalize(self, x: torch.Tensor, eps: float = 1e-8) -> torch.Tensor:
        """(x - mean) / (std + eps) with the mean and (unbiased) std of x over all ranks together;
        one process: :func:`dexsingrasp_ms.rl.ppo.normalize`."""
        from dexsingrasp_ms.rl import ppo

        if not self.enabled:
            return ppo.normalize(x, eps)
        s = torch.stack([x.sum(), torch.tensor(float(x.numel()), device=x.device, dtype=x.dtype)]).double()
        torch.distributed.all_reduce(s)
        mean = (s[0] / s[1]).to(x.dtype)
        sq = (x - mean).pow(2).sum().double().reshape(1)
        torch.distributed.all_reduce(sq)
        n = float(s[1])
        if n < 2:
            return x - mean
        std = torch.sqrt(sq[0] / (n - 1)).to(x.dtype)
        return (x - mean) / (std + eps)

    def gather_cat(self, x: torch.Tensor) -> torch.Tensor:
        """Every rank's ``x`` (same shape on all ranks) concatenated along dim 0, in rank order."""
        if not self.enabled:
            return x
        parts = [torch.empty_like(x) for _ in range(self.world_size)]
        torch.distributed.all_gather(parts, x.contiguous())
        return torch.cat(parts)

    def gather_objects(self, obj) -> list:
        """Every rank's picklable ``obj``, in rank order (a list of one without a group)."""
        if not self.enabled:
            return [obj]
        out = [None] * self.world_size
        torch.distributed.all_gather_object(out, obj)
        return out

    def broadcast_module(self, module: torch.nn.Module) -> None:
        """Copy rank 0's parameters and buffers into every rank's ``module``."""
        if not self.enabled:
            return
        for t in [*module.parameters(), *module.buffers()]:
            torch.distributed.broadcast(t.data, src=0)

    def barrier(self) -> None:
        if self.enabled:
            torch.distributed.barrier()

    def _device(self) -> torch.device:
        if self.enabled and torch.distributed.get_backend() == "nccl":
            return torch.device("cuda", torch.cuda.current_device())
        return torch.device("cpu")


SINGLE = Dist()


def setup(backend: str = "auto", use_cuda: bool = False) -> Dist:
    """Join the process group described by torchrun's environment variables (``RANK``,
    ``WORLD_SIZE``, ``LOCAL_RANK``, ``MASTER_ADDR``, ``MASTER_PORT``); :data:`SINGLE` without them or
    with ``WORLD_SIZE=1``. ``backend``: "auto" (nccl with ``use_cuda``, else gloo), "gloo" or "nccl"."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return SINGLE
    rank, local_rank = int(os.environ["RANK"]), int(os.environ.get("LOCAL_RANK", "0"))
    if backend == "auto":
        backend = "nccl" if use_cuda else "gloo"
    if backend not in ("gloo", "nccl"):
        raise ValueError(f"dist_backend must be 'auto', 'gloo' or 'nccl', got {backend!r}")
    if use_cuda:
        torch.cuda.set_device(local_rank)
    if not torch.distributed.is_initialized():
        torch.distributed.init_process_group(backend=backend)
    return Dist(rank=rank, world_size=world, local_rank=local_rank)


def teardown(dist: Dist) -> None:
    if dist.enabled and torch.distributed.is_initialized():
        torch.distributed.destroy_process_group()
