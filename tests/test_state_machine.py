"""The FMI 2.0 co-simulation state machine (section 4.2.4), cell by cell.

For each state an instance can be in (Instantiated, InitializationMode,
StepComplete, Terminated, Error, and StepFailed after a Discard) and each call
of the API, a fresh instance is brought into the state, the call is made, and
then ``fmi2GetReal`` of an output shows the state the call left (allowed in all
states but Instantiated). Each cell is "allowed" (OK, Warning or Discard) or
"Error". :data:`TABLE` is the standard's table; the Modelica Reference FMUs
(``Feedthrough``, in ``../shared/tools``) give the same cells, which checks the
table against an implementation nobody here wrote. A call a state does not allow
is fmi2Error and leaves the instance in Error, from which a state saved before
restores it (the standard's rule, and the README's "a host's mistakes change
nothing").
"""

from ctypes import byref, c_char, c_double, c_int, c_size_t, c_uint, c_void_p

import numpy as np
import pytest
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

from tests.fmu_helpers import Instance

CTRL, PLANT = "NNHybridController.fmu", "ConstrainedArm.fmu"
STATES = ("instantiated", "initializationMode", "stepComplete", "terminated", "error", "stepFailed")
A, E = "allowed", "Error"

#: state -> call -> (the call's outcome, then fmi2GetReal's): the standard's table
TABLE = {
    "instantiated": {
        "SetupExperiment": (A, E), "EnterInitializationMode": (A, A), "ExitInitializationMode": (E, A),
        "Terminate": (E, A), "Reset": (A, E), "GetReal": (E, A), "SetReal": (A, E), "GetFMUstate": (A, E),
        "SetFMUstate": (A, A), "SerializedFMUstateSize": (A, E), "SerializeFMUstate": (A, E),
        "DeSerializeFMUstate": (A, E), "FreeFMUstate": (A, E), "SetDebugLogging": (A, E),
        "GetRealStatus": (E, A), "GetBooleanStatus": (E, A), "CancelStep": (E, A), "DoStep": (E, A)},
    "initializationMode": {
        "SetupExperiment": (E, A), "EnterInitializationMode": (E, A), "ExitInitializationMode": (A, A),
        "Terminate": (E, A), "Reset": (A, E), "GetReal": (A, A), "SetReal": (A, A), "GetFMUstate": (A, A),
        "SetFMUstate": (A, A), "SerializedFMUstateSize": (A, A), "SerializeFMUstate": (A, A),
        "DeSerializeFMUstate": (A, A), "FreeFMUstate": (A, A), "SetDebugLogging": (A, A),
        "GetRealStatus": (E, A), "GetBooleanStatus": (E, A), "CancelStep": (E, A), "DoStep": (E, A)},
    "stepComplete": {
        "SetupExperiment": (E, A), "EnterInitializationMode": (E, A), "ExitInitializationMode": (E, A),
        "Terminate": (A, A), "Reset": (A, E), "GetReal": (A, A), "SetReal": (A, A), "GetFMUstate": (A, A),
        "SetFMUstate": (A, A), "SerializedFMUstateSize": (A, A), "SerializeFMUstate": (A, A),
        "DeSerializeFMUstate": (A, A), "FreeFMUstate": (A, A), "SetDebugLogging": (A, A),
        "GetRealStatus": (A, A), "GetBooleanStatus": (A, A), "CancelStep": (E, A), "DoStep": (A, A)},
    "terminated": {
        "SetupExperiment": (E, A), "EnterInitializationMode": (E, A), "ExitInitializationMode": (E, A),
        "Terminate": (E, A), "Reset": (A, E), "GetReal": (A, A), "SetReal": (E, A), "GetFMUstate": (A, A),
        "SetFMUstate": (A, A), "SerializedFMUstateSize": (A, A), "SerializeFMUstate": (A, A),
        "DeSerializeFMUstate": (A, A), "FreeFMUstate": (A, A), "SetDebugLogging": (A, A),
        "GetRealStatus": (A, A), "GetBooleanStatus": (A, A), "CancelStep": (E, A), "DoStep": (E, A)},
    "error": {
        "SetupExperiment": (E, A), "EnterInitializationMode": (E, A), "ExitInitializationMode": (E, A),
        "Terminate": (E, A), "Reset": (A, E), "GetReal": (A, A), "SetReal": (E, A), "GetFMUstate": (A, A),
        "SetFMUstate": (A, A), "SerializedFMUstateSize": (A, A), "SerializeFMUstate": (A, A),
        "DeSerializeFMUstate": (A, A), "FreeFMUstate": (A, A), "SetDebugLogging": (A, A),
        "GetRealStatus": (A, A), "GetBooleanStatus": (A, A), "CancelStep": (E, A), "DoStep": (E, A)},
    "stepFailed": {
        "SetupExperiment": (E, A), "EnterInitializationMode": (E, A), "ExitInitializationMode": (E, A),
        "Terminate": (A, A), "Reset": (A, E), "GetReal": (A, A), "SetReal": (E, A), "GetFMUstate": (A, A),
        "SetFMUstate": (A, A), "SerializedFMUstateSize": (A, A), "SerializeFMUstate": (A, A),
        "DeSerializeFMUstate": (A, A), "FreeFMUstate": (A, A), "SetDebugLogging": (A, A),
        "GetRealStatus": (A, A), "GetBooleanStatus": (A, A), "CancelStep": (E, A), "DoStep": (E, A)},
}


