"""nnhfc's FMI binary (``nnhfc/native``): exports, status mapping, build errors."""

import ctypes
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from fmpy import read_model_description
from fmpy.fmi1 import FMICallException

from conftest import ROOT
from fmu_helpers import Instance
from nnhfc.native import NativeBuildError, compile_binary

#: Model-exchange-only functions, which a co-simulation FMU need not export
ME_ONLY = {"fmi2EnterEventMode", "fmi2NewDiscreteStates", "fmi2EnterContinuousTimeMode",
           "fmi2CompletedIntegratorStep", "fmi2SetTime", "fmi2SetContinuousStates",
           "fmi2GetDerivatives", "fmi2GetEventIndicators", "fmi2GetContinuousStates",
           "fmi2GetNominalsOfContinuousStates"}


@pytest.fixture(scope="module")
def binary(tmp_path_factory):
    try:
        return compile_binary(tmp_path_factory.mktemp("native") / "fmi2_python.so")
    except NativeBuildError as exc:
        pytest.skip(str(exc))


def test_exports_every_fmi2_co_simulation_function(binary):
    import fmpy
    text = (Path(fmpy.__file__).parent / "c-code" / "fmi2Functions.h").read_text()
    names = set(re.findall(r"FMI2_Export\s+\w+TYPE\s+(fmi2\w+);", text)) - ME_ONLY
    assert len(names) == 34, sorted(names)
    lib = ctypes.CDLL(str(binary))
    missing = [n for n in sorted(names) if not hasattr(lib, n)]
    assert missing == []


def test_a_missing_compiler_is_named(tmp_path, monkeypatch):
    monkeypatch.setenv("CC", "/nonexistent/cc")
    with pytest.raises(NativeBuildError, match=r"CC = '/nonexistent/cc': no such compiler"):
        compile_binary(tmp_path / "x.so", cache_dir=tmp_path / "cache")


def test_build_cli_names_a_missing_compiler(tmp_path):
    import os
    env = dict(os.environ, CC="/nonexistent/cc")
    r = subprocess.run([sys.executable, "-m", "nnhfc.cli", "build", "--out", str(tmp_path)],
                       capture_output=True, text=True, env=env)
    assert r.returncode != 0
    assert "CC = '/nonexistent/cc': no such compiler (or build with --binary pythonfmu)" in r.stderr


@pytest.fixture(scope="module")
def probe(tmp_path_factory, binary):
    """A toy slave (tests/data/status_probe_slave.py) built with pythonfmu and
    given the project's binary, in a fresh process."""
    out = tmp_path_factory.mktemp("probe")
    script = textwrap.dedent(f"""
        from pythonfmu.builder import FmuBuilder
        from nnhfc.native import install
        p = FmuBuilder.build_FMU({str(ROOT / 'tests' / 'data' / 'status_probe_slave.py')!r},
                                 dest={str(out)!r}, needsExecutionTool=False,
                                 canGetAndSetFMUstate=True, canSerializeFMUstate=True)
        install(p, {str(binary)!r})
        print(p)
    """)
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, check=True)
    return r.stdout.strip().splitlines()[-1]


def step(inst, mode, t=0.0):
    inst.set(mode=mode)
    inst.fmu.doStep(t, 0.5)


@pytest.mark.parametrize("mode, status, message", [
    (1, 3, "fmi2DoStep: ValueError: mode 1: a plain exception"),
    (2, 2, "fmi2DoStep: Discarded: mode 2: step refused"),
    (4, 2, None),
])
def test_exceptions_and_return_values_map_to_statuses(probe, capfd, mode, status, message):
    inst = Instance(probe, "probe").setup()
    step(inst, 0)
    saved = inst.fmu.getFMUstate()
    names = {2: "discard", 3: "error"}
    with pytest.raises(FMICallException, match=rf"fmi2DoStep failed with status {status} \({names[status]}\)"):
        step(inst, mode, t=0.5)
    out = capfd.readouterr().out
    if message:
        assert message in out, out
    if status == 2:
        # after a Discard the instance is in StepFailed: no step until a state is restored
        with pytest.raises(FMICallException, match=r"status 3 \(error\)"):
            inst.fmu.doStep(0.5, 0.5)
        assert "not allowed in state StepFailed (after fmi2Discard)" in capfd.readouterr().out
        inst.fmu.setFMUstate(saved)
        step(inst, 0, t=0.5)
        assert inst["x"] == 1.0
    else:
        # after an Error only reset and free: a step is refused (still Error, not Fatal)
        with pytest.raises(FMICallException, match=r"status 3 \(error\)"):
            inst.fmu.doStep(0.5, 0.5)
        assert "fmi2DoStep: not allowed in state Error (only in StepComplete)" in capfd.readouterr().out
        assert inst["x"] == 0.5                  # getters still answer
        inst.fmu.reset()                         # a reset makes a fresh instance
        inst.fmu.setupExperiment(startTime=0.0)
        inst.fmu.enterInitializationMode()
        inst.fmu.exitInitializationMode()
        step(inst, 0)
        assert inst["x"] == 0.5
    inst.close()


def test_a_returned_warning_and_logged_errors_reach_the_host(probe, capfd):
    inst = Instance(probe, "probe").setup()
    step(inst, 3)                                # fmpy accepts a Warning
    step(inst, 5, t=0.5)
    out = capfd.readouterr().out
    # fmpy prints a logged message as "[STATUS] text": status Error, the slave's own words
    assert "[ERROR] mode 5: logged error, step taken\n" in out, out
    assert inst["x"] == 1.0
    inst.close()


def test_errors_are_logged_with_logging_off(probe, capfd):
    md = read_model_description(probe)
    from fmpy import extract
    from fmpy.fmi2 import FMU2Slave
    unzip = extract(probe)
    fmu = FMU2Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier=md.coSimulation.modelIdentifier,
                    instanceName="quiet")
    fmu.instantiate(loggingOn=False)
    fmu.setupExperiment(startTime=0.0)
    fmu.enterInitializationMode()
    fmu.exitInitializationMode()
    fmu.setInteger([md.modelVariables[0].valueReference], [1])
    with pytest.raises(FMICallException):
        fmu.doStep(0.0, 0.5)
    assert "mode 1: a plain exception" in capfd.readouterr().out
    fmu.freeInstance()


def test_the_compiled_binary_is_cached_and_stale_builds_are_removed(tmp_path):
    cache = tmp_path / "cache"
    cache.mkdir()
    stale = cache / "fmi2_python-0000000000000000.so"
    stale.write_bytes(b"old")
    a = compile_binary(tmp_path / "a.so", cache_dir=cache)
    built = list(cache.glob("fmi2_python-*.so"))
    assert len(built) == 1 and not stale.exists()
    mtime = built[0].stat().st_mtime_ns
    b = compile_binary(tmp_path / "b.so", cache_dir=cache)          # from the cache: not rebuilt
    assert built[0].stat().st_mtime_ns == mtime
    assert a.read_bytes() == b.read_bytes() == built[0].read_bytes()
