"""A compiled host kernel derived from the emulator's own step: the host fast path.

XLA:CPU runs every op of a small loop body as its own kernel, so at batch 1 a super step costs
several microseconds of dispatch for well under one of arithmetic. This module takes the step
function itself (``Emulator.step``, traced by ``jax.make_jaxpr``) and translates its jaxpr into
numba source: no second hand-written copy of the chain, so whatever the step does — frame
operators, features, normalizers, the network, the Δ operator — the kernel does too, and a
primitive it does not know is refused (``Unsupported``) rather than guessed.

The translation:
- values known at trace time (weights, index arrays, anything computed from constants only)
  are evaluated once with JAX (constant folding);
- ops that only move elements (slice, reshape, concatenate, gather and scatter with constant
  indices, broadcasts, ...) cost nothing: they are evaluated on index arrays and the result
  just renames elements;
- elementwise ops on small arrays become scalar statements; on large ones (hidden layers) a
  loop over a workspace buffer, one loop for a chain of them whose values are read once (a
  layer's bias and activation: one pass over the layer, not two); tanh, and in the batched
  kernel sin, cos and atan2, are evaluated by arithmetic of this module (float32-accurate),
  not libm calls, so that loops over them vectorize;
- ``dot_general`` becomes scalar sums when small, else a loop nest.

Two kernels come from one translation. The one-sample kernel (``step``, small batches) is
straight-line code with loops over a layer's columns (``_Gen._dot_columns``), its constants
aligned to cache lines. The batched kernel (``LANES`` samples per pass)
keeps a workspace row per value and a column per sample: scalar statements run in loops over
the samples that vectorize across them, and the layers are matrix products (``np.dot``, i.e.
BLAS) of the weights with a (k, LANES) block, so each weight is read once per pass instead of
once per sample — on this project's 2-core machine that took the pendulum's batch-1024 step
from 19 % to 40–45 % of the machine's matmul peak. A layer of few rows (an output layer:
``LANE_LOOP_ROWS``), for which BLAS is slow, is a loop nest over the lanes instead. Products
of one traced vector with several constant matrices (a layer and the skip from the same
input) are one product of the matrices stacked. Large batches run a wider pass
(``WIDE_LANES``), translated from the same jaxpr.

numba compiles the generated source with LLVM for the host CPU, so the ISA (AVX-512, AVX2) is
picked at run time; the source is written to a cache directory and numba's cache keeps the
machine code between processes (the first compile of an emulator takes seconds: about 5 s for
the one-sample kernel, 6–15 s for the batched one, measured on the zoo). Set
``NEUROANIMATOR_KERNEL=xla`` to turn the kernel off (the callers fall back to XLA), which CI
does for the fallback path.
"""

from __future__ import annotations

import hashlib
import importlib.util
import os
import re
import sys
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
from threadpoolctl import ThreadpoolController

from ..atomic import write_text_atomic
from ..cache import DAY_S, MAX_AGE_DAYS, cache_dir

#: arrays up to this many elements are scalarized; larger ones live in workspace buffers
SMALL = 48
#: dot products up to this many multiply-adds become scalar sums
SMALL_DOT = 64
#: in the batched kernel a scalar statement runs in a loop over the lanes that vectorizes, and
#: a small BLAS call does not pay: dots of two traced values up to SMALL_DOT_LANES
#: multiply-adds and with a constant up to LANE_DOT_C, with at most LANE_DOT_K terms per sum,
#: are scalarized (more statements cost compile time: numba's grows faster than linearly)
SMALL_DOT_LANES, LANE_DOT_C, LANE_DOT_K = 64, 256, 32
#: in the one-sample kernel a constant matrix of at least AXPY_ROWS rows and AXPY_UNROLL
#: columns multiplies by columns, AXPY_UNROLL at a time (``_Gen._dot_columns``; 4 or 16 at a
#: time measured slower for the pendulum or the truck, and the truck's 19-row output layer
#: no faster by columns)
AXPY_ROWS, AXPY_UNROLL = 32, 8
#: elements (float32: 64 bytes, one cache line and one AVX-512 vector) at whose multiples the
#: matrices read by columns, their outputs, the constant buffer and the workspace start:
#: measured on the Xeon, the one-sample kernel's step took 20-25 % longer for the pendulum
#: and the lander when the constants happened to start 4 or 16 bytes off a 32-byte boundary
ALIGN = 16
#: samples per pass of the batched kernel, the batch from which it runs, and the wider pass
#: it makes where every thread has that many samples or more (BLAS then multiplies each
#: layer's weights into a (k, 128) block instead of (k, 32): measured by ``bench`` on 2 cores
#: at batch 1024, 8-16 % less time per sample-step for the pendulum, 3-27 % for the truck,
#: within the noise for the lander and the dolphin; a narrow batch keeps the narrow pass,
#: since a pass computes all its lanes)
LANES = 32
LANE_MIN = 8
WIDE_LANES = 128
#: in the batched kernel a constant matrix of at most LANE_LOOP_ROWS rows (an output layer)
#: multiplies the lanes in a loop nest of this module (``_Gen._lane_loop_dot``), not BLAS:
#: measured on the AMD EPYC, one thread, 128 lanes, k = 128, OpenBLAS's sgemm reached 10-13
#: GFLOP/s for 6 rows, 20-28 for 12-19, 33-36 for 24-32; the loop nest 32-37, 32-44, 39, 30-38
#: (``/tmp`` probes). The pendulum's, lander's and truck's batch-1024 step on 2 threads: 7-9 %
#: less time (``benchmarks/kernel_ab.py``, old and new alternated). Every product as such a
#: loop nest was tried and measured slower for the dolphin (1.42x; benchmarks/RESULTS.md)
LANE_LOOP_ROWS = 20
#: columns of the matrix each pass of that loop nest adds in (one lane vector loaded and
#: stored per LANE_LOOP_K multiply-adds of each lane)
LANE_LOOP_K = 8
_REF = re.compile(r"^([wc])\[(\d+)\]$")
_F32 = np.dtype(np.float32)
#: what the one-sample kernel's ``step`` returns: done, an input not finite, a wrong shape
STEP_OK, STEP_NONFINITE, STEP_SHAPE = 0, 1, 2


class Buffered(NamedTuple):
    """A one-sample call of a ``StepKernel`` on float32 input buffers of its own
    (``StepKernel.buffered``): write the inputs into ``s``, ``u`` and ``f`` (an input that
    stays the same from call to call, a policy's goal over a play, once) and call ``run()``:
    the output (nout,) float64, or None where an input is not finite (``u`` clipped to the
    kernel's ``control_bounds`` as by ``step``). The buffers are the call's: one per thread."""

    s: np.ndarray
    u: np.ndarray
    f: np.ndarray
    run: Callable[[], np.ndarray | None]


class Unsupported(Exception):
    """The step uses something the kernel translator does not handle (it then falls back)."""


class BadShape(ValueError):
    """``StepKernel.step`` got arrays of the wrong shapes (``args``: the three shapes)."""


def enabled() -> bool:
    """Whether the compiled kernel may be used: numba importable and not turned off by
    ``NEUROANIMATOR_KERNEL=xla``."""
    if os.environ.get("NEUROANIMATOR_KERNEL", "auto").lower() in ("xla", "off", "0", "none"):
        return False
    return importlib.util.find_spec("numba") is not None


def _lit(v) -> str:
    if isinstance(v, (bool, np.bool_)):
        return "True" if v else "False"
    if np.issubdtype(type(v), np.integer):
        return str(int(v))
    x = float(np.float32(v))
    if np.isnan(x):
        return "NAN"
    if np.isinf(x):
        return "INF" if x > 0 else "(-INF)"
    return f"np.float32({x!r})"


class _Sym:
    """A traced value: an object array of element expressions, with its dtype. ``lazy``: a
    large elementwise value not computed where it is defined but inlined, as this expression
    of the loop index ``k_`` (flat order), into the loop of its one consumer, itself an
    elementwise op of the same shape (``_Gen.run`` decides; ``elems`` then name a buffer
    nothing writes)."""

    def __init__(self, elems: np.ndarray, dtype, lazy: str | None = None):
        self.elems = elems
        self.dtype = np.dtype(dtype)
        self.lazy = lazy

    @property
    def shape(self):
        return self.elems.shape


