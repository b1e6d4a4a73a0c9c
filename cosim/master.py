"""A co-simulation master for FMI 2.0 co-simulation FMUs, built on fmpy.

It knows FMUs only through fmpy and their modelDescription (it runs the
Reference FMUs as well as this project's), and follows a fixed call order:

``setup()``
    instantiate every FMU, ``fmi2SetupExperiment``.
``initialize()``
    enter initialization mode, apply parameter values (start values of the
    SSP's component-level bindings, then system-level ones, then
    ``settings``), exit initialization mode, and propagate outputs to inputs
    at ``t0`` so the first step starts from consistent inputs.
``step()``
    one communication step from ``t_k = t0 + k h`` to ``t_{k+1}`` (the grid is
    exact: ``t_k`` is computed, never accumulated): Gauss-Seidel (default:
    components whose outputs depend on no input step first, and their new
    outputs feed the later ones; components whose outputs feed nothing last) or Jacobi (all step from the values at
    ``t_k``), then an exchange at ``t_{k+1}``.

An *exchange* resolves every connection in dependency order, so direct
feedthrough is exact at a communication point. Algebraic loops (strongly
connected components of the variable graph) are solved by Newton's method
with a finite-difference Jacobian on a tear set (the loop inputs of the
component with the fewest of them), or, with ``loops="delay"``, broken by
feeding the tear inputs the previous point's values, as naive masters do.

Observers (recording, progress, divergence detection) are called after
``initialize`` and after steps; they are kept apart from the algorithm. An
observer that needs values at every point asks the master to read them for
it (:meth:`Master.tap`); one with a ``stride`` attribute lets that many steps
pass between its ``stepped`` calls.

The steps themselves run in C (``cosim/cosim_step.c``: the same FMI
calls in the same order, on the same buffers and version words as the Python
loop, algebraic loops solved by the same Newton iteration, inputs extrapolated
by the same formula, one C call per block of steps); ``native=False``,
``NNHFC_MASTER_NATIVE=0`` and a machine without a C compiler keep them in
Python (:attr:`Master.native_reason` says why).
"""

from __future__ import annotations

import ctypes
import functools
import math
import numbers
import shutil
import tempfile
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np
from fmpy import extract, read_model_description
from fmpy import platform as fmpy_platform
from fmpy import platform_tuple as fmpy_platform_tuple
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE, fmi2Real, fmi2ValueReference

from ssp.extracted import extracted_once
from ssp.validated import parsed_once, validate_once

from . import native_loop
from .loops import AlgebraicLoopError, newton, no_convergence, singular_jacobian, strongly_connected_components

__all__ = ["Master", "MasterError", "no_variable", "read_description", "named_variables", "DivergenceError",
           "FMUComponent", "ComponentSpec",
           "RealPort", "Transfer", "AlgebraicLoop", "TearRef", "PlanStep", "GaussSeidelStep", "Tap"]

_LABELS = ["OK", "WARNING", "DISCARD", "ERROR", "FATAL", "PENDING"]


def _wrap(address):
    """An address as the C loop's ``void *`` takes it (modulo 2**64: a window's row 0 of a
    late point is "before" the buffer, and the loop's ``buf + k * stride`` wraps back)."""
    return address % 2 ** 64


def no_variable(comp, name, known) -> str:
    """``ctrl has no variable 'Kff' (did you mean 'Kf'?)``: the one wording of an unknown
    name, for the master (``nnhfc run``) and the scenarios (``nnhfc reference``) alike;
    ``known`` are the names to suggest from (an element's array too: ``m`` for ``m[1]``)."""
    import difflib
    names = set(known) | {n.split("[", 1)[0] for n in known}
    close = difflib.get_close_matches(name, sorted(names), n=1, cutoff=0.6)
    return f"{comp} has no variable {name!r}" + (f" (did you mean {close[0]!r}?)" if close else "")


def _unprefixed(message, name):
    """An FMU's ``message`` without a leading ``name:`` (the instance name the master's own
    line starts with already: ``plant: fmi2ExitInitializationMode ... failed (ERROR):
    plant.m[1] = -1.0: must be > 0``, not ``... (ERROR): plant: plant.m[1] ...``)."""
    prefix = f"{name}:"
    return message[len(prefix):].lstrip() if message.startswith(prefix) else message


def _label(status):
    """An fmi2Status's name (the number itself if it is none)."""
    return _LABELS[status] if 0 <= status < len(_LABELS) else status


class MasterError(RuntimeError):
    """A co-simulation that cannot go on (the message says where and why)."""


class DivergenceError(MasterError):
    """Signals became non-finite or exploded: ``time`` (s), ``signal`` and ``value`` say
    where it first showed (None where unknown)."""

    def __init__(self, message, time=None, signal=None, value=None):
        super().__init__(message)
        self.time, self.signal, self.value = time, signal, value


class StepRefused(MasterError):
    """An FMI 3.0 step that asked to terminate or returned early (the message says which)."""

    def __init__(self, comp, text):
        super().__init__(f"{comp.name}: {text}")


class SetupError(MasterError):
    """The system cannot start: an FMU that cannot be loaded, a setting it refuses, an
    initialization that fails. Raised before the first step, so it says nothing about
    the step size (a sweep reports it instead of counting the step unstable)."""


@dataclass
class ComponentSpec:
    """What the master needs to know of one component: its name, its FMU and, from an
    SSD, its declared connectors (``{name: kind}``), checked against the FMU."""

    name: str
    path: str
    connectors: dict | None = None


def _raw(fmu, name):
    """fmpy's ctypes function ``name`` of an FMU (argument types set, no status check)."""
    return fmu._functions[name]


class TearRef(NamedTuple):
    """A tear input of an algebraic loop by value reference: the input ``vr`` of component
    ``comp``, fed by the output ``source_vr`` of component ``source``."""

    comp: str
    vr: int
    source: str
    source_vr: int


@dataclass
class AlgebraicLoop:
    """One algebraic loop of the system (a strongly connected component of the variable
    graph), as the master solves it at every communication point (:meth:`Master._solve_loop`)
    and the C loop's ``OP_LOOP`` mirrors it (:func:`cosim.native_loop.loop_op`)."""

    name: str                     #: its inputs, ``"ctrl.lambda[1], plant.tau[1]"``
    tear: list                    #: the tear inputs, ``[(component, input)]``
    tear_refs: list               #: the same as :class:`TearRef`
    tear_comps: list              #: the components whose inputs are torn (their versions bumped)
    chain: list                   #: the copies from the tear inputs to their sources (Transfers)
    previous: object = None       #: ``loops="delay"``: the map at the previous point
    inputs: list = field(default_factory=list)   #: the tear inputs' _TearInput, once instantiated

    def __getitem__(self, key):
        """``loop["name"]``, ``loop["tear"]``: the attribute (for callers of the dicts this
        replaced; use the attributes)."""
        return getattr(self, key)


class PlanStep(NamedTuple):
    """One action of an exchange, in dependency order: ``kind`` ``"transfer"`` (``item``: a
    list of :class:`Transfer`) or ``"loop"`` (``item``: an :class:`AlgebraicLoop`)."""

    kind: str
    item: object


class GaussSeidelStep(NamedTuple):
    """A component's step under Gauss-Seidel, and the copies of its new outputs to the
    components that step after it."""

    comp: object
    forward: list


class Tap(NamedTuple):
    """A read of :meth:`Master.tap`: ``port`` into ``rows``, the row of point ``k`` at the
    address ``base + k * stride`` (``base`` taken modulo 2**64)."""

    port: object
    rows: object
    base: int
    stride: int


class CallFailed(Exception):
    """An FMI call of the master's own loop returned a status above fmi2Warning."""

    def __init__(self, comp, function, status):
        super().__init__(f"{comp.name}: {function} returned {status}")
        self.comp, self.function, self.status = comp, function, status


def _ok(status, comp, function):
    """Raise :class:`CallFailed` for a status above fmi2Warning of ``comp``'s ``function``."""
    if status > 1:
        raise CallFailed(comp, function, status)


def _settable(v):
    """Whether FMI 2 lets a master set ``v`` before or during initialization: not a
    constant, and a parameter or input, or a variable with an exact or approximate
    start value."""
    return v.variability != "constant" and (v.causality in ("parameter", "input")
                                            or v.initial in ("exact", "approx"))


