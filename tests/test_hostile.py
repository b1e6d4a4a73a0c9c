"""Hostile input to the FMUs: edited FMU states, absurd gains, steps too long to take,
files that are not what they claim. Each is refused with a message naming the value,
and changes nothing."""

import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from fmpy.fmi1 import FMICallException

from tests.conftest import ROOT
from tests.fmu_helpers import Instance

CTRL, PLANT = "NNHybridController.fmu", "ConstrainedArm.fmu"


def _run(inst, steps, k0=0, h=1e-3):
    for k in range(k0, k0 + steps):
        inst.fmu.doStep(k * h, h)


def _edited(inst, into=None, **params):
    """A state of ``inst`` with ``params`` changed (a real or a string parameter of the
    controller), sealed again (tests/native_state.py): data as an outsider can make it;
    deserialized by ``into`` (default ``inst``: a state handle belongs to the library that
    made it, and each Instance loads its own copy of the FMU)."""
    from native_state import decode, encode, parameter_slots

    from fmu_controller.law import ControllerParameters
    state = decode(inst.fmu.serializeFMUstate(inst.fmu.getFMUstate()))
    p, s = parameter_slots(ControllerParameters(2))
    for name, value in params.items():
        if isinstance(value, str):
            state["S"][s[name]] = value
        else:
            state["P"][p[name]] = float(value)
    return (into or inst).fmu.deSerializeFMUstate(encode(state))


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
    fresh = Instance(dist / CTRL, "fresh")
    bad = _edited(source, into=fresh, Kf=-1.0)
    capfd.readouterr()
    with pytest.raises(FMICallException, match=r"fmi2SetFMUstate failed with status 3"):
        fresh.fmu.setFMUstate(bad)
    assert "Kf = -1.0: must be >= 0" in capfd.readouterr().out
    fresh.fmu.freeInstance()

    fresh = Instance(dist / CTRL, "fresh5")
    fresh.fmu.setFMUstate(_edited(source, into=fresh, Kf=5.0))
    assert fresh["Kf"] == 5.0
    _run(fresh, 10, k0=20)
    reference = Instance(dist / CTRL, "ref5").setup(Kf=5.0)
    reference.fmu.setFMUstate(_edited(source, into=reference, Kf=5.0))
    _run(reference, 10, k0=20)
    names = ["tau[1]", "tau[2]", "W_norm", "lambda_err[1]"]
    assert fresh.get(names) == reference.get(names)
    # and Kf matters here: with Kf = 2 the torque differs
    two = Instance(dist / CTRL, "two")
    two.fmu.setFMUstate(two.fmu.deSerializeFMUstate(source.fmu.serializeFMUstate(source.fmu.getFMUstate())))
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
    # both printed to 3 significant digits: each within 0.5 % of its value, the product within 1 %
    assert seconds == pytest.approx(999000 * per_step_us * 1e-6, rel=1e-2)
    assert seconds > 0.25


# -- files the FMU reads and writes ----------------------------------------------------------------

def test_weights_out_that_cannot_be_written_is_fmi2Error_at_terminate(dist, capfd, tmp_path):
    """The weights would be lost (no host reads a log): fmi2Terminate is fmi2Error, naming
    the path and why. Before, it returned fmi2OK."""
    for target, why in ((tmp_path, "it is a directory"), (tmp_path / "missing" / "w.json", "No such file"),
                        (Path("/dev/null"), "it is not a regular file")):
        inst = Instance(dist / CTRL, "w").setup(weights_out=str(target))
        _run(inst, 3)
        capfd.readouterr()
        with pytest.raises(FMICallException, match=r"fmi2Terminate failed with status 3"):
            inst.fmu.terminate()
        out = capfd.readouterr().out
        assert f"fmi2Terminate: the weights are not saved: weights_out = {str(target)!r}: cannot be written" in out
        assert why in out, out
        inst.fmu.freeInstance()
    assert Path("/dev/null").is_char_device()                       # left as it was


