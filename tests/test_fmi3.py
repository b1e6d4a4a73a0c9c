"""The FMI 3.0 FMUs (``nnhfc build --fmi 3``): their model description, the same
numbers as the FMI 2.0 FMUs to the bit in the project's master, FMU state across
instances, the statuses of bad input, and outside importers (fmpy, fmusim)."""

import json
import shutil
import subprocess
import sys
import zipfile

import numpy as np
import pytest
from fmpy import extract, read_model_description, simulate_fmu
from fmpy.fmi1 import FMICallException
from fmpy.fmi3 import FMU3Slave
from fmpy.validation import validate_fmu

from experiments.runs import run_system
from nnhfc.fmi3 import DIMENSIONS, structural_parameters
from ssp.package import SSP_NAME

CTRL, PLANT = "NNHybridController.fmu", "ConstrainedArm.fmu"


class Instance3:
    """One FMI 3.0 instance by variable name; every logged message kept in ``log``."""

    def __init__(self, path, name="inst", unzip=None, **instantiate):
        self.md = read_model_description(str(path))
        self.unzip = unzip or extract(str(path))
        self.fmu = FMU3Slave(guid=self.md.guid, unzipDirectory=self.unzip,
                             modelIdentifier=self.md.coSimulation.modelIdentifier, instanceName=name)
        self.vars = {v.name: v for v in self.md.modelVariables}
        self.log = []
        self.fmu.instantiate(loggingOn=True, logMessage=self._log, **instantiate)

    def _log(self, env, status, category, message):
        self.log.append((status, message.decode()))

    def vr(self, name):
        return self.vars[name].valueReference

    def size(self, name):
        v = self.vars[name]
        return int(np.prod([int(d.start if d.start is not None else d.variable.start)
                            for d in v.dimensions])) if v.dimensions else 1

    def setup(self, **params):
        self.fmu.enterInitializationMode(startTime=0.0)
        for name, value in params.items():
            self.set(name, value)
        self.fmu.exitInitializationMode()
        return self

    def set(self, name, value):
        t = self.vars[name].type
        values = list(np.ravel(value)) if t == "Float64" else [value]
        getattr(self.fmu, f"set{t}")([self.vr(name)], values)

    def get(self, name):
        return np.array(self.fmu.getFloat64([self.vr(name)], nValues=self.size(name)))

    def messages(self):
        return " | ".join(m for _, m in self.log)

    def close(self):
        self.fmu.freeInstance()
        shutil.rmtree(self.unzip, ignore_errors=True)


# -- the model description -------------------------------------------------

@pytest.mark.parametrize("fmu", [CTRL, PLANT])
def test_fmpy_validate_finds_no_problem(dist3, fmu):
    assert validate_fmu(str(dist3 / fmu)) == []


def test_array_shapes_are_the_weights_shapes(dist3):
    """W is (N_h + 1) x n and V (5p + 1) x N_h (theory N2, interface.md), from the
    Dimensions' structural parameters; V read in one fmi3GetFloat64 after initialization
    is V(0) ~ U[-1, 1] of numpy's default_rng(weight_seed) (benchmark.md) in row-major
    order, drawn here independently of the FMU."""
    md = read_model_description(str(dist3 / CTRL))
    v = {x.name: x for x in md.modelVariables}

    def shape(name):
        return tuple(int(d.variable.start) for d in v[name].dimensions)

    sizes = structural_parameters(2, 10)
    assert shape("W") == (sizes["N_h"] + 1, 2) == (11, 2)
    assert shape("V") == (5 * 1 + 1, sizes["N_h"]) == (6, 10)
    for name in ("q", "dq", "tau"):
        assert shape(name) == (2,)
    for d in v["W"].dimensions:
        assert d.variable.causality == "structuralParameter" and d.variable.type == "UInt64"
    assert {v["q"].unit, v["tau"].unit, v["lambda"].unit, v["a"].unit} == {"rad", "N.m", "N", "m"}
    assert v["time"].causality == "independent"
    a = Instance3(dist3 / CTRL, "a").setup(weight_seed=7)
    V0 = np.random.default_rng(7).uniform(-1.0, 1.0, shape("V"))
    assert np.array_equal(a.get("V").reshape(shape("V")), V0)
    assert np.array_equal(a.get("W"), np.zeros(22))
    a.close()