def _whole(value):
    """``value`` (a number or its text) as an int; a ValueError for a fraction."""
    if isinstance(value, (bool, int)):
        return int(value)
    x = float(value)
    if not x.is_integer():
        raise ValueError(f"not an integer: {value!r}")
    return int(x)


def _integer(value):
    """``value`` (a number or its text) as an int; a ValueError for a fraction or
    a value outside fmi2Integer's 32 bits (ctypes would wrap it silently)."""
    i = _whole(value)
    if not -2**31 <= i < 2**31:
        raise ValueError(f"outside fmi2Integer's range [-2^31, 2^31): {value!r}")
    return i


#: the words a Boolean is given in, any case: an SSV's and FMI's true/false, and the
#: command line's 1/yes/on and 0/no/off (the engine's own copy of the core's
#: ``plant_models.parameters.parse_value`` words: the engine imports no numerics;
#: tests/test_master.py holds the two equal)
BOOLEAN_WORDS = {"1": True, "true": True, "yes": True, "on": True,
                 "0": False, "false": False, "no": False, "off": False}


def _boolean(value):
    """``value`` (a bool, or one of :data:`BOOLEAN_WORDS`) as a bool; a ValueError naming it."""
    if isinstance(value, bool):
        return value
    word = BOOLEAN_WORDS.get(str(value).strip().lower())
    if word is None:
        raise ValueError(f"expected a Boolean, got {str(value)!r}")
    return word


#: a declared type -> (the fmi2Set function's type, the conversion of a number or its text)
_SETTERS = {"Real": ("Real", float), "Integer": ("Integer", _integer), "Enumeration": ("Integer", _integer),
            "Boolean": ("Boolean", _boolean)}

#: fmi2GetReal with the value array as a plain address (see RealPort.read_to)
_GET_TO = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_size_t,
                           ctypes.c_void_p)
#: fmi3GetFloat64 likewise (its fifth argument: the number of values)
_GET3_TO = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_size_t,
                            ctypes.c_void_p, ctypes.c_size_t)

#: the variable types a connection may join (FMI 2.0's Real, FMI 3.0's Float64)
REAL_TYPES = ("Real", "Float64")


def _scalar_values(fn):
    """An FMI 3.0 ``fmi3Get/SetFloat64`` called as FMI 2.0's ``fmi2Get/SetReal`` (instance,
    value references, their number, values): scalar variables, one value each."""
    def call(c, vr, n, values):
        return fn(c, vr, n, values, n)
    return call


def _unsigned(bits):
    def convert(value):
        i = _whole(value)
        if not 0 <= i < 2 ** bits:
            raise ValueError(f"outside UInt{bits}'s range [0, 2^{bits}): {value!r}")
        return i
    return convert


def _signed(bits):
    def convert(value):
        i = _whole(value)
        if not -2 ** (bits - 1) <= i < 2 ** (bits - 1):
            raise ValueError(f"outside Int{bits}'s range [-2^{bits - 1}, 2^{bits - 1}): {value!r}")
        return i
    return convert


#: the same for FMI 3.0 (its enumerations are Int64)
_SETTERS3 = {"Float64": ("Float64", float), "Float32": ("Float32", float),
             "Int8": ("Int8", _signed(8)), "Int16": ("Int16", _signed(16)), "Int32": ("Int32", _signed(32)),
             "Int64": ("Int64", _signed(64)), "UInt8": ("UInt8", _unsigned(8)),
             "UInt16": ("UInt16", _unsigned(16)), "UInt32": ("UInt32", _unsigned(32)),
             "UInt64": ("UInt64", _unsigned(64)), "Enumeration": ("Int64", _signed(64)),
             "Boolean": ("Boolean", _boolean), "String": ("String", str)}


def _dimension(d) -> int:
    """The size a ``Dimension`` gives: its ``start``, or its structural parameter's."""
    value = d.start if d.start is not None else (d.variable.start if d.variable is not None else None)
    if value is None:
        raise MasterError(f"a Dimension without start or structural parameter ({d})")
    return int(value)


def read_description(path):
    """fmpy's model description of the FMU at ``path``, validated against the FMI schema
    as fmpy does, once per content (:func:`ssp.validated.validate_once`: the XSDs cost
    2–4 ms to load for every FMU of every process; the markers are kept in the user's
    cache), and parsed once per content (:func:`ssp.validated.parsed_once`: fmpy's objects
    kept in that cache too). Raises what fmpy's ``read_model_description`` raises."""
    import zipfile
    with zipfile.ZipFile(path) as z:
        xml = z.read("modelDescription.xml")

    def parse():
        read = []
        validate_once(xml, "modelDescription", lambda: read.append(read_model_description(path)))
        return read[0] if read else read_model_description(path, validate=False)
    return parsed_once(xml, "fmpy.read_model_description", parse)


def named_variables(md) -> dict:
    """The variables of the model description ``md`` by the names the master uses: an FMI
    3.0 Float64 array element by element (``q[1]``, ``W[2,1]``; see :class:`_Elements`)."""
    variables = list(md.modelVariables)
    table = _element_table(variables) if str(md.fmiVersion).startswith("3") else None
    return {v.name: v for v in (table.variables if table is not None else variables)}


def _element_table(variables):
    """The :class:`_Elements` of an FMI 3.0 FMU's variables, or None if no Float64
    variable of it is an array."""
    if not any(v.type == "Float64" and v.dimensions for v in variables):
        return None
    return _Elements(variables)


class _Elements:
    """An FMI 3.0 FMU's Float64 variables one element at a time: element ``e`` (the
    master's value reference) is value ``index[e]`` of the array ``vr[e]``. The elements
    are named ``x[i]`` and ``x[i,j]`` (1-based, row-major: FMI 3.0's serialization order),
    as the FMI 2.0 FMUs name their scalars, so one SSD serves both versions.

    ``nnhfc_elements_get``/``_set`` of ``cosim_step.c`` do the calls, in both of the
    master's loops: whole arrays in one ``fmi3GetFloat64``/``fmi3SetFloat64``, a single
    element through its array (see there)."""

    def __init__(self, variables):
        import copy
        self.variables, self.of = [], {}
        vr, index, size = [], [], []
        for v in variables:
            if v.type != "Float64" or v.causality == "independent":
                self.variables.append(v)
                continue
            shape = [_dimension(d) for d in v.dimensions]
            n = int(np.prod(shape)) if shape else 1
            starts = str(v.start).split() if v.start is not None else None
            if starts is not None and len(starts) != n:
                raise MasterError(f"{v.name}: {len(starts)} start values for {n} elements")
            names = ([f"{v.name}[{','.join(str(k + 1) for k in i)}]" for i in np.ndindex(*shape)]
                     if shape else [v.name])
            self.of[v.name] = names
            for k, name in enumerate(names):
                e = copy.copy(v)
                e.name, e.valueReference, e.dimensions = name, len(vr), []
                e.start = starts[k] if starts is not None else None
                self.variables.append(e)
                vr.append(v.valueReference)
                index.append(k)
                size.append(n)
        self.n = len(vr)
        self._vr = (ctypes.c_uint * self.n)(*vr)
        self._index = (ctypes.c_int64 * self.n)(*index)
        self._size = (ctypes.c_int64 * self.n)(*size)
        self._scratch = (ctypes.c_double * max(size))()
        self._vrs = (ctypes.c_uint * self.n)()
        self.struct = native_loop.ElementsStruct(
            n=self.n, vr=ctypes.addressof(self._vr), index=ctypes.addressof(self._index),
            size=ctypes.addressof(self._size), scratch=ctypes.addressof(self._scratch),
            vrs=ctypes.addressof(self._vrs))
        self.address = ctypes.addressof(self.struct)

    def attach(self, instance, get, set_):
        """Address the instance ``instance`` through its raw ``fmi3GetFloat64``/``fmi3SetFloat64``."""
        self.struct.instance = instance
        self.struct.get = ctypes.cast(get, ctypes.c_void_p).value
        self.struct.set = ctypes.cast(set_, ctypes.c_void_p).value
        self._keep = (get, set_)

    @staticmethod
    def function(what):
        """``nnhfc_elements_get`` (``GetReal``) or ``_set`` (``SetReal``), with fmi2GetReal's
        signature (the instance: :attr:`address`)."""
        return _elements_functions()[what]

    def get(self, vrs, comp):
        """The values of elements ``vrs`` (a list), or MasterError with the FMU's message."""
        n = len(vrs)
        out = (ctypes.c_double * n)()
        _ok(self.function("GetReal")(self.address, (ctypes.c_uint * n)(*vrs), n, out), comp,
            "fmi3GetFloat64")
        return list(out)

    def set(self, vrs, values):
        """Set elements ``vrs`` to ``values``; the status of the FMU's calls."""
        n = len(vrs)
        return self.function("SetReal")(self.address, (ctypes.c_uint * n)(*vrs), n,
                                        (ctypes.c_double * n)(*values))


