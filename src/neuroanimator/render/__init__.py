"""Rendering on the host: MuJoCo offscreen images (EGL), videos, matplotlib plots, frame files.

MuJoCo picks its OpenGL backend from ``MUJOCO_GL``; the default here is ``egl`` (headless, no
display needed), set before anything of MuJoCo's GL layer is imported. ``MUJOCO_GL=osmesa``
(software) works too.
"""

import os

os.environ.setdefault("MUJOCO_GL", "egl")

from .errors import RenderError  # noqa: E402

__all__ = ["RenderError"]