_UNARY = {
    "neg": "(-{0})",
    "sin": "np.sin({0})",
    "cos": "np.cos({0})",
    "tan": "np.tan({0})",
    "tanh": "_tanh({0})",
    "exp": "np.exp({0})",
    "exp2": "np.exp2({0})",
    "log": "np.log({0})",
    "log1p": "np.log1p({0})",
    "expm1": "np.expm1({0})",
    "sqrt": "np.sqrt({0})",
    "rsqrt": "(ONE / np.sqrt({0}))",
    "cbrt": "np.cbrt({0})",
    "abs": "np.abs({0})",
    "sign": "np.sign({0})",
    "floor": "np.floor({0})",
    "ceil": "np.ceil({0})",
    "logistic": "(HALF + HALF * _tanh(HALF * {0}))",
    "asin": "np.arcsin({0})",
    "acos": "np.arccos({0})",
    "atan": "np.arctan({0})",
    "sinh": "np.sinh({0})",
    "cosh": "np.cosh({0})",
    "asinh": "np.arcsinh({0})",
    "acosh": "np.arccosh({0})",
    "atanh": "np.arctanh({0})",
    "square": "({0} * {0})",
    "not": "(not {0})",
    "is_finite": "np.isfinite({0})",
    "reduce_precision": "{0}",
}
#: primitives that return their operands as they are: the translation passes their symbols on
#: (an optimization barrier, which only steers XLA, would otherwise be a copy of its operand)
_IDENTITY = frozenset({"copy", "copy_p", "stop_gradient", "optimization_barrier"})
#: in the batched kernel, where loops over the lanes must vectorize, this module's own sin,
#: cos and atan2 (libm's are scalar calls, and one call in a loop keeps the whole loop from
#: vectorizing; in the one-sample kernel libm's sin and cos are faster, measured)
_UNARY_LANES = {"sin": "_sin({0})", "cos": "_cos({0})"}
_BINARY_LANES = {"atan2": "_atan2({0}, {1})"}
_BINARY = {
    "add": "({0} + {1})",
    "sub": "({0} - {1})",
    "mul": "({0} * {1})",
    "div": "({0} / {1})",
    "max": "np.maximum({0}, {1})",
    "min": "np.minimum({0}, {1})",
    "pow": "({0} ** {1})",
    "atan2": "np.arctan2({0}, {1})",
    "rem": "np.fmod({0}, {1})",
    "lt": "({0} < {1})",
    "le": "({0} <= {1})",
    "gt": "({0} > {1})",
    "ge": "({0} >= {1})",
    "eq": "({0} == {1})",
    "ne": "({0} != {1})",
    "and": "({0} and {1})",
    "or": "({0} or {1})",
}
#: ops that only move elements; the operand positions holding data (the rest must be constant)
_STRUCTURAL: dict[str, Callable[[int], tuple[int, ...]]] = {
    "slice": lambda n: (0,),
    "squeeze": lambda n: (0,),
    "reshape": lambda n: (0,),
    "broadcast_in_dim": lambda n: (0,),
    "transpose": lambda n: (0,),
    "rev": lambda n: (0,),
    "expand_dims": lambda n: (0,),
    "concatenate": lambda n: tuple(range(n)),
    "stack": lambda n: tuple(range(n)),
    "split": lambda n: (0,),
    "pad": lambda n: (0, 1),
    "gather": lambda n: (0,),
    "dynamic_slice": lambda n: (0,),
    "scatter": lambda n: (0, 2),
    "dynamic_update_slice": lambda n: (0, 1),
}
_CALLS = {"jit": "jaxpr", "pjit": "jaxpr", "closed_call": "call_jaxpr", "remat": "jaxpr"}
_CUSTOM = {"custom_jvp_call": "call_jaxpr", "custom_vjp_call": "call_jaxpr"}


class _Block(list):
    """Lines of a lane-mode loop nest emitted as they are (no lane loop wrapped around)."""


def _value_key(a) -> tuple:
    """A constant's dtype, shape and a digest of its bytes: equal for equal values (a trace
    makes a new constant for each use of the same array)."""
    a = np.ascontiguousarray(a)
    return a.dtype.str, a.shape, hashlib.blake2b(a.tobytes()).digest()


def _cse_key(eqn, ins: list) -> tuple:
    """The key under which ``_Gen.run`` finds an equation already translated on the same
    inputs: its primitive, its parameters (as text) and each input's identity (a traced
    value) or value (a constant)."""
    parts = tuple(("sym", id(a)) if isinstance(a, _Sym) else _value_key(a) for a in ins)
    return (eqn.primitive.name, repr(sorted(eqn.params.items())), parts)


