"""MuJoCo offscreen rendering of teacher states with a free camera (fixed, or following a body).

The OpenGL context is created here, from ``MUJOCO_GL`` as it is when a renderer is made (``egl``
by default, ``osmesa`` for software rendering, ``glfw`` where there is a display), rather than
by the backend ``mujoco`` picked when it was first imported: so rendering works whatever was
imported first. Shadows and reflections are off (they double the cost on a CPU rasterizer).
"""

from __future__ import annotations

import copy
import dataclasses
import math
import os
from collections.abc import Sequence

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from ..models.base import AbstractTeacher  # noqa: E402
from .errors import RenderError  # noqa: E402

GL_HINT = (
    "offscreen rendering needs EGL (apt-get install libegl1 libegl-mesa0 libgl1-mesa-dri) "
    "or set MUJOCO_GL=osmesa (apt-get install libosmesa6)"
)

#: A marker drawn into the scene: (position (3,), radius, rgba (4,)).
Marker = tuple[Sequence[float], float, Sequence[float]]


def check_renderable(teacher: AbstractTeacher) -> mujoco.MjModel:
    """The MuJoCo model of ``teacher`` (``mujoco_model``); a RenderError if it has none."""
    model = teacher.mujoco_model()
    if not isinstance(model, mujoco.MjModel):
        raise RenderError(
            f"{teacher.spec.name}: rendering supports MuJoCo-backed teachers only for now"
        )
    return model


def qpos_map(teacher: AbstractTeacher):
    """A function from states (..., nstate) to MuJoCo positions (..., nq) for ``teacher``."""
    return teacher.qpos_of


def _first_line(e: BaseException) -> str:
    s = str(e).strip()
    return s.splitlines()[0] if s else type(e).__name__


def gl_context(width: int, height: int):
    """A current OpenGL context of the backend named by ``MUJOCO_GL`` (default egl)."""
    backend = os.environ.get("MUJOCO_GL", "").strip().lower() or "egl"
    try:
        if backend == "egl":
            from mujoco.egl import GLContext
        elif backend == "osmesa":
            from mujoco.osmesa import GLContext
        elif backend in ("glfw", "glx", "enable", "enabled", "on", "true", "1"):
            from mujoco.glfw import GLContext
        else:
            raise RenderError(f"MUJOCO_GL={backend!r} is not supported: use egl, osmesa or glfw")
        ctx = GLContext(width, height)
        ctx.make_current()
    except RenderError:
        raise
    except Exception as e:  # ImportError, RuntimeError, ctypes and PyOpenGL errors
        raise RenderError(
            f"no OpenGL context (MUJOCO_GL={backend}: {_first_line(e)}); {GL_HINT}"
        ) from None
    return ctx


@dataclasses.dataclass(frozen=True)
class Camera:
    """A free camera: looks at ``lookat`` from ``distance`` (m); azimuth and elevation in
    degrees, MuJoCo's convention (azimuth 90, elevation 0: looking along +y, x to the right,
    z up)."""

    lookat: tuple[float, float, float]
    distance: float
    azimuth: float = 90.0
    elevation: float = -10.0

    def mjv(self) -> mujoco.MjvCamera:
        cam = mujoco.MjvCamera()
        cam.type = mujoco.mjtCamera.mjCAMERA_FREE
        cam.lookat[:] = self.lookat
        cam.distance = self.distance
        cam.azimuth = self.azimuth
        cam.elevation = self.elevation
        return cam