class Prober:
    """Raw FMI calls on fresh instances of one FMU (no fmpy status checks)."""

    def __init__(self, path):
        self.md = read_model_description(str(path))
        self.dir = extract(str(path))
        variables = self.md.modelVariables
        reals = [v for v in variables if v.type == "Real"]
        self.input = next(v.valueReference for v in reals if v.causality == "input")
        self.output = next(v.valueReference for v in reals if v.causality == "output")
        saver = self.new()
        self.to_state(saver, "stepComplete")
        self.saved = c_void_p()
        self.raw(saver, "GetFMUstate", byref(self.saved))
        self.size = c_size_t()
        self.raw(saver, "SerializedFMUstateSize", self.saved, byref(self.size))
        self.bytes = (c_char * self.size.value)()
        self.raw(saver, "SerializeFMUstate", self.saved, self.bytes, self.size)
        self.saver = saver

    def new(self):
        f = FMU2Slave(guid=self.md.guid, unzipDirectory=self.dir,
                      modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName="probe")
        f.instantiate()
        return f

    @staticmethod
    def raw(f, name, *args):
        return getattr(f.dll, "fmi2" + name)(f.component, *args)

    def set_input(self, f, value):
        return self.raw(f, "SetReal", (c_uint * 1)(self.input), c_size_t(1), (c_double * 1)(value))

    def get_output(self, f):
        return self.raw(f, "GetReal", (c_uint * 1)(self.output), c_size_t(1), (c_double * 1)())

    def to_state(self, f, state):
        raw = self.raw
        if state == "instantiated":
            return
        raw(f, "SetupExperiment", 0, c_double(0.0), c_double(0.0), 0, c_double(0.0))
        raw(f, "EnterInitializationMode")
        if state == "initializationMode":
            return
        raw(f, "ExitInitializationMode")
        statuses = {"terminated": lambda: raw(f, "Terminate"),
                    "error": lambda: raw(f, "DoStep", c_double(0.0), c_double(-1.0), 1),
                    # a step of 1e9 sub-steps: discarded at once, the inputs left finite
                    "stepFailed": lambda: raw(f, "DoStep", c_double(0.0), c_double(1e6), 1)}
        if state in statuses:
            expected = {"terminated": 0, "error": 3, "stepFailed": 2}[state]
            assert statuses[state]() == expected, state

    def call(self, f, name):
        raw = self.raw
        calls = {
            "SetupExperiment": lambda: raw(f, "SetupExperiment", 0, c_double(0.0), c_double(0.0), 0, c_double(0.0)),
            "EnterInitializationMode": lambda: raw(f, "EnterInitializationMode"),
            "ExitInitializationMode": lambda: raw(f, "ExitInitializationMode"),
            "Terminate": lambda: raw(f, "Terminate"),
            "Reset": lambda: raw(f, "Reset"),
            "GetReal": lambda: self.get_output(f),
            "SetReal": lambda: self.set_input(f, 0.0),
            "GetFMUstate": lambda: raw(f, "GetFMUstate", byref(c_void_p())),
            "SetFMUstate": lambda: raw(f, "SetFMUstate", self.saved),
            "SerializedFMUstateSize": lambda: raw(f, "SerializedFMUstateSize", self.saved, byref(c_size_t())),
            "SerializeFMUstate": lambda: raw(f, "SerializeFMUstate", self.saved,
                                             (c_char * self.size.value)(), self.size),
            "DeSerializeFMUstate": lambda: raw(f, "DeSerializeFMUstate", self.bytes, self.size, byref(c_void_p())),
            "FreeFMUstate": lambda: raw(f, "FreeFMUstate", byref(c_void_p())),
            "SetDebugLogging": lambda: raw(f, "SetDebugLogging", 0, c_size_t(0), None),
            "GetRealStatus": lambda: raw(f, "GetRealStatus", 2, byref(c_double())),       # lastSuccessfulTime
            "GetBooleanStatus": lambda: raw(f, "GetBooleanStatus", 3, byref(c_int())),    # terminated
            "CancelStep": lambda: raw(f, "CancelStep"),
            "DoStep": lambda: raw(f, "DoStep", c_double(0.0), c_double(1e-3), 1),
        }
        return calls[name]()

    def cell(self, state, name):
        f = self.new()
        self.to_state(f, state)
        outcome = self.call(f, name)
        after = self.get_output(f)
        f.freeInstance()
        def classify(status):
            return E if status == 3 else (A if status in (0, 1, 2) else f"status {status}")
        return classify(outcome), classify(after)

    def table(self):
        return {state: {name: self.cell(state, name) for name in TABLE[state]} for state in STATES}


