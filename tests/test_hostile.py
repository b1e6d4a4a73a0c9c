"""Hostile input to the FMUs: edited FMU states, absurd gains, steps too long to take,
files that are not what they claim. Each is refused with a message naming the value,
and changes nothing."""

import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest
from fmpy.fmi1 import FMICallException

from tests.conftest import ROOT
from tests.fmu_helpers import Instance

CTRL, PLANT = "NNHybridController.fmu", "ConstrainedArm.fmu"


def _run(inst, steps, k0=0, h=1e-3):
    for k in range(k0, k0 + steps):
        inst.fmu.doStep(k * h, h)


def _edited(inst, **params):
    state = json.loads(inst.fmu.serializeFMUstate(inst.fmu.getFMUstate()))
    state["params"].update(params)
    return inst.fmu.deSerializeFMUstate(json.dumps(state).encode())


# -- FMU states are data ---------------------------------------------------------------------------

@pytest.mark.parametrize("param, value", [("Kf", -1.0), ("Kf", 5.0), ("Kf", math.nan),
                                          ("weights_out", "/tmp/elsewhere.json")])
def test_an_edited_state_cannot_change_a_parameter_of_an_initialized_instance(dist, capfd, param, value):
    inst = Instance(dist / CTRL, "ctrl").setup()
    _run(inst, 10)
    own = inst.fmu.getFMUstate()
    handle = _edited(inst, **{param: value})
    capfd.readouterr()
    with pytest.raises(FMICallException, match=r"fmi2SetFMUstate failed with status 3"):
        inst.fmu.setFMUstate(handle)
    out = capfd.readouterr().out
    current = {"Kf": "2.0", "weights_out": "''"}[param]
    assert f"it was made with {param} = {value!r}, this instance has {param} = {current}" in out, out
    assert "parameters are fixed after initialization" in out
    assert inst["Kf"] == 2.0
    inst.fmu.setFMUstate(own)                    # from Error, its own state goes on
    _run(inst, 5, k0=10)
    inst.close()


def test_an_edited_state_into_a_fresh_instance_is_validated_and_then_used(dist, capfd):
    """Into an instance not yet initialized (fmusim --initial-fmu-state-file) a state's
    parameters are set as fmi2Set* would and validated as fmi2ExitInitializationMode
    would: Kf = -1 is refused by name; Kf = 5 is what the instance then reports and uses
    (its outputs are those of an instance initialized with Kf = 5 given the same state)."""
    source = Instance(dist / CTRL, "src").setup()
    _run(source, 20)
    bad = _edited(source, Kf=-1.0)
    fresh = Instance(dist / CTRL, "fresh")
    capfd.readouterr()
    with pytest.raises(FMICallException, match=r"fmi2SetFMUstate failed with status 3"):
        fresh.fmu.setFMUstate(bad)
    assert "Kf = -1.0: must be >= 0" in capfd.readouterr().out
    fresh.fmu.freeInstance()

    five = _edited(source, Kf=5.0)
    fresh = Instance(dist / CTRL, "fresh5")
    fresh.fmu.setFMUstate(five)
    assert fresh["Kf"] == 5.0
    _run(fresh, 10, k0=20)
    reference = Instance(dist / CTRL, "ref5").setup(Kf=5.0)
    reference.fmu.setFMUstate(_edited(source, Kf=5.0))
    _run(reference, 10, k0=20)
    names = ["tau[1]", "tau[2]", "W_norm", "lambda_err[1]"]
    assert fresh.get(names) == reference.get(names)
    # and Kf matters here: with Kf = 2 the torque differs
    two = Instance(dist / CTRL, "two")
    two.fmu.setFMUstate(source.fmu.getFMUstate())
    _run(two, 10, k0=20)
    assert two.get(names) != fresh.get(names)
    for inst in (source, fresh, reference, two):
        inst.close()


# -- outputs are finite or an error ----------------------------------------------------------------

@pytest.mark.parametrize("fmu, param, value", [
    (CTRL, "Kf", 1e308), (CTRL, "Kz", 1e308), (CTRL, "a[2]", 1e308), (CTRL, "q1_offset[1]", 1e6),
    (CTRL, "Kv", 1e308),
])
def test_absurd_but_finite_gains_never_give_a_non_finite_output_with_ok(dist, capfd, fmu, param, value):
    """Each of these made tau = +-inf with fmi2OK. Now reading a non-finite output is
    fmi2Error naming it (or the parameter is refused at initialization); a finite
    output is what the law gives."""
    inst = Instance(dist / fmu, "absurd")
    try:
        inst.setup(**{param: value})
    except FMICallException:
        assert f"{param} = " in capfd.readouterr().out
        inst.fmu.freeInstance()
        return
    inst.set(**{"q[1]": 1.1, "q[2]": -1.8, "lambda[1]": 10.0})
    names = [n for n, v in inst.vars.items() if v.causality == "output"]
    try:
        values = inst.get(names)
    except FMICallException as exc:
        assert "fmi2GetReal failed with status 3" in str(exc)
        out = capfd.readouterr().out
        assert "is not finite (a parameter or input out of range)" in out, out
        assert "cannot compute the outputs at t = 0.0: output " in out
    else:
        assert all(math.isfinite(v) for v in values), dict(zip(names, values))
    inst.fmu.freeInstance()


# -- the work of one call is bounded in time -------------------------------------------------------

STEP_PROBE = """
import sys, time
sys.path[:0] = [{tests!r}, {root!r}]
from tests.fmu_helpers import Instance
from fmpy.fmi1 import FMICallException
inst = Instance({fmu!r}, "x").setup()
for k in range(50):
    inst.fmu.doStep(k * 1e-3, 1e-3)
saved = inst.fmu.getFMUstate()
before = inst.get(["q[1]"] if "Arm" in {fmu!r} else ["W_norm"])
try:
    inst.fmu.doStep(0.05, {h!r})
    print("OK")
except FMICallException as exc:
    print(exc)
inst.fmu.setFMUstate(saved)
print(inst.get(["q[1]"] if "Arm" in {fmu!r} else ["W_norm"]) == before)
inst.fmu.doStep(0.05, 0.01)          # a step of ten sub-steps goes on
print("then", "ok")
"""


@pytest.mark.parametrize("fmu", [CTRL, PLANT])
def test_a_step_predicted_to_take_too_long_is_discarded_at_once(dist, fmu):
    """h = 999 s is 999,000 sub-steps (5 s alone, over 30 s on a loaded machine): the
    FMU predicts the call's time from the measured cost of a sub-step and discards it
    at once with the prediction (the subprocess's timeout guards against a hang)."""
    code = STEP_PROBE.format(tests=str(ROOT / "tests"), root=str(ROOT), fmu=str(dist / fmu), h=999.0)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    lines = r.stdout.strip().splitlines()
    assert "fmi2DoStep failed with status 2 (discard)" in lines[-3], r.stdout
    assert lines[-2] == "True" and lines[-1] == "then ok"
    logged = [line for line in r.stdout.splitlines() if line.startswith("[DISCARD]")]
    assert len(logged) == 1
    message = logged[0]
    assert "fmi2DoStep: communicationStepSize = 999.0 would take 999000 sub-steps of max_substep = 0.001" in message
    assert "at most 0.25 s per call: take shorter steps" in message
    seconds = float(message.split(", about ")[1].split(" s at ")[0])
    per_step_us = float(message.split(" s at ")[1].split(" us each")[0])
    assert seconds == pytest.approx(999000 * per_step_us * 1e-6, rel=2e-3)    # printed to 3 digits
    assert seconds > 0.25
