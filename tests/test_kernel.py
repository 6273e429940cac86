"""The host kernel translated from a traced step, against JAX evaluating the same function."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from conftest import inputs

import neuroanimator as na
from neuroanimator import cache
from neuroanimator.emulator import kernel, rollout_jax
from neuroanimator.emulator.kernel import StepKernel, Unsupported

pytestmark = pytest.mark.skipif(not kernel.enabled(), reason="numba kernel turned off")


def _check(fn, S, U, F, seed=0, n=16, atol=2e-6, rtol=2e-6):
    """The kernel's one-step results against jax.jit(fn) on random inputs, one sample at a
    time (``step``) and in the batched kernel (a full pass of lanes and a partial one)."""
    k = StepKernel(fn, S, U, F)
    rng = np.random.default_rng(seed)
    ref = jax.jit(fn)
    for _ in range(n):
        s, u, f = (rng.normal(size=m).astype(np.float32) * 2 for m in (S, U, F))
        got, want = k.step(s, u, f), np.asarray(ref(s, u, f))
        np.testing.assert_allclose(got, want, atol=atol, rtol=rtol)
    B = kernel.LANES + 5
    s, u, f = (rng.normal(size=(B, 1, m)).astype(np.float32) * 2 for m in (S, U, F))
    assert k.lanes() is not None
    got = k.rollout(s[:, 0], u, f, threads=2)[:, 1]
    want = np.asarray(jax.vmap(ref)(s[:, 0], u[:, 0], f[:, 0]))
    np.testing.assert_allclose(got, want, atol=atol, rtol=rtol)
    return k


def test_elementwise_structural_and_reductions():
    W = np.random.default_rng(1).normal(size=(5, 9)).astype(np.float32)

    def fn(s, u, f):
        a = jnp.concatenate([jnp.sin(s[:3]), jnp.cos(s[3:]), u * f[0]])  # (9,)
        b = jnp.where(a > 0.1, a**3, jnp.arctan2(a, 1.0 + a * a))
        m = jnp.stack([s[:2], u[:2]], axis=-1)  # (2, 2)
        q = (m @ m.T).reshape(-1)  # batch-free small dot
        g = jnp.sqrt(jnp.sum(s * s) + 1e-3) + jnp.max(a) - jnp.min(b)
        out = W @ b + q[0] * g
        return s.at[jnp.array([0, 2, 4])].set(out[:3]).at[1].add(jnp.tanh(out[3]) - out[4])

    _check(fn, 6, 3, 2)


def test_large_layers_every_activation():
    rng = np.random.default_rng(2)
    W1 = rng.normal(size=(67, 20)).astype(np.float32) / 4
    W2 = rng.normal(size=(9, 67)).astype(np.float32) / 8
    acts = [jnp.tanh, jax.nn.sigmoid, jax.nn.relu, jax.nn.gelu, jax.nn.soft_sign, jax.nn.silu]
    for act in acts:

        def fn(s, u, f, act=act):
            x = jnp.concatenate([s, u, f, s * s])
            h = act(W1 @ x + 0.1)
            return s + 0.1 * (W2 @ h)

        _check(fn, 9, 1, 1, atol=2e-5, rtol=2e-5)


def test_elementwise_chains_run_in_one_loop():
    """A chain of large elementwise ops whose values are read once (a layer's bias, its
    activation, a scale) is one loop, in both kernels; a value read twice keeps its buffer,
    and the results are JAX's."""
    rng = np.random.default_rng(4)
    W = rng.normal(size=(80, 12)).astype(np.float32) / 3
    b = rng.normal(size=80).astype(np.float32)

    def fn(s, u, f):
        h = 0.5 * jnp.tanh(W @ jnp.concatenate([s, u, f]) + b)  # add, tanh, mul: one loop
        g = jnp.sin(h)  # read twice below: computed once, into its own buffer
        return s + (g * g + g)[:10]

    k = _check(fn, 10, 1, 1, atol=2e-5, rtol=2e-5)
    loops = [ln for ln in k.source.splitlines() if "_tanh(" in ln and "w[" in ln]
    assert len(loops) == 1 and "+" in loops[0] and "*" in loops[0], loops
    lane_src = k._translate(kernel.LANES)[0]
    assert sum("_tanh(" in ln and "w[" in ln for ln in lane_src.splitlines()) == 1
    assert sum("_sin(" in ln for ln in lane_src.splitlines() if "w[" in ln) == 1


