"""cosim.reference: the figures of benchmark.md from the monolithic reference.

Tolerances: a figure of benchmark.md is reproduced when the reference is within one
unit of the last digit benchmark.md prints (:func:`reproduces`); the reference's own
error at rtol 1e-9 is far below that. The (I + K_f)^-1 law is held to 1 % (the README's
"within a percent").
"""

import re

import numpy as np
import pytest

from cosim.reference import MonolithicSystem, simulate_reference, solve_loop
from cosim.results import summary
from cosim.scenarios import make_scenario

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
    ({"method": "Euler"}, "method = 'Euler': must be one of auto, LSODA"),
])
def test_bad_solver_options_are_refused_before_integrating(options, message):
    """scipy accepted rtol = -1 (it clamps to 100 eps with a warning) and dumped its
    method dictionary for an unknown method."""
    with pytest.raises(ValueError, match=re.escape(message)):
        simulate_reference(make_scenario(), **options)