def test_model_structure_is_the_fmi2_dependencies(dist3):
    """tau depends on the controller's inputs, lambda_true on tau and tau_d, q, dq and
    lambda on nothing (interface.md), by FMI 3.0 value reference."""
    deps = {}
    for fmu in (CTRL, PLANT):
        md = read_model_description(str(dist3 / fmu))
        deps[fmu] = {u.variable.name: sorted(d.name for d in u.dependencies) for u in md.outputs}
    assert deps[PLANT]["lambda_true"] == ["tau", "tau_d"]
    assert deps[PLANT]["q"] == deps[PLANT]["dq"] == deps[PLANT]["lambda"] == []
    assert deps[CTRL]["tau"] == sorted(["q", "dq", "lambda", "q1_ref", "dq1_ref", "ddq1_ref", "lambda_ref"])


def test_every_indexed_family_has_dimensions(dist3):
    md = read_model_description(str(dist3 / CTRL))
    arrays = {v.name for v in md.modelVariables if v.dimensions}
    assert arrays <= set(DIMENSIONS) and {"W", "V", "q", "tau", "lambda"} <= arrays


def test_fmu_carries_its_native_libraries_only_for_fmi3(dist3):
    """FMI 3.0's platform folders only: x86-64 Linux always, aarch64 Linux and x86-64
    Windows where the build had their toolchain; no FMI 2.0 folder, no kernel library
    of the old Python flavour."""
    from nnhfc.native_fmu import platforms
    with zipfile.ZipFile(dist3 / CTRL) as z:
        names = {n for n in z.namelist() if n.startswith("binaries/")}
    want = {f"binaries/{p}/NNHybridController{'.dll' if p.endswith('windows') else '.so'}" for p in platforms()[0]}
    assert names == want and "binaries/x86_64-linux/NNHybridController.so" in names


# -- the same numbers as FMI 2.0 --------------------------------------------

@pytest.mark.parametrize("variant, stop", [(None, 4.0), ("IdealSensing", 4.0), ("ThreeLinkWall", 0.5),
                                           ("TwoLinkCircle", 0.5), ("CompliantWall", 0.3)])
def test_fmi3_pair_gives_the_fmi2_pair_results_bit_for_bit(dist, dist3, variant, stop):
    """Same slaves, same kernels, same order of operations: every recorded signal equal, in
    every variant of the SSP (the three-joint FMUs of ThreeLinkWall included)."""
    two, _ = run_system(dist / SSP_NAME, variant, stop=stop)
    three, _ = run_system(dist3 / SSP_NAME, variant, stop=stop)
    assert two.names == three.names
    assert np.array_equal(two.data, three.data)


def test_python_and_c_loops_agree_on_fmi3(dist3):
    native, _ = run_system(dist3 / SSP_NAME, stop=2.0)
    python, _ = run_system(dist3 / SSP_NAME, stop=2.0, native=False)
    assert np.array_equal(native.data, python.data)


def test_fmi3_controller_with_fmi2_plant(dist, dist3, tmp_path):
    """An SSP whose controller is FMI 3.0 and plant FMI 2.0 runs, with the same results."""
    mixed = tmp_path / "mixed.ssp"
    with zipfile.ZipFile(dist / SSP_NAME) as src, zipfile.ZipFile(mixed, "w") as dst:
        for info in src.infolist():
            data = src.read(info.filename)
            if info.filename == f"resources/{CTRL}":
                data = (dist3 / CTRL).read_bytes()
            dst.writestr(info, data)
    two, _ = run_system(dist / SSP_NAME, stop=2.0)
    both, _ = run_system(mixed, stop=2.0)
    assert np.array_equal(two.data, both.data)


def test_weights_read_as_2d_arrays_are_the_fmi2_elements(dist, dist3):
    """W read in one fmi3GetFloat64 (row-major) is the FMI 2.0 FMU's W[i,j] after the same steps."""
    from fmu_helpers import Instance
    i2 = Instance(dist / CTRL, "two").setup()
    i3 = Instance3(dist3 / CTRL, "three").setup()
    for k in range(50):
        i2.fmu.doStep(k * 1e-3, 1e-3)
        i3.fmu.doStep(k * 1e-3, 1e-3)
    W3 = i3.get("W").reshape(11, 2)
    W2 = np.array([[i2[f"W[{i},{j}]"] for j in (1, 2)] for i in range(1, 12)])
    assert np.abs(W2).max() > 0
    assert np.array_equal(W2, W3)
    i2.close()
    i3.close()