@functools.cache
def _elements_functions():
    """``{"GetReal": nnhfc_elements_get, "SetReal": nnhfc_elements_set}`` of the compiled
    ``cosim_step.c``, their signatures set once."""
    from .ccompiler import NativeBuildError
    from .native_loop import LayoutError, step_library
    try:
        lib = step_library()
    except (NativeBuildError, LayoutError) as exc:
        raise MasterError(f"FMI 3.0 arrays need the master's C library: {exc}") from None
    out = {"GetReal": lib.nnhfc_elements_get, "SetReal": lib.nnhfc_elements_set}
    for fn in out.values():
        fn.restype = ctypes.c_int
        fn.argtypes = [ctypes.c_void_p, ctypes.POINTER(ctypes.c_uint), ctypes.c_size_t,
                       ctypes.POINTER(ctypes.c_double)]
    return out


class RealPort:
    """A fixed list of Real variables of one instantiated component, read with one
    raw ``fmi2GetReal`` into a buffer built once; :attr:`values` is a numpy view
    of that buffer (valid until the next :meth:`read`)."""

    def __init__(self, comp, vrs):
        self.comp = comp
        n = len(vrs)
        self.n = n
        self._n = ctypes.c_size_t(n)          # converted once (ctypes converts ints per call)
        self.vr = (fmi2ValueReference * n)(*vrs)
        self.buf = (fmi2Real * n)()
        self.values = np.frombuffer(self.buf, dtype=np.float64)
        self._get = comp.raw("GetReal")
        self._get_c = comp.raw_c("GetReal")           # for the C loop
        self._name = comp.function("GetReal")
        if comp.fmi3_values:
            to = _GET3_TO(ctypes.cast(self._get_c, ctypes.c_void_p).value)
            self._get_to = _scalar_values(to)
        else:
            self._get_to = _GET_TO(ctypes.cast(self._get_c, ctypes.c_void_p).value)
        self._c = comp.handle

    def read(self):
        _ok(self._get(self._c, self.vr, self._n, self.buf), self.comp, self._name)
        return self.values

    def read_to(self, address):
        """Read into ``n`` doubles at ``address`` (a numpy array's memory: no copy)."""
        _ok(self._get_to(self._c, self.vr, self._n, address), self.comp, self._name)


class Transfer:
    """Copy outputs of one component to inputs of another: one raw ``fmi2GetReal``
    and one raw ``fmi2SetReal`` through one buffer (the master's hot path).

    Skipped when the source's :attr:`FMUComponent.version` is the one of the
    last copy: the source has neither stepped nor had an input set since, so
    its outputs are the values already copied. The version words are C
    integers that the C loop (``cosim_step.c``) reads and writes as well.
    """

    def __init__(self, src, svr, dst, dvr):
        self.src, self.dst = src, dst
        self.port = RealPort(src, svr)
        self._dvr = (fmi2ValueReference * len(dvr))(*dvr)
        self._set = dst.raw("SetReal")
        self._set_c = dst.raw_c("SetReal")
        self._set_name = dst.function("SetReal")
        self._dc = dst.handle
        self._last = ctypes.c_int64(-1)   # the source's version at the last copy

    def __call__(self):
        src, last = self.src, self._last
        if src._version.value == last.value:
            return
        p = self.port
        p.read()
        _ok(self._set(self._dc, self._dvr, p._n, p.buf), self.dst, self._set_name)
        last.value = src._version.value
        self.dst._version.value += 1


class _TearInput:
    """One tear input of an algebraic loop: its component, its source, the raw
    functions and one-value buffers the loop map calls them with."""

    def __init__(self, comp, vr, src, svr):
        self.comp, self.src = comp, src
        self.vr = (fmi2ValueReference * 1)(vr)
        self.svr = (fmi2ValueReference * 1)(svr)
        self.val = (fmi2Real * 1)()
        self.set, self.get = comp.raw("SetReal"), comp.raw("GetReal")
        self.src_get = src.raw("GetReal")
        self.set_c, self.get_c, self.src_get_c = comp.raw_c("SetReal"), comp.raw_c("GetReal"), src.raw_c("GetReal")


class _HeldInputs:
    """The connected inputs of one component under linear extrapolation: their
    value references, and one buffer of ``3 n`` doubles, the values read now, at
    the previous step and the ones set (shared with the C loop)."""

    def __init__(self, comp, vrs):
        n = len(vrs)
        self.comp, self.n, self._n = comp, n, ctypes.c_size_t(n)
        self.vr = (fmi2ValueReference * n)(*vrs)
        self.buf = (fmi2Real * (3 * n))()
        self.now = (fmi2Real * n).from_buffer(self.buf)
        self.value = (fmi2Real * n).from_buffer(self.buf, 16 * n)
        a = np.frombuffer(self.buf, dtype=np.float64)
        self.arrays = (a[:n], a[n:2 * n], a[2 * n:])
        self.has_prev = ctypes.c_int64(0)
        self.get, self.set = comp.raw("GetReal"), comp.raw("SetReal")
        self.get_c, self.set_c = comp.raw_c("GetReal"), comp.raw_c("SetReal")


def _needed(name):
    """Whether an instance needs the archive member ``name``: its model description, its
    resources and the binaries of this platform (FMI 2.0's and FMI 3.0's folder names),
    not its sources, documentation or other platforms' binaries."""
    return name == "modelDescription.xml" or name.startswith(_NEEDED_FOLDERS)


_NEEDED_FOLDERS = ("resources/", f"binaries/{fmpy_platform}/", f"binaries/{fmpy_platform_tuple}/")


@functools.cache
def _bound_once(version):
    """fmpy's ``FMU2Slave`` (``version`` 2) or ``FMU3Slave`` (3), binding an instance's C
    functions from the signatures its class read for the first instance of the process.

    fmpy's ``_loadFunctions`` reads the signature of each of the class's 30-odd Python
    methods with ``inspect`` for every instance (1.5-3 ms an FMU); the ctypes attributes it
    sets are the same for every library, so later instances of the class take them from
    the first one's. Where fmpy has no ``_loadFunctions`` (or its functions lack those
    attributes) fmpy's own binding runs for every instance."""
    if version == 3:
        from fmpy.fmi3 import FMU3Slave as base
    else:
        base = FMU2Slave
    if not callable(getattr(base, "_loadFunctions", None)):
        return base

    class Bound(base):
        #: [(name, symbol, argnames, argtypes, restype)] of the first instance's functions
        signatures = None

        def _loadFunctions(self):
            table = Bound.signatures
            if table is None:
                super()._loadFunctions()
                functions = getattr(self, "_functions", None)
                if isinstance(functions, dict) and all(
                        hasattr(f, a) for f in functions.values() for a in ("__name__", "argnames", "argtypes")):
                    Bound.signatures = [(name, f.__name__, f.argnames, f.argtypes, f.restype)
                                        for name, f in functions.items()]
                return
            for name, symbol, argnames, argtypes, restype in table:
                f = getattr(self.dll, symbol)
                f.argnames, f.argtypes, f.restype = argnames, argtypes, restype
                self._functions[name] = f

    Bound.__name__ = Bound.__qualname__ = base.__name__      # fmpy picks its prefix by the name
    return Bound


