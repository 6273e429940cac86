"""Closed loop with feedback (beyond the paper): iterative LQR through the emulator.

Gradient shooting (``synthesize``, ``mpc``) plans open-loop controls; between two re-plans the
teacher plays them blind. On a body that falls over without feedback (poles balanced on a
cart) the plans that shooting finds through dozens of unstable super steps spin the poles
round rather than hold them up, and an open segment lets the teacher's small departures from
the emulator grow. iLQR (Li & Todorov 2004; the regularized form of Tassa, Erez & Todorov
2012, with its box-constrained step in one pass of projected Newton) plans a controller
instead of a sequence: along a plan it linearizes the emulator's super step (``jax.jacfwd``:
A_t = ∂s_{t+1}/∂s_t, B_t = ∂s_{t+1}/∂u_t), takes the task objective's gradient and the
per-step blocks of its Hessian (by coloured Hessian-vector products, ``step_hessians``;
cross-time couplings left out, each block projected onto the positive semidefinite cone),
and solves the Riccati recursion backwards for a change k_t of the plan and a gain K_t. A
line search over step sizes (all of them in one batched rollout) accepts the best
closed-loop rollout that lowers the objective, with Levenberg–Marquardt damping of the
control Hessian. The result is the law

    u_t = clip(ū_t + K_t (s_t − s̄_t), control_low, control_high),

which ``ilqr_mpc`` plays on the teacher one
super step at a time, each control from the state the teacher reached, and re-plans (a few
iterations warm-started from the law itself) every ``replan_every`` super steps. iLQR is
local, so its first plan starts from a short gradient plan with random restarts
(``ILQRConfig.seed_iterations``) where the task asks for one (``Task.ilqr_seed``). The whole
optimization runs inside one ``jax.jit``; plans toward any goal of a family with the same
horizon share one compilation, as ``Planner``'s do.
"""

from __future__ import annotations

import dataclasses
import functools
import time

import jax
import jax.numpy as jnp
import numpy as np

from ..emulator.emulator import Emulator
from ..emulator.rollout import fold, rollout_feedback
from ..errors import ConfigError
from .mpc import MPCResult
from .synthesize import ProgressFn, SynthConfig, _bounds, _check_task, synthesize
from .tasks import Task
from .tasks.core import goal_family

#: the line search's step sizes, tried together in one batched rollout
ALPHAS = (1.0, 0.5, 0.25, 0.1, 0.03, 0.01)
#: the bounds of the Levenberg–Marquardt damping (relative to the control Hessian's scale)
MIN_DAMPING, MAX_DAMPING = 1e-6, 1e6
#: a plan stops before its iterations are spent once an accepted step gains less than
#: STOP_GAIN of the objective, or a step is refused at a damping of STOP_DAMPING or more
STOP_GAIN, STOP_DAMPING = 1e-5, 1.0
#: the steps' colours of ``step_hessians``: couplings of steps fewer apart are exact
HESSIAN_COLORS = 8


@dataclasses.dataclass(frozen=True)
class ILQRConfig:
    """Settings of iLQR planning and its receding-horizon loop.

    Attributes:
        iterations: iLQR iterations of the first plan, at most (a plan stops once
            converged: ``STOP_GAIN``, ``STOP_DAMPING``).
        replan_iterations: iterations of each re-plan, at most (warm-started from the law).
        replan_every: super steps played on the teacher between re-plans; the gains act at
            every super step.
        seed_iterations: gradient iterations (``synthesize``, ``seed_restarts`` random
            restarts batched) of an open-loop plan that the first iLQR plan starts from: iLQR
            is local, and from mid-range controls it parked the truck on 33 of 50 random
            spots (goal seed 10), from the best of 8 restarts of 50 iterations on 47 (of 150
            iterations on 48, slower); 0, or a task without ``ilqr_seed``: start from
            ``task.nominal`` (else mid-range).
        damping: the initial Levenberg–Marquardt damping of the control Hessian (relative to
            its scale) of each plan; multiplied by 10 after a rejected step, divided by 3
            after an accepted one, within [MIN_DAMPING, MAX_DAMPING].
    """

    iterations: int = 50
    replan_iterations: int = 2
    replan_every: int = 5
    damping: float = 1e-2
    seed_iterations: int = 50
    seed_restarts: int = 8

    def validate(self) -> None:
        if self.iterations < 1 or self.replan_iterations < 1 or self.replan_every < 1:
            raise ConfigError("iterations, replan_iterations and replan_every must be >= 1")
        if not self.damping > 0:
            raise ConfigError("damping must be positive")
        if self.seed_iterations < 0 or self.seed_restarts < 1:
            raise ConfigError("seed_iterations must be >= 0 and seed_restarts >= 1")


