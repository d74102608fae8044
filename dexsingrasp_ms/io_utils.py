"""Atomic file outputs and checked checkpoint reads, shared by every writer in the package.

An output is written to a temporary file in the target's folder, flushed to disk, made 0644
(``mkstemp`` creates 0600; results are meant to be shared) and renamed onto the target, so a
reader or a kill never sees a half-written file.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager

import torch


def file_sha256(path: str | os.PathLike) -> str:
    """The SHA-256 of a file's content (hex), read in 1 MiB blocks."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


@contextmanager
def atomic_output(path: str | os.PathLike) -> Iterator[str]:
    """Yield a temporary path to write ``path``'s content to; on success it replaces ``path``."""
    path = os.fspath(path)
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix="." + os.path.basename(path) + ".", suffix=".tmp", dir=folder)
    os.close(fd)
    try:
        yield tmp
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def write_bytes_atomic(path: str | os.PathLike, data: bytes) -> None:
    with atomic_output(path) as tmp, open(tmp, "wb") as f:
        f.write(data)


def write_json_atomic(path: str | os.PathLike, obj) -> None:
    write_bytes_atomic(path, (json.dumps(obj, indent=2) + "\n").encode("utf-8"))


def torch_save_atomic(obj, path: str | os.PathLike) -> None:
    with atomic_output(path) as tmp:
        torch.save(obj, tmp)


def copy_atomic(src: str | os.PathLike, dst: str | os.PathLike) -> None:
    with atomic_output(dst) as tmp:
        shutil.copyfile(src, tmp)


def load_torch_file(path: str | os.PathLike, map_location="cpu", weights_only: bool = True) -> dict:
    """``torch.load`` a checkpoint dict. Missing file: FileNotFoundError naming it; unreadable,
    truncated or not a dict: ValueError naming it."""
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"checkpoint file not found: {path}")
    try:
        obj = torch.load(path, map_location=map_location, weights_only=weights_only)
    except Exception as e:  # torch raises several types for truncated / garbage files
        raise ValueError(f"corrupted or unreadable checkpoint file {path}: {type(e).__name__}: {e}") from e
    if not isinstance(obj, dict):
        raise ValueError(f"checkpoint file {path} does not hold a dict (got {type(obj).__name__})")
    return obj
