"""fmu_runtime.constrained_arm (the ConstrainedArm slave) in this process, driven by name as a
master drives it, against the plant computed directly (plant_models.plant): the outputs
(docs/theory.md R1, R5-R7, C1, C2) and a step (RK4 of the plant's derivative with tau held,
in sub-steps of max_substep), for the kernels' cases (two joints, rigid, on a wall or a
circle) and the general path (compliant contact, three joints); the sensor, the state, the refusals.

The two-joint kernels (two_joint_outputs, advance_two_joint) are the plant's formulas in
floats, in another order: rtol 1e-12 on outputs, 1e-10 on a step (test_contact.py holds the
kernels to the plant at the same tolerances)."""

import json

import numpy as np
import pytest
from fmu_helpers import InProcess, described_with_units
from pythonfmu.enums import Fmi2Status

from fmu_runtime.constrained_arm import ConstrainedArm
from plant_models.accel import jit_enabled
from plant_models.contact import advance_compliant, advance_rigid, advance_two_joint
from plant_models.integrators import rk4
from plant_models.plant import ConstrainedArmPlant, PlantParameters

CASES = {                          # name: (joints, parameters)
    "rigid wall": (2, dict(q1_start=1.0, dq1_start=0.3, lambda_start=2.0, sensor_tau=0.05)),
    "rigid circle": (2, dict(surface="circle", q1_start=0.9, dq1_start=-0.2, lambda_start=1.0)),
    "compliant wall": (2, dict(contact="compliant", q1_start=1.05, dq1_start=0.1, k_env=2e4, d_env=50.0)),
    "three links": (3, {"q1_start[1]": 0.3, "q1_start[2]": 0.6, "dq1_start[1]": 0.1, "wall_x": 1.8}),
}


def plant_of(n, values):
    P = PlantParameters(n)
    for name, value in values.items():
        P.set(name, value)
    return ConstrainedArmPlant(P)


def slave(tmp_path, n):
    (tmp_path / "nnhfc_build.json").write_text(json.dumps({"n_joints": n, "n_hidden": 10, "start": {}}))
    return InProcess(ConstrainedArm, tmp_path)


def expected(plant, x, tau, tau_d):
    t = plant.terms(x, tau_d)
    x_tip, y_tip, phi = t.tip_and_phi()
    return {"q": t.q, "dq": t.dq, "lambda": plant.split(x)[2], "lambda_true": t.lambda_true(tau),
            "phi": phi, "x_tip": x_tip, "y_tip": y_tip}


def outputs(c, n, m):
    return {"q": c.array("q", n), "dq": c.array("dq", n), "lambda": c.array("lambda", m),
            "lambda_true": c.array("lambda_true", m), "phi": c.get("phi")[0],
            "x_tip": c.get("x_tip")[0], "y_tip": c.get("y_tip")[0]}


def assert_outputs(got, want):
    for k in want:
        np.testing.assert_allclose(got[k], want[k], rtol=1e-12, atol=1e-13, err_msg=k)