def test_an_equation_met_again_on_the_same_values_is_translated_once():
    """The same computation traced twice on the same values (as the dolphin's body frame is,
    by ``to_local`` and by ``to_global``, each with its own copy of the constant matrix; also
    through a jitted function called twice) is translated once, in both kernels, with JAX's
    results; the same computation on other values is not merged."""
    rng = np.random.default_rng(7)
    W = rng.normal(size=(30, 12)).astype(np.float32) / 3

    def frame(s):
        return jnp.tanh(jnp.asarray(W) @ s)  # the trace makes a new constant at each call

    jitted = jax.jit(frame)

    def fn(s, u, f):
        a = frame(s)[:12] * frame(s)[12:24] + jitted(s)[:12] * jitted(s)[18:]
        return s + 0.1 * a + 0.01 * frame(s * 0.5)[:12]

    def once(s, u, f):  # the same, each value computed once by hand
        h = frame(s)
        return s + 0.1 * (h[:12] * h[12:24] + h[:12] * h[18:]) + 0.01 * frame(s * 0.5)[:12]

    def merged(s, u, f):  # frame(s * 0.5) wrongly taken for frame(s)
        h = frame(s)
        return s + 0.1 * (h[:12] * h[12:24] + h[:12] * h[18:]) + 0.01 * h[:12]

    k = _check(fn, 12, 1, 1, atol=2e-5, rtol=2e-5)
    ref, wrong = StepKernel(once, 12, 1, 1), StepKernel(merged, 12, 1, 1)
    for lanes in (0, kernel.LANES):
        got, want, less = (x._translate(lanes)[0].count("_tanh(") for x in (k, ref, wrong))
        assert got == want > less, (lanes, got, want, less)


def test_an_optimization_barrier_is_no_copy_in_either_kernel():
    """A barrier (the network's input has one, for XLA) passes its operand on: the kernels of
    a layer read through one are the kernels without it, and give JAX's results."""
    rng = np.random.default_rng(3)
    W = jnp.asarray(rng.normal(size=(40, 14)).astype(np.float32) / 4)

    def layer(z):
        return jnp.tanh(W @ z)[:12]

    def fn(s, u, f):
        z = jnp.concatenate([jnp.sin(s), u])
        return s + 0.1 * layer(jax.lax.optimization_barrier(z))

    k = _check(fn, 12, 2, 1, atol=2e-5, rtol=2e-5)
    ref = StepKernel(lambda s, u, f: s + 0.1 * layer(jnp.concatenate([jnp.sin(s), u])), 12, 2, 1)
    for lanes in (0, kernel.LANES):
        assert k._translate(lanes)[0] == ref._translate(lanes)[0], lanes


def test_products_of_one_input_are_one_stacked_product_in_the_batched_kernel():
    """A network's first layer and its skip read the same input: the batched kernel makes one
    BLAS call of both matrices stacked, split back into each one's rows, with JAX's results;
    a product of another vector stays its own (here a loop nest: it has few rows). The
    one-sample kernel keeps two products, of one copy of the input."""
    rng = np.random.default_rng(6)
    W1, K = (rng.normal(size=(n, 14)).astype(np.float32) / 4 for n in (70, 9))
    W2 = rng.normal(size=(9, 70)).astype(np.float32) / 8

    def fn(s, u, f):
        x = jnp.concatenate([jnp.sin(s), u, f])  # (14,)
        return s + 0.1 * (W2 @ jnp.tanh(W1 @ x) + K @ x)

    k = _check(fn, 9, 3, 2, atol=2e-5, rtol=2e-5)
    source = k._translate(kernel.LANES)[0]
    dots = [ln.strip() for ln in source.splitlines() if "np.dot(" in ln]
    assert len(dots) == 1 and "reshape((79, 14))" in dots[0], dots
    assert source.count("for r_ in range(9):") == 1
    stored = re.findall(r"^\s*w\[\d+\] = (v\d+)$", k.source, re.M)
    assert len(stored) >= 14 and len(stored) == len(set(stored)), stored


