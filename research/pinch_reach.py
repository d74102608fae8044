"""How many clutters a pinch could reach, by the force it takes to tip the pieces in its way.

The scripted controller's strategy on D-n / R-n: tip the pieces against the target's +x and -x faces
outward over their far edge, then pinch the target along x (the palm cannot turn: rotation is
off; ``scripted-random-turn`` turns it a quarter turn and pinches along y). For each of +x and -x
this needs:

* a usable face: at least ``--min-face`` of the target's boundary whose outward normal lies within
  45 degrees of that direction (friction 1.0: the pinch line must lie inside both contacts'
  friction cones);
* every neighbour blocking that face tipped: tipping a piece of mass m about the line through its
  farthest footprint point in that direction, by a horizontal push at its top (height h), takes at
  least ``F = m g d / h`` with ``d`` the horizontal distance from its centroid to that line. This is
  a lower bound: a press also resists with its own moment. A neighbour blocks the face where it
  lies within ``kerf`` + 1 mm of it on the irregular clutter (the pieces touch), and within a
  fingertip's width (2 cm: a narrower gap admits no fingertip) on R-n.

The hand's budget for such a push (docs/notes/teacher_training.md, "Strategies for the heavy pieces"): the
palm's x spring gives ~9 N at the fingers' press (+x), and the thumb's press (-x) buckles at ~7 N.
Pure 2D geometry (no CoACD, no simulator); ``--clutter irregular`` generates each instance
(``generate_layout``, ~0.4 s each), ``--clutter R4|R6|R8`` reads the shipped arrangements of ``--split``:

    python research/pinch_reach.py --instances 200          # the irregular train split (seeds 0..199)
    python research/pinch_reach.py --sweep 9 14 20 30       # the count at other budgets (N, both sides)
    python research/pinch_reach.py --axes 12                # best of 12 pinch axes (a palm free to turn)
    python research/pinch_reach.py --clutter R4 --split test --axes 2 --swap   # four palm orientations
"""

from __future__ import annotations

import argparse

import numpy as np

from dexsingrasp_ms import scene_config as sc
from dexsingrasp_ms.clutter import geometry as geo
from dexsingrasp_ms.clutter import irregular as irr
from dexsingrasp_ms.clutter.arrangements import load_random_arrangements
from dexsingrasp_ms.clutter.layout import footprints, from_array
from dexsingrasp_ms.clutter.specs import CUBE, FINGERTIP_WIDTH

RANDOM_CLUTTERS = {"R4": 4, "R6": 6, "R8": 8}
#: R-n: the index and middle fingertips press ~2.5 cm either side of the pinch line (the thumb between)
CONTACT_HALF_WIDTH = 0.025

GRAVITY = 9.81
FRICTION_CONE = np.radians(45.0)  # atan(friction 1.0)


def boundary_samples(poly: np.ndarray, step: float) -> tuple[np.ndarray, np.ndarray]:
    """Points every ``step`` along a counter-clockwise polygon's boundary and their outward normals."""
    pts, normals = [], []
    for a, b in zip(poly, np.roll(poly, -1, axis=0), strict=True):
        edge = b - a
        length = float(np.linalg.norm(edge))
        if length <= 0:
            continue
        n = max(1, int(round(length / step)))
        pts.append(a + edge * (np.arange(n) / n)[:, None])
        normals.append(np.repeat([[edge[1] / length, -edge[0] / length]], n, axis=0))
    return np.concatenate(pts), np.concatenate(normals)


def tip_force(poly: np.ndarray, sign: int, height: float, density: float) -> float:
    """Least horizontal push (N) at the top that tips the prism ``poly`` x ``height`` over its
    farthest footprint point in direction ``sign`` * x."""
    mass = geo.polygon_area(poly) * height * density
    c = geo.polygon_centroid(poly)
    d = poly[:, 0].max() - c[0] if sign > 0 else c[0] - poly[:, 0].min()
    return float(mass * GRAVITY * d / height)


