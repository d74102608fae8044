"""Point-cloud encoder for the student policy: a small PointNet and its pre-training autoencoder.

* :func:`chamfer_distance` - symmetric Chamfer distance between batches of clouds (matmul expansion, no cdist).
* :class:`PointNetEncoder` - permutation-invariant cloud -> 128-D feature (no BatchNorm: the student runs at batch 1).
* :class:`PointCloudAutoencoder` - the encoder plus an MLP decoder that reconstructs the cloud around its centroid;
  trained with the Chamfer loss by :mod:`dexsingrasp_ms.distill.pretrain`, then the encoder is frozen.
* :func:`load_encoder` - the frozen encoder of a checkpoint; :func:`encode_clouds` - the student's 128-D feature
  (what the env's ``student_encoder`` observation and the distillation data both compute).
"""

from __future__ import annotations

import os
from collections.abc import Sequence

import numpy as np
import torch
from torch import Tensor, nn

from dexsingrasp_ms import scene_config as sc
from dexsingrasp_ms.io_utils import load_torch_file


def _pairwise_sq_dist(a: Tensor, b: Tensor) -> Tensor:
    """(B, N, 3), (B, M, 3) -> (B, N, M) squared distances, as |a|^2 + |b|^2 - 2 a.b clamped at 0."""
    aa = (a * a).sum(-1, keepdim=True)  # (B, N, 1)
    bb = (b * b).sum(-1).unsqueeze(-2)  # (B, 1, M)
    return (aa + bb - 2.0 * a @ b.transpose(-1, -2)).clamp_min_(0.0)


def chamfer_distance(a: Tensor, b: Tensor, squared: bool = True) -> Tensor:
    """Symmetric Chamfer distance, one value per batch element: ``(B,)``.

    ``mean_a min_b d(a, b) + mean_b min_a d(a, b)`` with ``d`` the squared Euclidean distance (``squared=True``,
    the training loss) or the Euclidean distance (``squared=False``: a sum of mean nearest-neighbour distances, in
    the cloud's units, i.e. metres). ``a``: (B, N, 3), ``b``: (B, M, 3).
    """
    if a.dim() != 3 or b.dim() != 3 or a.shape[0] != b.shape[0] or a.shape[-1] != b.shape[-1]:
        raise ValueError(f"chamfer_distance expects (B, N, D) and (B, M, D), got {tuple(a.shape)}, {tuple(b.shape)}")
    d = _pairwise_sq_dist(a, b)
    d_ab = d.min(dim=2).values  # (B, N): nearest b for each a
    d_ba = d.min(dim=1).values  # (B, M): nearest a for each b
    if not squared:
        d_ab, d_ba = d_ab.sqrt(), d_ba.sqrt()
    return d_ab.mean(-1) + d_ba.mean(-1)


def _mlp(dims: Sequence[int], out_activation: bool) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i in range(len(dims) - 1):
        layers.append(nn.Linear(dims[i], dims[i + 1]))
        if out_activation or i < len(dims) - 2:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


class PointNetEncoder(nn.Module):
    """PointNet-style encoder: ``(..., N, 3)`` xyz -> ``(..., feature_dim)``.

    Each point gets 6 input channels: its xyz minus the cloud mean (centred shape) and the cloud mean itself
    (position). A shared per-point MLP (Linear + ReLU, 6 -> 64 -> 128 -> 256) is followed by max + mean pooling
    over the points (the two pooled 256-D vectors are summed) and a head MLP (256 -> 256 -> feature_dim, ReLU in
    between, linear output). Exactly permutation invariant (up to float rounding in the means).
    """

    def __init__(
        self, feature_dim: int = 128, point_dims: Sequence[int] = (64, 128, 256), head_dims: Sequence[int] = (256,)
    ):
        super().__init__()
        self.config = dict(feature_dim=int(feature_dim), point_dims=tuple(point_dims), head_dims=tuple(head_dims))
        self.feature_dim = int(feature_dim)
        self.point_mlp = _mlp([6, *point_dims], out_activation=True)
        self.head = _mlp([point_dims[-1], *head_dims, feature_dim], out_activation=False)

    def forward(self, xyz: Tensor) -> Tensor:
        if xyz.dim() < 2 or xyz.shape[-1] != 3:
            raise ValueError(f"PointNetEncoder expects (..., N, 3) points, got {tuple(xyz.shape)}")
        lead = xyz.shape[:-2]
        x = xyz.reshape(-1, *xyz.shape[-2:])  # (B, N, 3)
        mean = x.mean(dim=1, keepdim=True)
        feat = torch.cat([x - mean, mean.expand_as(x)], dim=-1)  # (B, N, 6)
        h = self.point_mlp(feat)  # (B, N, 256)
        pooled = h.max(dim=1).values + h.mean(dim=1)  # max + mean pooled, summed
        return self.head(pooled).reshape(*lead, self.feature_dim)


