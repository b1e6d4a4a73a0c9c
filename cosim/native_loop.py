"""The master's steps in C: the ctypes mirror of ``cosim/cosim_step.c``,
and the :class:`Program` a :class:`~cosim.master.Master` is turned into.

A program is the list of FMI calls of one communication step, built once from
the objects the master's Python loop uses (its :class:`~cosim.master.Transfer`
buffers and value references, the components' version words, the tear inputs
of its algebraic loops, the inputs it extrapolates, the observers' tables), so
that the C loop and the Python loop take turns on the same state and make the
same calls in the same order. :meth:`Program.run` runs a block of steps in one
call and says how it ended. The master keeps the algorithm and the error
messages; this module knows only the layout.
"""

from __future__ import annotations

import ctypes
from dataclasses import dataclass

import numpy as np
from fmpy.fmi2 import fmi2ValueReference

from ssp.validated import switched_off

from .loops import FD_REL

__all__ = ["StepOp", "LoopSpec", "Watch", "ElementsStruct", "Program", "Failure", "library", "unavailable",
           "check_layout", "c_layout", "python_layout", "LayoutError", "STRUCTS", "CONSTANTS"]

#: operation kinds (``OP_*`` in ``cosim_step.c``; :func:`check_layout` holds them equal)
OP_STEP, OP_COPY, OP_READ, OP_TIME, OP_LOOP, OP_HOLD_SET = range(6)
OP_NAMES = ["step", "copy", "read", "time", "loop", "hold set"]
#: the rows of a read into one place (stride 0): no bound
_ONE_PLACE = 2 ** 63 - 1
#: statuses of an algebraic loop that are not an FMU's
LOOP_NO_CONVERGENCE, LOOP_SINGULAR = 1000, 1001
#: an FMI 3.0 step that returned OK but asked to terminate, or returned early
STEP_TERMINATE, STEP_EARLY = 1002, 1003


class StepOp(ctypes.Structure):
    """One operation: the layout of ``nnhfc_op`` in ``cosim_step.c``."""

    c_name = "nnhfc_op"
    _fields_ = [("kind", ctypes.c_int64), ("fn_a", ctypes.c_void_p), ("comp_a", ctypes.c_void_p),
                ("fn_b", ctypes.c_void_p), ("comp_b", ctypes.c_void_p),
                ("vr_a", ctypes.c_void_p), ("vr_b", ctypes.c_void_p), ("n", ctypes.c_int64),
                ("buf", ctypes.c_void_p), ("stride", ctypes.c_int64), ("rows", ctypes.c_int64),
                ("version_a", ctypes.c_void_p), ("version_b", ctypes.c_void_p),
                ("last", ctypes.c_void_p), ("calls", ctypes.c_int64), ("fmi3", ctypes.c_int64)]


class LoopSpec(ctypes.Structure):
    """An algebraic loop: the layout of ``nnhfc_loop`` in ``cosim_step.c``."""

    c_name = "nnhfc_loop"
    _fields_ = [("n", ctypes.c_int64), ("mode", ctypes.c_int64), ("maxiter", ctypes.c_int64),
                ("tol", ctypes.c_double), ("fd_rel", ctypes.c_double),
                ("in_set", ctypes.c_void_p), ("in_get", ctypes.c_void_p), ("in_comp", ctypes.c_void_p),
                ("in_vr", ctypes.c_void_p), ("src_get", ctypes.c_void_p), ("src_comp", ctypes.c_void_p),
                ("src_vr", ctypes.c_void_p), ("bump", ctypes.c_void_p), ("n_bump", ctypes.c_int64),
                ("chain", ctypes.c_void_p), ("n_chain", ctypes.c_int64), ("work", ctypes.c_void_p),
                ("previous", ctypes.c_void_p), ("has_previous", ctypes.c_int64),
                ("iterations", ctypes.c_int64), ("last_it", ctypes.c_int64),
                ("residual", ctypes.c_double), ("failed_call", ctypes.c_int64),
                ("in_fmi3", ctypes.c_void_p), ("src_fmi3", ctypes.c_void_p)]


class Watch(ctypes.Structure):
    """:meth:`~cosim.master.Master.watch`: the layout of ``nnhfc_watch`` in ``cosim_step.c``."""

    c_name = "nnhfc_watch"
    _fields_ = [("limit", ctypes.c_double), ("every", ctypes.c_int64), ("origin", ctypes.c_int64),
                ("tripped", ctypes.c_int64)]


