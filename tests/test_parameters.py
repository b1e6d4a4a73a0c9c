"""plant_models.parameters and cosim.scenarios: names, broadcasting, validation."""

import numpy as np
import pytest

from cosim.scenarios import make_scenario, parse_settings
from fmu_controller.law import ControllerParameters
from plant_models.parameters import ParameterError
from plant_models.plant import PlantParameters


def test_defaults_are_the_benchmark_scenario():
    P = PlantParameters(2)
    np.testing.assert_array_equal(P.m, [1.0, 1.0])
    np.testing.assert_array_equal(P.a, [1.0, 1.0])
    assert (P.g, P.Fv, P.Fc, P.Fc_eps, P.wall_x, P.sensor_tau) == (9.8, 0.5, 0.5, 0.05, 1.2, 0.02)
    np.testing.assert_array_equal(P.q1_start, [1.1])
    C = ControllerParameters(2)
    assert (C.Lambda, C.Kv, C.Kf, C.KI, C.F_gain, C.G_gain, C.kappa, C.Kz, C.ZB, C.N_h) == \
        (5.0, 20.0, 2.0, 0.0, 20.0, 20.0, 0.01, 0.01, 10.0, 10)
    assert C.learning is True and C.weight_seed == 0


def test_indexed_and_broadcast_setting():
    P = PlantParameters(3)
    P.set("a", 0.8)
    P.set("m[2]", 2.5)
    np.testing.assert_array_equal(P.a, [0.8, 0.8, 0.8])
    np.testing.assert_array_equal(P.m, [1.0, 2.5, 1.0])
    assert P.as_dict()["m[2]"] == 2.5
    assert "q1_start[2]" in P.as_dict()
    with pytest.raises(ParameterError, match=r"m\[4\]: index out of range 1..3"):
        P.set("m[4]", 1.0)
    with pytest.raises(ParameterError, match="needs 3 values"):
        P.set("a", [1.0, 2.0])


def test_bad_values_name_the_variable():
    with pytest.raises(ParameterError, match=r"ctrl\.Kv = 0\.0: must be > 0"):
        ControllerParameters(2, Kv=0.0).validate()
    with pytest.raises(ParameterError, match=r"ctrl\.Lambda = nan: must be finite"):
        ControllerParameters(2, Lambda=float("nan")).validate()
    with pytest.raises(ParameterError, match=r"Kf = 'abc' is not a number|expected a number, got 'abc'"):
        ControllerParameters(2).set("Kf", "abc")
    with pytest.raises(ParameterError, match=r"unknown parameter ctrl\.Kq"):
        ControllerParameters(2).set("Kq", 1)
    with pytest.raises(ParameterError, match="expected a Boolean"):
        ControllerParameters(2).set("learning", "maybe")


def test_scenarios_and_settings():
    sc = make_scenario("default", parse_settings(["ctrl.Kf=10", "plant.sensor_tau=0", "ctrl.learning=false"]))
    assert sc.ctrl.Kf == 10.0 and sc.plant.sensor_tau == 0.0 and sc.ctrl.learning is False
    three = make_scenario("three_link_wall")
    assert three.n == 3
    np.testing.assert_array_equal(three.ctrl.q1_omega, [1.0, 0.7])
    with pytest.raises(ParameterError, match="scenario 'nope' is unknown"):
        make_scenario("nope")
    with pytest.raises(ParameterError, match="expected comp.name=value"):
        parse_settings(["Kf"])
    with pytest.raises(ParameterError, match="names are plant.NAME or ctrl.NAME"):
        make_scenario("default", {"Kf": "1"})