def _basis(azimuth: float, elevation: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(forward, right, up) unit vectors of a MuJoCo free camera."""
    a, e = math.radians(azimuth), math.radians(elevation)
    fwd = np.array([math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), math.sin(e)])
    up = np.array([-math.sin(e) * math.cos(a), -math.sin(e) * math.sin(a), math.cos(e)])
    return fwd, np.cross(fwd, up), up


def geom_bounds(model: mujoco.MjModel, qpos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Axis-aligned box (lo (3,), hi (3,)) holding the bounding spheres of the model's visible
    geoms (groups 0-2, planes left out) over the poses ``qpos`` (N, nq)."""
    data = mujoco.MjData(model)
    keep = (model.geom_type != mujoco.mjtGeom.mjGEOM_PLANE) & (model.geom_group < 3)
    keep &= model.geom_rgba[:, 3] > 0
    r = model.geom_rbound[keep][:, None]
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    for q in np.atleast_2d(qpos):
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        x = data.geom_xpos[keep]
        if len(x):
            lo = np.minimum(lo, (x - r).min(axis=0))
            hi = np.maximum(hi, (x + r).max(axis=0))
    if not np.all(np.isfinite(lo)):
        c, h = np.asarray(model.stat.center), 0.5 * float(model.stat.extent)
        lo, hi = c - h, c + h
    return lo, hi


def fit_camera(
    model: mujoco.MjModel,
    qpos: np.ndarray,
    *,
    aspect: float = 1.0,
    azimuth: float = 90.0,
    elevation: float = -10.0,
    margin: float = 1.04,
) -> Camera:
    """A fixed camera from ``azimuth``/``elevation`` that keeps every visible geom of the poses
    ``qpos`` (N, nq) in view, for images of width/height ``aspect``."""
    lo, hi = geom_bounds(model, qpos)
    center = 0.5 * (lo + hi)
    fwd, right, up = _basis(azimuth, elevation)
    tan_v = math.tan(math.radians(float(model.vis.global_.fovy)) / 2)
    tan_h = tan_v * aspect
    dist = 0.0
    for corner in np.array(np.meshgrid(*zip(lo, hi, strict=True))).reshape(3, -1).T:
        rel = corner - center
        toward = -float(rel @ fwd)  # how far the corner stands out toward the camera
        need = max(abs(float(rel @ right)) / tan_h, abs(float(rel @ up)) / tan_v)
        dist = max(dist, toward + margin * need)
    dist = max(dist, 1e-2 + float(np.max(hi - lo)))
    return Camera(tuple(float(c) for c in center), dist, azimuth, elevation)


class SceneRenderer:
    """Offscreen images of one MuJoCo model from a fixed camera.

    >>> with SceneRenderer(teacher.model, 400, 400, camera) as r:
    ...     img = r.render(state)          # (400, 400, 3) uint8

    Args:
        model: the MjModel (not modified; a copy is taken if the offscreen buffer must grow).
        width, height: image size in pixels.
        camera: where the camera stands.
        shadows, reflections: MuJoCo's render flags (off by default: cheaper on a CPU).
    """

    def __init__(
        self,
        model: mujoco.MjModel,
        width: int,
        height: int,
        camera: Camera,
        *,
        shadows: bool = False,
        reflections: bool = False,
        max_geom: int = 2000,
        to_qpos=None,
    ):
        if width < 1 or height < 1:
            raise RenderError(f"image size must be positive, got {width}×{height}")
        if model.vis.global_.offwidth < width or model.vis.global_.offheight < height:
            model = copy.copy(model)
            model.vis.global_.offwidth = max(width, model.vis.global_.offwidth)
            model.vis.global_.offheight = max(height, model.vis.global_.offheight)
        self.model, self.width, self.height = model, int(width), int(height)
        self._ctx = None
        self._con = None
        self._ctx = gl_context(self.width, self.height)
        try:
            self._con = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_100.value)
            mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, self._con)
        except Exception as e:
            self.close()
            raise RenderError(
                f"cannot set up OpenGL rendering: {_first_line(e)}; {GL_HINT}"
            ) from None
        self.scene = mujoco.MjvScene(model, maxgeom=max_geom)
        self.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = int(shadows)
        self.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = int(reflections)
        self.option = mujoco.MjvOption()
        self.camera = camera.mjv()
        self.data = mujoco.MjData(model)
        self._ghost = mujoco.MjData(model)
        self._pert = mujoco.MjvPerturb()
        self._rect = mujoco.MjrRect(0, 0, self.width, self.height)
        self._rgb = np.empty((self.height, self.width, 3), dtype=np.uint8)
        nq = model.nq
        self._to_qpos = to_qpos or (lambda s: np.asarray(s)[..., :nq])

    def look_at(self, point: Sequence[float]) -> None:
        """Point the camera at ``point`` (3,), keeping its distance and direction (a camera
        that follows a moving body)."""
        self.camera.lookat[:] = np.asarray(point, dtype=np.float64)

    def set_state(self, state: np.ndarray) -> None:
        """Pose the model: a teacher state, mapped to qpos by ``to_qpos`` (default: the state
        is qpos ⊕ qvel). Only positions matter to the image."""
        self.data.qpos[:] = self._to_qpos(state)
        mujoco.mj_fwdPosition(self.model, self.data)  # kinematics, lights, cameras, tendons

    def add_marker(self, pos: Sequence[float], radius: float, rgba: Sequence[float]) -> None:
        """Add a sphere to the current scene (after ``update_scene``, before drawing)."""
        sc = self.scene
        if sc.ngeom >= sc.maxgeom:
            return
        mujoco.mjv_initGeom(
            sc.geoms[sc.ngeom],
            mujoco.mjtGeom.mjGEOM_SPHERE.value,
            np.array([radius, radius, radius], dtype=np.float64),
            np.asarray(pos, dtype=np.float64),
            np.eye(3).ravel(),
            np.asarray(rgba, dtype=np.float32),
        )
        sc.ngeom += 1

    def add_ghost(self, state: np.ndarray, rgba: Sequence[float]) -> None:
        """Add the model's geoms in ``state`` to the current scene, all of colour ``rgba``
        (translucent, to overlay a second pose)."""
        d = self._ghost
        d.qpos[:] = self._to_qpos(state)
        mujoco.mj_fwdPosition(self.model, d)
        n0 = self.scene.ngeom
        mujoco.mjv_addGeoms(
            self.model, d, self.option, self._pert, mujoco.mjtCatBit.mjCAT_DYNAMIC.value, self.scene
        )
        for g in range(n0, self.scene.ngeom):
            self.scene.geoms[g].rgba[:] = rgba

    def anchors(self) -> np.ndarray:
        """(K, 3) world positions of the joints (not free ones) that attach bodies to the world
        (where a model is fixed), for the current pose."""
        m = self.model
        body = m.jnt_bodyid
        keep = (m.body_parentid[body] == 0) & (m.jnt_type != mujoco.mjtJoint.mjJNT_FREE.value)
        return np.array(self.data.xanchor[keep])

    def update_scene(
        self,
        state: np.ndarray,
        markers: Sequence[Marker] = (),
        ghost: np.ndarray | None = None,
        ghost_rgba: Sequence[float] = (0.9, 0.9, 0.9, 0.25),
    ) -> None:
        """Build the scene of ``state``, with ``markers`` and, if given, the translucent
        ``ghost`` pose (a second state) added."""
        self.set_state(state)
        mujoco.mjv_updateScene(
            self.model,
            self.data,
            self.option,
            self._pert,
            self.camera,
            mujoco.mjtCatBit.mjCAT_ALL.value,
            self.scene,
        )
        if ghost is not None:
            self.add_ghost(ghost, ghost_rgba)
        for pos, radius, rgba in markers:
            self.add_marker(pos, radius, rgba)

    def draw(self) -> np.ndarray:
        """Draw the current scene: (height, width, 3) uint8, a new array."""
        if self._con is None:
            raise RenderError("renderer is closed")
        self._ctx.make_current()
        mujoco.mjr_render(self._rect, self.scene, self._con)
        mujoco.mjr_readPixels(self._rgb, None, self._rect, self._con)
        return self._rgb[::-1].copy()

    def render(self, state: np.ndarray, markers: Sequence[Marker] = ()) -> np.ndarray:
        """Image of the model in ``state`` (nstate,): (height, width, 3) uint8."""
        self.update_scene(state, markers)
        return self.draw()

    def close(self) -> None:
        if self._con is not None:
            if self._ctx is not None:
                self._ctx.make_current()  # the GL objects are freed in their own context
            self._con.free()
            self._con = None
        if self._ctx is not None:
            self._ctx.free()
            self._ctx = None

    def __enter__(self) -> SceneRenderer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self) -> None:
        try:
            self.close()
        except Exception:
            pass
