"""Atomic file writes for everything the render layer produces, and frame arrays."""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path

import numpy as np


@contextlib.contextmanager
def atomic_output(path: str | os.PathLike, suffix: str = "") -> Iterator[Path]:
    """Yield a temporary path beside ``path``; when the block ends normally the file is made
    readable by all (0644) and renamed over ``path``, otherwise it is removed. A reader never
    sees a half-written file, and an interrupted write leaves the previous one in place."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=suffix, dir=path.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def write_npz_atomic(path: str | os.PathLike, **arrays: np.ndarray) -> Path:
    """Save ``arrays`` to ``path`` (.npz) through a temporary file and a rename."""
    with atomic_output(path, ".npz") as tmp:
        np.savez_compressed(tmp, **arrays)
    return Path(path)
