"""Behaviour cloning of the vision-based student: MSE to the teacher's mean action.

Purely offline: every epoch visits the training trajectories once in a seeded random order, in
batches of ``batch_trajectories`` whole trajectories (padded, masked), with AdamW. A held-out
``val_fraction`` of trajectories gives the validation MSE; ``best.pt`` keeps the best epoch by it,
``last.pt`` is written every ``checkpoint_every`` epochs and at the end (atomically), and a run in
an output folder that already has ``last.pt`` resumes from it (weights, optimizer, epoch, RNG).

A student checkpoint embeds the frozen encoder (``encoder`` / ``encoder_config``), so it alone is
enough to act: the env loads the encoder from it (``student_encoder=PATH``) and the policy the
network (:mod:`dexsingrasp_ms.policies.student`).
"""

from __future__ import annotations

import math
import os
import sys
import time
from dataclasses import asdict, dataclass, field

import torch

from dexsingrasp_ms.cloud_encoder import load_encoder
from dexsingrasp_ms.distill.dataset import StudentDataset, build_student_dataset, trajectory_batch
from dexsingrasp_ms.envs.observation import STUDENT_DIM, STUDENT_STATE_PIECES
from dexsingrasp_ms.io_utils import torch_save_atomic
from dexsingrasp_ms.policies.student import CHECKPOINT_KIND, FORMAT_VERSION, load_student_checkpoint
from dexsingrasp_ms.policies.student_networks import build_student


@dataclass
class BCConfig:
    epochs: int = 200
    batch_trajectories: int = 12
    """trajectories per batch (the paper: 12 x up to 300 steps)."""
    lr: float = 1e-4
    weight_decay: float = 0.01
    network: str = "mlp"
    """``mlp`` or ``transformer`` (per-group tokens)."""
    network_kwargs: dict = field(default_factory=dict)
    val_fraction: float = 0.1
    seed: int = 0
    checkpoint_every: int = 5
    max_trajectories: int | None = None
    device: str = "cpu"
    progress: bool = True


def _as_list(x) -> list:
    return [x] if isinstance(x, (str, os.PathLike)) else list(x)


def _split(n: int, val_fraction: float, seed: int) -> tuple[list[int], list[int]]:
    g = torch.Generator().manual_seed(seed + 1)
    perm = torch.randperm(n, generator=g).tolist()
    n_val = int(math.floor(n * val_fraction)) if n > 1 else 0
    return perm[n_val:], perm[:n_val]