class _Gen:
    """Generates the body of one step from a jaxpr: for one sample, or with ``lanes`` > 0
    for that many samples at once (see ``_lane_body``)."""

    def __init__(self, lanes: int = 0):
        self.lanes = int(lanes)
        self.lines: list = []
        self.nvar = 0
        self.consts: list[np.ndarray] = []
        self.nconst = 0
        self.iconsts: list[np.ndarray] = []
        self.niconst = 0
        self.nwork = 0
        self._const_memo: dict[tuple, int] = {}
        #: elements already copied into a workspace buffer -> its offset: every workspace
        #: value is written once per step, so a buffer holds its elements for the whole step
        #: and a second copy of them (the network's input read by two layers) is the first
        self._copies: dict[tuple, int] = {}
        self._defer = False  # the equation being translated feeds one elementwise consumer
        #: (primitive, parameters, inputs) -> (inputs, outputs) of every equation translated:
        #: an equation met again on the same traced values is not translated twice (the
        #: dolphin's body frame, computed by both ``to_local`` and ``to_global`` of a step)
        self._cse: dict[tuple, tuple[list, list]] = {}

    # ---- storage ----------------------------------------------------------------------------
    def var(self, expr: str) -> str:
        v = f"v{self.nvar}"
        self.nvar += 1
        self.lines.append(f"{v} = {expr}")
        return v

    def const(self, arr: np.ndarray, align: bool = False) -> int:
        """The offset of ``arr`` in the constant buffer; ``align``: at a multiple of ``ALIGN``
        elements (the buffer itself starts on a cache line), for a matrix read in vectors."""
        arr = np.ascontiguousarray(arr, dtype=np.float32).ravel()
        key = (arr.shape, arr.tobytes())
        at = self._const_memo.get(key)
        if at is None or (align and at % ALIGN):
            if align and self.nconst % ALIGN:
                pad = ALIGN - self.nconst % ALIGN
                self.consts.append(np.zeros(pad, np.float32))
                self.nconst += pad
            at = self._const_memo[key] = self.nconst
            self.consts.append(arr)
            self.nconst += arr.size
        return at

    def iconst(self, arr: np.ndarray) -> int:
        arr = np.ascontiguousarray(arr, dtype=np.int64).ravel()
        off = self.niconst
        self.iconsts.append(arr)
        self.niconst += arr.size
        return off

    def work(self, n: int, align: bool = False) -> int:
        """A new workspace buffer of ``n`` elements; ``align``: at a multiple of ``ALIGN``."""
        if align:
            self.nwork += -self.nwork % ALIGN
        off = self.nwork
        self.nwork += int(n)
        return off

    # ---- values -----------------------------------------------------------------------------
    def sym(self, v) -> _Sym:
        """A value as element expressions (constants as literals or constant-buffer refs)."""
        if isinstance(v, _Sym):
            return v
        a = np.asarray(v)
        if a.size <= SMALL or a.dtype == np.bool_:
            el = np.array([_lit(x) for x in a.ravel()], dtype=object).reshape(a.shape)
        else:
            off = self.const(a)
            el = np.array([f"c[{off + i}]" for i in range(a.size)], dtype=object)
            el = el.reshape(a.shape)
        return _Sym(el, a.dtype)

    @staticmethod
    def _source(elems) -> tuple[str, np.ndarray] | None:
        """(buffer name, flat offsets) where every element is a ref into one buffer (w or c),
        else None."""
        refs = [_REF.match(e) for e in elems]
        if not refs or not all(refs) or len({m.group(1) for m in refs}) != 1:
            return None
        return refs[0].group(1), np.array([int(m.group(2)) for m in refs])

    @staticmethod
    def _contiguous(offs: np.ndarray) -> bool:
        return bool(np.array_equal(offs, offs[0] + np.arange(offs.size)))

    def address(self, elems: np.ndarray) -> str:
        """An expression of the loop index ``k_`` for the flat elements ``elems``."""
        flat = list(elems.ravel())
        if all(e == flat[0] for e in flat):
            return flat[0]
        src = self._source(flat)
        if src is None:
            return f"w[{self.materialize(elems)} + k_]"
        buf, offs = src
        if self._contiguous(offs):
            return f"{buf}[{offs[0]} + k_]"
        return f"{buf}[ci[{self.iconst(offs)} + k_]]"

    def materialize(self, elems: np.ndarray) -> int:
        """Copy elements into a fresh contiguous workspace buffer (reusing one if they are)."""
        flat = list(elems.ravel())
        src = self._source(flat)
        if src is not None and src[0] == "w" and self._contiguous(src[1]):
            return int(src[1][0])
        if (off := self._copies.get(tuple(flat))) is not None:
            return off
        off = self._copies[tuple(flat)] = self.work(len(flat))
        if len(flat) > SMALL and src is not None:
            self.lines.append(f"for k_ in range({len(flat)}):")
            self.lines.append(f"    w[{off} + k_] = {self.address(elems)}")
        else:
            for i, e in enumerate(flat):
                self.lines.append(f"w[{off + i}] = {e}")
        return off

    def buffer(self, v, order: np.ndarray) -> tuple[str, int]:
        """(buffer name, offset) holding the flat elements of ``v`` in the order of the flat
        indices ``order``: a new constant buffer for constants, else workspace."""
        if not isinstance(v, _Sym):
            return "c", self.const(np.asarray(v, np.float32).ravel()[order.ravel()])
        el = v.elems.ravel()[order.ravel()]
        src = self._source(el)
        if src is not None and self._contiguous(src[1]):
            return src[0], int(src[1][0])
        return "w", self.materialize(el)

    # ---- ops --------------------------------------------------------------------------------
    def elementwise(self, fmt: str, ins: list, out_aval) -> _Sym:
        shape = tuple(out_aval.shape)
        syms = [self.sym(v) for v in ins]
        els = [np.broadcast_to(s.elems, shape) for s in syms]
        preds = [s.dtype == np.bool_ for s in syms]
        n = int(np.prod(shape, dtype=np.int64))

        def fix(e, is_pred):
            return f"({e} != 0)" if is_pred and _REF.match(e) else e

        if n <= SMALL:
            out = np.empty(n, dtype=object)
            flat = [e.ravel() for e in els]
            for i in range(n):
                args = [fix(f[i], p) for f, p in zip(flat, preds, strict=True)]
                out[i] = self.var(fmt.format(*args))
            return _Sym(out.reshape(shape), out_aval.dtype)
        args = [
            s.lazy if s.lazy is not None and s.shape == shape else fix(self.address(e), p)
            for s, e, p in zip(syms, els, preds, strict=True)
        ]
        if any(s.lazy is not None and s.shape != shape for s in syms):
            raise AssertionError("a deferred elementwise value read at another shape")
        off = self.work(n)
        el = np.array([f"w[{off + i}]" for i in range(n)], dtype=object).reshape(shape)
        if self._defer:  # computed inside its consumer's loop instead (see ``run``)
            return _Sym(el, out_aval.dtype, lazy=fmt.format(*args))
        self.lines.append(f"for k_ in range({n}):")
        self.lines.append(f"    w[{off} + k_] = {fmt.format(*args)}")
        return _Sym(el, out_aval.dtype)

    def structural(self, eqn, ins: list) -> list[_Sym]:
        data = _STRUCTURAL[eqn.primitive.name](len(ins))
        srcs, args, base = [], [], 0
        for i, v in enumerate(ins):
            if i in data:
                el = self.sym(v).elems
                srcs.append(el.ravel())
                args.append(
                    jnp.asarray(base + np.arange(el.size, dtype=np.int32).reshape(el.shape))
                )
                base += el.size
            elif isinstance(v, _Sym):
                raise Unsupported(f"{eqn.primitive.name} with indices computed from the state")
            else:
                args.append(v)
        outs = eqn.primitive.bind(*args, **eqn.params)
        outs = outs if eqn.primitive.multiple_results else [outs]
        allsrc = np.concatenate(srcs) if srcs else np.array([], dtype=object)
        res = []
        for o, ov in zip(outs, eqn.outvars, strict=True):
            idx = np.asarray(o)
            if idx.size and (idx.min() < 0 or idx.max() >= base):
                raise Unsupported(f"{eqn.primitive.name} reads outside its operand")
            res.append(_Sym(allsrc[idx.reshape(-1)].reshape(idx.shape), ov.aval.dtype))
        return res

    def select(self, eqn, ins: list) -> _Sym:
        pred, cases = ins[0], ins[1:]
        if not isinstance(pred, _Sym):
            shape = tuple(eqn.outvars[0].aval.shape)
            choice = np.broadcast_to(np.asarray(pred).astype(np.int64), shape)
            els = [np.broadcast_to(self.sym(c).elems, shape) for c in cases]
            out = np.empty(shape, dtype=object)
            for k, e in enumerate(els):
                out[choice == k] = e[choice == k]
            return _Sym(out, eqn.outvars[0].aval.dtype)
        if len(cases) != 2:
            raise Unsupported("select_n with more than two cases on a traced predicate")
        return self.elementwise("({2} if {0} else {1})", [pred, *cases], eqn.outvars[0].aval)

    def dot(self, eqn, lhs, rhs) -> _Sym:
        aval = eqn.outvars[0].aval
        return self.dot_general(
            eqn.params["dimension_numbers"], lhs, rhs, tuple(aval.shape), aval.dtype
        )

    def dot_general(self, dimension_numbers, lhs, rhs, out_shape: tuple, dtype) -> _Sym:
        """``lax.dot_general(lhs, rhs, dimension_numbers)`` of output ``out_shape``."""
        (lc, rc), (lb, rb) = dimension_numbers
        lshape, rshape = (
            np.shape(lhs) if not isinstance(lhs, _Sym) else lhs.shape,
            (np.shape(rhs) if not isinstance(rhs, _Sym) else rhs.shape),
        )
        lfree = [d for d in range(len(lshape)) if d not in (*lc, *lb)]
        rfree = [d for d in range(len(rshape)) if d not in (*rc, *rb)]
        NB = int(np.prod([lshape[d] for d in lb], dtype=np.int64))
        NI = int(np.prod([lshape[d] for d in lfree], dtype=np.int64))
        NJ = int(np.prod([rshape[d] for d in rfree], dtype=np.int64))
        NK = int(np.prod([lshape[d] for d in lc], dtype=np.int64))
        li = np.arange(int(np.prod(lshape))).reshape(lshape).transpose((*lb, *lfree, *lc))
        ri = np.arange(int(np.prod(rshape))).reshape(rshape).transpose((*rb, *rfree, *rc))
        li, ri = li.reshape(NB, NI, NK), ri.reshape(NB, NJ, NK)
        macs, traced = NB * NI * NJ * NK, isinstance(lhs, _Sym) and isinstance(rhs, _Sym)
        if macs <= SMALL_DOT or (
            self.lanes and NK <= LANE_DOT_K and macs <= (SMALL_DOT_LANES if traced else LANE_DOT_C)
        ):
            L = np.asarray(lhs, np.float32).ravel() if not isinstance(lhs, _Sym) else None
            R = np.asarray(rhs, np.float32).ravel() if not isinstance(rhs, _Sym) else None
            le = self.sym(lhs).elems.ravel()
            re_ = self.sym(rhs).elems.ravel()
            out = np.empty((NB, NI, NJ), dtype=object)
            for b in range(NB):
                for i in range(NI):
                    for j in range(NJ):
                        terms = []
                        for k in range(NK):
                            a, c = li[b, i, k], ri[b, j, k]
                            if (L is not None and L[a] == 0) or (R is not None and R[c] == 0):
                                continue
                            terms.append(f"{le[a]} * {re_[c]}")
                        out[b, i, j] = self.var(" + ".join(terms)) if terms else _lit(0.0)
            return _Sym(out.reshape(out_shape), dtype)
        if self.lanes:
            return self._dot_lanes(lhs, rhs, li, ri, (NB, NI, NJ, NK), out_shape, dtype)
        # loop nest: the wider free dimension gives the rows, each a dot product over k laid
        # out contiguously; 8 rows at a time share the loads of the other operand
        rows_are_rhs = NJ >= NI
        if rows_are_rhs:
            vec, vidx, mat, midx, NO, NR = lhs, li, rhs, ri, NI, NJ
        else:
            vec, vidx, mat, midx, NO, NR = rhs, ri, lhs, li, NJ, NI
        vb, vo = self.buffer(vec, vidx)  # (b, o, k)
        if not isinstance(mat, _Sym) and NR >= AXPY_ROWS and NK >= AXPY_UNROLL:
            buf = self._dot_columns(mat, midx, (NB, NO, NR, NK), vb, vo)
            out = buf if rows_are_rhs else buf.transpose(0, 2, 1)
            return _Sym(np.ascontiguousarray(out).reshape(out_shape), dtype)
        off = self.work(NB * NO * NR)
        L = self.lines
        mb, mo = self.buffer(mat, midx)  # (b, row, k)
        R8 = NR - NR % 8
        self._vector_loops(NB, NO, NK, vo, off, NR)
        if R8:
            L.append(f"        for r_ in range(0, {R8}, 8):")
            L.append(f"            mb_ = {mo} + (b_ * {NR} + r_) * {NK}")
            for q in range(8):
                L.append(f"            a{q}_ = ZERO")
            L.append(f"            for k_ in range({NK}):")
            L.append(f"                x_ = {vb}[vb_ + k_]")
            for q in range(8):
                L.append(f"                a{q}_ += x_ * {mb}[mb_ + {q * NK} + k_]")
            for q in range(8):
                L.append(f"            w[ob_ + r_ + {q}] = a{q}_")
        if R8 < NR:  # the last rows (under 8) as one block too, sharing the loads likewise
            rest = NR - R8
            L.append(f"        mb_ = {mo} + (b_ * {NR} + {R8}) * {NK}")
            for q in range(rest):
                L.append(f"        a{q}_ = ZERO")
            L.append(f"        for k_ in range({NK}):")
            L.append(f"            x_ = {vb}[vb_ + k_]")
            for q in range(rest):
                L.append(f"            a{q}_ += x_ * {mb}[mb_ + {q * NK} + k_]")
            for q in range(rest):
                L.append(f"        w[ob_ + {R8 + q}] = a{q}_")
        buf = np.array([f"w[{off + i}]" for i in range(NB * NO * NR)], dtype=object)
        buf = buf.reshape(NB, NO, NR)
        out = buf if rows_are_rhs else buf.transpose(0, 2, 1)
        return _Sym(np.ascontiguousarray(out).reshape(out_shape), dtype)

    def _vector_loops(self, NB: int, NO: int, NK: int, vo: int, off: int, width: int) -> None:
        """The loops of a one-sample product over its batch entries ``b_`` and traced vectors
        ``o_``: ``vb_``, the vector's offset (``NK`` elements from ``vo``), and ``ob_``, its
        output's (``width`` elements from ``off``)."""
        L = self.lines
        L.append(f"for b_ in range({NB}):")
        L.append(f"    for o_ in range({NO}):")
        L.append(f"        vb_ = {vo} + (b_ * {NO} + o_) * {NK}")
        L.append(f"        ob_ = {off} + (b_ * {NO} + o_) * {width}")

    def _dot_columns(self, mat, midx, dims, vb: str, vo: int) -> np.ndarray:
        """A constant matrix (b, row, k) times traced vectors (b, o, k), one sample: the
        matrix is stored by columns, each padded with zeros to whole aligned vectors, and
        the output is the sum over k of the columns scaled by the vector's elements,
        ``AXPY_UNROLL`` columns at a time. The loop over the rows vectorizes with no
        remainder and reads the weights in one aligned stream, with no sum across a
        vector's elements per row (which the dot products of 8 rows at once needed, plus a
        scalar tail where k is not a multiple of 16). Returns the output's elements
        (b, o, row). Measured on the AVX-512 Xeon, the one-sample step with the constants
        aligned in both: 10-13 % less time for the pendulum, the truck and the lander and
        24 % for the dolphin (3.55 -> 2.69 µs, its 228 kB of weights read from L2)."""
        NB, NO, NR, NK = dims
        U = AXPY_UNROLL
        NP = NR + -NR % ALIGN  # columns padded with zeros to whole aligned vectors
        cols = np.zeros((NB, NK, NP), np.float32)
        cols[:, :, :NR] = np.asarray(mat, np.float32).ravel()[midx.transpose(0, 2, 1)]
        mo = self.const(cols, align=True)
        off = self.work(NB * NO * NP, align=True)
        KU = NK - NK % U
        L = self.lines
        self._vector_loops(NB, NO, NK, vo, off, NP)
        L.append(f"        for r_ in range({NP}):")
        L.append("            w[ob_ + r_] = ZERO")
        L.append(f"        for k_ in range(0, {KU}, {U}):")
        L.append("            " + "; ".join(f"x{q}_ = {vb}[vb_ + k_ + {q}]" for q in range(U)))
        L.append(f"            mb_ = {mo} + (b_ * {NK} + k_) * {NP}")
        L.append(f"            for r_ in range({NP}):")
        terms = " + ".join(f"x{q}_ * c[mb_ + {q * NP} + r_]" for q in range(U))
        L.append(f"                w[ob_ + r_] += {terms}")
        if KU < NK:
            L.append(f"        for k_ in range({KU}, {NK}):")
            L.append(f"            x_ = {vb}[vb_ + k_]")
            L.append(f"            mb_ = {mo} + (b_ * {NK} + k_) * {NP}")
            L.append(f"            for r_ in range({NP}):")
            L.append("                w[ob_ + r_] += x_ * c[mb_ + r_]")
        buf = np.array([f"w[{off + i}]" for i in range(NB * NO * NP)], dtype=object)
        return buf.reshape(NB, NO, NP)[:, :, :NR]

    def _dot_lanes(self, lhs, rhs, li, ri, dims, out_shape, dtype) -> _Sym:
        """The dot over all lanes at once. With one operand constant (a layer's weights) it is
        a matrix product per batch entry and free row, ``np.dot`` of the (rows, k) constant
        and the (k, lanes) workspace rows (BLAS, each weight used once per lane); with both
        traced, a loop nest whose inner loop runs over the lanes."""
        NB, NI, NJ, NK = dims
        lsym, rsym = isinstance(lhs, _Sym), isinstance(rhs, _Sym)
        if lsym != rsym:  # traced operand t (NB, NT, NK), constant m (NB, NM, NK)
            t, tidx, m, midx, NT, NM = (
                (lhs, li, rhs, ri, NI, NJ) if lsym else (rhs, ri, lhs, li, NJ, NI)
            )
            tb, to = self.buffer(t, tidx)
            if tb != "w":  # a traced value naming only constants: copy it into the lanes
                to = self.materialize(t.elems.ravel()[tidx.ravel()])
            mo = self.const(np.asarray(m, np.float32).ravel()[midx.ravel()], align=True)
            off = self.work(NB * NT * NM)
            blk = _Block()
            for b in range(NB):
                mat = f"c[{mo + b * NM * NK}:{mo + (b + 1) * NM * NK}].reshape(({NM}, {NK}))"
                for i in range(NT):
                    src, dst = to + (b * NT + i) * NK, off + (b * NT + i) * NM
                    if NM <= LANE_LOOP_ROWS:
                        blk += self._lane_loop_dot(mo + b * NM * NK, NM, NK, src, dst)
                        continue
                    x, y = _rows(src, NK, self.lanes), _rows(dst, NM, self.lanes)
                    blk.append(f"np.dot({mat}, {x}, {y})")
            self.lines.append(blk)
            buf = np.array([f"w[{off + i}]" for i in range(NB * NT * NM)], dtype=object)
            buf = buf.reshape(NB, NT, NM)
            out = buf if lsym else buf.transpose(0, 2, 1)
            return _Sym(np.ascontiguousarray(out).reshape(out_shape), dtype)
        vb, vo = self.buffer(lhs, li)  # (b, i, k)
        mb, mo = self.buffer(rhs, ri)  # (b, j, k)

        def ref(buf, idx):
            return f"w[({idx}) * {self.lanes} + l_]" if buf == "w" else f"c[{idx}]"

        off = self.work(NB * NI * NJ)
        blk = _Block()
        blk.append(f"for b_ in range({NB}):")
        blk.append(f"    for i_ in range({NI}):")
        blk.append(f"        for j_ in range({NJ}):")
        blk.append(f"            o_ = {off} + (b_ * {NI} + i_) * {NJ} + j_")
        blk.append(f"            x_ = {vo} + (b_ * {NI} + i_) * {NK}")
        blk.append(f"            y_ = {mo} + (b_ * {NJ} + j_) * {NK}")
        blk.append("            for l_ in range(nl_):")
        blk.append("                a_ = ZERO")
        blk.append(f"                for k_ in range({NK}):")
        blk.append(f"                    a_ += {ref(vb, 'x_ + k_')} * {ref(mb, 'y_ + k_')}")
        blk.append(f"                w[o_ * {self.lanes} + l_] = a_")
        self.lines.append(blk)
        buf = np.array([f"w[{off + i}]" for i in range(NB * NI * NJ)], dtype=object)
        return _Sym(buf.reshape(out_shape), dtype)

    def _lane_loop_dot(self, mo: int, NM: int, NK: int, src: int, dst: int) -> list[str]:
        """Workspace rows dst .. dst+NM-1 = the (NM, NK) constant at ``mo`` times rows src ..
        src+NK-1, over all lanes: for each output row, ``LANE_LOOP_K`` columns at a time
        added into it in one pass over the lanes (the row, 128 lanes or fewer, stays in L1;
        the loop over the lanes vectorizes, every offset in it known to LLVM but the row's
        and the column's, which it checks once before the loop)."""
        n, U = self.lanes, LANE_LOOP_K
        KU = NK - NK % U
        out = [
            f"for r_ in range({NM}):",
            f"    yb_ = {dst * n} + r_ * {n}",
            f"    mb_ = {mo} + r_ * {NK}",
            f"    for l_ in range({n}):",
            "        w[yb_ + l_] = ZERO",
        ]
        if KU:
            terms = " + ".join(f"c{q}_ * w[xb_ + {q * n} + l_]" for q in range(U))
            out += [
                f"    for k_ in range(0, {KU}, {U}):",
                "        " + "; ".join(f"c{q}_ = c[mb_ + k_ + {q}]" for q in range(U)),
                f"        xb_ = {src * n} + k_ * {n}",
                f"        for l_ in range({n}):",
                f"            w[yb_ + l_] += {terms}",
            ]
        if KU < NK:
            rest = range(NK - KU)
            terms = " + ".join(f"c{q}_ * w[{(src + KU + q) * n} + l_]" for q in rest)
            out += [
                "    " + "; ".join(f"c{q}_ = c[mb_ + {KU + q}]" for q in rest),
                f"    for l_ in range({n}):",
                f"        w[yb_ + l_] += {terms}",
            ]
        return out

    def scatter_add(self, eqn, ins: list) -> _Sym:
        """operand + A·updates, with the 0/1 matrix A of the (constant) indices."""
        operand, idx, updates = ins
        if isinstance(idx, _Sym):
            raise Unsupported("scatter-add with indices computed from the state")
        op, up = self.sym(operand), self.sym(updates)
        n, m = op.elems.size, up.elems.size
        if n * m > 1_000_000:
            raise Unsupported("scatter-add too large for the kernel translator")
        zeros = jnp.zeros(op.shape, jnp.float32)

        def place(u):
            return eqn.primitive.bind(zeros, jnp.asarray(idx), u, **eqn.params)

        A = np.asarray(jax.jacfwd(place)(jnp.zeros(up.shape, jnp.float32))).reshape(n, m)
        oe, ue = op.elems.ravel(), up.elems.ravel()
        out = np.empty(n, dtype=object)
        for i in range(n):
            terms = [oe[i]] + [ue[j] for j in np.flatnonzero(A[i])]
            out[i] = self.var(" + ".join(terms)) if len(terms) > 1 else oe[i]
        return _Sym(out.reshape(op.shape), eqn.outvars[0].aval.dtype)

    def reduce(self, eqn, x, how: str) -> _Sym:
        axes = tuple(eqn.params["axes"])
        el = self.sym(x).elems
        keep = [d for d in range(el.ndim) if d not in axes]
        groups = el.transpose((*keep, *axes)).reshape(int(np.prod([el.shape[d] for d in keep])), -1)
        out = np.empty(groups.shape[0], dtype=object)
        for g in range(groups.shape[0]):
            terms = list(groups[g])
            if how == "sum":
                out[g] = self.var(" + ".join(terms)) if terms else _lit(0.0)
            else:
                e = terms[0]
                for t in terms[1:]:
                    e = f"np.{how}imum({e}, {t})"
                out[g] = self.var(e)
        return _Sym(out.reshape(tuple(eqn.outvars[0].aval.shape)), eqn.outvars[0].aval.dtype)

    # ---- the interpreter --------------------------------------------------------------------
    def run(self, jaxpr, consts, args) -> list:
        env: dict = {}

        def read(a):
            if isinstance(a, jax.extend.core.Literal):
                return np.asarray(a.val)
            return env[a]

        for v, c in zip(jaxpr.constvars, consts, strict=True):
            env[v] = np.asarray(c)
        for v, a in zip(jaxpr.invars, args, strict=True):
            env[v] = a
        defer = _deferrable(jaxpr)
        known = {v for v, a in env.items() if not isinstance(a, _Sym)}
        stacks = _shared_input_dots(jaxpr, known, env) if self.lanes else {}
        done: dict[int, _Sym] = {}  # equation index -> its rows of a stacked product
        for i, eqn in enumerate(jaxpr.eqns):
            if i in stacks:
                members = stacks[i]
                mats = [np.asarray(env[jaxpr.eqns[j].invars[0]], np.float32) for j in members]
                rows = self.stacked_dot(eqn, mats, read(eqn.invars[1]))
                done.update(zip(members, rows, strict=True))
            ins = [read(a) for a in eqn.invars]
            if i in done:  # its rows of a stacked product, found again by a copy of it
                env[eqn.outvars[0]] = done.pop(i)
                self._cse.setdefault(_cse_key(eqn, ins), (ins, [env[eqn.outvars[0]]]))
                continue
            key = None if i in stacks else _cse_key(eqn, ins)
            hit = None if key is None else self._cse.get(key)
            if hit is not None:
                outs = hit[1]
            else:
                self._defer = i in defer
                try:
                    outs = self.eqn(eqn, ins)
                finally:
                    self._defer = False
                if key is not None:  # the inputs kept with it, so that no other value
                    self._cse[key] = (ins, outs)  # can take their ids
            for v, o in zip(eqn.outvars, outs, strict=True):
                env[v] = o
        return [read(v) for v in jaxpr.outvars]

    def stacked_dot(self, eqn, mats: list[np.ndarray], x: _Sym) -> list[_Sym]:
        """The products ``m @ x`` of constant matrices (M_i, K) with one traced vector x (K,)
        as one product of the stacked matrix (ΣM_i, K), split back into each one's rows: in
        the batched kernel one BLAS call that reads x's lanes once instead of one per matrix
        (a network's first layer and its skip from the input: with the two changes beside it,
        11 % less time per sample-step for the dolphin at batch 1024 and 1-6 % for the other
        zoo models, old and new kernels alternated in one run on 2 cores)."""
        sizes = [m.shape[0] for m in mats]
        aval = eqn.outvars[0].aval
        dims = eqn.params["dimension_numbers"]
        out = self.dot_general(dims, np.concatenate(mats), x, (sum(sizes),), aval.dtype).elems
        cuts = np.cumsum([0, *sizes])
        return [_Sym(out[a:b], aval.dtype) for a, b in zip(cuts[:-1], cuts[1:], strict=True)]

    def eqn(self, eqn, ins: list) -> list:
        name = eqn.primitive.name
        if not any(isinstance(v, _Sym) for v in ins):  # constant folding
            outs = eqn.primitive.bind(*[jnp.asarray(v) for v in ins], **eqn.params)
            outs = outs if eqn.primitive.multiple_results else [outs]
            return [np.asarray(o) for o in outs]
        if name in _IDENTITY:
            return list(ins)
        if name in _CALLS or name in _CUSTOM:
            key = _CALLS.get(name) or _CUSTOM[name]
            sub = eqn.params[key]
            if hasattr(sub, "jaxpr"):
                return self.run(sub.jaxpr, sub.consts, ins)
            return self.run(sub, (), ins)
        if name == "select_n":
            return [self.select(eqn, ins)]
        if name in _STRUCTURAL:
            return self.structural(eqn, ins)
        aval = eqn.outvars[0].aval
        if name in _UNARY:
            fmt = (_UNARY_LANES if self.lanes else _UNARY).get(name, _UNARY[name])
            return [self.elementwise(fmt, ins, aval)]
        if name in _BINARY:
            fmt = (_BINARY_LANES if self.lanes else _BINARY).get(name, _BINARY[name])
            return [self.elementwise(fmt, ins, aval)]
        if name == "integer_pow":
            y = int(eqn.params["y"])
            body = " * ".join(["{0}"] * abs(y)) if y else "ONE"
            fmt = f"({body})" if y >= 0 else f"(ONE / ({body}))"
            return [self.elementwise(fmt, ins, aval)]
        if name == "convert_element_type":
            if np.issubdtype(aval.dtype, np.floating):
                return [self.elementwise("np.float32({0})", ins, aval)]
            if aval.dtype == np.bool_ and ins[0].dtype == np.bool_:
                return [ins[0]]
            raise Unsupported(f"conversion of a traced value to {aval.dtype}")
        if name == "clamp":
            return [self.elementwise("np.minimum(np.maximum({1}, {0}), {2})", ins, aval)]
        if name == "dot_general":
            return [self.dot(eqn, *ins)]
        if name in ("reduce_sum", "reduce_max", "reduce_min"):
            return [self.reduce(eqn, ins[0], name[7:])]
        if name in ("scatter-add", "scatter_add"):
            return [self.scatter_add(eqn, ins)]
        raise Unsupported(f"the kernel translator does not know the primitive {name!r}")


