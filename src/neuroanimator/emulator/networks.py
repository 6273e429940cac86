"""Networks N_Φ: the paper's one-hidden-layer sigmoid MLP by default, any width, depth and
activation, with an optional linear skip from input to output (a cheap linear model the
hidden units only have to correct)."""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp

from ..errors import ConfigError

ACTIVATIONS = {
    "sigmoid": jax.nn.sigmoid,
    "tanh": jnp.tanh,
    "relu": jax.nn.relu,
    "gelu": jax.nn.gelu,
    "silu": jax.nn.silu,
}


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
        if activation not in ACTIVATIONS:
            raise ConfigError(
                f"unknown activation {activation!r}; choose from {', '.join(ACTIVATIONS)}"
            )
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
        h = z
        for w, b in zip(self.weights[:-1], self.biases[:-1], strict=True):
            h = act(w @ h + b)
        y = self.weights[-1] @ h + self.biases[-1]
        if self.skip is not None:
            y = y + self.skip @ z
        return y