class ElementsStruct(ctypes.Structure):
    """An FMI 3.0 FMU's arrays element by element (``cosim.master._Elements``): the layout
    of ``nnhfc_elements`` in ``cosim_step.c``."""

    c_name = "nnhfc_elements"
    _fields_ = [("instance", ctypes.c_void_p), ("get", ctypes.c_void_p), ("set", ctypes.c_void_p),
                ("n", ctypes.c_int64), ("vr", ctypes.c_void_p), ("index", ctypes.c_void_p),
                ("size", ctypes.c_void_p), ("scratch", ctypes.c_void_p), ("vrs", ctypes.c_void_p),
                ("calls", ctypes.c_int64)]


#: the structures shared with ``cosim_step.c``, and its named constants
STRUCTS = (StepOp, LoopSpec, Watch, ElementsStruct)
CONSTANTS = {"OP_STEP": OP_STEP, "OP_COPY": OP_COPY, "OP_READ": OP_READ, "OP_TIME": OP_TIME,
             "OP_LOOP": OP_LOOP, "OP_HOLD_SET": OP_HOLD_SET,
             "LOOP_NO_CONVERGENCE": LOOP_NO_CONVERGENCE, "LOOP_SINGULAR": LOOP_SINGULAR,
             "STEP_TERMINATE": STEP_TERMINATE, "STEP_EARLY": STEP_EARLY}


class LayoutError(RuntimeError):
    """``cosim_step.c`` and this module disagree on a structure or a constant."""


class _LayoutEntry(ctypes.Structure):
    _fields_ = [("name", ctypes.c_char_p), ("value", ctypes.c_int64)]


def c_layout(lib) -> dict:
    """``cosim_step.c``'s own account of its layout (``nnhfc_layout``): ``{"nnhfc_op": size,
    "nnhfc_op.kind": offset, ..., "OP_STEP": 0, ...}``, in declaration order."""
    fn = lib.nnhfc_layout
    fn.restype = ctypes.POINTER(_LayoutEntry)
    fn.argtypes = []
    table, out, i = fn(), {}, 0
    while table[i].name is not None:
        out[table[i].name.decode()] = table[i].value
        i += 1
    return out


def python_layout() -> dict:
    """The same account of :data:`STRUCTS` (ctypes' sizes and offsets) and :data:`CONSTANTS`."""
    out = {}
    for cls in STRUCTS:
        out[cls.c_name] = ctypes.sizeof(cls)
        for name, _ in cls._fields_:
            out[f"{cls.c_name}.{name}"] = getattr(cls, name).offset
    out.update(CONSTANTS)
    return out


def check_layout(lib):
    """Raise :class:`LayoutError` naming the first difference between ``cosim_step.c``'s
    structures and constants and this module's (fields by name, in order, at their offsets;
    sizes; values)."""
    c, py = c_layout(lib), python_layout()
    for name in list(dict.fromkeys(list(c) + list(py))):
        if c.get(name) != py.get(name):
            raise LayoutError(f"cosim_step.c and cosim/native_loop.py differ: {name} is "
                              f"{c.get(name, 'absent')} in C, {py.get(name, 'absent')} in Python")
    if list(c) != list(py):
        raise LayoutError("cosim_step.c and cosim/native_loop.py list their fields in another order")


@dataclass
class Failure:
    """How a block of steps stopped early.

    ``comp``, ``function``, ``status``: the FMI call that failed. ``loop``: the
    master's loop whose Newton solve failed instead (``residual`` None for a
    singular Jacobian, else max|r| after ``iterations``). ``after_exchange_began``:
    1 if it failed after ``k := k + 1`` (in the exchange or the reads), else 0.
    """

    after_exchange_began: int
    comp: object = None
    function: str = ""
    status: int = 0
    loop: object = None           # the master's AlgebraicLoop
    iterations: int = 0
    residual: float | None = None
    refused: str = ""         # an FMI 3.0 step's "terminate" or "early" (its status was OK)


def address(fn):
    """The address of a ctypes function."""
    return ctypes.cast(fn, ctypes.c_void_p).value


def _bits(a=None, b=None):
    """The ``fmi3`` bits of an op whose get (fn_a) belongs to component ``a`` and set (fn_b)
    to ``b``: set where the function is fmi3GetFloat64/fmi3SetFloat64 itself (an FMU with
    arrays is reached through its elements, with FMI 2.0's signature)."""
    return (1 if a is not None and a.fmi3_values else 0) | (2 if b is not None and b.fmi3_values else 0)


def copy_op(t):
    """The :class:`StepOp` of a :class:`~cosim.master.Transfer`: its buffers and version words."""
    p = t.port
    return StepOp(kind=OP_COPY, fn_a=address(p._get_c), comp_a=p._c, fn_b=address(t._set_c),
                  comp_b=t._dc, vr_a=ctypes.addressof(p.vr), vr_b=ctypes.addressof(t._dvr),
                  n=p.n, buf=ctypes.addressof(p.buf), version_a=ctypes.addressof(t.src._version),
                  version_b=ctypes.addressof(t.dst._version), last=ctypes.addressof(t._last),
                  fmi3=_bits(t.src, t.dst))


