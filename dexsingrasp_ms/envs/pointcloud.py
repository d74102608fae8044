"""Point-cloud post-processing for the fused camera cloud: crop, drop the table, sample N points.

Pure batched torch over envs (no loop over environments). Sampling is farthest-point sampling
starting at the first valid point, so the same scene gives the same cloud.
"""

from __future__ import annotations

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
    """(B, N) points of xyz (B, N, 3) inside the box; z limits are above the table top."""
    x, y, z = xyz.unbind(-1)
    zr = z - table_height
    return (
        (x >= box.x[0]) & (x <= box.x[1]) & (y >= box.y[0]) & (y <= box.y[1]) & (zr >= box.z[0]) & (zr <= box.z[1])
    )


def process_pointcloud(
    pcd: dict[str, torch.Tensor],
    num_points: int,
    box: CropBox,
    table_height: float,
    exclude_ids: torch.Tensor,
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
    idx = farthest_point_sample(xyz, num_points, valid)
    any_valid = valid.any(dim=1, keepdim=True)
    out = {}
    for key, value in pcd.items():
        picked = torch.gather(value, 1, idx[..., None].expand(-1, -1, value.shape[-1]))
        if key == "xyzw":
            picked = picked.clone()
            picked[..., 3] = any_valid.to(picked.dtype)
        out[key] = torch.where(any_valid[..., None], picked, torch.zeros_like(picked))
    return out
