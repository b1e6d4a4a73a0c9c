"""The two FMUs: validity, ModelStructure, independence, rollback, bad input, plain-fmpy use."""

import ctypes
import json
import math
import subprocess
import sys
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy import read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.validation import validate_fmu

from fmu_controller.weights import save_weights
from tests.conftest import ROOT, bare_env
from tests.fmu_helpers import Instance

CTRL, PLANT = "NNHybridController.fmu", "ConstrainedArm.fmu"


def structure(path):
    """``{output name: set of input names}`` from ModelStructure/Outputs, and InitialUnknowns."""
    with zipfile.ZipFile(path) as z:
        root = ET.fromstring(z.read("modelDescription.xml"))
    names = [v.get("name") for v in root.find("ModelVariables")]
    def read(tag):
        out = {}
        for u in root.find("ModelStructure").find(tag):
            deps = u.get("dependencies")
            assert deps is not None, f"{tag}: {names[int(u.get('index')) - 1]} without dependencies"
            out[names[int(u.get("index")) - 1]] = {names[int(i) - 1] for i in deps.split()}
        return out
    return read("Outputs"), read("InitialUnknowns"), root


@pytest.mark.parametrize("fmu", [CTRL, PLANT])
def test_fmpy_validate_finds_no_problem(dist, fmu):
    assert validate_fmu(str(dist / fmu)) == []


def test_model_structure_declares_only_real_dependencies(dist):
    outs, init, root = structure(dist / CTRL)
    assert init == outs
    assert root.find("CoSimulation").get("needsExecutionTool") == "false"
    assert root.find("CoSimulation").get("canGetAndSetFMUstate") == "true"
    assert root.find("CoSimulation").get("canSerializeFMUstate") == "true"
    tau = outs["tau[1]"]
    assert {"q[1]", "q[2]", "dq[1]", "dq[2]", "lambda[1]"} <= tau
    assert outs["W_norm"] == set() and outs["V_norm"] == set()
    assert outs["lambda_err[1]"] == {"lambda[1]", "lambda_ref[1]"}
    outs, init, _ = structure(dist / PLANT)
    assert init == outs
    for name in ("q[1]", "q[2]", "dq[1]", "dq[2]", "lambda[1]", "phi", "x_tip", "y_tip"):
        assert outs[name] == set(), name
    assert outs["lambda_true[1]"] == {"tau[1]", "tau[2]", "tau_d[1]", "tau_d[2]"}


def test_compliance_checker_reports_no_errors_or_warnings_and_exits_0(dist, tools, tmp_path):
    """fmuCheck with neither ``LD_PRELOAD`` nor ``PYTHONPATH``: the binary finds Python itself. The plant runs
    0.5 s: with zero torque the arm slides down the wall and leaves its
    reachable part at t = 0.89 s, where the plant (rightly) discards the step.
    With pythonfmu's own binary the checker's process aborted at exit (status
    134, "free(): corrupted unsorted chunks") in 9 of 10 runs of the plant; with
    the project's binary in 0 of 10."""
    env = bare_env()
    for fmu, stop in ((CTRL, "2"), (PLANT, "0.5")):
        log = tmp_path / f"{fmu}.log"
        r = subprocess.run([str(tools / "fmuCheck.linux64"), "-h", "0.001", "-s", stop, "-o",
                            str(tmp_path / f"{fmu}.csv"), "-e", str(log), str(dist / fmu)],
                           env=env, capture_output=True, text=True, timeout=600)
        assert r.returncode == 0, (fmu, r.returncode, r.stderr[-1000:])
        text = log.read_text()
        summary = text[text.index("Checker reported:"):]
        assert "0 Warning(s)" in summary and "0 Error(s)" in summary, text[-2000:]
        assert "Simulation finished successfully" in text
        assert "FMU reported:\n\t0 warning(s) and error(s)" in text, text[-2000:]


def default_pair(dist, **ctrl_params):
    ctrl = Instance(dist / CTRL, "ctrl").setup(**ctrl_params)
    plant = Instance(dist / PLANT, "plant").setup()
    return ctrl, plant


def exchange(ctrl, plant):
    """Gauss-Seidel exchange at one communication point."""
    for k in range(1, 3):
        ctrl.set(**{f"q[{k}]": plant[f"q[{k}]"], f"dq[{k}]": plant[f"dq[{k}]"]})
    ctrl.set(**{"lambda[1]": plant["lambda[1]"]})
    plant.set(**{"tau[1]": ctrl["tau[1]"], "tau[2]": ctrl["tau[2]"]})


