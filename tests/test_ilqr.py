"""iLQR through the emulator: its pieces against oracles (the box-constrained step against a
brute-force QP, the held steps against rollout_jax, the gains against finite differences of
the converged plan), and its closed loop judged on the teacher."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.linalg import solve_discrete_are
from scipy.optimize import minimize

import neuroanimator as na
from neuroanimator.control import ilqr
from neuroanimator.control import objectives as J
from neuroanimator.control.synthesize import emulator_objective
from neuroanimator.emulator import rollout_feedback, rollout_jax
from neuroanimator.errors import ConfigError


@pytest.fixture(scope="module")
def emu():
    return na.load("pendulum")


def test_feedback_rollout_holds_the_steps_before_t0(emu):
    u = 0.6 * jnp.cos(jnp.arange(30.0).reshape(10, 3))
    f = jnp.zeros((10, 6))
    s0 = jnp.asarray([0.2, -0.1, 0.4, 0.3, 0.0, -0.2])
    run = jax.jit(lambda t0: rollout_feedback(emu, s0, lambda s, t: u[t], 10, f, t0=t0))
    held, used = run(4)  # traced, as in a re-plan
    np.testing.assert_allclose(np.asarray(used), np.asarray(u))
    want = rollout_jax(emu, s0, u, f, t0=4)
    np.testing.assert_allclose(np.asarray(held), np.asarray(want), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(held[:5], np.broadcast_to(s0, (5, 6)))


def _box_qp(quu, qu, lo, hi):
    res = minimize(
        lambda k: 0.5 * k @ quu @ k + qu @ k,
        np.zeros(len(qu)),
        jac=lambda k: quu @ k + qu,
        bounds=list(zip(lo, hi, strict=True)),
        method="L-BFGS-B",
        options={"ftol": 1e-15, "gtol": 1e-12},
    )
    return res.x


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    n=st.sampled_from([1, 2, 3]),
    spread=st.floats(0.1, 10.0),
)
def test_the_clamped_step_stays_in_the_box_and_solves_its_qp(seed, n, spread):
    """Exactly the box QP's minimizer with one control; with more, inside the box and no
    worse than clipping the Newton step."""
    rng = np.random.default_rng(seed)
    m = rng.standard_normal((n, n))
    quu = m @ m.T + 0.1 * np.eye(n)
    qu = spread * rng.standard_normal(n)
    ut = rng.uniform(-1, 1, n)
    clamped = ilqr._clamp_step(jnp.asarray(-np.ones(n)), jnp.asarray(np.ones(n)))
    k, K = clamped(jnp.asarray(quu), jnp.asarray(qu), jnp.zeros((n, 2)), jnp.asarray(ut))
    k = np.asarray(k, np.float64)
    assert np.all(ut + k >= -1 - 1e-6) and np.all(ut + k <= 1 + 1e-6)

    def q(v):
        return 0.5 * v @ quu @ v + qu @ v

    best = _box_qp(quu, qu, -1 - ut, 1 - ut)
    if n == 1:
        np.testing.assert_allclose(k, best, atol=1e-5)
    clipped = np.clip(ut - np.linalg.solve(quu, qu), -1, 1) - ut
    assert q(k) <= q(clipped) + 1e-5 * (1 + abs(q(clipped)))
    assert q(k) >= q(best) - 1e-5 * (1 + abs(q(best)))


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), T=st.integers(1, 30), band=st.integers(0, 7))
def test_step_hessians_are_the_exact_blocks_of_a_banded_coupling(seed, T, band):
    """A quadratic form zᵀMz whose M couples steps at most ``band`` < 8 apart: the coloured
    products give its diagonal blocks (M + Mᵀ)_tt exactly; a coupling 8 steps apart folds in."""
    rng = np.random.default_rng(seed)
    n = 3
    m = rng.standard_normal((T * n, T * n))
    steps = np.repeat(np.arange(T), n)
    m[np.abs(steps[:, None] - steps[None, :]) > band] = 0.0
    fn = lambda z: z.reshape(-1) @ jnp.asarray(m, jnp.float32) @ z.reshape(-1)  # noqa: E731
    z = jnp.asarray(rng.standard_normal((T, n)), jnp.float32)
    got = np.asarray(ilqr.step_hessians(fn)(z))
    full = m + m.T
    want = np.stack([full[t * n : (t + 1) * n, t * n : (t + 1) * n] for t in range(T)])
    np.testing.assert_allclose(got, want, atol=1e-4 * (1 + np.abs(full).max()))
    if T > 8:
        far = lambda z: z[0, 0] * z[8, 0]  # noqa: E731
        folded = np.asarray(ilqr.step_hessians(far, colors=8)(z))
        assert folded[0, 0, 0] == pytest.approx(1.0) and folded[8, 0, 0] == pytest.approx(1.0)
        np.testing.assert_allclose(np.asarray(ilqr.step_hessians(far, colors=9)(z)), 0.0)


def test_step_hessians_of_the_built_in_objectives_are_exact(emu):
    """Every built-in task's objective couples only near steps: the blocks equal the exact
    Hessian's (one ``jax.hessian`` per step)."""
    for model, name in (("pendulum", "swing-up"), ("truck", "park"), ("lander", "land")):
        task = na.control.get_task(model, name)
        teacher = na.models.make(model)
        S = teacher.spec.nstate
        rng = np.random.default_rng(0)
        s = jnp.asarray(np.asarray(task.start) + 0.1 * rng.standard_normal((task.horizon + 1, S)))
        s = s.astype(jnp.float32)
        u = jnp.asarray(0.3 * rng.standard_normal((task.horizon, teacher.spec.ncontrol)))
        u = u.astype(jnp.float32)

        def fn(z, s=s, task=task, S=S):
            return task.objective(jnp.concatenate([z[:, :S], s[-1:]]), z[:, S:])

        z = jnp.concatenate([s[:-1], u], axis=1)
        got = np.asarray(ilqr.step_hessians(fn)(z))

        def block(t, z=z, fn=fn):
            return jax.hessian(lambda zt: fn(z.at[t].set(zt)))(z[t])

        want = np.asarray(jax.vmap(block)(jnp.arange(task.horizon)))
        np.testing.assert_allclose(
            got, want, rtol=1e-3, atol=1e-4 * np.abs(want).max(), err_msg=model
        )