#: the primitives whose values a chain of them computes in one loop (``_deferrable``)
_FUSIBLE = frozenset(_UNARY) | frozenset(_BINARY) | {"integer_pow", "clamp"}


def _shared_input_dots(jaxpr, known: set, values: dict) -> dict[int, list[int]]:
    """Products ``m @ x`` in ``jaxpr`` of a matrix known before it runs (a constant: in
    ``known``, its value in ``values``) with a traced vector x, grouped by x where two or
    more share it: the index of each group's first equation -> the indices of all of them, in
    order (``_Gen.stacked_dot`` computes them at once). A copy of a product already in its
    group (the same matrix's values) is left out: ``_Gen.run`` finds it translated."""
    groups: dict = {}
    seen: set = set()
    for i, eqn in enumerate(jaxpr.eqns):
        if eqn.primitive.name != "dot_general":
            continue
        m, x = eqn.invars
        (mc, xc), (mb, xb) = eqn.params["dimension_numbers"]
        if (
            mb
            or xb
            or tuple(mc) != (1,)
            or tuple(xc) != (0,)
            or isinstance(m, jax.extend.core.Literal)
            or m not in known
            or m.aval.ndim != 2
            or isinstance(x, jax.extend.core.Literal)
            or x in known
            or x.aval.ndim != 1
        ):
            continue
        key = (x, _value_key(values[m]), repr(sorted(eqn.params.items())))
        if key not in seen:
            seen.add(key)
            groups.setdefault(x, []).append(i)
    return {g[0]: g for g in groups.values() if len(g) > 1}