# -- FMU state ---------------------------------------------------------------

def _drive(inst, k0, n, h=1e-3):
    """n steps from t = k0 h with a varying force input; tau and W after each."""
    out = []
    for k in range(k0, k0 + n):
        inst.set("lambda", [10.0 + np.sin(0.01 * k)])
        inst.fmu.doStep(k * h, h)
        out.append(np.concatenate([inst.get("tau"), inst.get("W")]))
    return np.array(out)


def test_state_serialized_restored_in_a_fresh_instance_replays_bit_for_bit(dist3):
    """K_I = 20 (the force integral is state too): serialize at step 100, go on 100 steps;
    a fresh instance that deserializes and restores that state replays them exactly."""
    a = Instance3(dist3 / CTRL, "a").setup(KI=20.0)
    _drive(a, 0, 100)
    blob = a.fmu.serializeFMUState(a.fmu.getFMUState())
    assert bytes(blob[:7]) == b"NNHFCST"                     # the native state's header
    expected = _drive(a, 100, 100)
    b = Instance3(dist3 / CTRL, "b")
    b.fmu.setFMUState(b.fmu.deserializeFMUState(blob))
    assert b.fmu.getFloat64([b.vr("KI")])[0] == 20.0
    replay = _drive(b, 100, 100)
    assert np.array_equal(expected, replay)
    a.close()
    b.close()


def test_a_pointer_that_is_no_state_is_refused_not_dereferenced(dist3):
    import ctypes
    a = Instance3(dist3 / PLANT, "a").setup()
    assert _status(a.fmu.fmi3SetFMUState, a.fmu.component, ctypes.c_void_p(0x10)) == 3
    assert "is no FMU state of this FMU" in a.messages()
    a.fmu.reset()                                   # from Error, as the state machine allows
    a.setup()
    a.close()


# -- statuses of bad input -------------------------------------------------

def _status(call, *args, **kwargs):
    try:
        call(*args, **kwargs)
    except FMICallException as exc:
        return exc.status
    return 0


def test_bad_parameter_is_fmi3error_at_exit_initialization_naming_it(dist3):
    a = Instance3(dist3 / CTRL, "a")
    a.fmu.enterInitializationMode(startTime=0.0)
    a.set("Kf", -1.0)
    assert _status(a.fmu.exitInitializationMode) == 3
    assert "Kf = -1.0: must be >= 0" in a.messages()
    a.close()


def test_non_finite_input_is_fmi3discard_and_the_state_stays(dist3):
    a = Instance3(dist3 / CTRL, "a").setup()
    a.fmu.doStep(0.0, 1e-3)
    before = a.get("W")
    a.set("q", [np.nan, 0.0])
    assert _status(a.fmu.doStep, 1e-3, 1e-3) == 2
    assert "q" in a.messages() and "nan" in a.messages().lower()
    assert np.array_equal(before, a.get("W"))
    a.close()


def test_do_step_reports_no_event_no_termination_and_its_end(dist3):
    import ctypes
    a = Instance3(dist3 / CTRL, "a").setup()
    flags = [ctypes.c_bool(True) for _ in range(3)]
    last = ctypes.c_double(-1.0)
    status = a.fmu.fmi3DoStep(a.fmu.component, 0.0, 2e-3, True, *[ctypes.byref(f) for f in flags],
                              ctypes.byref(last))
    assert status == 0
    assert [f.value for f in flags] == [False, False, False]
    assert last.value == 2e-3
    # a refused step leaves the FMU where it was
    a.set("q", [np.inf, 0.0])
    status = _status(a.fmu.fmi3DoStep, a.fmu.component, 2e-3, 1e-3, True,
                     *[ctypes.byref(f) for f in flags], ctypes.byref(last))
    assert status == 2 and last.value == 2e-3
    a.close()


def test_calls_out_of_order_are_fmi3error_never_fatal(dist3):
    a = Instance3(dist3 / CTRL, "a")
    assert _status(a.fmu.doStep, 0.0, 1e-3) == 3
    assert "fmi3DoStep: not allowed in state Instantiated" in a.messages()
    a.fmu.reset()
    a.setup()
    assert _status(a.fmu.enterInitializationMode, startTime=0.0) == 3
    assert "not allowed in state StepMode" in a.messages()
    a.close()


