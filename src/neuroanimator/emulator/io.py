"""Emulator directories: ``emulator.json`` (everything but the weights) and ``weights.npz``
(plain arrays, read with ``allow_pickle=False``: loading can never execute code).

Writes are atomic (``neuroanimator.atomic.write_directory``): at every moment the path holds
either the previous emulator or the new one, and an interrupted save leaves the previous one
intact.
"""

from __future__ import annotations

import json
import os
import platform
import tokenize
import zipfile
from importlib import resources
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..atomic import write_directory
from ..errors import ConfigError, EmulatorError
from ..models import emulator_dir, from_record
from ..models.base import AbstractTeacher, ModelError, ModelSpec
from .emulator import Emulator
from .networks import MLP, Hierarchy, check_groups
from .transforms import Normalizer, check_structure, make_delta
from .uncertainty import Uncertainty

FORMAT = "neuroanimator-emulator-1"


def library_versions() -> dict[str, str]:
    import equinox
    import mujoco
    import optax

    from .. import __version__

    return {
        "neuroanimator": __version__,
        "python": platform.python_version(),
        "jax": jax.__version__,
        "equinox": equinox.__version__,
        "optax": optax.__version__,
        "mujoco": mujoco.__version__,
        "numpy": np.__version__,
    }


def save(emulator: Emulator, path: str | os.PathLike) -> Path:
    """Write ``emulator`` to directory ``path`` atomically (replacing what was there).

    Raises:
        EmulatorError: the emulator has no normalizers (a ``fold``-ed one): save the original.
    """
    if emulator.in_norm is None or emulator.out_norm is None:
        raise EmulatorError(
            "cannot save an emulator without normalizers (a folded one, see fold): "
            "save the emulator it was folded from"
        )
    net = emulator.net
    if isinstance(net, Hierarchy):
        arrays = {}
        for k, sub in enumerate(net.nets):
            arrays |= {f"n{k}_{name}": a for name, a in _mlp_arrays(sub).items()}
        network = {
            "kind": "hierarchy",
            "n_in": int(emulator.in_norm.mean.shape[0]),
            "n_out": net.n_out,
            "activation": net.activation,
            "skip": net.nets[0].skip is not None,
            "n_params": net.n_params,
            "groups": net.groups,
        }
    else:
        arrays = _mlp_arrays(net)
        network = {
            "kind": "mlp",
            "n_in": int(net.weights[0].shape[1]),
            "n_out": int(net.weights[-1].shape[0]),
            "hidden": list(net.hidden),
            "activation": net.activation,
            "skip": net.skip is not None,
            "n_params": net.n_params,
        }
    meta = {
        "format": FORMAT,
        "model": emulator.spec.name,
        "spec": emulator.spec.to_dict(),
        "encoding_version": emulator.teacher.encoding_version,
        "structure": emulator.structure,
        "delta": emulator.delta,
        "network": network,
        "super_step_s": emulator.spec.dt_super,
        "normalizers": {"input": emulator.in_norm.to_json(), "output": emulator.out_norm.to_json()},
        "training": emulator.metadata,
        "versions": library_versions(),
    }

    unc = emulator.uncertainty
    if unc is not None:
        arrays |= {f"u_{name}": a for name, a in _mlp_arrays(unc.net).items()}
        arrays |= {f"u_{name}": np.asarray(getattr(unc, name)) for name in _UNCERTAINTY_ARRAYS}
        meta["uncertainty"] = {"hidden": list(unc.net.hidden), "normalizer": unc.norm.to_json()}

    def fill(tmp: Path) -> None:
        record = emulator.teacher.write_files(tmp)
        if record.get("kind") != "registered":
            meta["teacher"] = record
        np.savez(tmp / "weights.npz", **arrays)
        (tmp / "emulator.json").write_text(json.dumps(meta, indent=1) + "\n")

    return write_directory(path, fill)


#: the uncertainty model's arrays beside its network's, as stored (``u_NAME``)
_UNCERTAINTY_ARRAYS = ("sigma0", "scale", "whiten", "radius", "center", "half")


