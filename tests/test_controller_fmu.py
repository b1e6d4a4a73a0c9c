"""fmu_runtime.nn_hybrid_controller (the NNHybridController slave) in this process, driven by
name as a master drives it, against the law computed directly (fmu_controller.law): the
outputs (docs/theory.md K1-K4), the step (RK4 of K5-K7 over max_substep), the external
reference, three joints, the weights files, the FMU state and the start configuration.

The kernels the adapter calls for two joints (law_outputs, advance_weights) sum in another
order than the law's methods: rtol 1e-12 on outputs, 1e-10 on a step's weights (test_law.py
holds the kernels to the law at the same tolerances)."""

import json

import numpy as np
import pytest
from fmu_helpers import InProcess, described_with_units
from pythonfmu.enums import Fmi2Status

from fmu_controller.law import ControllerParameters, NNHybridLaw
from fmu_controller.weights import load_weights, save_weights
from fmu_runtime.nn_hybrid_controller import NNHybridController
from plant_models.accel import jit_enabled
from plant_models.integrators import rk4
from plant_models.plant import PlantParameters, make_kinematics

RTOL_OUT, RTOL_STEP = 1e-12, 1e-10


def law_of(n=2, N_h=10, **values):
    P = ControllerParameters(n, N_h=N_h)
    for name, value in values.items():
        P.set(name, value)
    return NNHybridLaw(P)


def on_surface(n, q1, dq1):
    """q, dq on the default surface of n joints (the plant's kinematics, R1)."""
    kin = make_kinematics(PlantParameters(n))
    q1, dq1 = np.atleast_1d(q1).astype(float), np.atleast_1d(dq1).astype(float)
    q = np.concatenate([q1, kin.Omega(q1)])
    dq = kin.terms(q).L @ dq1
    return q, dq


def resources(tmp_path, n, N_h):
    (tmp_path / "nnhfc_build.json").write_text(json.dumps({"n_joints": n, "n_hidden": N_h, "start": {}}))
    return tmp_path


def expected_outputs(law, t, q, dq, lam, xc, ref=None):
    terms = law.terms(law.reference(t) if ref is None else ref, q, dq, xc)
    return {"tau": terms.tau(lam), "e": terms.e, "r": terms.r, "lambda_err": terms.lam_d - lam,
            "W_norm": terms.W_norm, "V_norm": terms.V_norm}


def outputs(c, n, p, m):
    return {"tau": c.array("tau", n), "e": c.array("e", p), "r": c.array("r", p),
            "lambda_err": c.array("lambda_err", m),
            "W_norm": c.get("W_norm")[0], "V_norm": c.get("V_norm")[0]}


def assert_outputs(got, want, rtol=RTOL_OUT):
    for k in want:
        np.testing.assert_allclose(got[k], want[k], rtol=rtol, atol=1e-14, err_msg=k)


def step_expected(law, t, xc, h, max_substep, q, dq, lam, ref=None):
    def f(ti, x):
        return law.derivative(law.terms(law.reference(ti) if ref is None else ref, q, dq, x,
                                        torque=False), lam)
    return rk4(f, t, xc, h, max_substep)


def set_inputs(c, q, dq, lam):
    c.set_array("q", q)
    c.set_array("dq", dq)
    c.set_array("lambda", lam)