def test_structural_parameters_are_fixed_at_build_time(dist3):
    a = Instance3(dist3 / CTRL, "a")
    a.fmu.enterConfigurationMode()
    a.fmu.setUInt64([a.vr("N_h")], [10])                     # the built value: fine
    assert _status(a.fmu.setUInt64, [a.vr("N_h")], [12]) == 3
    assert "N_h = 12" in a.messages() and "(N_h = 10)" in a.messages()
    a.close()
    b = Instance3(dist3 / CTRL, "b")
    assert list(b.fmu.getUInt64([b.vr("N_h"), b.vr("n_joints")])) == [10, 2]
    b.close()


def test_wrong_value_counts_and_types_are_refused_by_name(dist3):
    a = Instance3(dist3 / CTRL, "a").setup()
    assert _status(a.fmu.getFloat64, [a.vr("q")], nValues=3) == 3
    assert "nValues = 3, but the 1 value references have 2 elements" in a.messages()
    a.fmu.reset()
    a.setup()
    assert _status(a.fmu.getFloat64, [a.vr("weight_seed")]) == 3
    assert "weight_seed, a Int32 variable" in a.messages()
    a.close()


def test_null_arrays_are_refused_for_every_type(dist3):
    """A NULL value-reference or value array is fmi3Error with a message for every type
    (fmi3GetUInt64 wrote through a NULL array before expand() checked them for all)."""
    import ctypes
    a = Instance3(dist3 / CTRL, "a")
    lib = ctypes.CDLL(f"{a.unzip}/binaries/x86_64-linux/NNHybridController.so")
    vr = (ctypes.c_uint * 1)(a.vr("N_h"))
    for name, args in (("fmi3GetUInt64", (vr, 1, None, 1)), ("fmi3SetInt32", (None, 1, None, 1)),
                       ("fmi3GetFloat64", (None, 1, None, 1)), ("fmi3SetFloat64", (vr, 1, None, 1))):
        fn = getattr(lib, name)
        fn.restype = ctypes.c_int
        a.fmu.reset()
        assert fn(ctypes.c_void_p(a.fmu.component), *args) == 3, name
        assert f"{name}: NULL value reference or value array" in a.messages(), name
    a.close()


def test_instantiation_refuses_event_mode_and_a_foreign_token(dist3):
    md = read_model_description(str(dist3 / PLANT))
    unzip = extract(str(dist3 / PLANT))
    logged = []
    fmu = FMU3Slave(guid=md.guid, unzipDirectory=unzip, modelIdentifier="ConstrainedArm")
    with pytest.raises(Exception):
        fmu.instantiate(eventModeUsed=True, logMessage=lambda e, s, c, m: logged.append(m.decode()))
    assert any("eventModeUsed = true" in m for m in logged)
    fmu = FMU3Slave(guid="{0000}", unzipDirectory=unzip, modelIdentifier="ConstrainedArm")
    with pytest.raises(Exception):
        fmu.instantiate(logMessage=lambda e, s, c, m: logged.append(m.decode()))
    assert any("instantiationToken {0000} is not this FMU's" in m for m in logged)
    shutil.rmtree(unzip, ignore_errors=True)


# -- outside importers -------------------------------------------------------

def test_fmpy_simulate_runs_the_controller_as_the_master_does(dist3):
    """fmpy's own simulate_fmu (inputs at their start values) gives the outputs of our
    single-FMU instance stepped on fmpy's grid (t_k = k h, steps t_(k+1) - t_k)."""
    res = simulate_fmu(str(dist3 / CTRL), stop_time=0.2, output_interval=1e-3, output=["tau", "W_norm"])
    a = Instance3(dist3 / CTRL, "a").setup()
    norms = []
    for k in range(200):
        a.fmu.doStep(k * 1e-3, (k + 1) * 1e-3 - k * 1e-3)
        norms.append(a.fmu.getFloat64([a.vr("W_norm")])[0])
    assert np.array_equal(res["W_norm"][1:], norms)
    a.close()


