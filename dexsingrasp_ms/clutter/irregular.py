"""Irregular clutter: a 24 x 24 x 8 cm block cut by three random curves into seven pieces.

Pure geometry (numpy, trimesh, coacd; no simulator). The paper's irregular clutter: "dividing a
24x24x8 cm cuboid using three random curves, ensuring three intersections to form seven distinct
pieces", the target in the centre.

**Curves.** Each curve is a line bent by a cubic offset, ``x(t) = d n + t u + b(t / T) n`` with
``b(s) = c1 (1 - s^2) + c2 s (1 - s^2)`` (``u`` the line direction, ``n`` its normal, ``T`` half
the square's diagonal). The three lines' normals are about 120 degrees apart and their offsets
make a triangle of inradius ``line_offset`` around the centre, so the curves cross pairwise near
the middle. A curve set is kept only if every curve crosses the square once (one entry, one exit),
each pair crosses exactly once inside the square at an angle of at least ``min_crossing_angle``,
the three crossings are distinct (``min_crossing_separation`` apart), the six boundary endpoints
are apart from each other and from the corners, and the arrangement has exactly seven faces, one
of them (the central triangle, bounded by the three curves only) containing the square's centre.
Three pseudo-lines crossing pairwise once always make such a central triangle: it is the target,
and the six other faces enclose it. Faces that are too thin (``min_inradius``) or a target
outside ``target_area`` are rejected too; rejected sets are resampled from the same generator,
so an instance is a function of its seed and parameters.

**Pieces.** Each face is shrunk by ``kerf / 2`` (mitred inward offset), so neighbours start
``kerf`` apart: tightly packed, not touching. The 2D polygon is extruded to ``height`` into a
closed prism mesh (the visual mesh) whose local frame is the footprint's area centroid at
mid-height; the collision shape is the CoACD convex decomposition of that mesh
(:class:`CoacdParams`, defaults recorded in each instance's ``meta.json``). CoACD hulls can
bulge out of a piece where its side is concave; the generator measures how far (``hull_excess``)
and checks that neighbouring pieces' hulls keep at least ``min_hull_clearance`` apart,
re-running CoACD on the offending pieces with a halved threshold (at most ``coacd_retries``
times) otherwise.

**Cache.** :func:`load_instance` stores an instance under ``cache_dir/<seed>-<key>/`` where
``key`` hashes the generator version, the seed and every parameter: ``meta.json`` (polygons,
centroids, volumes, hull counts, parameters), ``piece_<k>.obj`` (visual mesh, local frame) and
``piece_<k>_hulls.obj`` (the convex hulls, one ``o`` group each). A second call with the same
seed and parameters reads these files and does not run CoACD. Files are written with fixed
formatting, so the same seed and parameters give byte-identical files. The cache root is the
``cache_dir`` argument, else ``$DEXSINGRASP_CACHE/irregular``, else
``$XDG_CACHE_HOME/dexsingrasp_ms/irregular`` (``~/.cache/dexsingrasp_ms/irregular``).

**Splits.** ``train`` instance ``i`` (``0 <= i < 200`` by default) is seed ``i``; ``test``
instance ``i`` (``0 <= i < 50``) is seed ``TEST_SEED_OFFSET + i``: disjoint seed ranges, so the
test instances are held out whatever the split sizes.

Pieces are ordered target first, then the six neighbours by the angle of their centroid about the
target's centroid (counter-clockwise from +x). Lengths in metres; 2D coordinates in the block
frame, origin at the block's centre.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
import time
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np
import trimesh

from .geometry import (
    clean_polygon,
    convex_hull_2d,
    inradius,
    offset_polygon,
    points_in_polygon,
    polygon_area,
    polygon_centroid,
    polygon_is_simple,
    polygon_segments,
    segment_intersections,
    segments_min_distance,
    signed_distance,
    triangulate_polygon,
)

GENERATOR_VERSION = 1
NUM_PIECES = 7
NUM_NEIGHBOURS = NUM_PIECES - 1
DEFAULT_NUM_TRAIN = 200
DEFAULT_NUM_TEST = 50
TEST_SEED_OFFSET = 1_000_000
CACHE_ENV_VAR = "DEXSINGRASP_CACHE"


# ----------------------------------------------------------------------------------- parameters
@dataclass(frozen=True)
class CoacdParams:
    """Arguments of ``coacd.run_coacd`` (CoACD's names). ``threshold`` is CoACD's concavity bound
    (relative to the piece's normalised size); ``preprocess_mode="off"`` because every piece is
    already a closed manifold (the remeshing pre-process would move its surface)."""

    threshold: float = 0.04
    max_convex_hull: int = 16
    preprocess_mode: str = "off"
    preprocess_resolution: int = 30
    resolution: int = 2000
    mcts_nodes: int = 20
    mcts_iterations: int = 100
    mcts_max_depth: int = 3
    pca: bool = False
    merge: bool = True
    decimate: bool = False
    max_ch_vertex: int = 128
    seed: int = 0


@dataclass(frozen=True)
class IrregularParams:
    """Everything an instance depends on besides its seed (all lengths in metres)."""

    size: float = 0.24
    """Edge of the square block footprint."""
    height: float = 0.08
    """Block (and piece) height."""
    kerf: float = 0.003
    """Gap between neighbouring pieces: every piece is shrunk by ``kerf / 2`` on every side."""
    line_offset: tuple[float, float] = (0.032, 0.044)
    """Range of the distance from the centre to each unbent line (about the target's inradius)."""
    centre_jitter: float = 0.008
    """Range of a random shift of the three lines' triangle away from the centre."""
    angle_jitter_deg: float = 15.0
    """Random deviation of each line's normal from exact 120-degree spacing."""
    bend: float = 0.025
    """Largest coefficient of the cubic bend (``|c1|, |c2| <= bend``)."""
    sample_step: float = 0.004
    """Spacing of the points along each curve (the polygons' resolution)."""
    min_crossing_angle_deg: float = 35.0
    min_boundary_angle_deg: float = 35.0
    min_crossing_separation: float = 0.04
    min_endpoint_gap: float = 0.03
    """Smallest distance along the boundary between two curve endpoints."""
    min_corner_gap: float = 0.025
    """Smallest distance along the boundary from a curve endpoint to a corner."""
    target_area: tuple[float, float] = (0.0035, 0.0090)
    target_min_inradius: float = 0.025
    min_inradius: float = 0.016
    """Smallest inscribed-circle radius of a neighbour piece."""
    min_area: float = 0.0012
    """Smallest face area of a neighbour piece (before the kerf)."""
    max_tries: int = 2000
    min_hull_clearance: float = 0.0008
    """Smallest gap between the convex hulls of two different pieces."""
    coacd_retries: int = 3
    coacd: CoacdParams = field(default_factory=CoacdParams)

    def to_dict(self) -> dict:
        d = asdict(self)
        d["line_offset"] = list(self.line_offset)
        d["target_area"] = list(self.target_area)
        return d

    @classmethod
    def from_dict(cls, d: dict | None) -> IrregularParams:
        """Build from a (possibly partial) dict; ``coacd`` may be a partial dict too."""
        if not d:
            return cls()
        d = dict(d)
        known = {f.name for f in fields(cls)}
        unknown = set(d) - known
        if unknown:
            raise ValueError(f"unknown irregular clutter parameters {sorted(unknown)}; known: {sorted(known)}")
        coacd = d.pop("coacd", None)
        if isinstance(coacd, dict):
            ck = {f.name for f in fields(CoacdParams)}
            if set(coacd) - ck:
                raise ValueError(f"unknown CoACD parameters {sorted(set(coacd) - ck)}; known: {sorted(ck)}")
            coacd = CoacdParams(**coacd)
        for k in ("line_offset", "target_area"):
            if k in d:
                d[k] = tuple(float(v) for v in d[k])
        out = cls(**d)
        return replace(out, coacd=coacd) if coacd is not None else out


# ---------------------------------------------------------------------------------- results
@dataclass
class IrregularPiece:
    index: int
    is_target: bool
    polygon: np.ndarray
    """(V, 2) CCW footprint after the kerf, block frame."""
    centroid: np.ndarray
    """(2,) area centroid of ``polygon`` (the piece's local origin), block frame."""
    mesh: trimesh.Trimesh
    """Visual mesh in the local frame (centroid at z = 0, from -height/2 to +height/2)."""
    hulls: list[tuple[np.ndarray, np.ndarray]]
    """CoACD convex hulls (vertices (n, 3), faces (m, 3)) in the local frame."""
    hull_excess: float = 0.0
    """Largest distance outside the footprint of a point of a hull's outline (where hull edges
    bridge a concave stretch of the piece)."""
    visual_path: str | None = None
    hulls_path: str | None = None

    @property
    def volume(self) -> float:
        return float(self.mesh.volume)


@dataclass
class IrregularClutter:
    seed: int
    params: IrregularParams
    key: str
    pieces: list[IrregularPiece]
    """Target first, then the six neighbours (see the module doc for the order)."""
    curves: list[np.ndarray]
    """The three cut curves clipped to the square, (n, 2) each."""
    crossings: np.ndarray
    """(3, 2) pairwise crossings of the curves (pairs 01, 02, 12)."""
    faces: list[np.ndarray]
    """The seven faces before the kerf, in the pieces' order."""
    directory: str | None = None
    from_cache: bool = False
    generation_seconds: float = 0.0
    coacd_seconds: float = 0.0

    @property
    def target(self) -> IrregularPiece:
        return self.pieces[0]

    @property
    def neighbours(self) -> list[IrregularPiece]:
        return self.pieces[1:]


class LayoutRejected(Exception):
    """A curve set that does not make the seven-piece arrangement (resampled by the generator)."""


# ------------------------------------------------------------------------------------ meshes
def prism_mesh(poly: np.ndarray, height: float) -> trimesh.Trimesh:
    """Closed prism over a simple CCW polygon, from z = -height/2 to +height/2."""
    n = len(poly)
    tri = triangulate_polygon(poly)
    v = np.concatenate([np.c_[poly, np.full(n, -height / 2)], np.c_[poly, np.full(n, height / 2)]])
    i = np.arange(n)
    j = (i + 1) % n
    sides = np.concatenate([np.stack([i, j, j + n], 1), np.stack([i, j + n, i + n], 1)])
    faces = np.concatenate([tri[:, ::-1], tri + n, sides])
    return trimesh.Trimesh(v, faces, process=False)


# ------------------------------------------------------------------------------------ layout
@dataclass
class Layout2D:
    curves: list[np.ndarray]
    crossings: np.ndarray
    faces: list[np.ndarray]
    """The seven faces (CCW), target first then neighbours by angle."""
    polygons: list[np.ndarray]
    """The faces after the kerf."""
    attempts: int


def _curve_points(rng: np.random.Generator, p: IrregularParams, normal_angle: float, offset: float) -> np.ndarray:
    n = np.array([np.cos(normal_angle), np.sin(normal_angle)])
    u = np.array([-n[1], n[0]])
    half_diag = p.size / np.sqrt(2.0)
    c1, c2 = rng.uniform(-p.bend, p.bend, size=2)
    span = 1.2 * half_diag
    t = np.linspace(-span, span, int(np.ceil(2 * span / p.sample_step)) + 1)
    s = t / half_diag
    b = c1 * (1 - s**2) + c2 * s * (1 - s**2)
    return offset * n + t[:, None] * u + b[:, None] * n


def _boundary_coord(q: np.ndarray, a: float) -> float:
    """Counter-clockwise perimeter coordinate of a boundary point, 0 at the corner (-a, -a)."""
    x, y = q
    if abs(y + a) < 1e-9:
        return x + a
    if abs(x - a) < 1e-9:
        return 2 * a + (y + a)
    if abs(y - a) < 1e-9:
        return 4 * a + (a - x)
    return 6 * a + (a - y)


def _clip_to_square(pts: np.ndarray, a: float, p: IrregularParams) -> np.ndarray:
    inside = np.abs(pts).max(1) < a
    if inside[0] or inside[-1] or not inside.any():
        raise LayoutRejected("curve does not cross the square")
    runs = np.flatnonzero(np.diff(inside.astype(np.int8)))
    if len(runs) != 2:
        raise LayoutRejected("curve enters the square more than once")
    i0, i1 = runs[0] + 1, runs[1]  # first and last inside sample

    def exit_point(q_in, q_out):
        d = q_out - q_in
        ts = []
        for axis in (0, 1):
            for side in (-a, a):
                if abs(d[axis]) > 1e-15:
                    tt = (side - q_in[axis]) / d[axis]
                    if 0 <= tt <= 1:
                        other = q_in[1 - axis] + tt * d[1 - axis]
                        if abs(other) <= a + 1e-12:
                            ts.append(tt)
        tt = min(ts)
        q = q_in + tt * d
        return np.clip(q, -a, a), d / np.linalg.norm(d)

    entry, d_in = exit_point(pts[i0], pts[i0 - 1])
    exit_, d_out = exit_point(pts[i1], pts[i1 + 1])
    # snap to the exact boundary line
    for q in (entry, exit_):
        k = int(np.argmax(np.abs(q)))
        q[k] = np.sign(q[k]) * a
    for q, d in ((entry, d_in), (exit_, d_out)):
        k = int(np.argmax(np.abs(q)))
        normal = np.zeros(2)
        normal[k] = np.sign(q[k])
        angle = np.degrees(np.arcsin(min(1.0, abs(float(d @ normal)))))
        if angle < p.min_boundary_angle_deg:
            raise LayoutRejected("curve meets the boundary at a shallow angle")
    inner = pts[i0 : i1 + 1]
    keep = (np.linalg.norm(inner - entry, axis=1) > 0.3 * p.sample_step) & (
        np.linalg.norm(inner - exit_, axis=1) > 0.3 * p.sample_step
    )
    return np.concatenate([entry[None], inner[keep], exit_[None]])


def _face_walk(nodes: list[np.ndarray], edges: list[tuple[int, int, np.ndarray, bool]]):
    """Faces of a planar graph whose edges are polylines. edges: (u, v, points u..v, is_boundary).

    Returns a list of (polygon (V, 2), [edge ids], signed area) for every face."""
    out: dict[int, list[tuple[float, int, bool]]] = {i: [] for i in range(len(nodes))}
    for e, (u, v, pts, _) in enumerate(edges):
        d0 = pts[1] - pts[0]
        d1 = pts[-2] - pts[-1]
        out[u].append((float(np.arctan2(d0[1], d0[0])), e, True))
        out[v].append((float(np.arctan2(d1[1], d1[0])), e, False))
    for k in out:
        out[k].sort()
    seen = set()
    faces = []
    for e0 in range(len(edges)):
        for fwd0 in (True, False):
            if (e0, fwd0) in seen:
                continue
            cycle = []
            e, fwd = e0, fwd0
            while (e, fwd) not in seen:
                seen.add((e, fwd))
                cycle.append((e, fwd))
                u, v, _, _ = edges[e]
                end = v if fwd else u
                # the twin leaves `end` along this edge backwards; take the next one clockwise
                lst = out[end]
                pos = next(i for i, (_, ee, ff) in enumerate(lst) if ee == e and ff == (not fwd))
                _, e, fwd = lst[pos - 1]
            pts = []
            for e, fwd in cycle:
                q = edges[e][2] if fwd else edges[e][2][::-1]
                pts.append(q[:-1])
            poly = np.concatenate(pts)
            faces.append((poly, [e for e, _ in cycle], polygon_area(poly)))
    return faces


def _try_layout(rng: np.random.Generator, p: IrregularParams) -> Layout2D:
    """One draw of the seven-piece arrangement, in six stages; any stage may reject the draw
    (:class:`LayoutRejected`), and the caller draws again from the same generator."""
    a = p.size / 2
    curves = _draw_curves(rng, p, a)
    _check_endpoints(curves, p, a)
    inserts, crossings = _crossings(curves, p)
    nodes, edges = _arrangement_graph(curves, inserts, crossings, p, a)
    faces_sorted = _pick_faces(_face_walk(nodes, edges), edges, p)
    polys = _kerf_polygons(faces_sorted, p)
    return Layout2D(curves=curves, crossings=crossings, faces=faces_sorted, polygons=polys, attempts=0)


def _draw_curves(rng: np.random.Generator, p: IrregularParams, a: float) -> list[np.ndarray]:
    """Stage 1: three wavy cuts around the centre, roughly 120 degrees apart, clipped to the square
    of half-size ``a``. The three half-planes ``n.x <= off`` of their base lines make a triangle
    around the (jittered) centre."""
    base = rng.uniform(0, 2 * np.pi)
    jitter = np.radians(p.angle_jitter_deg)
    shift = rng.uniform(-p.centre_jitter, p.centre_jitter, size=2)
    curves = []
    for k in range(3):
        ang = base + k * 2 * np.pi / 3 + rng.uniform(-jitter, jitter)
        n = np.array([np.cos(ang), np.sin(ang)])
        off = rng.uniform(*p.line_offset) + float(n @ shift)
        curves.append(_clip_to_square(_curve_points(rng, p, ang, off), a, p))
    return curves


def _check_endpoints(curves: list[np.ndarray], p: IrregularParams, a: float) -> None:
    """Stage 2: the cuts' six ends are spread along the boundary and away from the corners."""
    ends = [c[0] for c in curves] + [c[-1] for c in curves]
    coords = np.array([_boundary_coord(q, a) for q in ends])
    per = 8 * a
    allc = np.sort(coords)
    gaps = np.diff(np.concatenate([allc, allc[:1] + per]))
    if gaps.min() < p.min_endpoint_gap:
        raise LayoutRejected("curve endpoints too close on the boundary")
    corner_d = np.abs(((coords[:, None] - np.arange(4)[None] * 2 * a) + per / 2) % per - per / 2)
    if corner_d.min() < p.min_corner_gap:
        raise LayoutRejected("curve endpoint too close to a corner")


def _crossings(curves: list[np.ndarray], p: IrregularParams):
    """Stage 3: each pair of cuts crosses exactly once, steeply enough, the three crossings apart.
    Returns, per curve, the (segment, fraction, node) of its crossings, and the crossings (3, 2)
    (node ids 0..2)."""
    inserts: dict[int, list[tuple[int, float, int]]] = {0: [], 1: [], 2: []}
    crossings = []
    for i, j in ((0, 1), (0, 2), (1, 2)):
        ci, cj = curves[i], curves[j]
        si, sj, s, t = segment_intersections(ci[:-1], ci[1:], cj[:-1], cj[1:])
        if len(si) != 1:
            raise LayoutRejected(f"curves {i} and {j} cross {len(si)} times")
        q = ci[si[0]] + s[0] * (ci[si[0] + 1] - ci[si[0]])
        di = ci[si[0] + 1] - ci[si[0]]
        dj = cj[sj[0] + 1] - cj[sj[0]]
        cosang = abs(float(di @ dj)) / (np.linalg.norm(di) * np.linalg.norm(dj))
        if np.degrees(np.arccos(min(1.0, cosang))) < p.min_crossing_angle_deg:
            raise LayoutRejected("curves cross at a shallow angle")
        node = len(crossings)
        crossings.append(q)
        inserts[i].append((int(si[0]), float(s[0]), node))
        inserts[j].append((int(sj[0]), float(t[0]), node))
    crossings = np.asarray(crossings)
    sep = [np.linalg.norm(crossings[i] - crossings[j]) for i, j in ((0, 1), (0, 2), (1, 2))]
    if min(sep) < p.min_crossing_separation:
        raise LayoutRejected("crossings too close together")
    return inserts, crossings


def _arrangement_graph(curves, inserts, crossings: np.ndarray, p: IrregularParams, a: float):
    """Stage 4: the planar graph of the cuts and the square's boundary. Nodes: the crossings
    (0..2), then the cuts' ends and the four corners; edges (u, v, polyline, is_boundary): the cuts
    split at their crossings, then the boundary between consecutive boundary nodes."""
    bnodes = []  # (coord, node id)
    nodes = list(crossings)
    end_node = {}
    for k, c in enumerate(curves):
        for which, q in (("start", c[0]), ("end", c[-1])):
            end_node[(k, which)] = len(nodes)
            bnodes.append((_boundary_coord(q, a), len(nodes)))
            nodes.append(q)
    for ci, corner in enumerate([(-a, -a), (a, -a), (a, a), (-a, a)]):
        bnodes.append((ci * 2 * a, len(nodes)))
        nodes.append(np.array(corner, dtype=np.float64))
    edges: list[tuple[int, int, np.ndarray, bool]] = []
    for k, c in enumerate(curves):
        ins = sorted(inserts[k])
        pts = [c[0]]
        node_at = [(0, end_node[(k, "start")])]
        seg_prev = 0
        for seg, _s, node in ins:
            pts.extend(c[seg_prev + 1 : seg + 1])
            q = nodes[node]
            if np.linalg.norm(pts[-1] - q) < 0.3 * p.sample_step and len(pts) > 1:
                pts.pop()
            pts.append(q)
            node_at.append((len(pts) - 1, node))
            seg_prev = seg
            # drop the next sample when it is almost on the crossing
            if seg + 1 < len(c) - 1 and np.linalg.norm(c[seg + 1] - q) < 0.3 * p.sample_step:
                seg_prev = seg + 1
        pts.extend(c[seg_prev + 1 :])
        node_at.append((len(pts) - 1, end_node[(k, "end")]))
        pts = np.asarray(pts)
        for (i0, n0), (i1, n1) in zip(node_at[:-1], node_at[1:], strict=True):
            edges.append((n0, n1, pts[i0 : i1 + 1], False))
    bnodes.sort()
    for (_, n0), (_, n1) in zip(bnodes, bnodes[1:] + bnodes[:1], strict=True):
        edges.append((n0, n1, np.stack([nodes[n0], nodes[n1]]), True))
    return nodes, edges


def _pick_faces(faces, edges, p: IrregularParams) -> list[np.ndarray]:
    """Stage 5: exactly seven bounded faces, one of them touching no boundary edge and holding the
    centre (the target, within the area and thickness ranges); neighbours big and thick enough.
    Returns the target, then the neighbours by angle around the target's centroid."""
    bounded = [f for f in faces if f[2] > 0]
    if len(bounded) != NUM_PIECES or len(faces) != NUM_PIECES + 1:
        raise LayoutRejected(f"arrangement has {len(bounded)} bounded faces")
    interior = [f for f in bounded if not any(edges[e][3] for e in f[1])]
    if len(interior) != 1:
        raise LayoutRejected("no single central face")
    target = clean_polygon(interior[0][0])
    if not points_in_polygon(np.zeros((1, 2)), target)[0]:
        raise LayoutRejected("the centre is not inside the central face")
    area = polygon_area(target)
    if not p.target_area[0] <= area <= p.target_area[1]:
        raise LayoutRejected(f"target area {area * 1e4:.1f} cm^2 outside the range")
    if inradius(target) < p.target_min_inradius:
        raise LayoutRejected("target too thin")
    others = [clean_polygon(f[0]) for f in bounded if f is not interior[0]]
    for poly in others:
        if polygon_area(poly) < p.min_area:
            raise LayoutRejected("a neighbour piece is too small")
    for poly in others:
        if inradius(poly, step=0.002) < p.min_inradius:
            raise LayoutRejected("a neighbour piece is too thin")
    tc = polygon_centroid(target)
    ang = [np.arctan2(*(polygon_centroid(q) - tc)[::-1]) % (2 * np.pi) for q in others]
    return [target] + [others[i] for i in np.argsort(ang, kind="stable")]


def _kerf_polygons(faces_sorted: list[np.ndarray], p: IrregularParams) -> list[np.ndarray]:
    """Stage 6: every face shrunk by half the saw kerf, still simple, all pairs a kerf apart."""
    polys = []
    for f in faces_sorted:
        q = clean_polygon(offset_polygon(f, p.kerf / 2))
        if polygon_area(q) <= 0 or not polygon_is_simple(q):
            raise LayoutRejected("kerf offset broke a piece")
        polys.append(q)
    for i in range(NUM_PIECES):
        for j in range(i + 1, NUM_PIECES):
            d = segments_min_distance(*polygon_segments(polys[i]), *polygon_segments(polys[j]))
            if d < 0.999 * p.kerf:
                raise LayoutRejected("pieces closer than the kerf")
    return polys


def _rng(seed: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence([int(seed), GENERATOR_VERSION, 0x1AE6]))


def _layouts(seed: int, p: IrregularParams):
    """The valid layouts drawn from the seed's generator, in order (at most ``max_tries`` draws)."""
    rng = _rng(seed)
    attempt = 0
    while attempt < p.max_tries:
        attempt += 1
        try:
            out = _try_layout(rng, p)
        except LayoutRejected:
            continue
        out.attempts = attempt
        yield out
    raise RuntimeError(f"no valid irregular layout for seed {seed} in {p.max_tries} tries")


def generate_layout(seed: int, params: IrregularParams | None = None) -> Layout2D:
    """The first valid 2D arrangement of a seed (no meshes, no CoACD): deterministic per seed.

    :func:`build_instance` uses this one unless its convex decomposition fails the clearance check
    (then it moves on to the seed's next valid layout)."""
    return next(_layouts(seed, params or IrregularParams()))


# ------------------------------------------------------------------------------------ CoACD
def run_coacd(mesh: trimesh.Trimesh, params: CoacdParams) -> list[tuple[np.ndarray, np.ndarray]]:
    """CoACD convex decomposition of ``mesh`` -> [(vertices, faces)], in CoACD's output order."""
    import coacd

    coacd.set_log_level("error")
    cm = coacd.Mesh(np.asarray(mesh.vertices, dtype=np.float64), np.asarray(mesh.faces, dtype=np.int32))
    parts = coacd.run_coacd(cm, **asdict(params))
    return [(np.asarray(v, dtype=np.float64), np.asarray(f, dtype=np.int64)) for v, f in parts]


def hull_footprints(hulls) -> list[np.ndarray]:
    """2D convex outlines (CCW) of hulls' vertices."""
    return [convex_hull_2d(v[:, :2]) for v, _ in hulls]


def _hull_excess(hulls, poly_local: np.ndarray, step: float = 0.0005) -> float:
    """Largest distance from the footprint ``poly_local`` of a point on a hull's outline (the
    hulls' vertices lie on the piece; their edges bridge its concave stretches)."""
    worst = 0.0
    for fp in hull_footprints(hulls):
        a, b = polygon_segments(fp)
        n = np.maximum(1, np.ceil(np.linalg.norm(b - a, axis=1) / step)).astype(int)
        pts = np.concatenate(
            [a[i] + np.linspace(0, 1, n[i], endpoint=False)[:, None] * (b[i] - a[i]) for i in range(len(a))]
        )
        worst = max(worst, float(signed_distance(pts, poly_local).max()))
    return worst


def _hull_clearances(pieces: list[IrregularPiece]) -> dict[tuple[int, int], float]:
    """Smallest footprint distance between the hulls of every pair of pieces (block frame); hulls
    whose bounding boxes are over 1 cm apart count with that (lower-bound) box distance."""
    outlines = [[fp + pc.centroid for fp in hull_footprints(pc.hulls)] for pc in pieces]
    out = {}
    for i in range(len(pieces)):
        for j in range(i + 1, len(pieces)):
            best = np.inf
            for a in outlines[i]:
                for b in outlines[j]:
                    box_gap = np.linalg.norm(np.maximum(0.0, np.maximum(a.min(0) - b.max(0), b.min(0) - a.max(0))))
                    if box_gap > 0.01:
                        best = min(best, float(box_gap))
                        continue
                    d = segments_min_distance(*polygon_segments(a), *polygon_segments(b))
                    if d == 0.0 or points_in_polygon(a[:1], b)[0] or points_in_polygon(b[:1], a)[0]:
                        d = 0.0
                    best = min(best, d)
            out[(i, j)] = float(best)
    return out


# ------------------------------------------------------------------------------------ building
def _decompose(lay: Layout2D, p: IrregularParams) -> tuple[list[IrregularPiece], float] | None:
    """Meshes and CoACD hulls of a layout's pieces; None when neighbouring hulls overlap even after
    ``coacd_retries`` refinements."""
    pieces = []
    coacd_s = 0.0
    for k, poly in enumerate(lay.polygons):
        c = polygon_centroid(poly)
        local = poly - c
        mesh = prism_mesh(local, p.height)
        t1 = time.perf_counter()
        hulls = run_coacd(mesh, p.coacd)
        coacd_s += time.perf_counter() - t1
        pc = IrregularPiece(index=k, is_target=k == 0, polygon=poly, centroid=c, mesh=mesh, hulls=hulls)
        pc.hull_excess = _hull_excess(hulls, local)
        pieces.append(pc)
    # neighbouring hulls must not start interpenetrating: refine the pieces whose hulls bulge
    cp = p.coacd
    for retry in range(p.coacd_retries + 1):
        clear = _hull_clearances(pieces)
        bad = sorted({k for pair, d in clear.items() if d < p.min_hull_clearance for k in pair})
        if not bad:
            return pieces, coacd_s
        if retry == p.coacd_retries:
            return None
        cp = replace(cp, threshold=cp.threshold / 2)
        worst = [k for k in bad if pieces[k].hull_excess > 0.25 * p.min_hull_clearance] or bad
        for k in worst:
            t1 = time.perf_counter()
            pieces[k].hulls = run_coacd(pieces[k].mesh, cp)
            coacd_s += time.perf_counter() - t1
            pieces[k].hull_excess = _hull_excess(pieces[k].hulls, pieces[k].polygon - pieces[k].centroid)
    return None


def build_instance(seed: int, params: IrregularParams | None = None) -> IrregularClutter:
    """Generate an instance in memory (layout, meshes, CoACD hulls); no cache involved."""
    p = params or IrregularParams()
    t0 = time.perf_counter()
    coacd_s = 0.0
    for lay in _layouts(seed, p):
        res = _decompose(lay, p)
        if res is not None:
            break
    pieces, coacd_s = res
    return IrregularClutter(
        seed=int(seed),
        params=p,
        key=instance_key(seed, p),
        pieces=pieces,
        curves=lay.curves,
        crossings=lay.crossings,
        faces=lay.faces,
        generation_seconds=time.perf_counter() - t0,
        coacd_seconds=coacd_s,
    )


# ------------------------------------------------------------------------------------ cache
def default_cache_dir() -> str:
    """``$DEXSINGRASP_CACHE/irregular``, else ``$XDG_CACHE_HOME/dexsingrasp_ms/irregular``
    (``~/.cache/dexsingrasp_ms/irregular``)."""
    root = os.environ.get(CACHE_ENV_VAR)
    if root:
        return os.path.join(os.path.expanduser(root), "irregular")
    xdg = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(xdg, "dexsingrasp_ms", "irregular")


def instance_key(seed: int, params: IrregularParams) -> str:
    blob = json.dumps(
        {"version": GENERATOR_VERSION, "seed": int(seed), "params": params.to_dict()}, sort_keys=True
    ).encode()
    return hashlib.sha256(blob).hexdigest()[:20]


def instance_dir(seed: int, params: IrregularParams | None = None, cache_dir: str | os.PathLike | None = None) -> str:
    p = params or IrregularParams()
    root = os.fspath(cache_dir) if cache_dir is not None else default_cache_dir()
    return os.path.join(root, f"{int(seed):07d}-{instance_key(seed, p)}")


def _fmt(x: float) -> str:
    s = f"{x:.9f}".rstrip("0").rstrip(".")
    return "0" if s in ("-0", "") else s


def _obj_text(groups: list[tuple[str, np.ndarray, np.ndarray]]) -> str:
    lines = ["# dexsingrasp_ms irregular clutter"]
    base = 1
    for name, v, f in groups:
        lines.append(f"o {name}")
        lines.extend("v " + " ".join(_fmt(c) for c in row) for row in v)
        lines.extend("f " + " ".join(str(int(i) + base) for i in row) for row in f)
        base += len(v)
    return "\n".join(lines) + "\n"


def read_obj_groups(path: str) -> list[tuple[np.ndarray, np.ndarray]]:
    """Read an OBJ written by this module: [(vertices, faces)] per ``o`` group (0-based faces)."""
    groups: list[tuple[list, list]] = []
    verts: list[list[float]] = []
    offset = 0
    with open(path) as fh:
        for line in fh:
            if line.startswith("o "):
                if groups:
                    offset += len(groups[-1][0])
                groups.append(([], []))
            elif line.startswith("v "):
                row = [float(t) for t in line.split()[1:4]]
                verts.append(row)
                groups[-1][0].append(row)
            elif line.startswith("f "):
                groups[-1][1].append([int(t.split("/")[0]) - 1 - offset for t in line.split()[1:4]])
    return [(np.asarray(v, dtype=np.float64), np.asarray(f, dtype=np.int64)) for v, f in groups]


def _meta(inst: IrregularClutter) -> dict:
    return {
        "generator_version": GENERATOR_VERSION,
        "seed": inst.seed,
        "key": inst.key,
        "params": inst.params.to_dict(),
        "curves": [np.round(c, 9).tolist() for c in inst.curves],
        "crossings": np.round(inst.crossings, 9).tolist(),
        "faces": [np.round(f, 9).tolist() for f in inst.faces],
        "pieces": [
            {
                "index": pc.index,
                "is_target": pc.is_target,
                "centroid": np.round(pc.centroid, 9).tolist(),
                "polygon": np.round(pc.polygon, 9).tolist(),
                "area": round(polygon_area(pc.polygon), 12),
                "volume": round(pc.volume, 12),
                "num_hulls": len(pc.hulls),
                "hull_excess": round(pc.hull_excess, 9),
                "visual": f"piece_{pc.index}.obj",
                "hulls": f"piece_{pc.index}_hulls.obj",
            }
            for pc in inst.pieces
        ],
    }


def save_instance(inst: IrregularClutter, directory: str) -> str:
    """Write an instance to ``directory`` (atomically: a temporary folder renamed into place)."""
    directory = os.fspath(directory)
    parent = os.path.dirname(os.path.abspath(directory))
    os.makedirs(parent, exist_ok=True)
    tmp = tempfile.mkdtemp(prefix=".tmp-", dir=parent)
    try:
        for pc in inst.pieces:
            v, f = np.asarray(pc.mesh.vertices), np.asarray(pc.mesh.faces)
            Path(tmp, f"piece_{pc.index}.obj").write_text(_obj_text([("piece", v, f)]))
            groups = [(f"hull_{j}", hv, hf) for j, (hv, hf) in enumerate(pc.hulls)]
            Path(tmp, f"piece_{pc.index}_hulls.obj").write_text(_obj_text(groups))
        Path(tmp, "meta.json").write_text(json.dumps(_meta(inst), indent=1, sort_keys=True) + "\n")
        try:
            os.rename(tmp, directory)
        except OSError:
            if not os.path.isfile(os.path.join(directory, "meta.json")):
                raise  # someone else wrote it concurrently otherwise
            shutil.rmtree(tmp, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    _attach_paths(inst, directory)
    return directory


def _attach_paths(inst: IrregularClutter, directory: str) -> None:
    inst.directory = directory
    for pc in inst.pieces:
        pc.visual_path = os.path.join(directory, f"piece_{pc.index}.obj")
        pc.hulls_path = os.path.join(directory, f"piece_{pc.index}_hulls.obj")


def read_instance(directory: str) -> IrregularClutter:
    """Load an instance written by :func:`save_instance`."""
    meta = json.loads(Path(directory, "meta.json").read_text())
    params = IrregularParams.from_dict(meta["params"])
    pieces = []
    for m in meta["pieces"]:
        ((v, f),) = read_obj_groups(os.path.join(directory, m["visual"]))
        hulls = read_obj_groups(os.path.join(directory, m["hulls"]))
        pieces.append(
            IrregularPiece(
                index=m["index"],
                is_target=m["is_target"],
                polygon=np.asarray(m["polygon"]),
                centroid=np.asarray(m["centroid"]),
                mesh=trimesh.Trimesh(v, f, process=False),
                hulls=hulls,
                hull_excess=m["hull_excess"],
            )
        )
    inst = IrregularClutter(
        seed=meta["seed"],
        params=params,
        key=meta["key"],
        pieces=pieces,
        curves=[np.asarray(c) for c in meta["curves"]],
        crossings=np.asarray(meta["crossings"]),
        faces=[np.asarray(f) for f in meta["faces"]],
        from_cache=True,
    )
    _attach_paths(inst, directory)
    return inst


def load_instance(
    seed: int, params: IrregularParams | dict | None = None, cache_dir: str | os.PathLike | None = None
) -> IrregularClutter:
    """The instance for ``seed`` from the cache, generating (and caching) it when missing.

    A generated instance is returned as read back from its files, not as generated: the stored
    form rounds the meshes, and the same seed must give the same scene (and episode) whether its
    instance was generated now or earlier (they differed by ~1e-5 in the state otherwise)."""
    p = params if isinstance(params, IrregularParams) else IrregularParams.from_dict(params)
    d = instance_dir(seed, p, cache_dir)
    if os.path.isfile(os.path.join(d, "meta.json")):
        return read_instance(d)
    made = build_instance(seed, p)
    save_instance(made, d)
    return replace(
        read_instance(d), from_cache=False, generation_seconds=made.generation_seconds, coacd_seconds=made.coacd_seconds
    )


# ------------------------------------------------------------------------------------ splits
def split_seeds(split: str, num_train: int = DEFAULT_NUM_TRAIN, num_test: int = DEFAULT_NUM_TEST) -> list[int]:
    """Seeds of a split: train ``0 .. num_train-1``, test ``TEST_SEED_OFFSET + 0 .. num_test-1``."""
    if split == "train":
        return list(range(num_train))
    if split == "test":
        return [TEST_SEED_OFFSET + i for i in range(num_test)]
    raise ValueError(f"split must be 'train' or 'test', got {split!r}")


def instance_seed(split: str, index: int, num_instances: int | None = None) -> int:
    n = num_instances if num_instances is not None else (DEFAULT_NUM_TRAIN if split == "train" else DEFAULT_NUM_TEST)
    if not 0 <= index < n:
        raise ValueError(f"instance must be in [0, {n}) for split {split!r}, got {index}")
    return split_seeds(split, n, n)[index]


def generate_split(
    split: str,
    num_instances: int | None = None,
    params: IrregularParams | dict | None = None,
    cache_dir: str | os.PathLike | None = None,
    progress: bool = True,
    start: int = 0,
) -> list[str]:
    """Pre-generate (or find cached) instances ``start .. num_instances-1`` of a split; returns their folders."""
    n = num_instances if num_instances is not None else (DEFAULT_NUM_TRAIN if split == "train" else DEFAULT_NUM_TEST)
    seeds = split_seeds(split, n, n)[start:]
    it: Any = seeds
    if progress:
        from tqdm import tqdm

        it = tqdm(seeds, desc=f"irregular {split}", unit="instance")
    out = []
    for s in it:
        out.append(load_instance(s, params, cache_dir).directory)
    return out
