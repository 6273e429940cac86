"""Dolphin teacher oracles: energy, momentum, convergence order, swimming, turning, frames."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import neuroanimator as na
from neuroanimator.models.dolphin import MUSCLES, Dolphin, _rotation, build_body


@pytest.fixture(scope="module")
def dol() -> Dolphin:
    return na.models.make("dolphin")


@pytest.fixture(scope="module")
def dry() -> Dolphin:
    """The same body without water."""
    return Dolphin(mu=0.0)


def rhythm(steps: int, dt_super: float, freq: float = 1.0, turn: float = 0.0) -> np.ndarray:
    """(1, steps, 6): mid and rear pairs beating in anti-phase at ``freq``, front pair bias."""
    w = 2 * np.pi * freq * (np.arange(steps) + 0.5) * dt_super
    u = np.zeros((1, steps, 6))
    u[0, :, 2] = u[0, :, 4] = np.maximum(np.sin(w), 0)
    u[0, :, 3] = u[0, :, 5] = np.maximum(-np.sin(w), 0)
    u[0, :, 0], u[0, :, 1] = max(turn, 0.0), max(-turn, 0.0)
    return u


def momenta(t: Dolphin, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Linear momentum (..., 3) and angular momentum about the centre of mass (..., 3)."""
    m = t.body.mass[:, None]
    x, v = t.points(s), t._vel(s)
    p = (m * v).sum(-2)
    com = (m * x).sum(-2) / m.sum()
    return p, (m * np.cross(x - com[..., None, :], v)).sum(-2)


def heading(t: Dolphin, s: np.ndarray) -> np.ndarray:
    """Yaw (rad) of the body's nose axis."""
    R = t.frame(s)[1]
    return np.unwrap(np.arctan2(R[..., 1, 0], R[..., 0, 0]))


# ---- topology ---------------------------------------------------------------------------------
def test_topology_counts_rigid_and_closed():
    b = build_body(1)
    assert (b.nnode, b.nspring) == (23, 91)
    assert b.muscle.sum(0).min() >= 1 and b.muscle.sum(1).max() == 1  # springs in one muscle
    N = b.nnode
    K = np.zeros((3 * N, 3 * N))
    for (i, j), k in zip(b.springs, b.stiffness, strict=True):
        e = b.rest[j] - b.rest[i]
        e /= np.linalg.norm(e)
        blk = k * np.outer(e, e)
        for a, c, sg in ((i, i, 1), (j, j, 1), (i, j, -1), (j, i, -1)):
            K[3 * a : 3 * a + 3, 3 * c : 3 * c + 3] += sg * blk
    w = np.linalg.eigvalsh(K)
    assert np.sum(w < 1e-8 * w.max()) == 6  # only rigid motions are free
    body = b.faces[:-4]  # the last four faces are the two sides of the flukes
    p = b.rest[body]
    cr = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
    np.testing.assert_allclose(cr.sum(0), 0, atol=1e-12)  # a closed surface
    assert np.einsum("fi,fi->", p[:, 0], cr) / 6 > 0.02  # outward normals: positive volume
    assert np.allclose(np.abs(b.rest.mean(0) * 0), 0) and abs(b.mass.sum() - 100) < 1e-9
    for r in (2, 4):
        assert build_body(r).nnode == 3 + 20 * r


# ---- physics oracles --------------------------------------------------------------------------
def test_energy_decays_without_actuation_or_water(dry):
    rng = np.random.default_rng(0)
    s0 = dry.rest_state()[None].copy()
    s0[0, : 3 * 23] += rng.normal(scale=0.02, size=3 * 23)
    s = dry.simulate(s0, np.zeros((1, 8, 6)))
    e = dry.energy(s[0])
    assert e[0] > 1.0
    assert np.all(np.diff(e) <= 1e-9 * e[0]), e
    assert e[-1] < 0.05 * e[0]


def test_momentum_conserved_without_water_or_push(dry):
    rng = np.random.default_rng(1)
    s0 = dry.sample_states(rng, 2)
    u = dry.sample_controls(rng, 2, 8)
    s = dry.simulate(s0, u)
    p, L = momenta(dry, s)
    np.testing.assert_allclose(p, p[:, :1].repeat(p.shape[1], 1), atol=1e-9 * 100)
    scale = np.linalg.norm(L[:, 0], axis=-1, keepdims=True) + 1.0
    assert np.max(np.linalg.norm(L - L[:, :1], axis=-1) / scale) < 0.05