def test_fmusim_runs_the_controller_and_continues_from_a_state_file(dist3, tools, tmp_path):
    """fmusim (the Reference FMUs' importer): 0.5 s, a final state file, then 0.5 s more from
    it, give the rows of one uninterrupted 1 s run."""
    fmusim = tools / "fmusim"
    if not fmusim.exists():
        pytest.skip(f"no fmusim in {tools}")

    def run(*args, out):
        r = subprocess.run([str(fmusim), "--interface-type", "cs", "--output-interval", "0.001",
                            "--output-file", str(out), *args, str(dist3 / CTRL)],
                           capture_output=True, text=True, timeout=300)
        assert r.returncode == 0, r.stdout + r.stderr
        return out.read_text().splitlines()

    whole = run("--stop-time", "1", out=tmp_path / "whole.csv")
    first = run("--stop-time", "0.5", "--final-fmu-state-file", str(tmp_path / "s.bin"),
                out=tmp_path / "a.csv")
    second = run("--start-time", "0.5", "--stop-time", "1", "--initial-fmu-state-file",
                 str(tmp_path / "s.bin"), out=tmp_path / "b.csv")
    def table(lines):
        return np.array([[float(x) for x in line.replace(" ", ",").split(",")] for line in lines[1:]])

    assert len(whole) == 1002
    assert first == whole[:502]                              # the same calls: the same text
    a, b = table(whole)[500:], table(second)
    # fmusim's communication points of the second run are 0.5 + k h, not (500 + k) h: they
    # differ by an ulp (1.1e-16 s at 0.5 s), and the reference q1d(t) = 0.9 + 0.3 sin(t) with
    # it. An ulp of time moves an output by its rate (|tau'| < 1e3 N.m/s here) times 1.1e-16:
    # far below 1e-12 relative. The state itself carries over exactly (the rows at 0.5 agree).
    assert np.array_equal(a[0], b[0])
    assert np.allclose(a[:, 0], b[:, 0], rtol=0, atol=1e-15)
    assert np.allclose(a[:, 1:], b[:, 1:], rtol=1e-12, atol=1e-12)


# -- the scalar-port variant and OMSimulator ---------------------------------

