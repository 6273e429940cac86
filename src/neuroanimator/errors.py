"""Errors with a one-line message, reported by the CLI without a traceback."""

from .models.base import ModelError


class NeuroAnimatorError(ValueError):
    """Base of the library's user-facing errors."""


class ConfigError(NeuroAnimatorError):
    """An invalid setting: unknown structure, activation, optimizer, interpolation, size."""


class DatasetError(NeuroAnimatorError):
    """A dataset file is missing, truncated, inconsistent or holds non-finite values."""


class EmulatorError(NeuroAnimatorError):
    """An emulator directory is missing, corrupt or does not fit its model."""


USER_ERRORS = (NeuroAnimatorError, ModelError)
