"""The ``Layout`` record (one clutter arrangement) and its footprint / array conversions.

A layout holds ``k = n + 1`` objects; entry 0 is the target (a 1x1 cube at the origin, the centre of
the clutter), entries 1..n its neighbours. Positions are the centres of the footprints in the table
frame (metres), yaw is about +z (radians, counter-clockwise), types index ``specs.TYPE_HALF_SIZES``.

The array form used for storage and by the environments is ``(pad_to, 4)`` float32 rows
``[x, y, yaw, type]`` with ``type = -1`` (and zeros elsewhere) on padded rows.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .specs import MAX_OBJECTS, NUM_TYPES, TYPE_1X1, TYPE_HALF_SIZES

#: Footprint corner signs in counter-clockwise order (local frame).
_CORNER_SIGNS = np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]])


@dataclass(frozen=True, eq=False)
class Layout:
    """One arrangement: ``xy`` (k, 2), ``yaw`` (k,), ``types`` (k,) int; entry 0 is the target."""

    xy: np.ndarray
    yaw: np.ndarray
    types: np.ndarray

    def __post_init__(self):
        xy = np.asarray(self.xy, dtype=np.float64).reshape(-1, 2)
        yaw = np.asarray(self.yaw, dtype=np.float64).reshape(-1)
        types = np.asarray(self.types).reshape(-1)
        if not (len(xy) == len(yaw) == len(types)) or len(xy) == 0:
            raise ValueError(f"Layout needs k >= 1 matching rows, got xy {xy.shape}, yaw {yaw.shape}, "
                             f"types {types.shape}")
        if np.any(types != np.round(types)) or types.min() < 0 or types.max() >= NUM_TYPES:
            raise ValueError(f"Layout types must be integers in [0, {NUM_TYPES}), got {types}")
        types = types.astype(np.int64)
        if types[0] != TYPE_1X1:
            raise ValueError("entry 0 (the target) must be a 1x1 piece")
        for name, arr in (("xy", xy), ("yaw", yaw), ("types", types)):
            arr = arr.copy()
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    @property
    def num_objects(self) -> int:
        return int(len(self.types))

    @property
    def n(self) -> int:
        """Number of neighbours (objects other than the target)."""
        return self.num_objects - 1

    @property
    def half_sizes(self) -> np.ndarray:
        """(k, 3) half extents of every object."""
        return TYPE_HALF_SIZES[self.types]

    def __repr__(self) -> str:
        return f"Layout(n={self.n}, types={self.types.tolist()})"


def rect_corners(xy, yaw, half_xy) -> np.ndarray:
    """Corners (..., 4, 2), counter-clockwise, of rectangles with centres ``xy`` (..., 2), yaw (...),
    half extents ``half_xy`` (..., 2)."""
    xy = np.asarray(xy, dtype=np.float64)
    yaw = np.asarray(yaw, dtype=np.float64)
    half_xy = np.asarray(half_xy, dtype=np.float64)
    local = _CORNER_SIGNS * half_xy[..., None, :]  # (..., 4, 2)
    c, s = np.cos(yaw)[..., None], np.sin(yaw)[..., None]
    x = c * local[..., 0] - s * local[..., 1]
    y = s * local[..., 0] + c * local[..., 1]
    return np.stack([x, y], axis=-1) + xy[..., None, :]


def footprints(layout: Layout) -> np.ndarray:
    """(k, 4, 2) footprint corners of every object (counter-clockwise)."""
    return rect_corners(layout.xy, layout.yaw, layout.half_sizes[:, :2])


def footprints_torch(xy, yaw, half_xy):
    """Batched torch footprints: ``xy`` (B, k, 2), ``yaw`` (B, k), ``half_xy`` (B, k, 2) -> (B, k, 4, 2)."""
    import torch

    signs = torch.as_tensor(_CORNER_SIGNS, dtype=xy.dtype, device=xy.device)
    local = signs * half_xy[..., None, :]
    c, s = torch.cos(yaw)[..., None], torch.sin(yaw)[..., None]
    x = c * local[..., 0] - s * local[..., 1]
    y = s * local[..., 0] + c * local[..., 1]
    return torch.stack([x, y], dim=-1) + xy[..., None, :]


def side_piece_types(xy, types):
    """Batched torch: the type of each layout's +x and -x side piece, ``(B, 2)`` (column 0: +x).

    ``xy`` (B, m, 2) neighbour centres relative to the target, ``types`` (B, m) with -1 on unused
    slots. A side piece is the neighbour whose centre's bearing from the target is nearest the
    direction (0 for +x, pi for -x); -1 where a layout has no neighbour. These are the pieces the
    scripted controller's presses must tip before its grasp (``docs/notes/teacher_training.md``, "The R-n
    teachers: the demonstrator's reach")."""
    import torch

    bearing = torch.atan2(xy[..., 1], xy[..., 0])
    out = []
    for direction in (0.0, np.pi):
        off = (torch.remainder(bearing - direction + np.pi, 2 * np.pi) - np.pi).abs()
        off = off.masked_fill(types < 0, float("inf"))
        out.append(types.gather(-1, off.argmin(-1, keepdim=True))[..., 0])
    return torch.stack(out, dim=-1)


def to_array(layout: Layout, pad_to: int = MAX_OBJECTS) -> np.ndarray:
    """``(pad_to, 4)`` float32 rows ``[x, y, yaw, type]``; padded rows are ``[0, 0, 0, -1]``."""
    k = layout.num_objects
    if k > pad_to:
        raise ValueError(f"layout has {k} objects, more than pad_to={pad_to}")
    out = np.zeros((pad_to, 4), dtype=np.float32)
    out[:, 3] = -1.0
    out[:k, 0:2] = layout.xy
    out[:k, 2] = layout.yaw
    out[:k, 3] = layout.types
    return out


def from_array(arr) -> Layout:
    """Inverse of :func:`to_array`: the rows with ``type >= 0`` (padding must come last)."""
    arr = np.asarray(arr, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != 4:
        raise ValueError(f"expected a (rows, 4) array, got {arr.shape}")
    valid = arr[:, 3] >= 0
    k = int(valid.sum())
    if k == 0 or not valid[:k].all():
        raise ValueError("array rows must be k valid rows followed only by padding (type -1)")
    rows = arr[:k]
    return Layout(xy=rows[:, 0:2], yaw=rows[:, 2], types=np.round(rows[:, 3]).astype(np.int64))


def num_objects_in_array(arr) -> np.ndarray:
    """Number of valid (non-padded) rows per arrangement of an ``(..., rows, 4)`` array."""
    return (np.asarray(arr)[..., 3] >= 0).sum(-1)


__all__ = [
    "Layout",
    "rect_corners",
    "footprints",
    "footprints_torch",
    "to_array",
    "from_array",
    "num_objects_in_array",
]
