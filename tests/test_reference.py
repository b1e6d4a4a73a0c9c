"""experiments.reference: the figures of benchmark.md from the monolithic reference, and the
compiled reference against scipy's.

Tolerances: a figure of benchmark.md is reproduced when the reference is within one
unit of the last digit benchmark.md prints (:func:`reproduces`); the reference's own
error at rtol 1e-9 is far below that. The (I + K_f)^-1 law is held to 1 % (the README's
"within a percent"). The compiled closed loop is the Python one bit for bit (the same
kernels in the same order), and its integrator scipy's DOP853 to round-off; against
scipy's LSODA it agrees within the two integrators' tolerances summed over their steps.
"""

import math
import re

import numpy as np
import pytest
from scipy.integrate import DOP853

from cosim.results import format_summary
from experiments import native_reference
from experiments.reference import COMPILED, COMPILED_SOLVER, MonolithicSystem, simulate_reference, solve_loop
from experiments.scenarios import make_scenario
from experiments.summary import summary
from fmu_controller import closed_loop
from plant_models.accel import jit_enabled
from plant_models.ode import STAGES, SUCCESS
from plant_models.surfaces import ConstraintError

IDEAL = {"plant.sensor_tau": 0}
CASES = {
    "on": ("default", IDEAL, 60.0),
    "off": ("default", {**IDEAL, "ctrl.learning": False}, 20.0),
    "kf0": ("default", {**IDEAL, "ctrl.Kf": 0}, 20.0),
    "kf10": ("default", {**IDEAL, "ctrl.Kf": 10}, 20.0),
    "kf50": ("default", {**IDEAL, "ctrl.Kf": 50}, 20.0),
    "ki20": ("default", {**IDEAL, "ctrl.KI": 20}, 20.0),
    "three_kf10": ("three_link_wall", {**IDEAL, "ctrl.Kf": 10}, 20.0),
    "circle_kf10": ("two_link_circle", {**IDEAL, "ctrl.Kf": 10}, 20.0),
    "kv50": ("default", {**IDEAL, "ctrl.Kv": 50}, 20.0),
    "sensor": ("default", {}, 20.0),
    "compliant": ("default", {**IDEAL, "plant.contact": "compliant"}, 20.0),
    "three_on": ("three_link_wall", IDEAL, 20.0),
    "three_off": ("three_link_wall", {**IDEAL, "ctrl.learning": False}, 20.0),
    "circle_on": ("two_link_circle", IDEAL, 20.0),
    "circle_off": ("two_link_circle", {**IDEAL, "ctrl.learning": False}, 20.0),
}


@pytest.fixture(scope="module")
def runs():
    cache = {}

    def get(key):
        if key not in cache:
            name, settings, T = CASES[key]
            sc = make_scenario(name, settings)
            sc.stop_time = T
            res = simulate_reference(sc, output_interval=0.01)
            cache[key] = (res, summary(res, 10.0, 20.0))
        return cache[key]
    return get


def test_loop_solution_is_exact():
    rng = np.random.default_rng(0)
    lam0, B, tau0 = rng.standard_normal(1), rng.standard_normal((1, 2)), rng.standard_normal(2)
    T = rng.standard_normal((2, 1))
    lam = solve_loop(lam0, B, tau0, T)
    np.testing.assert_allclose(lam, lam0 + B @ (tau0 + T @ lam), atol=1e-14)


def test_loop_gain_is_minus_Kf():
    """d lambda / d lambda_measured = B K_f J^T = -K_f (equations.md)."""
    sys_ = MonolithicSystem(make_scenario("default", {"ctrl.Kf": 7}))
    x = sys_.initial_state()
    pt = sys_.plant.terms(x[:sys_.np])
    lt = sys_.law.terms(sys_.law.reference(0.0), pt.q, pt.dq, x[sys_.np:])
    assert (pt.B @ lt.T)[0, 0] == pytest.approx(-7.0, rel=1e-12)


def last_digit(printed: str) -> float:
    """One unit of the last digit of a figure as benchmark.md prints it ("3.4e-3" -> 1e-4,
    "0.178" -> 1e-3, "4.30e-3" -> 1e-5): the figure is reproduced when the reference,
    whose own error at rtol 1e-9 is below 1e-8 of these values, is within that unit (the
    benchmark's rounding and its time grid). The old tolerances were 3-15 %."""
    mantissa, _, exponent = printed.lower().partition("e")
    decimals = len(mantissa.split(".")[1]) if "." in mantissa else 0
    return 10.0 ** (-decimals + (int(exponent) if exponent else 0))