@pytest.fixture(scope="session")
def dist3s(tmp_path_factory):
    """``nnhfc build --fmi 3 --scalars``: FMI 3.0 FMUs without arrays."""
    out = tmp_path_factory.mktemp("dist3s")
    r = subprocess.run([sys.executable, "-m", "nnhfc.cli", "build", "--fmi", "3", "--scalars", "--out",
                        str(out)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    return out


def test_scalar_variant_validates_and_gives_the_same_results(dist, dist3s):
    for fmu in (CTRL, PLANT):
        assert validate_fmu(str(dist3s / fmu)) == []
    md = read_model_description(str(dist3s / CTRL))
    assert not any(v.dimensions for v in md.modelVariables)
    assert {"q[1]", "q[2]", "W[11,2]"} <= {v.name for v in md.modelVariables}
    two, _ = run_system(dist / SSP_NAME, stop=2.0)
    three, _ = run_system(dist3s / SSP_NAME, stop=2.0)
    assert np.array_equal(two.data, three.data)


def _oms_q1(csv):
    rows = csv.read_text().splitlines()
    header = [h.strip('"') for h in rows[0].split(",")]
    data = np.array([[float(v) for v in row.split(",")] for row in rows[1:]])
    column = next(i for i, h in enumerate(header) if h.endswith("default.plant.q[1]"))
    return data[:, 0], data[:, column]


@pytest.mark.slow
def test_omsimulator_command_line_runs_the_fmi3_ssp_20_s(dist3, dist3s, tools, tmp_path):
    """OMSimulator's command line (a C++ host, no Python in it, none needed) on the
    scalar FMI 3.0 SSP over 20 s: q1 within 2 h max|dq[1]| (dq[1] the speed of joint 1) of the
    project's master on the array FMUs (the masters' coupling differs by at most one step of
    the fastest signal)."""
    from tests.conftest import bare_env
    T = 20.0
    r = subprocess.run([str(tools / "omsimulator" / "bin" / "OMSimulator"), f"--stopTime={T}",
                        "--resultFile=oms.csv", str(dist3s / SSP_NAME)], capture_output=True, text=True,
                       env=bare_env(), cwd=tmp_path, timeout=900)
    out = r.stdout + r.stderr
    assert r.returncode == 0, out[-2000:]
    assert "warning:" not in out and "error:" not in out, out[-2000:]
    t, q_oms = _oms_q1(tmp_path / "oms.csv")
    ours, m = run_system(dist3 / SSP_NAME, stop=T)
    tol = 2 * m.h * np.max(np.abs(ours["plant.dq[1]"]))
    assert t[-1] == pytest.approx(T)
    assert np.max(np.abs(q_oms - np.interp(t, ours.time, ours["plant.q[1]"]))) < tol


@pytest.mark.slow
def test_omsimulator_python_api_runs_the_fmi3_ssp_20_s(dist3, dist3s, tools, tmp_path):
    pytest.importorskip("lxml")
    from tests.conftest import bare_env
    T = 20.0
    script = f"""
import sys
sys.path.insert(0, {str(tools / 'omsimulator' / 'lib' / 'x86_64-linux-gnu')!r})
from OMSimulator import SSP, CRef
model = SSP({str(dist3s / SSP_NAME)!r})
sim = model.instantiate()
sim.setResultFile({str(tmp_path / 'oms.csv')!r}); sim.setStopTime({T}); sim.setFixedStepSize(1e-3)
sim.initialize(); sim.simulate()
sim.terminate(); sim.delete()
"""
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=bare_env(),
                       cwd=tmp_path, timeout=900)
    assert r.returncode == 0, r.stderr[-3000:]
    t, q_oms = _oms_q1(tmp_path / "oms.csv")
    ours, m = run_system(dist3 / SSP_NAME, stop=T)
    tol = 2 * m.h * np.max(np.abs(ours["plant.dq[1]"]))
    assert t[-1] == pytest.approx(T)
    assert np.max(np.abs(q_oms - np.interp(t, ours.time, ours["plant.q[1]"]))) < tol


def test_omsimulator_cannot_address_fmi3_array_elements_and_stops_cleanly(dist3, tools, tmp_path):
    """OMSimulator 3.0 (v3.0.0.post114) knows no element of an FMI 3.0 array: the SSD's
    connector plant.lambda[1] is an "Unknown signal" to it (and with whole-array connectors it
    reads each array as one value, which the FMU refuses with fmi3Error: docs/fmi3.md). It
    stops with its errors, and the FMUs with it: no crash, no hang."""
    from tests.conftest import bare_env
    r = subprocess.run([str(tools / "omsimulator" / "bin" / "OMSimulator"), "--stopTime=0.01",
                        str(dist3 / SSP_NAME)], capture_output=True, text=True, env=bare_env(),
                       cwd=tmp_path, timeout=600)
    out = r.stdout + r.stderr
    assert r.returncode in (0, 1), out[-2000:]                 # no signal: no crash
    assert 'Unknown signal "HybridForceControl.default.plant.lambda[1]"' in out, out[-2000:]


def test_fmi3_container_validates_and_gives_the_fmi2_container_csv(dist, dist3, tmp_path):
    """fmpy's container in FMI 3.0 (over the scalar-port FMI 3.0 FMUs; two repairs of ours,
    nnhfc/container.py) from fmpy's command line: the CSV of the FMI 2.0 container, byte for
    byte, over 2 s."""
    from nnhfc.container import CONTAINER_NAME
    fmu3 = dist3 / CONTAINER_NAME
    assert validate_fmu(str(fmu3)) == []
    assert read_model_description(str(fmu3)).fmiVersion == "3.0"
    out = {}
    for tag, fmu in (("2", dist / CONTAINER_NAME), ("3", fmu3)):
        csv = tmp_path / f"c{tag}.csv"
        r = subprocess.run([sys.executable, "-m", "fmpy.cli", "simulate", str(fmu), "--stop-time", "2",
                            "--output-interval", "0.001", "--output-file", str(csv)], capture_output=True,
                           text=True, cwd=tmp_path, timeout=600)
        assert r.returncode == 0, r.stderr[-2000:]
        out[tag] = csv.read_bytes()
    assert out["2"] == out["3"] and len(out["3"].splitlines()) == 2002


@pytest.mark.parametrize("args, message", [
    (["build", "--scalars"], "--scalars: only with --fmi 3"),
])
def test_build_refuses_what_fmi3_cannot_have_in_one_line(args, message, tmp_path):
    r = subprocess.run([sys.executable, "-m", "nnhfc.cli", *args, "--out", str(tmp_path / "x")],
                       capture_output=True, text=True)
    assert r.returncode == 1
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], r.stderr
    assert not (tmp_path / "x").exists()


