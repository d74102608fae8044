"""Point-cloud post-processing for the fused camera cloud: crop, drop the table, sample N points.

Pure batched torch over envs (no loop over environments); deterministic, so the same scene gives
the same cloud. Two samplers:

* ``"voxel"`` (default): keep one point per occupied 1 cm voxel (the first in the cameras' pixel
  order), then take ``num_points`` evenly spaced ones of those. One sort, no per-point loop: about
  1-2 ms per env on a CPU and a few kernels on the GPU for thousands of envs.
* ``"fps"``: farthest-point sampling (the original method's), after thinning the valid points to
  ``2 * num_points`` evenly spaced ones; its 1024 sequential passes cost ~45 ms per step on a CPU.

Both cover the visible surfaces evenly; voxel sampling spaces points by at least about a voxel.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import torch

from dexsingrasp_ms.geometry import farthest_point_sample


@dataclass(frozen=True)
class CropBox:
    """World-frame box around the clutter (metres, relative to the table centre; z above table)."""

    x: tuple[float, float] = (-0.25, 0.25)
    y: tuple[float, float] = (-0.25, 0.25)
    z: tuple[float, float] = (0.004, 0.45)


def crop_mask(xyz: torch.Tensor, box: CropBox, table_height: float) -> torch.Tensor:
    """(..., N) points of xyz (..., N, 3) inside the box; z limits are above the table top."""
    lo, hi, offset = _box_bounds(box, table_height, xyz.device)
    rel = xyz - offset  # (z - table height; x and y unchanged)
    return ((rel >= lo) & (rel <= hi)).all(-1)


@functools.lru_cache(maxsize=8)
def _box_bounds(box: CropBox, table_height: float, device: torch.device) -> tuple[torch.Tensor, ...]:
    """The box's lower and upper corners (3,) and the table-top offset (3,) of :func:`crop_mask`, as float32."""
    f32 = dict(dtype=torch.float32, device=device)
    lo = torch.tensor([box.x[0], box.y[0], box.z[0]], **f32)
    hi = torch.tensor([box.x[1], box.y[1], box.z[1]], **f32)
    return lo, hi, torch.tensor([0.0, 0.0, table_height], **f32)


def thin_valid(valid: torch.Tensor, m: int) -> torch.Tensor:
    """(B, M) indices of up to ``m`` evenly spaced valid entries of ``valid`` (B, N) per row.

    Rows with fewer than ``m`` valid entries repeat some; rows with none point at index 0.
    """
    b, n = valid.shape
    m = min(m, n)
    rank = valid.cumsum(dim=1)  # 1 + the rank of each valid entry among its row's valid entries
    count = rank[:, -1:].clamp(min=1)
    picks = (torch.arange(m, device=valid.device)[None] * count) // m
    # the r-th valid entry's index lands in column r; the invalid ones in a spare last column
    by_rank = torch.zeros(b, n + 1, dtype=torch.long, device=valid.device)
    by_rank.scatter_(1, torch.where(valid, rank - 1, n), torch.arange(n, device=valid.device).expand(b, -1))
    return torch.gather(by_rank, 1, picks)


@functools.lru_cache(maxsize=8)
def _key_shifts(device: torch.device) -> torch.Tensor:
    """(3,) the voxel key's field weights 2^40, 2^20, 1 on ``device``."""
    return torch.tensor([2**40, 2**20, 1], dtype=torch.long, device=device)


def voxel_sample(xyz: torch.Tensor, valid: torch.Tensor, k: int, voxel: float = 0.01) -> torch.Tensor:
    """(B, k) indices: one point per occupied voxel (the first in index order), k evenly spaced."""
    b, n, _ = xyz.shape
    cells = torch.floor((xyz - xyz.new_tensor([-2.0, -2.0, -2.0])) / voxel).to(torch.long).clamp(0, 2**20 - 1)
    key = (cells * _key_shifts(cells.device)).sum(-1)  # x << 40 | y << 20 | z (the fields never overlap)
    key = torch.where(valid, key, torch.full_like(key, 2**62))
    sorted_key, order = torch.sort(key, dim=1, stable=True)
    first = torch.ones_like(valid)
    first[:, 1:] = sorted_key[:, 1:] != sorted_key[:, :-1]
    first &= sorted_key < 2**62
    # rows with fewer occupied voxels than k fall back to all their valid points
    few = first.sum(1, keepdim=True) < k
    keep = torch.where(few, sorted_key < 2**62, first)
    return torch.gather(order, 1, thin_valid(keep, k))


def process_pointcloud(
    pcd: dict[str, torch.Tensor],
    num_points: int,
    box: CropBox,
    table_height: float,
    exclude_ids: torch.Tensor,
    sampler: str = "voxel",
) -> dict[str, torch.Tensor]:
    """Crop ManiSkill's fused cloud to ``box``, drop background and ``exclude_ids`` segments
    (the table), and reduce it to exactly ``num_points`` points per env.

    ``pcd`` holds ``xyzw`` (B, N, 4), optionally ``rgb`` (B, N, 3) and ``segmentation`` (B, N, 1).
    Returns the same keys with N = ``num_points``; ``xyzw[..., 3]`` is 1 for every kept point and 0
    only for an env whose crop is empty (its points are then all zero).
    """
    xyzw = pcd["xyzw"]
    xyz = xyzw[..., :3]
    valid = (xyzw[..., 3] > 0.5) & crop_mask(xyz, box, table_height)
    if "segmentation" in pcd and exclude_ids.numel() > 0:
        seg = pcd["segmentation"][..., 0].to(torch.long)
        valid &= ~torch.isin(seg, exclude_ids.to(seg.device))
    keep = valid[0].nonzero()[:, 0] if xyz.shape[0] == 1 else None
    if keep is not None and len(keep) >= 2 * num_points:  # one env: sample among its kept points (the same picks)
        xyz, valid = xyz[:, keep], torch.ones(1, len(keep), dtype=torch.bool, device=xyz.device)
    else:
        keep = None
    if sampler == "voxel":
        idx = voxel_sample(xyz, valid, num_points)
    elif sampler == "fps":
        cand = thin_valid(valid, 2 * num_points)  # (B, M) indices into N
        cand_valid = torch.gather(valid, 1, cand)
        sub = farthest_point_sample(torch.gather(xyz, 1, cand[..., None].expand(-1, -1, 3)), num_points, cand_valid)
        idx = torch.gather(cand, 1, sub)
    else:
        raise ValueError(f"pointcloud sampler must be 'voxel' or 'fps', got {sampler!r}")
    any_valid = valid.any(dim=1, keepdim=True)
    if keep is not None:  # indices among the kept points -> into the cloud
        idx = keep[idx]
    out = {}
    for key, value in pcd.items():
        picked = torch.gather(value, 1, idx[..., None].expand(-1, -1, value.shape[-1]))
        if key == "xyzw":
            picked = picked.clone()
            picked[..., 3] = any_valid.to(picked.dtype)
        out[key] = torch.where(any_valid[..., None], picked, torch.zeros_like(picked))
    return out