def _load_uncertainty(p: Path, arrays: dict, desc: dict, n_in: int, nstate: int) -> Uncertainty:
    """The uncertainty model described by ``desc`` (emulator.json) with its arrays, every
    shape checked against the emulator's input and state sizes."""
    net = _load_mlp(p, arrays, "u_", n_in, nstate, desc["hidden"], "tanh", False)
    want = {
        "sigma0": (nstate,),
        "scale": (),
        "whiten": (n_in, n_in),
        "radius": (),
        "center": (n_in,),
        "half": (n_in,),
    }
    got = {k: jnp.asarray(arrays[f"u_{k}"], jnp.float32) for k in _UNCERTAINTY_ARRAYS}
    for k, shape in want.items():
        if got[k].shape != shape:
            raise EmulatorError(
                f"{p}/weights.npz: uncertainty array {k!r} of shape {got[k].shape}, "
                f"expected {shape}"
            )
    norm = Normalizer.from_json(desc["normalizer"])
    if norm.mean.shape != (n_in,) or norm.std.shape != (n_in,):
        raise EmulatorError(f"{p}/emulator.json: the uncertainty normalizer's size is not {n_in}")
    if not all(float(got[k]) > 0 for k in ("scale", "radius")) or not bool(
        jnp.all(got["half"] > 0) & jnp.all(got["sigma0"] > 0)
    ):
        raise EmulatorError(f"{p}/weights.npz: uncertainty scales must be positive")
    return Uncertainty(norm=norm, net=net, **got)


def _mlp_arrays(net: MLP) -> dict[str, np.ndarray]:
    arrays = {f"w{i}": np.asarray(w) for i, w in enumerate(net.weights)}
    arrays |= {f"b{i}": np.asarray(b) for i, b in enumerate(net.biases)}
    if net.skip is not None:
        arrays["skip"] = np.asarray(net.skip)
    return arrays


def _shapes(cls, *args, **kw):
    """``cls(*args, **kw, key=...)`` with its arrays as shapes only (``eqx.filter_eval_shape``):
    the structure a file's arrays are checked against and filled into."""
    return eqx.filter_eval_shape(cls, *args, **kw, key=jax.random.key(0))


def _load_mlp(
    p: Path, arrays: dict, prefix: str, n_in: int, n_out: int, hidden, activation: str, skip
) -> MLP:
    """An MLP of the given sizes with the weights ``{prefix}w0``… from ``arrays``, every shape
    checked."""
    nl = len(hidden) + 1
    # the expected shapes, without drawing the random initial weights (that compiled ~30
    # small XLA functions, 2 s of every load: measured)
    net = _shapes(MLP, n_in, n_out, tuple(hidden), activation, bool(skip))
    weights = [jnp.asarray(arrays[f"{prefix}w{i}"], jnp.float32) for i in range(nl)]
    biases = [jnp.asarray(arrays[f"{prefix}b{i}"], jnp.float32) for i in range(nl)]
    for a, b in zip(weights + biases, net.weights + net.biases, strict=True):
        if a.shape != b.shape:
            raise EmulatorError(f"{p}/weights.npz: array of shape {a.shape}, expected {b.shape}")
    sk = jnp.asarray(arrays[f"{prefix}skip"], jnp.float32) if skip else None
    if sk is not None and sk.shape != net.skip.shape:
        raise EmulatorError(f"{p}/weights.npz: skip weights of shape {sk.shape}")
    net = MLP.__new__(MLP)
    object.__setattr__(net, "weights", weights)
    object.__setattr__(net, "biases", biases)
    object.__setattr__(net, "skip", sk)
    object.__setattr__(net, "activation", activation)
    return net


#: the largest emulator.json and weights read (real ones are a few kB and a few MB)
MAX_JSON_BYTES, MAX_WEIGHT_BYTES = 16 << 20, 4 << 30


def _check_member(p: Path, name: str) -> None:
    """An emulator's file must be a regular file inside its directory: not a link (out of the
    directory, or to a device that never ends) and, for the JSON, of a sane size."""
    f = p / name
    if f.is_symlink() or (f.exists() and not f.is_file()):
        raise EmulatorError(f"{f}: not a regular file (links are not followed)")
    if name.endswith(".json") and f.exists() and f.stat().st_size > MAX_JSON_BYTES:
        raise EmulatorError(f"{f}: {f.stat().st_size} bytes, not an emulator description")


