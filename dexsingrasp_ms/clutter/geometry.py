"""Small 2D helpers for convex polygons (numpy, no simulator).

Polygons are ``(V, 2)`` vertex arrays in counter-clockwise order (as ``layout.footprints`` returns);
batched variants take ``(k, V, 2)``. Distances are Euclidean, in the units of the input.
"""

from __future__ import annotations

import numpy as np


def cross2d(a, b):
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


def _points_to_segments(points, s0, s1) -> np.ndarray:
    """(m, ...) distance from each point (m, 2) to each segment ``s0 -> s1`` (..., 2)."""
    p = np.asarray(points, dtype=np.float64)
    p = p.reshape(p.shape[0], *([1] * (np.ndim(s0) - 1)), 2)
    return point_segment_distance(p, s0[None], s1[None])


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
    return (cross2d(e[None], rel) >= -1e-12).all(-1)


def point_polygon_distance(points, polys) -> np.ndarray:
    """(m, k) distance from each point to each convex polygon (0 inside)."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    polys = np.asarray(polys, dtype=np.float64)
    if polys.ndim == 2:
        polys = polys[None]
    d = _points_to_segments(points, polys, np.roll(polys, -1, axis=-2)).min(-1)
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
    denom = cross2d(d, e[None])  # (m, k, V)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = cross2d(w, e[None]) / denom
        u = cross2d(w, d) / denom
    ok = (np.abs(denom) > 1e-15) & (t >= 0.0) & (u >= -1e-12) & (u <= 1.0 + 1e-12)
    t = np.where(ok, t, np.inf)
    return t.min(-1)


# ---------------------------------------------------------- simple (possibly concave) polygons
def polygon_area(poly: np.ndarray) -> float:
    """Signed area (positive for CCW)."""
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(np.roll(x, -1), y))


def polygon_centroid(poly: np.ndarray) -> np.ndarray:
    """(2,) area centroid of a simple polygon."""
    x, y = poly[:, 0], poly[:, 1]
    x1, y1 = np.roll(x, -1), np.roll(y, -1)
    c = x * y1 - x1 * y
    a = 0.5 * c.sum()
    return np.array([((x + x1) * c).sum(), ((y + y1) * c).sum()]) / (6.0 * a)


def points_in_polygon(points: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Even-odd test of points (N, 2) against a simple polygon (V, 2) -> (N,) bool."""
    p = np.asarray(points, dtype=np.float64)[:, None]
    a, b = poly[None], np.roll(poly, -1, axis=0)[None]
    straddle = (a[..., 1] > p[..., 1]) != (b[..., 1] > p[..., 1])
    dy = np.where(straddle, b[..., 1] - a[..., 1], 1.0)
    x_at = a[..., 0] + (p[..., 1] - a[..., 1]) * (b[..., 0] - a[..., 0]) / dy
    return (straddle & (p[..., 0] < x_at)).sum(-1) % 2 == 1


