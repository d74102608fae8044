"""Loader of the shipped random arrangements (``data/random_arrangements.npz``).

The file is written by ``scripts/generate_random_arrangements.py`` and holds, for n in 4, 6, 8, the
keys ``R{n}_train`` and ``R{n}_test``, each ``(count, 9, 4)`` float32 rows ``[x, y, yaw, type]``
(``type = -1`` on padded rows), plus ``meta``, a JSON string of the generator parameters.
"""

from __future__ import annotations

import functools
import json
from pathlib import Path

import numpy as np

from dexsingrasp_ms.tasks import RANDOM_DATA as DATA_FILE  # (one source: the task registry)

from .specs import MAX_OBJECTS, NUM_TYPES

RANDOM_NS = (4, 6, 8)
SPLITS = ("train", "test")


class ArrangementFileError(RuntimeError):
    """The arrangement file is missing, unreadable or inconsistent."""


def _key(n: int, split: str) -> str:
    return f"R{n}_{split}"


def _validate(name: str, arr: np.ndarray, n: int, path: Path) -> None:
    if arr.ndim != 3 or arr.shape[1:] != (MAX_OBJECTS, 4) or len(arr) == 0:
        raise ArrangementFileError(f"{path}: {name} has shape {arr.shape}, expected (count, {MAX_OBJECTS}, 4)")
    if not np.issubdtype(arr.dtype, np.floating) or not np.isfinite(arr).all():
        raise ArrangementFileError(f"{path}: {name} must be finite floats")
    types = arr[..., 3]
    valid = types >= 0
    if not np.all(valid.sum(1) == n + 1) or not np.all(valid[:, : n + 1]):
        raise ArrangementFileError(f"{path}: {name} rows must be {n + 1} objects followed by padding")
    if types.max() >= NUM_TYPES or not np.all(types[:, 0] == 0):
        raise ArrangementFileError(f"{path}: {name} has invalid piece types")


@functools.lru_cache(maxsize=4)
def _load_all(path_str: str) -> dict:
    path = Path(path_str)
    if not path.is_file():
        raise ArrangementFileError(
            f"random arrangement file {path} is missing; regenerate it with "
            "`python scripts/generate_random_arrangements.py`"
        )
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: np.array(z[k]) for k in z.files}
    except Exception as exc:  # zipfile.BadZipFile, OSError, ValueError, EOFError ...
        raise ArrangementFileError(f"random arrangement file {path} is unreadable or corrupted: {exc}") from exc
    for n in RANDOM_NS:
        for split in SPLITS:
            key = _key(n, split)
            if key not in data:
                raise ArrangementFileError(f"random arrangement file {path} lacks the key {key!r}")
            _validate(key, data[key], n, path)
            data[key] = data[key].astype(np.float32)
            data[key].setflags(write=False)
    return data


def load_random_arrangements(n: int, split: str, path=None) -> np.ndarray:
    """``(count, 9, 4)`` float32 arrangements R-n of ``split`` ("train" or "test"), read-only and
    cached; ``path`` overrides the shipped file."""
    if n not in RANDOM_NS:
        raise ValueError(f"random arrangements exist for n in {RANDOM_NS}, got n={n!r}")
    if split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
    path = Path(path) if path is not None else DATA_FILE
    return _load_all(str(path.resolve()))[_key(n, split)]


def clear_cache() -> None:
    """Forget the loaded files (after regenerating one in the same process)."""
    _load_all.cache_clear()


def load_arrangement_meta(path=None) -> dict:
    """The generator metadata stored with the arrangements (parameters, seeds, settle settings)."""
    path = Path(path) if path is not None else DATA_FILE
    data = _load_all(str(path.resolve()))
    if "meta" not in data:
        raise ArrangementFileError(f"random arrangement file {path} lacks 'meta'")
    return json.loads(str(data["meta"]))


__all__ = [
    "DATA_FILE",
    "RANDOM_NS",
    "SPLITS",
    "ArrangementFileError",
    "load_random_arrangements",
    "load_arrangement_meta",
    "clear_cache",
]
