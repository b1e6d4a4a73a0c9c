"""The FMI 2 adapter shared by both pythonfmu slaves (the only module of the FMUs that imports pythonfmu).

What it does for a slave:

* registers a :class:`~plant_models.parameters.ParameterSet` as FMI
  parameters, one scalar per element (``a[1]``, ``a[2]``), and arrays of
  inputs, outputs and locals with explicit getters and setters;
* computes outputs on demand after a set and keeps them until the next set
  or step (direct feedthrough without a doStep), all outputs in one
  :meth:`ArraySlave._nnhfc_refresh`;
* never lets an exception escape a callback: pythonfmu 0.7 turns one into
  fmi2Fatal and frees the instance. Errors are logged with the variable and
  its value; ``do_step`` then returns False (fmi2Discard) and leaves the state
  as it was, so a master can restore an earlier FMU state and go on;
* saves and restores the complete state (``_get_fmu_state``) as JSON-safe
  lists, so serialization is exact (floats round-trip through ``repr``).

Statuses: ``exit_initialization_mode`` returns ``Fmi2Status.error`` when a
parameter or the start point is bad (the message names it); ``do_step``
returns ``Fmi2Status.error`` for a step size that is not finite and > 0 or a
``currentCommunicationPoint`` that is not the FMU's time (the host's error, as
in the Reference FMUs), and False (fmi2Discard) for a step it cannot take
(more than :data:`~plant_models.integrators.MAX_SUBSTEPS` sub-steps, a
non-finite input or result). pythonfmu 0.7's binary ignores the first and reads
do_step's result as a bool: there the error is only logged and ``do_step`` returns
fmi2Discard with the same message. The FMUs that ``nnhfc build`` ships do not run this
module: their C layer (``fmu_runtime/native``) makes the same calls with the same
statuses and messages, and the slaves in this process are what their variable tables
are generated from (:mod:`nnhfc.native_model`) and what the tests compare them with.
"""

import json
import math
import time

import numpy as np
from pythonfmu import Boolean, Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real, String
from pythonfmu.enums import Fmi2Initial, Fmi2Status

from plant_models.accel import jit_enabled
from plant_models.integrators import MAX_SUBSTEPS, STEP_SIZE, STEP_WORK, all_finite, step_problem, substeps

__all__ = ["ArraySlave", "all_finite", "build_config", "BUILD_CONFIG", "jit_enabled", "ADAPTER_CHECKS"]

#: written into ``resources/`` by ``nnhfc build``: the structural sizes of this FMU
BUILD_CONFIG = "nnhfc_build.json"


def build_config(resources):
    """``{"n_joints": .., "n_hidden": .., "start": {"plant": {..}, "ctrl": {..}}}`` from
    the FMU's resources (defaults: 2, 10, none): ``start`` holds the parameter values the
    build chose as start values (those of the scenario of that many joints).

    Sizes come from a file rather than from the slave's source, because two
    builds of the same slave module loaded in one process share that module.
    """
    import json
    import os
    cfg = {"n_joints": 2, "n_hidden": 10, "start": {}}
    if resources:
        path = os.path.join(str(resources), BUILD_CONFIG)
        if os.path.exists(path):
            with open(path) as fh:
                cfg.update(json.load(fh))
    return cfg

def max_substep_error(value):
    """Why ``max_substep = value`` is refused at ``fmi2ExitInitializationMode``, or None."""
    if not (value > 0 and math.isfinite(value)):
        return f"max_substep = {value!r}: must be > 0"
    return None


#: the checks of the adapter's own parameters (those no ParameterSet declares), by name:
#: the FMU applies them at initialization, ``nnhfc study`` before anything runs
ADAPTER_CHECKS = {"max_substep": max_substep_error}


def _same(a, b):
    """A state's parameter value ``a`` equal to the current one ``b`` (NaN equal to NaN)."""
    if isinstance(b, float):
        return (isinstance(a, (int, float)) and not isinstance(a, bool)
                and (float(a) == b or (math.isnan(a) and math.isnan(b))))
    return type(a) is type(b) and a == b