@pytest.mark.parametrize("k_in", [64, 70])
def test_a_layer_of_few_rows_is_a_loop_nest_in_the_batched_kernel(k_in):
    """A constant matrix of up to LANE_LOOP_ROWS rows multiplies the lanes in a loop nest of
    the kernel's own (an output layer: BLAS is slow for so few rows), with JAX's results in
    the narrow and the wide pass, k a multiple of LANE_LOOP_K or not; more rows stay BLAS."""
    rng = np.random.default_rng(7)
    n_small = kernel.LANE_LOOP_ROWS
    W1 = rng.normal(size=(k_in, 12)).astype(np.float32) / 3
    W2 = rng.normal(size=(n_small, k_in)).astype(np.float32) / 8
    W3 = rng.normal(size=(n_small + 1, k_in)).astype(np.float32) / 8

    def fn(s, u, f):
        h = jnp.tanh(W1 @ jnp.concatenate([s, u, f]))
        return s + 0.1 * (W2 @ h)[:10] + 0.05 * (W3 @ (h * h))[-10:]  # two inputs: not stacked

    k = _check(fn, 10, 1, 1, atol=2e-5, rtol=2e-5)
    for width in (kernel.LANES, kernel.WIDE_LANES):
        source = k._translate(width)[0]
        assert source.count(f"for r_ in range({n_small}):") == 1
        dots = [ln for ln in source.splitlines() if "np.dot(" in ln]
        assert len(dots) == 2 and f"reshape(({n_small + 1}, {k_in}))" in dots[1], dots
    B = 2 * kernel.WIDE_LANES + 3
    s, u, f = (rng.normal(size=(B, 1, m)).astype(np.float32) for m in (10, 1, 1))
    got = k.rollout(s[:, 0], u, f, threads=2)[:, 1]
    want = np.asarray(jax.vmap(jax.jit(fn))(s[:, 0], u[:, 0], f[:, 0]))
    np.testing.assert_allclose(got, want, atol=2e-5, rtol=2e-5)


def test_batched_dot_general():
    rng = np.random.default_rng(3)
    A = rng.normal(size=(4, 3, 60)).astype(np.float32)

    def fn(s, u, f):
        v = jnp.broadcast_to(jnp.concatenate([s, u]), (4, 60))
        y = jnp.einsum("bik,bk->bi", A, v)  # batch dims, rows from the constant
        z = jnp.einsum("bk,bik->ib", v, A)
        return s + 0.01 * jnp.concatenate([y.reshape(-1), z.reshape(-1)] * 3)[:50] * u[0]

    _check(fn, 50, 10, 1, atol=1e-4, rtol=1e-4)


def test_tanh_approximation_is_float_accurate():
    x = np.linspace(-12, 12, 64 * 64).astype(np.float32).reshape(64, 1, 64)
    k = StepKernel(lambda s, u, f: jnp.tanh(s), 64, 1, 1)
    got = k.rollout(x[:, 0], np.zeros((64, 1, 1), np.float32), np.zeros((64, 1, 1), np.float32))
    assert np.max(np.abs(got[:, 1] - np.tanh(x[:, 0].astype(np.float64)))) < 1e-6


@pytest.mark.parametrize("fn, ref", [(jnp.sin, np.sin), (jnp.cos, np.cos)])
def test_sin_cos_are_float_accurate(fn, ref):
    """The kernel's own (vectorizable) sin and cos, within about one float32 ulp of the
    float64 value over a wide range of angles, in both kernels."""
    x = np.concatenate([np.linspace(-7, 7, 64 * 64), np.linspace(-3e3, 3e3, 64 * 64)])
    x = x.astype(np.float32).reshape(-1, 64)
    z = np.zeros((x.shape[0], 1, 1), np.float32)
    k = StepKernel(lambda s, u, f: fn(s), 64, 1, 1)
    exact = ref(x.astype(np.float64))
    assert np.max(np.abs(k.rollout(x, z, z)[:, 1] - exact)) < 1.2e-7  # batched kernel
    assert np.max(np.abs(k.rollout(x[:2], z[:2], z[:2])[:, 1] - exact[:2])) < 1.2e-7


