"""Emulators: normalizers, structures, rollout paths against one another, gradients, storage."""

from __future__ import annotations

import dataclasses
import json
import os
import shutil

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import check_window_loss, dir_bytes, inputs, with_meta

import neuroanimator as na
from neuroanimator.emulator import (
    MLP,
    STRUCTURES,
    CompiledEmulator,
    Normalizer,
    TrainConfig,
    batch_rollout,
    fold,
    rollout_jax,
)
from neuroanimator.emulator.io import zoo_path
from neuroanimator.emulator.train import init_emulator

#: batch and length of the rollouts of random emulators (one shape, so compilations are shared)
RB, RT = 5, 7


# ---- normalizers -----------------------------------------------------------------------------
def test_normalizer_fit_standardizes_and_inverts():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(2000, 4)) * np.array([0.01, 1.0, 30.0, 5.0]) + np.array(
        [3.0, -2.0, 100.0, 0.0]
    )
    n = Normalizer.fit(x)
    z = np.asarray(n(jnp.asarray(x, jnp.float32)))
    np.testing.assert_allclose(z.mean(axis=0), 0.0, atol=1e-3)
    np.testing.assert_allclose(z.std(axis=0), 1.0, atol=1e-3)
    back = np.asarray(n.inverse(n(jnp.asarray(x, jnp.float32))))
    np.testing.assert_allclose(back, x, rtol=1e-5, atol=1e-4)
    # JSON round trip
    m = Normalizer.from_json(json.loads(json.dumps(n.to_json())))
    np.testing.assert_array_equal(np.asarray(m.mean), np.asarray(n.mean))
    np.testing.assert_array_equal(np.asarray(m.std), np.asarray(n.std))


def test_normalizer_constant_column_gets_unit_std():
    rng = np.random.default_rng(1)
    x = np.stack([rng.normal(size=100), np.full(100, 2.5)], axis=1)
    n = Normalizer.fit(x)
    assert float(n.std[1]) == 1.0
    assert float(n.mean[1]) == pytest.approx(2.5)
    z = np.asarray(n(jnp.asarray(x, jnp.float32)))
    assert np.all(np.isfinite(z)) and np.allclose(z[:, 1], 0.0)


def test_normalizer_leaves_a_spread_at_float_rounding_level_unscaled():
    """A component varying only at the level of float32 rounding of its size (like the truck's
    cosine of a tiny pitch: mean ~1, std 3e-6, or a sine near 0 with std 3.6e-6) is left as it
    is, not scaled up into noise the network would amplify; a small spread that is well above
    rounding, and a large one far from 0, are standardized."""
    rng = np.random.default_rng(3)
    cols = [
        100.0 + rng.normal(0, 5e-4, 500),  # floored by its mean alone (5e-6 of it)
        rng.normal(0, 3.6e-6, 500),  # floored: the absolute floor
        rng.normal(0, 2e-4, 500),  # kept
        1000.0 + rng.normal(0, 0.05, 500),  # kept: 5e-5 of its mean
    ]
    n = Normalizer.fit(np.stack(cols, axis=1))
    std = np.asarray(n.std)
    assert std[0] == 1.0 and std[1] == 1.0
    np.testing.assert_allclose(std[2:], [np.std(c) for c in cols[2:]], rtol=1e-5)


def test_normalizer_fits_over_leading_dims():
    rng = np.random.default_rng(2)
    x = rng.normal(size=(10, 20, 3)) * 4 + 1
    a, b = Normalizer.fit(x), Normalizer.fit(x.reshape(-1, 3))
    np.testing.assert_allclose(np.asarray(a.mean), np.asarray(b.mean), rtol=1e-6)
    np.testing.assert_allclose(np.asarray(a.std), np.asarray(b.std), rtol=1e-6)