def _deferrable(jaxpr) -> set[int]:
    """Indices of the equations of ``jaxpr`` whose value is inlined into the loop of its one
    consumer instead of computed by a loop of its own: both elementwise (``_FUSIBLE``), of one
    shape, the value read once and not an output (a hidden layer's bias and activation, say,
    one pass over the layer instead of two)."""
    uses: dict = {}
    for j, eqn in enumerate(jaxpr.eqns):
        for a in eqn.invars:
            if not isinstance(a, jax.extend.core.Literal):
                uses.setdefault(a, []).append(j)
    outs = {v for v in jaxpr.outvars if not isinstance(v, jax.extend.core.Literal)}
    out = set()
    for i, eqn in enumerate(jaxpr.eqns):
        if eqn.primitive.name not in _FUSIBLE or len(eqn.outvars) != 1:
            continue
        v = eqn.outvars[0]
        users = uses.get(v, [])
        if v in outs or len(users) != 1:
            continue
        user = jaxpr.eqns[users[0]]
        if (
            user.primitive.name in _FUSIBLE
            and sum(a is v for a in user.invars) == 1
            and tuple(user.outvars[0].aval.shape) == tuple(v.aval.shape)
            and v.aval.size > SMALL
        ):
            out.add(i)
    return out


#: tanh(x) ~ x·P(x²)/Q(x²) on |x| <= 7.905 (beyond, tanh rounds to ±1 in float32): a rational
#: least-squares fit made for this module (degrees 4/3 in x², Q >= 1 so no poles), max abs
#: error 4.7e-7 evaluated in float32; unlike libm's scalar tanhf it vectorizes
_TANH = """
_TP = (np.float32(0.999999153874124), np.float32(0.12708129999637502),
       np.float32(0.0026929382234110763), np.float32(7.146324642672706e-06),
       np.float32(-6.1322772325333516e-09))
_TQ = (np.float32(0.46041152474144675), np.float32(0.02283346606959278),
       np.float32(0.00019637905925010864))
_TCLAMP = np.float32(7.90531110763549805)


@njit(inline="always", **_OPTS)
def _tanh(x):
    x = min(max(x, -_TCLAMP), _TCLAMP)
    x2 = x * x
    p = x * (_TP[0] + x2 * (_TP[1] + x2 * (_TP[2] + x2 * (_TP[3] + x2 * _TP[4]))))
    return p / (ONE + x2 * (_TQ[0] + x2 * (_TQ[1] + x2 * _TQ[2])))
"""

