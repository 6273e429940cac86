"""ONNX export of an emulator's super step, operator chain included.

``export_onnx(emulator, path)`` converts the folded step (``rollout.fold``: the chain with the
normalizers folded into the network) with jax2onnx, from the same ``Emulator.step`` every
rollout runs, so nothing is written twice: the frame operators of free bodies and of the
dolphin, the features, the network, the Δ operator and the way back to the world frame all come
from tracing it. The graph takes a batch (dynamic size B):

    state (B, S), control (B, U), force (B, F)  ->  next_state (B, S), points (B, P, 3)
                                                    [, envelope (B,)]

Controls are clipped to the teacher's bounds as the host API clips them; ``points`` are the
teacher's key points of ``next_state`` (what a viewer draws); ``envelope``, where the emulator
has an uncertainty model, is the step's training-envelope score (above 1: the step is outside
the data the emulator was checked on; a viewer warns). ``batch=N`` fixes B instead: a graph for
one batch size, with no shape arithmetic on the batch at run time (the dynamic B costs ~500 of
the truck's ~1,360 nodes, and at batch 1 nodes are what a step's time goes to); the viewer runs
N = 1. ``float64=True`` exports the same step in double precision (inputs, weights and every
operation), for users who want it and as the check that the conversion itself is exact: in
float64 a chaotic rollout's rounding stays far below what float32 rounding alone grows into,
so onnxruntime and JAX must agree closely where in float32 they need not. The model's metadata
(``metadata_props``) holds the spec, the super step, the key points' names, the model's length
and the emulator's provenance (the command and data seed that trained it) as JSON strings under
keys prefixed ``neuroanimator.``.
"""

from __future__ import annotations

import json
import logging
import os
import warnings
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .. import __version__
from ..atomic import atomic_output
from ..emulator.emulator import Emulator
from ..emulator.rollout import batch_rollout, fold, host_inputs
from ..errors import ConfigError

INPUTS = ("state", "control", "force")
CHECK_SEED = 2718281  # the check rollouts' seed, never a training or validation seed
OUTPUTS = ("next_state", "points")


def outputs(emulator: Emulator) -> tuple[str, ...]:
    """The exported graph's outputs: ``OUTPUTS``, and ``envelope`` with an uncertainty model."""
    return OUTPUTS + (("envelope",) if emulator.uncertainty is not None else ())


def step_function(emulator: Emulator):
    """The exported function: a batched, clipped super step that also returns key points (and
    the envelope score of the step, with an uncertainty model)."""
    folded = fold(emulator)
    sp = emulator.spec
    low = jnp.asarray(sp.control_low, jnp.float32)
    high = jnp.asarray(sp.control_high, jnp.float32)
    teacher = emulator.teacher
    unc = emulator.uncertainty

    def step(s, u, f):
        # ``Emulator.step`` as it is written, its network input x kept for the envelope
        # (recomputed, x doubled the truck's exported step: its frame and features are many
        # small ops)
        y, x = jax.vmap(folded.local_next)(s, jnp.clip(u, low, high), f)
        s1 = jax.vmap(teacher.to_global)(s, y)
        out = (s1, jax.vmap(teacher.points)(s1))
        return out if unc is None else (*out, jax.vmap(unc.envelope)(x))

    return step


def as_float64(emulator: Emulator) -> Emulator:
    """The emulator with its floating-point arrays (weights, normalizers, uncertainty model)
    in float64; to be traced and run inside ``jax.enable_x64(True)``."""

    def up(x):
        if isinstance(x, np.ndarray) and np.issubdtype(x.dtype, np.floating):
            return x.astype(np.float64)
        return x.astype(jnp.float64) if eqx.is_inexact_array(x) else x

    return jax.tree.map(up, emulator)