def _psd(h):
    """The symmetric matrices h (..., n, n) projected onto the PSD cone (eigenvalues ≥ 0)."""
    w, v = jnp.linalg.eigh(0.5 * (h + jnp.swapaxes(h, -1, -2)))
    return (v * jnp.maximum(w, 0.0)[..., None, :]) @ jnp.swapaxes(v, -1, -2)


def _clamp_step(lo, hi):
    """``clamped(quu, qu, qux, ut) -> (k, K)``: the step of controls ``ut`` (U,) inside
    [lo, hi] that minimizes ½kᵀQuu k + Quᵀk: the Newton step, then the controls it pushes
    past a bound held there and the free ones solved again given them (exact with one
    control, one pass of projected Newton with more), and the held ones' gains zero."""

    def clamped(quu, qu, qux, ut):
        k0 = -jnp.linalg.solve(quu, qu)
        k1 = jnp.clip(ut + k0, lo, hi) - ut
        held = ((ut + k0 < lo) | (ut + k0 > hi)).astype(quu.dtype)
        free = 1.0 - held
        qff = quu * free[:, None] * free[None, :] + jnp.diag(held)
        inv = jnp.linalg.inv(qff) * free[:, None] * free[None, :]
        k = held * k1 - inv @ (qu + quu @ (held * k1))
        k = jnp.clip(ut + k, lo, hi) - ut
        return k, -inv @ qux

    return clamped


def step_hessians(fn, colors: int = HESSIAN_COLORS):
    """``hessians(z) -> (T, n, n)``: the blocks ∂²fn/∂z_t² of the scalar ``fn`` of z (T, n),
    by ``colors`` × n Hessian-vector products (forward over reverse, batched) instead of T × n:
    the product with the unit vector of component i at every step of one colour (the steps
    t ≡ c mod ``colors``) gives block t's column i plus fn's couplings of step t with the other
    steps of its colour, ``colors`` or more steps away. Exact where fn couples only steps fewer
    than ``colors`` apart (or T ≤ ``colors``); a coupling of steps farther apart folds into
    the blocks, an approximation of the curvature that iLQR's line search guards."""

    def hessians(z):
        T, n = z.shape
        p = min(colors, T)
        color = jnp.arange(T) % p
        unit = (color[None, :] == jnp.arange(p)[:, None]).astype(z.dtype)  # (p, T)
        v = unit[:, None, :, None] * jnp.eye(n, dtype=z.dtype)[None, :, None, :]  # (p, n, T, n)
        grad = jax.grad(fn)
        hv = jax.vmap(lambda d: jax.jvp(grad, (z,), (d,))[1])(v.reshape(p * n, T, n))
        hv = hv.reshape(p, n, T, n)
        return hv[color, :, jnp.arange(T), :]  # [t, i, j] = ∂²fn/∂z_ti∂z_tj

    return hessians


def _machinery(emulator: Emulator, objective, T: int):
    """The pure pieces of one plan, on controls u (T, U) inside the bounds:
    ``closed(s0, t0, u_past, u, s, K, k, alpha) -> (states, controls, objective)`` (a
    closed-loop rollout of the law, its controls clipped to the bounds) and
    ``backward(t0, u_past, u, s, mu) -> (k, K)``."""
    teacher = emulator.teacher
    mid, half = _bounds(teacher)
    lo, hi = mid - half, mid + half
    S, U, F = teacher.spec.nstate, teacher.spec.ncontrol, teacher.spec.nforce
    f = jnp.zeros((T, F), jnp.float32)
    steps = jnp.arange(T)
    eye = jnp.eye(U, dtype=jnp.float32)

    def cost(states, u, t0, u_past):
        return objective(states, jnp.where((steps < t0)[:, None], u_past, u))

    def closed(s0, t0, u_past, u, s, K, k, alpha):
        def ctrl(x, t):
            return jnp.clip(u[t] + alpha * k[t] + K[t] @ (x - s[t]), lo, hi)

        # the steps before t0 hold their state whatever the control, and keep the plan's own
        states, un = rollout_feedback(emulator, s0, ctrl, T, f, t0=t0)
        un = jnp.where((steps < t0)[:, None], u, un)
        return states, un, cost(states, un, t0, u_past)

    clamped = _clamp_step(lo, hi)

    def backward(t0, u_past, u, s, mu):
        live = steps >= t0
        A, B = jax.vmap(jax.jacfwd(emulator.step, argnums=(0, 1)))(s[:-1], u, f)
        gx, gu = jax.grad(cost, argnums=(0, 1))(s, u, t0, u_past)

        H = step_hessians(lambda z: cost(jnp.concatenate([z[:, :S], s[T:]]), z[:, S:], t0, u_past))(
            jnp.concatenate([s[:-1], u], axis=1)
        )
        HT = jax.hessian(lambda z: cost(s.at[T].set(z), u, t0, u_past))(s[T])
        lxx = _psd(H[:, :S, :S])
        luu, lux = H[:, S:, S:], H[:, S:, :S]

        def back(carry, xs):
            vx, vxx = carry
            a, b, lx, lu, hxx, huu, hux, ut, on = xs
            qx, qu = lx + a.T @ vx, lu + b.T @ vx
            qxx = hxx + a.T @ vxx @ a
            quu = huu + b.T @ vxx @ b
            qux = hux + b.T @ vxx @ a
            scale = jnp.maximum(jnp.trace(quu) / U, 1e-6)
            quu = _psd(quu) + mu * scale * eye
            k, K = clamped(quu, qu, qux, ut)
            k, K = jnp.where(on, k, 0.0), jnp.where(on, K, 0.0)
            vx = qx + K.T @ quu @ k + K.T @ qu + qux.T @ k
            vxx = qxx + K.T @ quu @ K + K.T @ qux + qux.T @ K
            return (vx, 0.5 * (vxx + vxx.T)), (k, K)

        xs = (A, B, gx[:-1], gu, lxx, luu, lux, u, live)
        _, (k, K) = jax.lax.scan(back, (gx[T], _psd(HT)), xs, reverse=True)
        return k, K

    return closed, backward