@pytest.mark.parametrize("case", list(CASES))
def test_outputs_and_a_step_are_the_plants(tmp_path, case):
    """The outputs at t0 = 0.3 with tau and tau_d set; a step of 0.01 s in sub-steps of
    2.5 ms against RK4 of the plant's derivative; the outputs after it; tau_d changed alone
    (the cached terms depend on it) moves lambda_true as the plant says."""
    n, values = CASES[case]
    c = slave(tmp_path, n)
    c.setup(0.3, max_substep=0.0025, **values)
    plant = plant_of(n, values)
    x0 = plant.initial_state()
    np.testing.assert_array_equal(c.slave.x, x0)
    assert c.slave.compiled == jit_enabled()      # every plant steps in compiled kernels only
    assert c.slave._native_cfg[0] == float(values.get("contact", "rigid") == "compliant")
    tau, tau_d = np.linspace(3.0, -2.0, n), np.linspace(0.5, 0.2, n)
    c.set_array("tau", tau)
    c.set_array("tau_d", tau_d)
    assert_outputs(outputs(c, n, plant.m), expected(plant, x0, tau, tau_d))

    def f(t, x):
        return plant.derivative(x, plant.terms(x, tau_d), tau)
    assert c.slave.do_step(0.3, 0.01) is True
    x1 = rk4(f, 0.3, x0, 0.01, 0.0025)
    np.testing.assert_allclose(c.slave.x, x1, rtol=1e-10, atol=1e-13)
    # the kernel's step, to the bit (as the binary's): the closed forms for two joints in rigid
    # contact, the n-joint kernels otherwise
    srf, arm = plant.contact.srf, plant.arm.k
    if not plant.rigid:
        want = advance_compliant(0.3, x0, 0.01, 0.0025, tau, tau_d, arm, srf,
                                 np.array([plant.params.k_env, plant.params.d_env, plant.sensor.T_s]))
    elif n == 2:
        want = advance_two_joint(0.3, x0, 0.01, 0.0025, tau, tau_d, plant.contact.k, plant.sensor.T_s)
    else:
        want = advance_rigid(0.3, x0, 0.01, 0.0025, tau, tau_d, arm, srf, plant.sensor.T_s)
    np.testing.assert_array_equal(c.slave.x, want)
    assert np.max(np.abs(x1 - x0)) > 1e-3 and c.slave.time == 0.31
    assert_outputs(outputs(c, n, plant.m), expected(plant, c.slave.x, tau, tau_d))
    tau_d2 = tau_d + 1.0
    c.set_array("tau_d", tau_d2)
    assert_outputs(outputs(c, n, plant.m), expected(plant, c.slave.x, tau, tau_d2))


def test_the_sensor_is_first_order_with_its_time_constant(tmp_path):
    """lambda_m' = (lambda - lambda_m) / T_s (C2): from lambda_m = 0, one step of h moves
    the sensor to lambda_true (1 - exp(-h / T_s)) for a constant lambda_true. lambda_true
    moves within the step as the arm does (1.4e-4 relative, measured for both T_s): rtol
    5e-4, where the first-order value h lambda / T_s is off by h / (2 T_s) = 2.5e-3 at 20 ms
    and a T_s ten times off by a factor 10."""
    for T_s in (0.02, 0.2):
        c = slave(tmp_path, 2)
        c.setup(0.0, sensor_tau=T_s, lambda_start=0.0)
        c.set_array("tau", [5.0, 2.0])
        lam_true = c.array("lambda_true", 1)[0]
        assert c.slave.do_step(0.0, 1e-4) is True
        moved = c.array("lambda", 1)[0]
        np.testing.assert_allclose(moved, lam_true * -np.expm1(-1e-4 / T_s), rtol=5e-4)


def test_a_sensor_of_zero_time_constant_is_refused_at_initialization():
    c = InProcess(ConstrainedArm)
    c.slave.setup_experiment(0.0)
    c.slave.enter_initialization_mode()
    c.set(sensor_tau=0.0)
    assert c.slave.exit_initialization_mode() == Fmi2Status.error
    assert c.slave.error == ("slave: sensor_tau = 0.0: must be > 0 in the FMU (for ideal sensing "
                             "connect lambda_true)")
    assert c.slave.do_step(0.0, 1e-3) is False


def test_a_saved_state_restores_the_step_to_the_bit(tmp_path):
    for contact in ("rigid", "compliant"):
        c = slave(tmp_path, 2)
        c.setup(0.0, contact=contact)
        c.set_array("tau", [4.0, 1.0])
        assert c.slave.do_step(0.0, 0.01)
        c.restores_to_the_bit(0.01, 0.01, "x", lambda: c.array("lambda_true", 1))