def metadata(
    emulator: Emulator, source: str = "", batch: int | None = None, float64: bool = False
) -> dict[str, str]:
    """The ONNX model's ``metadata_props``: JSON strings a reader needs to run the step."""
    t = emulator.teacher
    return {
        "neuroanimator.version": __version__,
        "neuroanimator.spec": emulator.spec.to_json(),
        "neuroanimator.dt_super": repr(float(emulator.spec.dt_super)),
        "neuroanimator.point_names": json.dumps(list(t.point_names)),
        "neuroanimator.structure": emulator.structure,
        "neuroanimator.training": emulator.metadata_json,
        "neuroanimator.source": source,
        "neuroanimator.batch": json.dumps(batch),
        "neuroanimator.dtype": "float64" if float64 else "float32",
    }


def to_onnx_model(
    emulator: Emulator,
    source: str = "",
    batch: int | None = None,
    float64: bool = False,
    optimize: bool = False,
):
    """The emulator's super step as an ``onnx.ModelProto`` (see the module docstring): for
    any batch size, or for ``batch`` samples only; in float32, or in float64; with
    ``optimize``, as onnxruntime's basic graph rewrites leave it (:func:`_runtime_optimized`)."""
    try:
        import jax2onnx
    except ImportError:  # pragma: no cover - a dependency of the package
        raise ConfigError("ONNX export needs jax2onnx (pip install jax2onnx)") from None
    sp = emulator.spec
    if batch is not None and (isinstance(batch, bool) or int(batch) != batch or batch < 1):
        raise ConfigError(f"the batch must be a positive whole number, got {batch!r}")
    B = "B" if batch is None else int(batch)
    # jax2onnx logs a warning per untyped shape constant it drops; they are harmless
    logging.getLogger("onnx_ir").setLevel(logging.ERROR)
    with warnings.catch_warnings(), jax.enable_x64(float64):
        warnings.simplefilter("ignore", DeprecationWarning)  # its own deprecated int() calls
        model = jax2onnx.to_onnx(
            step_function(as_float64(emulator) if float64 else emulator),
            [(B, sp.nstate), (B, sp.ncontrol), (B, sp.nforce)],
            model_name=f"neuroanimator_{sp.name}",
            input_names=list(INPUTS),
            output_names=list(outputs(emulator)),
            enable_double_precision=float64,
        )
    model.producer_name = "neuroanimator"
    model.producer_version = __version__
    model.doc_string = (
        f"NeuroAnimator emulator of {sp.name!r}: one super step of {sp.dt_super:g} s "
        f"({sp.n} simulator steps); inputs state, control, force; outputs "
        + ", ".join(outputs(emulator))
    )
    if optimize:
        model = _runtime_optimized(model)
    del model.metadata_props[:]
    for k, v in metadata(emulator, source, batch, float64).items():
        entry = model.metadata_props.add()
        entry.key, entry.value = k, v
    return model


def _runtime_optimized(model):
    """``model`` rewritten by onnxruntime's basic graph optimizations (constants folded,
    redundant and identity nodes removed, semantics-preserving fusions), which use standard
    ONNX operators only and hold for every execution provider, onnxruntime-web's included. A
    runtime given the result has little left to optimize: the truck's batch-1 graph goes from
    851 to 509 nodes, and its session starts in 15 instead of 75 ms (onnxruntime, Python)."""
    import tempfile

    import onnx
    import onnxruntime as ort

    with tempfile.TemporaryDirectory() as tmp:
        src, dst = Path(tmp) / "in.onnx", Path(tmp) / "out.onnx"
        src.write_bytes(model.SerializeToString())
        so = ort.SessionOptions()
        so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_BASIC
        so.optimized_model_filepath = str(dst)
        ort.InferenceSession(str(src), so, providers=["CPUExecutionProvider"])
        out = onnx.load(str(dst))
    out.producer_name, out.producer_version = model.producer_name, model.producer_version
    out.doc_string = model.doc_string
    out.graph.name = model.graph.name
    return out


