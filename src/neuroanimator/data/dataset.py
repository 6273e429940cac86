"""Trajectory datasets in HDF5: generated in chunks, resumable, written atomically.

Layout of a file (all arrays float64, chunked one generation chunk per HDF5 chunk):
    states   (N, T+1, S)   teacher states at the super-step boundaries
    controls (N, T, U)     controls held over each super step
    forces   (N, T, F)     external forces held over each super step
Attributes: ``spec`` (JSON of the model spec), ``settings`` (JSON: model, trajectories, steps,
n, seed, chunk, and for a teacher made from a file its record: hash and options),
``complete`` (number of trajectories written so far).

Generation writes to ``PATH.partial`` and renames it to ``PATH`` only when every trajectory is
in, so an interrupted run leaves the previous file untouched and resumes from the partial one.
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Callable
from pathlib import Path

import h5py
import numpy as np

from ..errors import DatasetError
from ..models.base import AbstractTeacher, ModelSpec, Reflection

FORMAT = "neuroanimator-dataset-1"


@dataclasses.dataclass(frozen=True)
class Dataset:
    """Trajectories of one teacher. states (N, T+1, S), controls (N, T, U), forces (N, T, F)."""

    spec: ModelSpec
    settings: dict
    states: np.ndarray
    controls: np.ndarray
    forces: np.ndarray

    @property
    def n_trajectories(self) -> int:
        return self.states.shape[0]

    def split(self, val_fraction: float, seed: int = 0) -> tuple[Dataset, Dataset]:
        """Split by trajectory (never within one) into training and validation sets."""
        n = self.n_trajectories
        nval = max(1, int(round(n * val_fraction)))
        if nval >= n:
            raise DatasetError(
                f"dataset has {n} trajectories: too few to hold out a validation set"
            )
        perm = np.random.default_rng(seed).permutation(n)
        pick = lambda idx: dataclasses.replace(  # noqa: E731
            self, states=self.states[idx], controls=self.controls[idx], forces=self.forces[idx]
        )
        return pick(np.sort(perm[nval:])), pick(np.sort(perm[:nval]))

    def with_mirror(self, reflection: Reflection) -> Dataset:
        """These trajectories followed by their mirror images under ``reflection`` (twice as
        many; the images are trajectories of the same teacher where it is symmetric)."""
        s, u, f = reflection.apply(self.states, self.controls, self.forces)
        return dataclasses.replace(
            self,
            states=np.concatenate([self.states, s.astype(self.states.dtype)]),
            controls=np.concatenate([self.controls, u.astype(self.controls.dtype)]),
            forces=np.concatenate([self.forces, f.astype(self.forces.dtype)]),
        )


def _settings(
    teacher: AbstractTeacher, trajectories: int, steps: int, n: int, seed: int, chunk: int
):
    out = {
        "format": FORMAT,
        "model": teacher.spec.name,
        "trajectories": int(trajectories),
        "steps": int(steps),
        "n": int(n),
        "seed": int(seed),
        "chunk": int(chunk),
    }
    record = teacher.record()
    if record.get("kind") != "registered":
        out["teacher"] = record
    return out


def _same_teacher(settings: dict, teacher: AbstractTeacher) -> bool:
    """Whether data generated with ``settings`` came from ``teacher`` (same file and options
    where the teacher was made from a file)."""
    record = teacher.record()
    have = settings.get("teacher", {"kind": "registered", "name": settings.get("model")})
    if record.get("kind") == "registered":
        return have.get("kind", "registered") == "registered"
    return have == record


def _read_settings(path: Path) -> tuple[dict, int]:
    try:
        with h5py.File(path, "r") as h:
            return json.loads(h.attrs["settings"]), int(h.attrs["complete"])
    except (OSError, KeyError, ValueError) as e:
        raise DatasetError(f"{path}: not a neuroanimator dataset ({type(e).__name__})") from None


def generate(
    teacher: AbstractTeacher,
    path: str | os.PathLike,
    *,
    trajectories: int = 4096,
    steps: int = 40,
    seed: int = 0,
    n: int | None = None,
    chunk: int = 256,
    force: bool = False,
    progress_fn: Callable[[int, int], None] | None = None,
) -> Path:
    """Simulate ``trajectories`` rollouts of ``steps`` super steps from the typical-use
    distribution and store them at ``path``.

    Chunk ``k`` draws its initial states, controls and forces from
    ``numpy.random.default_rng([seed, k])``, so a resumed run writes exactly what an
    uninterrupted one would. An existing complete file with the same settings is kept as is;
    one with other settings is replaced only with ``force=True``.

    Args:
        progress_fn: called as ``progress_fn(done, total)`` after every chunk.
    Returns:
        The path of the complete dataset.
    """
    path = Path(path)
    if trajectories < 1 or steps < 1 or chunk < 1:
        raise DatasetError("trajectories, steps and chunk must be positive")
    n = teacher.spec.n if n is None else int(n)
    want = _settings(teacher, trajectories, steps, n, seed, chunk)
    if path.exists() and not force:
        have, complete = _read_settings(path)
        if have != want:
            raise DatasetError(
                f"{path} exists and holds a different dataset; use --force to replace it"
            )
        if complete == trajectories:
            return path
    partial = path.with_name(path.name + ".partial")
    start = 0
    if partial.exists():
        try:
            have, start = _read_settings(partial)
        except DatasetError:
            have = None
        if have != want:
            partial.unlink()
            start = 0
    if not partial.exists():
        path.parent.mkdir(parents=True, exist_ok=True)
        sp = teacher.spec
        with h5py.File(partial, "w") as h:
            c = min(chunk, trajectories)
            for key, width in (
                ("states", sp.nstate),
                ("controls", sp.ncontrol),
                ("forces", sp.nforce),
            ):
                t = steps + (key == "states")
                # an empty group (a model without pushes) is stored unchunked
                chunks = (c, t, width) if width else None
                h.create_dataset(key, (trajectories, t, width), "f8", chunks=chunks)
            h.attrs["spec"] = sp.to_json()
            h.attrs["settings"] = json.dumps(want)
            h.attrs["complete"] = 0
    with h5py.File(partial, "r+") as h:
        for k, lo in enumerate(range(0, trajectories, chunk)):
            hi = min(lo + chunk, trajectories)
            if hi <= start:
                continue
            rng = np.random.default_rng([seed, k])
            b = hi - lo
            s0, u, f = teacher.sample_typical(rng, b, steps)
            s = teacher.simulate(s0, u, f, n)
            if not np.all(np.isfinite(s)):
                raise DatasetError(f"the {teacher.spec.name} teacher diverged in chunk {k}")
            lo_u, hi_u = np.asarray(teacher.spec.control_low), np.asarray(teacher.spec.control_high)
            h["states"][lo:hi] = s
            h["controls"][lo:hi] = np.clip(u, lo_u, hi_u)
            h["forces"][lo:hi] = f
            h.attrs["complete"] = hi
            h.flush()
            if progress_fn is not None:
                progress_fn(hi, trajectories)
    os.replace(partial, path)
    return path


def load_dataset(path: str | os.PathLike, teacher: AbstractTeacher | None = None) -> Dataset:
    """Read a complete dataset, checking its format, shapes and values.

    Raises:
        DatasetError: missing, truncated or incomplete file, other model, NaN or inf values.
    """
    path = Path(path)
    if not path.is_file():
        raise DatasetError(f"no such dataset: {path}")
    try:
        with h5py.File(path, "r") as h:
            settings = json.loads(h.attrs["settings"])
            spec = ModelSpec.from_dict(json.loads(h.attrs["spec"]))
            complete = int(h.attrs["complete"])
            states = h["states"][:complete]
            controls = h["controls"][:complete]
            forces = h["forces"][:complete]
    except (OSError, KeyError, ValueError, TypeError) as e:
        raise DatasetError(
            f"{path}: unreadable or truncated dataset ({type(e).__name__})"
        ) from None
    if settings.get("format") != FORMAT:
        raise DatasetError(f"{path}: not a {FORMAT} file")
    if complete < 1:
        raise DatasetError(f"{path}: holds no complete trajectory")
    if complete != settings.get("trajectories") or states.shape[0] != complete:
        raise DatasetError(
            f"{path}: incomplete dataset ({complete} of {settings.get('trajectories')} "
            "trajectories); run `generate` again with the same settings to finish it"
        )
    if teacher is not None and spec.name != teacher.spec.name:
        raise DatasetError(f"{path} holds {spec.name!r} data, not {teacher.spec.name!r}")
    if teacher is not None and not _same_teacher(settings, teacher):
        raise DatasetError(
            f"{path} was generated by another {spec.name!r} teacher (another file, or other "
            "options)"
        )
    N, T1, S = states.shape
    if (
        S != spec.nstate
        or controls.shape != (N, T1 - 1, spec.ncontrol)
        or forces.shape != (N, T1 - 1, spec.nforce)
    ):
        raise DatasetError(f"{path}: array shapes do not match the model spec")
    for name, a in (("states", states), ("controls", controls), ("forces", forces)):
        bad = ~np.isfinite(a)
        if bad.any():
            raise DatasetError(
                f"{path}: {name} hold {int(bad.sum())} NaN or inf values "
                f"(first in trajectory {int(np.argwhere(bad)[0][0])})"
            )
    return Dataset(spec, settings, states, controls, forces)
