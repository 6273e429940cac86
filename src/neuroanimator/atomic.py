"""Atomic writes: a reader never sees a half-written file or directory, and a write that is
interrupted, even by ``kill -9``, leaves the previous one in place.

Everything is assembled under a temporary name beside its target, ``.NAME.tmp-PID-XXXX``
(PID: the writing process), and renamed over the target in one step. A directory that
already exists is swapped with one atomic exchange (``renameat2``, Linux), so at every moment
the path holds either the previous directory or the new one; elsewhere two renames (the
previous one under ``.NAME.old-PID`` for that moment). What a killed write left behind is
removed by the next write of the same target, once no process of that PID runs.
"""

from __future__ import annotations

import contextlib
import ctypes
import ctypes.util
import os
import shutil
import sys
import tempfile
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np


def _find_renameat2():
    """glibc's ``renameat2`` (Linux, glibc >= 2.28), or None."""
    if sys.platform != "linux":
        return None
    try:
        return ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True).renameat2
    except (OSError, AttributeError):
        return None


_RENAMEAT2 = _find_renameat2()


def _exchange(a: Path, b: Path) -> bool:
    """Swap two paths atomically (Linux ``renameat2`` with ``RENAME_EXCHANGE``); False where
    the system or the file system cannot, and the caller falls back to two renames."""
    if _RENAMEAT2 is None:
        return False
    at_fdcwd, rename_exchange = -100, 2
    return _RENAMEAT2(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange) == 0


def remove_stale(path: Path) -> None:
    """Remove what a killed write of ``path`` left beside it (``.name.tmp-PID-*`` and
    ``.name.old-PID``, files or directories, of a process that no longer runs)."""
    for d in path.parent.glob(f".{path.name}.*"):
        tag = d.name[len(path.name) + 2 :]
        pid = tag.removeprefix("tmp-").removeprefix("old-").split("-")[0].split(".")[0]
        if not (tag.startswith(("tmp-", "old-")) and pid.isdigit()):
            continue
        try:
            os.kill(int(pid), 0)
        except ProcessLookupError:
            if d.is_dir() and not d.is_symlink():
                shutil.rmtree(d, ignore_errors=True)
            else:
                d.unlink(missing_ok=True)
        except PermissionError:  # alive, another user's
            pass


@contextlib.contextmanager
def atomic_output(path: str | os.PathLike, suffix: str = "") -> Iterator[Path]:
    """Yield a temporary file path beside ``path`` (ending in ``suffix``, for writers that
    pick a format by it); when the block ends normally the file is made readable by all
    (0644) and renamed over ``path``, otherwise it is removed."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    remove_stale(path)
    fd, tmp = tempfile.mkstemp(
        prefix=f".{path.name}.tmp-{os.getpid()}-", suffix=suffix, dir=path.parent
    )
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


def write_text_atomic(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` to ``path`` through a temporary file and a rename."""
    with atomic_output(path) as tmp:
        tmp.write_text(text)
    return Path(path)


def write_directory(path: str | os.PathLike, fill: Callable[[Path], None]) -> Path:
    """Write the directory ``path`` atomically: ``fill(tmp)`` writes its files into a fresh
    directory beside it, which then replaces ``path`` in one step (see the module's note);
    if ``fill`` raises, ``path`` is left as it was."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    remove_stale(path)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.tmp-{os.getpid()}-", dir=path.parent))
    try:
        os.chmod(tmp, 0o755)
        fill(tmp)
        if not path.exists():
            os.replace(tmp, path)
        elif _exchange(tmp, path):  # one atomic step: tmp now holds the previous directory
            shutil.rmtree(tmp, ignore_errors=True)
        else:
            old = path.with_name(f".{path.name}.old-{os.getpid()}")
            os.replace(path, old)
            os.replace(tmp, path)
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return path