def export_onnx(
    emulator: Emulator,
    path: str | os.PathLike,
    source: str = "",
    batch: int | None = None,
    float64: bool = False,
    optimize: bool = False,
) -> Path:
    """Write the emulator's super step to ``path`` (.onnx) atomically and check it loads; for
    any batch size, or for ``batch`` samples only; in float32, or in float64 (see the module
    docstring); with ``optimize``, rewritten by onnxruntime's basic graph optimizations.

    Raises:
        ConfigError: the path is a directory or its folder cannot be written.
    """
    import onnx

    path = Path(path)
    if path.is_dir():
        raise ConfigError(f"{path} is a directory; give a file name such as model.onnx")
    model = to_onnx_model(emulator, source, batch, float64, optimize)
    onnx.checker.check_model(model)
    try:
        with atomic_output(path, ".onnx") as tmp:
            tmp.write_bytes(model.SerializeToString())
    except OSError as e:
        raise ConfigError(f"cannot write {path}: {e.strerror or e}") from None
    return path


def read_metadata(path: str | os.PathLike) -> dict:
    """The ``neuroanimator.`` metadata of an exported model, JSON values decoded."""
    import onnx

    model = onnx.load(str(path), load_external_data=False)
    out = {}
    for p in model.metadata_props:
        if p.key.startswith("neuroanimator."):
            key = p.key.removeprefix("neuroanimator.")
            try:
                out[key] = json.loads(p.value)
            except json.JSONDecodeError:
                out[key] = p.value
    return out


class OnnxStep:
    """An exported model run by onnxruntime: ``step(s, u, f)`` on batches and a host
    ``rollout`` with the shapes of ``Emulator.rollout`` (used to check an export against the
    JAX rollout). ``batch``: the batch size the graph was exported for, None for any; a
    rollout of a fixed-batch graph runs its batch in slices of that size. ``dtype``: the
    graph's float type (np.float32, or np.float64 for a double-precision export); inputs are
    converted to it."""

    def __init__(self, path: str | os.PathLike):
        import onnxruntime as ort

        opts = ort.SessionOptions()
        opts.log_severity_level = 3
        self.session = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
        b = self.session.get_inputs()[0].shape[0]
        self.batch: int | None = b if isinstance(b, int) else None
        double = self.session.get_inputs()[0].type == "tensor(double)"
        self.dtype = np.dtype(np.float64 if double else np.float32)

    def _feed(self, s, u, f) -> dict:
        feed = {k: np.asarray(a, self.dtype) for k, a in zip(INPUTS, (s, u, f), strict=True)}
        if self.batch is not None and len(feed["state"]) != self.batch:
            raise ConfigError(f"this export runs batches of {self.batch}, not {len(feed['state'])}")
        return feed

    def step(self, s, u, f):
        s1, points = self.session.run(list(OUTPUTS), self._feed(s, u, f))
        return s1, points

    def envelope(self, s, u, f) -> np.ndarray:
        """(B,) the envelope score of each step (exports of emulators with an uncertainty
        model only)."""
        if "envelope" not in {o.name for o in self.session.get_outputs()}:
            raise ConfigError("this export has no envelope output (no uncertainty model)")
        return self.session.run(["envelope"], self._feed(s, u, f))[0]

    def rollout(self, s0, u, f) -> np.ndarray:
        """s0 (B, S), u (B, T, U), f (B, T, F) -> (B, T+1, S)."""
        n = self.batch
        if n is not None and len(s0) != n and len(s0) % n == 0:
            return np.concatenate(
                [
                    self.rollout(s0[i : i + n], u[i : i + n], f[i : i + n])
                    for i in range(0, len(s0), n)
                ]
            )
        s = np.asarray(s0, self.dtype)
        out = [s]
        for t in range(u.shape[1]):
            s, _ = self.step(s, u[:, t], f[:, t])
            out.append(s)
        return np.stack(out, axis=1)


