"""experiments.native_reference: the reference on nnhfc build's kernel library, the same
doubles as numba's JIT-compiled kernels, and ``nnhfc reference`` without numba or scipy.

Tolerances: none. The library's code is numba's compilation of the same functions
(the baseline CPU, no fast-math: LLVM neither reorders nor fuses a floating-point
operation), so every state, signal and count is the JIT path's exactly; the command's
figures are benchmark.md's to its printed digits (:func:`test_reference.reproduces`).
"""

import json
import math
import subprocess
import sys

import numpy as np
import pytest
from test_reference import reproduces

from experiments import native_reference
from experiments.reference import MonolithicSystem
from experiments.scenarios import make_scenario
from fmu_controller import closed_loop
from plant_models.accel import jit_enabled
from plant_models.ode import NOT_FINITE, SUCCESS

IDEAL = {"plant.sensor_tau": 0}


@pytest.fixture(scope="module")
def library(dist):
    """This core's kernel library, which ``nnhfc build`` (the ``dist`` fixture) links."""
    if not native_reference.available():
        pytest.skip(f"no kernel library at {native_reference.library_path()} (nnhfc build found no C compiler)")
    return native_reference.library_path()


@pytest.mark.skipif(not jit_enabled(), reason="numba's kernels to compare with: numba is not installed")
@pytest.mark.parametrize("name, settings", [("default", {}), ("default", {**IDEAL, "ctrl.learning": False}),
                                            ("two_link_circle", IDEAL), ("default", {"ctrl.KI": 20})])
def test_the_library_integrates_and_samples_as_numbas_kernels(library, name, settings):
    """2 s of the closed loop sampled every 10 ms: the states, the signals, the evaluations,
    the status and the state reached are numba's, to the bit."""
    sys_ = MonolithicSystem(make_scenario(name, settings))
    args = sys_.kernel_args()
    grid = np.arange(201) * 0.01
    settings = (0.0, 2.0, sys_.initial_state(), grid, 1e-9, sys_.error_weights(1e-9), math.inf, args)
    Y, rows, nfev, status, t, y, bad = native_reference.integrate_and_sample(*settings)
    Y_jit, nfev_jit, status_jit, t_jit, y_jit = closed_loop.integrate(*settings)
    rows_jit, bad_jit = closed_loop.closed_loop_samples(grid, Y_jit, *args)
    assert (nfev, status, t, bad) == (nfev_jit, status_jit, t_jit, bad_jit) and status == SUCCESS
    assert np.array_equal(Y, Y_jit) and np.array_equal(y, y_jit) and np.array_equal(rows, rows_jit)
    assert nfev > 12 * 20                 # it integrated: at least 20 steps of 12 evaluations


def test_a_closed_loop_that_is_not_finite_stops_the_library_where_numba_stops(library):
    """q1d swinging by 3 rad leaves the model at t = 0.22 s (test_reference): the library
    returns NOT_FINITE at the evaluation that was not finite, the state of it, as numba's
    kernels do where they are installed."""
    sys_ = MonolithicSystem(make_scenario("default", {**IDEAL, "ctrl.q1_amplitude": 3.0}))
    grid = np.arange(101) * 0.01
    settings = (0.0, 1.0, sys_.initial_state(), grid, 1e-9, sys_.error_weights(1e-9), math.inf, sys_.kernel_args())
    _, _, nfev, status, t, y, _ = native_reference.integrate_and_sample(*settings)
    assert status == NOT_FINITE and 0.2 < t < 0.25
    if jit_enabled():
        _, nfev_jit, status_jit, t_jit, y_jit = closed_loop.integrate(*settings)
        assert (nfev, status, t) == (nfev_jit, status_jit, t_jit) and np.array_equal(y, y_jit, equal_nan=True)


def _reference(tmp_path, name, *extra, env=None):
    """``nnhfc reference --stop 20`` as the console script runs it (its own process), and
    which of numba and scipy it imported."""
    out, js = tmp_path / f"{name}.csv", tmp_path / f"{name}.json"
    code = ("import sys; from nnhfc import cli; code = cli.main(); "
            "print('imported', 'numba' in sys.modules, 'scipy' in sys.modules); sys.exit(code)")
    argv = ["nnhfc", "reference", "--out", str(out), "--json", str(js), *extra]
    r = subprocess.run([sys.executable, "-c", f"import sys; sys.argv = {argv!r}; " + code],
                       capture_output=True, text=True, env=env)
    assert r.returncode == 0, r.stderr[-2000:]
    return out.read_bytes(), json.loads(js.read_text()), r.stdout


@pytest.mark.slow
def test_nnhfc_reference_runs_on_the_library_without_numba_or_scipy(library, tmp_path):
    """Issue 28: with the library, ``nnhfc reference`` imports neither numba nor scipy and
    prints benchmark.md's max|e| 3.417e-3 rad and rms lambda~ 3.393 N; its CSV is the same
    bytes as the same command's on numba's kernels (``NNHFC_KERNEL_LIBRARY=0``), start
    values computed by numba included."""
    import os
    env = {k: v for k, v in os.environ.items() if k not in ("NNHFC_JIT", native_reference.LIBRARY_ENV)}
    csv, figures, printed = _reference(tmp_path, "library", env=env)
    assert "imported False False" in printed
    assert reproduces(figures["max_abs_e"], "3.417e-3") and reproduces(figures["rms_lambda_err"], "3.393")
    if not jit_enabled():
        return
    csv_jit, figures_jit, printed_jit = _reference(tmp_path, "jit", env={**env, native_reference.LIBRARY_ENV: "0"})
    assert "imported True True" in printed_jit
    assert csv == csv_jit
    assert {k: v for k, v in figures.items() if k != "wall_time_s"} == \
        {k: v for k, v in figures_jit.items() if k != "wall_time_s"}


def test_a_system_without_a_closed_loop_kernel_is_run_where_numba_is(library, tmp_path):
    """Three joints have no closed-loop kernel: the command, on the library's side, runs
    itself again with numba's kernels and scipy's LSODA, and prints what that run found."""
    import os
    env = {k: v for k, v in os.environ.items() if k not in ("NNHFC_JIT", native_reference.LIBRARY_ENV)}
    _, figures, printed = _reference(tmp_path, "three", "--scenario", "three_link_wall", "--stop", "0.05",
                                     "--set", "plant.sensor_tau=0", env=env)
    assert "LSODA" in printed
    assert figures["max_abs_e"] > 0 and math.isfinite(figures["rms_lambda_err"])


def test_a_bad_option_is_one_line_on_the_librarys_side_too(library, tmp_path):
    """``--stop -1`` for three joints, in a process that imported the core without numba:
    one line naming the option, exit 1 and no CSV, as on numba's side."""
    import os
    env = {k: v for k, v in os.environ.items() if k not in ("NNHFC_JIT", native_reference.LIBRARY_ENV)}
    argv = ["nnhfc", "reference", "--scenario", "three_link_wall", "--stop", "-1", "--out", str(tmp_path / "x.csv")]
    code = f"import sys; sys.argv = {argv!r}; from nnhfc import cli; sys.exit(cli.main())"
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
    assert r.returncode == 1
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "--stop" in lines[0] and "-1" in lines[0], r.stderr
    assert not (tmp_path / "x.csv").exists()
