"""Training: fit the normalizers on the data, then the network on normalized Δ-states.

The loss is the paper's normalized-Δ mean-squared error, optionally over an unrolled window of
``unroll`` super steps (the emulator fed its own predictions), which is what keeps long
rollouts stable. Each epoch is one jitted ``lax.scan`` over mini-batches drawn on the device.
Training stops by itself when the validation loss has not improved for ``patience`` epochs
(the learning rate is halved after ``decay_patience`` epochs without improvement), or at
``max_epochs`` or ``max_seconds``; the best parameters on the validation set are kept.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax

from ..data.dataset import Dataset
from ..errors import ConfigError, DatasetError
from ..models.base import AbstractTeacher
from .emulator import Emulator
from .networks import MLP, Hierarchy, check_activation
from .rollout import rollout_jax
from .transforms import DELTAS, Normalizer, check_structure, make_delta

OPTIMIZERS = ("adam", "sgd", "lbfgs")
NETWORKS = ("mlp", "hierarchy")


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Settings of one training run (the CLI's ``train`` options map onto these fields).

    Attributes:
        hidden: hidden layer widths; the paper's default is one sigmoid layer.
        activation: hidden activation (sigmoid, tanh, relu, gelu, silu).
        skip: add a linear input-to-output path beside the hidden layers.
        structure: which groups feed the network: suf, sf, su or s.
        delta: T_y^Δ, "plain" (the paper) or "kinematic" (positions from velocities).
        optimizer: adam (default), sgd (with momentum) or lbfgs (full batch).
        learning_rate: initial step size (Adam, SGD).
        momentum: SGD momentum.
        batch_size: windows per mini-batch.
        unroll: super steps per training window (1 = the paper's one-step loss).
        steps_per_epoch: mini-batches (or L-BFGS iterations) between validations.
        max_epochs, max_seconds: hard limits; training normally stops earlier by itself.
        patience: epochs without validation improvement before stopping.
        decay_patience: epochs without improvement before the learning rate is halved.
        val_fraction: share of trajectories held out for validation.
        seed: initialization, split and mini-batch sampling.
        network: "mlp" (one network) or "hierarchy" (a tree of sub-networks from the
            teacher's ``hierarchy_groups``, each with the widths ``hidden``).
        latent: features each hierarchy root emits for its children beside its outputs.
        mirror: add the mirror image of every training and validation trajectory (the
            teacher's ``reflection``; refused for a model that declares none), so that a
            symmetric model's emulator learns both sides of each motion (the dolphin's left
            and right turns) from the same simulated data. The split into training and
            validation trajectories is made first, so no image crosses it.
    """

    hidden: tuple[int, ...] = (64,)
    activation: str = "sigmoid"
    skip: bool = True
    structure: str = "suf"
    delta: str = "plain"
    optimizer: str = "adam"
    learning_rate: float = 3e-3
    momentum: float = 0.9
    batch_size: int = 256
    unroll: int = 1
    steps_per_epoch: int = 500
    max_epochs: int = 400
    max_seconds: float = 600.0
    patience: int = 12
    decay_patience: int = 4
    val_fraction: float = 0.1
    seed: int = 0
    network: str = "mlp"
    latent: int = 16
    mirror: bool = False

    def validate(self) -> None:
        check_structure(self.structure)
        if self.delta not in DELTAS:
            raise ConfigError(
                f"unknown delta operator {self.delta!r}; choose from plain, kinematic"
            )
        check_activation(self.activation)
        if self.optimizer not in OPTIMIZERS:
            raise ConfigError(
                f"unknown optimizer {self.optimizer!r}; choose from {', '.join(OPTIMIZERS)}"
            )
        if self.network not in NETWORKS:
            raise ConfigError(f"unknown network {self.network!r}; choose from mlp, hierarchy")
        if self.latent < 0:
            raise ConfigError("latent must be non-negative")
        if not self.hidden:
            raise ConfigError("the network needs at least one hidden layer")
        if any(h < 1 for h in self.hidden) or self.unroll < 1 or self.batch_size < 1:
            raise ConfigError("hidden widths, unroll and batch_size must be positive")
        if self.steps_per_epoch < 1 or self.max_epochs < 1 or self.learning_rate <= 0:
            raise ConfigError("steps_per_epoch, max_epochs and learning_rate must be positive")

    def continuing(self, init: Emulator | None) -> TrainConfig:
        """This config as a run continuing from ``init`` really trains: the network settings
        (widths, activation, skip path, structure, Δ operator, network kind, a hierarchy's
        latent features) are those of ``init``'s network, which ``train`` keeps, not this
        config's. Without ``init``: self."""
        if init is None:
            return self
        net = init.net
        hierarchy = isinstance(net, Hierarchy)
        return dataclasses.replace(
            self,
            hidden=net.hidden,  # a hierarchy's: its root's
            activation=net.activation,
            skip=(net.nets[0] if hierarchy else net).skip is not None,
            structure=init.structure,
            delta=init.delta,
            network="hierarchy" if hierarchy else "mlp",
            latent=net.latent[0] if hierarchy else self.latent,  # what the root emits
        )


