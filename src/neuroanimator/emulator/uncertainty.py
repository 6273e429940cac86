"""Knowing when it is lost: an emulator's model of its own error, and its training envelope.

Both are fitted after training, on teacher data the network was not trained on
(``fit_uncertainty``), and ride along in the emulator directory:

- **The envelope.** How far a step's network input x lies from the inputs of the data: the
  larger of its Mahalanobis distance under the data's mean and covariance, divided by the
  largest such distance in the data, and of its farthest component outside the data's range
  of that component, divided by half that range (a single input beyond anything seen, a speed
  say, is caught even where the distance over all of them stays small). Above 1 a step is
  outside everything the fit saw. One small matrix-vector product per step.
- **The error model.** A small network σ(x) giving the standard deviation of the emulator's
  one-step error in each component of the local next state (heteroscedastic: fitted by
  Gaussian likelihood to the emulator's residuals against the teacher, so it is large where the
  emulator is poor, in contacts for one), times a scale calibrated on multi-step rollouts of
  the same data. A rollout with uncertainty runs ``members`` copies of the emulator whose every
  step adds an error drawn from it, y + scale·σ(x)·ε (``Emulator.noisy_step``), beside the
  nominal rollout in one compiled call; the **predicted error** at each super step is the
  median key-point distance of the copies from the nominal rollout, as a fraction of the
  model's length: the quantity ``evaluate`` measures against the teacher.

``evaluate(..., uncertainty=True)`` measures how well the prediction ranks the real errors
(ROC AUC) on held-out typical starts and on starts outside typical use
(``teacher.sample_states_outside``).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
from collections.abc import Callable
from typing import TYPE_CHECKING, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax

from ..errors import ConfigError, DatasetError
from .networks import MLP
from .rollout import host_inputs, require_finite, rollout_jax
from .transforms import Normalizer

if TYPE_CHECKING:
    from ..data.dataset import Dataset
    from .emulator import Emulator

#: log(σ/σ0) is held within these bounds (e^-9 to e^4 times the data's spread): outside its
#: data the small network may extrapolate anywhere
LOG_SIGMA_RANGE = (-9.0, 4.0)
#: ridge added to the normalized inputs' covariance (unit variance per component), and the
#: smallest half range of a component (in the same units), so that a direction the data hardly
#: vary in does not make the envelope infinitely thin: with 1e-3 the dolphin's own small
#: errors across its springs' constraints took 12 % of its typical rollouts out of it, with
#: 1e-2 none (and still 56 % of those moving twice as fast; measured on 128 of each)
RIDGE = 1e-2
MIN_HALF_RANGE = 0.05
#: the envelope's box is the data's range of each component widened by this fraction on each
#: side (a normally distributed input exceeds its sample's maximum now and then)
BOX_MARGIN = 0.25
#: a residual this many deviations out counts no more than one this far out in the fit
OUTLIER = 10.0


class Uncertainty(eqx.Module):
    """The fitted error model and envelope of one emulator; every method is for one sample.

    norm: normalizes the network input x (fitted on the uncertainty data, like the envelope);
    net: normalized x -> log(σ/σ0), one per local state component; sigma0 (S,): the data's
    spread of the one-step residuals; scale (): the multi-step calibration; whiten (D, D):
    the inverse Cholesky factor of the normalized inputs' covariance; radius (): the largest
    whitened distance in the data; center, half (D,): the middle and half the range of each
    normalized input component in the data.
    """

    norm: Normalizer
    net: MLP
    sigma0: jnp.ndarray
    scale: jnp.ndarray
    whiten: jnp.ndarray
    radius: jnp.ndarray
    center: jnp.ndarray
    half: jnp.ndarray

    def envelope(self, x):
        """x (D,) -> () how far outside the data's inputs: at most 1 for every one of them."""
        z = self.norm(x)
        box = jnp.max(jnp.abs(z - self.center) / self.half)
        return jnp.maximum(jnp.linalg.norm(self.whiten @ z) / self.radius, box)

    def sigma(self, x):
        """x (D,) -> (S,) the standard deviation of the one-step error of the local state."""
        ls = jnp.clip(self.net(self.norm(x)), *LOG_SIGMA_RANGE)
        return self.scale * self.sigma0 * jnp.exp(ls)