def test_both_fmus_in_one_process_and_instances_stay_independent(dist):
    a, plant = default_pair(dist)
    b = Instance(dist / CTRL, "ctrl_b").setup(Kf=10.0)
    for inst in (a, b):
        for k in range(1, 3):
            inst.set(**{f"q[{k}]": plant[f"q[{k}]"], f"dq[{k}]": 0.0})
        inst.set(**{"lambda[1]": 5.0})
    # tau = tau0 + K_f J^T lambda with tau0 holding -(1 + K_f) J^T lambda_d: at the same
    # inputs and weights the two differ by (10 - 2) J^T (lambda - lambda_d) = 8 J^T (5 - 10)
    q1, q2 = plant["q[1]"], plant["q[2]"]
    J = np.array([math.sin(q1) + math.sin(q1 + q2), math.sin(q1 + q2)])
    np.testing.assert_allclose(np.array(b.get(["tau[1]", "tau[2]"])) - a.get(["tau[1]", "tau[2]"]),
                               -40.0 * J, rtol=1e-9)
    before = b.get(["W_norm", "V_norm"])
    for k in range(20):
        a.fmu.doStep(k * 1e-3, 1e-3)
    assert b.get(["W_norm", "V_norm"]) == before
    assert a["W_norm"] != before[0]
    for inst in (a, b, plant):
        inst.close()


def run_steps(ctrl, plant, k0, steps, h=1e-3):
    rows = []
    for k in range(k0, k0 + steps):
        exchange(ctrl, plant)
        ctrl.fmu.doStep(k * h, h)
        plant.fmu.doStep(k * h, h)
        rows.append(ctrl.get(["tau[1]", "tau[2]", "W_norm", "W[3,1]", "V[2,4]"])
                    + plant.get(["q[1]", "dq[1]", "lambda[1]"]))
    return np.array(rows)


def test_rollback_replays_bit_for_bit_also_through_serialization(dist):
    ctrl, plant = default_pair(dist)
    run_steps(ctrl, plant, 0, 50)
    sc, sp = ctrl.fmu.getFMUstate(), plant.fmu.getFMUstate()
    blob_c, blob_p = ctrl.fmu.serializeFMUstate(sc), plant.fmu.serializeFMUstate(sp)
    first = run_steps(ctrl, plant, 50, 30)
    ctrl.fmu.setFMUstate(sc)
    plant.fmu.setFMUstate(sp)
    again = run_steps(ctrl, plant, 50, 30)
    np.testing.assert_array_equal(again, first)
    ctrl.fmu.setFMUstate(ctrl.fmu.deSerializeFMUstate(blob_c))
    plant.fmu.setFMUstate(plant.fmu.deSerializeFMUstate(blob_p))
    third = run_steps(ctrl, plant, 50, 30)
    np.testing.assert_array_equal(third, first)
    assert np.all(np.diff(first[:, 2]) != 0)        # the weights did evolve
    ctrl.close()
    plant.close()


def test_weights_out_and_weights_file_round_trip(dist, tmp_path):
    out = tmp_path / "w.json"
    ctrl, plant = default_pair(dist, weights_out=str(out))
    run_steps(ctrl, plant, 0, 100)
    W_norm = ctrl["W_norm"]
    W31 = ctrl["W[3,1]"]
    ctrl.close()
    plant.close()
    doc = json.loads(out.read_text())
    assert doc["format"] == "nnhfc-weights/1" and doc["shape_W"] == [11, 2] and doc["shape_V"] == [6, 10]
    assert doc["parameters"]["Kv"] == 20.0
    again = Instance(dist / CTRL, "again").setup(weights_file=str(out))
    assert again["W_norm"] == pytest.approx(W_norm, rel=1e-15)
    assert again["W[3,1]"] == W31
    again.close()


def expect_discard(inst, capfd, message, t=0.0):
    with pytest.raises(FMICallException, match=r"fmi2DoStep failed with status 2 \(discard\)"):
        inst.fmu.doStep(t, 1e-3)
    out = capfd.readouterr().out
    assert message in out, out


@pytest.mark.parametrize("fmu, params, message", [
    (CTRL, {"Kv": -1.0}, "Kv = -1.0: must be > 0"),
    (CTRL, {"F_gain": 0.0}, "F_gain = 0.0: must be > 0"),
    (CTRL, {"weights_file": "/nonexistent/w.json"}, "weights_file = '/nonexistent/w.json': no such file"),
    (PLANT, {"m[2]": -1.0}, "m[2] = -1.0: must be > 0"),
    (PLANT, {"q1_start[1]": 1.5}, "out of reach of the last link"),
    (PLANT, {"q1_start[1]": math.acos(0.2)}, "J2 = dphi/dq2 is singular"),
    (PLANT, {"contact": "soft"}, "contact = 'soft': must be one of rigid, compliant"),
    (PLANT, {"sensor_tau": 0.0}, "sensor_tau = 0.0: must be > 0 in the FMU"),
    (CTRL, {"max_substep": 0.0}, "max_substep = 0.0: must be > 0"),
])
def test_bad_parameters_give_fmi2Error_at_initialization(dist, capfd, fmu, params, message):
    """fmi2ExitInitializationMode returns fmi2Error (3), not fmi2Fatal (4), with
    the message logged; the instance then refuses to step (still fmi2Error)
    and is freed cleanly."""
    inst = Instance(dist / fmu, "bad")
    with pytest.raises(FMICallException, match=r"fmi2ExitInitializationMode failed with status 3 \(error\)"):
        inst.setup(**params)
    out = capfd.readouterr().out
    assert "[ERROR]" in out and message in out, out
    with pytest.raises(FMICallException, match=r"fmi2DoStep failed with status 3 \(error\)"):
        inst.fmu.doStep(0.0, 1e-3)
    assert "fmi2DoStep: not allowed in state Error (only in StepComplete)" in capfd.readouterr().out
    inst.fmu.freeInstance()