#: sin and cos as arithmetic only, so that loops over them vectorize (libm's sinf/cosf are
#: scalar calls): x = k·π/2 + r with the reduction in float64 (exact enough for |x| < 1e8),
#: |r| <= π/4, then Taylor polynomials of degree 9 (sin) and 10 (cos) in float32, whose
#: truncation error there is below 2e-9; the quadrant k mod 4 picks and signs the result
_SINCOS = """
_PIO2 = np.float64(1.5707963267948966)
_2OPI = np.float64(0.6366197723675814)
_SS = (np.float32(-1.0 / 6.0), np.float32(1.0 / 120.0), np.float32(-1.0 / 5040.0),
       np.float32(1.0 / 362880.0))
_CC = (np.float32(-0.5), np.float32(1.0 / 24.0), np.float32(-1.0 / 720.0),
       np.float32(1.0 / 40320.0), np.float32(-1.0 / 3628800.0))


@njit(inline="always", **_OPTS)
def _sincos(x):
    xd = np.float64(x)
    k = np.floor(xd * _2OPI + 0.5)
    r = np.float32(xd - k * _PIO2)
    q = k - 4.0 * np.floor(k * 0.25)
    r2 = r * r
    s = r + r * r2 * (_SS[0] + r2 * (_SS[1] + r2 * (_SS[2] + r2 * _SS[3])))
    c = ONE + r2 * (_CC[0] + r2 * (_CC[1] + r2 * (_CC[2] + r2 * (_CC[3] + r2 * _CC[4]))))
    return s, c, q


@njit(inline="always", **_OPTS)
def _sin(x):
    s, c, q = _sincos(x)
    v = c if q - 2.0 * np.floor(q * 0.5) == 1.0 else s
    return -v if q >= 2.0 else v


@njit(inline="always", **_OPTS)
def _cos(x):
    s, c, q = _sincos(x)
    v = s if q - 2.0 * np.floor(q * 0.5) == 1.0 else c
    return -v if abs(q - 1.5) < 1.0 else v
"""

#: atan2 as arithmetic only, for the same reason: the angle of (|x|, |y|) folded into [0, π/4]
#: by the smaller over the larger, and into [0, π/8] by atan(a) = π/4 + atan((a − 1)/(a + 1))
#: (one division for both), then t + t³·P(t²) with P of degree 3, a least-squares fit of this
#: module's (relative error below 8e-8 in float32 on [0, tan(π/8)]); the octant puts it back.
#: NaN in, NaN out; atan2(0, 0) = 0 (the signs of zeros are not looked at)
_ATAN2 = """
_AT = (np.float32(-0.33332955), np.float32(0.19977926), np.float32(-0.13879854),
       np.float32(0.0806032))
_TAN_PI8 = np.float32(0.41421356237309503)
_PI4F = np.float32(0.7853981633974483)
_PI2F = np.float32(1.5707963267948966)
_PIF = np.float32(3.141592653589793)


@njit(inline="always", **_OPTS)
def _atan2(y, x):
    ax = abs(x)
    ay = abs(y)
    mx = ax if ax > ay else ay
    mn = ay if ax > ay else ax
    big = mn > _TAN_PI8 * mx
    num = mn - mx if big else mn
    den = mn + mx if big else mx
    t = num / den if den > ZERO else ZERO
    z = t * t
    r = t + t * z * (_AT[0] + z * (_AT[1] + z * (_AT[2] + z * _AT[3])))
    r = r + _PI4F if big else r
    r = _PI2F - r if ay > ax else r
    r = _PIF - r if x < ZERO else r
    r = -r if y < ZERO else r
    return r if x == x and y == y else x + y
"""

_PRELUDE = """\
# generated by neuroanimator.emulator.kernel from a traced emulator step; do not edit
import numpy as np
from numba import njit

ONE = np.float32(1.0)
ZERO = np.float32(0.0)
NAN = np.float32(np.nan)
INF = np.float32(np.inf)
HALF = np.float32(0.5)
STEP_OK, STEP_NONFINITE, STEP_SHAPE = {step_codes}
_OPTS = dict(cache=True, nogil=True, fastmath={{"contract", "reassoc"}}, error_model="numpy")


@njit(**_OPTS)
def _zeros(n):  # n float32 zeros starting on a cache line (64 bytes)
    buf = np.zeros(n + {align}, np.float32)
    o = (-(buf.ctypes.data // 4)) % {align}
    return buf[o:o + n]
{math}

"""

_SCALAR = """
@njit(**_OPTS)
def _step(w, c, ci):
{body}


@njit(inline="always", **_OPTS)
def _sample(w, s0, u, f, out, c, ci, b):
    for j in range({S}):
        out[b, 0, j] = s0[b, j]
    for t in range(u.shape[1]):
        for j in range({S}):
            w[{so} + j] = out[b, t, j]
        for j in range({U}):
            w[{uo} + j] = u[b, t, j]
        for j in range({F}):
            w[{fo} + j] = f[b, t, j]
        _step(w, c, ci)
        for j in range({S}):
            out[b, t + 1, j] = w[{oo} + j]


@njit(**_OPTS)
def rollout(s0, u, f, out, c, ci):
    w = _zeros({nwork})
    for b in range(s0.shape[0]):
        _sample(w, s0, u, f, out, c, ci, b)


@njit("int64(float32[::1], float32[::1], float32[::1], float64[::1], float32[::1], int64[::1])",
      **_OPTS)
def step(s, u, f, out, c, ci):
    if s.shape[0] != {S} or u.shape[0] != {U} or f.shape[0] != {F} or out.shape[0] != {O}:
        return STEP_SHAPE
    w = _zeros({nwork})
    ok = True
    for j in range({S}):
        ok = ok and np.isfinite(s[j])
        w[{so} + j] = s[j]
    for j in range({U}):
        ok = ok and np.isfinite(u[j])
        w[{uo} + j] = min(max(u[j], c[{lo} + j]), c[{hi} + j])
    for j in range({F}):
        ok = ok and np.isfinite(f[j])
        w[{fo} + j] = f[j]
    if not ok:
        return STEP_NONFINITE
    _step(w, c, ci)
    for j in range({O}):
        out[j] = w[{oo} + j]
    return STEP_OK
"""