@pytest.mark.parametrize("n, N_h", [(2, 10), (3, 4)])
@pytest.mark.parametrize("mode", ["nn", "computed_torque"])
def test_outputs_and_a_step_are_the_laws(tmp_path, n, N_h, mode):
    """From t0 = 0.4 with K_I > 0 (the force integral z in the state) and a seed of its own:
    the outputs at t0, the state after a step of 0.02 s in sub-steps of 5 ms (RK4 of the law's
    derivative with the inputs held), and the outputs after it at new inputs; W and V read
    as locals. Two joints run the kernels, three the law's methods."""
    params = dict(mode=mode, Kf=5.0, KI=3.0, weight_seed=7, Lambda=4.0, Kv=15.0)
    c = InProcess(NNHybridController, resources(tmp_path, n, N_h))
    c.setup(0.4, max_substep=0.005, **params)
    law = law_of(n, N_h, **params)
    p, m = law.p, law.m
    xc = law.initial_state()
    if n == 2:         # the outputs before any input is set: at the start configuration, at rest
        q0 = c.array("q", n)
        assert_outputs(outputs(c, n, p, m), expected_outputs(law, 0.4, q0, np.zeros(n), np.zeros(m), xc))
    q, dq = on_surface(n, [0.8] + [0.3] * (p - 1), [0.2] * p)
    lam = np.array([7.5])
    set_inputs(c, q, dq, lam)
    assert_outputs(outputs(c, n, p, m), expected_outputs(law, 0.4, q, dq, lam, xc))
    assert c.slave.do_step(0.4, 0.02) is True
    xc1 = step_expected(law, 0.4, xc, 0.02, 0.005, q, dq, lam)
    np.testing.assert_allclose(c.slave.xc, xc1, rtol=RTOL_STEP, atol=1e-14)
    W, V, z = law.unpack(xc1)
    np.testing.assert_allclose(z, 0.02 * (law.reference(0.41)[3] - lam), rtol=1e-12)   # z' = lambda_d - lambda
    assert c.slave.compiled == jit_enabled()      # every mode steps in compiled kernels only
    if mode == "nn":
        assert np.max(np.abs(W)) > 1e-4                         # it learned in the step
    else:
        assert np.max(np.abs(W)) == 0.0
    for (i, j) in ((0, 0), (N_h, n - 1), (1, 0)):
        np.testing.assert_allclose(c.get(f"W[{i + 1},{j + 1}]")[0], W[i, j], rtol=RTOL_STEP, atol=1e-15)
    np.testing.assert_allclose(c.get(f"V[{5 * p + 1},{N_h}]")[0], V[-1, -1], rtol=RTOL_STEP)
    q, dq = on_surface(n, [0.85] + [0.25] * (p - 1), [-0.1] * p)
    lam = np.array([9.0])
    set_inputs(c, q, dq, lam)
    assert_outputs(outputs(c, n, p, m), expected_outputs(law, 0.42, q, dq, lam, c.slave.xc))
    # lambda alone: tau = tau0 + K_f J^T lambda (the law's terms kept, lambda applied)
    before = c.array("tau", n)
    c.set_array("lambda", [10.0])
    J = law.kin.terms(q).J
    np.testing.assert_allclose(c.array("tau", n) - before, 5.0 * J.T @ [1.0], rtol=1e-9, atol=1e-12)


def test_the_external_reference_replaces_the_built_in_one():
    """use_external_reference: q1_ref, dq1_ref, ddq1_ref and lambda_ref are the inputs, in
    the outputs and in the step (which holds them over the step)."""
    c = InProcess(NNHybridController)
    c.setup(0.0, use_external_reference=True, KI=2.0)
    law = law_of(use_external_reference=True, KI=2.0)
    ref = (np.array([1.05]), np.array([0.4]), np.array([-0.7]), np.array([12.0]))
    for name, value in zip(("q1_ref", "dq1_ref", "ddq1_ref", "lambda_ref"), ref):
        c.set_array(name, value)
    q, dq = on_surface(2, 0.9, 0.1)
    lam = np.array([11.0])
    set_inputs(c, q, dq, lam)
    xc = law.initial_state()
    assert_outputs(outputs(c, 2, 1, 1), expected_outputs(law, 0.0, q, dq, lam, xc, ref))
    np.testing.assert_allclose(c.array("e", 1), ref[0] - q[:1], rtol=1e-15)
    assert c.slave.do_step(0.0, 0.01) is True
    np.testing.assert_allclose(c.slave.xc, step_expected(law, 0.0, xc, 0.01, 1e-3, q, dq, lam, ref),
                               rtol=RTOL_STEP, atol=1e-14)


