"""Gymnasium environments whose dynamics are an emulator (or, for comparison, its teacher).

>>> import neuroanimator as na
>>> env = na.gym.make("pendulum", task="swing-up")          # a shipped emulator and its task
>>> obs, info = env.reset(seed=0)
>>> obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
>>> venv = na.gym.make_vec("runs/reacher", 1024, task="pose", goal="joint0=1,joint1=-1")
>>> real = na.gym.make("pendulum", task="swing-up", teacher=True)   # the physics itself

- observation: the model's state (float64, ``spec.state_names``); action: its controls
  (float32, within ``spec.control_low``/``control_high``; clipped as the teacher clips them);
  one ``step`` is one super step, external forces zero.
- with a task: episodes start at the task's start and last its horizon (truncation); the
  reward of a step is minus the task objective over that step (its final-state terms at the new
  state plus its control-effort term); termination when the task's success test holds at the
  new state. Without a task: starts from the typical-use distribution (seeded by ``reset``),
  reward 0, truncation after ``max_steps`` (default 10 s).
- the vector env runs all its environments in one compiled call per step and resets finished
  ones at their next step (Gymnasium's next-step autoreset); an environment whose emulated
  state turns non-finite is truncated with ``info["nonfinite"]`` set. The single env raises a
  ``ModelError`` instead, as every rollout does.
- ``envelope=True`` (an emulator with an uncertainty model, ``neuroanimator uncertainty``):
  every step's ``info["envelope"]`` is the envelope score of its input (above 1: outside the
  data the emulator was checked on, where its predictions are not to be trusted) and
  ``info["outside_envelope"]`` whether it is above 1; the single env also warns
  (``EnvelopeWarning``) the first time an episode leaves the envelope.
"""

from __future__ import annotations

import os
import warnings
from typing import Any

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from .control.generic import generic_task
from .control.tasks import Task, get_task
from .emulator.emulator import Emulator
from .emulator.io import load
from .emulator.uncertainty import envelope_fn
from .errors import ConfigError
from .models.base import AbstractTeacher, ModelError
from .models.generic import GenericMjcf

DEFAULT_SECONDS = 10.0


class EnvelopeWarning(UserWarning):
    """An episode left the emulator's training envelope (``make(..., envelope=True)``)."""


def _resolve(
    emulator: Emulator | str | os.PathLike,
    task: Task | str | None,
    goal: str | None,
) -> tuple[Emulator, Task | None]:
    emu = emulator if isinstance(emulator, Emulator) else load(emulator)
    if emu.spec.ncontrol == 0:
        raise ConfigError(f"{emu.spec.name} has no actuators: an environment needs actions")
    if task is None or isinstance(task, Task):
        if goal is not None:
            raise ConfigError("a goal needs a task name")
        return emu, task
    if isinstance(emu.teacher, GenericMjcf):
        return emu, generic_task(emu.teacher, task, goal or "")
    if goal is not None:
        raise ConfigError(f"goals are for the pose and point tasks, not {emu.spec.name!r}")
    return emu, get_task(emu.spec.name, task)


def _spaces(teacher: AbstractTeacher):
    sp = teacher.spec
    obs = spaces.Box(-np.inf, np.inf, (sp.nstate,), np.float64)
    act = spaces.Box(
        np.asarray(sp.control_low, np.float32), np.asarray(sp.control_high, np.float32)
    )
    return obs, act


def _step_reward(task: Task | None):
    """A jitted ``(s (B, S), s' (B, S), u (B, U)) -> (B,)`` minus the task objective of each
    one-step window; None without a task."""
    if task is None:
        return None

    def one(s, s1, u):
        return -task.objective(jnp.stack([s, s1]), u[None])

    return jax.jit(jax.vmap(one))