def x_pinch_needs(
    polygons: list[np.ndarray], height: float, blocking: float, min_face: float = 0.015, step: float = 0.002,
    contact_half_width: float | None = None, densities=None,
) -> dict[int, list[float] | None]:
    """For +x (1) and -x (-1): the tip forces (N) of the neighbours within ``blocking`` of the target's
    face in that direction, or None where the target has less than ``min_face`` of such face.
    ``polygons[0]`` is the target, the rest its neighbours (a layout's ``polygons``). With
    ``contact_half_width``, only the face's points within that distance (in y) of the target's centroid
    count: where the pinch's fingertips press, not the face's ends beside another side's pieces.
    ``densities``: each neighbour's density (kg/m^3); None: 1000 for all, the 1x2 / 1x3 pieces'."""
    if densities is None:
        densities = [sc.PIECE_DENSITY[1]] * (len(polygons) - 1)
    pts, normals = boundary_samples(polygons[0], step)
    if contact_half_width is not None:
        central = np.abs(pts[:, 1] - geo.polygon_centroid(polygons[0])[1]) <= contact_half_width
        pts, normals = pts[central], normals[central]
    owner = np.full(len(pts), -1)
    for k, q in enumerate(polygons[1:]):
        owner[geo.points_polygon_distance(pts, q) <= blocking] = k
    out: dict[int, list[float] | None] = {}
    for sign in (1, -1):
        face = sign * normals[:, 0] >= np.cos(FRICTION_CONE)
        if face.sum() * step < min_face:
            out[sign] = None
            continue
        touching = np.unique(owner[face & (owner >= 0)])
        out[sign] = [tip_force(polygons[1 + k], sign, height, densities[k]) for k in touching]
    return out


def rotated(polygons: list[np.ndarray], angle: float) -> list[np.ndarray]:
    """The polygons turned by ``-angle`` about the origin: a pinch along ``(cos angle, sin angle)``
    becomes a pinch along x."""
    c, s = np.cos(angle), np.sin(angle)
    turn = np.array([[c, -s], [s, c]])  # row vectors times turn = rotation by -angle
    return [q @ turn for q in polygons]


def count_within(candidates: list[list[tuple[float, float]]], plus_x: float, minus_x: float) -> int:
    """How many instances a pinch reaches with pushes of ``plus_x`` / ``minus_x`` N: ``candidates`` has per
    instance one (+x, -x) pair per pinch axis with a usable face on both sides, each the heaviest tip
    force on that side's face (0 where no piece touches it); an instance counts if any pair fits."""
    return sum(any(w[0] <= plus_x and w[1] <= minus_x for w in pairs) for pairs in candidates)