def test_start_weights_from_a_file_and_final_weights_to_one(tmp_path):
    """weights_file: W and V start from the file (read at fmi2ExitInitializationMode;
    before it a local reads NaN with a warning); learning off zeroes W and keeps V;
    weights_out: fmi2Terminate saves the weights the state holds."""
    rng = np.random.default_rng(3)
    W0, V0 = rng.normal(size=(11, 2)), rng.normal(size=(6, 10))
    start, out = tmp_path / "start.npz", tmp_path / "out.npz"
    save_weights(start, W0, V0)
    c = InProcess(NNHybridController)
    c.slave.setup_experiment(0.0)
    c.slave.enter_initialization_mode()
    c.set(weights_file=str(start), weights_out=str(out))
    assert np.isnan(c.get("W[1,1]")[0])
    assert c.messages()[-1] == (int(Fmi2Status.warning),
                                f"W[1,1]: the start weights come from weights_file = {str(start)!r}, "
                                "read at fmi2ExitInitializationMode")
    assert c.slave.exit_initialization_mode() == Fmi2Status.ok
    law = c.slave.law
    W, V, z = law.unpack(c.slave.xc)
    np.testing.assert_array_equal(W, W0)
    np.testing.assert_array_equal(V, V0)
    np.testing.assert_array_equal(z, [0.0])
    assert c.get("W[11,2]")[0] == W0[10, 1] and c.get("V[6,10]")[0] == V0[5, 9]
    q, dq = on_surface(2, 1.0, 0.0)
    set_inputs(c, q, dq, [5.0])
    assert c.slave.do_step(0.0, 0.01) is True
    assert c.slave.terminate() is None
    W1, V1 = load_weights(out, (11, 2), (6, 10))
    W, V, _ = law.unpack(c.slave.xc)
    np.testing.assert_array_equal(W1, W)
    np.testing.assert_array_equal(V1, V)
    assert not np.array_equal(W1, W0)                           # it learned in the step
    # learning off: W = 0 (the PD + force baseline), V the file's
    c = InProcess(NNHybridController)
    c.setup(0.0, weights_file=str(start), learning=False)
    W, V, _ = c.slave.law.unpack(c.slave.xc)
    assert np.all(W == 0.0)
    np.testing.assert_array_equal(V, V0)


def test_a_weights_out_that_cannot_be_written_is_an_error_and_loses_no_file(tmp_path):
    c = InProcess(NNHybridController)
    target = tmp_path / "missing-folder" / "w.npz"
    c.setup(0.0, weights_out=str(target))
    assert c.slave.terminate() == Fmi2Status.error
    status, text = c.messages()[-1]
    assert status == int(Fmi2Status.error) and text.startswith("fmi2Terminate: the weights are not saved: ")
    assert not target.exists()


def test_a_saved_state_restores_the_step_to_the_bit():
    c = InProcess(NNHybridController)
    c.setup(0.0, KI=1.0)
    q, dq = on_surface(2, 0.95, 0.05)
    set_inputs(c, q, dq, [8.0])
    assert c.slave.do_step(0.0, 0.01)
    c.restores_to_the_bit(0.01, 0.01, "xc", lambda: c.array("tau", 2))


