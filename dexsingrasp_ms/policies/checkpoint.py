"""State-policy files (a teacher's network, whichever trainer made it): atomic writes, RNG state capture, and
loading with clear errors.

A policy file is a plain dict (loadable with ``torch.load(..., weights_only=True)``)::

    format, algo, iteration, global_step, lr, config (the trainer's config as a dict), obs_dim, act_dim,
    model (ActorCritic state_dict, observation normaliser included), hand_env_kwargs, optimizer(s), rng,
    best, eval, and, for a residual policy (a frozen base plus a learned correction), network (kind, widths)

``format`` is ``FORMAT`` (its string names the trainer that introduced it; behaviour-cloned teachers use it too).
"""

from __future__ import annotations

import os
import random
from pathlib import Path

import numpy as np
import torch

from dexsingrasp_ms.io_utils import copy_atomic, load_torch_file, torch_save_atomic

FORMAT = "dexsingrasp_ms.rl.ppo/1"
REQUIRED_KEYS = ("format", "model", "config", "obs_dim", "act_dim", "iteration")


def atomic_save(obj, path: str | os.PathLike) -> Path:
    """``torch.save`` through a temporary file and ``os.replace``: a reader (or a kill) never sees a
    half-written checkpoint."""
    torch_save_atomic(obj, path)
    return Path(path)


def atomic_copy(src: str | os.PathLike, dst: str | os.PathLike) -> Path:
    """Copy ``src`` onto ``dst`` through a temporary file and ``os.replace``."""
    copy_atomic(src, dst)
    return Path(dst)


def load_checkpoint(path: str | os.PathLike, map_location="cpu") -> dict:
    """Read a checkpoint. Missing file: FileNotFoundError naming it; unreadable, truncated or not a
    policy file: ValueError naming it."""
    ckpt = load_torch_file(path, map_location=map_location, weights_only=True)
    if any(k not in ckpt for k in REQUIRED_KEYS):
        raise ValueError(f"{path} is not a dexsingrasp_ms policy file (missing {list(REQUIRED_KEYS)})")
    if ckpt["format"] != FORMAT:
        raise ValueError(f"checkpoint file {path} has format {ckpt['format']!r}, expected {FORMAT!r}")
    return ckpt


def rng_state() -> dict:
    """The Python, NumPy and torch (CPU and CUDA) RNG states, in weights_only-loadable types."""
    kind, keys, pos, has_gauss, cached = np.random.get_state()
    state = dict(
        python=random.getstate(),
        numpy=(kind, torch.from_numpy(keys.astype(np.int64)), int(pos), int(has_gauss), float(cached)),
        torch=torch.get_rng_state(),
    )
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict) -> None:
    random.setstate(_tuplify(state["python"]))
    kind, keys, pos, has_gauss, cached = state["numpy"]
    np.random.set_state((kind, keys.numpy().astype(np.uint32), pos, has_gauss, cached))
    torch.set_rng_state(state["torch"].cpu())
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all([s.cpu() for s in state["cuda"]])


def _tuplify(x):
    return tuple(_tuplify(v) for v in x) if isinstance(x, (list, tuple)) else x


#: The keys a policy checkpoint keeps when exported for shipping (what ``load_policy`` reads, plus
#: the record of how it was made and how it scored).
POLICY_KEYS = ("format", "algo", "iteration", "global_step", "config", "obs_dim", "act_dim", "model", "eval", "best",
               "history", "progress", "init_from", "init_chain", "hand_env_kwargs", "network", "task")  # fmt: skip


def export_policy(src: str | os.PathLike, dst: str | os.PathLike, **extra) -> Path:
    """Write ``src``'s policy without optimizer, RNG or buffer state (a shippable file of a few MB);
    ``extra`` adds JSON-able notes (e.g. ``command=...``). ``load_policy(dst)`` gives the same policy."""
    ckpt = load_checkpoint(src)
    out = {k: ckpt[k] for k in POLICY_KEYS if k in ckpt}
    out.update(extra, exported_from=os.fspath(src))
    return atomic_save(out, dst)