@dataclasses.dataclass
class TrainResult:
    emulator: Emulator
    history: list[dict]
    best_val: float
    epochs: int
    seconds: float
    stopped_because: str


def _pairs(teacher: AbstractTeacher, data: Dataset, structure: str):
    """For every (trajectory, step) pair: the network input x, the local state x_s and its
    observed local change Δ (before T_y^Δ's inverse), as jnp arrays."""
    dummy = Emulator(None, None, None, teacher, structure)  # type: ignore[arg-type]
    N, T = data.controls.shape[:2]  # explicit sizes: a group may be empty (no pushes)
    s = jnp.asarray(data.states[:, :-1].reshape(N * T, data.states.shape[-1]))
    s1 = jnp.asarray(data.states[:, 1:].reshape(N * T, data.states.shape[-1]))
    u = jnp.asarray(data.controls.reshape(N * T, data.controls.shape[-1]))
    f = jnp.asarray(data.forces.reshape(N * T, data.forces.shape[-1]))
    x, xs = jax.vmap(dummy.inputs)(s, u, f)
    return x, xs, jax.vmap(teacher.to_local_next)(s, s1) - xs


def init_emulator(
    teacher: AbstractTeacher, data: Dataset, config: TrainConfig, *, key, pairs=None
) -> Emulator:
    """An untrained emulator whose normalizers are fitted on ``data`` (or on its ``_pairs``,
    where the caller has them already)."""
    x, xs, d = _pairs(teacher, data, config.structure) if pairs is None else pairs
    d = make_delta(config.delta, teacher).residual(xs, d)  # the network's targets
    n_in, n_out = x.shape[-1], d.shape[-1]
    if config.network == "hierarchy":
        groups = teacher.hierarchy_groups(config.structure, config.latent)
        if groups is None:
            raise ConfigError(f"the {teacher.spec.name} model defines no hierarchy_groups")
        net = Hierarchy(
            groups,
            n_in,
            n_out,
            config.hidden,
            config.activation,
            config.skip,
            key=key,
        )
    else:
        net = MLP(n_in, n_out, config.hidden, config.activation, config.skip, key=key)
    return Emulator(
        net,
        Normalizer.fit(np.asarray(x)),
        Normalizer.fit(np.asarray(d)),
        teacher,
        config.structure,
        delta=config.delta,
    )


def _window_loss(emu: Emulator, s, u, f, scale):
    """Mean squared error of a K-step rollout, each local state component divided by
    ``scale`` (the spread of its one-step change): s (K+1, S), u (K, U), f (K, F). For K = 1
    and the plain Δ operator this is the paper's normalized-Δ mean squared error."""
    pred = rollout_jax(emu, s[0], u, f)[1:]  # (K, S), the emulator fed its own predictions
    local = jax.vmap(emu.teacher.to_local_next)
    err = (local(s[1:], pred) - local(s[1:], s[1:])) / scale
    return jnp.mean(jnp.mean(err**2, axis=-1))


def _batch_loss(params, static, S, U, F, idx, t0, K, scale):
    emu = eqx.combine(params, static)
    win = lambda i, t: (  # noqa: E731
        jax.lax.dynamic_slice_in_dim(S[i], t, K + 1),
        jax.lax.dynamic_slice_in_dim(U[i], t, K),
        jax.lax.dynamic_slice_in_dim(F[i], t, K),
    )
    s, u, f = jax.vmap(win)(idx, t0)
    return jnp.mean(jax.vmap(lambda a, b, c: _window_loss(emu, a, b, c, scale))(s, u, f))