class UncertainRollout(NamedTuple):
    """What ``emulator.rollout(..., uncertainty=True)`` returns.

    states (B, T+1, S): the nominal rollout, as ``rollout`` gives it; predicted_error
    (B, T+1): the predicted key-point error, a fraction of the length (0 at the start);
    envelope (B, T): each super step's envelope score (above 1: outside the data).
    """

    states: np.ndarray
    predicted_error: np.ndarray
    envelope: np.ndarray

    def left_envelope(self) -> np.ndarray:
        """(B,) the first super step outside the envelope of each rollout, or -1."""
        out = self.envelope > 1.0
        return np.where(out.any(axis=1), np.argmax(out, axis=1), -1)


def _require(emulator: Emulator) -> Uncertainty:
    if emulator.uncertainty is None:
        raise ConfigError(
            f"this {emulator.spec.name} emulator has no uncertainty model: fit one with "
            "`neuroanimator uncertainty EMULATOR --data FILE`"
        )
    return emulator.uncertainty


def uncertain_rollout_jax(emulator: Emulator, s0, u, f, *, key, members: int = 8):
    """One sample: s0 (S,), u (T, U), f (T, F) -> (nominal states (T+1, S), predicted error
    (T+1,), envelope (T,)), the ``members`` noisy copies' errors drawn from ``key``. Pure and
    jittable. The nominal rollout is the rollout core's; the copies step with
    ``Emulator.noisy_step``, their draws made step by step (never a (K, T, S) array)."""
    _require(emulator)
    nominal = rollout_jax(emulator, s0, u, f)

    def member(k):
        def body(s, x):
            t, ut, ft = x
            eps = jax.random.normal(jax.random.fold_in(k, t), s.shape, s.dtype)
            s1 = emulator.noisy_step(s, ut, ft, eps)
            return s1, s1

        _, traj = jax.lax.scan(body, s0, (jnp.arange(u.shape[0]), u, f))
        return jnp.concatenate([s0[None], traj], axis=0)

    copies = jax.vmap(member)(jax.random.split(key, members))  # (K, T+1, S)
    pred = jnp.median(emulator.teacher.point_error(copies, nominal[None]), axis=0)
    env = jax.vmap(lambda s, a, b: step_envelope(emulator, s, a, b))(nominal[:-1], u, f)
    return nominal, pred, env


def step_envelope(emulator: Emulator, s, u, f):
    """One sample, pure and jittable: the envelope score of the super step from s (S,) under
    u (U,), f (F,) (above 1: its input is outside the data the uncertainty model was fitted
    on); refused (``ConfigError``) for an emulator without one."""
    return _require(emulator).envelope(emulator.inputs(s, u, f)[0])


def envelope_fn(emulator: Emulator):
    """``step_envelope`` jitted over a batch: ``(s (B, S), u (B, U), f (B, F)) -> (B,)``,
    cheap enough to evaluate at every step."""
    _require(emulator)
    return jax.jit(jax.vmap(lambda s, u, f: step_envelope(emulator, s, u, f)))


@functools.partial(jax.jit, static_argnames="members")
def _uncertain_batch(emulator: Emulator, s0, u, f, keys, members: int):
    one = lambda a, b, c, k: uncertain_rollout_jax(emulator, a, b, c, key=k, members=members)  # noqa: E731
    return jax.vmap(one)(s0, u, f, keys)


def uncertain_rollout(
    emulator: Emulator, s0, u, f=None, *, members: int = 8, seed: int = 0, check_finite=True
) -> UncertainRollout:
    """Host API: ``rollout``'s inputs (checked, controls clipped) -> ``UncertainRollout``.
    ``members`` noisy copies per sample, their errors drawn with ``seed``."""
    _require(emulator)
    if members < 2:
        raise ConfigError(f"members must be at least 2, got {members}")
    s0, u, f = host_inputs(emulator.teacher, s0, u, f)
    keys = jax.random.split(jax.random.key(seed), len(s0))
    states, pred, env = (
        np.asarray(a, np.float64) for a in _uncertain_batch(emulator, s0, u, f, keys, members)
    )
    if check_finite:
        require_finite(emulator.spec, states)
    return UncertainRollout(states, pred, env)


