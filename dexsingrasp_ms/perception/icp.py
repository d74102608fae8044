"""ICP (point-to-point with Kabsch/SVD updates, or point-to-plane) and its nearest-neighbour search, in torch.

Nearest neighbours come from chunked ``|a|^2 - 2 a.b + |b|^2`` matmuls (``torch.cdist`` is far
slower on CPUs): O(P * Q) work per iteration, so clouds of a few thousand points each (e.g. after
:func:`voxel_downsample` at 5-10 mm) take a few ms per iteration. Everything is deterministic for
the same inputs on the same device: no randomness, and ties go to the lowest target index.
"""

from __future__ import annotations

from typing import Any

import torch

from dexsingrasp_ms.perception.backproject import as_float64, check_pose, check_shape

#: Entries of one chunk's (rows, Q) distance matrix.
_CHUNK_ENTRIES = 1 << 22


def knn_indices(queries: torch.Tensor, points: torch.Tensor, k: int = 1) -> torch.Tensor:
    """(P, k) indices of each query (P, 3)'s ``k`` nearest points of ``points`` (Q, 3), nearest first.

    Chunked float32 matmuls on coordinates centred on ``points``' mean (ample for ranking neighbours).
    """
    k = min(k, points.shape[0])
    centre = points.mean(dim=0)
    q32 = (queries - centre).to(torch.float32)
    p32 = (points - centre).to(torch.float32)
    pn = (p32 * p32).sum(-1)
    rows = max(1, _CHUNK_ENTRIES // max(1, points.shape[0]))
    idx = torch.empty(queries.shape[0], k, dtype=torch.long, device=queries.device)
    for start in range(0, queries.shape[0], rows):
        sq = pn[None] - 2.0 * (q32[start : start + rows] @ p32.T)  # |q|^2 is constant along a row
        if k == 1:
            idx[start : start + rows, 0] = sq.argmin(dim=1)
        else:
            idx[start : start + rows] = torch.topk(sq, k, dim=1, largest=False, sorted=True).indices
    return idx


def nearest_neighbors(queries: torch.Tensor, points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(distance (P,), index (P,)) of each query (P, 3)'s nearest point of ``points`` (Q, 3).

    Distances are recomputed exactly in the inputs' dtype from the float32 search's indices.
    """
    idx = knn_indices(queries, points, 1)[:, 0]
    return (queries - points[idx]).norm(dim=-1), idx


def estimate_normals(points: Any, k: int = 16) -> torch.Tensor:
    """Unit normals (N, 3) float64 of ``points`` (N, 3): the smallest principal axis of each point's
    ``k`` nearest neighbours (itself included). Signs are arbitrary (point-to-plane ICP ignores them).
    """
    pts = check_shape(as_float64(points, "points"), "points", (None, 3))
    if pts.shape[0] < 3:
        raise ValueError(f"points needs >= 3 points for normals, got {pts.shape[0]}")
    if k < 3:
        raise ValueError(f"k must be >= 3, got {k}")
    nb = pts[knn_indices(pts, pts, k)]  # (N, k, 3)
    nb = nb - nb.mean(dim=1, keepdim=True)
    _, vecs = torch.linalg.eigh(nb.transpose(1, 2) @ nb)  # ascending eigenvalues
    return vecs[..., 0]


def kabsch(source: torch.Tensor, target: torch.Tensor, weights: torch.Tensor | None = None) -> torch.Tensor:
    """(4, 4) rigid transform T minimising sum w |T source - target|^2 over pairs (N, 3), N >= 3."""
    w = torch.ones(source.shape[0], dtype=source.dtype, device=source.device) if weights is None else weights
    w = w / w.sum()
    mu_s = (w[:, None] * source).sum(0)
    mu_t = (w[:, None] * target).sum(0)
    cov = ((source - mu_s) * w[:, None]).T @ (target - mu_t)  # (3, 3) sum w s t^T
    u, _, vh = torch.linalg.svd(cov)
    fix = torch.ones(3, dtype=source.dtype, device=source.device)
    if float(torch.linalg.det(vh.T @ u.T)) < 0:  # a reflection: flip the weakest axis
        fix[2] = -1.0
    rot = vh.T @ torch.diag(fix) @ u.T
    out = torch.eye(4, dtype=source.dtype, device=source.device)
    out[:3, :3] = rot
    out[:3, 3] = mu_t - rot @ mu_s
    return out


def _axis_angle_matrix(w: torch.Tensor) -> torch.Tensor:
    """(3, 3) rotation by the rotation vector ``w`` (3,) (Rodrigues)."""
    theta = w.norm()
    k = torch.zeros(3, 3, dtype=w.dtype, device=w.device)
    k[0, 1], k[0, 2], k[1, 2] = -w[2], w[1], -w[0]
    k = k - k.T
    eye = torch.eye(3, dtype=w.dtype, device=w.device)
    if float(theta) < 1e-12:
        return eye + k
    k = k / theta
    return eye + torch.sin(theta) * k + (1.0 - torch.cos(theta)) * (k @ k)


def plane_step(source: torch.Tensor, target: torch.Tensor, normals: torch.Tensor) -> torch.Tensor:
    """(4, 4) rigid step minimising sum ((T source - target) . normal)^2 over pairs (N, 3), linearised.

    One Gauss-Newton step about the pairs' centroid, with a tiny damping so that directions the
    planes leave free (e.g. sliding along a single plane) stay put; the rotation is made exact.
    """
    c = source.mean(dim=0)
    a = torch.cat([torch.cross(source - c, normals, dim=-1), normals], dim=-1)  # (N, 6)
    b = -((source - target) * normals).sum(-1)
    h = a.T @ a
    h = h + 1e-9 * torch.trace(h).clamp(min=1e-30) * torch.eye(6, dtype=h.dtype, device=h.device)
    x = torch.linalg.solve(h, a.T @ b)
    rot = _axis_angle_matrix(x[:3])
    out = torch.eye(4, dtype=source.dtype, device=source.device)
    out[:3, :3] = rot
    out[:3, 3] = c + x[3:] - rot @ c
    return out


def voxel_downsample(points: torch.Tensor, voxel: float) -> torch.Tensor:
    """Sorted indices (M,) of the first point (in index order) of every occupied ``voxel`` cell."""
    if points.shape[0] == 0:
        return torch.zeros(0, dtype=torch.long, device=points.device)
    cells = torch.floor(points / voxel).to(torch.long)
    _, inverse = torch.unique(cells, dim=0, return_inverse=True)
    n = points.shape[0]
    first = torch.full((int(inverse.max()) + 1,), n, dtype=torch.long, device=points.device)
    first.scatter_reduce_(0, inverse, torch.arange(n, device=points.device), reduce="amin")
    return torch.sort(first).values


def rotation_angle(t: torch.Tensor) -> float:
    """Rotation angle (radians) of the rotation block of ``t`` (4, 4) or (3, 3); exact near zero."""
    r = t[:3, :3]
    sin = 0.5 * torch.stack([r[2, 1] - r[1, 2], r[0, 2] - r[2, 0], r[1, 0] - r[0, 1]]).norm()
    cos = 0.5 * (torch.diagonal(r).sum() - 1.0)
    return float(torch.atan2(sin, cos))


def _apply(t: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
    return p @ t[:3, :3].T + t[:3, 3]


def icp(
    source: Any,
    target: Any,
    init: Any = None,
    max_iterations: int = 30,
    max_correspondence_distance: float = 0.02,
    tolerance: float = 1e-6,
    trim: float = 1.0,
    method: str = "point_to_point",
    target_normals: Any = None,
) -> tuple[torch.Tensor, dict[str, Any]]:
    """Rigid transform T (4, 4) float64 aligning ``source`` (P, 3) onto ``target`` (Q, 3).

    Point-to-point ICP: each iteration pairs every transformed source point with its nearest
    target point, rejects pairs farther apart than ``max_correspondence_distance`` (metres), keeps
    the ``trim`` fraction (0, 1] of the closest remaining pairs (trimmed ICP, for partial overlap)
    and updates T by the Kabsch/SVD solution on them (``method="point_to_point"``).
    ``method="point_to_plane"`` instead minimises the distances along the target's normals
    (``target_normals`` (Q, 3), estimated by :func:`estimate_normals` if not given): it is not held
    back by the sampling of flat surfaces, where point-to-point ICP stops up to a point spacing
    (millimetres for depth-camera clouds) short of the optimum. Starts at ``init`` (default identity) and
    stops after ``max_iterations`` updates or when an update moves by less than ``tolerance``
    (its translation in metres and rotation angle in radians). ``T @ [p, 1]`` maps source to target.

    Returns ``(T, info)``; info holds, at the final T: ``rmse`` (metres, over the kept pairs),
    ``fitness`` (fraction of source points with a target point within the distance),
    ``num_correspondences`` (kept pairs), plus ``iterations`` (updates done) and ``converged``.
    With fewer than 3 pairs it stops early and keeps the last T (``converged`` False).
    """
    src, tgt, t = _icp_inputs(source, target, init, max_iterations, max_correspondence_distance, trim, method)
    normals = _icp_normals(tgt, method, target_normals)

    def pairs(t_cur: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, int]:
        moved = _apply(t_cur, src)
        dist, idx = nearest_neighbors(moved, tgt)
        inlier = torch.nonzero(dist <= max_correspondence_distance, as_tuple=True)[0]
        n_in = int(inlier.numel())
        if trim < 1 and n_in > 0:
            keep = max(1, int(round(trim * n_in)))
            order = torch.sort(dist[inlier], stable=True).indices[:keep]
            inlier = torch.sort(inlier[order]).values
        return inlier, idx[inlier], dist[inlier], n_in

    iterations, converged = 0, False
    for _ in range(max_iterations):
        sel, match, _, _ = pairs(t)
        if sel.numel() < 3:
            break
        if normals is None:
            step = kabsch(_apply(t, src[sel]), tgt[match])
        else:
            step = plane_step(_apply(t, src[sel]), tgt[match], normals[match])
        t = step @ t
        iterations += 1
        if float(step[:3, 3].norm()) < tolerance and rotation_angle(step) < tolerance:
            converged = True
            break
    sel, _, dist, n_in = pairs(t)
    rmse = float(dist.square().mean().sqrt()) if dist.numel() else float("inf")
    info = dict(
        rmse=rmse,
        fitness=n_in / src.shape[0],
        num_correspondences=int(sel.numel()),
        iterations=iterations,
        converged=converged,
    )
    return t, info


def _icp_inputs(
    source, target, init, max_iterations: int, max_correspondence_distance: float, trim: float, method: str
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """:func:`icp`'s checked inputs: source (P, 3) and target (Q, 3) float64 and the initial transform."""
    src = check_shape(as_float64(source, "source"), "source", (None, 3))
    tgt = check_shape(as_float64(target, "target", src.device), "target", (None, 3))
    if src.shape[0] < 3 or tgt.shape[0] < 3:
        raise ValueError(f"source and target need >= 3 points, got {src.shape[0]} and {tgt.shape[0]}")
    t = torch.eye(4, dtype=torch.float64, device=src.device)
    if init is not None:
        t = check_pose(as_float64(init, "init", src.device), "init").clone()
    if max_iterations < 0:
        raise ValueError(f"max_iterations must be >= 0, got {max_iterations}")
    if not max_correspondence_distance > 0:
        raise ValueError(f"max_correspondence_distance must be > 0, got {max_correspondence_distance}")
    if not 0 < trim <= 1:
        raise ValueError(f"trim must be in (0, 1], got {trim}")
    if method not in ("point_to_point", "point_to_plane"):
        raise ValueError(f"method must be 'point_to_point' or 'point_to_plane', got {method!r}")
    return src, tgt, t


def _icp_normals(tgt: torch.Tensor, method: str, target_normals) -> torch.Tensor | None:
    """The target's normals (Q, 3) for point-to-plane ICP (given, or estimated); None for point-to-point."""
    if method != "point_to_plane":
        return None
    if target_normals is None:
        return estimate_normals(tgt)
    return check_shape(as_float64(target_normals, "target_normals", tgt.device), "target_normals", (tgt.shape[0], 3))
