"""Depth images to world-frame points, and camera-pose conversions.

Conventions
-----------
* Camera frame: OpenCV, x right, y down, z forward (along the optical axis). A pixel at column
  ``u`` and row ``v`` with depth ``d`` (the z coordinate, not the ray length) is the camera point
  ``d * K^-1 [u + o, v + o, 1]`` where ``o`` is ``pixel_offset``.
* ``pixel_offset``: where a pixel's centre lies in the coordinates the intrinsics are written in.
  OpenCV (and real RGB-D drivers) put pixel centres on integers, ``o = 0``. SAPIEN / ManiSkill
  build ``intrinsic_cv`` with the principal point at ``(W/2, H/2)`` and pixel centres at
  ``i + 0.5``: use ``o = 0.5`` (:data:`SAPIEN_PIXEL_OFFSET`) for their images, otherwise every
  point shifts by half a pixel (~2 mm at 0.4 m for our 160x120 cameras).
* ``cam2world`` (4, 4): maps OpenCV camera coordinates to world coordinates,
  ``p_world = R p_cam + t``. ManiSkill's ``extrinsic_cv`` (3, 4) is the inverse (world to camera);
  its ``cam2world_gl`` uses the OpenGL camera frame (x right, y up, z backward).
* Depth units: metres after multiplying by ``depth_scale``. ManiSkill's ``depth`` images are
  int16 millimetres, so use ``depth_scale=0.001`` (:data:`MANISKILL_DEPTH_SCALE`); a RealSense
  z16 image uses its device depth scale (usually 0.001 as well). Depth 0 means no return and
  non-finite depths are dropped too.

Everything runs in float64 torch on the inputs' device; numpy arrays are accepted anywhere.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import torch

#: ManiSkill's depth images are int16 millimetres.
MANISKILL_DEPTH_SCALE = 0.001
#: SAPIEN's intrinsics place pixel centres at half-integers.
SAPIEN_PIXEL_OFFSET = 0.5

_GL_TO_CV = torch.diag(torch.tensor([1.0, -1.0, -1.0, 1.0], dtype=torch.float64))


def as_float64(x: Any, name: str, device: torch.device | None = None) -> torch.Tensor:
    """``x`` as a float64 tensor (copied from numpy / other dtypes as needed)."""
    if isinstance(x, torch.Tensor):
        t = x
    else:
        try:
            t = torch.as_tensor(np.asarray(x))
        except (TypeError, ValueError) as err:
            raise ValueError(f"{name} must be array-like, got {type(x).__name__}") from err
    if t.dtype == torch.bool or t.is_complex():
        raise ValueError(f"{name} must be real numbers, got dtype {t.dtype}")
    return t.to(device=device if device is not None else t.device, dtype=torch.float64)


def check_shape(t: torch.Tensor, name: str, shape: tuple[int | None, ...], finite: bool = True) -> torch.Tensor:
    """Raise ValueError unless ``t`` has ``shape`` (``None`` matches any size) and, if asked, is finite."""
    ok = t.dim() == len(shape) and all(s is None or s == n for s, n in zip(shape, t.shape, strict=False))
    if not ok:
        want = "(" + ", ".join("N" if s is None else str(s) for s in shape) + ")"
        raise ValueError(f"{name} must have shape {want}, got {tuple(t.shape)}")
    if finite and not bool(torch.isfinite(t).all()):
        raise ValueError(f"{name} must be finite")
    return t


def check_pose(t: torch.Tensor, name: str) -> torch.Tensor:
    """Validate a (4, 4) rigid transform: finite, bottom row [0, 0, 0, 1], rotation orthonormal."""
    check_shape(t, name, (4, 4))
    bottom = t.new_tensor([0.0, 0.0, 0.0, 1.0])
    if not torch.allclose(t[3], bottom, atol=1e-6):
        raise ValueError(f"{name} must be a homogeneous transform with last row [0, 0, 0, 1], got {t[3].tolist()}")
    rot = t[:3, :3]
    if not torch.allclose(rot @ rot.T, torch.eye(3, dtype=t.dtype, device=t.device), atol=1e-4):
        raise ValueError(f"{name} must have an orthonormal rotation block")
    return t


def extrinsic_cv_to_cam2world(extrinsic: Any) -> torch.Tensor:
    """OpenCV camera-to-world (..., 4, 4) from a world-to-camera extrinsic (..., 3, 4) or (..., 4, 4).

    ManiSkill's ``obs["sensor_param"][name]["extrinsic_cv"]`` is such a (B, 3, 4) matrix
    ``[R | t]`` with ``p_cam = R p_world + t``; the result is ``[R^T | -R^T t]``.
    """
    e = as_float64(extrinsic, "extrinsic")
    if e.dim() < 2 or e.shape[-1] != 4 or e.shape[-2] not in (3, 4):
        raise ValueError(f"extrinsic must have shape (..., 3, 4) or (..., 4, 4), got {tuple(e.shape)}")
    if not bool(torch.isfinite(e).all()):
        raise ValueError("extrinsic must be finite")
    rot, trans = e[..., :3, :3], e[..., :3, 3:]
    out = torch.zeros(*e.shape[:-2], 4, 4, dtype=e.dtype, device=e.device)
    out[..., :3, :3] = rot.transpose(-1, -2)
    out[..., :3, 3:] = -rot.transpose(-1, -2) @ trans
    out[..., 3, 3] = 1.0
    return out


def cam2world_gl_to_cv(cam2world_gl: Any) -> torch.Tensor:
    """OpenCV camera-to-world (..., 4, 4) from an OpenGL one (camera x right, y up, z backward)."""
    m = as_float64(cam2world_gl, "cam2world_gl")
    if m.dim() < 2 or m.shape[-2:] != (4, 4):
        raise ValueError(f"cam2world_gl must have shape (..., 4, 4), got {tuple(m.shape)}")
    return m @ _GL_TO_CV.to(m.device)


def backproject(
    depth: Any,
    intrinsic: Any,
    cam2world: Any,
    depth_scale: float = 1.0,
    max_depth: float | None = None,
    pixel_offset: float = 0.0,
    return_pixels: bool = False,
) -> torch.Tensor | tuple[torch.Tensor, torch.Tensor]:
    """World points (P, 3) float64 of the valid pixels of a depth image, in row-major pixel order.

    Args:
        depth: (H, W) or (H, W, 1) depth along the optical axis; metres after ``* depth_scale``.
        intrinsic: (3, 3) OpenCV camera matrix ``[[fx, s, cx], [0, fy, cy], [0, 0, 1]]``.
        cam2world: (4, 4) OpenCV camera-to-world transform (see the module docstring).
        depth_scale: metres per depth unit; 1.0 for metres, 0.001 for ManiSkill's int16 mm.
        max_depth: drop pixels farther than this (metres), e.g. a sensor's reliable range.
        pixel_offset: pixel centre offset, 0.0 for OpenCV, 0.5 for SAPIEN/ManiSkill cameras.
        return_pixels: also return the (P,) flat pixel indices ``v * W + u`` of the points.

    Valid pixels have a finite depth > 0 (and <= ``max_depth``).
    """
    d = as_float64(depth, "depth")
    if d.dim() == 3 and d.shape[-1] == 1:
        d = d[..., 0]
    check_shape(d, "depth", (None, None), finite=False)
    k = check_shape(as_float64(intrinsic, "intrinsic", d.device), "intrinsic", (3, 3))
    if k[0, 0] == 0 or k[1, 1] == 0 or k[2, 2] != 1 or k[1, 0] != 0 or k[2, 0] != 0 or k[2, 1] != 0:
        raise ValueError(f"intrinsic must be an upper-triangular camera matrix with fx, fy != 0, got {k.tolist()}")
    c2w = check_pose(as_float64(cam2world, "cam2world", d.device), "cam2world")
    if not np.isfinite(depth_scale) or depth_scale <= 0:
        raise ValueError(f"depth_scale must be a positive finite number, got {depth_scale}")
    d = d * depth_scale
    valid = torch.isfinite(d) & (d > 0)
    if max_depth is not None:
        valid &= d <= max_depth
    h, w = d.shape
    pix = torch.nonzero(valid.reshape(-1), as_tuple=True)[0]
    z = d.reshape(-1)[pix]
    u = (pix % w).to(torch.float64) + pixel_offset
    v = torch.div(pix, w, rounding_mode="floor").to(torch.float64) + pixel_offset
    fx, s, cx, fy, cy = k[0, 0], k[0, 1], k[0, 2], k[1, 1], k[1, 2]
    y = (v - cy) / fy
    x = (u - cx - s * y) / fx
    cam = torch.stack([x * z, y * z, z], dim=-1)
    world = cam @ c2w[:3, :3].T + c2w[:3, 3]
    return (world, pix) if return_pixels else world


def frames_from_maniskill(
    obs: Mapping[str, Any], camera_names: Sequence[str] | None = None, env_index: int = 0
) -> list[dict[str, Any]]:
    """Frames for :func:`~dexsingrasp_ms.perception.process_rgbd` from a ManiSkill observation.

    ``obs`` is an ``obs_mode="rgbd"`` or ``"depth"`` observation holding
    ``obs["sensor_data"][name]["depth"]`` (B, H, W, 1) int16 mm and ``obs["sensor_param"][name]``
    with ``intrinsic_cv`` and ``extrinsic_cv``. Returns one dict per camera (in ``camera_names``
    order, default the observation's order) with ``depth`` (H, W) metres, ``intrinsic`` (3, 3),
    ``cam2world`` (4, 4) OpenCV and ``pixel_offset`` = 0.5, for environment ``env_index``.
    """
    if "sensor_data" not in obs or "sensor_param" not in obs:
        raise ValueError("obs must hold 'sensor_data' and 'sensor_param' (use obs_mode='rgbd' or 'depth')")
    names = list(obs["sensor_data"].keys()) if camera_names is None else list(camera_names)
    frames = []
    for name in names:
        if name not in obs["sensor_data"] or "depth" not in obs["sensor_data"][name]:
            raise ValueError(f"camera_names: no depth image for camera {name!r} in obs['sensor_data']")
        params = obs["sensor_param"][name]
        depth = as_float64(obs["sensor_data"][name]["depth"][env_index], "depth")[..., 0] * MANISKILL_DEPTH_SCALE
        frames.append(
            dict(
                depth=depth,
                intrinsic=as_float64(params["intrinsic_cv"][env_index], "intrinsic"),
                cam2world=extrinsic_cv_to_cam2world(params["extrinsic_cv"][env_index]),
                pixel_offset=SAPIEN_PIXEL_OFFSET,
            )
        )
    return frames