# ---- fitting ------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class UncertaintyConfig:
    """How ``fit_uncertainty`` fits the error model: its network, its optimizer (Adam, a
    random batch per step; validation on held-back trajectories every ``eval_every`` steps,
    stopping after ``patience`` evaluations without improvement or at ``max_steps``), the
    members of the calibration rollouts and the seed."""

    hidden: tuple[int, ...] = (32, 32)
    max_steps: int = 6000
    batch_size: int = 1024
    learning_rate: float = 2e-3
    eval_every: int = 200
    patience: int = 5
    val_fraction: float = 0.25
    members: int = 8
    seed: int = 0

    def validate(self) -> None:
        if any(h < 1 for h in self.hidden) or self.max_steps < 1 or self.batch_size < 1:
            raise ConfigError("hidden widths, max_steps and batch_size must be positive")
        if self.eval_every < 1 or self.patience < 1 or self.members < 2:
            raise ConfigError("eval_every and patience must be positive, members at least 2")
        if not 0 < self.val_fraction < 1 or self.learning_rate <= 0:
            raise ConfigError("val_fraction must be in (0, 1) and learning_rate positive")


def _residuals(emulator: Emulator, data: Dataset):
    """Per (trajectory, step) pair: the network input x (N, D) and the emulator's one-step
    error in the local frame (N, S)."""
    t = emulator.teacher
    N, T = data.controls.shape[:2]
    flat = lambda a: jnp.asarray(a.reshape(N * T, a.shape[-1]), jnp.float32)  # noqa: E731
    s, s1 = flat(data.states[:, :-1]), flat(data.states[:, 1:])
    u, f = flat(data.controls), flat(data.forces)

    @jax.jit
    def one(s, u, f, s1):
        y, x = emulator.local_next(s, u, f)
        return x, y - t.to_local_next(s, s1)

    x, r = jax.vmap(one)(s, u, f, s1)
    return np.asarray(x, np.float64), np.asarray(r, np.float64)


def _envelope(x: np.ndarray) -> dict:
    """The envelope of inputs x (N, D): the normalizer, whitening, radius, center and half."""
    norm = Normalizer.fit(x)
    z = (x - np.asarray(norm.mean, np.float64)) / np.asarray(norm.std, np.float64)
    cov = np.cov(z, rowvar=False).reshape(z.shape[1], z.shape[1]) + RIDGE * np.eye(z.shape[1])
    whiten = np.linalg.inv(np.linalg.cholesky(cov))
    lo, hi = z.min(axis=0), z.max(axis=0)
    f32 = lambda a: jnp.asarray(a, jnp.float32)  # noqa: E731
    return {
        "norm": norm,
        "whiten": f32(whiten),
        "radius": f32(np.linalg.norm(z @ whiten.T, axis=1).max()),
        "center": f32((lo + hi) / 2),
        "half": f32(np.maximum((1 + BOX_MARGIN) * (hi - lo) / 2, MIN_HALF_RANGE)),
    }