def test_mismatched_weights_file_is_refused(dist, tmp_path, capfd):
    bad = tmp_path / "bad.json"
    save_weights(bad, np.zeros((7, 2)), np.zeros((6, 10)))
    inst = Instance(dist / CTRL, "bad")
    with pytest.raises(FMICallException, match=r"status 3 \(error\)"):
        inst.setup(weights_file=str(bad))
    assert "W has shape (7, 2), this controller needs (11, 2)" in capfd.readouterr().out
    inst.fmu.freeInstance()


@pytest.mark.parametrize("fmu, name, bad", [(CTRL, "q[1]", "nan"), (CTRL, "lambda[1]", "nan"),
                                           (CTRL, "dq[2]", "inf"), (PLANT, "tau[2]", "nan"),
                                           (PLANT, "tau_d[1]", "-inf")])
def test_nan_input_discards_and_a_restored_state_goes_on(dist, capfd, fmu, name, bad):
    ctrl, plant = default_pair(dist)
    run_steps(ctrl, plant, 0, 10)
    inst = ctrl if fmu == CTRL else plant
    state = inst.fmu.getFMUstate()
    good = inst[name]
    inst.set(**{name: float(bad)})
    expect_discard(inst, capfd, f"input {name} = {bad} is not finite", t=0.01)
    inst.fmu.setFMUstate(state)
    inst.set(**{name: good})
    inst.fmu.doStep(0.01, 1e-3)                          # goes on
    assert math.isfinite(inst.get([inst.family("tau")[0] if fmu == CTRL else "q[1]"])[0])
    ctrl.close()
    plant.close()