class PointCloudAutoencoder(nn.Module):
    """:class:`PointNetEncoder` + MLP decoder (feature -> 256 -> 512 -> num_points * 3).

    The decoder outputs per-point offsets that are added to the input cloud's mean, so it reconstructs the shape
    relative to the centroid (the position comes through exactly).
    """

    def __init__(
        self, num_points: int = 1024, encoder: PointNetEncoder | None = None, decoder_dims: Sequence[int] = (256, 512)
    ):
        super().__init__()
        self.num_points = int(num_points)
        self.encoder = encoder if encoder is not None else PointNetEncoder()
        self.decoder = _mlp([self.encoder.feature_dim, *decoder_dims, self.num_points * 3], out_activation=False)

    def forward(self, xyz: Tensor) -> Tensor:
        """(B, N, 3) -> reconstruction (B, num_points, 3)."""
        offsets = self.decoder(self.encoder(xyz)).reshape(xyz.shape[0], self.num_points, 3)
        return offsets + xyz.mean(dim=1, keepdim=True)

    def loss(self, xyz: Tensor) -> Tensor:
        """Mean (over the batch) squared Chamfer distance between the reconstruction and ``xyz``."""
        return chamfer_distance(self(xyz), xyz).mean()


def load_encoder(path: str | os.PathLike, device: str | torch.device = "cpu") -> PointNetEncoder:
    """The frozen (eval mode, ``requires_grad_(False)``) encoder stored in ``path``.

    Accepts an autoencoder checkpoint of :func:`pretrain_autoencoder` or any checkpoint dict with ``"encoder"``
    (state_dict) and ``"encoder_config"`` (PointNetEncoder kwargs). Missing file: FileNotFoundError; unreadable,
    truncated, not a dict, missing keys or mismatching shapes: ValueError. Both name ``path``.
    """
    ckpt = load_torch_file(path, device, weights_only=True)
    missing = [k for k in ("encoder", "encoder_config") if k not in ckpt]
    if missing:
        raise ValueError(f"checkpoint file {path} has no encoder (missing keys {missing})")
    try:
        encoder = PointNetEncoder(**ckpt["encoder_config"])
        encoder.load_state_dict(ckpt["encoder"])
    except (TypeError, RuntimeError, ValueError, KeyError, AttributeError) as e:
        raise ValueError(f"checkpoint file {path} holds an invalid encoder: {type(e).__name__}: {e}") from e
    return encoder.to(device).eval().requires_grad_(False)


@torch.no_grad()
def encode_clouds(encoder, clouds: np.ndarray | torch.Tensor, batch_size: int = 256) -> torch.Tensor:
    """(T, 128) features of clouds (T, N, 3) (world frame, any float dtype, on the encoder's device)
    by the frozen encoder, measured from the table top: the one place the student's feature is
    computed, for training data and for the env's ``student_encoder`` observation alike."""
    x = torch.as_tensor(clouds).to(torch.float32)
    x = x - x.new_tensor([0.0, 0.0, sc.TABLE_HEIGHT])
    return torch.cat([encoder(x[i : i + batch_size]) for i in range(0, len(x), batch_size)])