def _trainable(emu: Emulator):
    """Only the network's weights are trained; the normalizers stay as fitted."""
    filt = jax.tree_util.tree_map(lambda _: False, emu)
    filt = eqx.tree_at(lambda e: e.net, filt, replace=jax.tree_util.tree_map(eqx.is_array, emu.net))
    return eqx.partition(emu, filt)


def train(
    teacher: AbstractTeacher,
    data: Dataset,
    config: TrainConfig = TrainConfig(),
    *,
    key: jax.Array | None = None,
    progress_fn: Callable[[dict], None] | None = None,
    checkpoint_fn: Callable[[Emulator, dict], None] | None = None,
    init: Emulator | None = None,
) -> TrainResult:
    """Train an emulator of ``teacher`` on ``data``.

    Args:
        key: PRNG key (default: from ``config.seed``).
        progress_fn: called after every epoch with {epoch, train_loss, val_loss, lr, seconds}.
        checkpoint_fn: called with (best emulator, info) whenever the validation loss improves
            (at most every 20 s) and once at the end.
        init: an emulator to continue from (fine-tuning, e.g. with a longer ``unroll``): its
            network, normalizers, structure and Δ operator are kept; ``config``'s network
            settings are then ignored.
    """
    config.validate()
    if data.spec.name != teacher.spec.name:
        raise DatasetError(f"the dataset holds {data.spec.name!r} data, not {teacher.spec.name!r}")
    T = data.states.shape[1] - 1
    K = config.unroll
    if K > T:
        raise DatasetError(f"unroll={K} is longer than the dataset's trajectories ({T} steps)")
    key = jax.random.key(config.seed) if key is None else key
    k_init, k_train = jax.random.split(key)
    train_set, val_set = data.split(config.val_fraction, seed=config.seed)
    if config.mirror:
        reflection = teacher.reflection()
        if reflection is None:
            raise ConfigError(
                f"the {teacher.spec.name} model declares no mirror symmetry: train it "
                "without --mirror"
            )
        train_set, val_set = train_set.with_mirror(reflection), val_set.with_mirror(reflection)
    if init is not None and init.teacher.spec.name != teacher.spec.name:
        raise DatasetError(
            f"cannot continue a {init.teacher.spec.name!r} emulator on {teacher.spec.name!r}"
        )
    pairs = _pairs(teacher, train_set, init.structure if init is not None else config.structure)
    # the loss divides each local component by the spread of its one-step change
    scale = Normalizer.fit(np.asarray(pairs[2])).std
    if init is not None:
        # a fitted uncertainty model describes the network before this training: dropped
        emu = dataclasses.replace(init, teacher=teacher, uncertainty=None)
    else:
        emu = init_emulator(teacher, train_set, config, key=k_init, pairs=pairs)
    params, static = _trainable(emu)

    f32 = lambda a: jnp.asarray(a, jnp.float32)  # noqa: E731
    S, U, F = f32(train_set.states), f32(train_set.controls), f32(train_set.forces)
    Sv, Uv, Fv = f32(val_set.states), f32(val_set.controls), f32(val_set.forces)
    # a fixed set of validation windows covering every trajectory and start
    nv = val_set.n_trajectories
    vi, vt = np.meshgrid(np.arange(nv), np.arange(0, T - K + 1, max(1, K // 2)), indexing="ij")
    vi, vt = jnp.asarray(vi.ravel()), jnp.asarray(vt.ravel())
    max_val = 32768
    if vi.size > max_val:
        sel = np.random.default_rng(config.seed).choice(vi.size, max_val, replace=False)
        vi, vt = vi[sel], vt[sel]

    # data enter the jitted functions as arguments: closed over, XLA would constant-fold them
    @jax.jit
    def _val_loss(p, Sv, Uv, Fv, vi, vt, scale):
        return _batch_loss(p, static, Sv, Uv, Fv, vi, vt, K, scale)

    def val_loss(p):
        return _val_loss(p, Sv, Uv, Fv, vi, vt, scale)

    if config.optimizer == "lbfgs":
        opt = optax.lbfgs()
        n_full = min(65536, S.shape[0] * (T - K + 1))
        rng = np.random.default_rng(config.seed + 1)
        fi = jnp.asarray(rng.integers(0, S.shape[0], n_full))
        ft = jnp.asarray(rng.integers(0, T - K + 1, n_full))

        @jax.jit
        def _epoch(p, state, k, lr, S, U, F, fi, ft, scale):
            full = lambda p: _batch_loss(p, static, S, U, F, fi, ft, K, scale)  # noqa: E731
            vg = optax.value_and_grad_from_state(full)

            def it(carry, _):
                p, state = carry
                v, g = vg(p, state=state)
                upd, state = opt.update(g, state, p, value=v, grad=g, value_fn=full)
                return (optax.apply_updates(p, upd), state), v

            (p, state), vs = jax.lax.scan(it, (p, state), None, length=config.steps_per_epoch)
            return p, state, jnp.mean(vs)

        def epoch(p, state, k, lr):
            return _epoch(p, state, k, lr, S, U, F, fi, ft, scale)

        state = opt.init(params)
    else:
        if config.optimizer == "adam":
            opt = optax.inject_hyperparams(optax.adam)(learning_rate=config.learning_rate)
        else:
            opt = optax.inject_hyperparams(optax.sgd)(
                learning_rate=config.learning_rate, momentum=config.momentum
            )
        state = opt.init(params)
        N = S.shape[0]

        @jax.jit
        def _epoch(p, state, k, lr, S, U, F, scale):
            state.hyperparams["learning_rate"] = lr

            def it(carry, kk):
                p, state = carry
                ka, kb = jax.random.split(kk)
                idx = jax.random.randint(ka, (config.batch_size,), 0, N)
                t0 = jax.random.randint(kb, (config.batch_size,), 0, T - K + 1)
                v, g = jax.value_and_grad(_batch_loss)(p, static, S, U, F, idx, t0, K, scale)
                upd, state = opt.update(g, state, p)
                return (optax.apply_updates(p, upd), state), v

            keys = jax.random.split(k, config.steps_per_epoch)
            (p, state), vs = jax.lax.scan(it, (p, state), keys)
            return p, state, jnp.mean(vs)

        def epoch(p, state, k, lr):
            return _epoch(p, state, k, lr, S, U, F, scale)

    best_p, best_val = params, float(val_loss(params))
    history: list[dict] = []
    lr = config.learning_rate
    since_best, since_decay = 0, 0
    t_start = time.perf_counter()
    last_ckpt = -math.inf
    stopped = "max_epochs"
    ep = 0
    for ep in range(1, config.max_epochs + 1):
        k_train, k = jax.random.split(k_train)
        params, state, tr = epoch(params, state, k, jnp.float32(lr))
        v = float(val_loss(params))
        elapsed = time.perf_counter() - t_start
        if not math.isfinite(v):
            stopped = "diverged (validation loss not finite); kept the best parameters"
            break
        improved = v < best_val * (1 - 1e-4)
        if improved:
            best_p, best_val, since_best, since_decay = params, v, 0, 0
        else:
            since_best += 1
            since_decay += 1
        rec = {
            "epoch": ep,
            "train_loss": float(tr),
            "val_loss": v,
            "best_val": best_val,
            "lr": lr,
            "seconds": elapsed,
        }
        history.append(rec)
        if progress_fn is not None:
            progress_fn(rec)
        if improved and checkpoint_fn is not None and elapsed - last_ckpt > 20:
            checkpoint_fn(eqx.combine(best_p, static), rec)
            last_ckpt = elapsed
        if since_best >= config.patience:
            stopped = f"validation loss did not improve for {config.patience} epochs"
            break
        if since_decay >= config.decay_patience and config.optimizer != "lbfgs":
            lr *= 0.5
            since_decay = 0
            if lr < config.learning_rate * 1e-3:
                stopped = "learning rate decayed 1000-fold without further improvement"
                break
        if elapsed > config.max_seconds:
            stopped = f"time limit ({config.max_seconds:.0f} s)"
            break
    best = eqx.combine(best_p, static)
    seconds = time.perf_counter() - t_start
    if checkpoint_fn is not None:
        checkpoint_fn(best, history[-1] if history else {})
    return TrainResult(best, history, best_val, ep, seconds, stopped)