class _Dynamics:
    """One super step of a batch, on the emulator's compiled handle or on the teacher, and
    (``envelope``) the envelope scores of its inputs."""

    def __init__(self, emu: Emulator, on_teacher: bool, envelope: bool = False):
        self.teacher = emu.teacher
        self.on_teacher = on_teacher
        self.compiled = None if on_teacher else emu.compile()
        sp = self.teacher.spec
        self.lo = np.asarray(sp.control_low, np.float32)
        self.hi = np.asarray(sp.control_high, np.float32)
        self.nforce = sp.nforce
        self._envelope = envelope_fn(emu) if envelope else None

    def envelope(self, s: np.ndarray, u: np.ndarray) -> np.ndarray | None:
        """s (B, S), u (B, U) -> (B,) envelope scores of the steps from s under u, or None
        where the env was made without ``envelope``."""
        if self._envelope is None:
            return None
        if s.shape[0] == 1 and self.compiled is not None:  # one env: the handle's host path
            return np.array([self.compiled.envelope(s[0], u[0])])
        f = np.zeros((s.shape[0], self.nforce), np.float32)
        return np.asarray(self._envelope(np.asarray(s, np.float32), u, f), np.float64)

    def one(self, s: np.ndarray, u: np.ndarray) -> np.ndarray:
        """One environment: s (S,), u (U,) within bounds -> s' (S,) float64 (may be
        non-finite); on the emulator the compiled handle's one-call-per-super-step path."""
        if self.on_teacher:
            return self(s[None], u[None])[0]
        return self.compiled.step(s, u)

    def __call__(self, s: np.ndarray, u: np.ndarray) -> np.ndarray:
        """s (B, S) float64, u (B, U) -> s' (B, S) float64 (may be non-finite)."""
        B = s.shape[0]
        u = np.clip(np.asarray(u, np.float32).reshape(B, -1), self.lo, self.hi)
        if self.on_teacher:
            f = np.zeros((B, 1, self.nforce))
            return self.teacher.simulate(s, u[:, None].astype(np.float64), f)[:, 1]
        f = np.zeros((B, 1, self.nforce), np.float32)
        out = self.compiled.rollout_raw(
            np.ascontiguousarray(s, np.float32), np.ascontiguousarray(u[:, None]), f
        )
        return out[:, 1].astype(np.float64)


class NeuroAnimatorEnv(gymnasium.Env):
    """One environment (see the module docstring); made by ``make``."""

    metadata = {"render_modes": []}

    def __init__(
        self,
        emulator: Emulator,
        task: Task | None = None,
        *,
        teacher: bool = False,
        max_steps: int | None = None,
        envelope: bool = False,
    ):
        self.emulator, self.task = emulator, task
        self._dyn = _Dynamics(emulator, teacher, envelope)
        self._warned = False
        self.observation_space, self.action_space = _spaces(emulator.teacher)
        sp = emulator.spec
        self.max_steps = _max_steps(task, max_steps, sp.dt_super)
        self._reward = _step_reward(task)
        self._state = np.zeros(sp.nstate)
        self._t = 0
        self.metadata = {**self.metadata, "render_fps": 1.0 / sp.dt_super}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        super().reset(seed=seed)
        if self.task is not None:
            self._state = self.task.start_state().copy()
        else:
            self._state = self.emulator.teacher.sample_states(self.np_random, 1)[0]
        self._t = 0
        self._warned = False
        return self._state.copy(), {}

    def step(self, action):
        s = self._state
        u = np.clip(np.asarray(action, np.float32), self.action_space.low, self.action_space.high)
        try:
            s1 = self._dyn.one(s, u)
        except ModelError:  # the kernel's own check of its inputs and outputs
            s1 = np.full_like(s, np.nan)
        if not np.all(np.isfinite(s1)):
            raise ModelError(
                f"{self.emulator.spec.name}: the emulated state became non-finite at step "
                f"{self._t + 1}"
            )
        self._t += 1
        reward, terminated, info = 0.0, False, {}
        if self.task is not None:
            reward = float(np.asarray(self._reward(s[None], s1[None], u[None]))[0])
            ok, errors = self.task.success(self.emulator.teacher, np.stack([s, s1]), u[None])
            terminated, info = bool(ok), {"errors": errors}
        score = self._dyn.envelope(s[None], u[None])
        if score is not None:
            info["envelope"], info["outside_envelope"] = float(score[0]), bool(score[0] > 1.0)
            if info["outside_envelope"] and not self._warned:
                self._warned = True
                warnings.warn(
                    f"{self.emulator.spec.name}: the episode left the emulator's training "
                    f"envelope at step {self._t} (score {score[0]:.2f}): its states are not to "
                    "be trusted from here",
                    EnvelopeWarning,
                    stacklevel=2,
                )
        self._state = s1
        truncated = self._t >= self.max_steps and not terminated
        return s1.copy(), reward, terminated, truncated, info