def test_the_start_configuration_is_on_the_builds_surface(tmp_path):
    """q starts at [q1_start, Omega(q1_start)] of the plant the FMU was built with (so that
    fmpy simulate runs it alone), with the build's start values over the defaults."""
    c = InProcess(NNHybridController, resources(tmp_path, 2, 3))
    P = PlantParameters(2)
    np.testing.assert_allclose(c.array("q", 2), np.concatenate([P.q1_start, make_kinematics(P).Omega(P.q1_start)]),
                               rtol=1e-15)
    # three links with the default start values: out of reach (cos 1.33), so q = 0
    c = InProcess(NNHybridController, resources(tmp_path, 3, 3))
    np.testing.assert_array_equal(c.array("q", 3), np.zeros(3))
    c.set_array("q", [0.3, 0.6, 1.2])
    np.testing.assert_array_equal(c.array("q", 3), [0.3, 0.6, 1.2])
    (tmp_path / "nnhfc_build.json").write_text(json.dumps(
        {"n_joints": 2, "n_hidden": 3, "start": {"plant": {"q1_start": 0.7, "wall_x": 1.5}}}))
    c = InProcess(NNHybridController, tmp_path)
    P = PlantParameters(2)
    P.set("q1_start", 0.7)
    P.set("wall_x", 1.5)
    np.testing.assert_allclose(c.array("q", 2), [0.7, make_kinematics(P).Omega(np.array([0.7]))[0]], rtol=1e-15)
    assert c.slave.shape_W == (4, 2) and c.slave.get_integer([c.vr["N_h"]]) == [3]
    # a build's start values out of reach: q = 0 rather than a failure at instantiation
    (tmp_path / "nnhfc_build.json").write_text(json.dumps(
        {"n_joints": 2, "n_hidden": 3, "start": {"plant": {"wall_x": 5.0}}}))
    np.testing.assert_array_equal(InProcess(NNHybridController, tmp_path).array("q", 2), [0.0, 0.0])


def test_the_controllers_build_start_values_are_its_parameters(tmp_path):
    (tmp_path / "nnhfc_build.json").write_text(json.dumps(
        {"n_joints": 2, "n_hidden": 10, "start": {"ctrl": {"Kf": 10.0, "lambda_d": 20.0}}}))
    c = InProcess(NNHybridController, tmp_path)
    assert c.get("Kf") == [10.0]
    c.setup(0.0)
    np.testing.assert_allclose(c.array("lambda_err", 1), 20.0 - c.array("lambda", 1), rtol=0)


@pytest.mark.parametrize("mode", ["nn", "computed_torque"])
def test_inputs_changed_alone_between_steps_are_seen(mode):
    """Outputs read, then q (and J, L with it), dq or lambda changed without a step: the
    outputs are the law's at the new inputs (the adapter's caches of J, L and of the law's
    terms follow each input family)."""
    c = InProcess(NNHybridController)
    c.setup(0.0, mode=mode, Kf=3.0)
    law = law_of(mode=mode, Kf=3.0)
    xc = law.initial_state()
    q, dq = on_surface(2, 0.9, 0.2)
    lam = np.array([6.0])
    set_inputs(c, q, dq, lam)
    assert c.slave.do_step(0.0, 0.01)
    xc = c.slave.xc.copy()
    outputs(c, 2, 1, 1)
    for change in ("q", "dq", "lambda"):
        if change == "q":
            q, _ = on_surface(2, 1.2, 0.0)
            c.set_array("q", q)
        elif change == "dq":
            dq = dq + [0.3, -0.2]
            c.set_array("dq", dq)
        else:
            lam = lam + 2.5
            c.set_array("lambda", lam)
        assert_outputs(outputs(c, 2, 1, 1), expected_outputs(law, 0.01, q, dq, lam, xc))


def test_a_singular_or_non_finite_measurement_is_named_in_the_outputs_error():
    """q with the last link normal to the wall's normal (J2 = a2 sin(q1 + q2) = 0 on the wall
    x = 1.2): the outputs are refused with the singular-contact message the law's
    kinematics give for that q; a NaN in q is named as the input it is."""
    from plant_models.surfaces import SingularContactError
    c = InProcess(NNHybridController)
    c.setup(0.0)
    law = c.slave.law
    for q, reason in (([0.5, -0.5], None), ([np.nan, 0.3], "input q[1] = nan is not finite")):
        c.set_array("q", q)
        if reason is None:
            with pytest.raises(SingularContactError) as info:
                law.kin.terms(np.array(q))
            reason = str(info.value)
        assert np.isnan(c.slave._nnhfc_refresh() and c.slave.output_buffer[0])
        assert c.messages()[-1] == (int(Fmi2Status.error), f"cannot compute the outputs at t = 0.0: {reason}")
        assert c.slave.error is None                       # recoverable: other inputs may follow


