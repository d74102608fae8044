"""Certification of Singulation-Necessary Clutter (SNC), the paper's three sufficient conditions:

1. *enclosed*: the target is fully enclosed by non-target objects and lies at the clutter's centre;
2. the horizontal gap between the target and each surrounding object is below the fingertip size;
3. all objects have the same height.

Condition (1) is made concrete for a fingertip of width ``w``:

* **no free slot**: at every sample of the target's perimeter (edge points with the edge normal,
  and each corner with a fan of normals from one edge normal through the diagonal to the other), a
  disc of diameter ``w`` touching the target from outside at that point must intersect some
  neighbour. Per sample we compute the *free slot*, the diameter of the largest such disc that
  fits without touching a neighbour (in closed form, see :func:`free_slots`); enclosure needs
  every slot to be narrower than ``w``. The slot varies along the boundary with sharp peaks, so
  its maximum is found on a grid (64 points per edge, 17 normals per corner) refined by zooming
  into the best local maxima (:func:`max_free_slot`); the generator keeps a 1 mm margin on top.
* **no line of sight out**: rays from the target centre in ``num_rays`` directions, plus rays just
  either side of the direction of every neighbour vertex (so that thin radial corridors between
  neighbours are not missed), must all hit a neighbour.
* **centred**: along x and along y the target centre lies in the central part of the clutter's
  bounding box: its offset from the box centre is at most ``centre_frac`` (default 1/6, i.e. the
  middle third) of the box width.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .geometry import edge_normals, point_polygon_distance, polygon_distance, ray_cast
from .layout import Layout, footprints
from .specs import FINGERTIP_WIDTH

#: Free slots wider than this are reported as this value (the disc is unobstructed).
SLOT_CAP = 0.2


@dataclass(frozen=True)
class SNCReport:
    enclosed: bool
    #: max over neighbours of the footprint gap target -> neighbour (inf without neighbours)
    max_gap: float
    #: narrowest free slot along the target perimeter (diameter of the largest free tangent disc)
    min_free_slot: float
    same_height: bool
    ok: bool
    reason: str
    #: widest free slot along the target perimeter; enclosure requires it < fingertip width
    max_free_slot: float = float("nan")
    #: fraction of the rays from the target centre that hit a neighbour
    ray_coverage: float = float("nan")
    #: distance between the target centre and the centre of the clutter's bounding box (m)
    centre_offset: float = float("nan")
    #: largest per-axis offset of the target from the bounding-box centre, over the box width
    centre_rel_offset: float = float("nan")
    #: per-neighbour gaps (n,)
    gaps: tuple = ()


def perimeter_pieces(poly):
    """The boundary of a CCW convex polygon as 2V pieces, each a map t in [0, 1] -> (point, outward
    normal): ``point = p0 + t (p1 - p0)``, ``normal angle = a0 + t (a1 - a0)``. Pieces 0..V-1 are the
    edges (fixed normal), V..2V-1 the vertices (fixed point, normal sweeping its normal cone).
    Returns ``(p0, p1, a0, a1)`` of shapes (2V, 2), (2V, 2), (2V,), (2V,)."""
    poly = np.asarray(poly, dtype=np.float64)
    normals = edge_normals(poly)
    ang = np.arctan2(normals[:, 1], normals[:, 0])
    prev = np.roll(ang, 1)  # normal of the edge ending at vertex i
    sweep = (ang - prev) % (2 * np.pi)
    p0 = np.concatenate([poly, poly])
    p1 = np.concatenate([np.roll(poly, -1, 0), poly])
    a0 = np.concatenate([ang, prev])
    a1 = np.concatenate([ang, prev + sweep])
    return p0, p1, a0, a1


def _eval_pieces(pieces, idx, t):
    p0, p1, a0, a1 = pieces
    t = np.asarray(t, dtype=np.float64)
    pts = p0[idx] + t[..., None] * (p1[idx] - p0[idx])
    a = a0[idx] + t * (a1[idx] - a0[idx])
    return pts, np.stack([np.cos(a), np.sin(a)], -1)


def perimeter_samples(poly, per_edge: int = 64, corner_fan: int = 17):
    """Points (m, 2) on a CCW convex polygon's boundary with outward unit normals (m, 2): ``per_edge``
    interior points per edge and ``corner_fan`` normals per vertex spanning its normal cone."""
    pieces = perimeter_pieces(poly)
    V = len(pieces[2]) // 2
    te = (np.arange(per_edge) + 0.5) / per_edge
    tc = np.linspace(0.0, 1.0, corner_fan)
    idx = np.concatenate([np.repeat(np.arange(V), per_edge), np.repeat(np.arange(V, 2 * V), corner_fan)])
    t = np.concatenate([np.tile(te, V), np.tile(tc, V)])
    return _eval_pieces(pieces, idx, t)


def max_free_slot(poly, obstacles, per_edge: int = 64, corner_fan: int = 17, keep: int = 2,
                  zooms: int = 6, zoom_points: int = 9, cap: float = SLOT_CAP):
    """Widest free slot (see :func:`free_slots`) anywhere on the boundary of ``poly``, and the
    narrowest one among the grid samples.

    The slot along the boundary is the lower envelope of smooth functions and can peak sharply
    between samples, so the ``keep`` best local maxima of each piece's grid are refined by
    repeated zooming (each zoom shrinks the bracket by ``(zoom_points - 1) / 2``)."""
    pieces = perimeter_pieces(poly)
    V = len(pieces[2]) // 2
    out_min = np.inf
    best = 0.0
    for piece_ids, count in ((np.arange(V), per_edge + 1), (np.arange(V, 2 * V), corner_fan)):
        t = np.linspace(0.0, 1.0, count)
        P = len(piece_ids)
        idx = np.repeat(piece_ids, count)
        pts, nrm = _eval_pieces(pieces, idx, np.tile(t, P))
        val = free_slots(pts, nrm, obstacles, cap).reshape(P, count)
        out_min = min(out_min, float(val.min()))
        best = max(best, float(val.max()))
        # local maxima (plateaus included), best first
        left = np.concatenate([np.full((P, 1), -np.inf), val[:, :-1]], 1)
        right = np.concatenate([val[:, 1:], np.full((P, 1), -np.inf)], 1)
        score = np.where((val >= left) & (val >= right), val, -np.inf)
        k = min(keep, count)
        top = np.argsort(-score, 1)[:, :k]  # (P, k)
        ok = np.take_along_axis(score, top, 1) > -np.inf
        centre = t[top]
        h = np.full(centre.shape, 1.0 / max(count - 1, 1))
        ids = np.repeat(piece_ids[:, None], k, 1)
        offs = np.linspace(-1.0, 1.0, zoom_points)
        for _ in range(zooms):
            tt = np.clip(centre[..., None] + h[..., None] * offs, 0.0, 1.0)  # (P, k, Z)
            pts, nrm = _eval_pieces(pieces, np.repeat(ids[..., None], zoom_points, -1), tt)
            v = free_slots(pts.reshape(-1, 2), nrm.reshape(-1, 2), obstacles, cap).reshape(tt.shape)
            j = v.argmax(-1)
            centre = np.take_along_axis(tt, j[..., None], -1)[..., 0]
            vbest = np.take_along_axis(v, j[..., None], -1)[..., 0]
            best = max(best, float(np.where(ok, vbest, 0.0).max()))
            h = h * 2.0 / (zoom_points - 1)
    return best, out_min


def free_slots(points, normals, obstacles, cap: float = SLOT_CAP) -> np.ndarray:
    """For each boundary point ``p`` with outward normal ``n``, the diameter of the largest disc
    tangent to the boundary there (centre ``p + r n``, radius r) that does not intersect any
    obstacle polygon; slots wider than ``cap`` are reported as ``cap``.

    These discs are nested (all pass through p), so the slot is set by the obstacle point q that
    enters first; q enters at ``r(q) = |q - p|^2 / (2 n.(q - p))`` (for n.(q - p) > 0). The minimum
    over each polygon edge is at a vertex or at the tangency point of the edge's line, both solved
    in closed form here."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    n = np.asarray(normals, dtype=np.float64).reshape(-1, 2)
    obstacles = np.asarray(obstacles, dtype=np.float64)
    if obstacles.size == 0:
        return np.full(len(p), cap)
    v0 = obstacles.reshape(-1, obstacles.shape[-2], 2)
    v1 = np.roll(v0, -1, axis=-2).reshape(-1, 2)
    v0 = v0.reshape(-1, 2)  # all obstacle edges v0 -> v1 (E, 2)
    px, py, nx, ny = p[:, 0:1], p[:, 1:2], n[:, 0:1], n[:, 1:2]  # (m, 1)
    # vertices q = v0: enter at |q - p|^2 / (2 n.(q - p))
    wx, wy = v0[:, 0] - px, v0[:, 1] - py  # (m, E)
    nw = wx * nx + wy * ny
    with np.errstate(divide="ignore", invalid="ignore"):
        r_vert = np.where(nw > 1e-15, (wx * wx + wy * wy) / (2 * nw), np.inf)
    # edge interiors: tangency with the edge's line (unit normal m oriented towards p):
    # s(p) + r m.n = r  ->  r = s(p) / (1 - m.n), touching at the foot c(r) - r m
    ex, ey = v1[:, 0] - v0[:, 0], v1[:, 1] - v0[:, 1]
    L2 = ex * ex + ey * ey
    L = np.sqrt(L2)
    mx, my = ey / L, -ex / L
    sp = -(wx * mx + wy * my)  # signed distance of p to the line
    sg = np.where(sp >= 0, 1.0, -1.0)
    mn = sg * (mx * nx + my * ny)
    den = 1.0 - mn
    with np.errstate(divide="ignore", invalid="ignore"):
        r_line = np.where(den > 1e-12, sg * sp / den, np.inf)
    finite = np.isfinite(r_line)
    rl = np.where(finite, r_line, 0.0)
    fx = -wx + rl * (nx - sg * mx)  # foot - v0
    fy = -wy + rl * (ny - sg * my)
    t = (fx * ex + fy * ey) / L2
    r_line = np.where(finite & (t >= 0) & (t <= 1) & (r_line > 0), r_line, np.inf)
    r = np.minimum(r_vert.min(1), r_line.min(1))
    return np.minimum(2 * r, cap)