class NeuroAnimatorVectorEnv(VectorEnv):
    """``num_envs`` environments stepped together in one call (see the module docstring)."""

    metadata = {"autoreset_mode": AutoresetMode.NEXT_STEP, "render_modes": []}

    def __init__(
        self,
        emulator: Emulator,
        num_envs: int,
        task: Task | None = None,
        *,
        teacher: bool = False,
        max_steps: int | None = None,
        envelope: bool = False,
    ):
        if num_envs < 1:
            raise ConfigError(f"num_envs must be at least 1, got {num_envs}")
        self.emulator, self.task, self.num_envs = emulator, task, int(num_envs)
        self._dyn = _Dynamics(emulator, teacher, envelope)
        self.single_observation_space, self.single_action_space = _spaces(emulator.teacher)
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        sp = emulator.spec
        self.max_steps = _max_steps(task, max_steps, sp.dt_super)
        self._reward = _step_reward(task)
        self._states = np.zeros((self.num_envs, sp.nstate))
        self._t = np.zeros(self.num_envs, dtype=np.int64)
        self._ended = np.zeros(self.num_envs, dtype=bool)
        self._rng = np.random.default_rng()

    def _starts(self, n: int) -> np.ndarray:
        if self.task is not None:
            return np.tile(self.task.start_state(), (n, 1))
        return self.emulator.teacher.sample_states(self._rng, n)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        if seed is not None:
            self._rng = np.random.default_rng(seed)
            self.action_space.seed(seed)
        self._states = self._starts(self.num_envs)
        self._t[:] = 0
        self._ended[:] = False
        return self._states.copy(), {}

    def step(self, actions):
        a = np.clip(
            np.asarray(actions, np.float32).reshape(self.num_envs, -1),
            self.single_action_space.low,
            self.single_action_space.high,
        )
        s = self._states
        s1 = self._dyn(s, a)
        score = self._dyn.envelope(s, a)
        bad = ~np.all(np.isfinite(s1), axis=1)
        s1[bad] = s[bad]
        self._t += 1
        rewards = np.zeros(self.num_envs)
        terminated = np.zeros(self.num_envs, dtype=bool)
        if self.task is not None:
            rewards = np.asarray(self._reward(s, s1, a), dtype=np.float64)
            window = np.stack([s, s1], axis=1)
            terminated = self.task.success_all(self.emulator.teacher, window, a[:, None]) & ~bad
        truncated = ((self._t >= self.max_steps) & ~terminated) | bad
        # next-step autoreset: the environments that ended at the last step start over now
        if self._ended.any():
            k = np.flatnonzero(self._ended)
            s1[k] = self._starts(len(k))
            rewards[k] = 0.0
            if score is not None:  # no step was taken there: a start
                score[k] = 0.0
            terminated[k] = truncated[k] = False
            self._t[k] = 0
        self._ended = terminated | truncated
        self._states = s1
        infos = {"nonfinite": bad} if bad.any() else {}
        if score is not None:
            infos |= {"envelope": score, "outside_envelope": score > 1.0}
        return s1.copy(), rewards, terminated, truncated, infos


def _max_steps(task: Task | None, max_steps: int | None, dt_super: float) -> int:
    if max_steps is not None:
        if max_steps < 1:
            raise ConfigError(f"max_steps must be at least 1, got {max_steps}")
        return int(max_steps)
    return task.horizon if task is not None else max(1, round(DEFAULT_SECONDS / dt_super))


def make(
    emulator: Emulator | str | os.PathLike,
    task: Task | str | None = None,
    *,
    goal: str | None = None,
    teacher: bool = False,
    max_steps: int | None = None,
    envelope: bool = False,
) -> NeuroAnimatorEnv:
    """A Gymnasium env over ``emulator`` (an Emulator, a shipped model name, an emulator or fit
    directory). ``task``: a Task or a task name (``goal`` for the pose and point tasks of
    models made from an MJCF file). ``teacher=True``: the same env on the teacher's physics.
    ``envelope=True``: report (and warn) where steps leave the training envelope."""
    emu, t = _resolve(emulator, task, goal)
    return NeuroAnimatorEnv(emu, t, teacher=teacher, max_steps=max_steps, envelope=envelope)


def make_vec(
    emulator: Emulator | str | os.PathLike,
    num_envs: int,
    task: Task | str | None = None,
    *,
    goal: str | None = None,
    teacher: bool = False,
    max_steps: int | None = None,
    envelope: bool = False,
) -> NeuroAnimatorVectorEnv:
    """``num_envs`` of ``make``'s environments stepped in one call (Gymnasium VectorEnv)."""
    emu, t = _resolve(emulator, task, goal)
    return NeuroAnimatorVectorEnv(
        emu, num_envs, t, teacher=teacher, max_steps=max_steps, envelope=envelope
    )
