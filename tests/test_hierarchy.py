"""Hierarchical networks: the tree's composition against a hand-written oracle, its checks,
the dolphin's segment groups, training, the save/load round trip and the rollout paths."""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import neuroanimator as na
from neuroanimator.data import Dataset
from neuroanimator.emulator import batch_rollout, fold, rollout_jax
from neuroanimator.emulator.networks import MLP, Hierarchy, check_groups
from neuroanimator.errors import ConfigError
from neuroanimator.models.dolphin import Dolphin

GROUPS = [
    {"name": "root", "parent": -1, "inputs": [0, 1, 2, 3, 4], "outputs": [1, 3], "latent": 2},
    {"name": "a", "parent": 0, "inputs": [0, 1], "outputs": [0, 4]},
    {"name": "b", "parent": 0, "inputs": [2, 4], "outputs": [2], "hidden": [3]},
]


def test_hierarchy_composes_its_subnetworks():
    net = Hierarchy(GROUPS, 5, 5, hidden=(6,), activation="tanh", key=jax.random.key(0))
    # give the output layers and skips non-zero weights so every path matters
    leaves, tree = jax.tree_util.tree_flatten(net)
    keys = jax.random.split(jax.random.key(1), len(leaves))
    net = jax.tree_util.tree_unflatten(
        tree, [jax.random.normal(k, x.shape) for k, x in zip(keys, leaves, strict=True)]
    )
    z = jnp.arange(5.0) / 5 - 0.3
    root, a, b = net.nets
    assert [n.hidden for n in net.nets] == [(6,), (6,), (3,)]
    assert root.weights[0].shape[1] == 5 and a.weights[0].shape[1] == 2 + 4
    r = root(z)  # (2 outputs + 2 latent,)
    ya = a(jnp.concatenate([z[jnp.array([0, 1])], r]))
    yb = b(jnp.concatenate([z[jnp.array([2, 4])], r]))
    want = jnp.array([ya[0], r[0], yb[0], r[1], ya[1]])
    np.testing.assert_allclose(net(z), want, rtol=1e-6)
    assert net.n_params == sum(n.n_params for n in net.nets)
    assert isinstance(root, MLP) and net.groups[2]["hidden"] == [3]


@pytest.mark.parametrize(
    "groups",
    [
        [],
        [dict(GROUPS[0], parent=0)] + GROUPS[1:],  # the root has a parent
        GROUPS[:1] + [dict(GROUPS[1], parent=2)] + GROUPS[2:],  # parent after the child
        GROUPS[:2],  # output 2 not produced
        GROUPS[:2] + [dict(GROUPS[2], outputs=[2, 4])],  # output 4 produced twice
        GROUPS[:2] + [dict(GROUPS[2], inputs=[7])],  # input out of range
    ],
)
def test_invalid_trees_are_refused(groups):
    with pytest.raises(ConfigError):
        check_groups(groups, 5, 5)


@pytest.mark.parametrize("structure", ["suf", "sf", "su", "s"])
@pytest.mark.parametrize("refine", [1, 2])
def test_dolphin_groups_partition_the_state(structure, refine):
    t = Dolphin(refine=refine)
    N, sp = t.body.nnode, t.spec
    n_in = 6 * N + sp.ncontrol * ("u" in structure) + sp.nforce * ("f" in structure)
    groups = t.hierarchy_groups(structure, latent=4)
    check_groups(groups, n_in, 6 * N)
    assert [g["name"] for g in groups] == ["body", "head", "rear", "tail"]
    segs = t.segments()
    assert sorted(np.concatenate(segs).tolist()) == list(range(N))
    # each child sees its own segment's positions and velocities, and the controls
    for g, seg in zip(groups[1:], (segs[0], segs[2], segs[3]), strict=True):
        own = {3 * n for n in seg} | {3 * N + 3 * n for n in seg}
        assert own <= set(g["inputs"])
        if "u" in structure:
            assert set(range(6 * N, 6 * N + sp.ncontrol)) <= set(g["inputs"])