def reproduces(value, printed, units=1):
    return abs(value - float(printed)) <= units * last_digit(printed)


@pytest.mark.slow
def test_nn_tracking_matches_benchmark(runs):
    _, f = runs("on")
    assert reproduces(f["max_abs_e"], "3.4e-3"), f["max_abs_e"]
    assert reproduces(f["rms_lambda_err"], "3.39"), f["rms_lambda_err"]


@pytest.mark.slow
def test_learning_off_matches_benchmark_and_is_50x_worse(runs):
    _, on = runs("on")
    _, off = runs("off")
    assert reproduces(off["max_abs_e"], "0.178"), off["max_abs_e"]
    assert off["max_abs_e"] / on["max_abs_e"] > 40


@pytest.mark.slow
@pytest.mark.parametrize("key, Kf", [("kf0", 0.0), ("on", 2.0), ("kf10", 10.0), ("kf50", 50.0)])
def test_force_error_follows_one_over_one_plus_Kf(runs, key, Kf):
    """rms lambda_err (1 + K_f) is the same for every K_f within a percent (the README's
    claim: the force loop is (I + K_f)^-1 of the same disturbance), and each figure is
    benchmark.md's (10.2 / 0.92 / 0.20 for K_f = 0 / 10 / 50)."""
    _, f = runs(key)
    _, f0 = runs("kf0")
    assert reproduces(f["rms_lambda_err"] * (1 + Kf), "10.2"), f["rms_lambda_err"] * (1 + Kf)
    assert f["rms_lambda_err"] * (1 + Kf) == pytest.approx(f0["rms_lambda_err"], rel=0.01)
    printed = {0.0: "10.2", 2.0: "3.39", 10.0: "0.92", 50.0: "0.20"}[Kf]
    assert reproduces(f["rms_lambda_err"], printed), f["rms_lambda_err"]


@pytest.mark.slow
def test_the_force_integral_brings_the_force_error_down_to_the_benchmarks(runs):
    """K_f = 2 with K_I = 20: rms lambda_err 0.19 N in benchmark.md (0.190 here)."""
    _, f = runs("ki20")
    assert reproduces(f["rms_lambda_err"], "0.19"), f["rms_lambda_err"]


@pytest.mark.slow
@pytest.mark.parametrize("key, base, printed", [("three_kf10", "three_on", "6.62"),
                                                 ("circle_kf10", "circle_on", "2.50")])
def test_the_second_scenarios_force_error_follows_the_same_law(runs, key, base, printed):
    """The README's K_f = 10 figures of the three-link and circle scenarios: rms
    lambda_err (1 + K_f) as at K_f = 2, within a percent."""
    _, f = runs(key)
    _, f2 = runs(base)
    assert reproduces(f2["rms_lambda_err"], printed)
    assert f["rms_lambda_err"] * 11 == pytest.approx(f2["rms_lambda_err"] * 3, rel=0.01)


@pytest.mark.slow
def test_position_error_does_not_depend_on_Kf():
    """L^T J^T = 0: K_f drops out of the tangential dynamics.

    At rtol 1e-9 the integrator's own error in e is about 1e-9 (two runs of
    the same case differ by 1.1e-9), so these runs use rtol 1e-11, where the
    runs for K_f = 0, 2, 10 agree to 3e-11.
    """
    e = {}
    for Kf in (0, 2, 10):
        sc = make_scenario("default", {**IDEAL, "ctrl.Kf": Kf})
        e[Kf] = simulate_reference(sc, output_interval=0.01, rtol=1e-11, atol=1e-11)["e[1]"]
    for Kf in (0, 10):
        np.testing.assert_allclose(e[Kf], e[2], rtol=0, atol=1e-9)


@pytest.mark.slow
def test_larger_Kv_tracks_better(runs):
    assert runs("kv50")[1]["max_abs_e"] < runs("on")[1]["max_abs_e"]
    assert reproduces(runs("kv50")[1]["max_abs_e"], "2.9e-3"), runs("kv50")[1]["max_abs_e"]


@pytest.mark.slow
def test_weights_stay_bounded_over_60_s(runs):
    res, _ = runs("on")
    Z = np.hypot(res["W_norm"], res["V_norm"])
    t = res.time
    assert np.all(np.isfinite(Z))
    late, early = Z[t >= 40].max(), Z[t <= 20].max()
    # UUB: no growth in the last 20 s beyond what the first 20 s reached
    assert late <= 1.05 * early
    assert np.ptp(Z[t >= 40]) < 0.2 * early