def test_a_failed_save_leaves_the_old_weights_file_whole(tmp_path, monkeypatch):
    """A full disk halfway through the write: the old file is still there, whole, and no
    temporary file is left (the write goes to a temporary file renamed over it)."""
    import fmu_controller.weights as weights
    path = tmp_path / "w.json"
    weights.save_weights(path, np.ones((11, 2)), np.ones((6, 10)))
    good = path.read_bytes()

    real_fdopen = os.fdopen

    class FullDisk:
        def __init__(self, fh):
            self.fh = fh

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self.fh.close()

        def write(self, text):
            self.fh.write(text[: len(text) // 2])
            raise OSError(28, "No space left on device")

    monkeypatch.setattr(weights.os, "fdopen", lambda fd, mode: FullDisk(real_fdopen(fd, mode)))
    with pytest.raises(weights.WeightsError, match=r"weights_out = .*w\.json': cannot be written "
                                                   r"\(No space left on device\)"):
        weights.save_weights(path, np.zeros((11, 2)), np.zeros((6, 10)))
    assert path.read_bytes() == good
    assert sorted(p.name for p in tmp_path.iterdir()) == ["w.json"]


READ_PROBE = """
import resource, sys, time
sys.path[:0] = [{tests!r}, {root!r}]
from tests.fmu_helpers import Instance
from fmpy.fmi1 import FMICallException
t0 = time.perf_counter()
inst = Instance({fmu!r}, "x")
try:
    inst.setup(weights_file={path!r})
    print("OK")
except FMICallException as exc:
    print(exc)
print("seconds", time.perf_counter() - t0)
print("maxrss_kib", resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)
"""


def _read_weights_in_a_subprocess(dist, path):
    code = READ_PROBE.format(tests=str(ROOT / "tests"), root=str(ROOT), fmu=str(dist / CTRL), path=str(path))
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    lines = r.stdout.strip().splitlines()
    return lines, float(lines[-2].split()[1]), int(lines[-1].split()[1])


@pytest.mark.parametrize("kind", ["fifo", "device", "sparse", "nested"])
def test_a_weights_file_that_is_not_a_sane_regular_file_is_refused_at_once(dist, tmp_path, kind):
    """A FIFO blocked fmi2ExitInitializationMode forever, /dev/zero read until memory ran
    out, a 2 GB sparse file took 19 s and 4.3 GB, deep nesting gave a recursion error
    without the variable's name. Each is fmi2Error naming weights_file and why, before
    anything is read (the process is checked for the memory it took; the subprocess's
    timeout guards against a hang)."""
    if kind == "fifo":
        path = tmp_path / "fifo"
        os.mkfifo(path)
        why = "is a FIFO, not a regular file"
    elif kind == "device":
        path = Path("/dev/zero")
        why = "is a device, not a regular file"
    elif kind == "sparse":
        path = tmp_path / "sparse.json"
        with open(path, "wb") as fh:
            fh.truncate(2 * 1024 ** 3)
        why = f"is {2 * 1024 ** 3} bytes, more than a weights file's 16777216 at most"
    else:
        path = tmp_path / "nested.json"
        path.write_text("[" * 200_000 + "]" * 200_000)
        why = "not a JSON weights file (nested too deeply)"
    lines, seconds, maxrss_kib = _read_weights_in_a_subprocess(dist, path)
    text = "\n".join(lines)
    assert "fmi2ExitInitializationMode failed with status 3" in text, text
    assert f"weights_file = {str(path)!r}: {why}" in text, text
    # memory: that of the same process reading a good weights file, within 64 MiB (reading the
    # sparse file took 4.3 GB, /dev/zero all there was)
    import fmu_controller.weights as weights
    good = tmp_path / "good.json"
    weights.save_weights(good, np.zeros((11, 2)), np.zeros((6, 10)))
    ok_lines, _, baseline_kib = _read_weights_in_a_subprocess(dist, good)
    assert "OK" in ok_lines, ok_lines
    assert maxrss_kib < baseline_kib + 64 * 1024, (maxrss_kib, baseline_kib)


def test_a_local_read_in_initialization_mode_does_not_read_the_weights_file(dist, capfd, tmp_path):
    """Reading W[1,1] before fmi2ExitInitializationMode built the whole core and so read
    weights_file. Now it is NaN with a warning; the file is read at initialization."""
    import fmu_controller.weights as weights
    path = tmp_path / "w.json"
    weights.save_weights(path, np.full((11, 2), 0.5), np.full((6, 10), 0.25))
    inst = Instance(dist / CTRL, "local")
    inst.fmu.setupExperiment(startTime=0.0)
    inst.fmu.enterInitializationMode()
    inst.set(weights_file=str(path))
    path.unlink()                                  # a read now would fail
    assert math.isnan(inst["W[1,1]"])
    assert "W[1,1]: the start weights come from weights_file" in capfd.readouterr().out
    weights.save_weights(path, np.full((11, 2), 0.5), np.full((6, 10), 0.25))
    inst.fmu.exitInitializationMode()
    assert inst["W[1,1]"] == 0.5 and inst["V[6,10]"] == 0.25
    inst.close()
