"""Small 2D helpers for convex polygons (numpy, no simulator).

Polygons are ``(V, 2)`` vertex arrays in counter-clockwise order (as ``layout.footprints`` returns);
batched variants take ``(k, V, 2)``. Distances are Euclidean, in the units of the input.
"""

from __future__ import annotations

import numpy as np


def _cross(a, b):
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def edge_normals(poly) -> np.ndarray:
    """Unit outward normals (V, 2) of the edges ``poly[i] -> poly[i+1]`` of a CCW polygon."""
    poly = np.asarray(poly, dtype=np.float64)
    e = np.roll(poly, -1, axis=-2) - poly
    n = np.stack([e[..., 1], -e[..., 0]], axis=-1)
    return n / np.linalg.norm(n, axis=-1, keepdims=True)


def sat_separation(a, b):
    """Largest separation of the projections of ``a`` and ``b`` over the edge normals of both.

    Positive: the polygons are disjoint and at least that far apart (a lower bound on their
    distance, exact when the closest features are parallel edges). Zero or negative: they
    intersect, and ``-value`` is the penetration depth (minimum translation distance).
    Batched: ``a`` (..., V, 2) and ``b`` (..., W, 2) broadcast over leading dims; returns a float
    for single polygons, else an array."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    lead = np.broadcast_shapes(a.shape[:-2], b.shape[:-2])
    a = np.broadcast_to(a, lead + a.shape[-2:])
    b = np.broadcast_to(b, lead + b.shape[-2:])
    axes = np.concatenate([edge_normals(a), edge_normals(b)], axis=-2)  # (..., M, 2)
    pa = np.einsum("...vd,...md->...vm", a, axes)
    pb = np.einsum("...vd,...md->...vm", b, axes)
    sep = np.maximum(pb.min(-2) - pa.max(-2), pa.min(-2) - pb.max(-2))
    out = sep.max(-1)
    return float(out) if out.ndim == 0 else out


def polygons_intersect(a, b):
    """Separating-axis test: True when the closed polygons share at least one point (batched like
    :func:`sat_separation`)."""
    out = np.asarray(sat_separation(a, b)) <= 0.0
    return bool(out) if out.ndim == 0 else out


def point_segment_distance(p, s0, s1) -> np.ndarray:
    """Distance from points ``p`` to segments ``s0 -> s1`` (broadcast over leading dims)."""
    p, s0, s1 = (np.asarray(x, dtype=np.float64) for x in (p, s0, s1))
    return np.linalg.norm(p - _closest_on_segments(p, s0, s1), axis=-1)


def _closest_on_segments(p, s0, s1):
    d = s1 - s0
    L2 = np.maximum((d * d).sum(-1), 1e-300)
    t = np.clip(((p - s0) * d).sum(-1) / L2, 0.0, 1.0)
    return s0 + t[..., None] * d


def polygon_distance_batch(a, b):
    """Batched :func:`polygon_distance`: ``a`` (..., V, 2), ``b`` (..., W, 2) broadcast over the
    leading dims -> ``(d, pa, pb)``: distances (...) (0 where they intersect) and the closest
    points (..., 2) on ``a`` and ``b`` (NaN where they intersect)."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    lead = np.broadcast_shapes(a.shape[:-2], b.shape[:-2])
    a = np.broadcast_to(a, lead + a.shape[-2:])
    b = np.broadcast_to(b, lead + b.shape[-2:])
    inter = np.asarray(sat_separation(a, b)) <= 0.0
    # vertices of a against edges of b: (..., V, W, 2), and vertices of b against edges of a
    qa = _closest_on_segments(a[..., :, None, :], b[..., None, :, :], np.roll(b, -1, -2)[..., None, :, :])
    da = np.linalg.norm(a[..., :, None, :] - qa, axis=-1).reshape(lead + (-1,))
    qb = _closest_on_segments(b[..., :, None, :], a[..., None, :, :], np.roll(a, -1, -2)[..., None, :, :])
    db = np.linalg.norm(b[..., :, None, :] - qb, axis=-1).reshape(lead + (-1,))
    ia, ib = da.argmin(-1), db.argmin(-1)
    dmin_a = np.take_along_axis(da, ia[..., None], -1)[..., 0]
    dmin_b = np.take_along_axis(db, ib[..., None], -1)[..., 0]
    W, V = b.shape[-2], a.shape[-2]
    va = np.take_along_axis(a, (ia // W)[..., None, None].repeat(2, -1), -2)[..., 0, :]
    qa_min = np.take_along_axis(qa.reshape(lead + (-1, 2)), ia[..., None, None].repeat(2, -1), -2)[..., 0, :]
    vb = np.take_along_axis(b, (ib // V)[..., None, None].repeat(2, -1), -2)[..., 0, :]
    qb_min = np.take_along_axis(qb.reshape(lead + (-1, 2)), ib[..., None, None].repeat(2, -1), -2)[..., 0, :]
    use_a = (dmin_a <= dmin_b)[..., None]
    pa = np.where(use_a, va, qb_min)
    pb = np.where(use_a, qa_min, vb)
    d = np.minimum(dmin_a, dmin_b)
    d = np.where(inter, 0.0, d)
    pa = np.where(inter[..., None], np.nan, pa)
    pb = np.where(inter[..., None], np.nan, pb)
    return d, pa, pb


def polygon_distance(a, b, return_points: bool = False):
    """Minimum distance (the gap) between convex polygons ``a`` and ``b``; 0 if they intersect.

    With ``return_points`` also returns the closest points ``(pa, pb)`` (``None`` when they
    intersect)."""
    d, pa, pb = polygon_distance_batch(a, b)
    d = float(d)
    if not return_points:
        return d
    if d == 0.0 and np.isnan(pa).any():
        return 0.0, None, None
    return d, pa, pb


def polygons_overlap(a, b, clearance: float = 0.0) -> bool:
    """True when ``a`` and ``b`` intersect (separating-axis test) or are closer than ``clearance``."""
    if clearance <= 0.0:
        return polygons_intersect(a, b)
    sep = sat_separation(a, b)
    if sep <= 0.0:
        return True
    if sep >= clearance:  # the SAT separation is a lower bound on the distance
        return False
    return polygon_distance(a, b) < clearance


def points_in_polygons(points, polys) -> np.ndarray:
    """(m, k) bool: point m inside (or on the boundary of) CCW convex polygon k."""
    points = np.asarray(points, dtype=np.float64)
    polys = np.asarray(polys, dtype=np.float64)
    e = np.roll(polys, -1, axis=-2) - polys  # (k, V, 2)
    rel = points[:, None, None, :] - polys[None]  # (m, k, V, 2)
    return (_cross(e[None], rel) >= -1e-12).all(-1)


def point_polygon_distance(points, polys) -> np.ndarray:
    """(m, k) distance from each point to each convex polygon (0 inside)."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    polys = np.asarray(polys, dtype=np.float64)
    if polys.ndim == 2:
        polys = polys[None]
    d = point_segment_distance(points[:, None, None, :], polys[None], np.roll(polys, -1, axis=-2)[None])
    d = d.min(-1)
    return np.where(points_in_polygons(points, polys), 0.0, d)


def ray_cast(origin, dirs, polys) -> np.ndarray:
    """(m, k) distance along each ray ``origin + t * dirs[m]`` (t >= 0, unit-normalised dirs) to the
    first boundary crossing of polygon k; ``inf`` where the ray misses."""
    o = np.asarray(origin, dtype=np.float64).reshape(2)
    dirs = np.asarray(dirs, dtype=np.float64).reshape(-1, 2)
    dirs = dirs / np.linalg.norm(dirs, axis=-1, keepdims=True)
    polys = np.asarray(polys, dtype=np.float64)
    if polys.ndim == 2:
        polys = polys[None]
    p0 = polys  # (k, V, 2)
    e = np.roll(polys, -1, axis=-2) - polys
    d = dirs[:, None, None, :]  # (m, 1, 1, 2)
    w = p0[None] - o  # (1, k, V, 2)
    denom = _cross(d, e[None])  # (m, k, V)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = _cross(w, e[None]) / denom
        u = _cross(w, d) / denom
    ok = (np.abs(denom) > 1e-15) & (t >= 0.0) & (u >= -1e-12) & (u <= 1.0 + 1e-12)
    t = np.where(ok, t, np.inf)
    return t.min(-1)


__all__ = [
    "edge_normals",
    "sat_separation",
    "polygons_intersect",
    "polygons_overlap",
    "polygon_distance",
    "polygon_distance_batch",
    "point_segment_distance",
    "points_in_polygons",
    "point_polygon_distance",
    "ray_cast",
]
