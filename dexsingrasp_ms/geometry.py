"""Small batched geometry helpers (torch, no simulator): rotations, point sampling, distances."""

from __future__ import annotations

import functools

import numpy as np
import torch

from dexsingrasp_ms.scalars import scalar


def quat_apply(q: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """Rotate vectors ``v`` (..., 3) by wxyz quaternions ``q`` (..., 4), broadcasting."""
    w, xyz = q[..., :1], q[..., 1:]
    t = torch.cross(xyz.expand_as(v), v, dim=-1) * scalar(2.0, v.device)
    return v + w * t + torch.cross(xyz.expand_as(v), t, dim=-1)


def yaw_to_quat(yaw: torch.Tensor) -> torch.Tensor:
    """wxyz quaternions (..., 4) of rotations by ``yaw`` about +z."""
    half = 0.5 * yaw
    zeros = torch.zeros_like(half)
    return torch.stack([torch.cos(half), zeros, zeros, torch.sin(half)], dim=-1)


def _euler_terms() -> torch.Tensor:
    """(16, 5) map from the products q_i q_j (flat index 4 i + j, wxyz) to roll num, yaw num, roll den,
    yaw den, pitch: w x + y z, w z + x y, x x + y y, y y + z z, w y - z x."""
    m = torch.zeros(16, 5)
    for col, (a, b, sign) in enumerate([(1, 11, 1), (3, 6, 1), (5, 10, 1), (10, 15, 1), (2, 13, -1)]):
        m[a, col], m[b, col] = 1.0, float(sign)
    return m


_EULER = {}


def quat_to_euler_xyz(q: torch.Tensor) -> torch.Tensor:
    """Roll, pitch, yaw (..., 3) of wxyz quaternions (extrinsic x-y-z, as Isaac Gym's get_euler_xyz):
    roll = atan2(2 (w x + y z), 1 - 2 (x^2 + y^2)), pitch = asin(2 (w y - z x)),
    yaw = atan2(2 (w z + x y), 1 - 2 (y^2 + z^2)).

    Batched as one outer product of ``q`` and one product with a fixed +-2 matrix (ten tensor ops
    instead of thirty): each sum 2 a + 2 b or 2 a - 2 b is the same float operation as 2 (a +- b)
    written out, since products with 2, 1 and 0 are exact."""
    key = (q.device, q.dtype)
    m2 = _EULER.get(key)
    if m2 is None:
        m2 = _EULER[key] = 2 * _euler_terms().to(q.device, q.dtype)
    prods = (q[..., :, None] * q[..., None, :]).flatten(-2)  # (..., 16): q_i q_j
    t = prods @ m2  # (..., 5): 2 (q_i q_j @ m), exactly (doubling is exact)
    ang = torch.atan2(t[..., :2], scalar(1.0, q.device) - t[..., 2:4])  # roll, yaw
    return torch.cat([ang[..., :1], torch.asin(t[..., 4:].clamp(-1.0, 1.0)), ang[..., 1:]], dim=-1)


def farthest_point_sample(points: torch.Tensor, k: int, valid: torch.Tensor | None = None) -> torch.Tensor:
    """Indices (B, k) of ``k`` farthest-point samples of ``points`` (B, N, 3), batched over B.

    Deterministic: starts from the first valid point. Rows with fewer than ``k`` valid points
    repeat points (every valid point is taken first). ``valid`` (B, N) masks candidates; rows with
    no valid point return index 0 everywhere.
    """
    b, n, _ = points.shape
    if valid is None:
        valid = torch.ones(b, n, dtype=torch.bool, device=points.device)
    # invalid candidates start (and stay) at distance -1, so argmax never picks them while a
    # valid one is left
    dist = torch.where(valid, 1e10, -1.0).to(points.dtype)
    idx = torch.empty(b, k, dtype=torch.long, device=points.device)
    current = valid.to(torch.int8).argmax(dim=1)  # first valid point
    rows = torch.arange(b, device=points.device)
    for i in range(k):
        idx[:, i] = current
        d = (points - points[rows, current][:, None]).square_().sum(-1)
        torch.minimum(dist, d, out=dist)
        current = dist.argmax(dim=1)
    return idx


def box_surface_points(half_size, n: int = 1024, seed: int = 0) -> np.ndarray:
    """``n`` points (n, 3) on the surface of an axis-aligned box, farthest-point sampled.

    Deterministic for a given seed: a dense area-weighted random sample, then FPS. The result is
    memoised (a fresh copy each call): the env asks for it at every scene rebuild, and the FPS of
    8n candidates costs ~0.4 s.
    """
    hx, hy, hz = (float(v) for v in half_size)
    return _box_surface_points(hx, hy, hz, int(n), int(seed)).copy()


@functools.lru_cache(maxsize=64)
def _box_surface_points(hx: float, hy: float, hz: float, n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    areas = np.array([hy * hz, hy * hz, hx * hz, hx * hz, hx * hy, hx * hy])
    m = 8 * n
    faces = rng.choice(6, size=m, p=areas / areas.sum())
    uv = rng.uniform(-1.0, 1.0, size=(m, 2))
    pts = np.zeros((m, 3))
    h = np.array([hx, hy, hz])
    for f in range(6):
        sel = faces == f
        axis, sign = f // 2, 1.0 if f % 2 == 0 else -1.0
        others = [a for a in range(3) if a != axis]
        pts[sel, axis] = sign * h[axis]
        pts[sel, others[0]] = uv[sel, 0] * h[others[0]]
        pts[sel, others[1]] = uv[sel, 1] * h[others[1]]
    idx = farthest_point_sample(torch.as_tensor(pts, dtype=torch.float64)[None], n)[0].numpy()
    return pts[idx].astype(np.float32)


def min_distances(queries: torch.Tensor, cloud: torch.Tensor, cloud_sq: torch.Tensor | None = None) -> torch.Tensor:
    """(B, Q) distance of each query point (B, Q, 3) to its nearest point of ``cloud`` (B, N, 3).

    Uses |a - b|^2 = |a|^2 - 2 a.b + |b|^2 with one batched matmul: on a CPU with several torch
    threads this is 20-100x faster than ``torch.cdist`` for these small sizes, and on the GPU it
    needs only the (B, Q, N) distance matrix. ``cloud_sq``: ``(cloud * cloud).sum(-1)`` (B, N) if the
    caller keeps it for a cloud it queries repeatedly. The (B, Q, N) matrix is built in place (one
    allocation instead of three; the same float operations).
    """
    if cloud_sq is None:
        cloud_sq = (cloud * cloud).sum(-1)
    prod = queries * scalar(2.0, queries.device) @ cloud.transpose(1, 2)  # (2 queries) @ cloud^T
    if prod.requires_grad:  # autograd cannot record out= / in-place here
        sq = (queries * queries).sum(-1, keepdim=True) - prod + cloud_sq[:, None]
        return sq.amin(dim=-1).clamp(min=0.0).sqrt()
    sq = torch.sub((queries * queries).sum(-1, keepdim=True), prod, out=prod)
    sq.add_(cloud_sq[:, None])
    return sq.amin(dim=-1).clamp_(min=0.0).sqrt_()  # (amin: the minimum without its index)