class _Extractions:
    """Each distinct FMU of the process extracted once, for all its instances (a system of
    many components of one FMU extracted a copy per component: 10,000 copies, 6 GB).
    Only what an instance uses is extracted (:func:`_needed`: the project's FMUs carry a
    Windows binary and their sources too).

    The folder is the user's cache's (:func:`ssp.extracted.extracted_once`: one per
    content, kept between processes, read and never written), or, with that cache
    switched off or unwritable, a temporary folder removed when the FMU's last instance
    is freed."""

    def __init__(self):
        self._dirs = {}                  # resolved path -> [folder, instances, removed at the end]

    def acquire(self, path):
        key = str(Path(path).resolve())
        entry = self._dirs.get(key)
        if entry is None or not Path(entry[0]).is_dir():
            def unpack(archive, folder):
                extract(str(archive), unzipdir=str(folder), include=_needed)

            cached = extracted_once(key, f"fmu {fmpy_platform} {fmpy_platform_tuple}", unpack)
            if cached is not None:
                folder = str(cached)
            else:
                folder = tempfile.mkdtemp(prefix="nnhfc_fmu_")
                try:
                    unpack(key, folder)
                except BaseException:            # an interrupt or a bad archive leaves nothing behind
                    shutil.rmtree(folder, ignore_errors=True)
                    raise
            # a folder removed behind our back: extracted again, and the instances that
            # still hold the old one keep counting (each releases once)
            entry = self._dirs[key] = [folder, entry[1] if entry is not None else 0, cached is None]
        entry[1] += 1
        return entry[0]

    def release(self, path):
        key = str(Path(path).resolve())
        entry = self._dirs.get(key)
        if entry is None:
            return
        entry[1] -= 1
        if entry[1] <= 0:
            del self._dirs[key]
            if entry[2]:
                shutil.rmtree(entry[0], ignore_errors=True)

    def folders(self):
        return [entry[0] for entry in self._dirs.values()]


EXTRACTIONS = _Extractions()


class InstancePool:
    """FMU instances kept between runs of one process: a :class:`Master` given a pool takes
    its components from it (reset, not reloaded) and gives them back at the end.

    A component given back is reset with ``fmi2Reset`` (the FMI 2.0 way back to the
    state after ``fmi2Instantiate``: the project's binary makes a fresh slave object),
    and kept only if that returns fmi2OK; anything else frees it, so a run that failed
    never hands a broken instance to the next. Instances are keyed by component name and
    FMU file (its resolved path, size and modification time). Thread-safe: an instance
    is in one master at a time.
    """

    def __init__(self, limit=8):
        import threading
        self.limit = limit
        self._idle = {}               # key -> [FMUComponent]
        self._lock = threading.Lock()
        self.loaded = 0               # instances created
        self.reused = 0               # instances handed out again

    @staticmethod
    def _key(name, path):
        p = Path(path).resolve()
        st = p.stat()
        return (name, str(p), st.st_size, st.st_mtime_ns)

    def take(self, spec):
        """A reset instance of ``spec`` (a :class:`ComponentSpec`), or a new one."""
        key = self._key(spec.name, spec.path)
        with self._lock:
            idle = self._idle.get(key)
            comp = idle.pop() if idle else None
        if comp is not None:
            self.reused += 1
            return comp
        comp = FMUComponent(spec.name, spec.path, spec.connectors)
        comp.pool_key = key
        self.loaded += 1
        return comp

    def give(self, comp):
        """Reset ``comp`` and keep it, or free it when it cannot be reset (or the pool is full)."""
        key = getattr(comp, "pool_key", None)
        ok = key is not None and comp.fmu.component is not None and comp.fmu.component != 0
        if ok:
            try:
                ok = comp.fmu.reset() in (0, None)
            except Exception:  # noqa: BLE001 - a failed reset: free it
                ok = False
        with self._lock:
            idle = self._idle.setdefault(key, []) if ok else None
            if ok and len(idle) < self.limit:
                comp.messages.clear()
                comp.version = 0
                idle.append(comp)
                return
        comp.free()

    def close(self):
        """Free every idle instance (their extracted FMUs are removed with the last one)."""
        with self._lock:
            idle = [c for comps in self._idle.values() for c in comps]
            self._idle.clear()
        for comp in idle:
            comp.free()