def _read_weights(path: Path) -> dict[str, np.ndarray]:
    """The arrays of ``weights.npz``, each header checked before its data is read: plain
    numeric dtypes only (never objects) and no more elements than the member's bytes hold, so
    a hostile file declaring a huge shape is refused instead of allocating it."""
    arrays = {}
    with zipfile.ZipFile(path) as zf:
        if sum(i.file_size for i in zf.infolist()) > MAX_WEIGHT_BYTES:
            raise EmulatorError(f"{path}: more than {MAX_WEIGHT_BYTES >> 30} GiB of weights")
        for info in zf.infolist():
            name = info.filename.removesuffix(".npy")
            with zf.open(info) as fh:
                fmt = np.lib.format
                version = fmt.read_magic(fh)
                read_header = (
                    fmt.read_array_header_1_0 if version == (1, 0) else fmt.read_array_header_2_0
                )
                try:
                    shape, fortran, dtype = read_header(fh)
                except (ValueError, SyntaxError, tokenize.TokenError) as e:
                    # numpy parses the header as a Python literal: a mangled one can fail
                    # in the tokenizer as well as in the parser
                    raise EmulatorError(
                        f"{path}: array {name!r} has a corrupt header ({type(e).__name__})"
                    ) from None
                if dtype.hasobject or dtype.kind not in "biuf":
                    raise EmulatorError(f"{path}: array {name!r} has dtype {dtype}")
                n = int(np.prod(shape, dtype=np.int64))
                if n < 0 or n * dtype.itemsize > info.file_size:
                    raise EmulatorError(
                        f"{path}: array {name!r} declares shape {shape}, more than its "
                        f"{info.file_size} bytes hold"
                    )
                data = fh.read(n * dtype.itemsize)
            if len(data) != n * dtype.itemsize:
                raise EmulatorError(f"{path}: array {name!r} is truncated")
            order = "F" if fortran else "C"
            arrays[name] = np.frombuffer(data, dtype).reshape(shape, order=order).copy()
    return arrays


def _check_finite(
    p: Path,
    arrays: dict,
    normalizers: dict[str, Normalizer],
    described_in: str = "emulator.json",
    trained_scale: bool = False,
) -> None:
    """Refuse weights or normalizers ({name: normalizer}, kept in ``described_in``) that are
    not finite (or a scale that is not positive): such a network would only ever produce
    NaNs. ``trained_scale``: the normalizers were trained with the weights (a policy's input
    scale is), so a scale may have any sign but not be zero."""
    bad = sorted(k for k, a in arrays.items() if a.dtype.kind == "f" and not np.isfinite(a).all())
    if bad:
        raise EmulatorError(f"{p}/weights.npz: non-finite values in {', '.join(bad)}")
    for name, nm in normalizers.items():
        mean, std = np.asarray(nm.mean), np.asarray(nm.std)
        scale_ok = (std != 0).all() if trained_scale else (std > 0).all()
        if not (np.isfinite(mean).all() and np.isfinite(std).all() and scale_ok):
            what = "zero" if trained_scale else "non-positive"
            raise EmulatorError(
                f"{p}/{described_in}: the {name} normalizer has non-finite or {what} values"
            )


def zoo_path(name: str) -> Path:
    return Path(str(resources.files("neuroanimator") / "zoo" / name))


def resolve(name_or_path: str | os.PathLike) -> Path:
    """The directory ``load`` reads for a shipped model's name, an emulator directory or the
    output directory of ``fit`` (checked by ``load``, not here)."""
    p = Path(name_or_path)
    if not p.exists() and os.sep not in str(name_or_path) and zoo_path(str(name_or_path)).is_dir():
        p = zoo_path(str(name_or_path))
    return emulator_dir(p) or p  # the output of `fit` holds its emulator in a folder