@pytest.mark.slow
def test_rigid_constraint_holds_to_round_off(runs):
    res, _ = runs("on")
    assert np.max(np.abs(res["phi"])) < 1e-10


@pytest.mark.slow
def test_sensor_variant_matches_ideal_sensing(runs):
    _, ideal = runs("on")
    _, sensor = runs("sensor")
    assert sensor["rms_lambda_err"] == pytest.approx(ideal["rms_lambda_err"], abs=0.02)
    assert sensor["max_abs_e"] == pytest.approx(ideal["max_abs_e"], rel=1e-3)


@pytest.mark.slow
def test_compliant_wall_matches_rigid_force_after_1_s(runs):
    rigid, _ = runs("on")
    comp, _ = runs("compliant")
    w = (comp.time >= 1.0) & (comp.time <= 20.0)
    k = len(comp.time)
    diff = np.abs(comp["lambda_true[1]"][w] - rigid["lambda_true[1]"][:k][w])
    assert diff.max() < 0.1
    # penetration about lambda / k_e = 1 mm
    assert -comp["phi"][w].min() == pytest.approx(10.0 / 1e4, rel=0.5)


@pytest.mark.slow
@pytest.mark.parametrize("name, e_on, e_off, lam_rms, units_on", [
    # benchmark.md's 4.30e-3 is 1.7 units of its last digit from the reference's 4.317e-3
    # (its own rounding or grid; the reference's error is below 1e-11 rad): two units here
    ("three", "4.30e-3", "0.287", "6.62", 2),
    ("circle", "2.98e-3", "0.0822", "2.50", 1),
])
def test_second_scenarios(runs, name, e_on, e_off, lam_rms, units_on):
    _, on = runs(f"{name}_on")
    _, off = runs(f"{name}_off")
    assert off["max_abs_e"] / on["max_abs_e"] >= 10
    assert reproduces(on["max_abs_e"], e_on, units_on), on["max_abs_e"]
    assert reproduces(off["max_abs_e"], e_off), off["max_abs_e"]
    assert reproduces(on["rms_lambda_err"], lam_rms), on["rms_lambda_err"]


@pytest.mark.parametrize("options, message", [
    ({"rtol": 0.0}, "rtol = 0.0: must be > 0"),
    ({"atol": float("nan")}, "atol = nan: must be > 0"),
    ({"method": "Euler"}, "method = 'Euler': must be one of auto, LSODA, DOP853, RK45, RK23, Radau, BDF, compiled"),
])
def test_bad_solver_options_are_refused_before_integrating(options, message):
    """scipy accepted rtol = -1 (it clamps to 100 eps with a warning) and dumped its
    method dictionary for an unknown method."""
    with pytest.raises(ValueError, match=re.escape(message)):
        simulate_reference(make_scenario(), **options)


# -- the compiled reference ------------------------------------------------------------

#: the configurations with a closed-loop kernel: sensor, ideal sensing, the circle, no learning, K_I
KERNEL_CASES = [("default", {}), ("default", IDEAL), ("two_link_circle", {}), ("two_link_circle", IDEAL),
                ("default", {"ctrl.learning": False}), ("default", {**IDEAL, "ctrl.KI": 20})]


def _random_states(sys_, count=12, seed=0):
    """``(t, x)`` around the start: the plant's angle and rates, the sensor state and the weights moved."""
    rng = np.random.default_rng(seed)
    x0 = sys_.initial_state()
    for _ in range(count):
        x = x0.copy()
        x[0] += rng.uniform(-0.1, 0.1)
        x[1], x[2] = rng.uniform(-1.0, 1.0), rng.uniform(0.0, 20.0)
        x[3:] += rng.uniform(-0.5, 0.5, x.size - 3)
        yield rng.uniform(0.0, 20.0), x


@pytest.mark.parametrize("name, settings", KERNEL_CASES)
def test_the_compiled_closed_loop_is_the_python_one_bit_for_bit(name, settings):
    """closed_loop_rates and closed_loop_samples call the kernels MonolithicSystem.evaluate
    calls, in the same order: the same doubles, so the compiled and the scipy references
    integrate one right-hand side."""
    sys_ = MonolithicSystem(make_scenario(name, settings))
    args = sys_.kernel_args()
    assert args is not None
    for t, x in _random_states(sys_):
        assert np.array_equal(closed_loop.closed_loop_rates(t, x, *args), sys_.rhs(t, x))
        rows, bad = closed_loop.closed_loop_samples(np.array([t]), x[None, :], *args)
        assert bad == -1
        assert np.array_equal(rows[0], sys_.signals(t, x))
    assert len(sys_.signal_names()) == closed_loop.SIGNALS