@functools.partial(jax.jit, static_argnames=("task", "family", "horizon"))
def _ilqr_run(emulator: Emulator, law, s0, t0, u_past, goal, iterations, *, task, family, horizon):
    """Up to ``iterations`` iLQR iterations (fewer once converged: STOP_GAIN, STOP_DAMPING)
    from ``law`` = (u (T, U) nominal controls, s (T+1, S) nominal states, K (T, U, S) gains,
    J the nominal's objective, mu the damping, n the iterations run by the plan that made
    it), its nominal first replayed closed loop from ``s0`` at ``t0`` (so a re-plan starts
    from the law's own behaviour from the teacher's state); returns the new law, its gains
    recomputed at the final nominal."""
    T = horizon
    objective = task.objective if family is None else family.objective(goal, T)
    closed, backward = _machinery(fold(emulator), objective, T)
    u, s, K, _, mu, _ = law
    zero = jnp.zeros_like(u)
    s, u, J = closed(s0, t0, u_past, u, s, K, zero, 0.0)
    alphas = jnp.asarray(ALPHAS, jnp.float32)

    def iterate(carry):
        i, u, s, J, mu, K, _ = carry
        k, Kn = backward(t0, u_past, u, s, mu)
        trial = jax.vmap(lambda a: closed(s0, t0, u_past, u, s, Kn, k, a))(alphas)
        Js = jnp.where(jnp.isfinite(trial[2]), trial[2], jnp.inf)
        best = jnp.argmin(Js)
        ok = Js[best] < J
        # converged: an accepted step gained next to nothing, or even a damped one failed
        done = jnp.where(ok, J - Js[best] <= STOP_GAIN * jnp.abs(J), mu >= STOP_DAMPING)
        s = jnp.where(ok, trial[0][best], s)
        u = jnp.where(ok, trial[1][best], u)
        J = jnp.where(ok, Js[best], J)
        K = jnp.where(ok, Kn, K)
        mu = jnp.clip(jnp.where(ok, mu / 3.0, mu * 10.0), MIN_DAMPING, MAX_DAMPING)
        return i + 1, u, s, J, mu, K, done

    # a traced count: one compilation serves the first plan and the re-plans
    carry = (jnp.asarray(0), u, s, J, mu, K, jnp.asarray(False))
    n, u, s, J, mu, K, _ = jax.lax.while_loop(
        lambda c: (c[0] < iterations) & ~c[-1], iterate, carry
    )
    # the gains of the final nominal at the least damping: once converged every further step
    # is refused and mu climbs, and gains of a heavily damped control Hessian are ~0; where a
    # control Hessian is singular there (the dolphin's, a muscle held at a bound) they are not
    # finite, and the last accepted step's gains stand
    _, Kf = backward(t0, u_past, u, s, MIN_DAMPING)
    K = jnp.where(jnp.all(jnp.isfinite(Kf)), Kf, K)
    return u, s, K, J, mu, n


