"""The FMI 2 adapter shared by both pythonfmu slaves (the only core-side module that imports pythonfmu).

What it does for a slave:

* registers a :class:`~plant_models.parameters.ParameterSet` as FMI
  parameters, one scalar per element (``a[1]``, ``a[2]``), and arrays of
  inputs, outputs and locals with explicit getters and setters;
* computes outputs on demand after a set and caches them until the next set
  or step (direct feedthrough without a doStep);
* never lets an exception escape a callback: pythonfmu 0.7 turns one into
  fmi2Fatal and frees the instance. Errors are logged with the variable and
  its value; ``do_step`` then returns False (fmi2Discard) and leaves the state
  as it was, so a master can restore an earlier FMU state and go on;
* saves and restores the complete state (``_get_fmu_state``) as JSON-safe
  lists, so serialization is exact (floats round-trip through ``repr``).

Statuses: ``exit_initialization_mode`` returns ``Fmi2Status.error`` when a
parameter or the start point is bad (the message names it), and ``do_step``
returns False (fmi2Discard) for a step it cannot take. nnhfc's own FMI binary
(:mod:`nnhfc.native`, the default of ``nnhfc build``) passes these statuses to
the host. pythonfmu 0.7's binary ignores the first: there the error is only
logged and the first ``do_step`` returns fmi2Discard with the same message.
"""

import math

import numpy as np
from pythonfmu import Boolean, Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real, String
from pythonfmu.enums import Fmi2Initial, Fmi2Status

__all__ = ["ArraySlave", "all_finite", "build_config", "BUILD_CONFIG"]

#: written into ``resources/`` by ``nnhfc build``: the structural sizes of this FMU
BUILD_CONFIG = "nnhfc_build.json"


def build_config(resources):
    """``{"n_joints": .., "n_hidden": ..}`` from the FMU's resources (defaults: 2, 10).

    Sizes come from a file rather than from the slave's source, because two
    builds of the same slave module loaded in one process share that module.
    """
    import json
    import os
    cfg = {"n_joints": 2, "n_hidden": 10}
    if resources:
        path = os.path.join(str(resources), BUILD_CONFIG)
        if os.path.exists(path):
            with open(path) as fh:
                cfg.update(json.load(fh))
    return cfg

def all_finite(arr):
    """True if every element of the (small) array is finite (cheaper than np.isfinite for a few)."""
    return all(map(math.isfinite, arr.tolist()))


_KIND = {"real": Real, "integer": Integer, "boolean": Boolean, "string": String}


class ArraySlave(Fmi2Slave):
    """Base of the project's slaves: array-valued ports over a numerical core.

    Subclasses declare ``output_dependencies``: output family -> input
    families it depends on at the same instant (used to write ModelStructure).
    """

    output_dependencies = {}

    def __init__(self, params, **kwargs):
        super().__init__(**kwargs)
        self.params = params
        self.time = 0.0
        self.error = None            # message of an unrecoverable (initialization) error
        self.ports = {}              # family -> ndarray (inputs and locals)
        self._cache = None
        self._register_parameters()
        self.max_substep = 1e-3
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
        self._cache = None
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
        if not (self.max_substep > 0 and math.isfinite(self.max_substep)):
            raise ValueError(f"max_substep = {self.max_substep!r}: must be > 0")

    def has_core(self):
        raise NotImplementedError

    def add_inputs(self, family, size, start=0.0, description=""):
        arr = np.full(size, float(start))
        self.ports[family] = arr
        for i in range(size):
            self.register_variable(Real(
                f"{family}[{i + 1}]", causality=Fmi2Causality.input,
                variability=Fmi2Variability.continuous, description=description,
                getter=lambda a=arr, i=i: float(a[i]),
                setter=lambda v, a=arr, i=i, f=family: self._set_input(a, i, v, f)))
        return arr

    def _set_input(self, arr, i, value, family):
        if arr[i] != value:
            arr[i] = value
            self._cache = None
            self.input_changed(family)

    def input_changed(self, family):
        """Hook: an input of ``family`` changed (drop what depended on it)."""

    def state_changed(self):
        """Hook: the state or time changed (after a step or a state restore)."""

    def add_outputs(self, family, size=None, description=""):
        names = [family] if size is None else [f"{family}[{i + 1}]" for i in range(size)]
        for i, name in enumerate(names):
            self.register_variable(Real(
                name, causality=Fmi2Causality.output, variability=Fmi2Variability.continuous,
                initial=Fmi2Initial.calculated, description=description,
                getter=lambda f=family, i=i, s=size: self.output(f, None if s is None else i)))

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

    # -- outputs ----------------------------------------------------------
    def output(self, family, index):
        try:
            if self._cache is None:
                self.ensure_core()
                self._cache = self.compute_outputs()
            v = self._cache[family]
            return float(v if index is None else v[index])
        except Exception as exc:  # noqa: BLE001
            self.fail(f"cannot compute {family}: {exc}", recoverable=True)
            return math.nan

    def compute_outputs(self):
        """Return ``{family: value or array}`` at the current time and inputs."""
        raise NotImplementedError

    def local(self, family, i, j):
        return math.nan

    # -- errors -----------------------------------------------------------
    def fail(self, message, recoverable=False):
        """Log ``message`` with status Error; unrecoverable errors stick."""
        self.log(message, Fmi2Status.error)
        if not recoverable and self.error is None:
            self.error = message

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

    def exit_initialization_mode(self):
        try:
            self._validate()
            self.initialize()
        except Exception as exc:  # noqa: BLE001
            self.fail(f"{self.instance_name}: {exc}")
        self._cache = None
        self.state_changed()
        return Fmi2Status.ok if self.error is None else Fmi2Status.error

    def initialize(self):
        raise NotImplementedError

    def do_step(self, current_time, step_size):
        if self.error is not None:
            self.log(f"cannot step: {self.error}", Fmi2Status.discard)
            return False
        try:
            with np.errstate(all="ignore"):      # non-finite results are checked, not warned about
                msg = self.advance(float(current_time), float(step_size))
        except Exception as exc:  # noqa: BLE001
            msg = f"step at t = {current_time!r} failed: {exc}"
        if msg:
            self.log(msg, Fmi2Status.discard)
            return False
        self.time = float(current_time) + float(step_size)
        self._cache = None
        self.state_changed()
        return True

    def advance(self, t, h):
        """Integrate from ``t`` to ``t + h``; return an error message or None.

        Must not change the state when it returns a message.
        """
        raise NotImplementedError

    # -- FMU state --------------------------------------------------------
    def state_arrays(self):
        """``{name: ndarray}`` of everything that evolves (besides inputs and time)."""
        raise NotImplementedError

    def _get_fmu_state(self):
        return {"time": self.time, "error": self.error,
                "ports": {k: v.tolist() for k, v in self.ports.items()},
                "state": {k: np.asarray(v).tolist() for k, v in self.state_arrays().items()},
                "params": {k: v for k, v in self.params.as_dict().items()}}

    def _set_fmu_state(self, state):
        try:
            self.time = float(state["time"])
            self.error = state["error"]
            for k, v in state["ports"].items():
                self.ports[k][:] = v
            for k, v in state["params"].items():
                self.params.set(k, v)
            self.restore_state({k: np.array(v, dtype=float) for k, v in state["state"].items()})
            self._cache = None
            self.state_changed()
        except Exception as exc:  # noqa: BLE001
            self.fail(f"cannot restore the FMU state: {exc}", recoverable=True)

    def restore_state(self, arrays):
        raise NotImplementedError
