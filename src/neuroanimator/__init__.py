"""NeuroAnimator: fast neural-network emulation and control of physics-based models.

>>> import numpy as np, neuroanimator as na
>>> teacher = na.models.make("pendulum")
>>> emu = na.load("pendulum")
>>> rng = np.random.default_rng(0)
>>> s0 = teacher.sample_states(rng, 16)
>>> u, f = teacher.sample_controls(rng, 16, 40), teacher.sample_forces(rng, 16, 40)
>>> ref = teacher.simulate(s0, u, f)        # (16, 41, 6)
>>> out = emu.rollout(s0, u, f)             # (16, 41, 6), same shapes
>>> robot = na.models.make("robot.xml")     # any MJCF file; `neuroanimator fit` fits it
>>> env = na.gym.make("pendulum", task="swing-up")   # a Gymnasium env over the emulator
"""

from __future__ import annotations

__version__ = "0.1.0"

from . import control, data, emulator, gym, models  # noqa: E402
from .bench import bench  # noqa: E402
from .emulator import Emulator, TrainConfig, interpolate, load, save, train  # noqa: E402
from .emulator.rollout import rollout  # noqa: E402
from .errors import DatasetError, EmulatorError, ModelError, NeuroAnimatorError  # noqa: E402
from .evaluate import evaluate  # noqa: E402

__all__ = [
    "DatasetError",
    "Emulator",
    "EmulatorError",
    "ModelError",
    "NeuroAnimatorError",
    "TrainConfig",
    "bench",
    "control",
    "data",
    "emulator",
    "evaluate",
    "gym",
    "interpolate",
    "load",
    "models",
    "rollout",
    "save",
    "train",
]
