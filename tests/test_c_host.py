"""The FMUs in a plain C host (``tests/c_host/fmu_host.c``): dlopen, instantiate,
initialize, 1,000 steps of the default scenario, state rollback, terminate,
free, dlclose, exit — with nothing of Python in the host (the native libraries need
none; ``tests/test_native_fmu.py`` runs them where no Python can be found)."""

import math
import os
import shutil
import subprocess

import pytest
from conftest import ROOT, bare_env
from fmpy import extract, read_model_description
from fmu_helpers import Instance

HOST_SRC = ROOT / "tests" / "c_host" / "fmu_host.c"
CTRL, PLANT = "NNHybridController.fmu", "ConstrainedArm.fmu"


@pytest.fixture(scope="module")
def host(tmp_path_factory):
    import fmpy
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        pytest.skip("no C compiler to build the test host")
    exe = tmp_path_factory.mktemp("host") / "fmu_host"
    headers = os.path.join(os.path.dirname(fmpy.__file__), "c-code")
    subprocess.run([cc, "-O1", "-Wall", "-Werror", "-I", headers, "-I", str(HOST_SRC.parent), "-o", str(exe),
                    str(HOST_SRC), "-ldl", "-lpthread"],
                   check=True, capture_output=True, text=True)
    return exe


@pytest.fixture(scope="module")
def unzipped(dist):
    dirs = {name: extract(str(dist / name)) for name in (CTRL, PLANT)}
    yield dirs
    for d in dirs.values():
        shutil.rmtree(d, ignore_errors=True)


def _vrs(path):
    md = read_model_description(str(path))
    return md, {v.name: v.valueReference for v in md.modelVariables}


def default_plan(dist, unzipped, steps=1000, starts=(), expect_init=None, thread=False):
    """Plan for the host: controller (0) and plant (1) in the order of
    ``tests/plain_fmpy_loop.py`` (plant -> controller, controller -> plant,
    then both step)."""
    cmd, cvr = _vrs(dist / CTRL)
    pmd, pvr = _vrs(dist / PLANT)
    lines = [f"fmu {unzipped[CTRL]} {cmd.coSimulation.modelIdentifier} {cmd.guid} ctrl",
             f"fmu {unzipped[PLANT]} {pmd.coSimulation.modelIdentifier} {pmd.guid} plant",
             f"steps {steps}", "h 0.001", f"thread {int(thread)}"]
    if expect_init is not None:
        lines.append("expect_init {} {}".format(*expect_init))
    for fmu, name, value in starts:
        lines.append(f"start {fmu} {(cvr, pvr)[fmu][name]} {value!r}")
    for name in ("q[1]", "q[2]", "dq[1]", "dq[2]", "lambda[1]"):
        lines.append(f"connect 1 {pvr[name]} 0 {cvr[name]}")
    for name in ("tau[1]", "tau[2]"):
        lines.append(f"connect 0 {cvr[name]} 1 {pvr[name]}")
    outputs = [(1, "q[1]"), (1, "q[2]"), (1, "lambda_true[1]"), (0, "tau[1]"), (0, "W_norm"), (0, "e[1]")]
    for fmu, name in outputs:
        lines.append(f"output {fmu} {(cvr, pvr)[fmu][name]}")
    return "\n".join(lines) + "\n", outputs


def run_host(host, plan_text, tmp_path, **env):
    plan = tmp_path / "plan.txt"
    plan.write_text(plan_text)
    env = bare_env(**env)
    return subprocess.run([str(host), str(plan)], capture_output=True, text=True, env=env, timeout=300)


def fmpy_same_sequence(dist, steps):
    """The host's sequence through fmpy in this process (same binary, same order)."""
    ctrl, plant = Instance(dist / CTRL, "ctrl").setup(), Instance(dist / PLANT, "plant").setup()
    meas = ["q[1]", "q[2]", "dq[1]", "dq[2]", "lambda[1]"]
    for n in range(steps):
        ctrl.set(**dict(zip(meas, plant.get(meas))))
        plant.set(**dict(zip(["tau[1]", "tau[2]"], ctrl.get(["tau[1]", "tau[2]"]))))
        ctrl.fmu.doStep(n * 1e-3, 1e-3)
        plant.fmu.doStep(n * 1e-3, 1e-3)
    values = {(1, k): plant[k] for k in ("q[1]", "q[2]", "lambda_true[1]")}
    values.update({(0, k): ctrl[k] for k in ("tau[1]", "W_norm", "e[1]")})
    ctrl.close()
    plant.close()
    return values


def test_both_fmus_run_1000_steps_and_exit_0_ten_times(host, dist, unzipped, tmp_path):
    plan, outputs = default_plan(dist, unzipped)
    results = []
    for _ in range(10):
        r = run_host(host, plan, tmp_path)
        assert r.returncode == 0, (r.returncode, r.stderr[-2000:])
        assert "corrupted" not in r.stderr and "Error" not in r.stderr, r.stderr[-2000:]
        results.append(r.stdout)
    assert len(set(results)) == 1                     # the same figures every time
    got = {out: float(line.split()[2]) for out, line in zip(outputs, results[0].splitlines())}
    # the same sequence through fmpy in a Python process: the same numbers
    # (the rollback halfway through changes nothing)
    expected = fmpy_same_sequence(dist, 1000)
    for key, value in expected.items():
        assert got[key] == pytest.approx(value, rel=1e-12, abs=1e-12), key
    # and it is the controlled system: after 1 s the force is near lambda_d = 10 N
    assert math.isfinite(got[(0, "W_norm")]) and 0 < got[(1, "lambda_true[1]")] < 40


def test_stepping_on_another_thread_than_the_one_that_instantiated(host, dist, unzipped, tmp_path):
    """Load and instantiate on the main thread, step, terminate and free on a
    second one (as Simulink does): exit 0 and the same figures as one thread."""
    one = run_host(host, default_plan(dist, unzipped, steps=300)[0], tmp_path)
    two = run_host(host, default_plan(dist, unzipped, steps=300, thread=True)[0], tmp_path)
    assert one.returncode == 0 and two.returncode == 0, (two.returncode, two.stderr[-2000:])
    assert two.stdout == one.stdout and len(two.stdout.splitlines()) == 6


@pytest.mark.parametrize("fmu, name, value, message", [
    (0, "Kv", -1.0, "Kv = -1.0: must be > 0"),
    (1, "q1_start[1]", 1.5, "out of reach of the last link"),
])
def test_bad_parameter_gives_fmi2Error_in_the_c_host_and_exits_cleanly(
        host, dist, unzipped, tmp_path, fmu, name, value, message):
    plan, _ = default_plan(dist, unzipped, starts=[(fmu, name, value)], expect_init=(fmu, 3))
    r = run_host(host, plan, tmp_path)
    assert r.returncode == 0, (r.returncode, r.stderr[-2000:])
    assert f"init {fmu} Error" in r.stdout
    assert "[Error]" in r.stderr and message in r.stderr, r.stderr
    assert "Fatal" not in r.stderr