def fit_uncertainty(
    emulator: Emulator,
    data: Dataset,
    config: UncertaintyConfig = UncertaintyConfig(),
    *,
    progress_fn: Callable[[dict], None] | None = None,
) -> Emulator:
    """``emulator`` with an ``Uncertainty`` fitted on ``data`` (teacher trajectories of typical
    use the emulator was not trained on): the envelope of all its inputs; the error network on
    the residuals of a (1 - val_fraction) share of its trajectories, validated on the rest; the
    scale calibrated on rollouts of the held-back trajectories, so that the median predicted
    error over their last half matches the median real one. ``progress_fn`` gets
    {stage, step, val_nll, seconds}."""
    config.validate()
    t = emulator.teacher
    if data.spec.name != t.spec.name:
        raise DatasetError(f"the dataset holds {data.spec.name!r} data, not {t.spec.name!r}")
    if data.n_trajectories < 4:
        raise DatasetError("fitting an uncertainty model needs at least 4 trajectories")
    t0 = time.perf_counter()
    train_set, val_set = data.split(config.val_fraction, seed=config.seed)
    x, r = _residuals(emulator, train_set)
    xv, rv = _residuals(emulator, val_set)
    env = _envelope(np.concatenate([x, xv]))  # the envelope of all the data's inputs
    norm = env["norm"]
    sigma0 = np.sqrt(np.mean(r**2, axis=0)) + 1e-12
    z, zv = (jnp.asarray(norm(a), jnp.float32) for a in (x, xv))
    w, wv = (jnp.asarray(a / sigma0, jnp.float32) for a in (r, rv))
    key = jax.random.key(config.seed)
    k_init, k_train = jax.random.split(key)
    net = MLP(z.shape[1], r.shape[1], config.hidden, "tanh", skip=False, key=k_init)

    def nll(net, z, w):
        # Gaussian negative log-likelihood (up to a constant) per component, each residual's
        # term capped at OUTLIER² (contacts give rare residuals far beyond the rest, which
        # would otherwise pull the fit and swamp the validation)
        ls = jnp.clip(jax.vmap(net)(z), *LOG_SIGMA_RANGE)
        return jnp.mean(2.0 * ls + jnp.minimum(w**2 * jnp.exp(-2.0 * ls), OUTLIER**2))

    opt = optax.adam(config.learning_rate)

    @eqx.filter_jit
    def run(net, state, key, z, w):
        def it(carry, k):
            net, state = carry
            idx = jax.random.randint(k, (config.batch_size,), 0, z.shape[0])
            g = eqx.filter_grad(nll)(net, z[idx], w[idx])
            upd, state = opt.update(g, state)
            return (eqx.apply_updates(net, upd), state), None

        (net, state), _ = jax.lax.scan(it, (net, state), jax.random.split(key, config.eval_every))
        return net, state

    val = eqx.filter_jit(nll)

    def report(stage: str, val_nll: float) -> None:
        if progress_fn is not None:
            seconds = time.perf_counter() - t0
            progress_fn({"stage": stage, "step": step, "val_nll": val_nll, "seconds": seconds})

    state = opt.init(eqx.filter(net, eqx.is_array))
    best, best_v, since, step = net, float(val(net, zv, wv)), 0, 0
    while step < config.max_steps and since < config.patience:
        k_train, k = jax.random.split(k_train)
        net, state = run(net, state, k, z, w)
        step += config.eval_every
        v = float(val(net, zv, wv))
        if not math.isfinite(v):
            break
        if v < best_v - 1e-4:
            best, best_v, since = net, v, 0
        else:
            since += 1
        report("error model", v)
    unc = Uncertainty(
        net=best,
        sigma0=jnp.asarray(sigma0, jnp.float32),
        scale=jnp.asarray(1.0, jnp.float32),
        **env,
    )
    emu = dataclasses.replace(emulator, uncertainty=unc)
    # calibration: the noise of one step is not independent of the next one's, so the spread
    # of the members is scaled to the real error of held-back rollouts (twice: the spread is
    # close to, not exactly, proportional to the scale)
    s0, u, f = val_set.states[:, 0], val_set.controls, val_set.forces
    real = t.point_error(val_set.states, emulator.rollout(s0, u, f, check_finite=False))
    half = slice(real.shape[1] // 2, None)
    scale = 1.0
    for _ in range(2):
        pred = uncertain_rollout(emu, s0, u, f, members=config.members, check_finite=False)
        ratio = np.median(real[:, half]) / max(np.median(pred.predicted_error[:, half]), 1e-12)
        if not math.isfinite(ratio) or ratio <= 0:
            break
        scale *= float(ratio)
        emu = dataclasses.replace(
            emu, uncertainty=dataclasses.replace(unc, scale=jnp.asarray(scale, jnp.float32))
        )
        report("calibration", best_v)
    return emu.with_metadata(
        uncertainty={
            "trajectories": int(data.n_trajectories),
            "data_seed": data.settings.get("seed"),
            "val_nll": best_v,
            "steps": step,
            "scale": scale,
            "radius": float(env["radius"]),
            "seconds": time.perf_counter() - t0,
        }
    )