def initial_law(emulator: Emulator, task: Task, config: ILQRConfig, warm=None):
    """The starting law: the ``warm`` controls (T, U) (default ``task.nominal`` at every super
    step, else mid-range) with no gains."""
    teacher = emulator.teacher
    T, S, U = task.horizon, teacher.spec.nstate, teacher.spec.ncontrol
    mid, half = _bounds(teacher)
    if warm is None and task.nominal is not None:
        warm = np.broadcast_to(np.asarray(task.nominal, np.float32), (T, U))
    u = jnp.broadcast_to(mid, (T, U)) if warm is None else jnp.asarray(warm, jnp.float32)
    u = jnp.clip(u, mid - half, mid + half)
    s = jnp.broadcast_to(jnp.asarray(task.start, jnp.float32), (T + 1, S))
    K = jnp.zeros((T, U, S), jnp.float32)
    inf, mu = jnp.asarray(jnp.inf, jnp.float32), jnp.asarray(config.damping, jnp.float32)
    return u, s, K, inf, mu, jnp.asarray(0)


def plan(
    emulator: Emulator,
    task: Task,
    law,
    s0,
    t0: int,
    u_past,
    iterations: int,
    *,
    damping: float | None = None,
):
    """Up to ``iterations`` iLQR iterations of ``law`` toward ``task`` from state ``s0`` at super
    step ``t0`` (the controls before it ``u_past`` (T, U), already played), starting at the
    law's own damping or ``damping``; a task made from a goal family is planned with its goal
    traced (one compilation per family and horizon)."""
    if damping is not None:
        law = (*law[:4], jnp.asarray(damping, jnp.float32), law[5])
    family = goal_family(task)
    goal = jnp.zeros(0) if family is None else jnp.asarray(task.goal, jnp.float32)
    return _ilqr_run(
        emulator,
        law,
        jnp.asarray(s0, jnp.float32),
        t0,
        jnp.asarray(u_past, jnp.float32),
        goal,
        jnp.asarray(int(iterations), jnp.int32),
        task=task if family is None else None,
        family=family,
        horizon=task.horizon,
    )


def ilqr_mpc(
    emulator: Emulator,
    task: Task,
    config: ILQRConfig | None = None,
    *,
    key: jax.Array | None = None,
    warm=None,
    progress_fn: ProgressFn | None = None,
) -> MPCResult:
    """Run ``task`` on the teacher under an iLQR law planned on ``emulator``: each super step's
    control from the teacher's state through the law's gains, re-planned every
    ``config.replan_every`` super steps from the teacher's state then. The first plan starts
    from ``warm`` controls (T, U) where given, else, where the task asks for a seed
    (``task.ilqr_seed``), from the gradient plan of ``config.seed_iterations`` (restarts
    drawn with ``key``, default ``PRNGKey(0)``), else from ``task.nominal`` (mid-range
    controls without one). Returns an
    ``MPCResult`` (its ``history``: the emulator objective of each plan;
    ``emulator_evaluations``: closed-loop emulated rollouts, line-search trials included)."""
    config = config or ILQRConfig()
    config.validate()
    _check_task(emulator, task)
    teacher = emulator.teacher
    t_start = time.perf_counter()
    T, U = task.horizon, teacher.spec.ncontrol
    mid, half = (np.asarray(x, np.float64) for x in _bounds(teacher))
    executed = np.zeros((T, U))
    s = task.start_state()
    states = [s]
    if warm is None and config.seed_iterations and task.ilqr_seed:
        seed = SynthConfig(
            iterations=config.seed_iterations,
            restarts=config.seed_restarts,
            chunk=config.seed_iterations,
        )
        key = jax.random.key(0) if key is None else key
        warm = synthesize(emulator, task, seed, key=key).controls
    law = initial_law(emulator, task, config, warm)
    t, replans, evals = 0, 0, 0
    history: list[float] = []
    history_s: list[float] = []
    while t < T:
        n = config.iterations if t == 0 else config.replan_iterations
        law = plan(emulator, task, law, s, t, executed, n, damping=config.damping)
        replans += 1
        evals += 1 + int(law[5]) * len(ALPHAS)
        un, sn, K = (np.asarray(x, np.float64) for x in law[:3])
        history.append(float(law[3]))
        history_s.append(time.perf_counter() - t_start)
        for _ in range(min(config.replan_every, T - t)):
            executed[t] = np.clip(un[t] + K[t] @ (s - sn[t]), mid - half, mid + half)
            s = teacher.simulate(s[None], executed[None, t : t + 1])[0, -1]
            states.append(s)
            t += 1
        if progress_fn is not None:
            progress_fn(t, T)
    return MPCResult.judged(
        teacher, task, states, executed, t_start, replans, evals, history, history_s
    )
