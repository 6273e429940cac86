"""Teachers: physics-based models that know nothing of networks.

>>> import neuroanimator as na
>>> teacher = na.models.make("pendulum")
>>> na.models.names()
"""

from __future__ import annotations

from collections.abc import Callable

from .base import AbstractTeacher, ModelError, ModelSpec

_REGISTRY: dict[str, Callable[[], AbstractTeacher]] = {}
_CACHE: dict[str, AbstractTeacher] = {}


def register(name: str, factory: Callable[[], AbstractTeacher]) -> None:
    """Register a teacher factory under ``name``."""
    _REGISTRY[name] = factory


def names() -> list[str]:
    """Names of the registered teachers."""
    return sorted(_REGISTRY)


def make(name: str) -> AbstractTeacher:
    """The registered teacher ``name`` (one shared instance per name)."""
    if name not in _REGISTRY:
        raise ModelError(f"unknown model {name!r}; known models: {', '.join(names())}")
    if name not in _CACHE:
        _CACHE[name] = _REGISTRY[name]()
    return _CACHE[name]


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

__all__ = ["AbstractTeacher", "ModelError", "ModelSpec", "make", "names", "register"]
