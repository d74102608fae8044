"""Clutter layouts of the DexSinGrasp tasks, as pure numpy / torch functions (no simulator).

* ``specs``: piece sizes (1x1, 1x2, 1x3 cuboids of 9 cm), dense spacing, fingertip width.
* ``layout``: the :class:`Layout` record, footprints (numpy and batched torch), array round trip.
* ``geometry``: 2D polygon helpers: convex polygons (separating axes, gaps, ray casts), simple
  polygons (area, containment, offsets, triangulation; the irregular pieces) and segments.
* ``dense``: D-n layouts and the batched torch cell sampler used at reset.
* ``snc``: :func:`certify_snc`, the paper's Singulation-Necessary-Clutter conditions.
* ``loose_layout``: the seeded generator of the loose R-4 / R-6 (the tasks' default).
* ``random_layout``: the seeded tight R-n generator (every side filled first; the default R-8, which
  must be singulation-necessary, and the ``arrangements="tight"`` variant of R-4 / R-6).
* ``arrangements``: :func:`load_random_arrangements` for the shipped R-n train/test sets.
* ``settle``: the SAPIEN settle check (imports sapien when called).
"""

from .arrangements import (
    DATA_FILE,
    RANDOM_NS,
    SPLITS,
    ArrangementFileError,
    load_arrangement_meta,
    load_random_arrangements,
)
from .dense import DENSE_CELLS, DENSE_CORNER_CELLS, DENSE_SIDE_CELLS, dense_cells_xy, dense_layout, sample_dense_cells
from .geometry import (
    point_polygon_distance,
    points_in_polygons,
    polygon_distance,
    polygon_distance_batch,
    polygons_intersect,
    polygons_overlap,
    ray_cast,
    sat_separation,
)
from .layout import (
    Layout,
    footprints,
    footprints_torch,
    from_array,
    num_objects_in_array,
    rect_corners,
    side_piece_types,
    to_array,
)
from .loose_layout import LooseLayoutParams, loose_layout
from .random_layout import (
    GENERATOR_VERSION,
    RandomLayoutParams,
    check_layout,
    generate_set,
    iter_random_layouts,
    random_layout,
)
from .settle import settle_check, settle_drift
from .snc import SNCReport, certify_snc, free_slots, max_free_slot, perimeter_pieces, perimeter_samples
from .specs import (
    CUBE,
    DENSE_SPACING,
    FINGERTIP_WIDTH,
    MAX_NEIGHBOURS,
    MAX_OBJECTS,
    NUM_TYPES,
    TYPE_1X1,
    TYPE_1X2,
    TYPE_1X3,
    TYPE_HALF_SIZES,
    TYPE_NAMES,
    TYPE_SIZES,
)

__all__ = [
    "CUBE", "DENSE_SPACING", "FINGERTIP_WIDTH", "MAX_NEIGHBOURS", "MAX_OBJECTS", "NUM_TYPES",
    "TYPE_1X1", "TYPE_1X2", "TYPE_1X3", "TYPE_HALF_SIZES", "TYPE_NAMES", "TYPE_SIZES",
    "Layout", "footprints", "footprints_torch", "from_array", "to_array", "rect_corners", "side_piece_types",
    "num_objects_in_array",
    "sat_separation", "polygons_intersect", "polygons_overlap", "polygon_distance", "polygon_distance_batch",
    "point_polygon_distance", "points_in_polygons", "ray_cast",
    "DENSE_CELLS", "DENSE_SIDE_CELLS", "DENSE_CORNER_CELLS", "dense_layout", "sample_dense_cells",
    "dense_cells_xy",
    "SNCReport", "certify_snc", "free_slots", "max_free_slot", "perimeter_pieces", "perimeter_samples",
    "LooseLayoutParams", "loose_layout",
    "GENERATOR_VERSION", "RandomLayoutParams", "random_layout", "check_layout", "iter_random_layouts",
    "generate_set",
    "DATA_FILE", "RANDOM_NS", "SPLITS", "ArrangementFileError", "load_random_arrangements",
    "load_arrangement_meta",
    "settle_check", "settle_drift",
]