def test_the_loop_kernel_solves_two_constraints():
    """L1 for m = 2 (the LU branch of loop_force, which no scenario reaches yet)."""
    rng = np.random.default_rng(1)
    lam0, B, tau0, T = (rng.standard_normal(2), rng.standard_normal((2, 3)), rng.standard_normal(3),
                        rng.standard_normal((3, 2)))
    lam = solve_loop(lam0, B, tau0, T)
    np.testing.assert_allclose(lam, lam0 + B @ (tau0 + T @ lam), atol=1e-13)


@pytest.mark.parametrize("name, settings, compiled", [
    ("default", {}, True), ("two_link_circle", IDEAL, True), ("three_link_wall", IDEAL, False),
    ("default", {**IDEAL, "plant.contact": "compliant"}, False),
    ("default", {**IDEAL, "ctrl.mode": "computed_torque"}, False)])
def test_auto_takes_the_compiled_integrator_where_the_closed_loop_has_a_kernel(name, settings, compiled):
    """Three joints, a compliant wall and computed torque have no closed-loop kernel: auto
    keeps scipy there (LSODA rigid, DOP853 compliant), asking for ``compiled`` is refused,
    and meta names the integrator that ran."""
    sc = make_scenario(name, settings)
    sc.stop_time = 0.01
    res = simulate_reference(sc, output_interval=0.005)
    rigid = sc.plant.contact == "rigid"
    want = COMPILED_SOLVER if compiled and (jit_enabled() or native_reference.available()) else \
        "LSODA" if rigid else "DOP853"
    assert res.meta["solver"] == want
    if compiled:
        assert simulate_reference(sc, output_interval=0.005, method=COMPILED).meta["solver"] == COMPILED_SOLVER
        assert simulate_reference(sc, output_interval=0.005, method="LSODA").meta["solver"] == "LSODA"
    else:
        with pytest.raises(ValueError, match="only two joints on one rigid surface"):
            simulate_reference(sc, output_interval=0.005, method=COMPILED)


@pytest.mark.parametrize("name, settings", [("default", {}), ("two_link_circle", IDEAL)])
def test_the_compiled_integrator_is_scipys_dop853_step_for_step(name, settings):
    """Over the first 2 s, scipy's DOP853 on MonolithicSystem.rhs and the compiled one take
    the same steps (the same evaluations: scipy's, plus three for the dense output of the
    first and the last step, which hold the two samples) and end at the same state to a
    tenth of the error weights atol + rtol |x|: round-off (the same right-hand side bit
    for bit, the same arithmetic but for the summation order of scipy's dot products),
    where a different method or step control would differ by about one weight
    (measured: 5e-4 of them for the default, 1.1e-2 for the circle, whose loop solve
    divides by 1 + K_f at every evaluation)."""
    sys_ = MonolithicSystem(make_scenario(name, settings))
    x0, tol = sys_.initial_state(), sys_.error_weights(1e-9)
    solver = DOP853(sys_.rhs, 0.0, x0, 2.0, rtol=1e-9, atol=tol)
    while solver.status == "running":
        solver.step()
    assert solver.status == "finished"
    Y, nfev, status, t, y = closed_loop.integrate(0.0, 2.0, x0, np.array([0.0, 2.0]), 1e-9, tol, math.inf,
                                                  sys_.kernel_args())
    assert status == SUCCESS and t == 2.0
    assert nfev == solver.nfev + 2 * 3
    assert np.max(np.abs(y - solver.y) / (tol + 1e-9 * np.abs(solver.y))) < 0.1
    assert np.array_equal(Y[-1], y) and np.array_equal(Y[0], x0)


