"""Emulators: the operator chain, networks, rollout, interpolation, training and storage."""

from .emulator import Emulator
from .interpolate import interpolate
from .io import load, save
from .networks import MLP, Hierarchy
from .rollout import compiled_rollout, rollout_jax
from .train import TrainConfig, TrainResult, train
from .transforms import STRUCTURES, Normalizer

__all__ = [
    "STRUCTURES",
    "MLP",
    "Hierarchy",
    "Emulator",
    "Normalizer",
    "TrainConfig",
    "TrainResult",
    "interpolate",
    "load",
    "compiled_rollout",
    "rollout_jax",
    "save",
    "train",
]
