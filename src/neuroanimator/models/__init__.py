"""Teachers: physics-based models that know nothing of networks.

>>> import neuroanimator as na
>>> teacher = na.models.make("pendulum")          # a registered model
>>> teacher = na.models.make("path/to/robot.xml")  # any MJCF file (a GenericMjcf teacher)
>>> teacher = na.models.make("runs/robot")         # the teacher an emulator directory records
>>> na.models.names()
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from pathlib import Path

from .base import AbstractTeacher, ModelError, ModelSpec, Reflection

_REGISTRY: dict[str, Callable[[], AbstractTeacher]] = {}
_CACHE: dict[str, AbstractTeacher] = {}


def register(name: str, factory: Callable[[], AbstractTeacher]) -> None:
    """Register a teacher factory under ``name``."""
    _REGISTRY[name] = factory


def names() -> list[str]:
    """Names of the registered teachers."""
    return sorted(_REGISTRY)


def make(name: str | os.PathLike, **options) -> AbstractTeacher:
    """The teacher ``name``: a registered model (one shared instance per name), an MJCF file
    (``.xml``; ``options`` are ``MjcfOptions`` fields), or an emulator or fit directory (the
    teacher it records)."""
    key = str(name)
    if key in _REGISTRY and not options:
        if key not in _CACHE:
            _CACHE[key] = _REGISTRY[key]()
        return _CACHE[key]
    p = Path(key)
    if p.suffix.lower() in (".xml", ".mjb"):
        from .generic import GenericMjcf, MjcfOptions

        if not p.is_file():
            raise ModelError(f"no such MJCF file: {p}")
        return GenericMjcf(p, MjcfOptions(**options))
    d = emulator_dir(p)
    if d is not None:
        return from_record(_dir_record(d), d)
    raise ModelError(
        f"unknown model {key!r}: not a registered name ({', '.join(names())}), an MJCF file "
        "(.xml) or an emulator directory"
    )


def emulator_dir(p: Path) -> Path | None:
    """The emulator directory ``p`` names: ``p`` itself where it holds an emulator.json, its
    ``emulator`` folder where ``p`` is the output of ``fit``; else None."""
    if (p / "emulator.json").is_file():
        return p
    if (p / "fit.json").is_file() and (p / "emulator" / "emulator.json").is_file():
        return p / "emulator"
    return None


def _dir_record(p: Path) -> dict:
    try:
        meta = json.loads((p / "emulator.json").read_text())
    except (OSError, ValueError, UnicodeDecodeError) as e:
        raise ModelError(f"{p}/emulator.json cannot be read ({type(e).__name__})") from None
    if not isinstance(meta, dict):
        raise ModelError(f"{p}/emulator.json is not an emulator file")
    return meta.get("teacher") or {"kind": "registered", "name": meta.get("model")}


def from_record(record: dict, directory: str | os.PathLike | None = None) -> AbstractTeacher:
    """The teacher a dataset or emulator recorded (``AbstractTeacher.record``); files it
    needs are read from ``directory``."""
    if not isinstance(record, dict):
        raise ModelError("the recorded teacher is not a JSON object")
    kind = record.get("kind", "registered")
    if kind == "registered":
        return make(str(record.get("name")))
    if kind == "mjcf":
        if directory is None:
            raise ModelError("a teacher made from an MJCF file needs the directory holding it")
        from .generic import from_record as generic

        return generic(record, Path(directory))
    raise ModelError(f"unknown kind of recorded teacher {kind!r}")


def _pendulum() -> AbstractTeacher:
    from .pendulum import Pendulum

    return Pendulum()


def _truck() -> AbstractTeacher:
    from .truck import Truck

    return Truck()


def _lander() -> AbstractTeacher:
    from .lander import Lander

    return Lander()


register("pendulum", _pendulum)


def _dolphin() -> AbstractTeacher:
    from .dolphin import Dolphin

    return Dolphin()


register("dolphin", _dolphin)
register("truck", _truck)
register("lander", _lander)

__all__ = [
    "AbstractTeacher",
    "ModelError",
    "ModelSpec",
    "Reflection",
    "emulator_dir",
    "from_record",
    "make",
    "names",
    "register",
]
