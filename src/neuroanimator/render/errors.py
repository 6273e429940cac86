"""Errors of the rendering layer (one-line messages, reported by the CLI without a traceback)."""

from ..errors import NeuroAnimatorError


class RenderError(NeuroAnimatorError):
    """Rendering is not possible: no OpenGL, a model that cannot be drawn, a bad output file."""
