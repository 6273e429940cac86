"""The uncertainty model: its noisy step against the chain, the envelope against its data,
the predicted error's ranking oracle, storage and its refusals, and the CLI."""

from __future__ import annotations

import dataclasses
import itertools
import json
import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from test_cli import _after, _kill_when, cli, ok_json, one_line_error

import neuroanimator as na
from neuroanimator.emulator.uncertainty import UncertaintyConfig, _residuals, fit_uncertainty
from neuroanimator.errors import ConfigError, EmulatorError
from neuroanimator.evaluate import evaluate, roc_auc

SMALL = UncertaintyConfig(max_steps=400, eval_every=100, members=4)


@pytest.fixture(scope="module")
def heldout(pendulum):
    """Pendulum teacher data from a seed the session's emulator was not trained on."""
    rng = np.random.default_rng(77)
    s0 = pendulum.sample_states(rng, 48)
    u, f = pendulum.sample_controls(rng, 48, 8), pendulum.sample_forces(rng, 48, 8)
    return na.data.Dataset(pendulum.spec, {"seed": 77}, pendulum.simulate(s0, u, f), u, f)


@pytest.fixture(scope="module")
def fitted(trained, heldout):
    return fit_uncertainty(trained.emulator, heldout, SMALL)


def test_noisy_step_without_noise_is_the_step(fitted, heldout):
    s, u, f = (
        jnp.asarray(a, jnp.float32)
        for a in (heldout.states[0, 0], heldout.controls[0, 0], heldout.forces[0, 0])
    )
    np.testing.assert_allclose(
        np.asarray(fitted.noisy_step(s, u, f, jnp.zeros_like(s))),
        np.asarray(fitted.step(s, u, f)),
        rtol=1e-6,
        atol=1e-6,
    )
    sig = np.asarray(fitted.uncertainty.sigma(fitted.inputs(s, u, f)[0]))
    assert sig.shape == (6,) and np.all(sig > 0)


def test_uncertain_rollout_is_the_rollout_with_predictions(fitted, heldout):
    s0, u, f = heldout.states[:5, 0], heldout.controls[:5], heldout.forces[:5]
    r = fitted.rollout(s0, u, f, uncertainty=True, members=4, seed=1)
    np.testing.assert_allclose(r.states, fitted.rollout(s0, u, f), rtol=1e-5, atol=1e-5)
    assert r.predicted_error.shape == (5, 9) and r.envelope.shape == (5, 8)
    assert np.all(r.predicted_error[:, 0] == 0) and np.all(r.predicted_error[:, 1:] > 0)
    # seeded: the same draws give the same prediction, others another
    again = fitted.rollout(s0, u, f, uncertainty=True, members=4, seed=1)
    np.testing.assert_array_equal(again.predicted_error, r.predicted_error)
    other = fitted.rollout(s0, u, f, uncertainty=True, members=4, seed=2)
    assert not np.array_equal(other.predicted_error, r.predicted_error)
    # a ten times smaller error model predicts about a ten times smaller error
    unc = fitted.uncertainty
    small = dataclasses.replace(fitted, uncertainty=dataclasses.replace(unc, scale=unc.scale / 10))
    rs = small.rollout(s0, u, f, uncertainty=True, members=4, seed=1)
    ratio = np.median(r.predicted_error[:, 1:] / rs.predicted_error[:, 1:])
    assert 7 < ratio < 13


def test_envelope_holds_its_data_and_flags_what_lies_beyond(fitted, heldout):
    x, _ = _residuals(fitted, heldout)
    env = np.asarray(jax.vmap(fitted.uncertainty.envelope)(jnp.asarray(x, jnp.float32)))
    # every input the envelope was fitted on is inside, the farthest on its edge
    assert 0.99 < env.max() <= 1.0 + 1e-5
    s0, u, f = heldout.states[:4, 0].copy(), heldout.controls[:4], heldout.forces[:4]
    s0[:, 3:] = 60.0  # joint speeds far beyond any in the data (typical: 3-4 rad/s)
    r = fitted.rollout(s0, u, f, uncertainty=True, members=4, check_finite=False)
    assert np.all(r.envelope[:, 0] > 1.0)
    np.testing.assert_array_equal(r.left_envelope(), 0)


