"""Training: a tiny run must fit and stop by itself; the other optimizers and unrolled losses
run; progress and checkpoints are reported."""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import inputs

import neuroanimator as na
from neuroanimator.emulator import TrainConfig
from neuroanimator.emulator.train import init_emulator
from neuroanimator.errors import ConfigError


def one_step_loss(emu, ds) -> float:
    """Oracle, independent of train.py: mean squared one-step error of the emulator on every
    (trajectory, step) pair, each component divided by the spread of the teacher's Δ."""
    S = ds.states.shape[-1]
    s = ds.states[:, :-1].reshape(-1, S)
    s1 = ds.states[:, 1:].reshape(-1, S)
    u = ds.controls.reshape(-1, ds.controls.shape[-1])
    f = ds.forces.reshape(-1, ds.forces.shape[-1])
    pred = np.asarray(
        jax.jit(jax.vmap(emu.step))(*(jnp.asarray(a, jnp.float32) for a in (s, u, f)))
    )
    scale = np.maximum((s1 - s).std(axis=0), 1e-6)
    return float(np.mean(((pred - s1) / scale) ** 2))


@pytest.fixture(scope="module")
def fit_run(pendulum, dataset):
    cfg = TrainConfig(hidden=(16,), steps_per_epoch=50, max_epochs=30, patience=5, batch_size=64)
    records, ckpts = [], []
    res = na.train(
        pendulum,
        dataset,
        cfg,
        progress_fn=records.append,
        checkpoint_fn=lambda emu, info: ckpts.append((emu, dict(info))),
    )
    return cfg, res, records, ckpts


def test_tiny_training_fits(fit_run, pendulum, dataset):
    cfg, res, _, _ = fit_run
    _, val = dataset.split(cfg.val_fraction, seed=cfg.seed)
    untrained = init_emulator(pendulum, dataset, cfg, key=jax.random.key(123))
    before, after = one_step_loss(untrained, val), one_step_loss(res.emulator, val)
    assert after < 0.5 * before, (before, after)
    assert math.isfinite(res.best_val)
    assert res.best_val < 0.6 * res.history[0]["val_loss"]
    # the kept parameters are the best seen on the validation set
    assert res.best_val == pytest.approx(min(r["val_loss"] for r in res.history), rel=1e-3)
    assert [r["best_val"] for r in res.history] == sorted(
        (r["best_val"] for r in res.history), reverse=True
    )


def test_training_stops_by_itself(fit_run):
    cfg, res, _, _ = fit_run
    assert res.epochs == len(res.history) <= cfg.max_epochs
    assert "did not improve" in res.stopped_because or "max_epochs" in res.stopped_because
    if "did not improve" in res.stopped_because:
        assert res.epochs < cfg.max_epochs
        tail = res.history[-cfg.patience :]
        # no improvement over the last `patience` epochs: best_val stayed put
        assert all(r["best_val"] == tail[0]["best_val"] for r in tail)
        assert tail[0]["best_val"] == res.history[-cfg.patience - 1]["best_val"]
    else:
        assert res.epochs == cfg.max_epochs


def test_progress_and_checkpoints(fit_run, tmp_path, pendulum):
    cfg, res, records, ckpts = fit_run
    assert records == res.history
    assert [r["epoch"] for r in records] == list(range(1, res.epochs + 1))
    for r in records:
        assert {"epoch", "train_loss", "val_loss", "lr", "seconds"} <= set(r)
        assert math.isfinite(r["train_loss"]) and math.isfinite(r["val_loss"]) and r["lr"] > 0
    # the learning rate is only ever decayed
    lrs = [r["lr"] for r in records]
    assert lrs[0] == pytest.approx(cfg.learning_rate) and lrs == sorted(lrs, reverse=True)
    assert len(ckpts) >= 2  # the first improvement, and once at the end
    final, _ = ckpts[-1]
    na.save(final, tmp_path / "ckpt")
    back = na.load(tmp_path / "ckpt")
    s0, u, f = inputs(pendulum, 3, 6, seed=2)
    np.testing.assert_array_equal(back.rollout(s0, u, f), res.emulator.rollout(s0, u, f))


def test_training_is_deterministic(pendulum, dataset):
    cfg = TrainConfig(hidden=(8,), steps_per_epoch=5, max_epochs=2, batch_size=32)
    a = na.train(pendulum, dataset, cfg)
    b = na.train(pendulum, dataset, cfg)
    assert [r["val_loss"] for r in a.history] == [r["val_loss"] for r in b.history]
    assert a.history[0]["val_loss"] != a.history[1]["val_loss"]  # it did train


