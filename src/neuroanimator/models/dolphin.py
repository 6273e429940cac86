"""The paper's hardest model: a mass-spring-damper dolphin that swims by muscle contraction.

After Tu & Terzopoulos' artificial fishes, as used by Grzeszczuk, Terzopoulos & Hinton: nodal
point masses joined by Voigt spring-dampers, muscle springs whose rest lengths the controls
shorten, a quadratic pressure-drag model of the water on the surface faces, and a semi-implicit
(backward) Euler step whose dense linear solve makes the teacher cost grow as O(N³).

Everything is built from the ``refine`` parameter (``build_body``), so the same body can be
made with about 2× and 4× the nodes for the scaling benchmark.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax
from jax.scipy.linalg import cho_factor, cho_solve

from .base import AbstractTeacher, ModelError, ModelSpec, Reflection, _xp

#: Node order inside a ring: dorsal (+z), left (+y), ventral (-z), right (-y).
TOP, LEFT, BOTTOM, RIGHT = 0, 1, 2, 3
MUSCLES = ("front_left", "front_right", "mid_dorsal", "mid_ventral", "rear_dorsal", "rear_ventral")


@dataclasses.dataclass(frozen=True)
class Body:
    """The dolphin's topology and rest geometry (numpy, float64).

    Attributes:
        rest: (N, 3) rest node positions, nose along +x, dorsal side +z, centre of mass at 0.
        mass: (N,) node masses (kg).
        springs: (S, 2) node indices (i, j) of every Voigt unit.
        rest_length: (S,) rest lengths (m) at zero activation.
        stiffness: (S,) spring constants (N/m).
        damping: (S,) dashpot constants (N·s/m).
        muscle: (S, 6) 0/1 membership of each spring in each muscle (``MUSCLES`` order).
        faces: (F, 3) surface triangles, wound so their normals point into the water (the two
            sides of a fluke are two faces).
        face_weight: (F,) weight of each face's drag (1; 0.5 for the flukes, which are
            triangulated both ways to keep the body mirror symmetric).
        rings: (R, 4) node indices of the body rings, nose to tail.
        nose: index of the nose node; flukes: (left, right) fluke-tip node indices.
    """

    rest: np.ndarray
    mass: np.ndarray
    springs: np.ndarray
    rest_length: np.ndarray
    stiffness: np.ndarray
    damping: np.ndarray
    muscle: np.ndarray
    faces: np.ndarray
    face_weight: np.ndarray
    rings: np.ndarray
    nose: int
    flukes: tuple[int, int]

    @property
    def nnode(self) -> int:
        return len(self.rest)

    @property
    def nspring(self) -> int:
        return len(self.springs)


def _profile(s: np.ndarray) -> np.ndarray:
    """Relative girth (0..1) at fraction s of the body length from the nose."""
    s = np.asarray(s, dtype=np.float64)
    front = np.sin(0.5 * np.pi * np.clip(s / 0.35, 0, 1)) ** 0.8
    back = 0.3 + 0.7 * np.cos(0.5 * np.pi * np.clip((s - 0.35) / 0.45, 0, 1))
    return np.where(s < 0.35, front, back)


def build_body(
    refine: int = 1,
    length: float = 2.0,
    total_mass: float = 100.0,
    modulus: float = 3000.0,
    damping_time: float = 0.02,
) -> Body:
    """The dolphin body: a nose node, 5·refine rings of 4 nodes and two fluke tips.

    Springs per ring: its 4 edges and 2 cross struts (diameters); between consecutive rings:
    4 longitudinal springs, 4 surface diagonals (dorsal/ventral node to the next ring's side
    nodes) and 4 interior diagonals (top↔bottom and left↔right of the next ring), which resist
    shear and twist; 4 from the nose to the first ring; 4 from each fluke tip to the last ring
    and one between the tips. refine=1: 23 nodes, 91 springs. Spring constants are
    ``modulus / rest length`` (the same material at every refinement), dashpots
    ``damping_time`` times the spring constant; masses follow the local cross-section.

    Muscles are the longitudinal springs of one side over a stretch of the body: the front half
    left/right (turning), the third quarter dorsal/ventral ("mid") and the last quarter
    dorsal/ventral ("rear": fluke beat).
    """
    nring = 5 * int(refine)
    if nring < 3:
        raise ValueError("refine must be a positive integer")
    half = 0.5 * length
    st = np.linspace(0.12, 0.78, nring)  # ring stations, fraction of length from the nose
    g = _profile(st)
    hz, hy = 0.09 * length * g, 0.075 * length * g
    x_ring = half - length * st
    nodes = [(half, 0.0, 0.0)]
    rings = []
    for k in range(nring):
        idx = []
        for dy, dz in ((0, 1), (1, 0), (0, -1), (-1, 0)):
            idx.append(len(nodes))
            nodes.append((x_ring[k], dy * hy[k], dz * hz[k]))
        rings.append(idx)
    fl = len(nodes)
    nodes += [(-half, 0.14 * length, 0.0), (-half, -0.14 * length, 0.0)]
    rest = np.asarray(nodes, dtype=np.float64)
    rings = np.asarray(rings)

    # masses: ring nodes share their ring's slice of an elliptic cylinder; nose and tips light
    spacing = length * np.gradient(st)
    ring_mass = np.pi * hy * hz * spacing
    mass = np.empty(len(rest))
    mass[rings] = ring_mass[:, None] / 4
    mass[0] = 0.25 * mass[rings[0, 0]]
    mass[fl : fl + 2] = 0.5 * mass[rings[-1, 0]]
    mass *= total_mass / mass.sum()

    springs: list[tuple[int, int]] = []
    muscle: list[int] = []  # index into MUSCLES or -1

    def add(i: int, j: int, m: int = -1) -> None:
        springs.append((int(i), int(j)))
        muscle.append(m)

    for r in rings:
        for a in range(4):
            add(r[a], r[(a + 1) % 4])
        add(r[TOP], r[BOTTOM])
        add(r[LEFT], r[RIGHT])
    nseg = nring - 1
    for k in range(nseg):
        p, q = rings[k], rings[k + 1]
        if k < nseg / 2:
            mus = {LEFT: 0, RIGHT: 1}
        elif k < 3 * nseg / 4:
            mus = {TOP: 2, BOTTOM: 3}
        else:
            mus = {TOP: 4, BOTTOM: 5}
        for a in range(4):
            add(p[a], q[a], mus.get(a, -1))
        for a in (TOP, BOTTOM):
            for b in (LEFT, RIGHT):
                add(p[a], q[b])
        add(p[TOP], q[BOTTOM])
        add(p[BOTTOM], q[TOP])
        add(p[LEFT], q[RIGHT])
        add(p[RIGHT], q[LEFT])
    for a in range(4):
        add(0, rings[0, a])
    for tip in (fl, fl + 1):
        for a in range(4):
            add(tip, rings[-1, a])
    add(fl, fl + 1)
    springs_a = np.asarray(springs)
    lengths = np.linalg.norm(rest[springs_a[:, 1]] - rest[springs_a[:, 0]], axis=1)
    stiffness = modulus / lengths
    mus_m = np.zeros((len(springs), len(MUSCLES)))
    for s, m in enumerate(muscle):
        if m >= 0:
            mus_m[s, m] = 1.0

    # surface: nose cap, ring-to-ring quads, tail cap; flukes as two-sided plates
    faces: list[tuple[int, int, int]] = []

    def face(a: int, b: int, c: int, out: np.ndarray) -> None:
        nrm = np.cross(rest[b] - rest[a], rest[c] - rest[a])
        faces.append((a, b, c) if nrm @ out > 0 else (a, c, b))

    def radial(*idx: int) -> np.ndarray:
        m = rest[list(idx)].mean(0)
        return np.array([0.0, m[1], m[2]])

    for a in range(4):
        b = (a + 1) % 4
        r0 = rings[0]
        face(0, r0[a], r0[b], radial(r0[a], r0[b]) + np.array([0.05, 0, 0]))
        tb, sd = (a, b) if a in (TOP, BOTTOM) else (b, a)
        for k in range(nseg):
            p, q = rings[k], rings[k + 1]
            out = radial(p[a], p[b], q[a], q[b])
            # the diagonal runs dorsal/ventral -> side of the next ring, as the springs do:
            # the surface is mirror symmetric left/right and top/bottom
            face(p[tb], p[sd], q[sd], out)
            face(p[tb], q[sd], q[tb], out)
    last = rings[-1]
    face(last[TOP], last[LEFT], last[BOTTOM], np.array([-1.0, 0, 0]))
    face(last[TOP], last[BOTTOM], last[RIGHT], np.array([-1.0, 0, 0]))
    nbody = len(faces)
    # flukes: both triangulations of the plate (mirror symmetric), each at half weight
    for tri in (
        (last[LEFT], fl, fl + 1),
        (last[LEFT], fl + 1, last[RIGHT]),
        (last[RIGHT], fl + 1, fl),
        (last[RIGHT], fl, last[LEFT]),
    ):
        for up in (1.0, -1.0):
            face(*tri, np.array([0.0, 0.0, up]))
    weight = np.ones(len(faces))
    weight[nbody:] = 0.5

    com = (mass[:, None] * rest).sum(0) / mass.sum()
    return Body(
        rest=rest - com,
        mass=mass,
        springs=springs_a,
        rest_length=lengths,
        stiffness=stiffness,
        damping=damping_time * stiffness,
        muscle=mus_m,
        faces=np.asarray(faces),
        face_weight=weight,
        rings=rings,
        nose=0,
        flukes=(fl, fl + 1),
    )


# ---- frames (pure, numpy or jax.numpy) ----------------------------------------------------
def _normalize(v, xp):
    return v / xp.sqrt(xp.sum(v * v, axis=-1, keepdims=True))


class Dolphin(AbstractTeacher):
    """Dolphin: a 2 m, 100 kg neutrally buoyant swimmer of 23 point masses (a nose, five rings of
    four nodes, two horizontal fluke tips) joined by 91 Voigt spring-dampers, cross struts and
    interior diagonals included so that it resists shear and twist. Six muscles, in antagonist
    pairs, shorten the rest length of their longitudinal springs by up to 25 % at u = 1 (u in
    [0, 1]): the front pair (left/right) bends the front half sideways to turn, the mid and rear
    pairs (dorsal/ventral) bend the tail in the vertical plane to beat the flukes. The names
    say which side contracts and so where the nose swings: front_left bends the nose to the
    left (+y in the body frame); swimming with it held, though, the dolphin turns to its
    *right* (measured: about 44° in 3 s of the test rhythm; at rest the body axis yaws ~2° to
    the right too). Water: each
    surface face of area A, outward normal n and velocity v (mean of its nodes) gets
    -μ·A·(v·n)²·n when it pushes into the water (v·n > 0), shared equally by its nodes;
    μ = 500 kg/m³ (½ρC_d with C_d = 1); no gravity (neutrally buoyant). External force: a 3-D
    push (N) on the whole body, spread over the nodes in proportion to their mass (a current or
    a nudge: it accelerates the body without deforming it). State: node positions (x_i, y_i,
    z_i) then node velocities (world frame), 138 numbers. Simulator: semi-implicit backward
    Euler at 1.5625 ms (springs and dashpots implicit, linearized; water and pushes explicit),
    dense Cholesky solve of the 69×69 system in float64; super step 80 steps = 0.125 s. The
    step is set by accuracy, not stability (it is stable at 31 ms, 40× the explicit limit of
    ~0.8 ms): the muscles' rest lengths jump at every super step and heading errors grow with
    the distance swum, so 2 s rollouts need 1.56 ms to stay within 1 % of the body length of
    a step four times finer (2.5 ms: median 0.5 %, 90th percentile 1.2 %).

    Typical use, as sampled for training and evaluation (a controller starts from rest, so
    the distribution covers starting, not only cruising):
    - states: 75 % swimming: the rest shape, slightly bent (up to ~4 cm) and jittered
      (~5 mm), at a random position, uniform yaw, pitch and roll within ±0.3 and ±0.2 rad,
      swimming forward at 0-2 m/s with a slow body rotation and small node velocity jitter;
      25 % at or near rest: the same but bent at most ~1 cm and jittered a tenth as much (a
      tenth of them exactly the rest shape), forward at 0-0.3 m/s, rotating slowly
      (~0.03 rad/s) with a tenth of the node velocity jitter (a tenth of them exactly still);
    - controls: per trajectory a swimming rhythm (antagonist pairs in anti-phase, rear pair
      lagging the mid pair, 0.5-2 Hz, amplitude 0.3-1), with turning bias on the front pair in
      half of them, rests (all zero) in some stretches, and 15 % of trajectories piecewise
      constant random activations; then in 25 % a relaxed start (all zero for the first 0 to
      half of the steps) followed by a linear ramp of the activations from zero over 0-8
      super steps, and in 10 % a long rest (all zero over 12 steps to the whole trajectory);
      sampled at the middle of each super step;
    - forces: pushes active 20 % of the time, piecewise constant over 1-4 super steps, each
      component normal with standard deviation 30 N.

    ``sample_states`` and ``sample_controls`` draw independently, so a near-rest start meets
    a relaxed start or long rest in about 8 % of trajectories (the "at rest with no
    activation stays at rest" case) and a swimming rhythm from the first step in the rest
    (a controller starting to swim).
    """

    fixed_frame = False
    FORCE_STD = 30.0
    MAX_CONTRACTION = 0.25

    def __init__(
        self,
        refine: int = 1,
        mu: float = 500.0,
        dt: float = 0.125 / 80,
        n: int = 80,
        dtype: Any = jnp.float64,
        name: str = "dolphin",
        **body: float,
    ):
        self.body = build_body(refine, **body)
        self.mu = float(mu)
        self.dtype = dtype
        b = self.body
        N = b.nnode
        self.point_names = tuple(f"node {i}" for i in range(N))
        pos = tuple(f"{c}{i}" for i in range(N) for c in "xyz")
        vel = tuple(f"v{c}{i}" for i in range(N) for c in "xyz")
        self.spec = ModelSpec(
            name=name,
            state_names=pos + vel,
            control_names=MUSCLES,
            force_names=("fx", "fy", "fz"),
            control_low=(0.0,) * 6,
            control_high=(1.0,) * 6,
            force_scale=(self.FORCE_STD,) * 3,
            angle_state=(),
            dt=float(dt),
            n=int(n),
            length=float(b.rest[:, 0].max() - b.rest[:, 0].min()),
            integrator="semi-implicit Euler",
        )
        # frame: axis from the rear rings' centroid to the front rings' centroid; "up" from the
        # mean of the ventral to the mean of the dorsal nodes
        nr = len(b.rings)
        self._front = b.rings[: (nr + 1) // 2].ravel()
        self._rear = b.rings[nr // 2 :].ravel()
        self._top = b.rings[:, TOP]
        self._bottom = b.rings[:, BOTTOM]
        self._wmass = b.mass / b.mass.sum()
        fw = np.zeros((3, N))
        fw[0] = self._wmass
        fw[1, self._front] += 1.0 / len(self._front)
        fw[1, self._rear] -= 1.0 / len(self._rear)
        fw[2, self._top] += 1.0 / len(self._top)
        fw[2, self._bottom] -= 1.0 / len(self._bottom)
        self._frame_weights = fw  # (3, N): rows give com, nose axis, up from the nodes
        self._ops = _assembly_operators(b)
        self._jit: dict[tuple[int, bool], Any] = {}

    # ---- dynamics ---------------------------------------------------------------------------
    def _consts(self, products: bool = False):
        """The step's constants (jnp arrays); ``products``: gather by products with the
        incidence matrices (faster under a large ``vmap``) rather than by indexing (faster
        for one sample)."""
        b, dt = self.body, self.dtype
        ops = {k: jnp.asarray(v, dt) for k, v in self._ops.items() if not k.endswith("index")}
        return dict(
            ops,
            products=bool(products),
            i=jnp.asarray(b.springs[:, 0]),
            j=jnp.asarray(b.springs[:, 1]),
            L0=jnp.asarray(b.rest_length, dt),
            k=jnp.asarray(b.stiffness, dt),
            c=jnp.asarray(b.damping, dt),
            P=jnp.asarray(b.muscle, dt),
            m=jnp.asarray(b.mass, dt),
            faces=jnp.asarray(b.faces),
            fw=jnp.asarray(b.face_weight, dt),
            entry_index=jnp.asarray(self._ops["entry_index"]),
        )

    def forces(self, x, v, u, f, C):
        """Spring, water and push forces and the spring Jacobian blocks, one sample.

        Args:
            x, v: (N, 3) node positions and velocities; u: (6,) muscles; f: (3,) push (world).
            C: the constants of ``_consts``.
        Returns:
            force (N, 3), and per spring the unit direction e (S, 3), the stiffness block
            Kb (S, 3, 3) and damping block Db (S, 3, 3), where the force Jacobians are
            ∂f/∂x = -Gᵀ Kb G and ∂f/∂v = -Gᵀ Db G (G the signed incidence of the springs).

        Scatters are written as products with constant incidence matrices (under ``vmap`` a
        matrix product over the whole batch, where XLA:CPU's batched scatter is serial and
        cost more than the solve); gathers too when ``C["products"]`` (large batches).
        """
        L = C["L0"] * (1.0 - self.MAX_CONTRACTION * (C["P"] @ u))
        d = _along(C, x)
        ln = jnp.sqrt(jnp.sum(d * d, axis=-1))
        e = d / ln[:, None]
        rate = jnp.sum(_along(C, v) * e, axis=-1)
        tension = C["k"] * (ln - L) + C["c"] * rate
        force = -(C["Gt"] @ (tension[:, None] * e))
        # water: quadratic pressure drag on faces pushing into it, explicit
        if self.mu > 0:
            if C["products"]:
                cr = jnp.cross(C["E1"] @ x, C["E2"] @ x)
                vm = C["Avg"] @ v
            else:
                p = x[C["faces"]]
                cr = jnp.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
                vm = v[C["faces"]].mean(axis=1)
            a2 = jnp.sqrt(jnp.sum(cr * cr, axis=-1))
            nrm = cr / a2[:, None]
            vn = jnp.sum(vm * nrm, axis=-1)
            mag = -self.mu * 0.5 * C["fw"] * a2 * jnp.where(vn > 0, vn * vn, 0.0)
            force = force + C["AvgT"] @ (mag[:, None] * nrm)  # a third to each corner
        force = force + (C["m"] / jnp.sum(C["m"]))[:, None] * f[None, :]
        ee = e[:, :, None] * e[:, None, :]
        geo = jnp.maximum(0.0, 1.0 - L / ln)  # clamped: keeps the system positive definite
        eye = jnp.eye(3, dtype=x.dtype)
        Kb = C["k"][:, None, None] * (ee + geo[:, None, None] * (eye - ee))
        Db = C["c"][:, None, None] * ee
        return force, e, Kb, Db

    def system_matrix(self, Kb, Db, C, h):
        """(3N, 3N) M + h·GᵀDbG + h²·GᵀKbG from the spring blocks Kb, Db (S, 3, 3).

        Assembled without a scatter: the diagonal 3×3 blocks are |G|ᵀ·B (a product with the
        unsigned incidence), the off-diagonal ones −B of the spring joining the two nodes
        (summed over parallel springs by a constant pair matrix); one gather with a constant
        (3N, 3N) index then lays their entries out densely (zeros where no spring joins).
        """
        S = Kb.shape[0]
        Bf = (h * Db + (h * h) * Kb).reshape(S, 9)
        diag = C["absGt"] @ Bf + C["Mblk"]
        off = -(C["pair"] @ Bf)
        table = jnp.concatenate([jnp.zeros((1, 9), Bf.dtype), diag, off]).reshape(-1)
        return table[C["entry_index"]]

    def _step(self, x, v, u, f, C, h):
        """One backward-Euler step of length h: (N, 3), (N, 3) -> (N, 3), (N, 3).

        Solves (M + h·GᵀDbG + h²·GᵀKbG) Δv = h·(f - h·GᵀKbG v) — the linearized
        (M - h·D - h²·K) Δv = h·(f + h·K v) — by a dense Cholesky factorization: at 69 unknowns
        (refine=1) a banded or block-tridiagonal factorization saves few flops and, written as
        a chain of small XLA ops, costs more in overhead than one LAPACK call; the dense solve
        is also the honest O(N³) baseline of the paper.
        """
        N = x.shape[0]
        force, e, Kb, Db = self.forces(x, v, u, f, C)
        A = self.system_matrix(Kb, Db, C, h)
        kv = jnp.einsum("sab,sb->sa", Kb, _along(C, v))
        rhs = h * (force - h * (C["Gt"] @ kv))  # -GᵀKbG v
        dv = cho_solve(cho_factor(A, lower=True), rhs.reshape(-1)).reshape(N, 3)
        v = v + dv
        return x + h * v, v

    #: batch size from which the gathers are done by incidence products (measured crossover:
    #: indexing is faster for one sample, products at 256 and 1024; in between not resolved
    #: on this busy machine)
    PRODUCTS_FROM_BATCH = 64

    def _rollout_fn(self, n: int, products: bool):
        C = self._consts(products)
        h = self.spec.dt
        N = self.body.nnode

        def one(s0, u, f):
            x0, v0 = s0[: 3 * N].reshape(N, 3), s0[3 * N :].reshape(N, 3)

            def sup(carry, uf):
                def sub(c, _):
                    return self._step(c[0], c[1], uf[0], uf[1], C, h), None

                carry, _ = lax.scan(sub, carry, None, length=n)
                return carry, jnp.concatenate([carry[0].reshape(-1), carry[1].reshape(-1)])

            _, out = lax.scan(sup, (x0, v0), (u, f))
            return out

        return jax.jit(jax.vmap(one))

    def simulator(self) -> str:
        return "JAX (XLA:CPU): a jitted lax.scan of the implicit mass-spring step, float64"

    def _simulate(self, s0, u, f, n):
        with jax.enable_x64(self.dtype == jnp.float64):
            key = (n, s0.shape[0] >= self.PRODUCTS_FROM_BATCH)
            if key not in self._jit:
                self._jit[key] = self._rollout_fn(*key)
            dt = self.dtype
            out = self._jit[key](jnp.asarray(s0, dt), jnp.asarray(u, dt), jnp.asarray(f, dt))
            out = np.asarray(out, dtype=np.float64)
        return np.concatenate([s0[:, None], out], axis=1)

    def energy(self, s) -> np.ndarray:
        """Kinetic plus spring potential energy (J) at zero activation: (..., S) -> (...)."""
        b = self.body
        s = np.asarray(s, dtype=np.float64)
        x = self.points(s)
        v = s[..., 3 * b.nnode :].reshape(s.shape[:-1] + (b.nnode, 3))
        ke = 0.5 * np.sum(b.mass[:, None] * v * v, axis=(-1, -2))
        ln = np.linalg.norm(x[..., b.springs[:, 1], :] - x[..., b.springs[:, 0], :], axis=-1)
        return ke + 0.5 * np.sum(b.stiffness * (ln - b.rest_length) ** 2, axis=-1)

    # ---- typical use ------------------------------------------------------------------------
    def rest_state(self) -> np.ndarray:
        """(S,) the rest shape at the origin, nose along +x, at rest."""
        return np.concatenate([self.body.rest.reshape(-1), np.zeros(3 * self.body.nnode)])

    #: fraction of sampled states at or near rest, and of control sequences with a relaxed
    #: start then a ramp, or with a long rest (see the class docstring)
    REST_STATES, RELAXED_START, LONG_REST = 0.25, 0.25, 0.10

    def sample_states(self, rng, batch):
        """(batch, S) initial states of the typical-use distribution (class docstring)."""
        b = self.body
        r = b.rest
        xs = (r[:, 0] - r[:, 0].min()) / (r[:, 0].max() - r[:, 0].min())  # 0 tail .. 1 nose
        bend = rng.uniform(-0.03, 0.03, size=(batch, 2, 1)) * (2 * xs - 1) ** 2
        x = np.repeat(r[None], batch, axis=0)
        x[:, :, 1:] += np.swapaxes(bend, 1, 2)
        x += rng.normal(scale=0.001, size=x.shape)
        yaw = rng.uniform(-np.pi, np.pi, batch)
        pitch = rng.uniform(-0.3, 0.3, batch)
        roll = rng.uniform(-0.2, 0.2, batch)
        R = _rotation(yaw, pitch, roll)  # (B, 3, 3)
        speed = rng.uniform(0.0, 2.0, batch)
        omega = rng.normal(scale=0.3, size=(batch, 3))
        v = speed[:, None, None] * np.array([1.0, 0, 0]) + np.cross(omega[:, None], r[None])
        v = v + rng.normal(scale=0.01, size=v.shape)
        offset = rng.uniform(-5, 5, size=(batch, 1, 3))
        # at or near rest (drawn after the above, so the swimming states are unchanged)
        near = rng.random(batch) < self.REST_STATES
        exact_shape = rng.random(batch) < 0.1
        exact_still = rng.random(batch) < 0.1
        xr = np.repeat(r[None], batch, axis=0)
        bend_r = rng.uniform(-0.01, 0.01, size=(batch, 2, 1)) * (2 * xs - 1) ** 2
        xr[:, :, 1:] += np.swapaxes(bend_r, 1, 2)
        xr += rng.normal(scale=0.0001, size=xr.shape)
        xr[exact_shape] = r
        speed_r = rng.uniform(0.0, 0.3, batch)
        omega_r = rng.normal(scale=0.03, size=(batch, 3))
        vr = speed_r[:, None, None] * np.array([1.0, 0, 0]) + np.cross(omega_r[:, None], r[None])
        vr = vr + rng.normal(scale=0.001, size=vr.shape)
        vr[exact_still] = 0.0
        x = np.where(near[:, None, None], xr, x)
        v = np.where(near[:, None, None], vr, v)
        pos = np.einsum("bij,bnj->bni", R, x) + offset
        vel = np.einsum("bij,bnj->bni", R, v)
        return np.concatenate([pos.reshape(batch, -1), vel.reshape(batch, -1)], axis=1)

    def sample_controls(self, rng, batch, steps):
        """(batch, steps, 6) muscle activations of the typical-use distribution (class
        docstring)."""
        t = (np.arange(steps) + 0.5) * self.spec.dt_super  # (T,)
        freq = rng.uniform(0.5, 2.0, (batch, 1))
        phase = rng.uniform(0, 2 * np.pi, (batch, 1))
        amp = rng.uniform(0.3, 1.0, (batch, 1))
        lag = rng.uniform(0.15, 0.35, (batch, 1)) * 2 * np.pi
        w = 2 * np.pi * freq * t[None] + phase  # (B, T)
        mid, rear = np.sin(w), np.sin(w - lag)
        u = np.zeros((batch, steps, 6))
        u[..., 2], u[..., 3] = amp * np.maximum(mid, 0), amp * np.maximum(-mid, 0)
        u[..., 4], u[..., 5] = amp * np.maximum(rear, 0), amp * np.maximum(-rear, 0)
        turn = rng.uniform(-1, 1, (batch, 1)) * (rng.random((batch, 1)) < 0.5)
        hold = rng.integers(2, 9, (batch, 1))
        turn = turn * (((np.arange(steps)[None] // hold) % 2) == 0)  # on and off
        u[..., 0], u[..., 1] = np.maximum(turn, 0), np.maximum(-turn, 0)
        # rests: a stretch with the muscles relaxed
        rest = rng.random(batch) < 0.3
        start = rng.integers(0, max(steps, 1), batch)
        length = rng.integers(2, 9, batch)
        k = np.arange(steps)[None]
        off = rest[:, None] & (k >= start[:, None]) & (k < (start + length)[:, None])
        u[off] = 0.0
        # some trajectories: piecewise constant random activations
        rand = rng.random(batch) < 0.15
        seg = np.cumsum(rng.random((batch, steps, 6)) < 0.3, axis=1)
        val = rng.random((batch, steps + 1, 6)) * (rng.random((batch, steps + 1, 6)) < 0.6)
        u[rand] = np.take_along_axis(val, seg, axis=1)[rand]
        # a relaxed start, then a ramp up; or a long rest (drawn after the above)
        relaxed = rng.random(batch) < self.RELAXED_START
        t0 = rng.integers(0, steps // 2 + 1, batch)
        ramp = rng.integers(0, 9, batch)
        gain = np.clip((k + 1 - t0[:, None]) / (ramp[:, None] + 1), 0.0, 1.0)
        u = np.where(relaxed[:, None, None], u * gain[..., None], u)
        long = rng.random(batch) < self.LONG_REST
        lstart = rng.integers(0, max(steps - 11, 1), batch)
        llen = rng.integers(12, steps + 1, batch) if steps >= 12 else np.full(batch, steps)
        off = long[:, None] & (k >= lstart[:, None]) & (k < (lstart + llen)[:, None])
        u[off] = 0.0
        return np.clip(u, 0.0, 1.0)

    def sample_forces(self, rng, batch, steps):
        seg = np.cumsum(rng.random((batch, steps, 1)) < 0.4, axis=1)
        on = rng.random((batch, steps + 1, 1)) < 0.2
        val = rng.normal(scale=self.FORCE_STD, size=(batch, steps + 1, 3)) * on
        return np.take_along_axis(val, np.repeat(seg, 3, axis=2), axis=1)

    # ---- points, frames ---------------------------------------------------------------------
    def points(self, s):
        """Node positions: (..., S) -> (..., N, 3)."""
        N = self.body.nnode
        return s[..., : 3 * N].reshape(s.shape[:-1] + (N, 3))

    def _vel(self, s):
        N = self.body.nnode
        return s[..., 3 * N :].reshape(s.shape[:-1] + (N, 3))

    def velocity_pairs(self):
        N = self.body.nnode
        return tuple((k, 3 * N + k) for k in range(3 * N))

    def segments(self) -> list[np.ndarray]:
        """Node indices of the body's four segments, nose to tail: head (nose and the first
        rings), middle (near the centre of mass), rear, tail (last rings and the flukes)."""
        b = self.body
        chunks = np.array_split(np.arange(len(b.rings)), 4)
        segs = [b.rings[c].ravel() for c in chunks]
        segs[0] = np.concatenate([[b.nose], segs[0]])
        segs[-1] = np.concatenate([segs[-1], list(b.flukes)])
        return segs

    def spring_body(self):
        """The body the spring renderer draws."""
        return self.body

    def reflection(self) -> Reflection:
        """The mirror image in the world's x-z plane (y -> -y): the body is symmetric left to
        right, so every node is mapped on its mirror node, the front pair of muscles swap and
        the other pairs (dorsal/ventral) stay; the push's y component flips."""
        r = self.body.rest
        flip = np.array([1.0, -1.0, 1.0])
        d = np.linalg.norm(r[None, :, :] - (r * flip)[:, None, :], axis=-1)  # (N, N)
        mate = d.argmin(axis=1)
        if not np.allclose(d[np.arange(len(r)), mate], 0.0, atol=1e-12):
            raise ModelError("the dolphin body is not left-right symmetric")
        N = len(r)
        pos = (3 * mate[:, None] + np.arange(3)).ravel()
        index = np.concatenate([pos, 3 * N + pos])
        sign = np.tile(flip, 2 * N)
        swap = {MUSCLES.index("front_left"): MUSCLES.index("front_right")}
        swap.update({b: a for a, b in swap.items()})
        return Reflection(
            state_index=tuple(int(i) for i in index),
            state_sign=tuple(float(g) for g in sign),
            control_index=tuple(swap.get(k, k) for k in range(len(MUSCLES))),
            control_sign=(1.0,) * len(MUSCLES),
            force_index=(0, 1, 2),
            force_sign=(1.0, -1.0, 1.0),
        )

    def hierarchy_groups(self, structure: str = "suf", latent: int = 16) -> list[dict] | None:
        """The tree of sub-networks for a hierarchical emulator (``emulator.Hierarchy``).

        Root: the whole body's rigid motion — it reads the full input and emits the Δ of the
        middle segment (which carries the centre of mass) and ``latent`` features of the whole
        body's motion; children: the head, rear and tail segments, each reading its own nodes,
        the neighbouring segments' nodes, the controls and forces, and the root's output.
        Indices refer to the network input (local state, then the groups of ``structure``)
        and output (the local state's Δ: node positions then velocities).
        """
        N = self.body.nnode
        groups_in = list(structure)  # "suf", "sf", "su" or "s"
        sizes = {"s": 6 * N, "u": self.spec.ncontrol, "f": self.spec.nforce}
        start = np.cumsum([0] + [sizes[g] for g in groups_in])
        ext = np.concatenate(
            [np.arange(start[k], start[k + 1]) for k, g in enumerate(groups_in) if g != "s"]
            or [np.zeros(0, int)]
        )
        s0 = int(start[groups_in.index("s")])

        def coords(nodes: np.ndarray) -> np.ndarray:
            nodes = np.sort(nodes)
            xyz = (3 * nodes[:, None] + np.arange(3)).ravel()
            return np.concatenate([xyz, 3 * N + xyz])

        segs = self.segments()
        n_in = int(start[-1])
        groups = [
            {
                "name": "body",
                "parent": -1,
                "inputs": list(range(n_in)),
                "outputs": coords(segs[1]).tolist(),
                "latent": int(latent),
            }
        ]
        for k, name in ((0, "head"), (2, "rear"), (3, "tail")):
            near = np.concatenate([segs[m] for m in range(max(0, k - 1), min(4, k + 2))])
            groups.append(
                {
                    "name": name,
                    "parent": 0,
                    "inputs": np.concatenate([s0 + coords(near), ext]).astype(int).tolist(),
                    "outputs": coords(segs[k]).tolist(),
                }
            )
        return groups

    def frame(self, s):
        """Centre of mass (..., 3) and body rotation (..., 3, 3) (columns: nose, left, dorsal
        directions in the world) of states s (..., S)."""
        xp = _xp(s)
        x = self.points(s)
        # one product gives the centre of mass, the nose axis and the "up" vector
        com, ax, up = xp.moveaxis(
            xp.einsum("kn,...nc->...kc", xp.asarray(self._frame_weights, x.dtype), x), -2, 0
        )
        e1 = _normalize(ax, xp)
        e3 = _normalize(up - xp.sum(up * e1, axis=-1, keepdims=True) * e1, xp)
        e2 = xp.cross(e3, e1)
        return com, xp.stack([e1, e2, e3], axis=-1)

    def _express(self, com, R, s):
        xp = _xp(s)
        shape = s.shape[:-1]
        p = xp.einsum("...ji,...nj->...ni", R, self.points(s) - com[..., None, :])
        v = xp.einsum("...ji,...nj->...ni", R, self._vel(s))
        return xp.concatenate([p.reshape(shape + (-1,)), v.reshape(shape + (-1,))], axis=-1)

    def to_local(self, s, u, f):
        """Positions relative to the centre of mass and velocities, both in the body frame of
        s; the push f in the body frame; muscles unchanged."""
        com, R = self.frame(s)
        xp = _xp(s)
        return self._express(com, R, s), u, xp.einsum("...ji,...j->...i", R, f)

    def to_local_next(self, s, s_next):
        com, R = self.frame(s)
        return self._express(com, R, s_next)

    def to_global(self, s, y):
        com, R = self.frame(s)
        xp = _xp(y) if _xp(y) is not np else _xp(s)
        shape = y.shape[:-1]
        p = xp.einsum("...ij,...nj->...ni", R, self.points(y)) + com[..., None, :]
        v = xp.einsum("...ij,...nj->...ni", R, self._vel(y))
        return xp.concatenate([p.reshape(shape + (-1,)), v.reshape(shape + (-1,))], axis=-1)