def _ray_dirs(centre, polys, num_rays: int, eps: float = 1e-7):
    ang = np.linspace(0.0, 2 * np.pi, num_rays, endpoint=False)
    if len(polys):
        v = polys.reshape(-1, 2) - centre
        va = np.arctan2(v[:, 1], v[:, 0])
        ang = np.concatenate([ang, va - eps, va + eps])
    return np.stack([np.cos(ang), np.sin(ang)], -1)


def certify_snc(
    layout: Layout,
    fingertip_width: float = FINGERTIP_WIDTH,
    height_tol: float = 1e-6,
    heights=None,
    num_rays: int = 360,
    centre_frac: float = 1.0 / 6.0,
    per_edge: int = 64,
    corner_fan: int = 17,
) -> SNCReport:
    """Check the three SNC conditions for ``layout`` (entry 0 the target); see the module docstring.

    ``heights`` (k,) overrides the heights implied by the piece types (all 0.09 m for cuboids)."""
    polys = footprints(layout)
    target, others = polys[0], polys[1:]
    k = layout.num_objects
    if heights is None:
        heights = 2.0 * layout.half_sizes[:, 2]
    heights = np.asarray(heights, dtype=np.float64).reshape(-1)
    if len(heights) != k:
        raise ValueError(f"heights has {len(heights)} entries for {k} objects")
    same_height = bool(np.ptp(heights) <= height_tol)

    if layout.n == 0:
        return SNCReport(enclosed=False, max_gap=float("inf"), min_free_slot=SLOT_CAP, same_height=same_height,
                         ok=False, reason="no neighbours (single object)", max_free_slot=SLOT_CAP,
                         ray_coverage=0.0, centre_offset=0.0, centre_rel_offset=0.0, gaps=())

    gaps = tuple(polygon_distance(target, p) for p in others)
    max_gap = float(max(gaps))

    max_slot, min_slot = max_free_slot(target, others, per_edge, corner_fan)

    centre = layout.xy[0]
    dirs = _ray_dirs(centre, others, num_rays)
    hit = np.isfinite(ray_cast(centre, dirs, others)).any(1)
    coverage = float(hit.mean())

    allp = polys.reshape(-1, 2)
    lo, hi = allp.min(0), allp.max(0)
    off = 0.5 * (lo + hi) - centre
    centre_offset = float(np.linalg.norm(off))
    centre_rel = float((np.abs(off) / (hi - lo)).max())

    reasons = []
    if max_slot >= fingertip_width:
        reasons.append(f"free slot of {max_slot * 100:.2f} cm >= fingertip {fingertip_width * 100:.2f} cm")
    if not hit.all():
        reasons.append(f"rays from the target escape ({(1 - coverage) * 100:.1f}% of directions)")
    if centre_rel > centre_frac:
        reasons.append(f"target off the clutter centre ({centre_rel:.2f} of its width > {centre_frac:.2f})")
    enclosed = not reasons
    if max_gap >= fingertip_width:
        reasons.append(f"gap {max_gap * 100:.2f} cm >= fingertip {fingertip_width * 100:.2f} cm")
    if not same_height:
        reasons.append("heights differ")
    ok = not reasons
    return SNCReport(
        enclosed=enclosed,
        max_gap=max_gap,
        min_free_slot=min_slot,
        same_height=same_height,
        ok=ok,
        reason="ok" if ok else "; ".join(reasons),
        max_free_slot=max_slot,
        ray_coverage=coverage,
        centre_offset=centre_offset,
        centre_rel_offset=centre_rel,
        gaps=gaps,
    )


def blocked_faces(polys, fingertip_width: float = FINGERTIP_WIDTH, span: float = 0.05) -> int:
    """How many of the four faces of an axis-aligned target ``polys[0]`` have a neighbour
    (``polys[1:]``) within a fingertip of the face's middle ``span``: the faces a straight pinch
    cannot reach without pushing something first."""
    target = np.asarray(polys[0], dtype=np.float64)
    centre = target.mean(0)
    half = 0.5 * (target.max(0) - target.min(0))
    others = np.asarray(polys[1:], dtype=np.float64)
    count = 0
    for side in range(4):
        a = side * np.pi / 2
        u, t = np.array([np.cos(a), np.sin(a)]), np.array([-np.sin(a), np.cos(a)])
        r = fingertip_width / 2
        pts = centre + (np.abs(u) @ half + r) * u + np.linspace(-span / 2, span / 2, 6)[:, None] * t
        count += bool(len(others) and (point_polygon_distance(pts, others) < r).any())
    return count


__all__ = [
    "blocked_faces",
    "SNCReport",
    "certify_snc",
    "perimeter_samples",
    "perimeter_pieces",
    "free_slots",
    "max_free_slot",
    "SLOT_CAP",
]
