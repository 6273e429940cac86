"""Shared fixtures: one tiny dataset, one tiny trained emulator and helpers, per session.

Everything here is deliberately small (the suite must run in minutes on two busy cores).
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import equinox as eqx  # noqa: E402
import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

import neuroanimator as na  # noqa: E402
from neuroanimator.cache import enable_xla_cache  # noqa: E402
from neuroanimator.emulator import Normalizer  # noqa: E402
from neuroanimator.emulator.train import init_emulator  # noqa: E402

# as the command line does: the test workers and the commands they start share what they compile
enable_xla_cache()

#: Settings of the session dataset (kept small: 64 trajectories x 8 super steps).
DATA_KW = dict(trajectories=64, steps=8, chunk=32, seed=3)
TINY_CONFIG = na.TrainConfig(hidden=(8,), steps_per_epoch=20, max_epochs=3, batch_size=64)


@pytest.fixture(scope="session")
def pendulum():
    return na.models.make("pendulum")


@pytest.fixture(scope="session")
def dataset_path(tmp_path_factory, pendulum) -> Path:
    path = tmp_path_factory.mktemp("data") / "tiny.h5"
    na.data.generate(pendulum, path, **DATA_KW)
    return path


@pytest.fixture(scope="session")
def dataset(dataset_path, pendulum):
    return na.data.load_dataset(dataset_path, pendulum)


@pytest.fixture(scope="session")
def trained(pendulum, dataset):
    """A TrainResult of a tiny (3-epoch) training run."""
    return na.train(pendulum, dataset, TINY_CONFIG)


def with_meta(emu, **kw):
    """Attach training metadata without going through ``Emulator.with_metadata`` (tested
    separately), so that io tests do not depend on it."""
    md = {**emu.metadata, **kw}
    return dataclasses.replace(emu, metadata_json=json.dumps(md))


@pytest.fixture(scope="session")
def emulator_dir(tmp_path_factory, trained):
    """The tiny trained emulator saved by the library, with the data seed in its metadata
    (what the CLI's ``train`` writes)."""
    path = tmp_path_factory.mktemp("emu") / "EMU"
    emu = with_meta(trained.emulator, data_seed=DATA_KW["seed"], data_settings=dict(DATA_KW))
    na.save(emu, path)
    return path


def randomize(emu, seed: int = 0, scale: float = 0.7):
    """``emu`` with random, non-trivial weights, skip path, biases and normalizers."""
    keys = iter(jax.random.split(jax.random.key(seed), 32))
    nrm = lambda shape: jax.random.normal(next(keys), shape, jnp.float32)  # noqa: E731
    net = emu.net
    weights = [w + scale * nrm(w.shape) / np.sqrt(w.shape[1]) for w in net.weights]
    biases = [0.3 * nrm(b.shape) for b in net.biases]
    skip = None if net.skip is None else 0.05 * nrm(net.skip.shape) / np.sqrt(net.skip.shape[1])

    def norm(n: Normalizer, out: bool) -> Normalizer:
        d = n.mean.shape
        mean = n.mean + (0.05 if out else 0.3) * nrm(d)
        std = n.std * jax.random.uniform(next(keys), d, jnp.float32, 0.5, 2.0)
        return Normalizer(mean, std)

    new = (weights, biases, skip, norm(emu.in_norm, False), norm(emu.out_norm, True))
    return eqx.tree_at(
        lambda e: (e.net.weights, e.net.biases, e.net.skip, e.in_norm, e.out_norm),
        emu,
        new,
        is_leaf=lambda x: x is None,
    )


@pytest.fixture(scope="session")
def make_emulator(pendulum, dataset):
    """Factory: an untrained emulator (normalizers fitted on the session dataset) with random
    weights, for a given structure."""
    cache = {}

    def make(structure: str = "suf", hidden=(8,), seed: int = 0, activation="sigmoid", **kw):
        k = (structure, tuple(hidden), seed, activation, tuple(sorted(kw.items())))
        if k not in cache:
            cfg = na.TrainConfig(
                hidden=tuple(hidden), structure=structure, activation=activation, **kw
            )
            emu = init_emulator(pendulum, dataset, cfg, key=jax.random.key(seed))
            cache[k] = randomize(emu, seed)
        return cache[k]

    return make


def inputs(teacher, batch: int, steps: int, seed: int = 0):
    return teacher.sample_typical(np.random.default_rng(seed), batch, steps)


def dir_bytes(path: Path) -> dict[str, bytes]:
    """Every file under ``path`` (relative name -> bytes)."""
    return {
        str(p.relative_to(path)): p.read_bytes() for p in sorted(path.rglob("*")) if p.is_file()
    }


def check_window_loss(emu, data, K: int = 3, n: int = 3):
    """``train._window_loss`` (one ``rollout_jax``, errors vectorized over the window) against
    the loss accumulated by a Python loop over ``emu.step``, in value and gradient, on ``n``
    K-step windows of ``data``."""
    from neuroanimator.emulator.train import _window_loss

    def oracle(emu, s, u, f, scale):
        st, acc = s[0], 0.0
        for k in range(u.shape[0]):
            st = emu.step(st, u[k], f[k])
            loc = emu.teacher.to_local_next
            err = (loc(s[k + 1], st) - loc(s[k + 1], s[k + 1])) / scale
            acc = acc + jnp.mean(err**2)
        return acc / u.shape[0]

    got_fn = eqx.filter_jit(eqx.filter_value_and_grad(_window_loss))
    want_fn = eqx.filter_jit(eqx.filter_value_and_grad(oracle))
    S = data.states.shape[-1]
    rng = np.random.default_rng(0)
    scale = jnp.asarray(rng.uniform(0.5, 2.0, S), jnp.float32)
    for i in range(n):
        t = i % (data.states.shape[1] - K)
        s, u, f = (
            jnp.asarray(a[i, t : t + K + extra], jnp.float32)
            for a, extra in ((data.states, 1), (data.controls, 0), (data.forces, 0))
        )
        got, g = got_fn(emu, s, u, f, scale)
        want, h = want_fn(emu, s, u, f, scale)
        assert float(want) > 1e-4  # the random emulator is wrong: the comparison is not 0 = 0
        np.testing.assert_allclose(float(got), float(want), rtol=1e-5)
        for a, b in zip(
            jax.tree_util.tree_leaves(g.net), jax.tree_util.tree_leaves(h.net), strict=True
        ):
            # float32 rounding, amplified through the window, in both
            atol = 1e-4 * float(np.max(np.abs(np.asarray(b))))
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=2e-3, atol=atol)


MJCF_DIR = Path(__file__).parent / "mjcf"


@pytest.fixture(scope="session")
def generic_emulator_dir(tmp_path_factory) -> Path:
    """A tiny emulator of the generic teacher made from tests/mjcf/hinge_chain.xml, saved with
    its model (what `fit` writes in OUT/emulator)."""
    teacher = na.models.make(MJCF_DIR / "hinge_chain.xml")
    root = tmp_path_factory.mktemp("generic")
    data = na.data.generate(teacher, root / "d.h5", **DATA_KW)
    res = na.train(teacher, na.data.load_dataset(data, teacher), TINY_CONFIG)
    path = root / "EMU"
    na.save(with_meta(res.emulator, data_seed=DATA_KW["seed"]), path)
    return path