def load(name_or_path: str | os.PathLike, teacher: AbstractTeacher | None = None) -> Emulator:
    """Load a shipped emulator by model name (``"pendulum"``), an emulator directory or the
    output directory of ``fit``.

    Raises:
        EmulatorError: missing directory, corrupt or inconsistent files.
    """
    p = resolve(name_or_path)
    if not p.is_dir():
        raise EmulatorError(
            f"no emulator directory or shipped emulator named {str(name_or_path)!r}"
        )
    for name in ("emulator.json", "weights.npz"):
        _check_member(p, name)
    try:
        meta = json.loads((p / "emulator.json").read_text())
    except FileNotFoundError:
        raise EmulatorError(f"{p}: missing emulator.json") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise EmulatorError(f"{p}/emulator.json is corrupt: {e}") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise EmulatorError(f"{p}/emulator.json is not a {FORMAT} file")
    try:
        record = meta.get("teacher") or {"kind": "registered", "name": meta["model"]}
        if not isinstance(record, dict):
            raise EmulatorError(f"{p}/emulator.json: the recorded teacher is not an object")
        if teacher is None:
            if record.get("kind") == "mjcf":
                _check_member(p, str(record.get("file", "")))
            teacher = from_record(record, p)
        elif record.get("kind") != "registered" and teacher.record() != record:
            raise EmulatorError(
                f"{p} emulates another {record.get('name')!r} teacher (another file or options)"
            )
        spec = ModelSpec.from_dict(meta["spec"])
        if spec.name != teacher.spec.name or spec.nstate != teacher.spec.nstate:
            raise EmulatorError(f"{p} emulates {spec.name!r}, not {teacher.spec.name!r}")
        if abs(spec.dt_super - teacher.spec.dt_super) > 1e-12:
            raise EmulatorError(
                f"{p} was trained with super step {spec.dt_super} s, the teacher's is "
                f"{teacher.spec.dt_super} s"
            )
        saved = meta.get("encoding_version", 1)
        if saved != teacher.encoding_version:
            raise EmulatorError(
                f"{p} was trained on version {saved} of the {spec.name} network encoding; "
                f"this neuroanimator computes version {teacher.encoding_version}: retrain it"
            )
        structure = meta["structure"]
        check_structure(structure)
        netm = meta["network"]
        arrays = _read_weights(p / "weights.npz")
        kind = netm.get("kind", "mlp")
        if kind == "hierarchy":
            groups = netm["groups"]
            try:
                check_groups(groups, netm["n_in"], netm["n_out"])
            except ConfigError as e:
                raise EmulatorError(f"{p}/emulator.json: {e}") from None
            net = _shapes(
                Hierarchy,
                groups,
                netm["n_in"],
                netm["n_out"],
                activation=netm["activation"],
                skip=bool(netm["skip"]),
            )
            subs = [
                _load_mlp(
                    p,
                    arrays,
                    f"n{k}_",
                    int(sub.weights[0].shape[1]),
                    int(sub.weights[-1].shape[0]),
                    sub.hidden,
                    netm["activation"],
                    netm["skip"],
                )
                for k, sub in enumerate(net.nets)
            ]
            object.__setattr__(net, "nets", subs)
        elif kind == "mlp":
            net = _load_mlp(
                p,
                arrays,
                "",
                netm["n_in"],
                netm["n_out"],
                netm["hidden"],
                netm["activation"],
                netm["skip"],
            )
        else:
            raise EmulatorError(f"{p}/emulator.json: unknown network kind {kind!r}")
        in_norm = Normalizer.from_json(meta["normalizers"]["input"])
        out_norm = Normalizer.from_json(meta["normalizers"]["output"])
        shapes = (in_norm.mean.shape, in_norm.std.shape, out_norm.mean.shape, out_norm.std.shape)
        if shapes != ((netm["n_in"],),) * 2 + ((netm["n_out"],),) * 2:
            raise EmulatorError(f"{p}/emulator.json: normalizer sizes do not match the network")
        _check_finite(p, arrays, {"input": in_norm, "output": out_norm})
        unc = None
        if "uncertainty" in meta:
            unc = _load_uncertainty(
                p, arrays, meta["uncertainty"], netm["n_in"], teacher.spec.nstate
            )
            _check_finite(p, {}, {"uncertainty": unc.norm})
    except EmulatorError:
        raise
    except FileNotFoundError:
        raise EmulatorError(f"{p}: missing weights.npz") from None
    except ModelError as e:
        raise EmulatorError(f"{p}: {e}") from None
    except (
        KeyError,
        TypeError,
        ValueError,
        AttributeError,
        OSError,
        EOFError,
        zipfile.BadZipFile,
    ) as e:
        kind = type(e).__name__
        raise EmulatorError(
            f"{p}: corrupt emulator ({kind}: {str(e).splitlines()[0] if str(e) else ''})"
        ) from None
    delta = meta.get("delta", "plain")
    try:
        make_delta(delta, teacher)
    except ValueError as e:
        raise EmulatorError(f"{p}: {e}") from None
    emu = Emulator(
        net,
        in_norm,
        out_norm,
        teacher,
        structure,
        json.dumps(meta.get("training", {})),
        delta,
        unc,
    )
    # the network input must match what this teacher's encoding produces (its shape, traced
    # abstractly: evaluated, the encoding compiled each of its ops, a second of every load)
    x, _ = jax.eval_shape(
        emu.inputs,
        *(
            jax.ShapeDtypeStruct((n,), jnp.float32)
            for n in (teacher.spec.nstate, teacher.spec.ncontrol, teacher.spec.nforce)
        ),
    )
    if x.shape != (netm["n_in"],):
        raise EmulatorError(
            f"{p}: network takes {netm['n_in']} inputs, the model's encoding gives {x.shape[0]}"
        )
    return emu
