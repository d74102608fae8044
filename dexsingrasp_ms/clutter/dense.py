"""Dense arrangements D-n: a 3x3 grid of 1x1 cubes at ``DENSE_SPACING`` (about 1 cm gaps), the target
in the centre cell and ``n`` neighbours in ``n`` distinct outer cells, all with yaw 0. ``n = 0`` is
the single-object task (SO).

``DENSE_CELLS`` orders the outer cells: first the four side cells counter-clockwise from +x, then
the four corner cells counter-clockwise from (+x, +y)::

    index:  5 1 4        cell centres (x, y) in units of DENSE_SPACING:
            2 T 0          0:(1,0) 1:(0,1) 2:(-1,0) 3:(0,-1)
            6 3 7          4:(1,1) 5:(-1,1) 6:(-1,-1) 7:(1,-1)

(x to the right, y up.)
"""

from __future__ import annotations

import numpy as np

from .layout import Layout
from .specs import DENSE_SPACING, MAX_NEIGHBOURS, TYPE_1X1

DENSE_CELLS = DENSE_SPACING * np.array(
    [[1, 0], [0, 1], [-1, 0], [0, -1], [1, 1], [-1, 1], [-1, -1], [1, -1]], dtype=np.float64
)
DENSE_SIDE_CELLS = (0, 1, 2, 3)
DENSE_CORNER_CELLS = (4, 5, 6, 7)


def _check_n(n: int) -> int:
    n = int(n)
    if not 0 <= n <= MAX_NEIGHBOURS:
        raise ValueError(f"dense layouts have 0..{MAX_NEIGHBOURS} neighbours, got n={n}")
    return n


def dense_layout(n: int, rng: np.random.Generator | None = None, cells=None) -> Layout:
    """A D-n layout; the neighbour cells are drawn from ``rng`` unless ``cells`` (n distinct indices
    into ``DENSE_CELLS``) are given."""
    n = _check_n(n)
    if cells is None:
        if rng is None:
            raise ValueError("dense_layout needs an rng or explicit cells")
        cells = rng.choice(len(DENSE_CELLS), size=n, replace=False)
    cells = np.asarray(cells, dtype=np.int64).reshape(-1)
    if len(cells) != n or len(np.unique(cells)) != n or (n and (cells.min() < 0 or cells.max() > 7)):
        raise ValueError(f"need {n} distinct cell indices in 0..7, got {cells.tolist()}")
    xy = np.concatenate([np.zeros((1, 2)), DENSE_CELLS[cells]], axis=0)
    return Layout(xy=xy, yaw=np.zeros(n + 1), types=np.full(n + 1, TYPE_1X1))


def sample_dense_cells(n: int, num_envs: int, device=None):
    """(num_envs, n) LongTensor of distinct outer-cell indices per env, drawn with torch's global RNG
    (seed it with ``torch.manual_seed``); no Python loop over envs."""
    import torch

    n = _check_n(n)
    keys = torch.rand(num_envs, len(DENSE_CELLS), device=device)
    return keys.argsort(dim=1)[:, :n]


def dense_cells_xy(cells):
    """Cell indices (..., n) (tensor or array) -> cell centres (..., n, 2), same library/device."""
    try:
        import torch
    except ImportError:  # pragma: no cover
        torch = None
    if torch is not None and isinstance(cells, torch.Tensor):
        table = torch.as_tensor(DENSE_CELLS, dtype=torch.float32, device=cells.device)
        return table[cells]
    return DENSE_CELLS[np.asarray(cells, dtype=np.int64)]


__all__ = [
    "DENSE_CELLS",
    "DENSE_SIDE_CELLS",
    "DENSE_CORNER_CELLS",
    "dense_layout",
    "sample_dense_cells",
    "dense_cells_xy",
]