def test_atan2_is_float_accurate_and_keeps_nan():
    """The batched kernel's own atan2 (a libm call would keep its loop from vectorizing):
    within about one float32 ulp of π of the float64 value in every octant, over magnitudes
    from 1e-9 to 1e9 and on the axes; a NaN input gives NaN."""
    rng = np.random.default_rng(0)
    ang = np.linspace(-np.pi, np.pi, 64 * 256)
    r = np.exp(rng.uniform(-20, 20, ang.size))
    y, x = r * np.sin(ang), r * np.cos(ang)
    x[:8], y[:4] = 0.0, 0.0
    s = np.concatenate([y.reshape(-1, 32), x.reshape(-1, 32)], 1).astype(np.float32)
    z = np.zeros((s.shape[0], 1, 1), np.float32)
    k = StepKernel(lambda s, u, f: jnp.concatenate([jnp.arctan2(s[:32], s[32:])] * 2), 64, 1, 1)
    exact = np.arctan2(s[:, :32].astype(np.float64), s[:, 32:].astype(np.float64))
    assert np.max(np.abs(k.rollout(s, z, z)[:, 1, :32] - exact)) < 3e-7  # batched kernel
    assert np.max(np.abs(k.rollout(s[:2], z[:2], z[:2])[:, 1, :32] - exact[:2])) < 3e-7
    s[0, 3] = np.nan
    assert np.isnan(k.rollout(s[: kernel.LANES], z[: kernel.LANES], z[: kernel.LANES])[0, 1, 3])


def test_unknown_primitive_is_refused():
    with pytest.raises(Unsupported, match="cumsum"):
        StepKernel(lambda s, u, f: jnp.cumsum(s), 4, 1, 1)
    with pytest.raises(Unsupported):
        StepKernel(lambda s, u, f: s[jnp.argmax(s)] * s, 4, 1, 1)


def test_switch_turns_it_off(monkeypatch):
    monkeypatch.setenv("NEUROANIMATOR_KERNEL", "xla")
    assert not kernel.enabled()


@pytest.mark.parametrize("model", na.models.names())
def test_zoo_steps_and_rollouts(model):
    """Every shipped emulator (frame operators, features, quaternion kinematics, dolphin):
    one step equal to the JAX step, and short rollouts equal to ``emu.rollout``."""
    emu = na.load(model)
    sp, teacher = emu.spec, emu.teacher
    k = StepKernel(lambda s, u, f: emu.step(s, u, f), sp.nstate, sp.ncontrol, sp.nforce)
    s0, u, f = inputs(teacher, 4, 3, seed=5)
    u = np.clip(u, sp.control_low, sp.control_high)
    s0, u, f = (np.ascontiguousarray(a, np.float32) for a in (s0, u, f))
    step = jax.jit(lambda s, u, f: emu.step(s, u, f))
    scale = float(np.max(np.abs(s0))) + 1.0
    for b in range(4):
        np.testing.assert_allclose(
            k.step(s0[b], u[b, 0], f[b, 0]),
            np.asarray(step(s0[b], u[b, 0], f[b, 0])),
            atol=2e-5 * scale,
            rtol=1e-5,
        )
    B = kernel.LANES + 5  # rollouts: the batched kernel, a full pass of lanes and a partial one
    s0, u, f = inputs(teacher, B, 3, seed=6)
    u = np.clip(u, sp.control_low, sp.control_high)
    s0, u, f = (np.ascontiguousarray(a, np.float32) for a in (s0, u, f))
    scale = float(np.max(np.abs(s0))) + 1.0
    loop = [s0]
    for t in range(u.shape[1]):
        rows = zip(loop[-1], u[:, t], f[:, t], strict=True)
        nxt = [np.asarray(step(a, b, c)) for a, b, c in rows]
        loop.append(np.stack(nxt))
    loop = np.stack(loop, axis=1)
    # rounding differences grow along a rollout (most in the chaotic ones):
    # the kernel may stray from the step-by-step loop no further than XLA's own batched scan
    xla = np.asarray(jax.jit(jax.vmap(lambda a, b, c: rollout_jax(emu, a, b, c)))(s0, u, f))
    own = np.max(np.abs(xla - loop), axis=(0, 1))
    for got in (k.rollout(s0, u, f, threads=2), k.rollout(s0[:3], u[:3], f[:3])):
        assert np.all(np.abs(got - loop[: len(got)]) <= 10 * own + 1e-4 * scale)