def _point_error(teacher, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per rollout, the largest key-point distance over time, as a fraction of the length."""
    pa, pb = np.asarray(teacher.points(a)), np.asarray(teacher.points(b))
    return np.linalg.norm(pa - pb, axis=-1).max(axis=(1, 2)) / teacher.spec.length


def check_export(
    emulator: Emulator, path: str | os.PathLike, seconds: float = 2.0, batch: int = 8
) -> dict:
    """Roll ``batch`` held-out typical-use starts and inputs (seed ``CHECK_SEED``; for a
    fixed-batch export, rounded up to a whole number of its batches) out for ``seconds`` with
    onnxruntime and with JAX, and compare the key points.

    Returns ``one_step_point_error`` (the largest key-point distance after the first super
    step, as a fraction of the model's length: the export's own rounding, before any
    dynamics amplify it), ``max_point_error`` / ``median_point_error`` (over rollouts, of the
    largest key-point distance over time) and ``float32_floor``: the rounding noise that any
    float32 runtime sits within, the larger of two JAX-only figures of the same kind: between
    its two float32 evaluations of the chain (folded, as every rollout runs, and unfolded;
    ``float32_unfolded``) and what a one-ulp change of the starts grows into over the rollout
    (``float32_one_ulp``). In a chaotic rollout any rounding difference grows, by an amount
    that depends on where it enters, so one such sample alone can understate it (the first
    alone was 6.7× below onnxruntime's difference in the pendulum's worst rollout on an AVX2
    machine, the second 2.9×).

    A float64 export is compared with JAX's float64 rollout of the same step instead, and
    ``float32_rounding`` (in place of the floors) is how far JAX's float32 rollout strays
    from that float64 one: what float32 itself costs over the rollout.
    """
    t = emulator.teacher
    T = max(1, round(seconds / t.spec.dt_super))
    run = OnnxStep(path)
    if run.batch is not None:  # a fixed-batch export: a whole number of its batches
        batch = -(-batch // run.batch) * run.batch
    rng = np.random.default_rng(CHECK_SEED)
    s0, u, f = host_inputs(t, *t.sample_typical(rng, batch, T))
    ref = emulator.rollout(s0, u, f)
    got = run.rollout(s0, u, f).astype(np.float64)
    head = {"seconds": T * t.spec.dt_super, "rollouts": batch, "seed": CHECK_SEED}
    if run.dtype == np.float64:
        exact = _rollout_float64(emulator, s0, u, f)
        err = _point_error(t, exact, got)
        return {
            **head,
            "dtype": "float64",
            "one_step_point_error": float(np.max(_point_error(t, exact[:, :2], got[:, :2]))),
            "max_point_error": float(np.max(err)),
            "median_point_error": float(np.median(err)),
            "float32_rounding": float(np.max(_point_error(t, exact, ref))),
        }
    unfolded = np.asarray(jax.jit(batch_rollout)(emulator, s0, u, f), np.float64)
    nudged = emulator.rollout(np.nextafter(s0, np.float32(np.inf)).astype(np.float32), u, f)
    err = _point_error(t, ref, got)
    first = _point_error(t, ref[:, :2], got[:, :2])
    floors = {
        "float32_unfolded": float(np.max(_point_error(t, ref, unfolded))),
        "float32_one_ulp": float(np.max(_point_error(t, ref, nudged))),
    }
    return {
        **head,
        "dtype": "float32",
        "one_step_point_error": float(np.max(first)),
        "max_point_error": float(np.max(err)),
        "median_point_error": float(np.median(err)),
        "float32_floor": max(floors.values()),
        **floors,
    }


def _rollout_float64(emulator: Emulator, s0, u, f) -> np.ndarray:
    """JAX's rollout, in float64, of the step a float64 export holds (the folded chain; the
    controls come clipped from ``host_inputs``): (B, T+1, S)."""
    with jax.enable_x64(True):
        x = [np.asarray(a, np.float64) for a in (s0, u, f)]
        return np.asarray(jax.jit(batch_rollout)(fold(as_float64(emulator)), *x))
