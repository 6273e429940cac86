"""The one rollout core: a pure ``lax.scan`` over ``Emulator.step``, and what derives from it.

Every use of the operator chain over time goes through ``rollout_jax`` (one sample) or
``batch_rollout`` (its ``vmap``): the host API, training windows, MPC (``t0``), control
gradients and the compiled handle (``emulator/compiled.py``). The fast path is ``fold``: the
same chain with the normalizers folded into the network's first and last layers, tested
against the unfolded one.

This module only uses the emulator through its members (it does not import ``emulator.py``),
so ``Emulator`` can import it at module level.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..models.base import ModelError
from .networks import MLP

if TYPE_CHECKING:
    from ..models.base import AbstractTeacher
    from .emulator import Emulator


def _unroll(batch: int) -> int:
    """Loop unrolling: XLA:CPU pays per loop iteration, so small batches gain a little from
    unrolling by 2 (5-8% at batch 1), while unrolling by 8 made this scan 30-90% slower at
    batches 1 and 8 on every shipped model (measured, JAX 0.10, 2 cores) and large batches
    lose from any (4x slower elementwise ops at 1024)."""
    return 2 if batch <= 16 else 1


def rollout_jax(emulator: Emulator, s0, u, f, *, t0=None, unroll: int = 1):
    """Pure rollout of one sample: s0 (S,), u (T, U), f (T, F) -> (T+1, S), s0 first.

    With ``t0`` (an int, possibly traced) the steps with index < t0 keep the state unchanged:
    the trajectory stays on the task's absolute time axis, held at s0 until ``t0`` (steps
    already executed), so a plan keeps its length while its horizon shrinks (receding-horizon
    control); ``t0=0`` is the plain rollout. Jittable and differentiable; ``jax.vmap`` it (or
    use ``batch_rollout``) for a batch.
    """
    if t0 is None:

        def body(s, x):
            s1 = emulator.step(s, *x)
            return s1, s1

        xs = (u, f)
    else:

        def body(s, x):
            i, ui, fi = x
            s1 = jnp.where(i >= t0, emulator.step(s, ui, fi), s)
            return s1, s1

        xs = (jnp.arange(u.shape[0]), u, f)
    _, traj = jax.lax.scan(body, s0, xs, unroll=unroll)
    return jnp.concatenate([s0[None], traj], axis=0)


def rollout_feedback(emulator: Emulator, s0, controller, steps: int, f=None, eps=None, *, t0=None):
    """Closed-loop rollout of one sample: the control of each super step is
    ``controller(s_t, t)`` of the state reached, s0 (S,) -> states (T+1, S), s0 first, and
    controls (T, U); pushes ``f (T, F)`` (default none). Pure, jittable and differentiable
    through the emulator and the controller (a policy trained by backpropagation through
    time). ``eps (T, S)``: each super step's one-step error, in deviations of the emulator's
    error model, added as ``Emulator.noisy_step`` adds it (None: the nominal rollout).
    ``t0`` (possibly traced): the steps with index < t0 keep the state at s0, as
    ``rollout_jax``'s do (steps already executed; the controller's controls there are
    returned as it gives them)."""
    if f is None:
        f = jnp.zeros((steps, emulator.spec.nforce), jnp.float32)

    def body(s, x):
        t, ft, et = x
        u = controller(s, t)
        s1 = emulator.step(s, u, ft) if et is None else emulator.noisy_step(s, u, ft, et)
        if t0 is not None:
            s1 = jnp.where(t >= t0, s1, s)
        return s1, (s1, u)

    _, (traj, u) = jax.lax.scan(body, s0, (jnp.arange(steps), f, eps))
    return jnp.concatenate([s0[None], traj], axis=0), u


def batch_rollout(emulator: Emulator, s0, u, f):
    """``rollout_jax`` over a leading batch axis: s0 (B, S), u (B, T, U), f (B, T, F) ->
    (B, T+1, S). Pure, jittable and differentiable (with respect to the emulator too)."""
    unroll = _unroll(s0.shape[0])
    return jax.vmap(lambda a, b, c: rollout_jax(emulator, a, b, c, unroll=unroll))(s0, u, f)


# ---- the fast path, derived from the chain -------------------------------------------------
def _fold_mlp(net: MLP, ni, no) -> MLP:
    """``net`` with z = (x - m_in)/σ_in folded into its first layer and y·σ_out + m_out into
    its last layer and skip path: the folded network maps x to the unnormalized output."""
    weights, biases, skip = list(net.weights), list(net.biases), net.skip
    if ni is not None:
        # W z + b = (W/σ) x + (b - (W/σ) m)
        weights[0] = weights[0] / ni.std[None, :]
        biases[0] = biases[0] - weights[0] @ ni.mean
        if skip is not None:
            skip = skip / ni.std[None, :]
    if no is not None:
        weights[-1] = weights[-1] * no.std[:, None]
        biases[-1] = biases[-1] * no.std + no.mean
        if skip is not None:
            skip = skip * no.std[:, None]
    if skip is not None and ni is not None:
        biases[-1] = biases[-1] - skip @ ni.mean
    return eqx.tree_at(
        lambda n: (n.weights, n.biases, n.skip),
        net,
        (weights, biases, skip),
        is_leaf=lambda x: x is None,
    )


def fold(emulator: Emulator) -> Emulator:
    """An equivalent emulator (up to float rounding) with the input normalizer folded into the
    first layer and the output normalizer into the last layer (and the skip path) of its MLP:
    W1' = W1/σ_in, b1' = b1 - W1'·m_in, WL' = σ_out·WL, bL' = σ_out·bL + m_out - K'·m_in,
    K' = σ_out·K/σ_in. The result has ``in_norm = out_norm = None``, saving two elementwise
    passes per step. A hierarchy (whose children read their parent's normalized output) is
    returned unchanged. Pure: may be called inside ``jit``."""
    if not isinstance(emulator.net, MLP) or (
        emulator.in_norm is None and emulator.out_norm is None
    ):
        return emulator
    net = _fold_mlp(emulator.net, emulator.in_norm, emulator.out_norm)
    return dataclasses.replace(emulator, net=net, in_norm=None, out_norm=None)


# ---- the host API ----------------------------------------------------------------------------
def host_inputs(teacher: AbstractTeacher, s0, u, f=None):
    """The host API's inputs as float32 numpy arrays (B, S), (B, T, U), (B, T, F): checked as
    ``teacher.simulate`` checks them and the controls clipped to the teacher's bounds."""
    s0, u, f = teacher.check_inputs(s0, u, f)
    sp = teacher.spec
    u = np.clip(u, np.asarray(sp.control_low), np.asarray(sp.control_high))
    return s0.astype(np.float32), u.astype(np.float32), f.astype(np.float32)


@jax.jit
def _folded_rollout(emulator: Emulator, s0, u, f):
    # the emulator is an argument (a pytree): JAX's compilation cache serves every emulator of
    # the same structure and shapes, and nothing is kept per emulator
    return batch_rollout(fold(emulator), s0, u, f)


def require_finite(spec, traj: np.ndarray) -> np.ndarray:
    """``traj`` (B, T+1, S) as is, or ModelError naming the first super step (and sample) at
    which the emulated state stopped being finite."""
    ok = np.isfinite(traj).all(axis=-1)
    if ok.all():
        return traj
    t = int(np.argmin(ok.all(axis=0)))
    b = int(np.argmin(ok[:, t]))
    raise ModelError(
        f"{spec.name}: the emulated state became non-finite at super step {t} "
        f"({t * spec.dt_super:.3g} s) of sample {b}: the rollout left what the emulator "
        "was trained on (pass check_finite=False to keep such rollouts)"
    )


def rollout(emulator: Emulator, s0, u, f=None, *, check_finite: bool = True) -> np.ndarray:
    """Host API, the shapes of ``teacher.simulate``: numpy (B, S), (B, T, U), (B, T, F) in,
    numpy (B, T+1, S) float64 out. Inputs are checked and controls clipped as the teacher does;
    a rollout that turns non-finite raises ModelError naming the step, unless
    ``check_finite`` is False. For many calls on one emulator, ``emulator.compile()``
    dispatches faster."""
    out = _folded_rollout(emulator, *host_inputs(emulator.teacher, s0, u, f))
    out = np.asarray(out, dtype=np.float64)
    return require_finite(emulator.spec, out) if check_finite else out