def test_planning_lowers_the_objective_and_converges(emu):
    task = na.control.get_task("pendulum", "reach")
    cfg = ilqr.ILQRConfig()
    law = ilqr.initial_law(emu, task, cfg)
    past = np.zeros((task.horizon, 3))
    values = []
    for _ in range(6):
        law = ilqr.plan(emu, task, law, task.start_state(), 0, past, 5)
        values.append(float(law[3]))
    assert np.all(np.diff(values) <= 1e-7), values  # only improving steps are taken
    # the nominal is the law's own rollout on the emulator, and its objective the task's
    states = emu.rollout(task.start_state()[None], np.asarray(law[0])[None])[0]
    np.testing.assert_allclose(np.asarray(law[1]), states, atol=2e-4)
    want = emulator_objective(emu, task, np.asarray(law[0]))
    assert values[-1] == pytest.approx(want, rel=1e-3)
    # and it is as good as what gradient descent with restarts finds
    grad = na.control.synthesize(emu, task, key=jax.random.key(0), iterations=300, restarts=4)
    assert values[-1] <= 1.5 * grad.objective


def test_gains_are_the_lqr_gains_of_the_linearized_emulator(emu):
    """Regulating the hanging pendulum (the emulator's rest) with Σ |s_t|² + r Σ |u_t|² over a
    long horizon: the first gain of the law is the infinite-horizon discrete LQR gain of the
    emulator's linearization there (scipy's Riccati solver)."""
    S, U, r = 6, 3, 0.1
    task = na.control.Task(
        name="hold",
        model="pendulum",
        horizon=60,
        start=(0.0,) * S,
        objective=J.state_error(np.zeros(S), 1.0, along_the_way=True) + J.control_effort(r),
        success=lambda teacher, states, controls: (True, {}),
    )
    past = np.zeros((task.horizon, U))
    law = ilqr.plan(
        emu, task, ilqr.initial_law(emu, task, ilqr.ILQRConfig()), task.start, 0, past, 3
    )
    zero = jnp.zeros(S)
    A, B = jax.jacfwd(emu.step, argnums=(0, 1))(zero, jnp.zeros(U), jnp.zeros(emu.spec.nforce))
    A, B = np.asarray(A, np.float64), np.asarray(B, np.float64)
    P = solve_discrete_are(A, B, np.eye(S), r * np.eye(U))
    want = -np.linalg.solve(r * np.eye(U) + B.T @ P @ B, B.T @ P @ A)
    np.testing.assert_allclose(
        np.asarray(law[2][0]), want, rtol=2e-3, atol=2e-3 * np.abs(want).max()
    )
    assert np.abs(want).max() > 0.05  # a gain worth comparing


def test_ilqr_swings_the_pendulum_up_on_the_teacher(emu, monkeypatch):
    """From hanging still, with no gradient seed (the swing-up's ``ilqr_seed`` is off); a
    task that asks for a seed gets one."""

    class Seeded(Exception):
        pass

    def seed(*args, **kwargs):
        raise Seeded

    monkeypatch.setattr(ilqr, "synthesize", seed)
    task = na.control.get_task("pendulum", "swing-up")
    assert not task.ilqr_seed
    res = ilqr.ilqr_mpc(emu, task, ilqr.ILQRConfig(iterations=60, replan_iterations=5))
    with pytest.raises(Seeded):
        ilqr.ilqr_mpc(emu, dataclasses.replace(task, ilqr_seed=True))
    assert res.verdict.success, res.verdict.errors
    assert res.replans == -(-task.horizon // 5)
    assert np.all(np.abs(res.controls) <= 1.0)
    # the verdict is the teacher's, under the controls the law played
    again = emu.teacher.simulate(task.start_state()[None], res.controls[None])[0]
    np.testing.assert_allclose(res.verdict.states, again, atol=1e-9)


def test_bad_settings_are_refused(emu):
    with pytest.raises(ConfigError, match="at least 1|>= 1"):
        ilqr.ILQRConfig(iterations=0).validate()
    with pytest.raises(ConfigError, match="damping"):
        ilqr.ILQRConfig(damping=0.0).validate()
    lander = na.control.get_task("lander", "land")
    with pytest.raises(ConfigError, match="lander"):
        ilqr.ilqr_mpc(emu, lander)
