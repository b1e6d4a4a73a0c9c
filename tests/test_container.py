"""HybridForceControlSystem.fmu: the closed loop as one FMU, for fmpy's command line.

Tolerance against the project's master: the container steps the controller
and the plant in its own order (controller first, with the measurement of
t_k), the master plant first; as between masters (test_cosim_system), the q
trajectories then differ by about h max|dq|, and the test allows 2 h max|dq|.
"""

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from fmpy.validation import validate_fmu

from experiments.runs import run_system
from nnhfc.container import CONTAINER_NAME
from ssp.package import SSP_NAME
from tests.conftest import bare_env


def read_csv(path):
    rows = Path(path).read_text().splitlines()
    names = [h.strip('"') for h in rows[0].split(",")]
    return names, np.array([[float(v) for v in r.split(",")] for r in rows[1:]])


def test_fmpy_validate_finds_no_problem(dist):
    assert validate_fmu(str(dist / CONTAINER_NAME)) == []


@pytest.mark.slow
def test_fmpy_command_line_reproduces_the_default_scenario(dist, tmp_path):
    out = tmp_path / "c.csv"
    fmpy_cli = Path(sys.executable).parent / "fmpy"
    r = subprocess.run([str(fmpy_cli), "simulate", str(dist / CONTAINER_NAME), "--stop-time", "20",
                        "--output-interval", "0.001", "--output-file", str(out)],
                       capture_output=True, text=True, timeout=1800)
    assert r.returncode == 0, r.stderr
    names, data = read_csv(out)
    t, q1 = data[:, 0], data[:, names.index("q[1]")]
    assert t[-1] == pytest.approx(20.0)
    e = 0.9 + 0.3 * np.sin(t) - q1
    assert np.max(np.abs(e[t >= 10])) < 5e-3
    np.testing.assert_allclose(data[:, names.index("e[1]")], e, atol=1e-12)
    ours, m = run_system(dist / SSP_NAME, stop=5.0)
    w = t <= 5.0
    tol = 2 * m.h * np.max(np.abs(ours["plant.dq[1]"]))
    assert np.max(np.abs(q1[w] - np.interp(t[w], ours.time, ours["plant.q[1]"]))) < tol