@pytest.mark.parametrize("fmu", [CTRL, PLANT])
def test_fmpy_simulate_command_line_runs_each_fmu(dist, tmp_path, fmu):
    out = tmp_path / "out.csv"
    fmpy_cli = Path(sys.executable).parent / "fmpy"        # fmpy's console script
    r = subprocess.run([str(fmpy_cli), "simulate", str(dist / fmu),
                        "--stop-time", "0.5", "--output-file", str(out)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    rows = out.read_text().splitlines()
    assert len(rows) > 10
    last = [float(v) for v in rows[-1].split(",")]
    assert last[0] == pytest.approx(0.5) and all(math.isfinite(v) for v in last)


@pytest.mark.slow
def test_plain_fmpy_loop_in_a_venv_without_the_project(dist, tmp_path, bare_venv):
    """Only fmpy and numpy installed; the FMUs carry the project's modules.

    Benchmark (ideal sensing, exact loop): max|e| 3.4e-3 rad; this loop at h = 1 ms with the
    20 ms sensor must stay below 5e-3, and 20x below learning off (0.178 rad in benchmark.md).
    Tighter: it sets every input from the outputs at t, then steps both FMUs, which is the
    project master's Jacobi; the same FMUs called in the same order give the same doubles, so
    e[1] at all 20001 points equals `nnhfc run --algorithm jacobi`'s, with and without learning.
    """
    py = bare_venv
    probe = subprocess.run([str(py), "-c", "import plant_models"], capture_output=True, cwd=tmp_path)
    assert probe.returncode != 0                      # the project is not importable there
    script = ROOT / "tests" / "plain_fmpy_loop.py"
    procs = [subprocess.Popen([str(py), str(script), str(dist), *extra], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True, cwd=tmp_path)
             for extra in (["--save", str(tmp_path / "on.npy")],
                           ["--set", "ctrl.learning=false", "--save", str(tmp_path / "off.npy")])]
    results = []
    for p in procs:
        out, err = p.communicate(timeout=1200)
        assert p.returncode == 0, err
        results.append(json.loads(out.strip().splitlines()[-1]))
    on, off = results
    assert on["t_end"] == pytest.approx(20.0)
    assert on["max_abs_e"] < 5e-3
    assert off["max_abs_e"] / on["max_abs_e"] >= 20
    assert off["max_abs_e"] == pytest.approx(0.178, rel=0.15)
    from cosim.results import Results
    for name, extra, figs in (("on", [], on), ("off", ["--set", "ctrl.learning=false"], off)):
        csv_path = tmp_path / f"{name}.csv"
        r = subprocess.run([sys.executable, "-m", "nnhfc.cli", "run", str(dist / "HybridForceControl.ssp"), "--algorithm", "jacobi",
                            "--quiet", "--out", str(csv_path), *extra], capture_output=True, text=True, timeout=600)
        assert r.returncode == 0, r.stderr
        e_master = Results.from_csv(csv_path)["ctrl.e[1]"]
        e_plain = np.load(tmp_path / f"{name}.npy")
        np.testing.assert_array_equal(e_plain, e_master)
        assert figs["max_abs_e"] == float(np.max(np.abs(e_master[len(e_master) // 2:])))


def test_build_works_from_the_installed_project(dist, tmp_path):
    """`nnhfc build` run outside the checkout uses the installed package (in CI a
    non-editable install) and carries its modules (in ``sources/python/``) and SSP sources;
    and it gives the same bytes as the run's shared build, made at another time, in
    another folder (content-derived GUIDs, fixed time stamps in the archives and the
    libraries, source paths mapped in the debug information)."""
    out = tmp_path / "dist"
    r = subprocess.run([sys.executable, "-m", "nnhfc.cli", "build", "--out", str(out)], cwd=tmp_path,
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    # the master's C libraries compiled by the build, not by the first nnhfc run (in the
    # user's cache, where the master looks: cosim.ccompiler.shared_library's names)
    from cosim.ccompiler import user_cache
    said = [line for line in r.stdout.splitlines() if line.startswith("the master's C step loop")]
    assert said == [f"the master's C step loop and CSV formatter: in {user_cache()}"], r.stdout
    assert list(user_cache().glob("cosim_step-*.so")) and list(user_cache().glob("csv_format-*.so"))
    # and the figures' exact sums (experiments/exact_sum.c, a file of the installed package)
    assert list(user_cache().glob("exact_sum-*.so"))
    probe = ("from experiments import summary; lib = summary.exact_sum_library(); "
             "print(lib is not None, summary._why)")
    loaded = subprocess.run([sys.executable, "-c", probe], cwd=tmp_path, capture_output=True, text=True,
                            timeout=120)
    assert loaded.stdout.split() == ["True", "None"], loaded.stdout + loaded.stderr
    # the SSP and its FMUs extracted into the user's cache by the build, for the first run
    from fmpy import platform, platform_tuple

    from ssp.extracted import archive_key
    from ssp.validated import cache_folder
    ssp = out / "HybridForceControl.ssp"
    assert f"{ssp}: its 5 variants and 4 FMUs extracted and read into the user's cache (nnhfc run reads " \
           "them there)" in r.stdout.splitlines(), r.stdout
    cached = cache_folder("extracted") / archive_key(ssp, "ssp")
    assert (cached / ".complete").is_file()
    fmus = sorted((cached / "resources").glob("*.fmu"))
    assert len(fmus) == 4 and all((cache_folder("extracted") / archive_key(f, f"fmu {platform} {platform_tuple}")
                                   / ".complete").is_file() for f in fmus)
    where = subprocess.run([sys.executable, "-c", "import plant_models; print(plant_models.__file__)"],
                           cwd=tmp_path, capture_output=True, text=True).stdout.strip()
    assert where and not where.startswith(str(tmp_path))
    for fmu in (CTRL, PLANT):
        with zipfile.ZipFile(out / fmu) as z:
            names = z.namelist()
        for module in ("sources/python/plant_models/arm.py", "sources/python/plant_models/surfaces.py",
                       "sources/python/fmu_controller/law.py", "resources/nnhfc_build.json"):
            assert module in names, (fmu, module)
        # resources/ holds what the FMU reads (nothing but the build's record), not the
        # sources, nor pythonfmu's runtime, which no binary of ours loads
        assert [n for n in names if n.startswith("resources/")] == ["resources/nnhfc_build.json"], names
        assert validate_fmu(str(out / fmu)) == []
    with zipfile.ZipFile(out / "HybridForceControl.ssp") as z:
        assert "SystemStructure.ssd" in z.namelist()
    for name in (CTRL, PLANT, "HybridForceControl.ssp", "HybridForceControlSystem.fmu"):
        assert (out / name).read_bytes() == (dist / name).read_bytes(), name


def test_restored_state_gives_the_outputs_of_its_own_inputs(dist):
    """setFMUstate restores the inputs too: what the controller derived from the
    measured q (J, L) must follow, even when no input is set afterwards."""
    ctrl = Instance(dist / CTRL, "ctrl").setup()
    try:
        ctrl.set(**{"q[1]": 1.1, "q[2]": -1.9, "lambda[1]": 9.0})
        tau_a = ctrl.get(["tau[1]", "tau[2]"])
        state = ctrl.fmu.getFMUstate()
        ctrl.set(**{"q[1]": 0.9, "q[2]": -1.5})
        tau_b = ctrl.get(["tau[1]", "tau[2]"])
        assert abs(tau_b[0] - tau_a[0]) > 1e-3           # J, L and the errors differ there
        ctrl.fmu.setFMUstate(state)
        assert ctrl.get(["tau[1]", "tau[2]"]) == tau_a
    finally:
        ctrl.close()


# -- the host's mistakes: bad step arguments and bad value references --------------------------

@pytest.mark.parametrize("fmu", [CTRL, PLANT])
@pytest.mark.parametrize("t, h, message", [
    (1e-3, -1e-3, "fmi2DoStep: communicationStepSize = -0.001: must be > 0 and finite"),
    (1e-3, 0.0, "fmi2DoStep: communicationStepSize = 0.0: must be > 0 and finite"),
    (1e-3, math.nan, "fmi2DoStep: communicationStepSize = nan: must be > 0 and finite"),
    (1e-3, math.inf, "fmi2DoStep: communicationStepSize = inf: must be > 0 and finite"),
    # a repeated step (t = 0 again) and a skipped one
    (0.0, 1e-3, "fmi2DoStep: currentCommunicationPoint = 0.0, but the FMU is at t = 0.001"),
    (2e-3, 1e-3, "fmi2DoStep: currentCommunicationPoint = 0.002, but the FMU is at t = 0.001"),
])
def test_bad_step_arguments_are_fmi2Error_and_change_nothing(dist, capfd, fmu, t, h, message):
    """As in the Reference FMUs, a step size that is not > 0 is fmi2Error; so is a
    communication point that is not the FMU's time (its state is at that time, not t).
    Before, h < 0 and a wrong t returned fmi2OK."""
    inst = Instance(dist / fmu, "host").setup()
    outputs = [n for n, v in inst.vars.items() if v.causality == "output"]
    inst.fmu.doStep(0.0, 1e-3)
    before = inst.get(outputs)
    capfd.readouterr()
    with pytest.raises(FMICallException, match=r"fmi2DoStep failed with status 3 \(error\)"):
        inst.fmu.doStep(t, h)
    assert f"[ERROR] {message}" in capfd.readouterr().out
    assert inst.get(outputs) == before            # getters answer after fmi2Error: nothing moved
    inst.fmu.freeInstance()


@pytest.mark.parametrize("fmu", [CTRL, PLANT])
def test_communication_points_are_matched_to_1e_9_relative(dist, fmu):
    """TIME_TOL: a master's grid t0 + k h differs from the FMU's t + h by rounding only
    (here 1e-12 at t = 0.5, where the tolerance is 1e-9 max(1, t) = 1e-9); 1e-8 is a
    step out of place."""
    from plant_models.integrators import TIME_TOL
    assert TIME_TOL == 1e-9
    inst = Instance(dist / fmu, "grid").setup()
    inst.fmu.doStep(0.0, 0.5)                     # the FMU is at t = 0.5
    inst.fmu.doStep(0.5 + 1e-12, 1e-3)           # accepted
    with pytest.raises(FMICallException, match=r"status 3"):
        inst.fmu.doStep(0.501 + 1e-8, 1e-3)
    inst.fmu.freeInstance()


@pytest.mark.parametrize("fmu", [CTRL, PLANT])
def test_a_step_of_too_many_substeps_is_discarded_and_a_shorter_one_goes_on(dist, capfd, fmu):
    """h = 1e6 s at max_substep = 1e-3 is 1e9 RK4 sub-steps (hours): fmi2Discard at once,
    with the count (before, the call did not return). As the standard has it, the
    instance is then in StepFailed, where fmi2DoStep is not allowed; restoring the state
    saved before, a shorter step goes on."""
    from plant_models.integrators import MAX_SUBSTEPS
    inst = Instance(dist / fmu, "long").setup()
    saved = inst.fmu.getFMUstate()
    with pytest.raises(FMICallException, match=r"status 2 \(discard\)"):
        inst.fmu.doStep(0.0, 1e6)
    out = capfd.readouterr().out
    assert ("fmi2DoStep: communicationStepSize = 1000000.0 would take 1e+09 sub-steps of max_substep = 0.001;"
            f" at most {MAX_SUBSTEPS:.0e}") in out, out
    with pytest.raises(FMICallException, match=r"status 3 \(error\)"):
        inst.fmu.doStep(0.0, 1e-3)
    assert "fmi2DoStep: not allowed in state StepFailed (after fmi2Discard) (only in StepComplete)" in \
        capfd.readouterr().out
    inst.fmu.setFMUstate(saved)
    inst.fmu.doStep(0.0, MAX_SUBSTEPS * 1e-3 / 1e4)     # 100 sub-steps: fine
    inst.fmu.freeFMUstate(saved)
    inst.fmu.freeInstance()


@pytest.mark.parametrize("call, message", [
    (lambda i: i.fmu.setReal([999999], [1.0]), "fmi2SetReal: LookupError: value reference 999999: no such variable"),
    (lambda i: i.fmu.getInteger([999999]), "fmi2GetInteger: LookupError: value reference 999999: no such variable"),
    (lambda i: i.fmu.setReal([i.vr("tau[1]")], [1.0]), "fmi2SetReal: TypeError: tau[1] is an output: it cannot be set"),
    (lambda i: i.fmu.setInteger([i.vr("N_h")], [3]), "fmi2SetInteger: TypeError: N_h is a constant: it cannot be set"),
    (lambda i: i.fmu.setInteger([i.vr("q[1]")], [1]),
     "fmi2SetInteger: TypeError: q[1] (value reference {vr}) is Real, not Integer"),
    (lambda i: i.fmu.setReal([i.vr("Kf")], [3.0]), "fmi2SetReal: TypeError: Kf is a fixed parameter: it can be set "
                                                   "only before fmi2ExitInitializationMode (or after fmi2Reset)"),
    # a valid reference of the short path (fmu_core.c, realSlots) first: the call still names the bad one
    (lambda i: i.fmu.getReal([i.vr("tau[1]"), 999999]), "fmi2GetReal: LookupError: value reference 999999: no such variable"),
    (lambda i: i.fmu.setReal([i.vr("q[1]"), i.vr("tau[1]")], [1.0, 1.0]),
     "fmi2SetReal: TypeError: tau[1] is an output: it cannot be set"),
])
def test_bad_value_references_are_fmi2Error_with_the_variable_named(dist, capfd, call, message):
    """pythonfmu's own messages were "KeyError: 999999" and "'NoneType' object is not
    callable". A fixed parameter set after initialization used to discard the core, and
    the next step failed with "'NoneType' object has no attribute 'kin'"."""
    inst = Instance(dist / CTRL, "vr").setup()
    capfd.readouterr()
    with pytest.raises(FMICallException, match=r"status 3 \(error\)"):
        call(inst)
    assert message.format(vr=inst.vr("q[1]")) in capfd.readouterr().out
    inst.fmu.freeInstance()


def test_a_set_call_with_one_bad_reference_sets_nothing(dist):
    inst = Instance(dist / CTRL, "atomic")
    inst.fmu.setupExperiment(startTime=0.0)
    inst.fmu.enterInitializationMode()
    with pytest.raises(FMICallException):
        inst.fmu.setReal([inst.vr("Kf"), inst.vr("tau[1]")], [7.0, 1.0])
    assert inst["Kf"] == 2.0                      # its start value: the valid reference was not set
    q1 = inst["q[1]"]
    with pytest.raises(FMICallException):          # an input, as the short path sets it, then an output
        inst.fmu.setReal([inst.vr("q[1]"), inst.vr("tau[1]")], [q1 + 1.0, 1.0])
    assert inst["q[1]"] == q1
    inst.fmu.freeInstance()


def test_a_reset_to_another_gravity_gives_the_outputs_of_that_plant(dist):
    """The plant's outputs keep their terms while the state and ``tau_d`` stay
    (contact.outputs_reusing); the C layer zeroes the kernels' work with each configuration,
    so after fmi2Reset and another ``g``, at the same start state and torques, the outputs
    are the new plant's (a fresh instance's, to the bit), not the terms kept of the old."""
    names = ["q[1]", "q[2]", "dq[1]", "dq[2]", "lambda[1]", "lambda_true[1]", "phi", "x_tip", "y_tip"]
    torques = {"tau[1]": 3.0, "tau[2]": -1.5}
    inst = Instance(dist / PLANT, "g").setup()
    inst.set(**torques)
    before = inst.get(names)
    inst.fmu.reset()
    inst.setup(g=4.0)
    inst.set(**torques)
    after = inst.get(names)
    fresh = Instance(dist / PLANT, "fresh").setup(g=4.0)
    fresh.set(**torques)
    assert np.array(after).tobytes() == np.array(fresh.get(names)).tobytes()
    assert after[5] != before[5] and after[:5] == before[:5]        # lambda_true moved, the state not
    fresh.fmu.freeInstance()
    inst.fmu.freeInstance()


@pytest.mark.parametrize("fmu", [CTRL, PLANT])
def test_one_get_of_many_reals_reads_what_the_general_path_reads(dist, fmu):
    """fmi2GetReal and fmi2SetReal of inputs, outputs and parameters take a short path
    (``realSlots`` in fmu_core.c: the slots by value reference); a call with any other
    variable takes the general one. Both read the same doubles, for every Real variable
    of either FMU, before and after a step that follows a set of every input; and an
    input set again to a new value gives the outputs of that value, as a new instance set
    one input at a time does."""
    inst = Instance(dist / fmu, "short").setup()
    md = list(inst.vars.values())
    reals = [v.valueReference for v in md if v.type == "Real" and v.causality != "local"]
    local = next(v.valueReference for v in md if v.causality == "local" and v.type == "Real"
                 and v.variability != "constant") if fmu == CTRL else None
    inputs = [v for v in md if v.causality == "input"]

    def both():
        short = np.array(inst.fmu.getReal(reals))
        general = (np.array(inst.fmu.getReal(reals + [local]))[:-1] if local is not None else
                   np.array([inst.fmu.getReal([vr])[0] for vr in reals]))
        assert short.tobytes() == general.tobytes()
        return short

    before = both()
    u = np.array(inst.fmu.getReal([v.valueReference for v in inputs]))
    inst.fmu.setReal([v.valueReference for v in inputs], list(u))
    assert both().tobytes() == before.tobytes()       # the same inputs set again: the same outputs
    inst.fmu.doStep(0.0, 1e-3)
    after = both()
    assert after.tobytes() != before.tobytes()
    name = inputs[0].name
    moved = float(u[0]) + 1e-3
    inst.fmu.setReal([v.valueReference for v in inputs], [moved] + list(u[1:]))
    one = Instance(dist / fmu, "one").setup()
    one.fmu.doStep(0.0, 1e-3)
    one.set(**{name: moved})
    now = both()
    assert now.tobytes() == np.array(one.fmu.getReal(reals)).tobytes()
    outputs = {v.valueReference for v in md if v.causality == "output"}
    assert any(a != b for vr, a, b in zip(reals, after, now) if vr in outputs)   # recomputed, not kept
    one.fmu.freeInstance()
    inst.fmu.freeInstance()


# -- FMU states from elsewhere --------------------------------------------------------------------

@pytest.mark.parametrize("data, message", [
    (b"", "fmi2DeSerializeFMUstate: 0 bytes that are not a serialized FMU state of this FMU"),
    (b"\x00garbage\xff", "fmi2DeSerializeFMUstate: 9 bytes that are not a serialized FMU state of this FMU"),
    (b'{"a": 1}', "fmi2DeSerializeFMUstate: 8 bytes that are not a serialized FMU state of this FMU"),
    ("plant", "fmi2DeSerializeFMUstate: a state of ConstrainedArm, not of NNHybridController"),
    ("truncated", "fmi2DeSerializeFMUstate: the serialized state's checksum does not match: it was changed or cut"),
])
def test_bytes_that_are_not_this_fmus_state_are_refused_at_deserialization(dist, capfd, data, message):
    """Before, any JSON deserialized (b'{"a": 1}' included), and a restore of it logged
    an error but returned fmi2OK, half applied."""
    ctrl = Instance(dist / CTRL, "ctrl").setup()
    if data == "plant":
        plant = Instance(dist / PLANT, "plant").setup()
        data = plant.fmu.serializeFMUstate(plant.fmu.getFMUstate())
        plant.fmu.freeInstance()
    elif data == "truncated":
        whole = ctrl.fmu.serializeFMUstate(ctrl.fmu.getFMUstate())
        data = whole[:len(whole) // 2]
    capfd.readouterr()
    with pytest.raises(FMICallException, match=r"fmi2DeSerializeFMUstate failed with status 3"):
        ctrl.fmu.deSerializeFMUstate(data)
    assert message in capfd.readouterr().out
    ctrl.fmu.freeInstance()


def test_a_state_that_does_not_fit_is_refused_whole_and_changes_nothing(dist, capfd, tmp_path):
    """A two-joint controller's state set into the three-joint controller (the SSP's
    NNHybridController_3.fmu): the same class, other sizes. fmi2Error, and every value
    reads as before: nothing was half restored. Also a plant's state handle into a controller."""
    from ssp.package import SSP_NAME
    with zipfile.ZipFile(dist / SSP_NAME) as z:
        three = tmp_path / "NNHybridController_3.fmu"
        three.write_bytes(z.read("resources/NNHybridController_3.fmu"))
    two, big, plant = (Instance(dist / CTRL, "two").setup(), Instance(three, "three").setup(),
                       Instance(dist / PLANT, "plant").setup())
    big.set(**{"q[1]": 0.3, "lambda[1]": 4.0})
    big.fmu.doStep(0.0, 1e-3)
    names = [n for n, v in big.vars.items() if v.type == "Real" and v.causality in ("output", "input", "parameter")]
    before = big.get(names)
    # another FMU's state handles are pointers this library never made: refused unread
    for donor in (two, plant):
        capfd.readouterr()
        handle = donor.fmu.getFMUstate()
        with pytest.raises(FMICallException, match=r"fmi2SetFMUstate failed with status 3"):
            big.fmu.setFMUstate(handle)
        assert "is no FMU state of this FMU (freed already, or never made by it)" in capfd.readouterr().out
        assert big.get(names) == before
        big.fmu.reset()                          # after fmi2Error: reset, then the same run again
        big.setup()
        big.set(**{"q[1]": 0.3, "lambda[1]": 4.0})
        big.fmu.doStep(0.0, 1e-3)
    # and their serialized states are another FMU's, by name
    for donor, message in ((two, "fmi2DeSerializeFMUstate: a state of another build of NNHybridController"),
                           (plant, "fmi2DeSerializeFMUstate: a state of ConstrainedArm, not of NNHybridController")):
        capfd.readouterr()
        blob = donor.fmu.serializeFMUstate(donor.fmu.getFMUstate())
        with pytest.raises(FMICallException, match=r"fmi2DeSerializeFMUstate failed with status 3"):
            big.fmu.deSerializeFMUstate(blob)
        assert message in capfd.readouterr().out
        big.fmu.reset()
        big.setup()
    for inst in (two, big, plant):
        inst.fmu.freeInstance()


def test_a_state_failing_halfway_is_rolled_back(dist, capfd):
    """A state of an initialized instance, with another time and inputs and a parameter
    that does not validate (Kf = -1, sealed again), set into an instance not yet
    initialized: its time, inputs and parameters apply, then fail the checks of
    fmi2ExitInitializationMode; the instance gets its own time, inputs and parameters
    back (fmi2Error, by name)."""
    from native_state import decode, encode, parameter_slots

    from fmu_controller.law import ControllerParameters
    source = Instance(dist / CTRL, "src").setup()
    state = decode(source.fmu.serializeFMUstate(source.fmu.getFMUstate()))
    state["time"], state["u"][0], state["u"][1] = 7.0, 0.5, -1.0
    state["P"][parameter_slots(ControllerParameters(2))[0]["Kf"]] = -1.0
    ctrl = Instance(dist / CTRL, "ctrl")
    handle = ctrl.fmu.deSerializeFMUstate(encode(state))
    ctrl.set(**{"q[1]": 1.2, "Kv": 15.0})
    capfd.readouterr()
    with pytest.raises(FMICallException, match=r"fmi2SetFMUstate failed with status 3"):
        ctrl.fmu.setFMUstate(handle)
    assert "fmi2SetFMUstate: it does not fit this instance (ctrl.Kf = -1.0: must be >= 0)" in capfd.readouterr().out
    assert ctrl.get(["q[1]", "q[2]", "Kv", "Kf"])[:1] == [1.2] and ctrl["Kv"] == 15.0 and ctrl["Kf"] == 2.0
    status = ctypes.c_double()
    ctrl.fmu.fmi2GetRealStatus(ctrl.fmu.component, 2, ctypes.byref(status))     # fmi2LastSuccessfulTime
    assert status.value == 0.0
    ctrl.fmu.freeInstance()
    source.close()


# -- the call sequence -----------------------------------------------------------------------------

@pytest.mark.parametrize("fmu", [CTRL, PLANT])
@pytest.mark.parametrize("calls, message", [
    # before, a doStep before initialization was fmi2Discard "'NoneType' object has no attribute 'derivative'",
    # a second fmi2EnterInitializationMode and a doStep after fmi2Terminate returned fmi2OK
    (lambda i: i.fmu.doStep(0.0, 1e-3), "fmi2DoStep: not allowed in state Instantiated (only in StepComplete)"),
    (lambda i: (i.setup(), i.fmu.enterInitializationMode()),
     "fmi2EnterInitializationMode: not allowed in state StepComplete (only in Instantiated)"),
    (lambda i: (i.setup(), i.fmu.doStep(0.0, 1e-3), i.fmu.terminate(), i.fmu.doStep(1e-3, 1e-3)),
     "fmi2DoStep: not allowed in state Terminated (only in StepComplete)"),
])
def test_calls_out_of_sequence_are_fmi2Error_and_a_reset_starts_over(dist, capfd, fmu, calls, message):
    inst = Instance(dist / fmu, "seq")
    with pytest.raises(FMICallException, match=r"status 3 \(error\)"):
        calls(inst)
    assert f"[ERROR] {message}" in capfd.readouterr().out
    inst.fmu.reset()
    inst.setup()
    inst.fmu.doStep(0.0, 1e-3)
    inst.fmu.terminate()
    inst.fmu.freeInstance()


@pytest.mark.parametrize("fmu", [CTRL, PLANT])
def test_a_state_restored_into_a_fresh_instance_steps_on_without_initialization(dist, fmu):
    """fmusim --initial-fmu-state-file: fmi2Instantiate, fmi2SetFMUstate, then fmi2DoStep
    with no initialization. The state carries its phase (as the Reference FMUs' does), so
    the fresh instance steps on, bit for bit with the one the state came from."""
    a = Instance(dist / fmu, "a").setup()
    inputs = {"q[1]": 1.05, "lambda[1]": 8.0} if fmu == CTRL else {"tau[1]": 5.0, "tau[2]": -1.0}
    a.set(**inputs)
    for k in range(5):
        a.fmu.doStep(k * 1e-3, 1e-3)
    data = a.fmu.serializeFMUstate(a.fmu.getFMUstate())
    b = Instance(dist / fmu, "b")                  # instantiated only
    b.fmu.setFMUstate(b.fmu.deSerializeFMUstate(data))
    outputs = [n for n, v in a.vars.items() if v.causality == "output"]
    for k in range(5, 10):
        a.fmu.doStep(k * 1e-3, 1e-3)
        b.fmu.doStep(k * 1e-3, 1e-3)
        assert b.get(outputs) == a.get(outputs)
    a.fmu.freeInstance()
    b.fmu.freeInstance()


@pytest.mark.parametrize("fmu", ["NNHybridController_3.fmu", "ConstrainedArm_3.fmu"])
def test_three_joint_fmus_run_from_their_own_start_values(dist, tmp_path, fmu):
    """`nnhfc build --joints 3` (here: the SSP's three-joint FMUs, built the same way):
    the plant's own start values were off the reachable surface (fmi2Error at
    initialization), the controller's inputs started at q = 0 where J2 is singular
    (every step discarded; fmpy simulate spun for minutes). Their start values are the
    three_link_wall scenario's: `fmpy simulate` runs each alone to 1 s."""
    from ssp.package import SSP_NAME
    with zipfile.ZipFile(dist / SSP_NAME) as z:
        path = tmp_path / fmu
        path.write_bytes(z.read(f"resources/{fmu}"))
    out = tmp_path / "out.csv"
    fmpy_cli = Path(sys.executable).parent / "fmpy"        # fmpy's console script
    r = subprocess.run([str(fmpy_cli), "simulate", str(path), "--stop-time", "1",
                        "--output-file", str(out)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    rows = [line.split(",") for line in out.read_text().splitlines()[1:]]
    assert float(rows[-1][0]) == pytest.approx(1.0)
    assert all(math.isfinite(float(v)) for row in rows for v in row)
    md = read_model_description(str(path))
    starts = {v.name: v.start for v in md.modelVariables}
    if fmu.startswith("Constrained"):
        assert float(starts["a[1]"]) == 0.8 and float(starts["wall_x"]) == 1.6      # the scenario's arm
    else:
        q = [float(starts[f"q[{i}]"]) for i in (1, 2, 3)]
        assert q[:2] == [0.9, -0.9] and abs(q[2]) > 0.1                              # on the surface
