"""Emulators: the operator chain, networks, rollout, interpolation, training and storage."""

from .compiled import CompiledEmulator
from .emulator import Emulator
from .interpolate import interpolate
from .io import load, save
from .networks import MLP, Hierarchy
from .rollout import batch_rollout, fold, rollout_feedback, rollout_jax
from .train import TrainConfig, TrainResult, train
from .transforms import STRUCTURES, Normalizer

__all__ = [
    "STRUCTURES",
    "MLP",
    "CompiledEmulator",
    "Hierarchy",
    "Emulator",
    "Normalizer",
    "TrainConfig",
    "TrainResult",
    "batch_rollout",
    "fold",
    "interpolate",
    "load",
    "rollout_feedback",
    "rollout_jax",
    "save",
    "train",
]