def clutters(name: str, split: str, instances: int | None, first: int):
    """(label, [(polygons, height, blocking distance, contact half width, neighbour densities)]) of the
    clutters to count
    (:func:`x_pinch_needs`' arguments): irregular instances ``first``.. (seeds), or the R-n arrangements
    of ``split`` (all of them, or the first ``instances``)."""
    if name == "irregular":
        p = irr.IrregularParams()
        n = 200 if instances is None else instances
        seeds = range(first, first + n)
        layouts = []
        for seed in seeds:
            polys = irr.generate_layout(seed, p).polygons
            layouts.append((polys, p.height, p.kerf + 0.001, None, [sc.IRREGULAR_DENSITY] * (len(polys) - 1)))
        return f"instances (seeds {first}..{first + n - 1})", layouts
    arr = load_random_arrangements(RANDOM_CLUTTERS[name], split)
    if instances is not None:
        arr = arr[:instances]
    layouts = []
    for a in arr:
        lay = from_array(a)
        densities = [sc.PIECE_DENSITY[t] for t in lay.types[1:]]
        layouts.append((list(footprints(lay)), CUBE, FINGERTIP_WIDTH, CONTACT_HALF_WIDTH, densities))
    return f"{name} {split} arrangements", layouts


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--clutter", default="irregular", choices=("irregular", *RANDOM_CLUTTERS))
    ap.add_argument("--instances", type=int, default=None,
                    help="irregular: layouts of seeds FIRST..FIRST+N-1 (default 200, the train split); R-n: the "
                         "first N arrangements of --split (default: all)")  # fmt: skip
    ap.add_argument("--first-seed", type=int, default=0, help="irregular: 1000000 is the test split")
    ap.add_argument("--split", default="train", choices=("train", "test"), help="R-n arrangements")
    ap.add_argument("--min-face", type=float, default=0.015, help="least usable face length (m)")
    ap.add_argument("--budget", type=float, nargs=2, default=(9.0, 7.0), metavar=("PLUS_X", "MINUS_X"),
                    help="the pushes the hand has at +x (palm spring) and -x (thumb), N")  # fmt: skip
    ap.add_argument("--axes", type=int, default=1,
                    help="pinch axes tried per instance, 180/N degrees apart from x; an instance counts if one of "
                         "them is within the budget (1: along x only, the palm cannot turn)")  # fmt: skip
    ap.add_argument("--swap", action="store_true",
                    help="also try each axis the other way round (the fingers' press on the -x side and the "
                         "thumb's on +x: the palm turned by a further half turn)")  # fmt: skip
    ap.add_argument("--sweep", type=float, nargs="+", default=(), metavar="N",
                    help="also count the instances within these budgets (N, the same on both sides)")  # fmt: skip
    args = ap.parse_args()
    if any(b < 0 for b in (*args.budget, *args.sweep)):
        raise SystemExit(f"budgets must be >= 0 N, got --budget {args.budget} --sweep {args.sweep}")
    if args.axes < 1:
        raise SystemExit(f"--axes must be >= 1, got {args.axes}")
    if args.instances is not None and args.instances < 1:
        raise SystemExit(f"--instances must be >= 1, got {args.instances}")
    label, layouts = clutters(args.clutter, args.split, args.instances, args.first_seed)
    angles = [np.pi * k / args.axes for k in range(args.axes)]
    if args.swap:
        angles += [a + np.pi for a in angles]
    candidates: list[list[tuple[float, float]]] = []
    for polygons, height, blocking, half_width, densities in layouts:
        pairs = []
        for angle in angles:
            needs = x_pinch_needs(rotated(polygons, angle), height, blocking, args.min_face,
                                  contact_half_width=half_width, densities=densities)
            if needs[1] is not None and needs[-1] is not None:
                pairs.append((max(needs[1], default=0.0), max(needs[-1], default=0.0)))
        candidates.append(pairs)
    n = len(layouts)
    # per pinchable instance, its easiest axis (the least push on its heavier side)
    easiest = [min(pairs, key=max) for pairs in candidates if pairs]
    print(f"{label}: {n}")
    axes = "" if len(angles) == 1 else f", on one of {len(angles)} pinch orientations"
    print(f"target faces within 45 deg of both sides (>= {args.min_face * 100:.1f} cm each){axes}: {len(easiest)}")
    for s, name in ((0, "+x"), (1, "-x")):
        if easiest:
            q = np.percentile([w[s] for w in easiest], [0, 25, 50, 75, 100])
            print(f"{name}: heaviest piece's tip force, N (min / 25% / median / 75% / max): "
                  + " / ".join(f"{v:.1f}" for v in q))  # fmt: skip
    within = count_within(candidates, *args.budget)
    print(f"both sides within the budget (+x <= {args.budget[0]:g} N, -x <= {args.budget[1]:g} N): "
          f"{within} of {n} ({100.0 * within / n:.1f}%)")  # fmt: skip
    for b in args.sweep:
        k = count_within(candidates, b, b)
        print(f"both sides within {b:g} N: {k} of {n} ({100.0 * k / n:.1f}%)")


if __name__ == "__main__":
    main()