# ---- structures and configuration ------------------------------------------------------------
@pytest.mark.parametrize("structure", list(STRUCTURES))
def test_structure_input_size(structure, pendulum, dataset):
    sp = pendulum.spec
    emu = init_emulator(
        pendulum, dataset, TrainConfig(hidden=(8,), structure=structure), key=jax.random.key(0)
    )
    nfeat = pendulum.features(np.zeros(sp.nstate)).shape[-1]
    want = nfeat + (sp.ncontrol if "u" in structure else 0) + (sp.nforce if "f" in structure else 0)
    assert emu.net.weights[0].shape == (8, want)
    assert emu.net.weights[-1].shape == (sp.nstate, 8)
    assert emu.in_norm.mean.shape == (want,) and emu.out_norm.mean.shape == (sp.nstate,)
    assert emu.structure == structure
    x, xs = emu.inputs(jnp.zeros(sp.nstate), jnp.zeros(sp.ncontrol), jnp.zeros(sp.nforce))
    assert x.shape == (want,) and xs.shape == (sp.nstate,)
    # the normalizers are fitted on the dataset's Δ-states: their mean is the mean Δ
    if getattr(emu, "delta", "plain") != "plain":
        return
    d = dataset.states[:, 1:] - dataset.states[:, :-1]
    np.testing.assert_allclose(
        np.asarray(emu.out_norm.mean), d.reshape(-1, sp.nstate).mean(0), rtol=1e-4, atol=1e-6
    )


def test_structure_without_controls_ignores_them(make_emulator, pendulum):
    s0, u, f = inputs(pendulum, RB, RT)
    emu = make_emulator("sf")
    np.testing.assert_array_equal(emu.rollout(s0, u, f), emu.rollout(s0, -u, f))
    assert not np.allclose(emu.rollout(s0, u, f), emu.rollout(s0, u, -f))
    emu = make_emulator("su")
    np.testing.assert_array_equal(emu.rollout(s0, u, f), emu.rollout(s0, u, 2 * f))
    assert not np.allclose(emu.rollout(s0, u, f), emu.rollout(s0, -u, f))


def test_unknown_choices_raise(pendulum, dataset):
    for cfg in (
        TrainConfig(structure="xyz"),
        TrainConfig(activation="nope"),
        TrainConfig(optimizer="rmsprop"),
        TrainConfig(hidden=(0,)),
        TrainConfig(unroll=0),
    ):
        with pytest.raises(ValueError):
            cfg.validate()
    with pytest.raises(ValueError):
        init_emulator(pendulum, dataset, TrainConfig(structure="xyz"), key=jax.random.key(0))
    with pytest.raises(ValueError):
        MLP(3, 2, (4,), "nope", key=jax.random.key(0))
    with pytest.raises(ValueError):
        na.train(pendulum, dataset, TrainConfig(optimizer="rmsprop"))


def test_continuing_config_records_the_init_network(pendulum, dataset):
    """A run continuing from an emulator keeps that emulator's network, so its recorded
    config names that network's settings, not the (ignored) defaults."""
    first = TrainConfig(hidden=(8, 6), activation="tanh", skip=False, delta="kinematic")
    emu = init_emulator(pendulum, dataset, first, key=jax.random.key(0))
    cfg = TrainConfig(unroll=4, learning_rate=1e-4).continuing(emu)
    assert (cfg.hidden, cfg.activation, cfg.skip, cfg.delta) == ((8, 6), "tanh", False, "kinematic")
    assert (cfg.structure, cfg.network, cfg.unroll, cfg.learning_rate) == ("suf", "mlp", 4, 1e-4)
    assert TrainConfig().continuing(None) == TrainConfig()


# ---- rollout ---------------------------------------------------------------------------------
def test_rollout_shapes_like_simulate(trained, pendulum):
    emu = trained.emulator
    s0, u, f = inputs(pendulum, 4, 6, seed=3)
    ref = pendulum.simulate(s0, u, f)
    out = emu.rollout(s0, u, f)
    assert isinstance(out, np.ndarray) and out.shape == ref.shape and out.dtype == np.float64
    np.testing.assert_allclose(out[:, 0], s0, rtol=1e-6, atol=1e-6)
    assert np.all(np.isfinite(out))
    # na.rollout is the same function; f defaults to zero forces
    np.testing.assert_array_equal(na.rollout(emu, s0, u, f), out)
    np.testing.assert_array_equal(emu.rollout(s0, u), emu.rollout(s0, u, np.zeros_like(f)))
    # points of an emulated trajectory, as in the public contract
    assert pendulum.points(out).shape == ref.shape[:2] + (3, 3)