@pytest.mark.slow
def test_the_compiled_reference_prints_scipys_figures():
    """``nnhfc reference --stop 20``'s figures (the default scenario sampled every 1 ms) by
    the compiled DOP853 and by scipy's LSODA, the integrator it replaced, both at rtol 1e-9:

    * every printed digit the same (format_summary, as the command prints it), among
      them benchmark.md's max|e| 3.417e-3 rad and rms lambda~ 3.393 N;
    * the states apart by at most the two integrators' tolerances summed over their
      steps, (N_compiled + N_LSODA) (rtol |x|_max + atol): the global error of a method
      that holds each step's local error to its tolerance, on a closed loop that does
      not amplify it (measured: 1/400 of that bound for q1). The compiled run's steps
      are at most its evaluations / 12, LSODA's at most its evaluations.
    """
    sc = make_scenario("default")
    sc.stop_time = 20.0
    runs = {m: simulate_reference(sc, output_interval=1e-3, method=m) for m in (COMPILED, "LSODA")}
    printed = {m: format_summary(summary(r)) for m, r in runs.items()}
    assert printed[COMPILED] == printed["LSODA"]
    figures = summary(runs[COMPILED])
    assert reproduces(figures["max_abs_e"], "3.417e-3") and reproduces(figures["rms_lambda_err"], "3.393")
    steps = runs[COMPILED].meta["nfev"] / STAGES + runs["LSODA"].meta["nfev"]
    for column in ("q[1]", "dq[1]", "lambda[1]"):
        a, b = runs[COMPILED][column], runs["LSODA"][column]
        bound = steps * (1e-9 * np.max(np.abs(b)) + 1e-9)
        assert np.max(np.abs(a - b)) <= bound, column


def test_a_closed_loop_that_leaves_the_model_raises_what_scipys_path_raises():
    """q1d swinging by 3 rad drives the arm to the tangent configuration q1 = 1.369438 at
    t = 0.22 s: the compiled kernels return NaN there, the integration ends at that
    evaluation, and the Python path names it (singular contact, or out of reach just
    past it: which one depends on the integrator's trial point), as under LSODA - instead
    of DOP853 creeping towards it in steps of 1e-11 s for ever. (LSODA at rtol = atol =
    1e-6 meets the same point in 0.9 s; at 1e-9 it crept for 30 s first.)"""
    for method, tol in ((COMPILED, 1e-9), ("LSODA", 1e-6)):
        sc = make_scenario("default", {**IDEAL, "ctrl.q1_amplitude": 3.0})
        sc.stop_time = 1.0
        with pytest.raises(ConstraintError, match=r"1\.369438"):
            simulate_reference(sc, output_interval=0.01, method=method, rtol=tol, atol=tol)


@pytest.mark.skipif(not jit_enabled(), reason="auto takes the compiled integrator only where numba is installed")
def test_auto_hands_a_stiff_closed_loop_to_lsoda():
    """A sensor of T_s = 10 us puts an eigenvalue at -1e5: the compiled DOP853 finds the
    problem stiff (Hairer's test) and auto runs LSODA, saying why in meta; asked for by
    name, the compiled integrator refuses instead."""
    sc = make_scenario("default", {"plant.sensor_tau": 1e-5})
    sc.stop_time = 0.05
    res = simulate_reference(sc, output_interval=0.01)
    assert res.meta["solver"] == "LSODA"
    assert res.meta["fallback"].startswith("the compiled DOP853 found the problem stiff at t = ")
    with pytest.raises(RuntimeError, match="found the problem stiff"):
        simulate_reference(sc, output_interval=0.01, method=COMPILED)


@pytest.mark.skipif(not jit_enabled(), reason="numba (or scipy) is not installed, or NNHFC_JIT=0")
def test_an_evaluation_of_the_compiled_closed_loop_allocates_nothing():
    """Issue 28: the reference's right-hand side (``rates_in_work``, what the compiled DOP853
    evaluates 25,655 times for ``nnhfc reference --stop 20``) calls none of numba's
    allocating runtime functions, the kernels it calls included; the same check sees the
    allocations of ``closed_loop_rates``, the wrapper that makes its work array. Its rates
    are the wrapper's, bit for bit."""
    from numba import njit

    from nnhfc.kernels_aot import allocation_calls
    sys_ = MonolithicSystem(make_scenario("default", {}))
    args = sys_.kernel_args()
    x = sys_.initial_state()
    work = np.empty(x.size + closed_loop.rates_work(int(args[-1][9])))
    found = {}
    for name, call_args in (("rates_in_work", args + (work,)), ("closed_loop_rates", args)):
        fn = njit(error_model="numpy")(getattr(closed_loop, name).py_func)
        got = fn(0.3, x, *call_args)
        found[name] = (got.copy(), allocation_calls(fn.overloads[fn.signatures[0]].library._final_module))
    assert found["rates_in_work"][1] == []
    assert found["closed_loop_rates"][1]
    assert np.array_equal(found["rates_in_work"][0], found["closed_loop_rates"][0])
