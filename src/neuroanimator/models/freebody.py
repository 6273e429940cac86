"""Frame operators for a free rigid body on flat ground under gravity, written once for all.

With the ground flat and gravity vertical, the dynamics do not change when the body is moved
horizontally or turned about the vertical axis: the symmetry group is translations in x-y and
rotations about z. The frame operators remove exactly that part of the pose:

- ``to_local``: horizontal position removed (the local x, y are 0, the height z is kept), the
  heading ψ removed from the orientation (the quaternion q' = q_z(ψ)⁻¹ ⊗ q keeps roll and pitch,
  sign chosen with w ≥ 0), linear velocities and external forces turned into the heading frame
  (the body's yaw frame), angular velocities left in the body frame (MuJoCo's convention), other
  joints as they are.
- ``to_local_next(s, s')``: the next state in the frame of ``s``: the displacement turned by
  −ψ(s), the orientation relative to ψ(s), velocities turned by −ψ(s), so the local change
  y − x is the change as the body itself sees it.
- ``to_global(s, y)``: the inverse, with the quaternion renormalized after every emulated step.

In the local frame the position change pairs with the heading-frame velocity exactly, so the
kinematic Δ operator and cubic interpolation stay valid.

State layout assumed (``FreeBodyLayout``): position (3) and quaternion (4, w x y z) among the
positions, world linear velocity (3) and body angular velocity (3) among the velocities, as in
MuJoCo's free joint; forces as world-frame vectors (triples or x-y pairs).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .base import _xp


# ---- quaternions (w, x, y, z), numpy or jax.numpy -----------------------------------------
def quat_mul(a, b):
    """Hamilton product a ⊗ b of quaternions (..., 4)."""
    xp = _xp(a) if _xp(a) is not np else _xp(b)
    aw, ax, ay, az = (a[..., i] for i in range(4))
    bw, bx, by, bz = (b[..., i] for i in range(4))
    return xp.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def quat_to_mat(q):
    """Rotation matrices (..., 3, 3) of unit quaternions (..., 4)."""
    xp = _xp(q)
    w, x, y, z = (q[..., i] for i in range(4))
    rows = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ]
    return xp.stack([xp.stack(r, axis=-1) for r in rows], axis=-2)


def heading(q):
    """Heading ψ (...,): the angle of the body x axis projected on the ground plane."""
    xp = _xp(q)
    w, x, y, z = (q[..., i] for i in range(4))
    return xp.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def yaw_quat(psi):
    """Quaternion (..., 4) of a rotation by ψ about the vertical axis."""
    xp = _xp(psi)
    zero = xp.zeros_like(psi)
    return xp.stack([xp.cos(psi / 2), zero, zero, xp.sin(psi / 2)], axis=-1)


def rotate_z(v, c, s):
    """Turn the x-y components of vectors v (..., 2 or 3) by the angle with cos c, sin s."""
    xp = _xp(v) if _xp(v) is not np else _xp(c)
    x, y = v[..., 0], v[..., 1]
    xy = [c * x - s * y, s * x + c * y]
    rest = [v[..., k] for k in range(2, v.shape[-1])]
    return xp.stack(xy + rest, axis=-1)


def random_quat_tilt(rng: np.random.Generator, psi: np.ndarray, tilt_std: float) -> np.ndarray:
    """Quaternions with heading ψ (uniform or given) and small roll/pitch (normal, radians)."""
    n = psi.shape[0]
    roll = rng.normal(scale=tilt_std, size=n)
    pitch = rng.normal(scale=tilt_std, size=n)
    qr = np.stack([np.cos(roll / 2), np.sin(roll / 2), 0 * roll, 0 * roll], -1)
    qp = np.stack([np.cos(pitch / 2), 0 * pitch, np.sin(pitch / 2), 0 * pitch], -1)
    return quat_mul(yaw_quat(psi), quat_mul(qp, qr))


@dataclasses.dataclass(frozen=True)
class FreeBodyLayout:
    """Where a free body's pose and velocities sit in the state, and which forces are vectors.

    Attributes:
        pos: index of x (x, y, z follow).
        quat: index of w (w, x, y, z follow).
        linvel: index of the world linear velocity vx (vy, vz follow).
        angvel: index of the body angular velocity (3).
        force_vectors: (start, size) of each world-frame force vector in f, size 2 (x, y) or 3.
    """

    pos: int
    quat: int
    linvel: int
    angvel: int
    force_vectors: tuple[tuple[int, int], ...] = ()


class FreeBodyFrame:
    """Mixin giving a teacher the free-body frame operators for the layout ``frame_layout``."""

    frame_layout: FreeBodyLayout
    fixed_frame = False

    def _frame(self, s):
        xp = _xp(s)
        L = self.frame_layout
        psi = heading(s[..., L.quat : L.quat + 4])
        return xp, L, xp.cos(psi), xp.sin(psi), psi

    def _local_quat(self, q, psi, xp):
        q_local = quat_mul(yaw_quat(-psi), q)
        sign = xp.where(q_local[..., :1] < 0, -1.0, 1.0)
        return q_local * sign

    def to_local(self, s, u, f):
        xp, L, c, sn, psi = self._frame(s)
        p, q, v = L.pos, L.quat, L.linvel
        x = _set(xp, s, p, xp.stack([0 * s[..., p], 0 * s[..., p], s[..., p + 2]], -1))
        x = _set(xp, x, q, self._local_quat(s[..., q : q + 4], psi, xp))
        x = _set(xp, x, v, rotate_z(s[..., v : v + 3], c, -sn))
        for i, k in L.force_vectors:
            f = _set(xp, f, i, rotate_z(f[..., i : i + k], c, -sn))
        return x, u, f

    def to_local_next(self, s, s_next):
        xp, L, c, sn, psi = self._frame(s)
        p, q, v = L.pos, L.quat, L.linvel
        d = s_next[..., p : p + 3] - s[..., p : p + 3]
        d_local = rotate_z(d, c, -sn)
        y = _set(
            xp, s_next, p, xp.stack([d_local[..., 0], d_local[..., 1], s_next[..., p + 2]], -1)
        )
        q_next = quat_mul(yaw_quat(-psi), s_next[..., q : q + 4])
        q_now = self._local_quat(s[..., q : q + 4], psi, xp)
        # the sign that keeps the quaternion continuous with the current local one
        sign = xp.where(xp.sum(q_next * q_now, axis=-1, keepdims=True) < 0, -1.0, 1.0)
        y = _set(xp, y, q, q_next * sign)
        return _set(xp, y, v, rotate_z(s_next[..., v : v + 3], c, -sn))

    def to_global(self, s, y):
        xp, L, c, sn, psi = self._frame(s)
        p, q, v = L.pos, L.quat, L.linvel
        d = rotate_z(y[..., p : p + 3], c, sn)
        pos = xp.stack([s[..., p] + d[..., 0], s[..., p + 1] + d[..., 1], y[..., p + 2]], axis=-1)
        out = _set(xp, y, p, pos)
        qg = quat_mul(yaw_quat(psi), y[..., q : q + 4])
        qg = qg / xp.linalg.norm(qg, axis=-1, keepdims=True)
        out = _set(xp, out, q, qg)
        return _set(xp, out, v, rotate_z(y[..., v : v + 3], c, sn))

    def quaternion_pairs(self) -> tuple[tuple[int, int], ...]:
        """(quaternion index, body angular velocity index): the orientation turns by
        q ⊗ exp(½ω dt), used by the kinematic Δ operator (in the local frame too, since the
        heading is removed by a rotation on the left)."""
        L = self.frame_layout
        return ((L.quat, L.angvel),)

    def free_features(self, x):
        """The free body's part of the network encoding of a local state: height, the tilt as
        the rotation matrix of the heading-free quaternion (9), heading-frame linear velocity,
        body angular velocity: (..., nstate) -> (..., 16)."""
        xp = _xp(x)
        L = self.frame_layout
        R = quat_to_mat(x[..., L.quat : L.quat + 4])
        return xp.concatenate(
            [
                x[..., L.pos + 2 : L.pos + 3],
                R.reshape(R.shape[:-2] + (9,)),
                x[..., L.linvel : L.linvel + 3],
                x[..., L.angvel : L.angvel + 3],
            ],
            axis=-1,
        )

    def body_points(self, s, corners: np.ndarray):
        """World positions (..., P, 3) of body-fixed points ``corners`` (P, 3)."""
        L = self.frame_layout
        R = quat_to_mat(s[..., L.quat : L.quat + 4])
        pos = s[..., L.pos : L.pos + 3]
        return pos[..., None, :] + (R[..., None, :, :] @ corners[..., None])[..., 0]

    def transform_states(self, s: np.ndarray, angle: float, shift) -> np.ndarray:
        """States ``s`` (..., S) turned by ``angle`` about the vertical through the origin and
        moved by ``shift`` (x, y): the symmetry the frame operators remove (host side)."""
        L = self.frame_layout
        c, sn = np.cos(angle), np.sin(angle)
        out = np.array(s, dtype=np.float64, copy=True)
        out[..., L.pos : L.pos + 3] = rotate_z(out[..., L.pos : L.pos + 3], c, sn)
        out[..., L.pos : L.pos + 2] += np.asarray(shift, dtype=np.float64)
        q = out[..., L.quat : L.quat + 4]
        out[..., L.quat : L.quat + 4] = quat_mul(yaw_quat(np.full(q.shape[:-1], angle)), q)
        out[..., L.linvel : L.linvel + 3] = rotate_z(out[..., L.linvel : L.linvel + 3], c, sn)
        return out

    def transform_forces(self, f: np.ndarray, angle: float) -> np.ndarray:
        """Forces ``f`` (..., F) turned by ``angle`` about the vertical (host side)."""
        c, sn = np.cos(angle), np.sin(angle)
        out = np.array(f, dtype=np.float64, copy=True)
        for i, k in self.frame_layout.force_vectors:
            out[..., i : i + k] = rotate_z(out[..., i : i + k], c, sn)
        return out


def _set(xp, a, start: int, block):
    """``a`` with ``a[..., start:start+k] = block`` (functional for jax arrays)."""
    k = block.shape[-1]
    if xp is np:
        out = np.array(a, copy=True)
        out[..., start : start + k] = block
        return out
    # a concatenation rather than ``.at[].set`` (a scatter): cheaper for XLA and exported to
    # ONNX as a plain Concat
    return xp.concatenate([a[..., :start], block, a[..., start + k :]], axis=-1)
