"""Pre-training of the point-cloud autoencoder.

:func:`pretrain_autoencoder` trains a :class:`PointCloudAutoencoder` on a tensor of clouds with Adam on the Chamfer
loss, checkpointing atomically and resuming from its own checkpoint. :func:`dexsingrasp_ms.cloud_encoder.load_encoder`
rebuilds the frozen
:class:`PointNetEncoder` from such a checkpoint, or from any checkpoint dict with ``"encoder"`` and
``"encoder_config"`` keys (e.g. a student checkpoint that embeds its encoder).

Checkpoint dict (``torch.save``)::

    kind="pointnet_autoencoder", format_version=1, encoder_config, num_points, encoder, decoder, optimizer,
    epoch (epochs completed), history ([{epoch, train_chamfer, val_chamfer}]), rng (shuffle generator state), config
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path

import torch
from torch import Tensor
from tqdm import tqdm

from dexsingrasp_ms.cloud_encoder import PointCloudAutoencoder
from dexsingrasp_ms.io_utils import load_torch_file, torch_save_atomic

CHECKPOINT_KIND = "pointnet_autoencoder"
FORMAT_VERSION = 1


@dataclass
class PretrainConfig:
    epochs: int = 50
    """total number of epochs (a resumed run continues up to this count)"""
    batch_size: int = 64
    lr: float = 1e-3
    weight_decay: float = 0.0
    seed: int = 0
    """seeds the weight init, the train/val split and the per-epoch shuffles"""
    checkpoint_every: int = 1
    """write a checkpoint every this many epochs (and always at the end)"""
    val_fraction: float = 0.1
    """fraction of the clouds held out for the validation Chamfer (0: no validation set)"""


def _split(m: int, val_fraction: float, seed: int) -> tuple[Tensor, Tensor]:
    """Deterministic train / val index split of ``m`` clouds (at least one training cloud)."""
    perm = torch.randperm(m, generator=torch.Generator().manual_seed(seed + 1))
    n_val = min(int(round(m * val_fraction)), m - 1) if val_fraction > 0 else 0
    return perm[n_val:], perm[:n_val]


@torch.no_grad()
def _evaluate(model: PointCloudAutoencoder, clouds: Tensor, batch_size: int) -> float:
    model.eval()
    total = 0.0
    for i in range(0, len(clouds), batch_size):
        batch = clouds[i : i + batch_size]
        total += float(model.loss(batch)) * len(batch)
    return total / len(clouds)


def pretrain_autoencoder(
    clouds: Tensor,
    out_path: str | os.PathLike,
    cfg: PretrainConfig | None = None,
    resume: bool = True,
    progress: bool = True,
    log: Callable[[str], object] = print,
) -> dict:
    """Train ``PointCloudAutoencoder(num_points=N)`` on ``clouds`` (M, N, 3) and checkpoint it to ``out_path``.

    Trains on ``clouds.device``. With ``resume`` and an existing ``out_path`` the run continues from the saved
    epoch (weights, optimizer and shuffle generator restored: 2 epochs + resume to 4 == 4 straight epochs).
    Returns ``{"train_chamfer", "val_chamfer", "epochs_run", "epoch", "path"}`` (Chamfer of the last epoch;
    ``val_chamfer`` is None without a validation set; ``epochs_run`` counts this call's epochs only).
    """
    cfg = cfg or PretrainConfig()
    if clouds.dim() != 3 or clouds.shape[-1] != 3 or len(clouds) < 1:
        raise ValueError(f"clouds must be a non-empty (M, N, 3) tensor, got {tuple(clouds.shape)}")
    out_path = Path(out_path)
    clouds = clouds.float()
    device = clouds.device
    num_points = clouds.shape[1]

    with torch.random.fork_rng(devices=[]):  # seeded init without disturbing the caller's global RNG
        torch.manual_seed(cfg.seed)
        model = PointCloudAutoencoder(num_points=num_points).to(device)
    optim = torch.optim.Adam(model.parameters(), lr=cfg.lr, weight_decay=cfg.weight_decay)
    gen = torch.Generator().manual_seed(cfg.seed)
    train_idx, val_idx = _split(len(clouds), cfg.val_fraction, cfg.seed)
    train, val = clouds[train_idx.to(device)], clouds[val_idx.to(device)]

    start, history = 0, []
    if resume and out_path.exists():
        start, history = _resume(out_path, model, optim, gen, num_points, device)
        log(f"resuming autoencoder pre-training from {out_path} at epoch {start}/{cfg.epochs}")

    def save(epoch: int) -> None:
        _save(out_path, model, optim, gen, epoch, history, cfg)

    bar = tqdm(range(start, cfg.epochs), initial=start, total=cfg.epochs, disable=not progress, unit="epoch")
    bar.set_description("pretrain autoencoder")
    for epoch in bar:
        train_cd = _train_epoch(model, optim, train, cfg.batch_size, gen)
        val_cd = _evaluate(model, val, cfg.batch_size) if len(val) else None
        if not math.isfinite(train_cd):
            raise FloatingPointError(f"autoencoder pre-training diverged at epoch {epoch + 1} (loss {train_cd})")
        history.append({"epoch": epoch + 1, "train_chamfer": train_cd, "val_chamfer": val_cd})
        bar.set_postfix(train=f"{train_cd:.3e}", val="-" if val_cd is None else f"{val_cd:.3e}")
        if (epoch + 1) % max(cfg.checkpoint_every, 1) == 0 or epoch + 1 == cfg.epochs:
            save(epoch + 1)
    bar.close()

    epochs_run = max(cfg.epochs - start, 0)
    if epochs_run == 0 and not out_path.exists():
        save(start)
    last = history[-1] if history else {"train_chamfer": None, "val_chamfer": None}
    summary = {
        "train_chamfer": last["train_chamfer"],
        "val_chamfer": last["val_chamfer"],
        "epochs_run": epochs_run,
        "epoch": max(start, cfg.epochs),
        "path": str(out_path),
    }
    log(
        f"autoencoder pre-training: {epochs_run} epoch(s) run, epoch {summary['epoch']}, "
        f"train Chamfer {summary['train_chamfer']}, val Chamfer {summary['val_chamfer']} -> {out_path}"
    )
    return summary


def _resume(path: Path, model: PointCloudAutoencoder, optim, gen: torch.Generator, num_points: int, device):
    """Restore a pre-training checkpoint into ``model``, ``optim`` and ``gen``; returns (epoch, history)."""
    ckpt = load_torch_file(path, device, weights_only=True)
    if ckpt.get("kind") != CHECKPOINT_KIND or ckpt.get("num_points") != num_points:
        raise ValueError(
            f"cannot resume from {path}: kind={ckpt.get('kind')!r}, num_points={ckpt.get('num_points')!r} "
            f"(expected {CHECKPOINT_KIND!r}, {num_points})"
        )
    try:
        model.encoder.load_state_dict(ckpt["encoder"])
        model.decoder.load_state_dict(ckpt["decoder"])
        optim.load_state_dict(ckpt["optimizer"])
        gen.set_state(ckpt["rng"])
    except (KeyError, RuntimeError, ValueError, TypeError) as e:
        raise ValueError(f"cannot resume from {path}: {type(e).__name__}: {e}") from e
    return int(ckpt["epoch"]), list(ckpt.get("history", []))


def _save(path: Path, model: PointCloudAutoencoder, optim, gen: torch.Generator, epoch: int, history: list,
          cfg: PretrainConfig) -> None:  # fmt: skip
    torch_save_atomic(
        {
            "kind": CHECKPOINT_KIND,
            "format_version": FORMAT_VERSION,
            "encoder_config": dict(model.encoder.config),
            "num_points": model.num_points,
            "encoder": model.encoder.state_dict(),
            "decoder": model.decoder.state_dict(),
            "optimizer": optim.state_dict(),
            "epoch": epoch,
            "history": history,
            "rng": gen.get_state(),
            "config": asdict(cfg),
        },
        path,
    )


def _train_epoch(model: PointCloudAutoencoder, optim, train: Tensor, batch_size: int, gen: torch.Generator) -> float:
    """One shuffled pass over ``train``; returns the mean Chamfer loss."""
    model.train()
    total = 0.0
    for idx in torch.randperm(len(train), generator=gen).split(batch_size):
        batch = train[idx.to(train.device)]
        loss = model.loss(batch)
        optim.zero_grad(set_to_none=True)
        loss.backward()
        optim.step()
        total += float(loss.detach()) * len(batch)
    return total / len(train)