def masked_mse(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Mean squared error over the valid steps (mask (B, T)) and action dims."""
    err = ((pred - target) ** 2).mean(-1)
    return (err * mask).sum() / mask.sum().clamp(min=1)


@torch.no_grad()
def evaluate_mse(model, ds: StudentDataset, idx: list[int], batch: int, device) -> float | None:
    if not idx:
        return None
    model.eval()
    total, steps = 0.0, 0
    for i in range(0, len(idx), batch):
        obs, act, mask = (x.to(device) for x in trajectory_batch(ds, idx[i : i + batch]))
        err = ((model(obs) - act) ** 2).mean(-1)
        total += float((err * mask).sum())
        steps += int(mask.sum())
    model.train()
    return total / max(steps, 1)


def student_checkpoint(model, network: str, encoder, encoder_path, extra: dict | None = None) -> dict:
    """The dict a student checkpoint holds: what :class:`~dexsingrasp_ms.policies.student.StudentPolicy` and the env's
    ``student_encoder=PATH`` read (network, weights, the frozen encoder) plus ``extra`` (training state, provenance)."""
    return dict(
        kind=CHECKPOINT_KIND, format_version=FORMAT_VERSION, network=network, network_config=model.config,
        model=model.state_dict(), encoder=encoder.state_dict(), encoder_config=encoder.config,
        encoder_path=str(encoder_path), student_state_pieces=STUDENT_STATE_PIECES, **(extra or {}),
    )  # fmt: skip


def train_student(
    data_dir, encoder_path: str, out_dir: str, cfg: BCConfig | None = None, resume: bool = True, log=print
) -> dict:
    """Train (or resume training) a student on the teacher data in ``data_dir`` (a folder or a list) with the frozen
    encoder ``encoder_path``; writes ``out_dir/last.pt`` and ``out_dir/best.pt``; returns a summary."""
    cfg = cfg or BCConfig()
    if cfg.epochs < 0 or cfg.batch_trajectories < 1:
        raise ValueError(f"epochs must be >= 0 and batch_trajectories >= 1, got {cfg.epochs}, {cfg.batch_trajectories}")
    device = torch.device(cfg.device)
    last_path, best_path = os.path.join(out_dir, "last.pt"), os.path.join(out_dir, "best.pt")
    ckpt = load_student_checkpoint(last_path) if resume and os.path.isfile(last_path) else None
    encoder = load_encoder(encoder_path)
    ds = build_student_dataset(data_dir, encoder, cfg.max_trajectories, progress=cfg.progress)
    if len(ds) == 0:
        raise ValueError(f"{data_dir}: no trajectories to train on")
    train_idx, val_idx = _split(len(ds), cfg.val_fraction, cfg.seed)

    with torch.random.fork_rng():
        torch.manual_seed(cfg.seed)
        model = build_student(cfg.network, obs_dim=STUDENT_DIM, **cfg.network_kwargs)
    mean, std = ds.normalizer()
    model.set_normalizer(mean, std)
    model.to(device)
    opt = torch.optim.AdamW(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    gen = torch.Generator().manual_seed(cfg.seed)
    epoch, history, best = 0, [], math.inf
    if ckpt is not None:
        if ckpt["network"] != cfg.network:
            raise ValueError(f"{last_path} holds a {ckpt['network']!r} student; this run asks for {cfg.network!r}")
        model.load_state_dict(ckpt["model"])
        opt.load_state_dict(ckpt["optimizer"])
        gen.set_state(ckpt["rng"])
        epoch, history, best = int(ckpt["epoch"]), list(ckpt["history"]), float(ckpt["best_val"])
        log(f"[bc] resuming {last_path} at epoch {epoch}")

    data_dirs = [str(d) for d in _as_list(data_dir)]

    def checkpoint(path: str) -> None:
        extra = dict(
            optimizer=opt.state_dict(), epoch=epoch, history=history, best_val=best, rng=gen.get_state(),
            config=asdict(cfg), dataset=dict(ds.summary(), data_dirs=data_dirs),
        )  # fmt: skip
        torch_save_atomic(student_checkpoint(model, cfg.network, encoder, encoder_path, extra), path)

    bar = None
    if cfg.progress:
        from tqdm import tqdm

        bar = tqdm(total=cfg.epochs, initial=min(epoch, cfg.epochs), desc="bc", unit="epoch", file=sys.stderr)
    t0 = time.time()
    try:
        while epoch < cfg.epochs:
            order = [train_idx[i] for i in torch.randperm(len(train_idx), generator=gen).tolist()]
            total, steps = 0.0, 0
            for i in range(0, len(order), cfg.batch_trajectories):
                obs, act, mask = (x.to(device) for x in trajectory_batch(ds, order[i : i + cfg.batch_trajectories]))
                loss = masked_mse(model(obs), act, mask)
                if not torch.isfinite(loss):
                    raise FloatingPointError(f"behaviour-cloning loss is {float(loss)} at epoch {epoch}")
                opt.zero_grad(set_to_none=True)
                loss.backward()
                opt.step()
                total += float(loss.detach()) * int(mask.sum())
                steps += int(mask.sum())
            epoch += 1
            val = evaluate_mse(model, ds, val_idx, cfg.batch_trajectories, device)
            history.append(dict(epoch=epoch, train_mse=total / max(steps, 1), val_mse=val))
            score = val if val is not None else history[-1]["train_mse"]
            if score < best:
                best = score
                checkpoint(best_path)
            if epoch % cfg.checkpoint_every == 0 or epoch == cfg.epochs:
                checkpoint(last_path)
            if bar is not None:
                bar.update(1)
                bar.set_postfix(train=f"{history[-1]['train_mse']:.4f}", val="-" if val is None else f"{val:.4f}")
    finally:
        if bar is not None:
            bar.close()
    if not os.path.isfile(last_path) or epoch == 0:
        checkpoint(last_path)
    if not os.path.isfile(best_path):
        checkpoint(best_path)
    return dict(
        epochs=epoch, history=history[-3:], best_val=best, dataset=ds.summary(), train_trajectories=len(train_idx),
        val_trajectories=len(val_idx), wall_time_s=round(time.time() - t0, 1), last=last_path, best=best_path,
    )  # fmt: skip