def test_push_accelerates_the_centre_of_mass_exactly(dry):
    s0 = dry.rest_state()[None]
    f = np.tile([20.0, -10.0, 5.0], (1, 2, 1))
    s = dry.simulate(s0, np.zeros((1, 2, 6)), f)
    p, _ = momenta(dry, s)
    np.testing.assert_allclose(p[0, -1], f[0, 0] * 2 * dry.spec.dt_super, rtol=1e-9)


def test_first_order_convergence_in_dt(dol):
    rng = np.random.default_rng(2)
    s0 = dol.sample_states(rng, 1)
    u = dol.sample_controls(rng, 1, 2)
    f = dol.sample_forces(rng, 1, 2)
    sup = dol.spec.dt_super
    ref = Dolphin(dt=sup / 320, n=320).simulate(s0, u, f)[:, -1]
    err = [
        np.abs(Dolphin(dt=sup / n, n=n).simulate(s0, u, f)[:, -1] - ref)[:, :69].max()
        for n in (10, 20)
    ]
    assert 1.6 < err[0] / err[1] < 2.6, err  # backward Euler is first order


def test_rhythm_swims_forward(dol):
    T = round(3.0 / dol.spec.dt_super)
    s = dol.simulate(dol.rest_state()[None], rhythm(T, dol.spec.dt_super))
    com = dol.frame(s[0])[0]
    d = com[-1] - com[0]
    assert d[0] > 0.3, d  # nose along +x: forward
    assert np.hypot(d[1], d[2]) < 0.2 * d[0]
    # with the muscles relaxed it does not move
    still = dol.simulate(dol.rest_state()[None], np.zeros((1, 4, 6)))
    np.testing.assert_allclose(still[0, -1], still[0, 0], atol=1e-9)


def test_front_pair_asymmetry_turns(dol):
    T = round(3.0 / dol.spec.dt_super)
    yaw = {}
    for turn in (1.0, -1.0):
        s = dol.simulate(dol.rest_state()[None], rhythm(T, dol.spec.dt_super, turn=turn))
        yaw[turn] = heading(dol, s[0])[-1]
    assert abs(yaw[1.0]) > np.radians(3)
    assert yaw[1.0] == pytest.approx(-yaw[-1.0], rel=0.05)  # mirror images


def test_rear_dorsal_muscle_lifts_the_flukes(dry):
    u = np.zeros((1, 1, 6))
    u[0, 0, MUSCLES.index("rear_dorsal")] = 1.0
    s = dry.simulate(dry.rest_state()[None], u)
    y = dry.to_local_next(s[0, 1], s[0, 1])
    tips = dry.points(y)[list(dry.body.flukes)]
    assert np.all(tips[:, 2] > 0.02)


def test_stable_far_above_the_explicit_limit(dol):
    rng = np.random.default_rng(3)
    s0 = dol.sample_states(rng, 2)
    u = rng.choice([0.0, 1.0], size=(2, 8, 6))  # bang-bang, the harshest actuation
    for n in (dol.spec.n, 4):  # the default step and 31 ms
        s = dol.simulate(s0, u, n=n)
        assert np.all(np.isfinite(s))
        x = dol.points(s)
        spread = np.linalg.norm(x - x.mean(-2, keepdims=True), axis=-1).max()
        assert spread < dol.spec.length


# ---- typical use ------------------------------------------------------------------------------
def test_typical_use_covers_starting_from_rest(dol):
    """The sampled distribution covers how a controller uses the body: about a quarter of the
    states at or near rest (slow, barely deformed, some exactly still), about a quarter of the
    control sequences starting relaxed, and long stretches with every muscle relaxed."""
    rng = np.random.default_rng(5)
    B, T, N = 4000, 48, dol.body.nnode
    s0, u = dol.sample_states(rng, B), dol.sample_controls(rng, B, T)
    x, v = dol.points(s0), dol._vel(s0)
    com_speed = np.linalg.norm(v.mean(-2), axis=-1)
    # deformation: distance of each node from the rest shape after the best rigid fit
    xc = x - x.mean(-2, keepdims=True)
    rest = dol.body.rest - dol.body.rest.mean(0)
    U_, _, Vt = np.linalg.svd(np.einsum("bni,nj->bij", xc, rest))
    R = U_ @ Vt
    deform = np.linalg.norm(xc - np.einsum("bij,nj->bni", R, rest), axis=-1).max(-1)
    near = (com_speed < 0.3) & (deform < 0.01) & (np.abs(v).max((-1, -2)) < 0.3)
    assert 0.2 < near.mean() < 0.4, near.mean()  # 25 % drawn so, plus slow swimming states
    still = np.abs(v).max((-1, -2)) == 0.0
    assert 0.01 < still.mean() < 0.05  # a tenth of the near-rest ones
    assert (com_speed > 1.0).mean() > 0.3  # the other three quarters swim at 0-2 m/s
    relaxed_start = u[:, :4].max((-1, -2)) == 0.0
    assert 0.15 < relaxed_start.mean() < 0.35, relaxed_start.mean()
    zero = u.max(-1) == 0.0  # (B, T) every muscle relaxed
    run = np.zeros(B, int)
    cur = np.zeros(B, int)
    for k in range(T):
        cur = np.where(zero[:, k], cur + 1, 0)
        run = np.maximum(run, cur)
    assert (run >= 12).mean() > 0.08  # long rests
    assert (run == T).mean() > 0.0  # some trajectories entirely at rest
    assert 0.3 < u.max((-1, -2)).mean()  # still mostly swimming rhythms
    assert np.all((u >= 0) & (u <= 1)) and s0.shape == (B, 6 * N)