def loop_op(master, loop):
    """The :class:`StepOp` of one of ``master``'s algebraic loops, the
    :class:`LoopSpec` it points to (the arrays it needs kept on it), and the
    (component, function) of each call as ``loop_map`` in ``cosim_step.c``
    numbers them."""
    inputs, n = loop.inputs, len(loop.inputs)
    ptrs = ctypes.c_void_p * n
    spec = LoopSpec(n=n, mode=1 if master.loop_mode == "delay" else 0, maxiter=master.maxiter,
                    tol=master.tol, fd_rel=FD_REL)
    spec.keep = keep = {
        "in_set": ptrs(*[address(t.set_c) for t in inputs]),
        "in_get": ptrs(*[address(t.get_c) for t in inputs]),
        "in_comp": ptrs(*[t.comp.handle for t in inputs]),
        "in_vr": (fmi2ValueReference * n)(*[t.vr[0] for t in inputs]),
        "src_get": ptrs(*[address(t.src_get_c) for t in inputs]),
        "src_comp": ptrs(*[t.src.handle for t in inputs]),
        "src_vr": (fmi2ValueReference * n)(*[t.svr[0] for t in inputs]),
        "bump": (ctypes.c_void_p * len(loop.tear_comps))(
            *[ctypes.addressof(master.comps[c]._version) for c in loop.tear_comps]),
        "chain": (StepOp * max(1, len(loop.chain)))(*[copy_op(t) for t in loop.chain]),
        "work": (ctypes.c_double * (5 * n + n * n))(),
        "previous": (ctypes.c_double * n)(*(loop.previous if loop.previous is not None else [])),
        "in_fmi3": (ctypes.c_int64 * n)(*[int(t.comp.fmi3_values) for t in inputs]),
        "src_fmi3": (ctypes.c_int64 * n)(*[int(t.src.fmi3_values) for t in inputs]),
    }
    for name, arr in keep.items():
        setattr(spec, name, ctypes.addressof(arr))
    spec.n_bump, spec.n_chain = len(loop.tear_comps), len(loop.chain)
    spec.has_previous = loop.previous is not None
    calls = ([(t.comp, t.comp.function("SetReal")) for t in inputs]
             + [(t.src, t.src.function("GetReal")) for t in inputs]
             + [(t.comp, t.comp.function("GetReal")) for t in inputs]
             + [w for t in loop.chain for w in ((t.src, t.src.function("GetReal")),
                                                   (t.dst, t.dst.function("SetReal")))])
    return StepOp(kind=OP_LOOP, buf=ctypes.addressof(spec)), spec, calls


