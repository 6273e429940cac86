"""Rollouts: a jitted ``lax.scan`` over super steps with the batch inside each step."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..models.base import AbstractTeacher
from .emulator import Emulator
from .networks import ACTIVATIONS, MLP
from .transforms import check_structure


def _unroll(batch: int) -> int:
    """Loop unrolling: XLA:CPU pays per loop iteration, so small batches gain from unrolling
    (measured 1.7x at batch 1), while large ones lose (4x slower elementwise ops at 1024)."""
    return 8 if batch <= 16 else 1


def rollout_jax(emulator: Emulator, s0, u, f):
    """Pure rollout for one sample: s0 (S,), u (T, U), f (T, F) -> (T+1, S). Differentiable;
    ``jax.vmap`` it for a batch."""

    def body(s, uf):
        s1 = emulator.step(s, *uf)
        return s1, s1

    _, traj = jax.lax.scan(body, s0, (u, f))
    return jnp.concatenate([s0[None], traj], axis=0)


def _generic(emulator: Emulator, s0, u, f):
    step = jax.vmap(emulator.step)

    def body(s, uf):
        s1 = step(s, *uf)
        return s1, s1

    _, traj = jax.lax.scan(
        body, s0, (jnp.swapaxes(u, 0, 1), jnp.swapaxes(f, 0, 1)), unroll=_unroll(s0.shape[0])
    )
    return traj


def _fused(emulator: Emulator, s0, u, f):
    """The same chain with the affine operators folded into the first and last layers and the
    control/force terms of the first layer computed for all steps in one product before the
    loop. Exact (up to float rounding) for teachers fixed in the world."""
    net, ni, no = emulator.net, emulator.in_norm, emulator.out_norm
    groups = check_structure(emulator.structure)
    sp = emulator.teacher.spec
    nfeat = (
        ni.mean.shape[0]
        - (sp.ncontrol if "u" in groups else 0)
        - (sp.nforce if "f" in groups else 0)
    )
    ext = [g for g in groups if g != "s"]
    uf = jnp.concatenate([{"u": u, "f": f}[g] for g in ext], axis=-1) if ext else None
    act = ACTIVATIONS[net.activation]
    # z = (x - m) / σ  →  W z + b = (W/σ) x + (b - (W/σ) m)
    W1 = net.weights[0] / ni.std[None, :]
    b1 = net.biases[0] - W1 @ ni.mean
    WL = net.weights[-1] * no.std[:, None]
    bL = net.biases[-1] * no.std + no.mean
    K = None
    if net.skip is not None:
        K = net.skip / ni.std[None, :] * no.std[:, None]
        bL = bL - K @ ni.mean
    C1 = b1 + (uf @ W1[:, nfeat:].T if uf is not None else 0.0)  # (B, T, H1)
    CL = bL + (uf @ K[:, nfeat:].T if (uf is not None and K is not None) else 0.0)  # (B, T, S)
    W1s = W1[:, :nfeat].T
    Ks = K[:, :nfeat].T if K is not None else None
    mid = list(zip(net.weights[1:-1], net.biases[1:-1], strict=True))
    features = emulator.teacher.features
    delta = emulator.delta_op()

    def body(s, c):
        c1, cl = c
        x = features(s)
        h = act(x @ W1s + c1)
        for w, b in mid:
            h = act(h @ w.T + b)
        d = h @ WL.T + cl
        if Ks is not None:
            d = d + x @ Ks
        s1 = s + delta.apply(s, d)
        return s1, s1

    C1 = jnp.swapaxes(jnp.broadcast_to(C1, u.shape[:2] + C1.shape[-1:]), 0, 1)
    CL = jnp.swapaxes(jnp.broadcast_to(CL, u.shape[:2] + CL.shape[-1:]), 0, 1)
    _, traj = jax.lax.scan(body, s0, (C1, CL), unroll=_unroll(s0.shape[0]))
    return traj


def _fusable(emulator: Emulator) -> bool:
    """The fused path needs a single MLP (not a hierarchy), a model fixed in the world and at
    least one hidden layer."""
    net, teacher = emulator.net, emulator.teacher
    # the control terms are precomputed from the raw controls: no control features allowed
    plain_u = type(teacher).control_features is AbstractTeacher.control_features
    return isinstance(net, MLP) and teacher.fixed_frame and plain_u and len(net.weights) > 1


def _states(emulator: Emulator, s0, u, f, fused: bool):
    """(B, T+1, S) states: s0 followed by the rolled-out trajectory."""
    run = _fused if fused and _fusable(emulator) else _generic
    return jnp.concatenate([s0[:, None], jnp.swapaxes(run(emulator, s0, u, f), 0, 1)], axis=1)


@eqx.filter_jit
def rollout_batch(emulator: Emulator, s0, u, f):
    """Batched, jitted rollout: s0 (B, S), u (B, T, U), f (B, T, F) -> (B, T+1, S), taking the
    emulator as an argument (to differentiate with respect to its weights, for instance)."""
    return _states(emulator, s0, u, f, fused=True)


@eqx.filter_jit
def rollout_batch_generic(emulator: Emulator, s0, u, f):
    """The unfused chain, step by step (the reference the fused path is tested against)."""
    return _states(emulator, s0, u, f, fused=False)


_COMPILED: dict[int, tuple[Emulator, object]] = {}


def compiled_rollout(emulator: Emulator):
    """A ``jax.jit`` function (s0, u, f) -> states closing over ``emulator``'s weights.

    Closing over the weights, rather than passing the module through ``eqx.filter_jit``, cuts
    the per-call dispatch from ~190 µs to ~25 µs (measured), which dominates at batch 1.
    """
    key = id(emulator)
    hit = _COMPILED.get(key)
    if hit is not None and hit[0] is emulator:
        return hit[1]
    jitted = jax.jit(lambda s0, u, f: _states(emulator, s0, u, f, fused=True))
    if len(_COMPILED) >= 16:
        _COMPILED.pop(next(iter(_COMPILED)))
    _COMPILED[key] = (emulator, jitted)
    return jitted


def rollout(emulator: Emulator, s0, u, f=None) -> np.ndarray:
    """Host API, the shapes of ``teacher.simulate``: numpy (B, S), (B, T, U), (B, T, F) in,
    numpy (B, T+1, S) out. Inputs are checked and controls clipped as the teacher does."""
    teacher = emulator.teacher
    s0, u, f = teacher.check_inputs(s0, u, f)
    sp = teacher.spec
    u = np.clip(u, np.asarray(sp.control_low), np.asarray(sp.control_high))
    out = compiled_rollout(emulator)(
        jnp.asarray(s0, jnp.float32),
        jnp.asarray(u, jnp.float32),
        jnp.asarray(f, jnp.float32),
    )
    return np.asarray(out, dtype=np.float64)