def test_rollout_clips_controls_and_checks_inputs(make_emulator, pendulum):
    emu = make_emulator("suf")
    s0, u, f = inputs(pendulum, RB, RT)
    big = 4 * u
    np.testing.assert_array_equal(emu.rollout(s0, big, f), emu.rollout(s0, np.clip(big, -1, 1), f))
    with pytest.raises(na.ModelError):
        emu.rollout(s0[:, :3], u, f)
    with pytest.raises(na.ModelError):
        emu.rollout(s0, u[:1], f)
    bad = s0.copy()
    bad[0, 0] = np.nan
    with pytest.raises(na.ModelError):
        emu.rollout(bad, u, f)


def _loop(emu, s0, u, f):
    """The oracle: a Python loop over ``emu.step`` (batched with vmap), (B, T+1, S)."""
    step = jax.jit(jax.vmap(emu.step))
    s = jnp.asarray(s0, jnp.float32)
    out = [s]
    for t in range(u.shape[1]):
        s = step(s, jnp.asarray(u[:, t], jnp.float32), jnp.asarray(f[:, t], jnp.float32))
        out.append(s)
    return np.asarray(jnp.stack(out, axis=1))


def _agree(emu, s0, u, f):
    """fold(emu), batch_rollout, a vmap of rollout_jax and the compiled handle all equal the
    Python loop over the unfolded chain; returns the loop's states."""
    args = [jnp.asarray(a, jnp.float32) for a in (s0, u, f)]
    folded = fold(emu)
    assert folded.in_norm is None and folded.out_norm is None
    loop = _loop(emu, s0, u, f)
    # the random network really moves the state (the comparison is not between constants)
    assert np.max(np.abs(loop[:, -1] - loop[:, 0])) > 0.1
    scale = 1e-4 * max(1.0, float(np.max(np.abs(loop))))
    ref = np.asarray(jax.jit(batch_rollout)(emu, *args))
    fast = np.asarray(jax.jit(batch_rollout)(folded, *args))
    one = np.asarray(jax.jit(jax.vmap(lambda a, b, c: rollout_jax(emu, a, b, c)))(*args))
    compiled = np.asarray(emu.compile().rollout_arrays(*args))
    assert fast.shape == ref.shape == loop.shape == compiled.shape == (len(s0), u.shape[1] + 1, 6)
    for got in (ref, fast, one, compiled):
        np.testing.assert_allclose(got, loop, rtol=1e-4, atol=scale)
    # the folded chain step by step is the same chain
    np.testing.assert_allclose(_loop(folded, s0, u, f), loop, rtol=1e-4, atol=scale)
    # the host APIs take the same path
    np.testing.assert_allclose(emu.rollout(s0, u, f), compiled, rtol=1e-5, atol=scale)
    return loop


# batch 1 and 5 take the unrolled loop, 20 the rolled one; every structure is covered
@pytest.mark.parametrize(
    "structure,batch", [("suf", 1), ("suf", RB), ("suf", 20), ("sf", RB), ("su", 1), ("s", RB)]
)
def test_folded_rollout_matches_the_chain(make_emulator, pendulum, structure, batch):
    s0, u, f = inputs(pendulum, batch, RT, seed=batch)
    _agree(make_emulator(structure), s0, np.clip(u, -1, 1), f)


HAS_DELTA = "delta" in {f.name for f in dataclasses.fields(TrainConfig)}


@pytest.mark.skipif(not HAS_DELTA, reason="no Δ operators in this version")
def test_kinematic_delta_folded_matches_loop_and_round_trips(make_emulator, pendulum, tmp_path):
    from neuroanimator.emulator.transforms import make_delta

    op = make_delta("kinematic", pendulum)
    rng = np.random.default_rng(0)
    xs, d = (jnp.asarray(rng.normal(size=6), jnp.float32) for _ in range(2))
    np.testing.assert_allclose(
        np.asarray(op.apply(xs, op.residual(xs, d))), np.asarray(d), atol=1e-6
    )
    assert not np.allclose(np.asarray(op.apply(xs, d)), np.asarray(d))
    emu = make_emulator("suf", delta="kinematic")
    assert emu.delta == "kinematic"
    s0, u, f = inputs(pendulum, RB, RT, seed=6)
    loop = _agree(emu, s0, np.clip(u, -1, 1), f)
    plain = make_emulator("suf")  # same network and key, other operator: other motion
    assert not np.allclose(_loop(plain, s0, u, f), loop, atol=1e-3)
    na.save(emu, tmp_path / "K")
    back = na.load(tmp_path / "K")
    assert back.delta == "kinematic"
    np.testing.assert_array_equal(back.rollout(s0, u, f), emu.rollout(s0, u, f))
    with pytest.raises(ValueError):
        TrainConfig(delta="bogus").validate()