def test_parameters_reach_the_nested_fmus(dist, tmp_path):
    out = tmp_path / "c.csv"
    fmpy_cli = Path(sys.executable).parent / "fmpy"
    r = subprocess.run([str(fmpy_cli), "simulate", str(dist / CONTAINER_NAME), "--stop-time", "0.01",
                        "--output-interval", "0.001", "--start-values", "lambda_d[1]", "20",
                        "--output-file", str(out)], capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr
    names, data = read_csv(out)
    # lambda_err = lambda_d - lambda (sensor output, 0 at t = 0)
    assert data[0, names.index("lambda_err[1]")] == pytest.approx(20.0)



@pytest.mark.parametrize("name, value, message", [
    ("Kf", "-1", "ctrl.Kf = -1.0: must be >= 0"),
    ("plant_k_env", "0", "plant.k_env = 0.0: must be > 0"),
])
def test_a_bad_start_value_is_an_error_of_the_nested_fmu_not_a_crash(dist, name, value, message):
    """fmpy's container passes fmi2Instantiate a callback struct that does not outlive the
    call; nnhfc's binary kept the pointer, so the first message it logged (only errors
    are logged with logging off) jumped through freed memory: SIGSEGV, exit -11. It
    copies the struct now: exit 1, the FMU's message, fmi2Error."""
    fmpy_cli = Path(sys.executable).parent / "fmpy"
    r = subprocess.run([str(fmpy_cli), "simulate", str(dist / CONTAINER_NAME), "--stop-time", "0.01",
                        "--start-values", name, value], capture_output=True, text=True, timeout=600)
    assert r.returncode == 1, (r.returncode, r.stderr[-2000:])
    assert "[ERROR]" in r.stdout and message in r.stdout, r.stdout
    assert "fmi2ExitInitializationMode failed with status 3 (error)" in r.stderr


def test_runs_in_omsimulator_as_a_single_fmu(dist, tools, tmp_path):
    """OMSimulator's command line (a C++ host) with neither LD_PRELOAD nor
    PYTHONPATH: the nested FMUs find Python and their packages themselves."""
    env = bare_env()
    r = subprocess.run([str(tools / "omsimulator" / "bin" / "OMSimulator"), "--stopTime=0.5",
                        "--resultFile=oms.csv", str(dist / CONTAINER_NAME)],
                       capture_output=True, text=True, env=env, cwd=tmp_path, timeout=600)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    names, data = read_csv(tmp_path / "oms.csv")
    col = [n for n in names if n.endswith("q[1]")][0]
    assert data[-1, 0] == pytest.approx(0.5)
    assert all(math.isfinite(v) for v in data[:, names.index(col)])


#: each container parameter, a value its nested FMU refuses, and the line naming the nested variable
REFUSED = {
    "Lambda": ("-1", "ctrl.Lambda = -1.0: must be > 0"), "Kv": ("0", "ctrl.Kv = 0.0: must be > 0"),
    "Kf": ("-1", "ctrl.Kf = -1.0: must be >= 0"), "KI": ("-2", "ctrl.KI = -2.0: must be >= 0"),
    "F_gain": ("0", "ctrl.F_gain = 0.0: must be > 0"), "G_gain": ("-3", "ctrl.G_gain = -3.0: must be > 0"),
    "kappa": ("0", "ctrl.kappa = 0.0: must be > 0"), "Kz": ("-1", "ctrl.Kz = -1.0: must be >= 0"),
    "ZB": ("-1", "ctrl.ZB = -1.0: must be >= 0"), "weight_seed": ("-1", "ctrl.weight_seed = -1: must be >= 0"),
    "q1_offset[1]": ("nan", "ctrl.q1_offset[1] = nan: must be finite"),
    "q1_amplitude[1]": ("inf", "ctrl.q1_amplitude[1] = inf: must be finite"),
    "q1_omega[1]": ("nan", "ctrl.q1_omega[1] = nan: must be finite"),
    "lambda_d[1]": ("nan", "ctrl.lambda_d[1] = nan: must be finite"),
    "plant_sensor_tau": ("0", "sensor_tau = 0.0: must be > 0 in the FMU"),
    "plant_k_env": ("0", "plant.k_env = 0.0: must be > 0"),
    "plant_d_env": ("-1", "plant.d_env = -1.0: must be >= 0"),
    "plant_q1_start[1]": ("nan", "plant.q1_start[1] = nan: must be finite"),
}


def test_every_container_parameter_reaches_its_own_nested_variable(dist):
    """Each of the container's parameters, set to a value its FMU refuses, is refused by
    the nested FMU under that variable's own name (a mapping off by one, as fmpy's
    container's value references once were, names another variable or none); and
    learning = false, the one that cannot be refused, keeps W at zero."""
    from concurrent.futures import ThreadPoolExecutor

    from fmpy import read_model_description
    params = [v.name for v in read_model_description(str(dist / CONTAINER_NAME)).modelVariables
              if v.causality == "parameter"]
    assert len(params) == 19 and set(params) == set(REFUSED) | {"learning"}
    fmpy_cli = Path(sys.executable).parent / "fmpy"

    def simulate(*start):
        return subprocess.run([str(fmpy_cli), "simulate", str(dist / CONTAINER_NAME), "--stop-time", "0.05",
                               "--output-interval", "0.001", "--start-values", *start],
                              capture_output=True, text=True, timeout=600)

    with ThreadPoolExecutor(2) as pool:
        runs = dict(zip(REFUSED, pool.map(lambda n: simulate(n, REFUSED[n][0]), REFUSED)))
    wrong = {n: r.stdout[-300:] for n, r in runs.items()
             if r.returncode != 1 or "[ERROR] " not in r.stdout or REFUSED[n][1] not in r.stdout}
    assert wrong == {}
    import tempfile
    with tempfile.TemporaryDirectory() as tmp:
        w = {}
        for learning in ("true", "false"):
            out = Path(tmp) / f"{learning}.csv"
            r = subprocess.run([str(fmpy_cli), "simulate", str(dist / CONTAINER_NAME), "--stop-time", "0.05",
                                "--output-interval", "0.001", "--start-values", "learning", learning,
                                "--output-file", str(out)], capture_output=True, text=True, timeout=600)
            assert r.returncode == 0, r.stderr[-1000:]
            names, data = read_csv(out)
            w[learning] = data[:, names.index("W_norm")]
    assert np.all(w["false"] == 0.0) and w["true"][-1] > 0.0