class FMUComponent:
    """One FMU instance, addressed by variable name."""

    def __init__(self, name, path, connectors=None):
        self.name = name
        self.path = str(path)
        try:
            self.md = read_description(self.path)
        except Exception as exc:  # noqa: BLE001 - fmpy raises zipfile's, lxml's and its own
            raise MasterError(f"{name}: {Path(self.path).name} is not a readable FMU "
                              f"({type(exc).__name__}: {exc})") from None
        if self.md.coSimulation is None:
            raise MasterError(f"{name}: {path} is not a co-simulation FMU")
        self.fmi3 = str(self.md.fmiVersion).startswith("3")
        variables = list(self.md.modelVariables)
        # FMI 3.0 Float64 arrays: one variable per element (q[1], W[2,1]; see _Elements)
        self.elements = _element_table(variables) if self.fmi3 else None
        of = {}                       # variable name -> the names of its elements
        if self.elements is not None:
            variables, of = self.elements.variables, self.elements.of
        self.vars = {v.name: v for v in variables}
        self.inputs = [v.name for v in variables if v.causality == "input"]
        self.outputs = [v.name for v in variables if v.causality == "output"]
        all_inputs = set(self.inputs)
        self.depends = {}
        for u in self.md.outputs:
            deps = u.dependencies
            depends = (all_inputs if deps is None
                       else {e for d in deps if d.causality == "input" for e in of.get(d.name, [d.name])})
            for e in of.get(u.variable.name, [u.variable.name]):
                self.depends[e] = depends
        for o in self.outputs:
            self.depends.setdefault(o, all_inputs)
        for connector, kind in (connectors or {}).items():
            v = self.vars.get(connector)
            if v is None:
                raise MasterError(f"{name}: the SSD's connector {connector!r} ({kind}) is no variable of "
                                  f"{Path(self.path).name}")
            if kind in ("input", "output", "parameter", "calculatedParameter") and v.causality != kind:
                raise MasterError(f"{name}: the SSD declares {connector!r} {kind}, but {Path(self.path).name}"
                                  f" has it {v.causality}")
        self.messages = []            # (status, text) of the FMU's last 50 log calls
        self._version = ctypes.c_int64(0)
        #: True if fmi3GetFloat64/fmi3SetFloat64 are called directly (scalar variables);
        #: an FMU with arrays is reached through its _Elements, with FMI 2.0's signature
        self.fmi3_values = self.fmi3 and self.elements is None
        self._logger = fmi2CallbackLoggerTYPE(self._log)
        try:
            self.unzip = EXTRACTIONS.acquire(self.path)
        except Exception as exc:  # noqa: BLE001 - fmpy refuses unsafe paths; zipfile, a full disk
            raise MasterError(f"{name}: {Path(self.path).name} cannot be extracted ({exc})") from None
        try:
            cls = _bound_once(3 if self.fmi3 else 2)
            self.fmu = cls(guid=self.md.guid, unzipDirectory=self.unzip,
                           modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=name)
        except Exception as exc:  # noqa: BLE001 - no binary for this platform, a missing symbol
            EXTRACTIONS.release(self.path)
            raise MasterError(f"{name}: cannot load {Path(self.path).name}'s binary ({exc})") from None

    @property
    def version(self):
        """Bumped by every step and every input set through the master: outputs
        read at an unchanged version are still current (see :class:`Transfer`)."""
        return self._version.value

    @version.setter
    def version(self, value):
        self._version.value = value

    def _log(self, env, instance, status, category, message):
        text = message.decode("utf-8", "replace") if message else ""
        self.messages.append((status, text))
        del self.messages[:-50]

    def _log3(self, env, status, category, message):
        self._log(env, None, status, category, message)

    def function(self, what):
        """The FMI function's name for ``what`` (``GetReal`` -> ``fmi3GetFloat64`` in FMI 3.0)."""
        if self.fmi3:
            return {"GetReal": "fmi3GetFloat64", "SetReal": "fmi3SetFloat64"}.get(what, "fmi3" + what)
        return "fmi2" + what

    @property
    def handle(self):
        """The instance argument of :meth:`raw` and :meth:`raw_c`'s ``GetReal``/``SetReal``:
        the FMU's instance, or the address of its :class:`_Elements`."""
        return self.elements.address if self.elements is not None else self.fmu.component

    def raw(self, what):
        """``GetReal``/``SetReal`` as a raw call of FMI 2.0's signature (instance
        :attr:`handle`, value references, their number, values) for this FMU's version."""
        if self.elements is not None and what in ("GetReal", "SetReal"):
            return self.elements.function(what)
        fn = _raw(self.fmu, self.function(what))
        return _scalar_values(fn) if self.fmi3_values else fn

    def raw_c(self, what):
        """The function the C loop calls for ``what`` (``DoStep``, ``GetReal``, ``SetReal``):
        the FMU's own, with its version's signature (``fmi3`` bits of the ops say which; see
        :attr:`fmi3_values`), or for an FMU with arrays its :class:`_Elements`' (FMI 2.0's)."""
        if self.elements is not None and what in ("GetReal", "SetReal"):
            return self.elements.function(what)
        return _raw(self.fmu, self.function(what))

    def last_message(self):
        for status, text in reversed(self.messages):
            if status >= 2:
                return text
        return self.messages[-1][1] if self.messages else ""

    def vr(self, name):
        try:
            return self.vars[name].valueReference
        except KeyError:
            raise MasterError(f"{self.name} has no variable {name!r}") from None

    def instantiate(self):
        if self.fmi3:
            try:
                self.fmu.instantiate(loggingOn=True, logMessage=self._log3)
            except Exception:  # noqa: BLE001 - fmpy: "Failed to instantiate FMU"
                msg = self.last_message()
                raise MasterError(f"{self.name}: fmi3InstantiateCoSimulation failed"
                                  + (f": {msg}" if msg else "")) from None
            self._do_step = _raw(self.fmu, "fmi3DoStep")
            if self.elements is not None:
                self.elements.attach(self.fmu.component, _raw(self.fmu, "fmi3GetFloat64"),
                                     _raw(self.fmu, "fmi3SetFloat64"))
            self._flags3 = [ctypes.c_bool(), ctypes.c_bool(), ctypes.c_bool()]
            self._last3 = ctypes.c_double()
            self._step_args3 = [ctypes.c_bool(True)] + [ctypes.byref(f) for f in self._flags3] + [
                ctypes.byref(self._last3)]
            return
        self._callbacks = fmi2CallbackFunctions()
        self._callbacks.logger = self._logger
        from fmpy.fmi2 import defaultCallbacks
        self._callbacks.allocateMemory = defaultCallbacks.allocateMemory
        self._callbacks.freeMemory = defaultCallbacks.freeMemory
        try:
            self.fmu.instantiate(callbacks=self._callbacks, loggingOn=True)
        except Exception:  # noqa: BLE001 - fmpy: "Failed to instantiate FMU"
            msg = self.last_message()
            raise MasterError(f"{self.name}: fmi2Instantiate failed" + (f": {msg}" if msg else "")) from None
        self._do_step = _raw(self.fmu, "fmi2DoStep")

    def do_step(self, t, h):
        """``fmi2DoStep`` through the raw function (fmpy's wrapper costs more than the call).

        FMI 3.0: ``fmi3DoStep`` with ``noSetFMUStatePriorToCurrentPoint``; an FMU that
        asks to terminate, or returns early (the master does not allow it), fails the step
        with the reason."""
        self._version.value += 1
        if not self.fmi3:
            _ok(self._do_step(self.fmu.component, t, h, 1), self, "fmi2DoStep")
            return
        _ok(self._do_step(self.fmu.component, t, h, *self._step_args3), self, "fmi3DoStep")
        _, terminate, early = (f.value for f in self._flags3)
        if terminate or early:
            raise self.refusal("terminate" if terminate else "early", t)

    def refusal(self, kind, t):
        """The :class:`StepRefused` of an FMI 3.0 step from ``t`` that asked to ``terminate``
        or returned ``early`` (either loop)."""
        last = self._last3.value
        if kind == "terminate":
            return StepRefused(self, f"fmi3DoStep at t = {t:.6g}: the FMU asks to terminate the "
                                     f"simulation (lastSuccessfulTime = {last:.6g})")
        return StepRefused(self, f"fmi3DoStep at t = {t:.6g}: returned early at {last:.6g} "
                                 "(earlyReturnAllowed is false)")

    def setup_experiment(self, t0, stop):
        """FMI 2.0's ``fmi2SetupExperiment``; FMI 3.0 takes the times at initialization."""
        self._times = (t0, stop)
        if not self.fmi3:
            return self.fmu.setupExperiment(None, t0, stop)

    def enter_initialization_mode(self):
        if self.fmi3:
            t0, stop = self._times
            return self.fmu.enterInitializationMode(None, t0, stop)
        return self.fmu.enterInitializationMode()

    def set_value(self, name, value):
        """Set a variable from a number or text, by its declared type.

        An unindexed name of an array (``a`` for ``a[1]``, ``a[2]``) sets every element.

        Raises
        ------
        MasterError
            In one line naming ``comp.name`` and the value: no such variable, one
            that cannot be set (a constant, a calculated or output variable), a
            value that is not of the variable's type, or the FMU's refusal with
            its logged message.
        """
        v = self.vars.get(name)
        if v is None:
            elements = [n for n in self.vars if n.startswith(name + "[")]
            if not elements:
                raise MasterError(no_variable(self.name, name, [
                    n for n, w in self.vars.items() if w.causality == "parameter"]))
            for n in elements:
                self.set_value(n, value)
            return
        where = f"{self.name}.{name} = {value!r}"
        if not _settable(v):
            what = (f"a constant ({v.start})" if v.variability == "constant"
                    else f"{'an' if v.causality[0] in 'aeiou' else 'a'} {v.causality} variable"
                         f" (initial {v.initial or 'calculated'})")
            raise MasterError(f"{where}: cannot be set, it is {what}")
        if self.fmi3 and getattr(v, "dimensions", None):
            raise MasterError(f"{where}: an array variable of {v.type} (the master sets Float64 "
                              "arrays element by element, others not)")
        kind, convert = (_SETTERS3 if self.fmi3 else _SETTERS).get(v.type, ("String", str))
        self.version += 1
        try:
            x = convert(value)
        except (TypeError, ValueError) as exc:
            raise MasterError(f"{where}: {exc}") from None
        try:
            if self.elements is not None and v.type == "Float64":
                status = self.elements.set([v.valueReference], [x])
                if status > 1:
                    raise FMICallException("fmi3SetFloat64", status)
                return
            getattr(self.fmu, f"set{kind}")([v.valueReference], [x])
        except FMICallException as exc:
            msg = self.last_message()
            raise MasterError(f"{where}: {'fmi3' if self.fmi3 else 'fmi2'}Set{kind} failed ({_label(exc.status)})"
                              + (f": {msg}" if msg else "")) from None

    def free(self):
        """Free the instance (or only unload the binary, if it was never instantiated)
        and remove the extracted FMU."""
        try:
            if self.fmu.component:
                self.fmu.freeInstance()
            else:
                self.fmu.freeLibrary()
        finally:
            EXTRACTIONS.release(self.path)


