"""Seeded generator of the loose random arrangements R-4 and R-6, the tasks' default (the paper's
"objects more loosely placed with slightly increased inter-object distances"; the original
generator was never published).

Construction (per attempt, all randomness from the caller's ``numpy.random.Generator``):

* the target is a 1x1 cube at the origin, yaw 0;
* each neighbour, in turn, gets a piece type drawn from ``type_probs`` (1x1 / 1x2 / 1x3), a yaw
  drawn uniformly in ``[0, pi)`` and a direction from the target drawn uniformly in ``[0, 2 pi)``;
* the piece starts far out along that direction and is translated along its closest-approach
  direction until its footprint gap to the target equals a gap drawn uniformly in
  ``[gap_min, gap_max]``;
* a candidate is rejected when it comes closer than ``clearance`` to a placed object or leaves the
  ``region`` x ``region`` square centred on the target; each neighbour gets ``piece_tries``
  candidates (type, yaw, direction and gap redrawn each time) before the attempt restarts.

Unlike the tight generator (:mod:`.random_layout`), nothing fills the target's sides first, so a
loose layout often leaves a face of the target open or behind a gap a fingertip fits in: what lets
a direct grasp succeed more often on R-n than on the dense grid, as the paper's baselines do.
R-8 is not drawn here: eight pieces each within a fingertip of the target (the singulation-necessary
condition) close its perimeter only when packed side by side, which is what the tight generator
builds; a random fill of the free slots still left about half the perimeter open after five pieces.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from .geometry import polygon_distance_batch
from .layout import Layout, rect_corners
from .random_layout import _set_gap_batch
from .specs import MAX_NEIGHBOURS, TYPE_1X1, TYPE_HALF_SIZES

GENERATOR_VERSION = "dexsingrasp_ms.loose_layout/1"


@dataclass(frozen=True)
class LooseLayoutParams:
    #: footprint gap target -> neighbour, drawn uniformly (m)
    gap_min: float = 0.010
    gap_max: float = 0.050
    #: smallest gap between two neighbours (m)
    clearance: float = 0.005
    region: float = 0.5
    #: probabilities of the neighbour types 1x1, 1x2, 1x3
    type_probs: tuple = (1 / 3, 1 / 3, 1 / 3)
    #: candidates per neighbour before the attempt restarts
    piece_tries: int = 64
    max_attempts: int = 5000

    def __post_init__(self):
        if not 0 < self.gap_min < self.gap_max:
            raise ValueError(f"need 0 < gap_min < gap_max, got gap_min={self.gap_min}, gap_max={self.gap_max}")
        if self.clearance <= 0:
            raise ValueError(f"clearance must be > 0, got {self.clearance}")
        if len(self.type_probs) != 3 or abs(sum(self.type_probs) - 1.0) > 1e-6 or min(self.type_probs) < 0:
            raise ValueError(f"type_probs must be 3 probabilities summing to 1, got {self.type_probs}")

    def to_dict(self) -> dict:
        d = asdict(self)
        d["type_probs"] = list(d["type_probs"])
        return d


def _try_layout(n: int, rng: np.random.Generator, p: LooseLayoutParams) -> Layout | None:
    """One construction attempt; None when a neighbour found no place (see the module docstring)."""
    target_poly = rect_corners(np.zeros(2), 0.0, TYPE_HALF_SIZES[TYPE_1X1, :2])
    probs = np.asarray(p.type_probs, dtype=np.float64)
    xy, yaw, types, polys = [np.zeros(2)], [0.0], [TYPE_1X1], [target_poly]
    K = p.piece_tries
    for _ in range(n):
        typ = rng.choice(3, size=K, p=probs / probs.sum())
        yw = rng.uniform(0.0, np.pi, K)
        phi = rng.uniform(0.0, 2 * np.pi, K)
        gap = rng.uniform(p.gap_min, p.gap_max, K)
        half = TYPE_HALF_SIZES[typ, :2]
        far = (p.region / 2) * np.stack([np.cos(phi), np.sin(phi)], -1)
        c, ok = _set_gap_batch(target_poly, far, yw, half, gap)
        cand = rect_corners(c, yw, half)
        ok &= np.abs(cand).max((1, 2)) <= p.region / 2
        g = polygon_distance_batch(cand, target_poly)[0]
        ok &= (g >= p.gap_min - 1e-9) & (g <= p.gap_max + 1e-9)
        for q in polys[1:]:
            ok &= polygon_distance_batch(cand, q)[0] >= p.clearance
        idx = np.flatnonzero(ok)
        if len(idx) == 0:
            return None
        j = idx[0]
        xy.append(c[j])
        yaw.append(float(yw[j]))
        types.append(int(typ[j]))
        polys.append(cand[j])
    return Layout(xy=np.array(xy), yaw=np.array(yaw), types=np.array(types))


def loose_layout(n: int, rng: np.random.Generator, params: LooseLayoutParams | None = None,
                 stats: dict | None = None) -> Layout:
    """One loose R-n layout drawn from ``rng``; ``stats`` (optional dict) accumulates ``attempts``
    and ``accepted`` (the acceptance rate is accepted / attempts)."""
    p = params or LooseLayoutParams()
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
    raise RuntimeError(f"no valid loose R-{n} layout in {p.max_attempts} attempts; relax LooseLayoutParams")


__all__ = ["GENERATOR_VERSION", "LooseLayoutParams", "loose_layout"]
