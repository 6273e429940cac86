"""Networks N_Φ: the paper's one-hidden-layer sigmoid MLP by default, any width, depth and
activation, with an optional linear skip from input to output (a cheap linear model the
hidden units only have to correct)."""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..errors import ConfigError

ACTIVATIONS = {
    "sigmoid": jax.nn.sigmoid,
    "tanh": jnp.tanh,
    "relu": jax.nn.relu,
    "gelu": jax.nn.gelu,
    "silu": jax.nn.silu,
    # x / (1 + |x|): tanh's shape without a transcendental function, the cheapest smooth one
    "softsign": jax.nn.soft_sign,
}


def check_activation(name: str) -> None:
    """Refuse an activation that is not one of ``ACTIVATIONS`` (ConfigError naming them)."""
    if name not in ACTIVATIONS:
        raise ConfigError(f"unknown activation {name!r}; choose from {', '.join(ACTIVATIONS)}")


class MLP(eqx.Module):
    """y = W_out·σ(…σ(W_1·z + b_1)…) + b_out  [+ W_skip·z].  Written for one sample: z (n_in,)."""

    weights: list[jnp.ndarray]
    biases: list[jnp.ndarray]
    skip: jnp.ndarray | None
    activation: str = eqx.field(static=True)

    def __init__(
        self,
        n_in: int,
        n_out: int,
        hidden: tuple[int, ...] = (64,),
        activation: str = "sigmoid",
        skip: bool = True,
        *,
        key: jax.Array,
    ):
        check_activation(activation)
        sizes = (n_in, *hidden, n_out)
        keys = jax.random.split(key, len(sizes))
        self.weights, self.biases = [], []
        for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:], strict=True)):
            last = i == len(sizes) - 2
            scale = (0.1 if last else 1.0) / math.sqrt(a)
            if activation == "sigmoid" and not last:
                scale *= 4.0  # sigmoid's slope at 0 is 1/4
            self.weights.append(scale * jax.random.normal(keys[i], (b, a), jnp.float32))
            self.biases.append(jnp.zeros((b,), jnp.float32))
        self.skip = jnp.zeros((n_out, n_in), jnp.float32) if skip else None
        self.activation = activation

    @property
    def hidden(self) -> tuple[int, ...]:
        return tuple(int(w.shape[0]) for w in self.weights[:-1])

    @property
    def n_params(self) -> int:
        n = sum(w.size + b.size for w, b in zip(self.weights, self.biases, strict=True))
        return int(n + (self.skip.size if self.skip is not None else 0))

    def __call__(self, z):
        act = ACTIVATIONS[self.activation]
        # z is computed once, then multiplied: without the barrier XLA:CPU compiles z's
        # producers (the features, a parent's output) together with the products that read z
        # (the first layer, the skip), and the lander's scanned step took 2x as long at batch 8
        # and 1.25x at 1024 (JAX 0.10, 2 cores; benchmarks/RESULTS.md); the host kernel
        # passes the barrier through
        z = jax.lax.optimization_barrier(z)
        h = z
        for w, b in zip(self.weights[:-1], self.biases[:-1], strict=True):
            h = act(w @ h + b)
        y = self.weights[-1] @ h + self.biases[-1]
        if self.skip is not None:
            y = y + self.skip @ z
        return y