def test_threaded_rollout_leaves_blas_threads_as_they_were():
    """The batched kernel runs BLAS single-threaded inside its own threads (oversubscribing
    the cores otherwise) and gives the user's BLAS thread counts back afterwards."""
    from threadpoolctl import ThreadpoolController

    W = np.random.default_rng(3).normal(size=(40, 9)).astype(np.float32) / 3

    def fn(s, u, f):
        return s + 0.1 * jnp.tanh(W @ jnp.concatenate([s, u, f]))[:6]

    k = StepKernel(fn, 6, 2, 1)
    assert k.lanes() is not None
    before = [(i["filepath"], i["num_threads"]) for i in ThreadpoolController().info()]
    rng = np.random.default_rng(4)
    B = 3 * kernel.LANES
    s, u, f = (rng.normal(size=(B, 4, m)).astype(np.float32) for m in (6, 2, 1))
    two, one = k.rollout(s[:, 0], u, f, threads=2), k.rollout(s[:, 0], u, f, threads=1)
    np.testing.assert_array_equal(two, one)
    after = [(i["filepath"], i["num_threads"]) for i in ThreadpoolController().info()]
    assert [n for p, n in after if p in dict(before)] == [n for _, n in before]
    # with WIDE_LANES samples or more for each thread the wider pass runs (here, on 2
    # threads, a full one and a partial one per thread), with the narrow pass's results (3
    # threads: fewer than WIDE_LANES samples each, so the narrow pass)
    B = 2 * kernel.WIDE_LANES + 2 * 37
    s, u, f = (rng.normal(size=(B, 4, m)).astype(np.float32) for m in (6, 2, 1))
    wide, narrow = k.rollout(s[:, 0], u, f, threads=2), k.rollout(s[:, 0], u, f, threads=3)
    assert k.lanes(kernel.WIDE_LANES) is not None
    np.testing.assert_allclose(wide, narrow, rtol=1e-6, atol=1e-6)


def test_the_first_threaded_rollout_of_a_process_holds_the_blas_it_calls():
    """numba's np.dot is scipy's BLAS, loaded only when a kernel first runs: the kernel's
    threads must hold that library to one thread even in a fresh process (a controller made
    before it loaded knew nothing to hold, and the first kernel ran 1.8x slower)."""
    code = """if True:
        import jax.numpy as jnp, numpy as np
        from threadpoolctl import ThreadpoolController
        from neuroanimator.emulator.kernel import LANES, StepKernel
        W = np.linspace(-1, 1, 40 * 9, dtype=np.float32).reshape(40, 9)
        k = StepKernel(lambda s, u, f: s + jnp.tanh(W @ jnp.concatenate([s, u, f]))[:6], 6, 2, 1)
        z = [np.zeros((3 * LANES, *m), np.float32) for m in ((6,), (2, 2), (2, 1))]
        k.rollout(*z, threads=2)
        seen = {i["filepath"] for i in ThreadpoolController().select(user_api="blas").info()}
        held = {i["filepath"] for i in k._blas.select(user_api="blas").info()}
        print(sorted(seen - held))
    """
    res = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=300, check=True
    )
    assert res.stdout.strip() == "[]", res.stdout + res.stderr


def test_step_takes_any_array_like_and_compiles_once():
    """``step``'s compiled function has one signature (1-D contiguous writable float32): other
    inputs (float64, strided, read-only, lists) are converted, not compiled for, and give the
    same result; wrong shapes and non-finite inputs are reported, not run."""
    W = np.random.default_rng(5).normal(size=(6, 9)).astype(np.float32) / 3

    def fn(s, u, f):
        return s + jnp.tanh(W @ jnp.concatenate([s, u, f]))

    k = StepKernel(fn, 6, 2, 1)
    rng = np.random.default_rng(6)
    s, u, f = (rng.normal(size=m).astype(np.float32) for m in (6, 2, 1))
    want = k.step(s, u, f)
    ro = s.copy()
    ro.flags.writeable = False
    strided = np.repeat(s, 2)[::2]
    for args in ((s.astype(np.float64), u, f), (strided, u, f), (ro, u, f), (list(s), u, [f[0]])):
        np.testing.assert_array_equal(k.step(*args), want)
    assert len(k._mod.step.signatures) == 1
    for bad in ((s[:5], u, f), (s, u, np.zeros(2, np.float32)), (s[None], u, f)):
        with pytest.raises(kernel.BadShape):
            k.step(*bad)
    assert k.step(np.full(6, np.nan, np.float32), u, f) is None