@pytest.mark.parametrize("hidden", [(8, 6), ()])
def test_folded_rollout_other_depths(make_emulator, pendulum, hidden):
    emu = make_emulator("suf", hidden=hidden, seed=4, activation="tanh")
    s0, u, f = inputs(pendulum, RB, RT, seed=4)
    _agree(emu, s0, np.clip(u, -1, 1), f)
    # without a skip path too
    noskip = eqx.tree_at(lambda e: e.net.skip, emu, None, is_leaf=lambda x: x is None)
    assert fold(noskip).net.skip is None
    _agree(noskip, s0, np.clip(u, -1, 1), f)


def test_fold_is_idempotent_and_a_folded_emulator_is_not_saved(make_emulator, tmp_path):
    folded = fold(make_emulator("suf"))
    assert fold(folded) is folded
    with pytest.raises(na.EmulatorError, match="fold"):
        na.save(folded, tmp_path / "F")
    assert not (tmp_path / "F").exists()


def test_compiled_emulator_is_the_emulators_own(make_emulator, pendulum):
    a, b = make_emulator("suf"), make_emulator("suf", seed=11)
    s0, u, f = inputs(pendulum, RB, RT)
    ca, cb = a.compile(), b.compile()
    assert isinstance(ca, CompiledEmulator) and ca.emulator is a
    ra, rb = ca.rollout(s0, u, f), cb.rollout(s0, u, f)
    assert ra.dtype == np.float64 and ra.shape == (RB, RT + 1, 6)
    assert not np.allclose(ra, rb)
    np.testing.assert_allclose(ra, a.rollout(s0, u, f), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(rb, b.rollout(s0, u, f), rtol=1e-5, atol=1e-5)
    # the host API's checks and clipping, as Emulator.rollout's
    np.testing.assert_array_equal(
        ca.rollout(s0, 4 * u, f), ca.rollout(s0, np.clip(4 * u, -1, 1), f)
    )
    np.testing.assert_array_equal(ca.rollout(s0, u), ca.rollout(s0, u, np.zeros_like(f)))
    with pytest.raises(na.ModelError):
        ca.rollout(s0[:, :3], u, f)
    # one super step of one sample is rollout_jax's first step
    uc = np.clip(u, -1, 1)
    for i in range(RB):
        one = ca.step(s0[i], uc[i, 0], f[i, 0])
        assert one.dtype == np.float64 and one.shape == (6,)
        ref = rollout_jax(a, *(jnp.asarray(x, jnp.float32) for x in (s0[i], uc[i, :1], f[i, :1])))
        np.testing.assert_allclose(one, np.asarray(ref[1]), rtol=1e-5, atol=1e-5)
    big = 4 * u[0, 0]
    np.testing.assert_array_equal(
        ca.step(s0[0], big), ca.step(s0[0], np.clip(big, -1, 1), np.zeros_like(f[0, 0]))
    )
    with pytest.raises(na.ModelError):
        ca.step(s0[0, :3], u[0, 0])


def test_rollout_jax_t0_holds_the_state_then_rolls_out(make_emulator, pendulum):
    emu = make_emulator("suf")
    s0, u, f = (jnp.asarray(a[0], jnp.float32) for a in inputs(pendulum, 1, RT, seed=2))
    u = jnp.clip(u, -1, 1)
    ref = rollout_jax(emu, s0, u, f)
    np.testing.assert_allclose(rollout_jax(emu, s0, u, f, t0=0), ref, atol=1e-6)
    held_fn = jax.jit(lambda t0: rollout_jax(emu, s0, u, f, t0=t0))  # t0 traced
    for k in (1, 3, RT):
        held = held_fn(k)
        assert held.shape == (RT + 1, 6)
        np.testing.assert_array_equal(held[: k + 1], np.broadcast_to(s0, (k + 1, 6)))
        np.testing.assert_allclose(
            held[k:], rollout_jax(emu, s0, u[k:], f[k:]), rtol=1e-5, atol=1e-5
        )


def test_rollout_jax_is_differentiable(make_emulator, pendulum):
    emu = make_emulator("suf")
    s0, u, f = inputs(pendulum, 1, 5, seed=8)
    s0, u, f = (jnp.asarray(a[0], jnp.float32) for a in (s0, u, f))

    def loss(uu):
        traj = rollout_jax(emu, s0, uu, f)
        return jnp.sum(jnp.sin(traj[-1, :3])) + 0.1 * jnp.sum(traj[-1, 3:])

    g = np.asarray(jax.grad(loss)(u))
    assert g.shape == u.shape and np.all(np.isfinite(g))
    assert np.max(np.abs(g)) > 1e-3
    t, j = np.unravel_index(np.argmax(np.abs(g[:-1])), g[:-1].shape)  # not the last step only
    eps = 1e-2
    up, dn = u.at[t, j].add(eps), u.at[t, j].add(-eps)
    fd = (float(loss(up)) - float(loss(dn))) / (2 * eps)
    assert fd == pytest.approx(float(g[t, j]), rel=1e-2, abs=1e-3)
    # the last control cannot affect the final state through more than one step: still finite
    # and the gradient w.r.t. the initial state exists too
    gs = jax.grad(lambda s: jnp.sum(rollout_jax(emu, s, u, f)[-1]))(s0)
    assert np.all(np.isfinite(np.asarray(gs)))


def test_window_loss_is_the_step_by_step_loss(make_emulator, dataset):
    """The training loss through rollout_jax equals the loss accumulated step by step."""
    check_window_loss(make_emulator("suf"), dataset)


# ---- storage ---------------------------------------------------------------------------------
def test_save_load_round_trip(trained, pendulum, tmp_path):
    emu = with_meta(trained.emulator, data_seed=3, note="round trip", nested={"a": [1, 2]})
    path = na.save(emu, tmp_path / "E")
    assert (path / "emulator.json").is_file() and (path / "weights.npz").is_file()
    meta = json.loads((path / "emulator.json").read_text())
    assert meta["model"] == "pendulum" and meta["structure"] == emu.structure
    assert meta["network"]["hidden"] == list(emu.net.hidden)
    assert meta["super_step_s"] == pytest.approx(pendulum.spec.dt_super)
    assert "jax" in meta["versions"] and "mujoco" in meta["versions"]
    with np.load(path / "weights.npz", allow_pickle=False) as z:
        assert all(z[k].dtype != object for k in z.files)
    back = na.load(path)
    assert back.metadata == emu.metadata
    assert back.structure == emu.structure and back.net.activation == emu.net.activation
    for a, b in zip(
        back.net.weights + back.net.biases, emu.net.weights + emu.net.biases, strict=True
    ):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    s0, u, f = inputs(pendulum, 3, 5, seed=1)
    np.testing.assert_array_equal(back.rollout(s0, u, f), emu.rollout(s0, u, f))
    # saving over an existing emulator replaces it
    other = with_meta(trained.emulator, note="second")
    na.save(other, path)
    assert na.load(path).metadata == other.metadata
    assert sorted(p.name for p in tmp_path.iterdir()) == ["E"]  # no temporary leftovers


def test_with_metadata(trained):
    emu = trained.emulator.with_metadata(data_seed=5, note="x")
    assert emu.metadata["data_seed"] == 5 and emu.metadata["note"] == "x"
    emu2 = emu.with_metadata(note="y")
    assert emu2.metadata == {**emu.metadata, "note": "y"}
    assert trained.emulator.metadata.get("note") is None  # the original is unchanged


def test_save_load_no_skip_random(make_emulator, pendulum, tmp_path):
    emu = make_emulator("suf", hidden=(8, 6), seed=4, activation="tanh")
    emu = eqx.tree_at(lambda e: e.net.skip, emu, None, is_leaf=lambda x: x is None)
    na.save(emu, tmp_path / "R")
    back = na.load(tmp_path / "R")
    assert back.net.skip is None and back.net.hidden == (8, 6)
    s0, u, f = inputs(pendulum, RB, RT)
    np.testing.assert_array_equal(back.rollout(s0, u, f), emu.rollout(s0, u, f))


@pytest.fixture
def saved(emulator_dir, tmp_path):
    p = tmp_path / "E"
    shutil.copytree(emulator_dir, p)
    return p


def test_load_missing_directory(tmp_path):
    with pytest.raises(na.EmulatorError):
        na.load(tmp_path / "nothing")
    with pytest.raises(na.EmulatorError):
        na.load("no-such-shipped-model")


def test_load_missing_json(saved):
    (saved / "emulator.json").unlink()
    with pytest.raises(na.EmulatorError):
        na.load(saved)


def test_load_truncated_json(saved):
    text = (saved / "emulator.json").read_text()
    (saved / "emulator.json").write_text(text[: len(text) // 2])
    with pytest.raises(na.EmulatorError):
        na.load(saved)


def test_load_json_not_an_emulator(saved):
    (saved / "emulator.json").write_text('{"hello": 1}')
    with pytest.raises(na.EmulatorError):
        na.load(saved)
    (saved / "emulator.json").write_text("[1, 2]")
    with pytest.raises(na.EmulatorError):
        na.load(saved)


def test_load_json_missing_key(saved):
    meta = json.loads((saved / "emulator.json").read_text())
    del meta["normalizers"]
    (saved / "emulator.json").write_text(json.dumps(meta))
    with pytest.raises(na.EmulatorError):
        na.load(saved)


def test_load_missing_weights(saved):
    (saved / "weights.npz").unlink()
    with pytest.raises(na.EmulatorError):
        na.load(saved)


def test_load_wrong_shaped_weights(saved):
    with np.load(saved / "weights.npz", allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    good = dict(arrays)
    arrays["w0"] = np.concatenate([arrays["w0"], arrays["w0"][:, :1]], axis=1)
    np.savez(saved / "weights.npz", **arrays)
    with pytest.raises(na.EmulatorError, match="array of shape"):
        na.load(saved)
    if "skip" in good:
        np.savez(saved / "weights.npz", **{**good, "skip": good["skip"][:, :-1]})
        with pytest.raises(na.EmulatorError, match="skip weights of shape"):
            na.load(saved)


def test_load_refuses_a_network_the_encoding_does_not_feed(saved):
    """Weights and description agree with each other but not with the teacher's encoding."""
    with np.load(saved / "weights.npz", allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    meta = json.loads((saved / "emulator.json").read_text())
    n_in = meta["network"]["n_in"] + 1
    meta["network"]["n_in"] = n_in
    arrays["w0"] = np.zeros((arrays["w0"].shape[0], n_in), np.float32)
    if "skip" in arrays:
        arrays["skip"] = np.zeros((arrays["skip"].shape[0], n_in), np.float32)
    norm = meta["normalizers"]["input"]
    norm.update({k: list(norm[k]) + [norm[k][-1]] for k in ("mean", "std")})
    (saved / "emulator.json").write_text(json.dumps(meta))
    np.savez(saved / "weights.npz", **arrays)
    with pytest.raises(na.EmulatorError, match="the model's encoding gives"):
        na.load(saved)


def test_load_refuses_another_encoding_version(saved):
    """An emulator records its teacher's encoding version; a file without one is version 1;
    a network trained on another version of the encoding is refused, not misread."""
    meta = json.loads((saved / "emulator.json").read_text())
    assert meta["encoding_version"] == na.load(saved).teacher.encoding_version == 1
    del meta["encoding_version"]
    (saved / "emulator.json").write_text(json.dumps(meta))
    na.load(saved)
    meta["encoding_version"] = 2
    (saved / "emulator.json").write_text(json.dumps(meta))
    with pytest.raises(na.EmulatorError, match="version 2 of the pendulum network encoding"):
        na.load(saved)


def test_load_weights_missing_array(saved):
    with np.load(saved / "weights.npz", allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files if k != "b0"}
    np.savez(saved / "weights.npz", **arrays)
    with pytest.raises(na.EmulatorError):
        na.load(saved)


def test_load_pickled_weights_refused(saved):
    with np.load(saved / "weights.npz", allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["w0"] = np.array([object()], dtype=object)
    np.savez(saved / "weights.npz", **arrays)
    with pytest.raises(na.EmulatorError):
        na.load(saved)


def test_load_truncated_weights(saved):
    data = (saved / "weights.npz").read_bytes()
    (saved / "weights.npz").write_bytes(data[: len(data) // 2])
    with pytest.raises(na.EmulatorError):
        na.load(saved)


def test_load_wrong_normalizer_size(saved):
    meta = json.loads((saved / "emulator.json").read_text())
    meta["normalizers"]["input"]["mean"] = meta["normalizers"]["input"]["mean"][:-1]
    (saved / "emulator.json").write_text(json.dumps(meta))
    with pytest.raises(na.EmulatorError):
        na.load(saved)


def test_load_other_super_step_refused(saved):
    meta = json.loads((saved / "emulator.json").read_text())
    meta["spec"]["n"] = 2 * meta["spec"]["n"]
    (saved / "emulator.json").write_text(json.dumps(meta))
    with pytest.raises(na.EmulatorError):
        na.load(saved)


def test_load_unknown_model(saved):
    meta = json.loads((saved / "emulator.json").read_text())
    meta["model"] = "nope"
    (saved / "emulator.json").write_text(json.dumps(meta))
    with pytest.raises(na.EmulatorError):
        na.load(saved)


def test_failed_save_keeps_old_emulator(saved, trained, monkeypatch):
    before = dir_bytes(saved)
    old = na.load(saved)

    def boom(*a, **k):
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez", boom)
    with pytest.raises(OSError, match="disk full"):
        na.save(with_meta(trained.emulator, note="new"), saved)
    monkeypatch.undo()
    assert dir_bytes(saved) == before
    assert sorted(p.name for p in saved.parent.iterdir()) == ["E"]  # temporary dir cleaned up
    back = na.load(saved)
    assert back.metadata == old.metadata


def test_failed_json_write_keeps_old_emulator(saved, trained, monkeypatch):
    import pathlib

    before = dir_bytes(saved)
    real = pathlib.Path.write_text

    def boom(self, *a, **k):
        if self.name == "emulator.json":
            raise KeyboardInterrupt
        return real(self, *a, **k)

    monkeypatch.setattr(pathlib.Path, "write_text", boom)
    with pytest.raises(KeyboardInterrupt):
        na.save(with_meta(trained.emulator, note="new"), saved)
    monkeypatch.undo()
    assert dir_bytes(saved) == before
    assert sorted(p.name for p in saved.parent.iterdir()) == ["E"]


def test_load_shipped_pendulum(pendulum):
    if not (zoo_path("pendulum") / "emulator.json").is_file():
        pytest.skip("no shipped pendulum emulator yet")
    emu = na.load("pendulum")
    assert emu.spec.name == "pendulum"
    s0, u, f = inputs(pendulum, 2, 4)
    out = emu.rollout(s0, u, f)
    assert out.shape == (2, 5, 6) and np.all(np.isfinite(out))


def test_auto_backend_keeps_the_kernel_unless_xla_is_clearly_faster(make_emulator, pendulum):
    from neuroanimator.emulator import kernel

    if not kernel.enabled():
        pytest.skip("numba kernel turned off")
    emu = make_emulator("suf", hidden=(40, 24), activation="tanh", seed=3)
    s0, u, f = (np.ascontiguousarray(a, np.float32) for a in inputs(pendulum, 40, RT, seed=12))
    picks = {}
    for margin in (0.0, float("inf")):  # XLA never / always "clearly faster"
        c = emu.compile(kernel_max_batch=8)
        c.XLA_MARGIN = margin
        c.rollout_raw(s0, u, f)
        picks[margin] = c.backend_for(40)
    assert picks == {0.0: "kernel", float("inf"): "xla"}


@pytest.mark.parametrize("backend", ["kernel", "xla"])
def test_compiled_backends_agree(make_emulator, pendulum, backend, monkeypatch):
    """The host kernel and XLA run the same folded chain: same rollouts and steps, the same
    checks; ``auto`` takes the kernel at small batches, measures above ``kernel_max_batch``,
    and falls back to XLA when the kernel is switched off (what CI's fallback path runs)."""
    from neuroanimator.emulator import kernel

    if backend == "kernel" and not kernel.enabled():
        pytest.skip("numba kernel turned off")
    emu = make_emulator("suf", hidden=(40, 24), activation="tanh", seed=3)
    s0, u, f = inputs(pendulum, 40, RT, seed=12)
    ref = emu.rollout(s0, u, f)
    c = emu.compile(backend=backend)
    assert c.backend_for(1) == backend
    np.testing.assert_allclose(c.rollout(s0[:3], u[:3], f[:3]), ref[:3], rtol=1e-4, atol=1e-4)
    one = c.step(s0[0], u[0, 0], f[0, 0])  # unclipped controls: clipped inside
    np.testing.assert_allclose(one, ref[0, 1], rtol=1e-4, atol=1e-4)
    bad = s0[0].copy()
    bad[2] = np.nan
    with pytest.raises(na.ModelError, match="NaN"):
        c.step(bad, u[0, 0], f[0, 0])
    auto = emu.compile(kernel_max_batch=8)
    np.testing.assert_allclose(auto.rollout(s0, u, f), ref, rtol=1e-4, atol=1e-4)
    assert auto.backend_for(40) in ("kernel", "xla")  # measured on the first batch of 40
    monkeypatch.setenv("NEUROANIMATOR_KERNEL", "xla")
    off = emu.compile()
    assert off.backend_for(1) == "xla" and off.host_kernel() is None
    np.testing.assert_allclose(off.step(s0[0], u[0, 0], f[0, 0]), one, rtol=1e-4, atol=1e-4)
    with pytest.raises(na.NeuroAnimatorError):
        emu.compile(backend="kernel")
    with pytest.raises(na.NeuroAnimatorError):
        emu.compile(backend="gpu")


def test_non_finite_rollout_names_the_step(pendulum):
    """An emulator whose state overflows: every host rollout path stops with ModelError naming
    the super step, unless asked to keep the rollout; evaluate counts it as blown up."""
    emu = na.load("pendulum")
    bad = dataclasses.replace(
        emu, out_norm=dataclasses.replace(emu.out_norm, std=emu.out_norm.std * 1e37)
    )
    s0 = np.zeros((3, emu.spec.nstate))
    u = np.ones((3, 6, emu.spec.ncontrol))
    from neuroanimator.emulator import kernel

    paths = [bad.rollout, bad.compile("xla").rollout]
    paths += [bad.compile("kernel").rollout] if kernel.enabled() else []
    for fn in paths:
        with pytest.raises(na.ModelError, match=r"non-finite at super step \d+ \(.* s\) of sample"):
            fn(s0, u)
        assert not np.isfinite(fn(s0, u, check_finite=False)).all()
    res = na.evaluate(bad, n_trajectories=4, horizons_s=(0.5,))
    assert res["blowup_fraction"] == 1.0 and res["median"] == [np.inf]
    assert na.evaluate(emu, n_trajectories=4, horizons_s=(0.5,))["blowup_fraction"] == 0.0


def test_save_over_an_emulator_swaps_it_in_one_step(make_emulator, tmp_path, monkeypatch):
    """Saving over an existing emulator exchanges the directories atomically (Linux); where
    the exchange is not available, two renames, and either way nothing is left behind."""
    from neuroanimator import atomic

    a, b = make_emulator(), make_emulator(seed=1)
    path = tmp_path / "EMU"
    na.save(a, path)
    calls = []
    real = atomic._exchange
    monkeypatch.setattr(atomic, "_exchange", lambda x, y: calls.append((x, y)) or real(x, y))
    na.save(b, path)
    assert calls and calls[0][1] == path
    got = na.load(path)
    np.testing.assert_array_equal(np.asarray(got.net.weights[0]), np.asarray(b.net.weights[0]))
    assert [p.name for p in tmp_path.iterdir()] == ["EMU"]
    monkeypatch.setattr(atomic, "_RENAMEAT2", None)  # the fallback
    na.save(a, path)
    np.testing.assert_array_equal(
        np.asarray(na.load(path).net.weights[0]), np.asarray(a.net.weights[0])
    )
    assert [p.name for p in tmp_path.iterdir()] == ["EMU"]


def test_save_removes_what_a_killed_save_left(make_emulator, tmp_path):
    """A save killed midway leaves ``.EMU.tmp-PID-*`` (or ``.EMU.old-PID``) behind: the next
    save removes those of processes that no longer run, and no one else's."""
    path = tmp_path / "EMU"
    dead = 4_194_399  # above Linux's largest pid: no such process
    stale = [tmp_path / f".EMU.tmp-{dead}-x1", tmp_path / f".EMU.old-{dead}"]
    live = tmp_path / f".EMU.tmp-{os.getpid()}-inflight"
    other = tmp_path / ".EMU.notes"
    for d in (*stale, live, other):
        d.mkdir()
    na.save(make_emulator(), path)
    assert not any(d.exists() for d in stale)
    assert live.exists() and other.exists() and na.load(path) is not None
