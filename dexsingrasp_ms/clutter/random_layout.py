"""Seeded generator of random arrangements R-n (the original generator was never published).

Construction (per attempt, all randomness from the caller's ``numpy.random.Generator``):

* the target is a 1x1 cube at the origin (yaw ``target_yaw`` = 0);
* neighbours fill *slots* around it: first the 4 sides (for n < 4, n distinct random sides), then
  ``n - 4`` distinct random corners;
* a side piece has a random type; a 1x2/1x3 lies along the side (spanning it, shifted towards a
  free adjacent corner) with probability ``p_along`` when an adjacent corner is left free, else it
  points radially outwards; a 1x1 is shifted tangentially by up to ``side_shift``;
* a corner piece has a random type, long axis along x or y (pointing away from the target);
* every piece gets a yaw jitter in ``+-yaw_jitter_deg`` and is then translated along its
  closest-approach direction until its footprint gap to the target equals a gap drawn uniformly in
  ``[gap_min, gap_max]``;
* a piece is redrawn (up to ``piece_tries`` times) while it comes closer than ``clearance`` to an
  already placed object or leaves the ``region`` x ``region`` square centred on the target; an
  attempt that cannot place a piece, or (for n >= ``snc_from_n``) that fails
  :func:`certify_snc`, is discarded and restarted.

So every kept layout has all target gaps in [gap_min, gap_max] (below the fingertip width),
pairwise clearance >= ``clearance``, and for n = 8 certified SNC. n = 4, 6 are curriculum stages and
are not required to be SNC.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from .geometry import polygon_distance, polygons_overlap
from .layout import Layout, footprints, rect_corners, to_array
from .snc import certify_snc, free_slots, perimeter_samples
from .specs import CUBE, FINGERTIP_WIDTH, MAX_NEIGHBOURS, MAX_OBJECTS, TYPE_1X1, TYPE_HALF_SIZES

GENERATOR_VERSION = "dexsingrasp_ms.random_layout/1"

_SIDE_ANGLES = np.array([0.0, 0.5, 1.0, 1.5]) * np.pi  # outward normal of side i
# corner c lies between side c and side c+1 (c=0: +x+y); its local frame is rotated by c * pi/2


@dataclass(frozen=True)
class RandomLayoutParams:
    gap_min: float = 0.010
    gap_max: float = 0.018
    yaw_jitter_deg: float = 15.0
    clearance: float = 0.002
    region: float = 0.5
    #: probabilities of the neighbour types 1x1, 1x2, 1x3
    type_probs: tuple = (1 / 3, 1 / 3, 1 / 3)
    #: probability that a long side piece lies along the side (when an adjacent corner is free)
    p_along: float = 0.5
    #: tangential shift range of 1x1 / radial side pieces and jitter of along pieces (m)
    side_shift: float = 0.015
    #: corner pieces: the closest-approach direction from the target corner is kept within
    #: [corner_angle_min, 90 - corner_angle_min] degrees of the local x axis
    corner_angle_min_deg: float = 15.0
    target_yaw: float = 0.0
    #: n >= snc_from_n must pass certify_snc (with fingertip_width)
    snc_from_n: int = 8
    fingertip_width: float = FINGERTIP_WIDTH
    #: pose redraws per (slot, type) before the type is dropped for that slot
    piece_tries: int = 30
    max_attempts: int = 2000

    def __post_init__(self):
        if not 0 < self.clearance <= self.gap_min < self.gap_max:
            raise ValueError("need 0 < clearance <= gap_min < gap_max")
        if len(self.type_probs) != 3 or abs(sum(self.type_probs) - 1.0) > 1e-6:
            raise ValueError("type_probs must be 3 probabilities summing to 1")

    def to_dict(self) -> dict:
        d = asdict(self)
        d["type_probs"] = list(d["type_probs"])
        return d


def _rot(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s], [s, c]])


def _wrap(a):
    return (a + np.pi) % (2 * np.pi) - np.pi


def _set_gap(target_poly, xy, yaw, half, gap, iters: int = 6):
    """Translate the piece along its closest-approach direction until its gap to the target is
    ``gap``; returns the new centre or None."""
    xy = np.array(xy, dtype=np.float64)
    for _ in range(iters):
        poly = rect_corners(xy, yaw, half)
        d, pa, pb = polygon_distance(target_poly, poly, return_points=True)
        if d <= 0.0 or pa is None:
            return None
        if abs(d - gap) < 1e-9:
            break
        xy = xy + (gap - d) * (pb - pa) / d
    return xy


def _side_piece(i, typ, free_adjacent, rng, p):
    """Rough pose (xy, yaw) and gap of a piece on side i, before the gap correction; None if the
    type cannot sit on this side (a long piece that fits neither along nor radially)."""
    hx, hy = TYPE_HALF_SIZES[typ, :2]
    jit = np.deg2rad(p.yaw_jitter_deg) * rng.uniform(-1, 1)
    plus_free, minus_free = free_adjacent
    can_along = typ != TYPE_1X1 and (plus_free or minus_free)
    can_radial = typ == TYPE_1X1 or CUBE / 2 + p.gap_min + 2 * hy <= p.region / 2
    if not (can_along or can_radial):
        return None
    along = can_along and (not can_radial or rng.random() < p.p_along)
    if along:  # long axis along the side tangent (the side's local y), spanning it
        yaw_l = 0.0
        excess = hy - CUBE / 2
        if plus_free and minus_free:
            s = rng.uniform(-excess - p.side_shift, excess + p.side_shift)
        else:  # extend towards the free corner only
            sign = 1.0 if plus_free else -1.0
            s = sign * excess + rng.uniform(-p.side_shift, p.side_shift)
        depth = hx
    else:  # 1x1, or long axis pointing radially outwards
        yaw_l = 0.0 if typ == TYPE_1X1 else np.pi / 2
        s = rng.uniform(-p.side_shift, p.side_shift)
        depth = hy if typ != TYPE_1X1 else hx
    g = rng.uniform(p.gap_min, p.gap_max)
    local = np.array([CUBE / 2 + g + depth, s])
    a = _SIDE_ANGLES[i]
    return _rot(a) @ local, _wrap(a + yaw_l + jit), g


def _corner_piece(c, typ, rng, p):
    """Rough pose and gap of a piece at corner c (long axis pointing away along x or y)."""
    hx, hy = TYPE_HALF_SIZES[typ, :2]
    if CUBE / 2 + 2 * hy > p.region / 2:  # a long piece that cannot fit the region here
        return None
    jit = np.deg2rad(p.yaw_jitter_deg) * rng.uniform(-1, 1)
    along_x = typ != TYPE_1X1 and rng.random() < 0.5
    yaw_l = np.pi / 2 if along_x else 0.0
    ex, ey = (hy, hx) if along_x else (hx, hy)  # local half extents in the corner frame
    g = rng.uniform(p.gap_min, p.gap_max)
    amin = np.deg2rad(p.corner_angle_min_deg)
    phi = rng.uniform(amin, np.pi / 2 - amin)
    local = np.array([CUBE / 2 + g * np.cos(phi) + ex, CUBE / 2 + g * np.sin(phi) + ey])
    a = c * np.pi / 2
    return _rot(a) @ local, _wrap(a + yaw_l + jit), g


def _corner_sample_mask(pts, c):
    """Perimeter samples of the target that belong to corner c (its fan and the two half edges)."""
    a = c * np.pi / 2 + np.pi / 4
    v = np.array([np.cos(a), np.sin(a)]) * np.sqrt(2) * CUBE / 2  # the target's corner c
    return np.abs(pts - v).max(1) <= CUBE / 2 + 1e-9


def _side_middle_mask(pts, i, margin):
    """Perimeter samples on side i farther than ``margin`` from both of its corners."""
    a = _SIDE_ANGLES[i]
    u = np.array([np.cos(a), np.sin(a)])
    t = np.array([-u[1], u[0]])
    on_side = np.abs(pts @ u - CUBE / 2) < 1e-9
    return on_side & (np.abs(pts @ t) <= CUBE / 2 - margin)


def _draw_type(rng, probs, excluded):
    w = np.array(probs, dtype=np.float64)
    w[list(excluded)] = 0.0
    if w.sum() <= 0:
        return None
    return int(rng.choice(len(w), p=w / w.sum()))


def _try_layout(n: int, rng: np.random.Generator, p: RandomLayoutParams, diag=None):
    def rej(why):
        if diag is not None:
            diag[why] = diag.get(why, 0) + 1

    target_poly = rect_corners(np.zeros(2), p.target_yaw, TYPE_HALF_SIZES[TYPE_1X1, :2])
    if n <= 4:
        sides = np.sort(rng.choice(4, size=n, replace=False))
        corners = np.array([], dtype=np.int64)
    else:
        sides = np.arange(4)
        corners = np.sort(rng.choice(4, size=n - 4, replace=False))
    corner_set = set(corners.tolist())
    want_snc = n >= p.snc_from_n
    if want_snc:
        pts, nrm = perimeter_samples(target_poly)
    half_region = p.region / 2
    xy, yaw, types, polys = [np.zeros(2)], [p.target_yaw], [TYPE_1X1], [target_poly]
    slots = [("side", int(i)) for i in sides] + [("corner", int(c)) for c in corners]
    for kind, idx in slots:
        excluded = set()
        placed = False
        # the drawn type keeps its pose redraws; a type that cannot be placed is dropped and the
        # type redrawn from the remaining ones (so infeasible types do not sink the attempt)
        while not placed:
            typ = _draw_type(rng, p.type_probs, excluded)
            if typ is None:
                rej(f"ATTEMPT FAILED at {kind}")
                return None
            half = TYPE_HALF_SIZES[typ, :2]
            for _ in range(p.piece_tries):
                if kind == "side":
                    free = ((idx % 4) not in corner_set, ((idx - 1) % 4) not in corner_set)
                    rough = _side_piece(idx, typ, free, rng, p)
                else:
                    rough = _corner_piece(idx, typ, rng, p)
                if rough is None:
                    break
                c_xy, c_yaw, g = rough
                c_xy = _set_gap(target_poly, c_xy, c_yaw, half, g)
                if c_xy is None:
                    rej(f"{kind}: gap correction")
                    continue
                poly = rect_corners(c_xy, c_yaw, half)
                if np.abs(poly).max() > half_region:
                    rej(f"{kind}: region")
                    continue
                gap = polygon_distance(target_poly, poly)
                if not p.gap_min - 1e-9 <= gap <= p.gap_max + 1e-9:
                    rej(f"{kind}: gap range")
                    continue
                if any(polygons_overlap(poly, q, p.clearance) for q in polys[1:]):
                    rej(f"{kind}: overlap")
                    continue
                if want_snc and kind == "side":
                    # early pruning: the middle of this side must already leave no fingertip slot
                    m = _side_middle_mask(pts, idx, p.fingertip_width)
                    if free_slots(pts[m], nrm[m], poly[None]).max() >= p.fingertip_width:
                        rej("side: slot")
                        continue
                if want_snc and kind == "corner":
                    # the corner and its two half edges are now final: no fingertip slot there
                    m = _corner_sample_mask(pts, idx)
                    obstacles = np.stack(polys[1:] + [poly])
                    if free_slots(pts[m], nrm[m], obstacles).max() >= p.fingertip_width:
                        rej("corner: slot")
                        continue
                placed = True
                break
            if not placed:
                rej(f"{kind}: type {typ} dropped")
                excluded.add(typ)
        xy.append(c_xy)
        yaw.append(c_yaw)
        types.append(typ)
        polys.append(poly)
    layout = Layout(xy=np.array(xy), yaw=np.array(yaw), types=np.array(types))
    if want_snc and not certify_snc(layout, fingertip_width=p.fingertip_width).ok:
        rej("ATTEMPT FAILED final SNC")
        return None
    return layout


def random_layout(n: int, rng: np.random.Generator, params: RandomLayoutParams | None = None,
                  stats: dict | None = None) -> Layout:
    """One R-n layout drawn from ``rng``. ``stats`` (optional dict) accumulates ``attempts`` and
    ``accepted`` counts (the generator's acceptance rate)."""
    p = params or RandomLayoutParams()
    n = int(n)
    if not 1 <= n <= MAX_NEIGHBOURS:
        raise ValueError(f"random layouts have 1..{MAX_NEIGHBOURS} neighbours, got n={n}")
    for attempt in range(1, p.max_attempts + 1):
        layout = _try_layout(n, rng, p)
        if layout is not None:
            if stats is not None:
                stats["attempts"] = stats.get("attempts", 0) + attempt
                stats["accepted"] = stats.get("accepted", 0) + 1
            return layout
    raise RuntimeError(f"no valid R-{n} layout in {p.max_attempts} attempts; relax RandomLayoutParams")


def check_layout(layout: Layout, params: RandomLayoutParams | None = None) -> list[str]:
    """Constraint violations of a random layout (empty list = valid)."""
    p = params or RandomLayoutParams()
    polys = footprints(layout)
    problems = []
    if not np.allclose(layout.xy[0], 0.0) or layout.types[0] != TYPE_1X1:
        problems.append("target is not a 1x1 at the origin")
    for j in range(1, layout.num_objects):
        g = polygon_distance(polys[0], polys[j])
        if not p.gap_min - 1e-6 <= g <= p.gap_max + 1e-6:
            problems.append(f"neighbour {j} gap {g:.4f} outside [{p.gap_min}, {p.gap_max}]")
    for i in range(layout.num_objects):
        for j in range(i + 1, layout.num_objects):
            if polygons_overlap(polys[i], polys[j], p.clearance - 1e-6):
                problems.append(f"objects {i} and {j} closer than {p.clearance}")
    if np.abs(polys).max() > p.region / 2 + 1e-6:
        problems.append("outside the region")
    return problems


def iter_random_layouts(n: int, rng: np.random.Generator, params: RandomLayoutParams | None = None,
                        stats: dict | None = None):
    """Endless stream of R-n layouts from ``rng``."""
    while True:
        yield random_layout(n, rng, params, stats)


def generate_set(n: int, count: int, seed, params: RandomLayoutParams | None = None,
                 stats: dict | None = None) -> np.ndarray:
    """(count, 9, 4) float32 arrangements, deterministic given ``seed`` (an int or a sequence of
    ints, as ``numpy.random.default_rng`` takes)."""
    rng = np.random.default_rng(seed)
    out = np.zeros((count, MAX_OBJECTS, 4), dtype=np.float32)
    stream = iter_random_layouts(n, rng, params, stats)
    for i in range(count):
        out[i] = to_array(next(stream))
    return out


__all__ = [
    "GENERATOR_VERSION",
    "RandomLayoutParams",
    "random_layout",
    "check_layout",
    "iter_random_layouts",
    "generate_set",
]