def test_unrolled_loss_runs(pendulum, dataset):
    res = na.train(
        pendulum,
        dataset,
        TrainConfig(hidden=(8,), unroll=3, steps_per_epoch=10, max_epochs=2, batch_size=32),
    )
    assert len(res.history) == 2 and all(math.isfinite(r["val_loss"]) for r in res.history)
    assert math.isfinite(res.best_val)
    with pytest.raises(na.DatasetError):
        na.train(pendulum, dataset, TrainConfig(hidden=(8,), unroll=dataset.states.shape[1]))


@pytest.mark.parametrize("optimizer,steps", [("sgd", 10), ("lbfgs", 3)])
def test_other_optimizers_run(pendulum, dataset, optimizer, steps):
    cfg = TrainConfig(
        hidden=(8,), optimizer=optimizer, steps_per_epoch=steps, max_epochs=2, batch_size=32
    )
    res = na.train(pendulum, dataset, cfg)
    assert res.epochs == 2
    assert all(math.isfinite(r["val_loss"]) and math.isfinite(r["train_loss"]) for r in res.history)
    assert math.isfinite(res.best_val)


def test_train_refuses_other_models_data(pendulum, dataset):
    other = dataclasses.replace(dataset, spec=dataclasses.replace(dataset.spec, name="other"))
    with pytest.raises(na.DatasetError):
        na.train(pendulum, other, TrainConfig(hidden=(8,), steps_per_epoch=1, max_epochs=1))


@pytest.mark.slow
def test_longer_training_beats_holding_still(pendulum, tmp_path):
    """~1 minute of training on 2048 trajectories: at 0.25 s on held-out rollouts the median
    point error is well below that of the trivial predictor "the state does not change"
    (measured: 6 % against 32 %)."""
    from neuroanimator.evaluate import HELD_OUT_SEED, held_out, point_error

    path = na.data.generate(
        pendulum, tmp_path / "d.h5", trajectories=2048, steps=20, chunk=512, seed=11
    )
    ds = na.data.load_dataset(path)
    cfg = TrainConfig(hidden=(64,), steps_per_epoch=500, max_epochs=100, patience=8)
    res = na.train(pendulum, ds, cfg)
    ev = na.evaluate(res.emulator, n_trajectories=64, horizons_s=(0.25,))
    k = round(0.25 / pendulum.spec.dt_super)
    s0, u, f = held_out(pendulum, 64, k, HELD_OUT_SEED)
    ref = pendulum.simulate(s0, u, f)
    hold = float(np.median(point_error(pendulum, ref[:, 0], ref[:, -1])))
    assert ev["median"][0] < 0.3 * hold, (ev["median"][0], hold)


def test_mirror_adds_the_mirror_image_of_every_trajectory(pendulum, dataset):
    r = pendulum.reflection()
    both = dataset.with_mirror(r)
    n = dataset.n_trajectories
    assert both.n_trajectories == 2 * n
    np.testing.assert_array_equal(both.states[:n], dataset.states)
    s, u, f = r.apply(dataset.states, dataset.controls, dataset.forces)
    np.testing.assert_array_equal(both.states[n:], s)
    np.testing.assert_array_equal(both.controls[n:], u)
    np.testing.assert_array_equal(both.forces[n:], f)
    cfg = TrainConfig(hidden=(8,), steps_per_epoch=5, max_epochs=2, batch_size=32)
    plain = na.train(pendulum, dataset, cfg)
    mirrored = na.train(pendulum, dataset, dataclasses.replace(cfg, mirror=True))
    assert all(math.isfinite(h["val_loss"]) for h in mirrored.history)
    # the validation set holds the images too, so the same network scores differently on it
    assert mirrored.history[0]["val_loss"] != plain.history[0]["val_loss"]


def test_mirror_is_refused_for_a_model_without_a_symmetry(tmp_path):
    truck = na.models.make("truck")
    assert truck.reflection() is None
    path = na.data.generate(truck, tmp_path / "t.h5", trajectories=16, steps=3, seed=0, chunk=16)
    data = na.data.load_dataset(path, truck)
    with pytest.raises(ConfigError, match="no mirror symmetry"):
        na.train(truck, data, TrainConfig(hidden=(8,), mirror=True, max_epochs=1))
