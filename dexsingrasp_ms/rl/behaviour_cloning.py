"""The pieces of the teacher trainer's objective, as small pure functions.

* :func:`bc_loss`: behaviour cloning of the expert's mean action (MSE of the actor's mean).
* :func:`dagger_beta`: the DAgger mixing schedule (probability of executing the expert's action).
* :func:`sample_demo_batch`: a seeded uniform minibatch of labelled steps (:func:`fit_bc`'s default).
* :func:`fit_normalizer`: set the running observation normaliser to a dataset's statistics.
* :func:`fit_bc`: steps of :func:`bc_loss` on uniform minibatches, cosine lr, weight averaging
  (the teacher's and the student's behaviour cloning).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable

import numpy as np
import torch

from dexsingrasp_ms.policies.networks import RunningMeanStd


def bc_loss(pred_mean: torch.Tensor, label: torch.Tensor) -> torch.Tensor:
    """Mean over samples of the summed squared error of the action dims: mean_i ||mu_i - a*_i||^2."""
    if pred_mean.shape != label.shape:
        raise ValueError(f"prediction {tuple(pred_mean.shape)} and label {tuple(label.shape)} differ in shape")
    return (pred_mean - label).pow(2).sum(-1).mean()


def dagger_beta(round_index: int, beta0: float, decay: float) -> float:
    """Round 0 is the expert's own demonstrations (beta 1); round r >= 1 executes the expert's action
    with probability ``beta0 * decay^(r-1)``."""
    if round_index < 0:
        raise ValueError(f"round_index must be >= 0, got {round_index}")
    if round_index == 0:
        return 1.0
    return float(beta0 * decay ** (round_index - 1))


def sample_demo_batch(
    obs: torch.Tensor, label: torch.Tensor, batch_size: int, generator: torch.Generator
) -> tuple[torch.Tensor, torch.Tensor]:
    """``batch_size`` labelled steps drawn uniformly with replacement (seeded by ``generator``)."""
    if obs.shape[0] == 0:
        raise ValueError("the demonstration buffer is empty")
    idx = torch.randint(0, obs.shape[0], (batch_size,), generator=generator)
    return obs[idx], label[idx]


@torch.no_grad()
def fit_normalizer(rms: RunningMeanStd, obs: torch.Tensor) -> None:
    """Reset ``rms`` to the mean and (population) variance of ``obs`` (N, D)."""
    x = obs.reshape(-1, rms.mean.shape[0]).to(torch.float64)
    rms.mean.copy_(x.mean(0))
    rms.var.copy_(x.var(0, unbiased=False))
    rms.count.fill_(float(x.shape[0]))


def fit_bc(
    averaged: torch.nn.Module,
    predict: Callable[[torch.Tensor], torch.Tensor],
    obs: torch.Tensor,
    label: torch.Tensor,
    steps: int,
    optimizer: torch.optim.Optimizer,
    batch_size: int,
    lr: float,
    ema: float,
    generator: torch.Generator,
    sample: Callable[[int, torch.Generator], tuple[torch.Tensor, torch.Tensor]] | None = None,
    on_step: Callable[[int, torch.Tensor], None] | None = None,
) -> float:
    """``steps`` optimiser steps of :func:`bc_loss` (``predict(obs_batch)`` against ``label``) on
    minibatches of :func:`sample_demo_batch`, lr on a cosine from ``lr`` to ``lr / 10`` (times a
    param group's ``lr_scale``, if it has one); with ``ema``
    > 0 the weights of ``averaged`` end as their exponential moving average (torch's
    ``AveragedModel``, decay ``ema``). ``sample(batch_size, generator) -> (obs, label)`` replaces the
    uniform minibatches of ``obs`` / ``label`` (e.g. a fixed mixture of two datasets).
    ``on_step(step, loss)`` is called after each optimiser step (progress reports). Returns the
    mean loss of the last 10% of steps.

    Turns on flushing of denormal floats to zero (process-wide; it stays on): a trained network's
    backward pass produces denormals, which made these steps 3x slower on a CPU (58 vs 18 ms per step
    of the 512-512-256 teacher at batch 512, the R-4 stage's weights)."""
    from torch.optim.swa_utils import AveragedModel, get_ema_multi_avg_fn

    torch.set_flush_denormal(True)

    avg = AveragedModel(averaged, multi_avg_fn=get_ema_multi_avg_fn(ema)) if ema > 0 else None
    sample = sample or functools.partial(sample_demo_batch, obs, label)
    tail: list[float] = []
    for s in range(steps):
        for g in optimizer.param_groups:
            g["lr"] = lr * g.get("lr_scale", 1.0) * (0.1 + 0.9 * 0.5 * (1.0 + math.cos(math.pi * s / max(1, steps))))
        x, y = sample(batch_size, generator)
        loss = bc_loss(predict(x), y)
        if not torch.isfinite(loss):
            raise FloatingPointError(f"behaviour-cloning loss is {float(loss)} at step {s}")
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()
        if avg is not None:
            avg.update_parameters(averaged)
        if s >= int(0.9 * steps):
            tail.append(loss.item())
        if on_step is not None:
            on_step(s, loss.detach())
    if avg is not None and steps > 0:
        with torch.no_grad():
            for p, q in zip(averaged.parameters(), avg.module.parameters(), strict=True):
                p.copy_(q)
    return float(np.mean(tail)) if tail else float("nan")