def test_buffered_call_is_the_step():
    """``buffered``'s call reads its own buffers: the same output as ``step`` for inputs
    written into them, an input kept between calls (written once) used again, a fresh output
    array each call, and None for a non-finite input; no new compiled signature."""
    W = np.random.default_rng(7).normal(size=(6, 9)).astype(np.float32) / 3
    k = StepKernel(lambda s, u, f: s + jnp.tanh(W @ jnp.concatenate([s, u, f])), 6, 2, 1)
    rng = np.random.default_rng(8)
    buf = k.buffered()
    buf.u[:] = u = rng.normal(size=2)
    outs = []
    for _ in range(3):
        s, f = rng.normal(size=6), rng.normal(size=1)
        buf.s[:], buf.f[:] = s, f
        outs.append(buf.run())
        np.testing.assert_array_equal(outs[-1], k.step(s, u, f))
    assert outs[0] is not outs[1] and outs[0].dtype == np.float64
    buf.s[0] = np.nan
    assert buf.run() is None
    assert len(k._mod.step.signatures) == 1


def test_constant_matrices_multiply_by_columns_from_aligned_storage():
    """In the one-sample kernel a layer's matrix is stored by columns padded to whole
    64-byte vectors, at an aligned offset of a constant buffer that starts on a cache line
    (the batched kernel's constants too); rows not a multiple of the vector and a column
    count not a multiple of the unroll give JAX's results."""
    rng = np.random.default_rng(7)
    W1 = rng.normal(size=(37, 19)).astype(np.float32) / 4  # 37 rows: padded to 48
    W2 = rng.normal(size=(33, 37)).astype(np.float32) / 8
    A = rng.normal(size=(2, 40, 19)).astype(np.float32) / 4  # a batch of two: 40 rows each

    def fn(s, u, f):
        x = jnp.concatenate([s, u, f])  # (19,)
        y = jnp.einsum("bik,bk->bi", A, jnp.stack([x, jnp.sin(x)]))
        return s + 0.1 * (W2 @ jnp.tanh(W1 @ x))[:15] + 0.01 * y[:, :15].sum(0)

    k = _check(fn, 15, 3, 1, atol=2e-5, rtol=2e-5)
    loops = re.findall(r"^\s*for r_ in range\((\d+)\):", k.source, re.M)
    assert sorted(set(map(int, loops))) == [48], loops
    offsets = [int(m) for m in re.findall(r"mb_ = (\d+) \+", k.source)]
    assert offsets and all(o % kernel.ALIGN == 0 for o in offsets), offsets
    assert k.c.ctypes.data % 64 == 0
    _, c, _ = k.lanes()
    assert c.ctypes.data % 64 == 0


def test_kernels_unused_for_a_month_are_pruned_when_one_is_written(tmp_path, monkeypatch):
    """Writing a new kernel removes the cached kernels last used over cache.MAX_AGE_DAYS ago
    (source and numba's files), keeps one whose marker says it was used since, and marks
    its own use."""
    monkeypatch.setenv("NEUROANIMATOR_CACHE", str(tmp_path))
    d = tmp_path / "kernels"
    (d / "__pycache__").mkdir(parents=True)
    then = time.time() - (cache.MAX_AGE_DAYS + 10) * cache.DAY_S

    def cached(name):
        src = d / f"na_kernel_{name}.py"
        src.write_text("# an old kernel\n")
        os.utime(src, (then, then))
        nbi = d / "__pycache__" / f"na_kernel_{name}._step-63.py311.nbi"
        nbi.write_text("")
        return src, nbi

    stale, used = cached("0" * 16), cached("1" * 16)
    used[0].with_suffix(".used").touch()
    k = StepKernel(lambda s, u, f: s * 1.2345678 + u[0] - f[0], 3, 1, 1)
    np.testing.assert_allclose(
        k.step(np.ones(3, np.float32), np.ones(1, np.float32), np.zeros(1, np.float32)),
        np.full(3, 2.2345678),
        rtol=1e-6,
    )
    assert not stale[0].exists() and not stale[1].exists()
    assert used[0].exists() and used[1].exists()
    mine = d / f"{k._mod.__name__}.py"
    assert mine.exists() and mine.with_suffix(".used").exists()