def _along(C: dict, y):
    """Differences y[j] - y[i] along every spring: (N, 3) -> (S, 3)."""
    return C["G"] @ y if C["products"] else y[C["j"]] - y[C["i"]]


def _assembly_operators(b: Body) -> dict[str, np.ndarray]:
    """Constant matrices that replace gathers and scatters in the step (numpy, float64).

    G (S, N): signed incidence (row s: -1 at node i, +1 at node j), so G·x are the spring
    vectors; Gt = Gᵀ; absGt = |G|ᵀ; E1, E2 (F, N): the two edge vectors of each face from its
    first corner; Avg (F, N): the mean of a face's corners, AvgT = Avgᵀ; Mblk (N, 9): the node
    masses on the diagonal of each flattened 3×3 block; pair (P, S): which springs join each
    joined node pair; entry_index (3N, 3N) int: the entry of the flattened block table
    [0, diag, off] (each block 9 numbers) to place at each entry of the system matrix.
    """
    N, S, F = b.nnode, b.nspring, len(b.faces)
    i, j = b.springs[:, 0], b.springs[:, 1]
    G = np.zeros((S, N))
    G[np.arange(S), i] = -1.0
    G[np.arange(S), j] = 1.0
    corner = np.zeros((3, F, N))
    for c in range(3):
        corner[c, np.arange(F), b.faces[:, c]] = 1.0
    pairs: dict[tuple[int, int], int] = {}
    for a, c in zip(i, j, strict=True):
        pairs.setdefault((min(a, c), max(a, c)), len(pairs))
    pair = np.zeros((len(pairs), S))
    for s, (a, c) in enumerate(zip(i, j, strict=True)):
        pair[pairs[(min(a, c), max(a, c))], s] = 1.0
    index = np.zeros((N, N), dtype=np.int32)
    index[np.arange(N), np.arange(N)] = 1 + np.arange(N)
    for (a, c), p in pairs.items():
        index[a, c] = index[c, a] = 1 + N + p
    r = np.arange(3)
    entry = 9 * index[:, None, :, None] + 3 * r[None, :, None, None] + r[None, None, None, :]
    entry = entry.reshape(3 * N, 3 * N)
    return {
        "G": G,
        "Gt": G.T.copy(),
        "absGt": np.abs(G).T.copy(),
        "E1": corner[1] - corner[0],
        "E2": corner[2] - corner[0],
        "Avg": corner.sum(0) / 3.0,
        "AvgT": corner.sum(0).T / 3.0,
        "Mblk": b.mass[:, None] * np.eye(3).reshape(1, 9),
        "pair": pair,
        "entry_index": entry,
    }


def _rotation(yaw, pitch, roll) -> np.ndarray:
    """(B, 3, 3) rotations Rz(yaw)·Ry(pitch)·Rx(roll)."""
    cy, sy, cp, sp, cr, sr = (f(a) for a in (yaw, pitch, roll) for f in (np.cos, np.sin))
    z, o = np.zeros_like(cy), np.ones_like(cy)
    Rz = np.stack([cy, -sy, z, sy, cy, z, z, z, o], -1).reshape(-1, 3, 3)
    Ry = np.stack([cp, z, sp, z, o, z, -sp, z, cp], -1).reshape(-1, 3, 3)
    Rx = np.stack([o, z, z, z, cr, -sr, z, sr, cr], -1).reshape(-1, 3, 3)
    return Rz @ Ry @ Rx