def test_a_study_over_the_fmi3_system_gives_the_fmi2_table(dist, dist3, tmp_path):
    """``nnhfc study --system`` of either version: the same runs.csv, measured columns aside
    (element names such as plant.m[1] resolve in both)."""
    import csv
    spec = tmp_path / "tiny.toml"
    spec.write_text('stop = 0.2\nsteps = [0.001]\nsamples = 2\nseed = 1\n[vary]\n'
                    '"plant.m[1]" = {uniform = [0.9, 1.1]}\n"ctrl.Kf" = {uniform = [1.0, 3.0]}\n')
    tables = []
    for tag, d in (("2", dist), ("3", dist3)):
        out = tmp_path / f"study{tag}"
        r = subprocess.run([sys.executable, "-m", "nnhfc.cli", "study", str(spec), "--out", str(out),
                            "--workers", "1", "--system", str(d / SSP_NAME)], capture_output=True,
                           text=True, timeout=900)
        assert r.returncode == 0, r.stderr[-2000:]
        with open(out / "runs.csv") as fh:
            tables.append([{k: v for k, v in row.items() if k not in ("wall_time_s", "real_time_factor")}
                           for row in csv.DictReader(fh)])
    assert len(tables[0]) == 2 and all(row["outcome"] == "ok" for row in tables[0])
    assert tables[0] == tables[1]


def test_weights_saved_at_terminate_and_loaded_at_initialization(dist3, tmp_path):
    """weights_out at fmi3Terminate, weights_file at fmi3ExitInitializationMode, as in FMI 2.0:
    the loaded W and V are those saved, to the bit."""
    saved = tmp_path / "w.json"
    a = Instance3(dist3 / CTRL, "a").setup(weights_out=str(saved))
    for k in range(100):
        a.fmu.doStep(k * 1e-3, 1e-3)
    W, V = a.get("W"), a.get("V")
    a.fmu.terminate()
    a.close()
    assert saved.exists()
    b = Instance3(dist3 / CTRL, "b").setup(weights_file=str(saved))
    assert np.array_equal(b.get("W"), W) and np.array_equal(b.get("V"), V)
    assert np.abs(W).max() > 0
    b.close()


def test_sweep_over_the_fmi3_system_gives_the_fmi2_figures(dist, dist3, tmp_path):
    figures = []
    for tag, d in (("2", dist), ("3", dist3)):
        out = tmp_path / f"sweep{tag}"
        r = subprocess.run([sys.executable, "-m", "nnhfc.cli", "sweep", str(d / SSP_NAME), "--steps",
                            "0.001", "0.002", "--stop", "1", "--workers", "1", "--out", str(out)],
                           capture_output=True, text=True, timeout=900)
        assert r.returncode == 0, r.stderr[-2000:]
        doc = json.loads((out / "sweep.json").read_text())

        def figures_of(x):
            """everything but the measured times and where it ran"""
            if isinstance(x, dict):
                return {k: figures_of(v) for k, v in x.items() if k not in ("wall_s", "ran_on")}
            return [figures_of(v) for v in x] if isinstance(x, list) else x
        figures.append(figures_of(doc))
    assert figures[0]["steps"][0]["max_err_q1"] > 0
    assert figures[0] == figures[1]


def test_a_second_fmi3_build_gives_the_same_bytes(dist3, tmp_path):
    """``nnhfc build --fmi 3`` again, at another time and into another folder, gives the same
    bytes as the run's shared build: the instantiation token is a hash of the FMI 2.0 model
    description, itself named by its content (nnhfc.native.with_content_identity), and the
    archives and libraries carry no time or temporary path (README, "Quick start")."""
    out = tmp_path / "again"
    r = subprocess.run([sys.executable, "-m", "nnhfc.cli", "build", "--fmi", "3", "--out", str(out)],
                       cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    names = sorted(p.name for p in dist3.iterdir() if p.suffix in (".fmu", ".ssp"))
    assert len(names) == 4, names
    for name in names:
        assert (out / name).read_bytes() == (dist3 / name).read_bytes(), name