_LANES = """
@njit(**_OPTS)
def _step(w, c, ci, nl_):
{body}


@njit(**_OPTS)
def rollout(s0, u, f, out, c, ci):
    w = _zeros({nwork} * {L})
    for b0 in range(0, s0.shape[0], {L}):
        n = min({L}, s0.shape[0] - b0)
        for l in range(n):
            for j in range({S}):
                out[b0 + l, 0, j] = s0[b0 + l, j]
                w[({so} + j) * {L} + l] = s0[b0 + l, j]
        for t in range(u.shape[1]):
            for l in range(n):
                for j in range({U}):
                    w[({uo} + j) * {L} + l] = u[b0 + l, t, j]
                for j in range({F}):
                    w[({fo} + j) * {L} + l] = f[b0 + l, t, j]
            _step(w, c, ci, n)
            for l in range(n):
                for j in range({S}):
                    out[b0 + l, t + 1, j] = w[({oo} + j) * {L} + l]
            for j in range({S}):
                for l in range({L}):
                    w[({so} + j) * {L} + l] = w[({oo} + j) * {L} + l]
"""


def _rows(first: int, n: int, lanes: int) -> str:
    """Rows first .. first+n-1 of the flat lane workspace as an (n, lanes) view."""
    return f"w[{first * lanes}:{(first + n) * lanes}].reshape(({n}, {lanes}))"


_VAR = re.compile(r"\bv\d+\b")
_CREF = re.compile(r"\bc\[[^\[\]]*\]")
_IREF = re.compile(r"\bci\[[^\[\]]*\]")
_DEF = re.compile(r"^(v\d+) = ")


_AFFINE = re.compile(r"^(\d+)(?: \+ (k_))?$")


def _lane_index(idx: str, lanes: int) -> str:
    """The flat lane index of row ``idx``, with the row offset folded where it is a constant
    (plus the row loop's ``k_``)."""
    m = _AFFINE.match(idx)
    if m is None:
        return f"({idx}) * {lanes} + l_"
    base = int(m[1]) * lanes
    return f"{base} + kl_" if m[2] else f"{base} + l_"


def _in_lanes(line: str, lanes: int) -> str:
    """Every workspace reference ``w[i]`` of a line as ``w[i * lanes + l_]``: lane ``l_`` of
    row i, in a flat buffer so that LLVM sees every row's offset (with 2-D indexing the row
    stride is a run-time value, rows might overlap, and the lane loops did not vectorize)."""
    out, i = [], 0
    while (j := line.find("w[", i)) >= 0:
        if j and (line[j - 1].isalnum() or line[j - 1] == "_"):
            out.append(line[i : j + 2])
            i = j + 2
            continue
        depth, k = 1, j + 2
        while depth:
            depth += {"[": 1, "]": -1}.get(line[k], 0)
            k += 1
        out.append(line[i : j + 2] + _lane_index(line[j + 2 : k - 1], lanes) + "]")
        i = k
    return "".join(out) + line[i:]


def _lane_body(lines: list, lanes: int, nwork: int) -> tuple[list[str], int]:
    """The lines of a lane-mode ``_Gen`` as a step over ``lanes`` samples, the workspace
    holding one row per slot and one column per lane: runs of scalar statements inside one
    loop over the lanes (so each statement vectorizes across samples), loops over a buffer
    with the lane loop innermost, ``_Block`` nests as they are. Scalars used outside the run
    that defines them get a workspace row. Returns the lines and the new workspace size."""
    segs: list[tuple[str, list[str]]] = []
    for item in lines:
        if isinstance(item, _Block):
            segs.append(("block", list(item)))
        elif item.startswith(" "):
            segs[-1][1].append(item)
        elif item.startswith("for "):
            segs.append(("loop", [item]))
        elif segs and segs[-1][0] == "run":
            segs[-1][1].append(item)
        else:
            segs.append(("run", [item]))
    home = {m.group(1): i for i, (_, ls) in enumerate(segs) for ln in ls if (m := _DEF.match(ln))}
    used = {(v, i) for i, (_, ls) in enumerate(segs) for ln in ls for v in _VAR.findall(ln)}
    cross = sorted({v for v, i in used if home[v] != i}, key=lambda v: int(v[1:]))
    slot = {v: nwork + n for n, v in enumerate(cross)}

    def lane(ln: str) -> str:
        ln = _VAR.sub(lambda m: f"w[{slot[m[0]]}]" if m[0] in slot else m[0], ln)
        return _in_lanes(ln, lanes)

    def hoist(ls: list[str], indent: str) -> tuple[list[str], list[str]]:
        """Constants and indices read by lines as scalars loaded before the lane loop: LLVM
        cannot tell those buffers from the workspace, and a check per such read in the loop
        makes it give up vectorizing."""
        names: dict[str, str] = {}

        def name(m):
            return names.setdefault(m[0], f"k{len(names)}_")

        body = [_CREF.sub(name, _IREF.sub(name, ln)) for ln in ls]
        return [f"{indent}{n} = {ref}" for ref, n in names.items()], body

    out = []
    for kind, ls in segs:
        if kind == "block":
            out += ls
        elif kind == "loop":
            pre, body = hoist(ls[1:], "    ")
            out += [ls[0], *pre, "    for l_ in range(nl_):", f"        kl_ = k_ * {lanes} + l_"]
            out += ["    " + lane(ln) for ln in body]
        else:
            pre, body = hoist(ls, "")
            out += [*pre, "for l_ in range(nl_):"] + ["    " + lane(ln) for ln in body]
    return out, nwork + len(cross)


