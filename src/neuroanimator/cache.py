"""What neuroanimator compiles, kept across processes, under one root.

``$NEUROANIMATOR_CACHE`` (default ``$XDG_CACHE_HOME/neuroanimator``, else
``~/.cache/neuroanimator``) holds:

- ``kernels/``: the host kernels' generated sources and numba's machine code
  (``emulator/kernel.py``);
- ``xla/<fingerprint>/``: JAX's persistent compilation cache, which the command line turns on
  (:func:`enable_xla_cache`) so that a command run again loads what it compiled the time
  before instead of compiling it again (``neuroanimator control pendulum --task reach`` on the
  2-core EPYC: 7.1–8.5 s without it, 4.3–4.8 s from a warm cache). One directory per jax and
  jaxlib build and CPU feature set, used only where a probe has found that this jaxlib loads
  back on this CPU what it wrote: some jaxlib builds reject every CPU entry they wrote
  themselves, on some CPUs, logging an error at each load (jax-ml/jax#38445).

``NEUROANIMATOR_XLA_CACHE=0`` keeps the command line off JAX's cache; a compilation cache
directory the user set for JAX already is left as it is.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

#: entries compiled faster than this are not written: none, since a command's many small
#: compilations add up (``control pendulum --task reach`` from a warm cache: 4.5 s with every
#: entry kept, 5.4 s with those compiled in under 50 ms left out)
XLA_MIN_COMPILE_S = 0.0
#: every cache here drops what was not used for this many days (the kernels' when a new
#: kernel is written, the XLA cache's once a day)
MAX_AGE_DAYS = 30
DAY_S = 86400.0
#: the XLA cache's bound: once a day, entries not read for MAX_AGE_DAYS are removed, then the
#: least recently read ones until the rest fit in XLA_MAX_BYTES. (JAX's own bound,
#: ``jax_compilation_cache_max_size``, rescans every entry under a lock at each write: a test
#: run that wrote 5,600 entries slowed to a crawl.)
XLA_MAX_BYTES = 1 << 30


def cache_root() -> Path:
    """The directory under which every cache of this package lives."""
    return Path(
        os.environ.get("NEUROANIMATOR_CACHE")
        or os.path.join(
            os.environ.get("XDG_CACHE_HOME") or os.path.expanduser("~/.cache"), "neuroanimator"
        )
    )


def cache_dir(name: str) -> Path:
    """``cache_root()/name``, created; a directory under the system's temporary one where the
    root cannot be written."""
    d = cache_root() / name
    try:
        d.mkdir(parents=True, exist_ok=True)
        probe = d / f".probe-{os.getpid()}"
        probe.write_text("")
        probe.unlink()
    except OSError:
        d = Path(tempfile.gettempdir()) / f"neuroanimator-{os.getuid()}" / name
        d.mkdir(parents=True, exist_ok=True)
    return d


def _fingerprint() -> str:
    """What an XLA:CPU executable depends on beyond its program: the jax and jaxlib builds and
    the CPU's features (an entry from another CPU could use instructions this one lacks)."""
    import jax
    import jaxlib

    from neuroanimator.machine import cpu_model_and_flags

    model, flags = cpu_model_and_flags()
    parts = [jax.__version__, jaxlib.__version__, platform.machine(), model, *sorted(flags)]
    return hashlib.sha256("\n".join(parts).encode()).hexdigest()[:16]


#: run twice on one empty directory: the second run must load what the first wrote (it
#: prints how many executables it loaded) and print nothing on stderr
_PROBE = """
import sys
import jax, jax.numpy as jnp
jax.config.update("jax_compilation_cache_dir", sys.argv[1])
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
hits = []
jax.monitoring.register_event_listener(
    lambda event, **kw: hits.append(event) if event.endswith("/cache_hits") else None
)
jax.jit(lambda x: jnp.tanh(x) * 2.0 + 1.0)(jnp.ones(8)).block_until_ready()
print(len(hits))
"""


def _loads_back(d: Path) -> bool:
    """Whether this jaxlib, on this CPU, loads a CPU executable it wrote (two subprocesses)."""
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    try:
        with tempfile.TemporaryDirectory(dir=d) as tmp:
            first, second = (
                subprocess.run(
                    [sys.executable, "-c", _PROBE, tmp],
                    capture_output=True,
                    text=True,
                    env=env,
                    timeout=120,
                )
                for _ in range(2)
            )
    except (OSError, subprocess.SubprocessError):
        return False
    return (
        first.returncode == second.returncode == 0
        and second.stdout.strip().isdigit()
        and int(second.stdout) > 0
        and not second.stderr.strip()
    )


def enable_xla_cache() -> Path | None:
    """Turn on JAX's persistent compilation cache in this process (before its first
    compilation), in this machine's fingerprinted directory; the directory, or None where it
    stays off (``NEUROANIMATOR_XLA_CACHE=0``, a directory the user set already, or a jaxlib
    that cannot load its own entries here, which is probed once per fingerprint and
    remembered)."""
    import jax

    if os.environ.get("NEUROANIMATOR_XLA_CACHE", "1") == "0":
        return None
    if jax.config.jax_compilation_cache_dir:
        return None
    from neuroanimator.atomic import write_text_atomic

    try:
        d = cache_dir(f"xla/{_fingerprint()}")
    except OSError:  # nowhere to write: the command runs, compiling as it always did
        return None
    verdict = d / "probe.json"
    try:
        loads = bool(json.loads(verdict.read_text())["loads"])
    except (OSError, ValueError, KeyError, TypeError):
        loads = _loads_back(d)
        try:
            write_text_atomic(verdict, json.dumps({"loads": loads}))
        except OSError:
            pass
    if not loads:
        return None
    entries = d / "entries"
    _prune(entries, d / "pruned")
    jax.config.update("jax_compilation_cache_dir", str(entries))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", XLA_MIN_COMPILE_S)
    # an entry cut short (a process killed while writing it) is compiled again: not news
    warnings.filterwarnings("ignore", message="Error reading persistent compilation cache")
    return entries


def _prune(entries: Path, marker: Path, now: float | None = None) -> None:
    """Bound the cache in ``entries`` (see XLA_MAX_BYTES), at most once a day (``marker``'s
    mtime says when it last ran). An entry's last read is its access time, or its write time
    where that is later (file systems mounted with ``noatime``)."""
    now = time.time() if now is None else now
    try:
        if now - marker.stat().st_mtime < DAY_S:
            return
    except OSError:
        pass
    try:
        files = []
        for f in entries.iterdir():
            st = f.stat()
            files.append((max(st.st_atime, st.st_mtime), st.st_size, f))
    except OSError:
        files = []
    files.sort(key=lambda x: x[0])  # least recently read first
    total = sum(size for _, size, _ in files)
    for used, size, f in files:
        if now - used < MAX_AGE_DAYS * DAY_S and total <= XLA_MAX_BYTES:
            break
        f.unlink(missing_ok=True)
        total -= size
    with contextlib.suppress(OSError):
        marker.touch()
        os.utime(marker, (now, now))
