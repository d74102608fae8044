"""Seeded generator of the tight random arrangements R-n (the original generator was never published).

It builds the shipped R-8 (certified singulation-necessary) and the ``arrangements="tight"`` variant
of R-4 / R-6, a harder task beyond the paper's; the default R-4 / R-6 are the loose ones of
:mod:`.loose_layout`.

Construction (per attempt, all randomness from the caller's ``numpy.random.Generator``):

* the target is a 1x1 cube at the origin (yaw ``target_yaw`` = 0);
* neighbours fill *slots* around it: first the 4 sides (for n < 4, n distinct random sides), then
  ``n - 4`` distinct random corners;
* a piece type is drawn from ``type_probs``; a type that cannot be placed in a slot (after
  ``piece_tries`` candidate poses) is dropped for that slot and the type redrawn;
* side pieces: a 1x2/1x3 lies along the side (spanning it, shifted towards a free adjacent corner)
  with probability ``p_along`` when an adjacent corner is left free, else it points radially
  outwards (if that fits the region); a 1x1 or radial piece is shifted tangentially by up to
  ``side_shift``;
* corner pieces: long axis along x or y of the corner (pointing away from the target), put past
  the two adjacent side pieces;
* every piece gets a yaw jitter in ``+-yaw_jitter_deg`` and is then translated along its
  closest-approach direction until its footprint gap to the target equals a gap drawn uniformly in
  ``[gap_min, gap_max]``;
* a candidate is rejected when it comes closer than ``clearance`` to an already placed object or
  leaves the ``region`` x ``region`` square centred on the target; for n >= ``snc_from_n`` also
  when it leaves a fingertip slot (``fingertip_width - snc_margin``) next to the target where it is
  already final (checked per corner, and early on the middle of each side), and the finished
  layout must pass :func:`certify_snc` at ``fingertip_width - snc_margin``;
* an attempt that cannot place a piece is discarded and restarted.

So every kept layout has all target gaps in [gap_min, gap_max] (below the fingertip width),
pairwise clearance >= ``clearance``, and for n = 8 certified SNC. n = 4, 6 are curriculum stages and
are not required to be SNC. Consequences of the constraints: with all 8 neighbours within
``gap_max`` of the target and the 0.5 m region, a 1x3 fits neither a corner nor (radially) a side,
so R-8 holds 1x1 and 1x2 pieces only; and since a tilted face opens a wedge a fingertip fits in,
the side pieces of R-8 end up only slightly rotated (the SNC rejection, not a separate parameter).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from .geometry import point_polygon_distance, polygon_distance, polygon_distance_batch, polygons_overlap
from .layout import Layout, footprints, rect_corners, to_array
from .snc import certify_snc, perimeter_samples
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
    #: corner pieces: the direction from the target's corner to the piece is kept within
    #: [corner_angle_min, 90 - corner_angle_min] degrees of the corner frame's x axis
    corner_angle_min_deg: float = 10.0
    target_yaw: float = 0.0
    #: n >= snc_from_n must pass certify_snc (with fingertip_width)
    snc_from_n: int = 8
    fingertip_width: float = FINGERTIP_WIDTH
    #: the generator demands free slots below ``fingertip_width - snc_margin`` on the default
    #: perimeter sampling, so that the layouts stay SNC under any finer sampling
    snc_margin: float = 0.001
    #: candidate poses per (slot, type) before the type is dropped for that slot
    piece_tries: int = 64
    max_attempts: int = 5000

    def __post_init__(self):
        if not 0 < self.clearance <= self.gap_min < self.gap_max:
            raise ValueError("need 0 < clearance <= gap_min < gap_max")
        if self.gap_max >= self.fingertip_width - self.snc_margin:
            raise ValueError("gap_max must stay below fingertip_width - snc_margin")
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


def _set_gap_batch(target_poly, xy, yaw, half, gap, iters: int = 6):
    """Translate each candidate along its closest-approach direction until its footprint gap to the
    target is ``gap``; returns the new centres (K, 2) and a validity mask (False where the
    candidate intersects the target)."""
    xy = np.array(xy, dtype=np.float64)
    valid = np.ones(len(xy), dtype=bool)
    for _ in range(iters):
        d, pa, pb = polygon_distance_batch(rect_corners(xy, yaw, half), target_poly)
        valid &= d > 0.0
        err = np.where(valid, gap - d, 0.0)
        if np.abs(err).max() < 1e-10:
            break
        step = (pa - pb) / np.where(valid, d, 1.0)[:, None]  # unit vector target -> piece
        xy = xy + np.where(valid[:, None], err[:, None] * step, 0.0)
    return xy, valid


def _extents(hx, hy, theta):
    """Half extents (along the frame's x, y) of a rectangle rotated by ``theta`` in that frame."""
    c, s = np.abs(np.cos(theta)), np.abs(np.sin(theta))
    return hx * c + hy * s, hx * s + hy * c


def _side_candidates(i, typ, free_adjacent, K, rng, p):
    """K rough poses (xy, yaw) and gaps for a piece of type ``typ`` on side i (before the gap
    correction); None if the type cannot sit on this side (a long piece that fits neither along
    the side, for want of a free adjacent corner, nor radially, for want of room in the region)."""
    hx, hy = TYPE_HALF_SIZES[typ, :2]
    plus_free, minus_free = free_adjacent
    long_ = typ != TYPE_1X1
    can_along = long_ and (plus_free or minus_free)
    can_radial = not long_ or CUBE / 2 + p.gap_min + 2 * hy <= p.region / 2
    if not (can_along or can_radial):
        return None
    jit = np.deg2rad(p.yaw_jitter_deg) * rng.uniform(-1, 1, K)
    u_orient, u_shift, g = rng.random(K), rng.uniform(-1, 1, K), rng.uniform(p.gap_min, p.gap_max, K)
    along = np.full(K, can_along) & (not can_radial or (u_orient < p.p_along))
    excess = hy - CUBE / 2
    if plus_free and minus_free:  # an along piece may extend towards either corner
        s_along = u_shift * (excess + p.side_shift)
    else:  # only towards the free one
        s_along = (1.0 if plus_free else -1.0) * excess + u_shift * p.side_shift
    s = np.where(along, s_along, u_shift * p.side_shift)
    theta = np.where(along | (not long_), 0.0, np.pi / 2) + jit  # yaw in the side's frame
    depth, _ = _extents(hx, hy, theta)  # half extent along the side's outward normal
    local = np.stack([CUBE / 2 + g + depth, s], -1)
    a = _SIDE_ANGLES[i]
    return local @ _rot(a).T, _wrap(a + theta), g


def _corner_candidates(c, typ, K, rng, p, polys_xy_side, polys_yx_side):
    """K rough poses and gaps for a piece at corner c, long axis pointing away along x or y of the
    corner's frame (rotated by c * pi/2 so that the corner is the (+x, +y) one); None if the type
    cannot fit the region there.

    The piece's rotated bounding box is put in the corner's quadrant, past the adjacent side pieces
    (``polys_xy_side``: the piece on the frame's +x side, ``polys_yx_side``: on its +y side; None if
    absent) plus the clearance, at a gap drawn in [gap_min, gap_max] from the target's corner."""
    hx, hy = TYPE_HALF_SIZES[typ, :2]
    if CUBE / 2 + p.gap_min + 2 * hy > p.region / 2:
        return None
    a = c * np.pi / 2
    R = _rot(a)
    h = CUBE / 2
    # how far the side pieces reach past the target's corner, in the corner frame
    need_y = 0.0 if polys_xy_side is None else (polys_xy_side @ R)[:, 1].max() - h + p.clearance
    need_x = 0.0 if polys_yx_side is None else (polys_yx_side @ R)[:, 0].max() - h + p.clearance
    need_x, need_y = max(need_x, 0.0), max(need_y, 0.0)
    jit = np.deg2rad(p.yaw_jitter_deg) * rng.uniform(-1, 1, K)
    along_x = (typ != TYPE_1X1) & (rng.random(K) < 0.5)
    u_gap, u_phi = rng.random(K), rng.random(K)
    g_lo = max(p.gap_min, float(np.hypot(need_x, need_y)))
    g = g_lo + u_gap * max(p.gap_max - g_lo, 0.0)
    amin = np.deg2rad(p.corner_angle_min_deg)
    with np.errstate(invalid="ignore", divide="ignore"):
        phi_lo = np.maximum(np.arcsin(np.clip(need_y / g, 0, 1)), amin)
        phi_hi = np.minimum(np.arccos(np.clip(need_x / g, 0, 1)), np.pi / 2 - amin)
    phi = phi_lo + u_phi * np.maximum(phi_hi - phi_lo, 0.0)
    theta = np.where(along_x, np.pi / 2, 0.0) + jit
    ex, ey = _extents(hx, hy, theta)
    local = np.stack([h + g * np.cos(phi) + ex, h + g * np.sin(phi) + ey], -1)
    return local @ R.T, _wrap(a + theta), g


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


def _count(diag, why, k=1):
    if diag is not None and k:
        diag[why] = diag.get(why, 0) + int(k)


def _place_piece(kind, idx, typ, polys, side_polys, corner_set, rng, p, snc_samples, diag):
    """Draw ``piece_tries`` candidate poses for one piece at once and return the first valid one
    (xy, yaw, footprint) or None. Taking the first valid of i.i.d. draws is the same as redrawing
    one at a time until one is valid."""
    K = p.piece_tries
    half = TYPE_HALF_SIZES[typ, :2]
    if kind == "side":
        free = ((idx % 4) not in corner_set, ((idx - 1) % 4) not in corner_set)
        cand = _side_candidates(idx, typ, free, K, rng, p)
    else:
        cand = _corner_candidates(idx, typ, K, rng, p, side_polys.get(idx % 4), side_polys.get((idx + 1) % 4))
    if cand is None:
        _count(diag, f"{kind}: type {typ} cannot fit")
        return None
    xy, yaw, g = cand
    target_poly = polys[0]
    xy, ok = _set_gap_batch(target_poly, xy, yaw, half, g)
    _count(diag, f"{kind}: gap correction", (~ok).sum())
    cand_polys = rect_corners(xy, yaw, half)
    inside = np.abs(cand_polys).max((1, 2)) <= p.region / 2
    _count(diag, f"{kind}: region", (ok & ~inside).sum())
    ok &= inside
    gap = polygon_distance_batch(cand_polys, target_poly)[0]
    in_range = (gap >= p.gap_min - 1e-9) & (gap <= p.gap_max + 1e-9)
    _count(diag, f"{kind}: gap range", (ok & ~in_range).sum())
    ok &= in_range
    for q in polys[1:]:
        clear = polygon_distance_batch(cand_polys, q)[0] >= p.clearance
        _count(diag, f"{kind}: overlap", (ok & ~clear).sum())
        ok &= clear
    idx_ok = np.flatnonzero(ok)
    if snc_samples is not None and len(idx_ok):
        # a fingertip disc (diameter w) touching the target at a sample must hit some obstacle:
        # the disc centre c = p + n w/2 must be closer than w/2 to the nearest obstacle
        pts, nrm = snc_samples
        w = p.fingertip_width - p.snc_margin
        r = w / 2
        if kind == "side":  # early pruning: the middle of the side must leave no slot already
            m = _side_middle_mask(pts, idx, w)
            fixed = []
        else:  # this corner and its two half edges are final now: no fingertip slot there
            m = _corner_sample_mask(pts, idx)
            fixed = polys[1:]
        centres = pts[m] + r * nrm[m]
        d = point_polygon_distance(centres, cand_polys[idx_ok])  # (m, K')
        if fixed:
            d = np.minimum(d, point_polygon_distance(centres, np.stack(fixed)).min(1, keepdims=True))
        slot_free = (d >= r).any(0)
        _count(diag, f"{kind}: slot", slot_free.sum())
        idx_ok = idx_ok[~slot_free]
    if len(idx_ok) == 0:
        return None
    j = idx_ok[0]
    return xy[j], float(yaw[j]), cand_polys[j]


def _try_layout(n: int, rng: np.random.Generator, p: RandomLayoutParams, diag=None):
    """One construction attempt; None when it fails (see the module docstring)."""
    target_poly = rect_corners(np.zeros(2), p.target_yaw, TYPE_HALF_SIZES[TYPE_1X1, :2])
    if n <= 4:
        sides = np.sort(rng.choice(4, size=n, replace=False))
        corners = np.array([], dtype=np.int64)
    else:
        sides = np.arange(4)
        corners = np.sort(rng.choice(4, size=n - 4, replace=False))
    corner_set = set(corners.tolist())
    want_snc = n >= p.snc_from_n
    snc_samples = perimeter_samples(target_poly) if want_snc else None
    xy, yaw, types, polys = [np.zeros(2)], [p.target_yaw], [TYPE_1X1], [target_poly]
    side_polys = {}
    slots = [("side", int(i)) for i in sides] + [("corner", int(c)) for c in corners]
    for kind, idx in slots:
        # the drawn type gets piece_tries pose draws; a type that cannot be placed is dropped for
        # this slot and the type redrawn from the remaining ones
        excluded = set()
        while True:
            typ = _draw_type(rng, p.type_probs, excluded)
            if typ is None:
                _count(diag, f"attempt failed at a {kind}")
                return None
            placed = _place_piece(kind, idx, typ, polys, side_polys, corner_set, rng, p, snc_samples,
                                  diag)
            if placed is not None:
                break
            excluded.add(typ)
        if kind == "side":
            side_polys[idx] = placed[2]
        xy.append(placed[0])
        yaw.append(placed[1])
        types.append(typ)
        polys.append(placed[2])
    layout = Layout(xy=np.array(xy), yaw=np.array(yaw), types=np.array(types))
    if want_snc and not certify_snc(layout, fingertip_width=p.fingertip_width - p.snc_margin).ok:
        _count(diag, "attempt failed the final SNC check")
        return None
    return layout


def random_layout(n: int, rng: np.random.Generator, params: RandomLayoutParams | None = None,
                  stats: dict | None = None) -> Layout:
    """One R-n layout drawn from ``rng``. ``stats`` (optional dict) accumulates ``attempts`` and
    ``accepted`` counts (the generator's acceptance rate is accepted / attempts) and, under
    ``rejects``, counts of rejected candidate poses and attempts by reason."""
    p = params or RandomLayoutParams()
    n = int(n)
    if not 1 <= n <= MAX_NEIGHBOURS:
        raise ValueError(f"random layouts have 1..{MAX_NEIGHBOURS} neighbours, got n={n}")
    diag = None if stats is None else stats.setdefault("rejects", {})
    for attempt in range(1, p.max_attempts + 1):
        layout = _try_layout(n, rng, p, diag)
        if layout is not None:
            if stats is not None:
                stats["attempts"] = stats.get("attempts", 0) + attempt
                stats["accepted"] = stats.get("accepted", 0) + 1
            return layout
    raise RuntimeError(f"no valid R-{n} layout in {p.max_attempts} attempts; relax RandomLayoutParams")


def check_layout(layout: Layout, params=None) -> list[str]:
    """Constraint violations of a random layout (empty list = valid): gaps to the target, clearance
    between pieces and the region of ``params``, a :class:`RandomLayoutParams` (the default) or a
    :class:`~dexsingrasp_ms.clutter.loose_layout.LooseLayoutParams`."""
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