class Hierarchy(eqx.Module):
    """A tree of MLPs (DESIGN §4), one per group of tightly coupled variables, with the call
    signature of ``MLP``: normalized input z (n_in,) -> normalized output (n_out,).

    Sub-network k reads the entries ``inputs[k]`` of z and, unless it is the root, the whole
    output of its parent (parents come before their children); it emits its outputs
    ``outputs[k]`` (indices into the network's output vector) followed by ``latent[k]`` extra
    features, which only its children read (trained end to end through them). Every output
    index is produced by exactly one sub-network.
    """

    nets: list[MLP]
    names: tuple[str, ...] = eqx.field(static=True)
    parents: tuple[int, ...] = eqx.field(static=True)
    inputs: tuple[tuple[int, ...], ...] = eqx.field(static=True)
    outputs: tuple[tuple[int, ...], ...] = eqx.field(static=True)
    latent: tuple[int, ...] = eqx.field(static=True)
    n_out: int = eqx.field(static=True)

    def __init__(
        self,
        groups: list[dict],
        n_in: int,
        n_out: int,
        hidden: tuple[int, ...] = (64,),
        activation: str = "sigmoid",
        skip: bool = True,
        *,
        key: jax.Array,
    ):
        """Args:
        groups: one dict per sub-network, parents first: ``name``, ``parent`` (index into
            ``groups``, -1 for the root), ``inputs`` and ``outputs`` (index sequences), and
            optionally ``latent`` (int, default 0) and ``hidden`` (widths; default ``hidden``).
        n_in, n_out: sizes of the whole network's input and output.
        """
        check_groups(groups, n_in, n_out)
        keys = jax.random.split(key, len(groups))
        self.nets = []
        for g, k in zip(groups, keys, strict=True):
            width = len(g["inputs"]) + (_emitted(groups[g["parent"]]) if g["parent"] >= 0 else 0)
            h = tuple(g.get("hidden", hidden))
            self.nets.append(MLP(width, _emitted(g), h, activation, skip, key=k))
        self.names = tuple(str(g["name"]) for g in groups)
        self.parents = tuple(int(g["parent"]) for g in groups)
        self.inputs = tuple(tuple(int(i) for i in g["inputs"]) for g in groups)
        self.outputs = tuple(tuple(int(i) for i in g["outputs"]) for g in groups)
        self.latent = tuple(int(g.get("latent", 0)) for g in groups)
        self.n_out = int(n_out)

    @property
    def groups(self) -> list[dict]:
        """The tree as ``__init__`` takes it (with each sub-network's hidden widths)."""
        return [
            {
                "name": n,
                "parent": p,
                "inputs": list(i),
                "outputs": list(o),
                "latent": lt,
                "hidden": list(net.hidden),
            }
            for n, p, i, o, lt, net in zip(
                self.names,
                self.parents,
                self.inputs,
                self.outputs,
                self.latent,
                self.nets,
                strict=True,
            )
        ]

    @property
    def hidden(self) -> tuple[int, ...]:
        """The root's hidden widths."""
        return self.nets[0].hidden

    @property
    def activation(self) -> str:
        return self.nets[0].activation

    @property
    def n_params(self) -> int:
        return int(sum(net.n_params for net in self.nets))

    def __call__(self, z):
        emitted = []
        for net, p, idx in zip(self.nets, self.parents, self.inputs, strict=True):
            x = z[np.asarray(idx)]
            if p >= 0:
                x = jnp.concatenate([x, emitted[p]])
            emitted.append(net(x))
        y = jnp.concatenate([e[: len(o)] for e, o in zip(emitted, self.outputs, strict=True)])
        order = np.argsort(np.concatenate([np.asarray(o, dtype=np.int64) for o in self.outputs]))
        return y[order]


def _emitted(group: dict) -> int:
    return len(group["outputs"]) + int(group.get("latent", 0))


def check_groups(groups: list[dict], n_in: int, n_out: int) -> None:
    """Raise ``ConfigError`` unless ``groups`` describe a valid tree over n_in inputs and a
    partition of the n_out outputs."""
    if not groups:
        raise ConfigError("a hierarchy needs at least one sub-network")
    seen: list[int] = []
    for k, g in enumerate(groups):
        try:
            p, ins, outs = int(g["parent"]), list(g["inputs"]), list(g["outputs"])
        except (KeyError, TypeError, ValueError):
            raise ConfigError(f"sub-network {k}: needs parent, inputs and outputs") from None
        if (k == 0) != (p < 0) or p >= k:
            raise ConfigError(
                f"sub-network {k}: the first one is the root, every other one's parent "
                "comes before it"
            )
        if any(not 0 <= i < n_in for i in ins) or not ins and p < 0:
            raise ConfigError(f"sub-network {k}: input indices outside 0..{n_in - 1}")
        if int(g.get("latent", 0)) < 0 or not outs and not int(g.get("latent", 0)):
            raise ConfigError(f"sub-network {k}: emits nothing")
        seen += outs
    if sorted(seen) != list(range(n_out)):
        raise ConfigError(f"the sub-networks' outputs must cover 0..{n_out - 1} exactly once")