@pytest.mark.parametrize("fmu", [CTRL, PLANT])
def test_every_cell_of_the_state_table(dist, fmu, capfd):
    got = Prober(dist / fmu).table()
    capfd.readouterr()
    wrong = {(state, name): (got[state][name], TABLE[state][name])
             for state in STATES for name in TABLE[state] if got[state][name] != TABLE[state][name]}
    assert not wrong, wrong
    assert sum(len(row) for row in TABLE.values()) == 108


def test_the_table_is_the_reference_fmus(tools, capfd):
    """The Modelica Reference FMUs' Feedthrough (FMI 2.0) gives every cell of TABLE that
    it can reach: all but StepFailed (none of its steps discards; the Reference FMUs'
    masks leave the setters out of StepFailed, as TABLE does)."""
    reachable = [state for state in STATES if state != "stepFailed"]
    prober = Prober(tools / "reference-fmus" / "fmi2" / "Feedthrough.fmu")
    got = {state: {name: prober.cell(state, name) for name in TABLE[state]} for state in reachable}
    capfd.readouterr()
    assert got == {state: TABLE[state] for state in reachable}


def test_a_refused_call_names_the_state_and_where_it_is_allowed(dist, capfd):
    inst = Instance(dist / CTRL, "seq")
    inst.fmu.setupExperiment(startTime=0.0)
    status = Prober.raw(inst.fmu, "ExitInitializationMode")
    assert status == 3
    out = capfd.readouterr().out
    assert ("fmi2ExitInitializationMode: not allowed in state Instantiated (only in InitializationMode)"
            in out), out
    # and the instance is in Error now: only what Error allows
    assert Prober.raw(inst.fmu, "EnterInitializationMode") == 3
    assert "fmi2EnterInitializationMode: not allowed in state Error (only in Instantiated)" in capfd.readouterr().out
    inst.fmu.freeInstance()


def _trajectory(inst, steps, k0=0, h=1e-3):
    out = []
    for k in range(k0, k0 + steps):
        inst.fmu.doStep(k * h, h)
        out.append(inst.get(["tau[1]", "tau[2]", "W_norm", "e[1]"]))
    return np.array(out)


@pytest.mark.parametrize("mistake", ["unknown value reference", "call out of order", "bad step size"])
def test_a_state_saved_before_an_error_restores_the_run_bit_for_bit(dist, capfd, mistake):
    """Saved state, a host mistake (fmi2Error, state Error), fmi2SetFMUstate, steps on:
    the same doubles as the run without the mistake."""
    clean = Instance(dist / CTRL, "clean").setup()
    expected = _trajectory(clean, 400)
    clean.close()

    inst = Instance(dist / CTRL, "mistaken").setup()
    first = _trajectory(inst, 200)
    saved = inst.fmu.getFMUstate()
    status = {"unknown value reference": lambda: Prober.raw(inst.fmu, "SetReal", (c_uint * 1)(999999), c_size_t(1),
                                                            (c_double * 1)(1.0)),
              "call out of order": lambda: Prober.raw(inst.fmu, "EnterInitializationMode"),
              "bad step size": lambda: Prober.raw(inst.fmu, "DoStep", c_double(0.2), c_double(-1.0), 1)}[mistake]()
    assert status == 3
    assert Prober.raw(inst.fmu, "DoStep", c_double(0.2), c_double(1e-3), 1) == 3     # Error: no steps
    capfd.readouterr()
    inst.fmu.setFMUstate(saved)
    rest = _trajectory(inst, 200, k0=200)
    np.testing.assert_array_equal(np.vstack([first, rest]), expected)
    inst.fmu.freeFMUstate(saved)
    inst.close()
