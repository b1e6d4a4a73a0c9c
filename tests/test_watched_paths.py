"""Paths that no figure watched: each test fails when the path is wrong.

An outside mutation probe found that these could be broken with every test green:
the order in which Gauss-Seidel steps the FMUs, the force integral (K_I != 0)
through FMU state save/restore and serialization, the sensor's time constant
inside the plant FMU.
"""


import numpy as np
import pytest

from experiments.runs import run_system
from ssp.package import SSP_NAME
from tests.fmu_helpers import Instance

CTRL = "NNHybridController.fmu"


def _steps(inst, k0, n, h=1e-3):
    out = []
    for k in range(k0, k0 + n):
        inst.fmu.doStep(k * h, h)
        out.append(inst.get(["tau[1]", "tau[2]", "lambda_err[1]", "W_norm"]))
    return np.array(out)


def test_the_force_integral_survives_save_restore_and_serialization(dist):
    """With K_I = 20 the force integral z (K7) is a state of the controller: a state
    saved after 200 steps, serialized, deserialized into a fresh instance, gives the
    next 200 steps of the original to the last bit; without z in the state it would
    start from z = 0, and z matters (K_I = 0 gives other torques)."""
    inputs = {"q[1]": 1.1, "q[2]": -1.83, "lambda[1]": 4.0}          # lambda_d - lambda = 6 N: z grows
    a = Instance(dist / CTRL, "a").setup(KI=20.0)
    a.set(**inputs)
    _steps(a, 0, 200)
    data = a.fmu.serializeFMUstate(a.fmu.getFMUstate())
    from native_state import decode
    z = decode(data)["x"][-1]                                       # xc = [vec W, vec V, z]
    assert z == pytest.approx(200 * 1e-3 * 6.0, rel=1e-12)         # z' = lambda_d - lambda_m, held
    expected = _steps(a, 200, 200)
    b = Instance(dist / CTRL, "b")
    b.fmu.setFMUstate(b.fmu.deSerializeFMUstate(data))
    np.testing.assert_array_equal(_steps(b, 200, 200), expected)
    c = Instance(dist / CTRL, "c").setup(KI=0.0)
    c.set(**inputs)
    _steps(c, 0, 200)
    assert not np.allclose(_steps(c, 200, 200)[:, :2], expected[:, :2], rtol=1e-6)
    for inst in (a, b, c):
        inst.close()


def test_gauss_seidel_steps_the_plant_first(dist):
    """The plant's outputs depend on no input, so it steps first and the controller
    steps on its new outputs. Reversed (or Jacobi), the run differs by O(h): here
    max |tau - tau_GS| over 0.2 s is well above round-off."""
    gs, master = run_system(dist / SSP_NAME, stop=0.2)
    assert master.order == ["plant", "ctrl"]
    jacobi, _ = run_system(dist / SSP_NAME, stop=0.2, algorithm="jacobi")
    d = np.max(np.abs(gs["ctrl.tau[1]"] - jacobi["ctrl.tau[1]"]))
    assert 1e-6 < d < 5.0


def test_the_plant_fmus_sensor_follows_its_own_time_constant(dist):
    """The force sensor is lambda_m' = (lambda_true - lambda_m) / T_s (C2) inside the
    plant FMU. With T_s = 50 ms (not the default 20 ms), each recorded step of lambda_m
    is the exact first-order response to lambda_true held at the step's start,
    lambda_true + (lambda_m - lambda_true) e^(-h/T_s), to within what the input's own
    change over the step can move it, (1 - e^(-h/T_s)) max |delta lambda_true|; with
    T_s = 20 ms the same check fails by two orders of magnitude."""
    T = 0.05
    res, m = run_system(dist / SSP_NAME, settings={"plant.sensor_tau": T}, stop=0.5)
    t, lam, lam_true = res.time, res["plant.lambda[1]"], res["plant.lambda_true[1]"]
    h = t[1] - t[0]
    k = np.arange(100, len(t) - 1)                       # after the first 0.1 s

    def miss(Ts):
        held = lam_true[k] + (lam[k] - lam_true[k]) * np.exp(-h / Ts)
        return np.max(np.abs(lam[k + 1] - held))

    bound = (1 - np.exp(-h / T)) * np.max(np.abs(np.diff(lam_true[k[0]:])))
    assert miss(T) <= bound, (miss(T), bound)
    assert miss(0.02) > 20 * bound


def test_an_unindexed_name_sets_every_element(dist):
    """The README: `--set ctrl.q1_offset=0.8` sets every element (here of the three-link
    controller's two free coordinates, and `plant.a` the plant's three link lengths). At
    t = 0, e = q1d - q1 = 0.8 - q1_start for both, and the arm's start configuration is the
    one the reference computes from the same settings (three equal links of 0.75 m)."""
    from experiments.reference import simulate_reference
    from experiments.scenarios import make_scenario
    settings = {"ctrl.q1_offset": "0.8", "plant.a": "0.75"}
    res, m = run_system(dist / SSP_NAME, "ThreeLinkWall", settings, stop=0.01)
    sc = make_scenario("three_link_wall", settings)
    assert list(sc.ctrl.q1_offset) == [0.8, 0.8] and list(sc.plant.a) == [0.75, 0.75, 0.75]
    for i in (1, 2):
        assert res[f"ctrl.e[{i}]"][0] == pytest.approx(0.8 - sc.plant.q1_start[i - 1], abs=1e-12)
    sc.stop_time = 0.01
    ref = simulate_reference(sc, output_interval=0.01)
    for i in (1, 2, 3):
        assert res[f"plant.q[{i}]"][0] == pytest.approx(ref[f"q[{i}]"][0], abs=1e-9)


@pytest.mark.parametrize("tol", [1e-10, 1e-4])
def test_the_loop_solver_meets_the_tolerance_it_is_given(dist, tol):
    """IdealSensing closes tau <-> lambda algebraically. At every communication point the
    controller's lambda input and the plant's lambda_true output (the loop's two ends) agree
    to Newton's test, |difference| <= tol (1 + |lambda|); and a looser tolerance takes fewer
    iterations (a master that ignored tol would not)."""
    from cosim.observers import Recorder
    rec = Recorder({"ctrl": ["lambda[1]", "tau[1]"], "plant": ["lambda_true[1]"]})
    res, m = run_system(dist / SSP_NAME, "IdealSensing", stop=0.5, tol=tol, observers=[rec])
    assert m.loops and m.loop_mode == "solve"
    got = rec.result()
    lam_in, lam_out = got["ctrl.lambda[1]"], got["plant.lambda_true[1]"]
    gap = np.abs(lam_in - lam_out)
    assert np.all(gap <= tol * (1 + np.abs(lam_in))), np.max(gap / (1 + np.abs(lam_in)))
    iterations = m.newton_iterations
    if tol == 1e-4:
        _, tight = run_system(dist / SSP_NAME, "IdealSensing", stop=0.5, tol=1e-10)
        assert iterations < tight.newton_iterations
        assert np.max(gap) > 1e-10 * (1 + np.max(np.abs(lam_in)))   # the loose solve is looser