def _aligned(a: np.ndarray) -> np.ndarray:
    """A copy of the 1-D array ``a`` whose data starts on a cache line (64 bytes)."""
    buf = np.zeros(a.size + ALIGN, a.dtype)
    o = (-(buf.ctypes.data // a.itemsize)) % ALIGN
    out = buf[o : o + a.size]
    out[:] = a
    return out


def _last_used(src: Path) -> float:
    """When the kernel of source ``src`` was last loaded: the mtime of its ``.used`` marker
    (not of the source, whose mtime numba's cache checks), else of the source."""
    try:
        return src.with_suffix(".used").stat().st_mtime
    except OSError:
        return src.stat().st_mtime


def _prune(directory: Path, now: float) -> None:
    """Remove the kernels in ``directory`` last used over ``cache.MAX_AGE_DAYS`` ago: their
    source, marker and numba's cache files. Called when a new kernel is written: every
    emulator, and every version of this module's translation, writes kernels of its own, and
    the cache would otherwise only grow. Best effort: another process may be pruning or
    loading at the same time (a kernel removed under it is compiled again)."""
    cutoff = now - MAX_AGE_DAYS * DAY_S
    for src in directory.glob("na_kernel_*.py"):
        try:
            if _last_used(src) >= cutoff:
                continue
            src.unlink()
            src.with_suffix(".used").unlink(missing_ok=True)
            for cached in (directory / "__pycache__").glob(f"{src.stem}.*"):
                cached.unlink()
        except OSError:
            pass


def _load(source: str):
    name = "na_kernel_" + hashlib.sha1(source.encode()).hexdigest()[:16]
    if name in sys.modules:
        return sys.modules[name]
    path = cache_dir("kernels") / f"{name}.py"
    now, used = time.time(), path.with_suffix(".used")
    if not path.exists() or path.read_text() != source:
        write_text_atomic(path, source)
        _prune(path.parent, now)
    try:
        if not used.exists() or now - used.stat().st_mtime > DAY_S:
            used.touch()  # in use: kept by ``_prune``
    except OSError:
        pass
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[name] = mod
    spec.loader.exec_module(mod)
    return mod


def _blas_controller() -> ThreadpoolController:
    """A thread-pool controller that sees the BLAS the kernels call: numba's ``np.dot`` is
    scipy's BLAS, loaded only when a kernel first runs, and a controller made before that
    does not know it (it then held nothing to one thread: measured 1.8x slower per
    sample-step for the first kernel of a process)."""
    import scipy.linalg.cython_blas  # noqa: F401  (loads the library numba's np.dot calls)

    return ThreadpoolController()


class StepKernel:
    """A compiled host function of one step ``fn(s (S,), u (U,), f (F,)) -> s' (S,)``.

    ``rollout(s0 (B,S), u (B,T,U), f (B,T,F)) -> (B,T+1,S)`` and ``step(s, u, f) -> (S,)``
    take float32 numpy arrays and run the whole loop in machine code (``step`` returns
    float64, the host API's type). ``step`` is the
    one-call-per-super-step path: it also clips u to ``control_bounds`` (low, high) and returns
    None where an input is not finite, so its caller needs no numpy work of its own.
    ``nout`` (default S): the length of ``fn``'s output; a function of the step that is not a
    state (an envelope score, ``nout`` 1) has ``step`` only.
    Raises ``Unsupported`` at construction when the step cannot be translated.
    """

    def __init__(
        self,
        fn: Callable,
        nstate: int,
        ncontrol: int,
        nforce: int,
        control_bounds: tuple | None = None,
        nout: int | None = None,
    ):
        self.shapes = (int(nstate), int(ncontrol), int(nforce))
        S, U, F = self.shapes
        self.nout = S if nout is None else int(nout)
        self._jaxpr = jax.make_jaxpr(fn)(
            jnp.zeros(S, jnp.float32), jnp.zeros(U, jnp.float32), jnp.zeros(F, jnp.float32)
        )
        self._bounds = (-np.inf, np.inf) if control_bounds is None else control_bounds
        self.source, self.c, self.ci = self._translate(0)
        self._mod = _load(self.source)
        self._lanes: dict[int, tuple | None] = {}  # width -> (module, c, ci) or None
        self._pool: ThreadPoolExecutor | None = None
        self._pool_size = 0
        self._blas: ThreadpoolController | None = None  # made when the threads first run

    def _translate(self, lanes: int) -> tuple[str, np.ndarray, np.ndarray]:
        """(source, constants, index constants) of the step for one sample
        (``lanes`` 0) or for ``lanes`` samples at once."""
        S, U, F = self.shapes
        g = _Gen(lanes)
        so, uo, fo = g.work(S), g.work(U), g.work(F)
        ins = [
            _Sym(np.array([f"w[{o + i}]" for i in range(n)], dtype=object), np.float32)
            for o, n in ((so, S), (uo, U), (fo, F))
        ]
        (out,) = g.run(self._jaxpr.jaxpr, self._jaxpr.consts, ins)
        out = g.sym(out)
        if out.shape != (self.nout,):
            raise Unsupported(f"the step returns shape {out.shape}, not ({self.nout},)")
        oo = g.materialize(out.elems)
        low, high = self._bounds
        lo = g.const(np.broadcast_to(np.asarray(low, np.float32), (U,)))
        hi = g.const(np.broadcast_to(np.asarray(high, np.float32), (U,)))
        lines, nwork = (g.lines, g.nwork) if not lanes else _lane_body(g.lines, lanes, g.nwork)
        body = "\n".join("    " + ln for ln in lines) or "    pass"
        template = _PRELUDE + (_LANES if lanes else _SCALAR)
        source = template.format(
            math=_TANH + _SINCOS + _ATAN2,
            step_codes=f"{STEP_OK}, {STEP_NONFINITE}, {STEP_SHAPE}",
            align=ALIGN,
            body=body,
            nwork=max(1, nwork),
            L=lanes,
            S=S,
            U=U,
            F=F,
            O=self.nout,
            so=so,
            uo=uo,
            fo=fo,
            oo=oo,
            lo=lo,
            hi=hi,
        )
        c = _aligned(np.concatenate(g.consts) if g.consts else np.zeros(1, np.float32))
        ci = np.concatenate(g.iconsts) if g.iconsts else np.zeros(1, np.int64)
        return source, c, ci

    def lanes(self, width: int = LANES) -> tuple | None:
        """The batched kernel (module, constants, index constants): ``width`` samples per
        pass, translated and compiled on first use; None where the step does not translate
        in lane mode (batches then run sample by sample)."""
        if width not in self._lanes:
            try:
                source, c, ci = self._translate(width)
                self._lanes[width] = (_load(source), c, ci)
            except Unsupported:
                self._lanes[width] = None
        return self._lanes[width]

    def rollout(self, s0: np.ndarray, u: np.ndarray, f: np.ndarray, threads: int = 1) -> np.ndarray:
        """(B, T+1, S) float32. Batches of ``LANE_MIN`` or more run ``LANES`` samples per pass,
        or ``WIDE_LANES`` where each thread has that many (the weights are read once per pass,
        and the elementwise work vectorizes across samples); with ``threads`` > 1 the batch
        is split into that many contiguous chunks run at once (the compiled code releases the
        GIL)."""
        if self.nout != self.shapes[0]:
            raise ValueError("a kernel whose output is not a state has no rollout, only step")
        B = s0.shape[0]
        out = np.empty((B, u.shape[1] + 1, self.shapes[0]), np.float32)
        run, c, ci, unit = self._mod.rollout, self.c, self.ci, 1
        width = WIDE_LANES if B >= WIDE_LANES * max(1, int(threads)) else LANES
        if B >= LANE_MIN and (lk := self.lanes(width)) is not None:
            (mod, c, ci), unit = lk, width
            run = mod.rollout
        threads = max(1, min(int(threads), -(-B // unit)))
        if threads == 1:
            run(s0, u, f, out, c, ci)
            return out
        if self._pool_size < threads:
            self._pool = ThreadPoolExecutor(threads, thread_name_prefix="na-kernel")
            self._pool_size = threads
            self._blas = _blas_controller()
        cuts = np.minimum(B, unit * np.round(np.linspace(0, B / unit, threads + 1)).astype(int))
        cuts[-1] = B
        # each of our threads calls BLAS on small blocks: BLAS starting threads of its own
        # inside them oversubscribes the cores (measured on 2 cores, batch 1024: 0.81 against
        # 0.48 µs per sample-step for the pendulum, 2.3 against 1.2 for the dolphin), so it
        # runs single-threaded while ours do, and as the user had it after
        with self._blas.limit(limits=1, user_api="blas"):
            jobs = [
                self._pool.submit(run, s0[a:b], u[a:b], f[a:b], out[a:b], c, ci)
                for a, b in zip(cuts[:-1], cuts[1:], strict=True)
                if b > a
            ]
            for j in jobs:
                j.result()
        return out

    def step(self, s, u, f) -> np.ndarray | None:
        """s (S,), u (U,), f (F,) -> s' (S,) float64 (computed in float32), or None where an
        input is not finite; ``BadShape`` where a shape is wrong. The compiled function takes
        only 1-D contiguous writable float32 arrays (one signature, compiled once): float32
        arrays go straight in, anything else is converted first (numba's own refusal of a
        wrong type costs ~160 µs, so it is not the test for the common case of float64
        arrays; it remains the fallback for strided or read-only float32 arrays)."""
        out = np.empty(self.nout, np.float64)
        try:
            fast = s.dtype is _F32 and u.dtype is _F32 and f.dtype is _F32
        except AttributeError:  # not arrays
            fast = False
        if not fast:
            s, u, f = np.asarray(s, _F32), np.asarray(u, _F32), np.asarray(f, _F32)
            _one_dimensional(s, u, f)
        try:
            code = self._mod.step(s, u, f, out, self.c, self.ci)
        except TypeError:  # not 1-D, or strided or read-only: copies (the rare, slow path)
            s, u, f = (np.require(x, _F32, "CW") for x in (s, u, f))
            _one_dimensional(s, u, f)
            code = self._mod.step(s, u, f, out, self.c, self.ci)
        if code == STEP_OK:
            return out
        if code == STEP_NONFINITE:
            return None
        raise BadShape(s.shape, u.shape, f.shape)

    def buffered(self) -> Buffered:
        """The one-sample step on buffers of its own (``Buffered``): a call does nothing
        but the compiled step itself, no conversion, check or lookup, which is what counts
        where the call runs between a teacher's steps that evict the caches (a pendulum
        policy's evaluation there: 7.6 against 10.7 µs through ``step`` with its caller's
        conversions, 2.9 against 4.1 back to back; ``/tmp`` probe)."""
        S, U, F = self.shapes
        s, u, f = np.zeros(S, _F32), np.zeros(U, _F32), np.zeros(F, _F32)
        step, c, ci, nout, ok, empty = self._mod.step, self.c, self.ci, self.nout, STEP_OK, np.empty

        def run() -> np.ndarray | None:
            out = empty(nout, np.float64)
            return out if step(s, u, f, out, c, ci) == ok else None

        return Buffered(s, u, f, run)


def _one_dimensional(s, u, f) -> None:
    if s.ndim != 1 or u.ndim != 1 or f.ndim != 1:
        raise BadShape(s.shape, u.shape, f.shape)