@pytest.mark.parametrize("backend", ["kernel", "xla"])
def test_one_step_envelope_on_the_compiled_handle(fitted, heldout, backend):
    """``compiled.envelope`` (the host kernel derived from ``step_envelope``, or XLA) is the
    score ``step_envelope`` gives, the controls clipped as the step clips them, its inputs
    checked as ``step``'s."""
    from neuroanimator.emulator import kernel
    from neuroanimator.emulator.uncertainty import step_envelope

    if backend == "kernel" and not kernel.enabled():
        pytest.skip("numba kernel turned off")
    c = fitted.compile(backend)
    ref = jax.jit(lambda s, u, f: step_envelope(fitted, s, u, f))
    s0 = heldout.states[:6, 0].copy()
    s0[0, 3:] = 60.0  # far outside
    for s, u, f in zip(s0, heldout.controls[:6, 0], heldout.forces[:6, 0], strict=True):
        want = float(ref(*(jnp.asarray(a, jnp.float32) for a in (s, u, f))))
        assert c.envelope(s, u, f) == pytest.approx(want, rel=2e-5)
    assert c.envelope(s0[0], heldout.controls[0, 0]) > 1.0 > c.envelope(s0[1], u)
    big = 5.0 * np.ones(3)
    assert c.envelope(s0[1], big) == pytest.approx(c.envelope(s0[1], np.ones(3)), rel=1e-6)
    with pytest.raises(na.ModelError, match="one step takes"):
        c.envelope(s0[1, :4], u)
    with pytest.raises(na.ModelError, match="NaN or inf"):
        c.envelope(np.full(6, np.nan), u)


def test_without_an_uncertainty_model_is_a_clear_error(trained, heldout):
    with pytest.raises(ConfigError, match="no uncertainty model"):
        trained.emulator.compile().envelope(heldout.states[0, 0], heldout.controls[0, 0])
    with pytest.raises(ConfigError, match="no uncertainty model"):
        trained.emulator.rollout(heldout.states[:1, 0], heldout.controls[:1], uncertainty=True)


def test_roc_auc_against_counting_pairs():
    rng = np.random.default_rng(0)
    score = np.round(rng.normal(size=40), 1)  # ties
    label = rng.random(40) < 0.4
    pairs = [(p, n) for p, n in itertools.product(score[label], score[~label])]
    want = np.mean([1.0 if p > n else 0.5 if p == n else 0.0 for p, n in pairs])
    assert roc_auc(score, label) == pytest.approx(want, abs=1e-12)
    assert roc_auc(score, np.ones(40, bool)) is None
    assert roc_auc(label.astype(float), label) == 1.0


def test_saved_and_loaded_alike_and_refused_when_corrupt(fitted, heldout, tmp_path):
    path = na.save(fitted, tmp_path / "E")
    back = na.load(path)
    s0, u, f = heldout.states[:3, 0], heldout.controls[:3], heldout.forces[:3]
    a = fitted.rollout(s0, u, f, uncertainty=True, members=4)
    b = back.rollout(s0, u, f, uncertainty=True, members=4)
    np.testing.assert_array_equal(a.predicted_error, b.predicted_error)
    np.testing.assert_array_equal(a.envelope, b.envelope)

    def tampered(name, value):
        d = tmp_path / name
        shutil.copytree(path, d)
        with np.load(d / "weights.npz") as z:
            arrays = {k: z[k] for k in z.files}
        arrays.update(value)
        np.savez(d / "weights.npz", **arrays)
        return d

    bad = tampered("nan", {"u_whiten": np.full_like(np.asarray(fitted.uncertainty.whiten), np.nan)})
    with pytest.raises(EmulatorError, match="non-finite values in u_whiten"):
        na.load(bad)
    with pytest.raises(EmulatorError, match="uncertainty array 'center' of shape"):
        na.load(tampered("shape", {"u_center": np.zeros(3, np.float32)}))
    with pytest.raises(EmulatorError, match="must be positive"):
        na.load(tampered("neg", {"u_scale": np.float32(-1.0)}))