#: the longest one fmi2DoStep may take (s): a step predicted to take longer is fmi2Discard at once
STEP_SECONDS = 0.25
#: the cost of one RK4 sub-step assumed before any step is measured (s): about four times
#: the slowest measured here (the native FMUs' C layer, fmu_core.c, 2-5 us; the slaves'
#: Python path, with plain-Python kernels, 0.2-0.3 ms)
NATIVE_SUBSTEP_SECONDS, PYTHON_SUBSTEP_SECONDS = 2e-5, 1e-3


def _cost_update(estimate, measured):
    """The cost of one sub-step after a step that measured ``measured``: an average that
    follows a slower machine and does not jump at one preempted step (a measurement is
    taken as at most four times the estimate). The native FMUs' C layer repeats it."""
    return 0.9 * estimate + 0.1 * min(measured, 4.0 * estimate)


_KIND = {"real": Real, "integer": Integer, "boolean": Boolean, "string": String}


def _getter(kind, convert):
    """``get_<kind>`` of the FMI 2 API: :meth:`ArraySlave.variables`, then their getters."""
    def get(self, vrs):
        return [convert(var.getter()) for var in self.variables(vrs, kind)]
    get.__name__ = f"get_{kind.__name__.lower()}"
    return get


def _setter(kind):
    """``set_<kind>`` of the FMI 2 API: every value reference checked
    (:meth:`ArraySlave.variables`) before any value is set."""
    def set_(self, vrs, values):
        for var, value in zip(self.variables(vrs, kind, setting=True), values):
            var.setter(value)
    set_.__name__ = f"set_{kind.__name__.lower()}"
    return set_


