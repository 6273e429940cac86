"""JAX's persistent compilation cache, as the command line uses it: probed once per machine,
remembered, and a second process loads what the first compiled."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import jax
import pytest

from neuroanimator import cache

#: enables the cache as ``neuroanimator``'s entry point does, compiles one function of its own,
#: and prints the directory and how many executables came from the cache
_RUN = """
import jax, jax.numpy as jnp
from neuroanimator.cache import enable_xla_cache
hits = []
jax.monitoring.register_event_listener(
    lambda event, **kw: hits.append(event) if event.endswith("/cache_hits") else None
)
d = enable_xla_cache()
jax.jit(lambda x: jnp.sin(x) * 3.25 - x)(jnp.arange(5.0)).block_until_ready()
print(d, len(hits))
"""


def _run(tmp_path, **env):
    env = {**os.environ, "JAX_PLATFORMS": "cpu", "NEUROANIMATOR_CACHE": str(tmp_path), **env}
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    r = subprocess.run(
        [sys.executable, "-c", _RUN], env=env, capture_output=True, text=True, timeout=240
    )
    assert r.returncode == 0, r.stderr
    where, hits = r.stdout.split()
    return where, int(hits), r.stderr


def test_a_second_process_loads_what_the_first_compiled(tmp_path):
    where, hits, _ = _run(tmp_path)
    (verdict,) = (tmp_path / "xla").glob("*/probe.json")
    loads = json.loads(verdict.read_text())["loads"]
    written = verdict.stat().st_mtime_ns
    again, hits_again, stderr = _run(tmp_path)
    assert again == where and not stderr.strip()
    if loads:  # this jaxlib loads its own entries here: the second run compiles nothing
        assert where == str(verdict.parent / "entries") and hits == 0 and hits_again > 0
    else:  # it does not: the cache stays off, and the probe is not run again
        assert where == "None" and hits_again == 0
        assert not (verdict.parent / "entries").exists()
    assert verdict.stat().st_mtime_ns == written  # the verdict is remembered, not probed again
    off, hits_off, _ = _run(tmp_path / "off", NEUROANIMATOR_XLA_CACHE="0")
    assert off == "None" and hits_off == 0 and not (tmp_path / "off" / "xla").exists()


def test_the_probe_runs_once_per_machine_and_a_refusal_keeps_the_cache_off(tmp_path, monkeypatch):
    monkeypatch.setenv("NEUROANIMATOR_CACHE", str(tmp_path))
    calls = []
    monkeypatch.setattr(cache, "_loads_back", lambda d: calls.append(d) or False)
    before = jax.config.jax_compilation_cache_dir
    jax.config.update("jax_compilation_cache_dir", None)
    try:
        assert cache.enable_xla_cache() is None and cache.enable_xla_cache() is None
        assert jax.config.jax_compilation_cache_dir is None
    finally:
        jax.config.update("jax_compilation_cache_dir", before)
    assert len(calls) == 1 and calls[0].parent == tmp_path / "xla"
    assert json.loads((calls[0] / "probe.json").read_text()) == {"loads": False}


def test_a_directory_the_user_set_for_jax_is_left_alone(monkeypatch, tmp_path):
    monkeypatch.setenv("NEUROANIMATOR_CACHE", str(tmp_path))
    monkeypatch.setattr(cache, "_loads_back", lambda d: pytest.fail("probed"))
    before = jax.config.jax_compilation_cache_dir
    jax.config.update("jax_compilation_cache_dir", str(tmp_path / "mine"))
    try:
        assert cache.enable_xla_cache() is None
        assert jax.config.jax_compilation_cache_dir == str(tmp_path / "mine")
    finally:
        jax.config.update("jax_compilation_cache_dir", before)
    assert not (tmp_path / "xla").exists()


def test_entries_unread_for_a_month_or_beyond_the_bound_are_pruned_once_a_day(
    tmp_path, monkeypatch
):
    entries, marker = tmp_path / "entries", tmp_path / "pruned"
    entries.mkdir()
    now = 1.9e9

    def entry(name, days_ago, size=10):
        f = entries / name
        f.write_bytes(b"x" * size)
        t = now - days_ago * 86400
        os.utime(f, (t, t))

    for name, days_ago in (("a", 31), ("b", 20), ("c", 10), ("d", 1)):
        entry(name, days_ago)
    monkeypatch.setattr(cache, "XLA_MAX_BYTES", 25)
    cache._prune(entries, marker, now)
    assert sorted(p.name for p in entries.iterdir()) == ["c", "d"]  # a: stale; b: over the bound
    entry("e", 40)
    cache._prune(entries, marker, now + 3600)  # within a day of the last: nothing is done
    assert (entries / "e").exists()
    cache._prune(entries, marker, now + 86400 + 1)
    assert sorted(p.name for p in entries.iterdir()) == ["c", "d"]