class Master:
    """Fixed-step co-simulation of FMUs connected output -> input.

    Parameters
    ----------
    components : list of ComponentSpec
    connections : list of (src_component, src_output, dst_component, dst_input)
    step : float
        Communication step ``h``.
    start, stop : float
    parameters : list of (component, name, value)
        Applied in order during initialization (later ones win).
    algorithm : {"gauss-seidel", "jacobi"}
    loops : {"solve", "delay"}
    extrapolation : {"zoh", "linear"}
        ``linear`` holds, over each step, the midpoint of the linear
        extrapolation of every input from its last two communication values
        (pythonfmu FMUs cannot interpolate inputs).
    tol, maxiter : float, int
        Newton tolerance and iteration limit for algebraic loops.
    observers : list
        Objects with ``started(master)``, ``stepped(master)``, ``finished(master)``
        and, optionally, ``failing(master)`` (before a failed FMU call is reported)
        and ``stride`` (the most steps that may pass between two ``stepped``
        calls; 1 if absent, None for any number).
    native : bool or None
        Run the steps in C (``cosim_step.c``): None (default) where possible and
        ``NNHFC_MASTER_NATIVE`` is not ``0``; False never. Same calls, same results.
    """

    #: the most steps run in one block (between two checks for observers and Ctrl-C)
    max_block = 1000

    def __init__(self, components, connections, step, start=0.0, stop=1.0, parameters=(),
                 algorithm="gauss-seidel", loops="solve", extrapolation="zoh", tol=1e-10,
                 maxiter=20, observers=(), native=None, instances=None):
        if not (step > 0 and math.isfinite(step)):
            raise MasterError(f"step = {step!r}: must be > 0")
        if not (math.isfinite(start) and math.isfinite(stop)):
            raise MasterError(f"start = {start!r}, stop = {stop!r}: must be finite")
        if not (stop > start):
            raise MasterError(f"stop = {stop!r}: must be after start = {start!r}")
        if not (tol > 0 and math.isfinite(tol)):
            raise MasterError(f"tol = {tol!r}: must be > 0")
        if isinstance(maxiter, bool) or not isinstance(maxiter, numbers.Integral) or maxiter < 0:
            raise MasterError(f"maxiter = {maxiter!r}: must be an integer >= 0")
        if algorithm not in ("gauss-seidel", "jacobi"):
            raise MasterError(f"algorithm = {algorithm!r}: must be gauss-seidel or jacobi")
        if loops not in ("solve", "delay"):
            raise MasterError(f"loops = {loops!r}: must be solve or delay")
        if extrapolation not in ("zoh", "linear"):
            raise MasterError(f"extrapolation = {extrapolation!r}: must be zoh or linear")
        self.specs = list(components)
        self.connections = list(connections)
        self.h = float(step)
        self.t0 = float(start)
        self.stop = float(stop)
        self.n_steps = int(round((self.stop - self.t0) / self.h))
        if abs(self.t0 + self.n_steps * self.h - self.stop) > 1e-9 * max(1.0, abs(self.stop)):
            raise MasterError(f"stop - start = {self.stop - self.t0!r} is not a whole number of steps h = {self.h!r}")
        self.parameters = list(parameters)
        self.algorithm = algorithm
        self.loop_mode = loops
        self.extrapolation = extrapolation
        self.tol, self.maxiter = tol, maxiter
        self.observers = list(observers)
        self.comps = {}
        self.k = 0
        self.newton_iterations = 0
        self.native = native
        self.native_reason = None      # why the steps run in Python (None: they run in C)
        self._taps, self._time_taps = [], []
        self._tap_first, self._time_first = [], []     # the point of each tap's rows[0]
        self._held = []                # the inputs extrapolated (set by initialize)
        self._program = None
        self._watch = None             # (limit, every, origin) of watch(), or None
        self._tripped = False          # the Python loop's watch tripped in this block
        self._freed_calls = []
        self.instances = instances     # an InstancePool, or None: load and free every FMU

    # -- time -------------------------------------------------------------
    @property
    def time(self):
        return self.t0 + self.k * self.h

    # -- structure ----------------------------------------------------------
    def _build_graph(self):
        comps = self.comps
        self.source_of = {}
        for s, so, d, di in self.connections:
            for c, v in ((s, so), (d, di)):
                if c not in comps:
                    raise MasterError(f"connection {s}.{so} -> {d}.{di}: no component {c!r}")
                if v not in comps[c].vars:
                    raise MasterError(f"connection {s}.{so} -> {d}.{di}: {c} has no variable {v!r}")
            if (d, di) in self.source_of:
                raise MasterError(f"input {d}.{di} is connected twice")
            for c, v in ((s, so), (d, di)):
                var = comps[c].vars[v]
                array = bool(getattr(var, "dimensions", None))
                if var.type not in REAL_TYPES or array:
                    raise MasterError(f"connection {s}.{so} -> {d}.{di}: {c}.{v} is {var.type}"
                                      f"{' (an array)' if array else ''}; "
                                      "only scalar Real (Float64) connections are supported")
            self.source_of[(d, di)] = (s, so)
        succ = defaultdict(list)
        nodes = set()
        for (d, di), (s, so) in self.source_of.items():
            succ[(s, so)].append((d, di))
            nodes |= {(s, so), (d, di)}
        for name, c in comps.items():
            for o, deps in c.depends.items():
                for i in deps:
                    if (name, i) in self.source_of:
                        succ[(name, i)].append((name, o))
                        nodes |= {(name, i), (name, o)}
        self.succ = succ
        order = strongly_connected_components(sorted(nodes), succ)
        self.plan = []          # actions of an exchange, in dependency order
        self.loops = []
        for scc in order:
            # a loop has two nodes at least (an input and the output it feeds): the graph
            # has no edge from a node to itself
            if len(scc) > 1:
                self.loops.append(self._make_loop(scc))
                self.plan.append(PlanStep("loop", self.loops[-1]))
            elif scc[0] in self.source_of:
                self.plan.append(PlanStep("copy", [scc[0]]))
        self.plan = self._batch(self.plan)
        # Gauss-Seidel order: components by the position of their first connected output in
        # the plan; one whose outputs feed nothing (a sink) last, so that it steps from the
        # new outputs of all the others
        first = {}
        for pos, node in enumerate(n for scc in order for n in scc):
            c, v = node
            if comps[c].vars[v].causality == "output":
                first.setdefault(c, pos)
        self.order = sorted(comps, key=lambda c: first.get(c, math.inf))
        # Gauss-Seidel: after order[i] steps, its outputs feed the components after it
        self._gs = []
        for i, name in enumerate(self.order):
            later = set(self.order[i + 1:])
            inputs = [(d, di) for (d, di), (s, _) in self.source_of.items() if s == name and d in later]
            self._gs.append(self._transfers(inputs))

    def _batch(self, plan):
        """Merge consecutive copies into transfers per (source, destination) pair."""
        out = []
        for kind, item in plan:
            if kind == "copy" and out and out[-1].kind == "copy":
                out[-1].item.extend(item)
            else:
                out.append(PlanStep(kind, list(item) if kind == "copy" else item))
        return [PlanStep("transfer", self._transfers(item)) if kind == "copy" else PlanStep(kind, item)
                for kind, item in out]

    def _transfers(self, inputs):
        """Connections grouped per (source, destination) pair: the value
        references now, the :class:`Transfer` objects once instantiated."""
        groups = defaultdict(list)
        for d, di in inputs:
            s, so = self.source_of[(d, di)]
            groups[(s, d)].append((self.comps[d].vr(di), self.comps[s].vr(so)))
        # pairs in the order of the destination's value references: equal sets, equal groups
        out = []
        for (s, d), pairs in groups.items():
            pairs.sort()
            out.append([s, [sv for _, sv in pairs], d, [dv for dv, _ in pairs]])
        return out

    def _bind(self, transfers):
        """Turn ``[source, vrs, destination, vrs]`` groups into :class:`Transfer` objects,
        one object for equal groups (the Gauss-Seidel forward copy and the exchange's
        then share what was copied last)."""
        out = []
        for s, svr, d, dvr in transfers:
            key = (s, tuple(svr), d, tuple(dvr))
            if key not in self._transfer_objects:
                self._transfer_objects[key] = Transfer(self.comps[s], svr, self.comps[d], dvr)
            out.append(self._transfer_objects[key])
        return out

    def _make_loop(self, scc):
        comps = self.comps
        loop_inputs = [n for n in scc if comps[n[0]].vars[n[1]].causality == "input"]
        per_comp = defaultdict(list)
        for n in loop_inputs:
            per_comp[n[0]].append(n)
        tear_comp = min(per_comp, key=lambda c: (len(per_comp[c]), c))
        tear = sorted(per_comp[tear_comp])
        rest = set(loop_inputs) - set(tear)
        # order the other loop inputs with the edges into the tear removed
        sub = {n: [w for w in self.succ.get(n, ()) if w in scc and w not in tear] for n in scc}
        chain = [n for comp in strongly_connected_components([n for n in scc if n not in tear], sub)
                 for n in comp if n in rest]
        return AlgebraicLoop(
            name=", ".join(f"{c}.{v}" for c, v in sorted(loop_inputs)), tear=tear,
            tear_refs=[TearRef(c, comps[c].vr(v), s, comps[s].vr(so))
                       for (c, v), (s, so) in ((n, self.source_of[n]) for n in tear)],
            tear_comps=sorted({c for c, _ in tear}),
            chain=self._transfers(chain) if chain else [])

    # -- exchange -----------------------------------------------------------
    @staticmethod
    def _run_transfers(transfers):
        for transfer in transfers:
            transfer()

    def _loop_map(self, loop, u):
        """g(u): set the tear inputs, run the chain, read the tear inputs' sources
        (``loop_map`` in ``cosim_step.c`` makes the same calls)."""
        inputs = loop.inputs
        for ti, val in zip(inputs, u):
            ti.val[0] = val
            _ok(ti.set(ti.comp.handle, ti.vr, 1, ti.val), ti.comp, ti.comp.function("SetReal"))
        for c in loop.tear_comps:
            self.comps[c]._version.value += 1
        self._run_transfers(loop.chain)
        g = np.empty(len(inputs))
        for j, ti in enumerate(inputs):
            _ok(ti.src_get(ti.src.handle, ti.svr, 1, ti.val), ti.src, ti.src.function("GetReal"))
            g[j] = ti.val[0]
        return g

    def _solve_loop(self, loop):
        current = np.empty(len(loop.inputs))
        for j, ti in enumerate(loop.inputs):
            _ok(ti.get(ti.comp.handle, ti.vr, 1, ti.val), ti.comp, ti.comp.function("GetReal"))
            current[j] = ti.val[0]
        if self.loop_mode == "delay":
            u = current if loop.previous is None else loop.previous
            loop.previous = self._loop_map(loop, u)
            return
        try:
            u, it = newton(lambda x: self._loop_map(loop, x) - x, current, self.tol, self.maxiter,
                           describe=self._describe(loop))
        except AlgebraicLoopError as exc:
            raise MasterError(str(exc)) from None
        self.newton_iterations += it         # newton's last map was at u: the FMUs hold the solution

    def _describe(self, loop):
        return f"algebraic loop [{loop.name}] at t = {self.time:.6g}"

    def exchange(self):
        """Resolve every connection at the current communication point."""
        for kind, item in self.plan:
            if kind == "transfer":
                self._run_transfers(item)
            else:
                self._solve_loop(item)

    # -- the algorithm ------------------------------------------------------
    def setup(self):
        try:
            for spec in self.specs:
                self.comps[spec.name] = (self.instances.take(spec) if self.instances is not None
                                         else FMUComponent(spec.name, spec.path, spec.connectors))
            self._build_graph()
            for c in self.comps.values():
                if not c.fmu.component:
                    c.instantiate()
                self._call(c, "fmi2SetupExperiment", c.setup_experiment, self.t0, self.stop)
        except Exception:
            self._free()             # what was loaded so far, extracted folders included
            raise
        self._transfer_objects = {}
        self.plan = [PlanStep(kind, self._bind(item) if kind == "transfer" else item)
                     for kind, item in self.plan]
        for loop in self.loops:
            loop.chain = self._bind(loop.chain)
            loop.inputs = [_TearInput(self.comps[r.comp], r.vr, self.comps[r.source], r.source_vr)
                           for r in loop.tear_refs]
        self._gs = [self._bind(t) for t in self._gs]
        self._gs_plan = [GaussSeidelStep(self.comps[name], forward) for name, forward in zip(self.order, self._gs)]

    def _call(self, comp, what, fn, *args):
        """``fn(*args)``, one of fmpy's calls of ``comp`` (``what``, the FMI function): a
        failed status raises its :meth:`_failure`."""
        try:
            return fn(*args)
        except FMICallException as exc:
            raise self._failure(comp, what, exc.status) from None

    def _failure(self, comp, what, status):
        """The :class:`MasterError` of a failed FMI call, with the FMU's last message.

        Observers with a ``failing(master)`` method are asked first: one may
        raise an error that explains the failure better (a divergence)."""
        for obs in self.observers:
            if hasattr(obs, "failing"):
                try:
                    obs.failing(self)
                except MasterError as better:
                    return better
        msg = _unprefixed(comp.last_message(), comp.name)
        return MasterError(f"{comp.name}: {what} at t = {self.time:.6g} failed"
                           f" ({_label(status)})"
                           + (f": {msg}" if msg else ""))

    def initialize(self):
        for c in self.comps.values():
            self._call(c, c.function("EnterInitializationMode"), c.enter_initialization_mode)
        for comp, name, value in self.parameters:
            if comp not in self.comps:
                raise MasterError(f"parameter {comp}.{name}: no component {comp!r}")
            self.comps[comp].set_value(name, value)
        for c in self.comps.values():
            self._call(c, c.function("ExitInitializationMode"), c.fmu.exitInitializationMode)
            errors = [t for s, t in c.messages if s >= 3]
            if errors:
                raise MasterError(f"{c.name}: initialization failed: {_unprefixed(errors[0], c.name)}")
        self.k = 0
        self._held = [] if self.extrapolation != "linear" else [
            _HeldInputs(c, [c.vr(i) for i in c.inputs if (name, i) in self.source_of])
            for name, c in self.comps.items() if any((name, i) in self.source_of for i in c.inputs)]
        try:
            self.exchange()
            for obs in self.observers:
                obs.started(self)          # the observers' first reads (taps read at once)
        except CallFailed as exc:
            raise self._failure(exc.comp, exc.function, exc.status) from None

    def _extrapolate(self):
        """``extrapolation="linear"``: each component's connected inputs are read, and
        from the second step on set to ``now + (now - previous) / 2`` (the midpoint of
        the linear extrapolation over the step); ``OP_READ`` (into one place) and
        ``OP_HOLD_SET`` in ``cosim_step.c`` do the same on the same buffers."""
        for held in self._held:
            _ok(held.get(held.comp.handle, held.vr, held._n, held.now), held.comp,
                held.comp.function("GetReal"))
        for held in self._held:
            now, prev, value = held.arrays
            if held.has_prev.value:
                np.add(now, 0.5 * (now - prev), out=value)
                _ok(held.set(held.comp.handle, held.vr, held._n, held.value), held.comp,
                    held.comp.function("SetReal"))
                held.comp._version.value += 1
            prev[:] = now
            held.has_prev.value = 1

    # -- observers' reads -----------------------------------------------------
    def tap(self, port, rows, first=0):
        """Read ``port`` into ``rows[k - first]`` at every communication point ``k`` from
        now on (the current point included), in the same loop as the steps.

        Parameters
        ----------
        port : RealPort
            Of one of this master's components.
        rows : ndarray
            float64, shape ``(m, port.n)``, each row contiguous (a column block of a
            C-ordered table); kept until the run ends. With ``first = 0`` and
            ``m = n_steps + 1`` it holds the whole run; a shorter one is a window that
            :meth:`move_taps` moves on (no step runs past its last row).
        first : int
            The point whose values go to ``rows[0]``.
        """
        rows = self._check_rows(rows, port.n)
        if rows.strides[1] != 8:
            raise MasterError(f"tap: the {port.n} values of a row must be contiguous")
        self._taps.append(Tap(port, rows, _wrap(rows.ctypes.data - first * rows.strides[0]), rows.strides[0]))
        self._tap_first.append(first)
        self._program = None
        self._tap_room()
        port.read_to(rows.ctypes.data + (self.k - first) * rows.strides[0])

    def tap_time(self, column, first=0):
        """Write ``t_k`` into ``column[k - first]`` at every point ``k`` from now on
        (``column``: float64 of shape ``(m,)``, any stride; a window as for :meth:`tap`)."""
        column = self._check_rows(column, None)
        self._time_taps.append(column)
        self._time_first.append(first)
        self._program = None
        self._tap_room()
        column[self.k - first] = self.time

    def move_taps(self, first):
        """Every tap's ``rows[0]`` is point ``first`` from now on (its window moves on; the
        caller has taken the rows before). The C loop's reads are re-aimed in place: its
        other state (the loops' last solutions, the calls counted) is kept."""
        self._time_first = [first] * len(self._time_taps)
        self._tap_first = [first] * len(self._taps)
        self._taps = [Tap(port, rows, _wrap(rows.ctypes.data - first * stride), stride)
                      for port, rows, _, stride in self._taps]
        self._aim_program()

    def _aim_program(self):
        """Aim the C loop's time and reads (its last ops, in the order of
        :attr:`_time_taps` then :attr:`_taps`, as :class:`~cosim.native_loop.Program`
        builds them) at the taps' windows: row 0 at the tap's first point."""
        if not self._program:
            return
        reads = ([(c, f) for c, f in zip(self._time_taps, self._time_first)]
                 + [(rows, f) for (_, rows, _, _), f in zip(self._taps, self._tap_first)])
        ops = self._program.ops
        n = self._program.n_ops
        for i, (rows, first) in zip(range(n - len(reads), n), reads):
            op = ops[i]
            op.buf = _wrap(rows.ctypes.data - first * op.stride)
            op.rows = first + len(rows)

    def _tap_room(self):
        """How many steps may run before a tap's rows end (the current point must fit)."""
        ends = ([f + len(c) for c, f in zip(self._time_taps, self._time_first)]
                + [f + len(t[1]) for t, f in zip(self._taps, self._tap_first)])
        room = min(ends) - 1 - self.k if ends else self.n_steps
        if room < 0:
            raise MasterError(f"tap: point {self.k} is past the rows of a tap (they end at point "
                              f"{min(ends) - 1}; move_taps first)")
        return room

    @staticmethod
    def _check_rows(rows, n):
        ok = (isinstance(rows, np.ndarray) and rows.dtype == np.float64 and rows.flags.writeable
              and rows.ndim == (1 if n is None else 2) and len(rows) > 0
              and (n is None or rows.shape[1] == n))
        if not ok:
            shape = "(rows,)" if n is None else f"(rows, {n})"
            got = (f"{rows.dtype} {rows.shape}" + ("" if rows.flags.writeable else " (read-only)")
                   if isinstance(rows, np.ndarray) else type(rows).__name__)
            raise MasterError(f"tap: need a writeable float64 array of shape {shape}, got {got}")
        return rows

    def _read_taps(self):
        k = self.k
        for (port, rows, _, stride), first in zip(self._taps, self._tap_first):
            port.read_to(rows.ctypes.data + (k - first) * stride)
        if self._watch is not None and (k - self._watch[2]) % self._watch[1] == 0:
            self._trip()
        t = self.time
        for column, first in zip(self._time_taps, self._time_first):
            column[k - first] = t

    def watch(self, limit, every):
        """Let blocks of steps be long, and still stop a run where blocks of ``every`` steps
        stopped it: once a value the taps read (:meth:`tap`) is not finite or above
        ``limit`` in magnitude, the block ends at the next point ``k`` with
        ``(k - k_now) % every == 0``, where an observer's ``stepped`` (the divergence
        check, :class:`~cosim.observers.DivergenceDetector`) looks at the rows. Both
        loops keep it (``nnhfc_run``'s watch in ``cosim_step.c``, :meth:`_read_taps`).
        :meth:`run` makes its blocks a multiple of ``every``, or turns the watch off
        where another observer's stride is shorter than ``every`` (see
        :meth:`_watched_block`)."""
        if not (limit >= 0) or isinstance(every, bool) or not isinstance(every, numbers.Integral) \
                or every < 1:
            raise MasterError(f"watch: limit = {limit!r} must be >= 0 and every = {every!r} an "
                              "integer >= 1")
        self._watch = (float(limit), int(every), self.k)
        self._tripped = False
        if self._program:
            self._program.set_watch(*self._watch)

    def _trip(self):
        """The Python loop's watch, at a point of its schedule: the rows read since the
        last one (those still in the taps' windows), as ``nnhfc_run`` looks at each read."""
        limit, every, origin = self._watch
        k = self.k
        lo = max(k - every + 1, origin + 1)
        for (_, rows, _, _), first in zip(self._taps, self._tap_first):
            block = rows[max(lo, first) - first:k - first + 1]
            # not (max |v| <= limit): True for NaN too, as nnhfc_run's test
            if block.size and not np.max(np.abs(block)) <= limit:
                self._tripped = True

    def _watched_block(self, block):
        """The block of :meth:`run` under a watch: a multiple of its ``every``, so that every
        block ends on the watch's schedule; where the observers want shorter blocks than
        that, the watch is off (the blocks are the ones it would have made)."""
        if self._watch is None:
            return block
        every = self._watch[1]
        if block < every:
            self._watch = None
            if self._program:
                self._program.set_watch(None)
            return block
        return block - block % every

    def _watch_ends_block(self):
        """The Python loop's end of a block at a tripped watch (as ``nnhfc_run``'s)."""
        if self._tripped and (self.k - self._watch[2]) % self._watch[1] == 0:
            self._tripped = False
            return True
        return False

    # -- stepping ---------------------------------------------------------------
    def step(self):
        """One communication step from ``t_k`` to ``t_{k+1}``, then an exchange."""
        self.advance(1)

    def advance(self, n):
        """``n`` communication steps (each a step and an exchange, the taps read at
        every point), then the observers' ``stepped``."""
        n = min(int(n), self.n_steps - self.k)
        if n <= 0:
            return
        if not self.comps:
            raise MasterError("advance: no FMU is instantiated (setup() and initialize() first; "
                              "run() frees them at the end)")
        if self._program is None:
            self._program = self._build_program()
        while n > 0:
            m = min(n, self._tap_room())      # a tap's window ends: its observer moves it on
            if m <= 0:
                raise MasterError(f"advance: the taps' rows end at point {self.k} "
                                  "(an observer must move_taps before the next step)")
            if self._program is False:
                done = 0
                while done < m:
                    self._step_python()
                    done += 1
                    if self._watch is not None and self._watch_ends_block():
                        break
            else:
                done = self._step_native(m)
            n -= done
            for obs in self.observers:
                obs.stepped(self)

    def _step_python(self):
        t, h = self.time, self.h
        try:
            if self._held:
                self._extrapolate()
            if self.algorithm == "jacobi":
                for name in self.order:
                    self.comps[name].do_step(t, h)
            else:
                for c, forward in self._gs_plan:
                    c.do_step(t, h)
                    for transfer in forward:
                        transfer()
            self.k += 1
            self.exchange()
            self._read_taps()
        except CallFailed as exc:
            raise self._failure(exc.comp, exc.function, exc.status) from None

    def _step_native(self, n):
        """``n`` steps in C (fewer where a watch ends the block): the steps done."""
        done, iterations, failure = self._program.run(self.t0, self.h, self.k, n)
        self.k += done
        self.newton_iterations += iterations
        if failure is not None and failure.refused:
            raise failure.comp.refusal(failure.refused, self.time)
        if failure is not None:
            self.k += failure.after_exchange_began
            if failure.loop is not None:
                describe = self._describe(failure.loop)
                raise MasterError(singular_jacobian(describe) if failure.residual is None
                                  else no_convergence(describe, failure.iterations, failure.residual,
                                                      self.tol))
            raise self._failure(failure.comp, failure.function, failure.status)
        return done

    def _build_program(self):
        """The steps as a :class:`~cosim.native_loop.Program` for ``cosim_step.c``, or
        False with :attr:`native_reason` set where they must run in Python."""
        self.native_reason = native_loop.unavailable(self)
        if not self.native_reason:
            try:
                run = native_loop.library()
            except Exception as exc:  # noqa: BLE001 - any failure to compile or load: the Python loop
                self.native_reason = f"the C loop is not available: {exc}"
        if self.native_reason:
            if self.native:
                raise MasterError(f"native=True: {self.native_reason}")
            return False
        program = native_loop.Program(self, run)
        self._program = program
        self._aim_program()
        return program

    def op_calls(self):
        """FMI calls made so far by the C loop, per operation ``(kind, calls)``; for
        a ``loop``, the number of times it was solved (empty where the steps run
        in Python)."""
        return self._program.op_calls() if self._program else list(self._freed_calls)

    def run(self):
        """setup -> initialize -> step until ``stop`` -> terminate; always frees the FMUs.

        Steps are run in blocks of the smallest ``stride`` of the observers
        (1 for an observer without one, at most :attr:`max_block`)."""
        try:
            try:
                self.setup()
                self.initialize()
            except (SetupError, DivergenceError):
                raise
            except MasterError as exc:
                raise SetupError(str(exc)) from None
            block = max(1, min([self.max_block] + [getattr(o, "stride", 1) or self.max_block
                                                   for o in self.observers]))
            block = self._watched_block(block)
            while self.k < self.n_steps:
                self.advance(block)
            for c in self.comps.values():
                self._call(c, c.function("Terminate"), c.fmu.terminate)
            for obs in self.observers:
                obs.finished(self)
        finally:
            self._free()
        return self

    def _free(self):
        self._freed_calls, self._program = self.op_calls(), None     # the ops point into the FMUs
        for c in self.comps.values():
            try:
                if self.instances is not None:
                    self.instances.give(c)
                else:
                    c.free()
            except Exception:  # noqa: BLE001 - freeing must not hide the real error
                pass
        self.comps = {}

    # -- values -------------------------------------------------------------
    def get(self, comp, names):
        c = self.comps[comp]
        vrs = [c.vr(n) for n in names]
        if c.elements is not None:
            return c.elements.get(vrs, c)
        return c.fmu.getFloat64(vrs) if c.fmi3 else c.fmu.getReal(vrs)