@pytest.fixture(scope="module")
def dolphin_run():
    """A tiny hierarchy trained on synthetic dolphin trajectories (sampled states drifting at
    their own velocities: consistent data without compiling the teacher's simulator)."""
    t = na.models.make("dolphin")
    rng = np.random.default_rng(5)
    B, T, N = 8, 3, t.body.nnode
    s0 = t.sample_states(rng, B)
    drift = np.concatenate([s0[:, 3 * N :] * t.spec.dt_super, np.zeros((B, 3 * N))], axis=1)
    states = s0[:, None] + np.arange(T + 1)[None, :, None] * drift[:, None]
    ds = Dataset(t.spec, {}, states, t.sample_controls(rng, B, T), t.sample_forces(rng, B, T))
    cfg = na.TrainConfig(
        hidden=(8,), network="hierarchy", latent=4, steps_per_epoch=5, max_epochs=2
    )
    res = na.train(t, ds, cfg)
    return t, ds, res


def test_continuing_a_hierarchy_records_its_network(dolphin_run):
    emu = dolphin_run[2].emulator
    cfg = na.TrainConfig(unroll=2).continuing(emu)
    assert (cfg.network, cfg.hidden, cfg.latent, cfg.skip) == ("hierarchy", (8,), 4, True)


def test_hierarchy_trains_saves_and_loads(dolphin_run, tmp_path):
    t, ds, res = dolphin_run
    emu = res.emulator
    assert isinstance(emu.net, Hierarchy) and len(res.history) == 2
    assert np.isfinite(res.best_val)
    out = na.save(emu, tmp_path / "emu")
    meta = json.loads((out / "emulator.json").read_text())
    assert meta["network"]["kind"] == "hierarchy"
    assert [g["name"] for g in meta["network"]["groups"]] == ["body", "head", "rear", "tail"]
    assert meta["network"]["n_params"] == emu.net.n_params
    with np.load(out / "weights.npz", allow_pickle=False) as z:
        assert "n3_w1" in z.files and "n0_skip" in z.files
    back = na.load(out)
    assert isinstance(back.net, Hierarchy)
    s0, u, f = ds.states[:2, 0], ds.controls[:2], ds.forces[:2]
    np.testing.assert_allclose(back.rollout(s0, u, f), emu.rollout(s0, u, f), rtol=0, atol=1e-5)


def test_hierarchy_rollout_paths_match_steps(dolphin_run):
    t, ds, res = dolphin_run
    emu = res.emulator
    assert fold(emu) is emu  # a hierarchy is not folded: its children read normalized outputs
    s0, u, f = (jnp.asarray(a[:2], jnp.float32) for a in (ds.states[:, 0], ds.controls, ds.forces))
    ref = np.asarray(jax.jit(batch_rollout)(emu, s0, u, f))
    step = jax.jit(jax.vmap(emu.step))
    s, loop = s0, [s0]
    for k in range(u.shape[1]):
        s = step(s, u[:, k], f[:, k])
        loop.append(s)
    loop = np.asarray(jnp.stack(loop, axis=1))
    np.testing.assert_allclose(ref, loop, rtol=1e-5, atol=1e-4)
    one = jax.jit(jax.vmap(lambda a, b, c: rollout_jax(emu, a, b, c)))(s0, u, f)
    np.testing.assert_allclose(np.asarray(one), loop, rtol=1e-5, atol=1e-4)
    host = emu.rollout(ds.states[:2, 0], ds.controls[:2], ds.forces[:2])
    np.testing.assert_allclose(host, loop, atol=1e-4)
    compiled = emu.compile()  # the host kernel at this batch
    # its float32 rounding differs from XLA's (a rational tanh within 5e-7, sums reordered),
    # and 12 super steps of a random hierarchy amplify that a little
    np.testing.assert_allclose(
        compiled.rollout(ds.states[:2, 0], ds.controls[:2], ds.forces[:2]), host, atol=5e-4
    )
    np.testing.assert_allclose(
        compiled.step(ds.states[0, 0], ds.controls[0, 0], ds.forces[0, 0]), loop[0, 1], atol=1e-4
    )


def test_corrupt_hierarchy_is_refused(dolphin_run, tmp_path):
    emu = dolphin_run[2].emulator
    out = na.save(emu, tmp_path / "emu")
    meta = json.loads((out / "emulator.json").read_text())
    meta["network"]["groups"][1]["outputs"] = meta["network"]["groups"][1]["outputs"][1:]
    (out / "emulator.json").write_text(json.dumps(meta))
    with pytest.raises(na.EmulatorError, match="cover"):
        na.load(out)


def test_hierarchy_needs_a_teacher_that_defines_it(pendulum, dataset):
    with pytest.raises(ConfigError, match="hierarchy_groups"):
        na.train(pendulum, dataset, na.TrainConfig(hidden=(4,), network="hierarchy"))
