"""Per-step numeric constants as cached 0-d float32 tensors.

An op between a tensor and a Python number first wraps the number into a new double tensor and
converts it to the tensor's dtype: on a CPU with one env that is about half the cost of the op
itself (1.1 us against 2.3 us for ``x * 0.2`` on a (1, 22) tensor). ``scalar(0.2, x.device)`` is the
same float32 value made once, so the results are bit for bit those of ``x * 0.2`` (a float32 op casts
its Python-number operand to float32 too). For float32 tensors on the step path only (with a float64
tensor the constant would enter rounded to float32); elsewhere plain numbers read better.
"""

from __future__ import annotations

import functools

import torch


@functools.lru_cache(maxsize=256)
def scalar(value: float, device: torch.device | str = "cpu") -> torch.Tensor:
    """``value`` as a 0-d float32 tensor on ``device``, made once per (value, device). Do not modify it."""
    return torch.tensor(float(value), dtype=torch.float32, device=device)
