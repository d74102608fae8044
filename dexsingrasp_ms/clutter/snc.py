"""Certification of Singulation-Necessary Clutter (SNC), the paper's three sufficient conditions:

1. *enclosed*: the target is fully enclosed by non-target objects and lies at the clutter's centre;
2. the horizontal gap between the target and each surrounding object is below the fingertip size;
3. all objects have the same height.

Condition (1) is made concrete for a fingertip of width ``w``:

* **no free slot**: at every sample of the target's perimeter (edge points with the edge normal,
  and each corner with a fan of normals from one edge normal through the diagonal to the other), a
  disc of diameter ``w`` touching the target from outside at that point must intersect some
  neighbour. Per sample we compute the *free slot*, the diameter of the largest such disc that
  fits without touching a neighbour (bisection on a monotone function); enclosure needs every slot
  to be narrower than ``w``.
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


def perimeter_samples(poly, per_edge: int = 24, corner_fan: int = 5):
    """Points (m, 2) on a CCW convex polygon's boundary with outward unit normals (m, 2): ``per_edge``
    interior points per edge and ``corner_fan`` normals per vertex spanning its normal cone."""
    poly = np.asarray(poly, dtype=np.float64)
    V = len(poly)
    normals = edge_normals(poly)
    pts, nrm = [], []
    f = (np.arange(per_edge) + 0.5) / per_edge
    for i in range(V):
        a, b = poly[i], poly[(i + 1) % V]
        pts.append(a + f[:, None] * (b - a))
        nrm.append(np.repeat(normals[i][None], per_edge, 0))
    for i in range(V):
        n0, n1 = normals[i - 1], normals[i]  # the two edges meeting at vertex i
        a0 = np.arctan2(n0[1], n0[0])
        da = (np.arctan2(n1[1], n1[0]) - a0) % (2 * np.pi)
        ang = a0 + da * np.linspace(0.0, 1.0, corner_fan)
        pts.append(np.repeat(poly[i][None], corner_fan, 0))
        nrm.append(np.stack([np.cos(ang), np.sin(ang)], -1))
    return np.concatenate(pts), np.concatenate(nrm)


def free_slots(points, normals, obstacles, cap: float = SLOT_CAP, iters: int = 40) -> np.ndarray:
    """For each boundary point/outward normal, the diameter of the largest disc tangent to the
    boundary there (centre ``p + r * n``) that does not intersect any obstacle polygon.

    ``g(r) = min_j dist(p + r n, P_j) - r`` is non-increasing in r (distance is 1-Lipschitz), so
    its root is found by bisection; slots wider than ``cap`` are reported as ``cap``."""
    points = np.asarray(points, dtype=np.float64)
    normals = np.asarray(normals, dtype=np.float64)
    obstacles = np.asarray(obstacles, dtype=np.float64)
    m = len(points)
    if len(obstacles) == 0:
        return np.full(m, cap)

    def g(r):
        c = points + r[:, None] * normals
        return point_polygon_distance(c, obstacles).min(1) - r

    lo = np.zeros(m)
    hi = np.full(m, cap / 2.0)
    open_ = g(hi) >= 0.0
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        pos = g(mid) >= 0.0
        lo = np.where(pos, mid, lo)
        hi = np.where(pos, hi, mid)
    return np.where(open_, cap, 2.0 * lo)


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
    per_edge: int = 24,
    corner_fan: int = 5,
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

    pts, nrm = perimeter_samples(target, per_edge, corner_fan)
    slots = free_slots(pts, nrm, others)
    max_slot, min_slot = float(slots.max()), float(slots.min())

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


__all__ = ["SNCReport", "certify_snc", "perimeter_samples", "free_slots", "SLOT_CAP"]
