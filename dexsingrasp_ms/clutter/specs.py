"""Sizes of the clutter pieces and the constants the layouts are built from.

All lengths in metres. A piece is a cuboid of height ``CUBE`` whose footprint is ``CUBE`` wide along
its local x and ``1, 2 or 3 x CUBE`` long along its local y; its yaw rotates the local frame about
the world z axis (counter-clockwise, radians).
"""

from __future__ import annotations

import numpy as np

#: Edge of the unit cube (the 1x1 piece and the target).
CUBE = 0.09

#: Piece types: index -> (name, full size x, y, z). 1x2 and 1x3 are long along the piece's local y.
TYPE_1X1 = 0
TYPE_1X2 = 1
TYPE_1X3 = 2
TYPE_NAMES = ("1x1", "1x2", "1x3")
NUM_TYPES = 3

#: Full sizes (3, 3) and half sizes (3, 3) per type, rows indexed by type.
TYPE_SIZES = np.array(
    [[CUBE, CUBE, CUBE], [CUBE, 2 * CUBE, CUBE], [CUBE, 3 * CUBE, CUBE]], dtype=np.float64
)
TYPE_HALF_SIZES = TYPE_SIZES / 2.0

#: Centre-to-centre spacing of the dense 3x3 grid (0.10 m -> 1 cm gaps between 9 cm cubes).
DENSE_SPACING = 0.10

#: Width of a LEAP fingertip (about 2.1 cm); a gap narrower than this admits no fingertip.
FINGERTIP_WIDTH = 0.02

#: At most 8 neighbours around the target (so at most 9 objects per layout).
MAX_NEIGHBOURS = 8
MAX_OBJECTS = MAX_NEIGHBOURS + 1

__all__ = [
    "CUBE",
    "TYPE_1X1",
    "TYPE_1X2",
    "TYPE_1X3",
    "TYPE_NAMES",
    "NUM_TYPES",
    "TYPE_SIZES",
    "TYPE_HALF_SIZES",
    "DENSE_SPACING",
    "FINGERTIP_WIDTH",
    "MAX_NEIGHBOURS",
    "MAX_OBJECTS",
]