@pytest.mark.parametrize(
    "desc",
    [
        "not an object",
        {"normalizer": {"mean": [0.0], "std": [1.0]}},  # no hidden
        {"hidden": [10**9, 32], "normalizer": None},  # a huge declared width
        {"hidden": "32,32", "normalizer": {}},
        {"hidden": [32, 32], "normalizer": {"mean": [0.0], "std": [1.0]}},  # wrong size
    ],
)
def test_hostile_uncertainty_descriptions_are_refused(fitted, tmp_path, desc):
    path = na.save(fitted, tmp_path / "E")
    meta = json.loads((path / "emulator.json").read_text())
    meta["uncertainty"] = desc
    (path / "emulator.json").write_text(json.dumps(meta))
    with pytest.raises(EmulatorError):
        na.load(path)


def test_training_on_drops_a_stale_uncertainty_model(fitted, dataset, pendulum):
    cfg = dataclasses.replace(na.TrainConfig(), max_epochs=1, steps_per_epoch=2, batch_size=8)
    res = na.train(pendulum, dataset, cfg, init=fitted)
    assert res.emulator.uncertainty is None


def test_evaluate_refuses_the_seed_of_the_uncertainty_data(fitted):
    from neuroanimator.errors import NeuroAnimatorError

    assert fitted.metadata["uncertainty"]["data_seed"] == 77
    with pytest.raises(NeuroAnimatorError, match="seed 77 generated the uncertainty data"):
        evaluate(fitted, n_trajectories=4, seed=77)


def test_evaluate_reports_the_ranking(fitted):
    res = evaluate(fitted, n_trajectories=12, horizons_s=(0.2, 0.4), uncertainty=True)
    un = res["uncertainty"]
    assert un["n_trajectories"] == 12 and un["seed_outside"] == res["seed"] + 2
    for name in ("typical", "outside", "all"):
        for a in un[name]["auc"]:
            assert a is None or 0.0 <= a <= 1.0
        assert all(p > 0 for p in un[name]["predicted_median"])
        assert 0.0 <= un[name]["left_envelope_fraction"] <= 1.0
    assert "twice the typical speed" in un["outside_starts"]


def test_cli_fits_warns_and_refuses_training_data(emulator_dir, dataset_path, tmp_path, pendulum):
    """`uncertainty` fits and saves; `emulate` then warns for starts beyond the data; data
    generated with the training seed is refused in one line."""
    work = tmp_path
    shutil.copytree(emulator_dir, work / "EMU")
    r = cli("generate", "pendulum", "--out", "H.h5", "--trajectories", 16, "--steps", 6,
            "--seed", 99, "--json", cwd=work)  # fmt: skip
    ok_json(r)
    before = (work / "EMU" / "emulator.json").read_text()
    refused = cli("uncertainty", "EMU", "--data", dataset_path, cwd=work)
    assert "seed 3" in one_line_error(refused)
    assert (work / "EMU" / "emulator.json").read_text() == before
    # killed midway (SIGKILL): the emulator in place is the previous one, whole
    long = ("uncertainty", "EMU", "--data", "H.h5", "--max-steps", 10**6, "--patience", 10**6)
    assert _kill_when(long, work, _after(6.0))
    assert (work / "EMU" / "emulator.json").read_text() == before
    assert na.load(work / "EMU").uncertainty is None
    res = ok_json(
        cli("uncertainty", "EMU", "--data", "H.h5", "--max-steps", 200, "--json", cwd=work)
    )
    assert res["trajectories"] == 16 and res["data_seed"] == 99 and res["scale"] > 0
    meta = json.loads((work / "EMU" / "emulator.json").read_text())
    assert meta["training"]["uncertainty"]["command"].startswith("neuroanimator uncertainty EMU")
    args = ("emulate", "EMU", "--out", "o.npz", "--batch", 8, "--seconds", 1)
    r = cli(*args, "--starts", "outside", "--json", cwd=work)
    res = ok_json(r)
    with np.load(work / "o.npz") as z:
        assert z["predicted_error"].shape == (8, res["super_steps"] + 1)
        assert z["envelope"].shape == (8, res["super_steps"])
        left = int((z["envelope"] > 1).any(axis=1).sum())
    assert res["left_envelope"] == left
    assert left > 0  # twice the speed, an envelope of 16 trajectories: some rollouts leave it
    # the warning goes to stderr, beside the JSON on stdout
    assert "leave the emulator's training envelope" in r.stderr