def test_weights_read_before_initialization_with_bad_parameters_fail_recoverably():
    c = InProcess(NNHybridController)
    c.slave.setup_experiment(0.0)
    c.slave.enter_initialization_mode()
    c.set(Kv=-1.0)
    assert np.isnan(c.get("V[2,3]")[0])
    status, text = c.messages()[-1]
    assert status == int(Fmi2Status.error) and text.startswith("cannot read V[2,3]: ") and "Kv" in text
    assert c.slave.error is None
    c.set(Kv=20.0)
    assert c.slave.exit_initialization_mode() == Fmi2Status.ok


def test_terminate_saves_only_what_there_is(tmp_path):
    """No weights_out: nothing written, no message; weights_out before any initialization:
    nothing to save, fmi2OK; the file holds the parameters and the time of the save."""
    c = InProcess(NNHybridController)
    c.setup(0.0)
    assert c.slave.terminate() is None and c.messages() == []
    out = tmp_path / "w.json"
    c = InProcess(NNHybridController)
    c.slave.setup_experiment(0.0)
    c.set(weights_out=str(out))
    assert c.slave.terminate() is None and not out.exists()
    c = InProcess(NNHybridController)
    c.setup(0.5, weights_out=str(out), Kf=4.0)
    set_inputs(c, *on_surface(2, 1.0, 0.0), [3.0])
    assert c.slave.do_step(0.5, 0.25)
    assert c.slave.terminate() is None
    doc = json.loads(out.read_text())
    assert doc["time"] == 0.75 and doc["parameters"]["Kf"] == 4.0 and doc["parameters"]["weights_out"] == str(out)


def test_states_before_initialization_and_into_a_fresh_instance():
    """A state saved before initialization (no weights yet) restores into a fresh instance
    as uninitialized; one saved after a step restores into a fresh instance, which builds
    its law, and steps on as the original does, to the bit."""
    c = InProcess(NNHybridController)
    early = c.slave._get_fmu_state()
    fresh = InProcess(NNHybridController)
    assert fresh.slave._set_fmu_state(early) is None
    assert fresh.slave.xc is None and not fresh.slave.initialized
    c.setup(0.0, KI=2.0)
    set_inputs(c, *on_surface(2, 0.9, 0.1), [4.0])
    assert c.slave.do_step(0.0, 0.01)
    state = c.slave._get_fmu_state()
    fresh = InProcess(NNHybridController)
    assert fresh.slave._set_fmu_state(state) is None and fresh.slave.law is not None
    assert fresh.slave.do_step(0.01, 0.01) and c.slave.do_step(0.01, 0.01)
    np.testing.assert_array_equal(fresh.slave.xc, c.slave.xc)
    np.testing.assert_array_equal(fresh.array("tau", 2), c.array("tau", 2))


def test_every_port_says_what_it_is():
    """Each input, output and local has a description in the modelDescription, with the unit
    interface.md gives; the N_h constant its value."""
    c = InProcess(NNHybridController)
    for var in c.slave.vars.values():
        if var.causality.name in ("input", "output") or var.name[:2] in ("W[", "V["):
            assert var.description, var.name
    described_with_units(c, {"q": "rad", "dq": "rad/s", "lambda": "N", "tau": "N.m", "e": "rad", "r": "rad/s",
                             "lambda_err": "N", "q1_ref": "rad", "dq1_ref": "rad/s", "ddq1_ref": "rad/s2",
                             "lambda_ref": "N"})


def test_parameters_set_in_initialization_mode_reach_outputs_read_there():
    c = InProcess(NNHybridController)
    c.slave.setup_experiment(0.0)
    c.slave.enter_initialization_mode()
    c.set_array("lambda", [4.0])
    assert c.array("lambda_err", 1) == [6.0]                     # lambda_d 10 by default
    c.set(lambda_d=12.5)
    assert c.array("lambda_err", 1) == [8.5]
    n_h = c.slave.vars[c.vr["N_h"]]
    assert (n_h.causality.name, n_h.variability.name, n_h.start) == ("local", "constant", 10)