class ArraySlave(Fmi2Slave):
    """Base of the project's slaves: array-valued ports over a numerical core.

    Subclasses declare ``output_dependencies``: output family -> input
    families it depends on at the same instant (used to write ModelStructure).
    """

    output_dependencies = {}

    def __init__(self, params, **kwargs):
        super().__init__(**kwargs)
        self.params = params
        self.initialized = False     # fmi2ExitInitializationMode done: fixed parameters are fixed
        self.terminated = False      # fmi2Terminate done: no more steps
        self.in_initialization = False   # between fmi2Enter- and fmi2ExitInitializationMode
        self._time = np.zeros(1)     # the time, where native kernels can write it
        self.compiled = False        # set by a slave whose step runs compiled kernels only
        self.error = None            # message of an unrecoverable (initialization) error
        self.ports = {}              # family -> ndarray (inputs and locals)
        self._output_sizes = {}      # family -> size (None: a scalar), in registration order
        self._scalars = set()        # the output families that are one scalar
        self._buffer = None          # all outputs in one array (see output_buffer)
        self.outputs = {}            # family -> its view of output_buffer
        self._outputs_valid = False  # output_buffer holds the outputs at the current time and inputs
        self._nonfinite = 0          # mask of the input families given a NaN or an infinity since the last check
        self._family_bit = {}        # input family -> its bit in _nonfinite
        self._register_parameters()
        # the work of one fmi2DoStep, bounded in time (see _step_budget)
        self._substep_seconds = PYTHON_SUBSTEP_SECONDS
        self._max_substep = 1e-3
        self.register_variable(Real(
            "max_substep", causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed,
            start=self.max_substep, description="longest internal RK4 sub-step (s)",
            getter=lambda: self.max_substep, setter=lambda v: setattr(self, "max_substep", v)))

    # -- registration -----------------------------------------------------
    def _register_parameters(self):
        for fmi_name, decl, value in self.params.items():
            if decl.structural:
                continue
            cls = _KIND[decl.kind]
            self.register_variable(cls(
                fmi_name, causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed,
                description=decl.description, start=value,
                getter=lambda n=fmi_name: self.params.get(n),
                setter=lambda v, n=fmi_name: self._set_parameter(n, v)))

    def _set_parameter(self, name, value):
        try:
            self.params.set(name, value)
        except Exception as exc:  # noqa: BLE001 - report, never raise into the host
            self.fail(f"{name} = {value!r}: {exc}")
        self._invalidate()
        self.discard_core()

    def discard_core(self):
        """Hook: parameters changed, so a core built from them is stale."""

    def ensure_core(self):
        """Build the core from the current parameters if there is none.

        Lets a master read outputs in initialization mode (libcosim does);
        ``exit_initialization_mode`` rebuilds it from the final parameters.
        """
        if not self.has_core():
            self._validate()
            self.initialize()

    def _validate(self):
        self.params.validate()
        error = max_substep_error(self.max_substep)
        if error:
            raise ValueError(error)

    def has_core(self):
        raise NotImplementedError

    def add_inputs(self, family, size, start=0.0, description=""):
        arr = np.full(size, float(start))
        self.ports[family] = arr
        self._family_bit[family] = 1 << len(self._family_bit)
        for i in range(size):
            var = Real(
                f"{family}[{i + 1}]", causality=Fmi2Causality.input,
                variability=Fmi2Variability.continuous, description=description,
                getter=lambda a=arr, i=i: float(a[i]),
                setter=lambda v, a=arr, i=i, f=family: self._set_input(a, i, v, f))
            self.register_variable(var)
        return arr

    def _set_input(self, arr, i, value, family):
        if arr[i] != value:
            arr[i] = value
            self._invalidate()
            self.input_changed(family)
        if not math.isfinite(value):
            self._nonfinite |= self._family_bit[family]

    @property
    def time(self):
        """The FMU's time (the end of the last step)."""
        return float(self._time[0])

    @time.setter
    def time(self, value):
        self._time[0] = value

    @property
    def max_substep(self):
        """The longest internal RK4 sub-step (s), a fixed parameter."""
        return float(self._max_substep)

    @max_substep.setter
    def max_substep(self, value):
        self._max_substep = value

    def _step_budget(self, h):
        """Why a step of ``h`` would take too long, or None: its sub-steps times the
        measured cost of one (the slowest measured here before the first step), against
        :data:`STEP_SECONDS`. The native FMUs' C layer checks the same numbers."""
        n = substeps(h, self.max_substep)[0]
        per = self._substep_seconds
        if n * per <= STEP_SECONDS:
            return None
        return (f"fmi2DoStep: communicationStepSize = {h!r} would take {n} sub-steps of max_substep = "
                f"{self.max_substep!r}, about {n * per:.3g} s at {per * 1e6:.3g} us each; at most "
                f"{STEP_SECONDS:g} s per call: take shorter steps")

    def _measured(self, h, seconds):
        """Update the cost of one sub-step from a step of ``h`` that took ``seconds``."""
        n = substeps(h, self.max_substep)[0]
        self._substep_seconds = _cost_update(self._substep_seconds, seconds / n)

    def _invalidate(self):
        """The outputs are stale (an input, a parameter, the state or the time changed)."""
        self._outputs_valid = False

    def input_changed(self, family):
        """Hook: an input of ``family`` changed (drop what depended on it)."""

    def state_changed(self):
        """Hook: the state or time changed (after a step or a state restore)."""

    def add_outputs(self, family, size=None, description=""):
        """Outputs ``family[1..size]`` (or the scalar ``family``), in registration order
        the next elements of :attr:`output_buffer`."""
        if self._buffer is not None:
            raise RuntimeError(f"output {family!r} registered after the outputs were laid out")
        names = [family] if size is None else [f"{family}[{i + 1}]" for i in range(size)]
        self._output_sizes[family] = len(names)
        if size is None:
            self._scalars.add(family)
        for i, name in enumerate(names):
            var = Real(
                name, causality=Fmi2Causality.output, variability=Fmi2Variability.continuous,
                initial=Fmi2Initial.calculated, description=description,
                getter=lambda f=family, i=i: self.output(f, i))
            self.register_variable(var)

    @property
    def output_buffer(self):
        """All outputs in one float array, families in registration order (:attr:`outputs`
        holds each family's view). Valid while ``_outputs_valid``; a slave's
        :meth:`compute_outputs` may write it directly and return None."""
        if self._buffer is None:
            self._buffer = np.full(sum(self._output_sizes.values()), math.nan)
            k = 0
            for family, size in self._output_sizes.items():
                self.outputs[family] = self._buffer[k:k + size]
                k += size
        return self._buffer

    def add_locals(self, family, shape, description=""):
        """Local matrix ``family[i,j]`` (read-only view of the core's state)."""
        rows, cols = shape
        for i in range(rows):
            for j in range(cols):
                self.register_variable(Real(
                    f"{family}[{i + 1},{j + 1}]", causality=Fmi2Causality.local,
                    variability=Fmi2Variability.continuous, initial=Fmi2Initial.calculated,
                    description=description,
                    getter=lambda f=family, i=i, j=j: self.local(f, i, j)))

    # -- the FMI 2 getters and setters -----------------------------------
    def variables(self, vrs, kind, setting=False):
        """The registered variables of the value references ``vrs``, all of type ``kind``.

        Raises a one-line error naming the first value reference that has no
        variable or another type or, with ``setting``, a variable that cannot be
        set: one without a setter (an output, a local, a constant) or a fixed
        parameter after initialization (setting it would rebuild the core from
        its start). The binary logs it as fmi2Error; nothing has been set.
        """
        out = []
        for vr in vrs:
            var = self.vars.get(vr)
            if var is None:
                raise LookupError(f"value reference {vr}: no such variable")
            if not isinstance(var, kind):
                raise TypeError(f"{var.name} (value reference {vr}) is {type(var).__name__}, not {kind.__name__}")
            if setting and var.setter is None:
                what = "a constant" if var.variability == Fmi2Variability.constant else f"an {var.causality.name}"
                raise TypeError(f"{var.name} is {what}: it cannot be set")
            if setting and self.initialized and var.variability == Fmi2Variability.fixed:
                raise TypeError(f"{var.name} is a fixed parameter: it can be set only before"
                                " fmi2ExitInitializationMode (or after fmi2Reset)")
            out.append(var)
        return out

    get_real, get_integer = _getter(Real, float), _getter(Integer, int)
    get_boolean, get_string = _getter(Boolean, bool), _getter(String, str)
    set_real, set_integer = _setter(Real), _setter(Integer)
    set_boolean, set_string = _setter(Boolean), _setter(String)

    # -- outputs ----------------------------------------------------------
    def output(self, family, index):
        """Element ``index`` of the output ``family`` (computed if stale)."""
        if not self._outputs_valid and self._nnhfc_refresh() is not None:
            raise FloatingPointError("the outputs cannot be computed (see the message before)")
        return float(self.outputs[family][index])

    def _nnhfc_refresh(self):
        """Compute every output into :attr:`output_buffer`. None, or ``Fmi2Status.error``
        (logged; the outputs NaN and stale) if they cannot be computed or one of them is
        not finite: a non-finite output is never OK."""
        buf = self.output_buffer if self._buffer is None else self._buffer
        try:
            with np.errstate(all="ignore"):      # non-finite results are checked below, not warned about
                if not self.has_core():
                    self.ensure_core()
                values = self.compute_outputs()
            if values is not None:
                for family, arr in self.outputs.items():
                    arr[:] = values[family]
            bad = self._nonfinite_output()
            if bad:
                raise FloatingPointError(bad)
            self._outputs_valid = True
            return None
        except Exception as exc:  # noqa: BLE001
            buf[:] = math.nan
            self._outputs_valid = False
            self.fail(f"cannot compute the outputs at t = {self.time!r}: {exc}", recoverable=True)
            return Fmi2Status.error

    def _nonfinite_output(self):
        """Message naming the first output that is not finite, or None."""
        if all_finite(self._buffer):
            return None
        for family, arr in self.outputs.items():
            for i, v in enumerate(arr):
                if not math.isfinite(v):
                    name = family if family in self._scalars else f"{family}[{i + 1}]"
                    return f"output {name} = {float(v)!r} is not finite (a parameter or input out of range)"
        return None

    def compute_outputs(self):
        """Return ``{family: value or array}`` at the current time and inputs, or
        write :attr:`output_buffer` and return None."""
        raise NotImplementedError

    def local(self, family, i, j):
        return math.nan

    # -- errors -----------------------------------------------------------
    def fail(self, message, recoverable=False):
        """Log ``message`` with status Error; unrecoverable errors stick."""
        self.log(message, Fmi2Status.error)
        if not recoverable and self.error is None:
            self.error = message

    def ports_of_inputs(self):
        """``{family: array}`` of the inputs."""
        return {family: self.ports[family] for family in self._family_bit}

    def check_finite(self, **arrays):
        """Message naming the first non-finite input element, or None."""
        for family, arr in arrays.items():
            if all_finite(arr):
                continue
            bad = np.flatnonzero(~np.isfinite(arr))
            if bad.size:
                i = bad[0]
                return f"input {family}[{i + 1}] = {float(arr[i])!r} is not finite"
        return None

    # -- FMI callbacks ----------------------------------------------------
    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        self.time = float(start_time)

    def enter_initialization_mode(self):
        if self.initialized:
            return self._host_error("fmi2EnterInitializationMode: not allowed after "
                                    "fmi2ExitInitializationMode (reset first)")
        self.in_initialization = True
        return None

    def terminate(self):
        """fmi2Terminate: no step after it."""
        self.terminated = True

    def exit_initialization_mode(self):
        self.initialized, self.in_initialization = True, False
        try:
            self._validate()
            with np.errstate(all="ignore"):      # an overflow shows in the outputs, which are checked
                self.initialize()
        except Exception as exc:  # noqa: BLE001
            self.fail(f"{self.instance_name}: {exc}")
        self._invalidate()
        self.state_changed()
        return Fmi2Status.ok if self.error is None else Fmi2Status.error

    def initialize(self):
        raise NotImplementedError

    def do_step(self, current_time, step_size):
        if not self.initialized or self.terminated:
            return self._host_error("fmi2DoStep: not allowed " + (
                "after fmi2Terminate (only reset or free)" if self.terminated
                else "before fmi2ExitInitializationMode"))
        if self.error is not None:
            self.log(f"cannot step: {self.error}", Fmi2Status.discard)
            return False
        t, h = float(current_time), float(step_size)
        code = step_problem(t, h, self.time, self.max_substep)
        if code:
            return self._refuse_step(code, t, h)
        too_long = self._step_budget(h)
        if too_long:
            self.log(too_long, Fmi2Status.discard)
            return False
        if self._nonfinite:                      # an input was given a NaN or an infinity
            msg = self.check_finite(**self.ports_of_inputs())
            if msg:
                self.log(msg, Fmi2Status.discard)
                return False
            self._nonfinite = 0
        start = time.perf_counter()
        try:
            if self.compiled:                    # compiled kernels issue no numpy warnings
                msg = self.advance(t, h)
            else:
                with np.errstate(all="ignore"):  # non-finite results are checked, not warned about
                    msg = self.advance(t, h)
        except Exception as exc:  # noqa: BLE001
            msg = f"step at t = {current_time!r} failed: {exc}"
        self._measured(h, time.perf_counter() - start)
        if msg:
            self.log(msg, Fmi2Status.discard)
            return False
        self.time = t + h
        self._invalidate()
        self.state_changed()
        return True

    def _refuse_step(self, code, t, h):
        """What ``do_step`` returns for a refused step (:func:`step_problem`'s ``code``).

        A step size that is not finite and > 0, or a ``t`` that is not the FMU's time,
        is the host's error: fmi2Error, logged, and the instance refuses further steps
        (fmi2Discard from pythonfmu's binary, which cannot pass fmi2Error on). A step
        of more than :data:`MAX_SUBSTEPS` sub-steps is fmi2Discard: a shorter one may
        be taken. The state is not changed."""
        if code == STEP_WORK:
            self.log(f"fmi2DoStep: communicationStepSize = {h!r} would take {h / self.max_substep:.3g}"
                     f" sub-steps of max_substep = {self.max_substep!r}; at most {MAX_SUBSTEPS:.0e}",
                     Fmi2Status.discard)
            return False
        return self._host_error(
            f"fmi2DoStep: communicationStepSize = {h!r}: must be > 0 and finite" if code == STEP_SIZE
            else f"fmi2DoStep: currentCommunicationPoint = {t!r}, but the FMU is at t = {self.time!r}")

    def _host_error(self, message):
        """A call the host should not have made: ``message`` logged as fmi2Error, the
        instance refuses to step from now on; False (pythonfmu's binary reads do_step's
        result as a bool: fmi2Discard)."""
        self.fail(message)
        return False

    def advance(self, t, h):
        """Integrate from ``t`` to ``t + h``; return an error message or None.

        Must not change the state when it returns a message.
        """
        raise NotImplementedError

    # -- FMU state --------------------------------------------------------
    def state_arrays(self):
        """``{name: ndarray}`` of everything that evolves (besides inputs and time)."""
        raise NotImplementedError

    #: the keys of a saved state (:meth:`_get_fmu_state`)
    STATE_KEYS = ("kind", "phase", "time", "error", "ports", "state", "params")

    def _get_fmu_state(self):
        # the phase too, as the Reference FMUs do: a host may restore a state into a fresh
        # instance and step on without initializing it (fmusim --initial-fmu-state-file)
        return {"kind": type(self).__name__, "phase": [self.initialized, self.terminated, self.in_initialization],
                "time": self.time, "error": self.error,
                "ports": {k: v.tolist() for k, v in self.ports.items()},
                "state": {k: np.asarray(v).tolist() for k, v in self.state_arrays().items()},
                "params": {k: v for k, v in self.params.as_dict().items()}}

    @classmethod
    def _state_problem(cls, state):
        """Why ``state`` is not a state of this kind of FMU, or None."""
        if not isinstance(state, dict) or set(state) != set(cls.STATE_KEYS):
            keys = sorted(state) if isinstance(state, dict) else type(state).__name__
            return f"not an FMU state of {cls.__name__} (it has {keys})"
        if state["kind"] != cls.__name__:
            return f"a state of {state['kind']}, not of {cls.__name__}"
        return None

    @classmethod
    def _fmu_state_from_bytes(cls, data):
        """fmi2DeSerializeFMUstate: the JSON of :meth:`_get_fmu_state`, checked to be this FMU's."""
        try:
            state = json.loads(bytes(data).decode("utf-8"))
        except ValueError as exc:                # UnicodeDecodeError and JSONDecodeError are ValueErrors
            raise ValueError(f"{len(data)} bytes that are not a serialized FMU state ({exc})") from None
        problem = cls._state_problem(state)
        if problem:
            raise ValueError(problem)
        return state

    def _set_fmu_state(self, state):
        """fmi2SetFMUstate: all of ``state`` or, if any of it does not fit this instance,
        none of it (fmi2Error, logged; the instance keeps its own state)."""
        problem = self._state_problem(state)
        if problem is None:
            before = self._get_fmu_state()
            try:
                self._apply_state(state)
                return None
            except Exception as exc:  # noqa: BLE001 - a state of other sizes, bad values
                problem = f"it does not fit this instance ({exc})"
                self._apply_state(before, trusted=True)
        self.fail(f"fmi2SetFMUstate: {problem}", recoverable=True)
        return Fmi2Status.error

    def _apply_state(self, state, trusted=False):
        """Apply ``state`` (raises, leaving it half applied, if it does not fit).

        A state is data from outside and is checked as strictly as the calls that
        could set the same values (``trusted``: this instance's own, for a rollback).
        Its parameters must be this instance's where the instance is initialized (a
        fixed parameter cannot change after fmi2ExitInitializationMode; ``fmi2GetReal``
        would report one value and the core use another); into an instance not yet
        initialized they are set as ``fmi2Set*`` sets them, and validated as
        ``fmi2ExitInitializationMode`` validates them when the state is of an
        initialized instance.
        """
        if set(state["ports"]) != set(self.ports):
            raise ValueError(f"ports {sorted(state['ports'])}, this FMU has {sorted(self.ports)}")
        for k, v in state["ports"].items():
            if len(v) != self.ports[k].size:
                raise ValueError(f"{k} has {len(v)} values, this FMU {self.ports[k].size}")
        params = state["params"]
        current = self.params.as_dict()
        if not trusted:
            unknown = sorted(set(params) - set(current))
            if unknown:
                raise ValueError(f"parameters {unknown} are not this FMU's")
            if self.initialized:
                for k, v in params.items():
                    if not _same(v, current[k]):
                        raise ValueError(f"it was made with {k} = {v!r}, this instance has {k} = {current[k]!r}: "
                                         "parameters are fixed after initialization (reset first)")
        self.time = float(state["time"])
        self.error = state["error"]
        phase = [bool(b) for b in state["phase"]] + [False]     # states of before 0.2 have two entries
        self.initialized, self.terminated, self.in_initialization = phase[:3]
        for k, v in state["ports"].items():
            self.ports[k][:] = v
        for k, v in params.items():
            if not _same(v, current[k]):
                self.params.set(k, v)
        if self.initialized and not trusted:
            self._validate()                 # as at fmi2ExitInitializationMode
        self.restore_state({k: np.array(v, dtype=float) for k, v in state["state"].items()})
        for family in self._family_bit:      # every input and the state changed
            self.input_changed(family)
        self.state_changed()
        self._nonfinite = -1                 # check the restored inputs before the next step
        self._invalidate()

    def restore_state(self, arrays):
        raise NotImplementedError