def points_polygon_distance(points: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Distance (N,) from points to the boundary of a (possibly concave) polygon."""
    return _points_to_segments(points, poly, np.roll(poly, -1, axis=0)).min(-1)


def signed_distance(points: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Signed distance (N,) to a polygon: negative inside, positive outside."""
    d = points_polygon_distance(points, poly)
    return np.where(points_in_polygon(points, poly), -d, d)


def inradius(poly: np.ndarray, step: float = 0.0015) -> float:
    """Approximate radius of the largest circle inside a polygon (grid search)."""
    lo, hi = poly.min(0), poly.max(0)
    xs = np.arange(lo[0], hi[0] + step, step)
    ys = np.arange(lo[1], hi[1] + step, step)
    g = np.stack(np.meshgrid(xs, ys), -1).reshape(-1, 2)
    g = g[points_in_polygon(g, poly)]
    return float(points_polygon_distance(g, poly).max()) if len(g) else 0.0


def polygon_is_simple(poly: np.ndarray) -> bool:
    """No two non-adjacent edges of the closed polygon intersect."""
    a0, a1 = polygon_segments(poly)
    n = len(poly)
    i, j, _, _ = segment_intersections(a0, a1, a0, a1)
    bad = (i != j) & ((i - j) % n != 1) & ((j - i) % n != 1)
    return not bad.any()


def offset_polygon(poly: np.ndarray, delta: float) -> np.ndarray:
    """Mitred inward offset of a CCW polygon by ``delta`` (small against the polygon's size).

    Every edge moves ``delta`` along its inward normal; consecutive offset edges meet at their
    lines' intersection. An edge that the offset reverses (a short edge next to an acute corner)
    is dropped and its neighbours are intersected instead, until no edge is reversed."""
    p0 = np.asarray(poly, dtype=np.float64)
    d = np.roll(p0, -1, axis=0) - p0
    d = d / np.linalg.norm(d, axis=-1, keepdims=True)
    nrm = np.stack([-d[:, 1], d[:, 0]], -1)
    base = p0 + delta * nrm  # a point on each offset edge's line
    keep = list(range(len(p0)))

    def vertices(ids):
        out = []
        for k, i in enumerate(ids):
            h = ids[k - 1]  # edge before vertex i
            den = cross2d(d[h], d[i])
            if abs(den) < 1e-9:
                out.append(p0[i] + delta * nrm[i])
            else:
                t = cross2d(base[i] - base[h], d[i]) / den
                out.append(base[h] + t * d[h])
        return np.asarray(out)

    while True:
        v = vertices(keep)
        e = np.roll(v, -1, axis=0) - v
        rev = [k for k, i in enumerate(keep) if float(e[k] @ d[i]) <= 0.0]
        if not rev or len(keep) - len(rev) < 3:
            return v
        drop = set(rev)
        keep = [i for k, i in enumerate(keep) if k not in drop]


def clean_polygon(poly: np.ndarray, min_edge: float = 2e-4) -> np.ndarray:
    """Drop vertices closer than ``min_edge`` to the previous kept one (and a duplicate closing point)."""
    keep = [poly[0]]
    for p in poly[1:]:
        if np.linalg.norm(p - keep[-1]) >= min_edge:
            keep.append(p)
    while len(keep) > 3 and np.linalg.norm(keep[-1] - keep[0]) < min_edge:
        keep.pop()
    return np.asarray(keep)


def triangulate_polygon(poly: np.ndarray) -> np.ndarray:
    """Ear-clipping triangulation (F, 3) of a simple CCW polygon (indices into ``poly``)."""
    idx = list(range(len(poly)))
    tris = []
    guard = 0
    while len(idx) > 3:
        n = len(idx)
        found = False
        for k in range(n):
            i0, i1, i2 = idx[k - 1], idx[k], idx[(k + 1) % n]
            a, b, c = poly[i0], poly[i1], poly[i2]
            if cross2d(b - a, c - b) <= 1e-14:
                continue  # reflex or flat vertex
            others = np.array([j for j in idx if j not in (i0, i1, i2)])
            if len(others):
                p = poly[others]
                d1 = cross2d(b - a, p - a)
                d2 = cross2d(c - b, p - b)
                d3 = cross2d(a - c, p - c)
                if ((d1 >= -1e-14) & (d2 >= -1e-14) & (d3 >= -1e-14)).any():
                    continue
            tris.append((i0, i1, i2))
            del idx[k]
            found = True
            break
        guard += 1
        if not found or guard > 10 * len(poly):
            raise ValueError("polygon could not be triangulated (not simple?)")
    tris.append(tuple(idx))
    return np.asarray(tris, dtype=np.int64)


# ------------------------------------------------------------------------ segments, hulls
def polygon_segments(poly: np.ndarray, closed: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """(starts, ends) of the edges of a closed polygon, or of the segments of a polyline (``closed`` False)."""
    return (poly, np.roll(poly, -1, axis=0)) if closed else (poly[:-1], poly[1:])


def segment_intersections(a0, a1, b0, b1):
    """Proper intersections of segments a (n) and b (m): (i, j, s, t) with points a0 + s (a1 - a0)."""
    da, db = a1 - a0, b1 - b0
    den = cross2d(da[:, None], db[None])
    r = b0[None] - a0[:, None]
    with np.errstate(divide="ignore", invalid="ignore"):
        s = cross2d(r, db[None]) / den
        t = cross2d(r, da[:, None]) / den
    hit = (np.abs(den) > 1e-18) & (s >= 0) & (s < 1) & (t >= 0) & (t < 1)
    i, j = np.nonzero(hit)
    return i, j, s[i, j], t[i, j]


def segments_min_distance(a0, a1, b0, b1) -> float:
    """Smallest distance between two sets of segments (0 if any pair intersects)."""
    if len(segment_intersections(a0, a1, b0, b1)[0]):
        return 0.0
    return float(min(_points_to_segments(a0, b0, b1).min(), _points_to_segments(b0, a0, a1).min()))


def convex_hull_2d(pts: np.ndarray) -> np.ndarray:
    """CCW convex hull (monotone chain) of points (N, 2), duplicates (to 1e-12) merged; fewer than 3
    distinct points come back as they are."""
    pts = np.unique(np.round(pts, 12), axis=0)
    if len(pts) < 3:
        return pts

    def half(points):
        h = []
        for q in points:
            while len(h) >= 2 and cross2d(h[-1] - h[-2], q - h[-2]) <= 0:
                h.pop()
            h.append(q)
        return h

    lower, upper = half(pts), half(pts[::-1])
    return np.asarray(lower[:-1] + upper[:-1])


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
    "cross2d",
    "polygon_area",
    "polygon_centroid",
    "points_in_polygon",
    "points_polygon_distance",
    "signed_distance",
    "inradius",
    "polygon_is_simple",
    "offset_polygon",
    "clean_polygon",
    "triangulate_polygon",
    "polygon_segments",
    "segment_intersections",
    "segments_min_distance",
    "convex_hull_2d",
]
