"""Continue a student's behaviour cloning with its point-cloud encoder trained end to end, or frozen.

The shipped student (``scripts/train_dagger.py``) reads a frozen PointNet feature: the encoder is
pre-trained as an autoencoder on round-0 clouds and never sees the labels. This module continues
a trained student on its DAgger rounds' labelled steps in one of two arms with the same budget:

* ``end_to_end=True``: every minibatch's clouds go through the encoder, and the BC loss trains the
  encoder and the policy together (separate learning rates);
* ``end_to_end=False``: the encoder stays frozen, only the policy trains (the control arm).

Both use :func:`dexsingrasp_ms.rl.behaviour_cloning.fit_bc` (cosine lr, weight EMA): its minibatches are step
*indices*, which the prediction function turns into (student state, cloud) pairs. The output is
a regular student checkpoint whose embedded encoder is the trained one, so ``student:PATH`` and
the env's ``student_encoder=PATH`` use it unchanged. ``scripts/finetune_student.py`` is the command line.
"""

from __future__ import annotations

import os
import time
from dataclasses import asdict, dataclass

import torch

from dexsingrasp_ms.cloud_encoder import PointNetEncoder
from dexsingrasp_ms.distill.bc import student_checkpoint
from dexsingrasp_ms.distill.dataset import load_cloud_steps
from dexsingrasp_ms.io_utils import torch_save_atomic
from dexsingrasp_ms.policies.student import load_student_checkpoint, model_from_checkpoint
from dexsingrasp_ms.rl import behaviour_cloning as bcl


@dataclass
class FinetuneConfig:
    student: str = "runs/student/student.pt"
    """the student to continue (network, normaliser and encoder): by default the DAgger run's"""
    data: tuple[str, ...] = ()
    """teacher-data folders (e.g. the DAgger run's rounds/round_000 ... round_004)"""
    out: str = "runs/student_finetune/student.pt"
    end_to_end: bool = True
    """train the encoder with the policy (else: the frozen-encoder control arm)"""
    steps: int = 1500
    batch: int = 64
    lr: float = 1e-4
    """policy learning rate (cosine to lr / 10)"""
    encoder_lr: float = 1e-4
    """encoder learning rate (end_to_end only)"""
    ema: float = 0.999
    seed: int = 0
    stride: int = 1
    """use every stride-th step of each episode (memory: 12 KB of cloud per step)"""

    def validate(self) -> None:
        if not self.data:
            raise ValueError("data: name at least one teacher-data folder")
        for name in ("steps", "batch", "stride"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be >= 1, got {getattr(self, name)}")


def finetune_student(cfg: FinetuneConfig, log=print) -> dict:
    """Run one arm; writes ``cfg.out`` (a student checkpoint) and returns its summary."""
    cfg.validate()
    ckpt = load_student_checkpoint(cfg.student)
    model = model_from_checkpoint(ckpt, cfg.student)
    encoder = PointNetEncoder(**ckpt["encoder_config"])
    encoder.load_state_dict(ckpt["encoder"])
    state, clouds, labels = load_cloud_steps(list(cfg.data), cfg.stride)
    log(f"[finetune] {len(state)} labelled steps from {len(cfg.data)} folders; end_to_end={cfg.end_to_end}")
    encoder.requires_grad_(cfg.end_to_end)
    groups = [dict(params=list(model.parameters()), lr=cfg.lr)]
    if cfg.end_to_end:  # fit_bc's cosine schedule scales this group by encoder_lr / lr
        groups.append(dict(params=list(encoder.parameters()), lr=cfg.encoder_lr, lr_scale=cfg.encoder_lr / cfg.lr))
    opt = torch.optim.Adam(groups)
    both = torch.nn.ModuleDict(dict(policy=model, encoder=encoder))  # EMA over both (a frozen encoder stays)
    index = torch.arange(len(state))[:, None]

    def predict(idx: torch.Tensor) -> torch.Tensor:
        i = idx[:, 0]
        feat = encoder(clouds[i].to(torch.float32))
        return model(torch.cat([state[i], feat], dim=1))

    model.train()
    encoder.train(cfg.end_to_end)
    gen = torch.Generator().manual_seed(cfg.seed)
    t0, every = time.time(), max(1, cfg.steps // 10)

    def report(step: int, loss: torch.Tensor) -> None:  # ten progress lines a run
        if (step + 1) % every == 0 or step + 1 == cfg.steps:
            log(f"[finetune] step {step + 1}/{cfg.steps}: loss {float(loss):.4f}, {time.time() - t0:.0f} s")

    loss = bcl.fit_bc(both, predict, index, labels, cfg.steps, opt, cfg.batch, cfg.lr, cfg.ema, gen, on_step=report)
    model.eval()
    encoder.eval().requires_grad_(False)
    extra = dict(finetune=asdict(cfg), bc_loss=loss, steps=int(len(state)), finetuned_from=cfg.student)
    if "dagger" in ckpt:  # the provenance of the student it continues
        extra["dagger"] = ckpt["dagger"]
    if "hand_env_kwargs" in ckpt:
        extra["hand_env_kwargs"] = ckpt["hand_env_kwargs"]  # the hand it runs on stays with it
    out = student_checkpoint(model, ckpt["network"], encoder, cfg.student, extra)
    os.makedirs(os.path.dirname(os.path.abspath(cfg.out)), exist_ok=True)
    torch_save_atomic(out, cfg.out)
    log(f"[finetune] wrote {cfg.out} (last-10% BC loss {loss:.4f})")
    return dict(out=cfg.out, bc_loss=loss, steps=int(len(state)))


__all__ = ["FinetuneConfig", "finetune_student"]