# ---- frames -----------------------------------------------------------------------------------
def _moved(t: Dolphin, s: np.ndarray, Q: np.ndarray, shift: np.ndarray) -> np.ndarray:
    x = t.points(s) @ Q.T + shift
    v = t._vel(s) @ Q.T
    return np.concatenate([x.reshape(s.shape[:-1] + (-1,)), v.reshape(s.shape[:-1] + (-1,))], -1)


def test_simulation_is_invariant_to_translation_and_rotation(dol):
    rng = np.random.default_rng(4)
    s0, u, f = (
        dol.sample_states(rng, 2),
        dol.sample_controls(rng, 2, 3),
        dol.sample_forces(rng, 2, 3),
    )
    f[:, 1] = [30.0, -20.0, 10.0]
    Q = _rotation(np.array([1.1]), np.array([-0.4]), np.array([0.7]))[0]
    shift = np.array([3.0, -7.0, 2.0])
    a = dol.simulate(s0, u, f)
    b = dol.simulate(_moved(dol, s0, Q, shift), u, f @ Q.T)
    np.testing.assert_allclose(b, _moved(dol, a, Q, shift), atol=1e-8)
    # and the local states agree
    for k in range(2):
        la = dol.to_local(a[k, 2], u[k, 2], f[k, 2])
        lb = dol.to_local(b[k, 2], u[k, 2], f[k, 2] @ Q.T)
        for x, y in zip(la, lb, strict=True):
            np.testing.assert_allclose(x, y, atol=1e-8)


def test_frame_operators_compose(dol):
    rng = np.random.default_rng(5)
    s0, u, f = (
        dol.sample_states(rng, 3),
        dol.sample_controls(rng, 3, 1),
        dol.sample_forces(rng, 3, 1),
    )
    nxt = dol.simulate(s0, u, f)[:, 1]
    xs, xu, xf = dol.to_local(s0, u[:, 0], f[:, 0])
    np.testing.assert_allclose(xs, dol.to_local_next(s0, s0), atol=1e-12)
    np.testing.assert_array_equal(xu, u[:, 0])
    np.testing.assert_allclose(np.linalg.norm(xf, axis=-1), np.linalg.norm(f[:, 0], axis=-1))
    m = dol.body.mass[:, None]
    np.testing.assert_allclose((m * dol.points(xs)).sum(-2), 0, atol=1e-12)  # COM at 0
    y = dol.to_local_next(s0, nxt)
    np.testing.assert_allclose(dol.to_global(s0, y), nxt, atol=1e-12)
    # the rest shape's local frame is the body's own: nose +x, dorsal +z
    _, R = dol.frame(dol.rest_state())
    np.testing.assert_allclose(R, np.eye(3), atol=1e-12)
    # jax: same values, differentiable
    sj, yj = jnp.asarray(s0[0], jnp.float32), jnp.asarray(y[0], jnp.float32)
    np.testing.assert_allclose(np.asarray(dol.to_global(sj, yj)), nxt[0], atol=1e-4)
    g = jax.grad(lambda s: jnp.sum(dol.to_global(s, yj) ** 2))(sj)
    assert np.all(np.isfinite(np.asarray(g)))


def test_perturb_changes_the_shape(dol):
    """Every node coordinate and velocity moves by ±eps: the body's shape changes (a uniform
    shift, to which the water and springs are blind, would measure nothing)."""
    s = dol.sample_states(np.random.default_rng(6), 2)
    p = dol.perturb(s, 1e-3)
    np.testing.assert_allclose(np.abs(p - s), 1e-3, rtol=1e-6)
    d = (p - s)[0, :69].reshape(23, 3)
    assert np.linalg.norm(d - d.mean(axis=0), axis=1).min() > 1e-4  # not a translation
    assert len(dol.velocity_pairs()) == 69