class Program:
    """One communication step of ``master`` as operations in a C array.

    In order: the extrapolated inputs (read, then set), each component's step
    and its Gauss-Seidel forward copies, then (after ``k := k + 1``) the
    exchange's copies and loops, the observers' time and reads.
    """

    def __init__(self, master, run):
        self._run = run
        ops, calls = [], []           # per operation: its StepOp, (component, function) per call

        def add(op, *who):
            ops.append(op)
            calls.append(who)

        def copy(t):
            add(copy_op(t), (t.src, t.src.function("GetReal")), (t.dst, t.dst.function("SetReal")))

        for held in master._held:                    # extrapolation="linear": at t_k, first
            add(StepOp(kind=OP_READ, fn_a=address(held.get_c), comp_a=held.comp.handle,
                       vr_a=ctypes.addressof(held.vr), n=held.n, buf=ctypes.addressof(held.buf),
                       stride=0, rows=_ONE_PLACE, fmi3=_bits(held.comp)),
                (held.comp, held.comp.function("GetReal")))
        for held in master._held:
            add(StepOp(kind=OP_HOLD_SET, fn_b=address(held.set_c), comp_b=held.comp.handle,
                       vr_b=ctypes.addressof(held.vr), n=held.n, buf=ctypes.addressof(held.buf),
                       version_b=ctypes.addressof(held.comp._version),
                       last=ctypes.addressof(held.has_prev), fmi3=_bits(b=held.comp)),
                (held.comp, held.comp.function("SetReal")))
        steps = [(master.comps[name], []) for name in master.order] if master.algorithm == "jacobi" \
            else master._gs_plan
        for c, forward in steps:                     # Jacobi: no forward copies
            add(StepOp(kind=OP_STEP, fn_a=address(c._do_step), comp_a=c.fmu.component,
                       version_a=ctypes.addressof(c._version), fmi3=int(c.fmi3),   # fmi3DoStep
                       buf=ctypes.addressof(c._last3) if c.fmi3 else None),   # lastSuccessfulTime
                (c, c.function("DoStep")))
            for t in forward:
                copy(t)
        self.n_before = len(ops)
        self.loops = []               # (LoopSpec, the master's loop)
        for kind, item in master.plan:               # the exchange: copies and loops, in order
            if kind == "transfer":
                for t in item:
                    copy(t)
            else:
                op, spec, loop_calls = loop_op(master, item)
                self.loops.append((spec, item))
                add(op, *loop_calls)
        for column in master._time_taps:
            add(StepOp(kind=OP_TIME, buf=column.ctypes.data, stride=column.strides[0],
                       rows=len(column)), (None, "time"))
        for port, rows, base, stride in master._taps:
            add(StepOp(kind=OP_READ, fn_a=address(port._get_c), comp_a=port._c,
                       vr_a=ctypes.addressof(port.vr), n=port.n, buf=base, stride=stride,
                       rows=len(rows), fmi3=_bits(port.comp)),
                (port.comp, port.comp.function("GetReal")))
        self.ops = (StepOp * len(ops))(*ops)
        self.n_ops = len(ops)
        self.calls = calls
        self.out = np.zeros(4, dtype=np.int64)
        self._out = self.out.ctypes.data
        self.watch = Watch()
        self._watch = None
        if master._watch is not None:
            self.set_watch(*master._watch)

    def set_watch(self, limit=None, every=1, origin=0):
        """End a block early where the reads trip a watch (:meth:`~cosim.master.Master.watch`;
        ``limit`` None: no watch)."""
        if limit is None:
            self._watch = None
            return
        self.watch.limit, self.watch.every, self.watch.origin = limit, every, origin
        self.watch.tripped = 0
        self._watch = ctypes.addressof(self.watch)

    def run(self, t0, h, k, n):
        """Steps ``k .. k + n - 1`` on the grid ``t0 + k h``: ``(steps completed,
        Newton iterations, Failure or None)``."""
        out = self.out
        self._run(self.ops, self.n_ops, self.n_before, t0, h, k, n, self._out, self._watch)
        iterations = 0
        for spec, _ in self.loops:
            iterations += spec.iterations
            spec.iterations = 0
        if out[1] < 0:
            return int(out[0]), iterations, None
        i, status = int(out[1]), int(out[3])
        after = int(i >= self.n_before)
        if status in (STEP_TERMINATE, STEP_EARLY):
            comp, _ = self.calls[i][0]
            return int(out[0]), iterations, Failure(after, comp, "fmi3DoStep", 0,
                                                    refused="terminate" if status == STEP_TERMINATE else "early")
        if status >= LOOP_NO_CONVERGENCE:
            spec, loop = next((sp, lp) for sp, lp in self.loops if ctypes.addressof(sp) == self.ops[i].buf)
            failure = Failure(after, loop=loop, iterations=int(spec.last_it),
                              residual=None if status == LOOP_SINGULAR else float(spec.residual))
        else:
            comp, function = self.calls[i][out[2]]
            failure = Failure(after, comp, function, status)
        return int(out[0]), iterations, failure

    def op_calls(self):
        """``(kind, calls)`` per operation (for a loop: its solves)."""
        return [(OP_NAMES[op.kind], op.calls) for op in self.ops]


_library = None


_cdll = None


def step_library():
    """The compiled ``cosim_step.c`` (a ``ctypes.CDLL``; compiled on first use, cached)."""
    global _cdll
    if _cdll is None:
        from .ccompiler import step_library as compiled
        lib = ctypes.CDLL(str(compiled()))
        check_layout(lib)
        _cdll = lib
    return _cdll


def library():
    """``nnhfc_run`` of the compiled ``cosim_step.c`` (compiled on first use, cached).

    Raises
    ------
    cosim.ccompiler.NativeBuildError
        No C compiler, or it failed.
    """
    global _library
    if _library is None:
        lib = step_library()
        fn = lib.nnhfc_run
        fn.restype = None
        fn.argtypes = [ctypes.POINTER(StepOp), ctypes.c_int64, ctypes.c_int64, ctypes.c_double,
                       ctypes.c_double, ctypes.c_int64, ctypes.c_int64, ctypes.c_void_p,
                       ctypes.c_void_p]
        _library = fn
    return _library


def unavailable(master):
    """Why ``master``'s steps must not run in C (``native=False``,
    ``NNHFC_MASTER_NATIVE=0``), or None."""
    if master.native is False:
        return "native=False"
    if switched_off("NNHFC_MASTER_NATIVE"):
        return "NNHFC_MASTER_NATIVE=0"
    return None
