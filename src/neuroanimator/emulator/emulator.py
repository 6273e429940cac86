"""The emulator: the paper's operator chain around a network, for one sample.

x  = to_local(s, u, f)           T_x⁰   the teacher's frame
z  = normalize_in(x)             T_x^σ
dz = net(z)                      N_Φ^σ
d  = unnormalize_out(dz)         T_y^σ
s' = to_global(s, x_s + d)       T_y^Δ then T_y⁰

A normalizer of None is the identity (``fold`` moves them into the network's layers).
"""

from __future__ import annotations

import dataclasses
import json

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from ..models.base import AbstractTeacher, ModelSpec
from .compiled import CompiledEmulator
from .networks import MLP, Hierarchy
from .rollout import rollout
from .transforms import DeltaOperator, Normalizer, check_structure, make_delta
from .uncertainty import UncertainRollout, Uncertainty, uncertain_rollout


class Emulator(eqx.Module):
    """A trained (or untrained) emulator of one teacher's super step.

    ``step`` is written for one sample and is pure; batch it with ``jax.vmap``. ``rollout`` is
    the host API with exactly the shapes of ``teacher.simulate``; ``compile`` gives a handle
    for repeated calls. ``in_norm`` / ``out_norm`` None: the identity.
    """

    net: MLP | Hierarchy
    in_norm: Normalizer | None
    out_norm: Normalizer | None
    teacher: AbstractTeacher = eqx.field(static=True)
    structure: str = eqx.field(static=True)
    metadata_json: str = eqx.field(static=True, default="{}")
    delta: str = eqx.field(static=True, default="plain")
    #: the fitted error model and training envelope (``uncertainty.fit_uncertainty``), or None
    uncertainty: Uncertainty | None = None

    @property
    def spec(self) -> ModelSpec:
        return self.teacher.spec

    @property
    def metadata(self) -> dict:
        return json.loads(self.metadata_json)

    def with_metadata(self, **kw) -> Emulator:
        """A copy with ``kw`` merged into the training metadata."""
        return dataclasses.replace(self, metadata_json=json.dumps({**self.metadata, **kw}))

    def inputs(self, s, u, f):
        """The network's input x (before normalization) and the local state: one sample."""
        xs, xu, xf = self.teacher.to_local(s, u, f)
        groups = {"s": self.teacher.features(xs), "u": self.teacher.control_features(xs, xu)}
        groups["f"] = xf
        return jnp.concatenate([groups[g] for g in check_structure(self.structure)]), xs

    def delta_op(self) -> DeltaOperator:
        return make_delta(self.delta, self.teacher)

    def local_next(self, s, u, f):
        """The chain up to T_y⁰: (the next state in the local frame of s, the network input x)."""
        x, xs = self.inputs(s, u, f)
        z = x if self.in_norm is None else self.in_norm(x)
        d = self.net(z)
        if self.out_norm is not None:
            d = self.out_norm.inverse(d)
        return xs + self.delta_op().apply(xs, d), x

    def step(self, s, u, f):
        """One super step: s (nstate,), u (ncontrol,), f (nforce,) -> s' (nstate,)."""
        return self.teacher.to_global(s, self.local_next(s, u, f)[0])

    def noisy_step(self, s, u, f, eps):
        """``step`` with an error drawn from the uncertainty model: eps (nstate,) standard
        normal scales its one-step error deviation, added to the local next state."""
        y, x = self.local_next(s, u, f)
        return self.teacher.to_global(s, y + eps * self.uncertainty.sigma(x))

    def rollout(
        self,
        s0,
        u,
        f=None,
        *,
        check_finite: bool = True,
        uncertainty: bool = False,
        members: int = 8,
        seed: int = 0,
    ) -> np.ndarray | UncertainRollout:
        """Emulate from s0 (B, S) under u (B, T, U), f (B, T, F) or None -> (B, T+1, S) float64,
        as ``teacher.simulate`` (inputs checked, controls clipped). A rollout that turns
        non-finite raises ModelError naming the super step, unless ``check_finite`` is
        False (then it is returned as it is). With ``uncertainty`` (an emulator with a fitted
        uncertainty model): an ``UncertainRollout`` of the states, the predicted key-point
        error of every super step and its envelope score, from ``members`` noisy copies whose
        errors are drawn with ``seed``."""
        if uncertainty:
            return uncertain_rollout(
                self, s0, u, f, members=members, seed=seed, check_finite=check_finite
            )
        return rollout(self, s0, u, f, check_finite=check_finite)

    def compile(self, backend: str = "auto", kernel_max_batch: int = 32) -> CompiledEmulator:
        """A handle holding this emulator's compiled (folded) rollout and step; keep it for
        repeated calls. ``backend``: "auto" (host kernel for small batches and ``step``, XLA
        for large batches), "kernel" or "xla" (see ``CompiledEmulator``)."""
        return CompiledEmulator(self, backend, kernel_max_batch)