def test_a_state_restored_into_a_fresh_instance_builds_its_plant(tmp_path):
    c = slave(tmp_path, 2)
    c.setup(0.0)
    c.set_array("tau", [4.0, 1.0])
    assert c.slave.do_step(0.0, 0.01)
    state = c.slave._get_fmu_state()
    fresh = slave(tmp_path, 2)
    assert fresh.slave._set_fmu_state(state) is None
    assert fresh.slave.plant is not None
    np.testing.assert_array_equal(fresh.slave.x, c.slave.x)
    assert fresh.slave.do_step(0.01, 0.01) and c.slave.do_step(0.01, 0.01)
    np.testing.assert_array_equal(fresh.slave.x, c.slave.x)


def test_the_builds_start_values_are_the_plants_parameters(tmp_path):
    (tmp_path / "nnhfc_build.json").write_text(json.dumps(
        {"n_joints": 2, "n_hidden": 10, "start": {"plant": {"q1_start": 0.7, "wall_x": 1.5}}}))
    c = InProcess(ConstrainedArm, tmp_path)
    assert c.get("q1_start[1]", "wall_x") == [0.7, 1.5]
    c.setup(0.0)
    np.testing.assert_allclose(c.array("q", 2)[0], 0.7, rtol=0)
    np.testing.assert_allclose(c.get("x_tip")[0], 1.5, rtol=1e-12)       # the tip on the wall x = 1.5


def test_a_state_out_of_reach_is_named_by_the_general_path(tmp_path):
    """Two joints, rigid: the kernels return a status where the wall is out of the last
    link's reach; the outputs and the step then go through the plant's methods, which name
    the reason (the plant's own UnreachableError for that q1), and the state is kept."""
    from plant_models.surfaces import UnreachableError
    c = slave(tmp_path, 2)
    c.setup(0.0)
    state = c.slave._get_fmu_state()
    state["state"]["x"] = [2.6, 0.0, 0.0]              # q1 = 2.6 rad: the tip cannot reach x = 1.2
    assert c.slave._set_fmu_state(state) is None
    with pytest.raises(UnreachableError) as info:
        c.slave.plant.terms(np.array([2.6, 0.0, 0.0]))
    assert np.isnan(c.slave._nnhfc_refresh() and c.slave.output_buffer[0])
    assert c.messages()[-1] == (int(Fmi2Status.error), f"cannot compute the outputs at t = 0.0: {info.value}")
    assert c.slave.do_step(0.0, 1e-3) is False
    assert c.messages()[-1] == (int(Fmi2Status.discard), f"step at t = 0.0 failed: {info.value}")
    np.testing.assert_array_equal(c.slave.x, [2.6, 0.0, 0.0])


def test_a_state_saved_before_initialization_restores_as_uninitialized():
    c = InProcess(ConstrainedArm)
    early = c.slave._get_fmu_state()
    fresh = InProcess(ConstrainedArm)
    assert fresh.slave._set_fmu_state(early) is None
    assert fresh.slave.x is None and not fresh.slave.initialized and fresh.slave.plant is None


def test_every_port_says_what_it_is_in_the_units_of_the_interface():
    c = InProcess(ConstrainedArm)
    for var in c.slave.vars.values():
        if var.causality.name in ("input", "output", "parameter"):
            assert var.description, var.name
    described_with_units(c, {"tau": "N.m", "tau_d": "N.m", "q": "rad", "dq": "rad/s", "lambda": "N",
                             "lambda_true": "N", "phi": "m", "x_tip": "m", "y_tip": "m"})


def test_parameters_set_in_initialization_mode_reach_outputs_read_there():
    """A master may read outputs between fmi2Enter- and fmi2ExitInitializationMode
    (libcosim does): a parameter set after such a read is in the next one."""
    c = InProcess(ConstrainedArm)
    c.slave.setup_experiment(0.0)
    c.slave.enter_initialization_mode()
    assert c.get("q[1]") == [1.1]
    c.set(q1_start=0.7)
    assert c.get("q[1]") == [0.7]
