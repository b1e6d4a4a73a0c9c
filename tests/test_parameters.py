"""plant_models.parameters and experiments.scenarios: names, broadcasting, validation."""

import numpy as np
import pytest

from experiments.scenarios import make_scenario, parse_settings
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


# -- the parameter machinery itself (written against mutmut's survivors, docs/mutation.md) ------
from plant_models.parameters import Param, ParameterSet, branch_check, parse_value, positive_int, sizes_for  # noqa: E402


class _Toy(ParameterSet):
    """Every kind and check the machinery has, with a callable default."""

    component = "toy"
    declarations = (
        Param("x", 1.0),
        Param("v", lambda sizes: [float(i) for i in range(sizes["n"])], "n"),
        Param("k", 3, kind="integer", check="positive"),
        Param("d", 0.0, check="nonnegative"),
        Param("flag", False, kind="boolean"),
        Param("word", "a", kind="string", choices=("a", "b c")),
        Param("tag", "ok", kind="string", check=lambda v: None if v.islower() else "must be lower case"),
        Param("br", -1.0, check=branch_check),
        Param("nh", 2, kind="integer", check=positive_int),
        Param("iv", 1, "n", kind="integer"),
        Param("gain", 1.0, active=("word", ("b c", "a"))),
    )


class _Bare(_Toy):
    component = ""


@pytest.mark.parametrize("text, value", [(w, True) for w in ("1", "true", "yes", "on", "TRUE", " Yes ", "On")]
                         + [(w, False) for w in ("0", "false", "no", "off", "FALSE", " No", "OFF ")])
def test_every_boolean_word(text, value):
    assert parse_value(text, "boolean") is value


def test_parse_value_of_each_kind_and_its_refusals():
    assert parse_value(" 12 ", "integer") == 12 and type(parse_value("12", "integer")) is int
    assert parse_value(" x y ", "string") == "x y"
    assert parse_value(" 2.5 ", "real") == 2.5
    for text, kind, message in [("2", "boolean", "expected a Boolean, got '2'"),
                                ("1.5", "integer", "expected an integer, got '1.5'"),
                                ("abc", "real", "expected a number, got 'abc'")]:
        with pytest.raises(ParameterError) as exc:
            parse_value(text, kind)
        assert str(exc.value) == message


def test_defaults_attributes_and_their_errors():
    t = _Toy({"n": 3})
    assert t.v.tolist() == [0.0, 1.0, 2.0] and t.v.dtype == np.float64      # a callable default, by size
    assert (t.x, t.k, t.flag, t.word) == (1.0, 3, False, "a")
    for name in ("_hidden", "missing"):
        with pytest.raises(AttributeError) as exc:
            getattr(t, name)
        assert exc.value.args == (name,)
    t.set("v", [1, 2, 3])                           # ints become floats
    assert t.v.dtype == np.float64 and t.v.tolist() == [1.0, 2.0, 3.0]
    t.set("v", ["4", "5", "6.5"])                   # texts are parsed
    assert t.v.tolist() == [4.0, 5.0, 6.5]
    t.set("word", "b c")                            # a string is taken as it is, not parsed
    assert t.word == "b c"
    t.set("k", 4.0)                                 # a whole float is an integer
    assert t.k == 4 and type(t.k) is int


@pytest.mark.parametrize("name, value, message", [
    ("nope", 1, "unknown parameter toy.nope"),
    ("x[1]", 1, "x is a scalar; x[1] has an index"),
    ("v[0]", 1, "v[0]: index out of range 1..3"),
    ("v[4]", 1, "v[4]: index out of range 1..3"),
    ("x", "abc", "toy.x = 'abc': expected a number, got 'abc'"),
    ("x", [1], "x = [1] is not a number"),
    ("k", 1.5, "k = 1.5 is not an integer"),
    ("v", [1, 2], "v needs 3 values (n = 3), got 2"),
])
def test_setting_refusals_are_exact(name, value, message):
    with pytest.raises(ParameterError) as exc:
        _Toy({"n": 3}).set(name, value)
    assert str(exc.value) == message


def test_the_last_index_is_settable_and_names_without_a_component():
    t = _Toy({"n": 3})
    t.set("v[1]", 7)
    t.set("v[3]", 9)
    assert t.v.tolist() == [7.0, 1.0, 9.0]
    with pytest.raises(ParameterError) as exc:
        _Bare({"n": 3}).set("nope", 1)
    assert str(exc.value) == "unknown parameter nope"
    with pytest.raises(ParameterError) as exc:
        _Bare({"n": 3}).set("x", "abc")
    assert str(exc.value) == "x = 'abc': expected a number, got 'abc'"


@pytest.mark.parametrize("name, value, message", [
    ("word", "c", "toy.word = 'c': must be one of a, b c"),
    ("tag", "Up", "toy.tag = 'Up': must be lower case"),
    ("k", 0, "toy.k = 0: must be > 0"),
    ("d", -0.5, "toy.d = -0.5: must be >= 0"),
    ("x", float("inf"), "toy.x = inf: must be finite"),
    ("v[2]", float("nan"), "toy.v[2] = nan: must be finite"),
    ("br", 0.5, "toy.br = 0.5: must be +1 or -1"),
    ("br", 2.0, "toy.br = 2.0: must be +1 or -1"),
    ("nh", 0, "toy.nh = 0: must be > 0"),
])
def test_validation_messages_are_exact(name, value, message):
    t = _Toy({"n": 3})
    t.set(name, value)
    with pytest.raises(ParameterError) as exc:
        t.validate()
    assert str(exc.value) == message
    b = _Bare({"n": 3})
    b.set(name, value)
    with pytest.raises(ParameterError) as exc:
        b.validate()
    assert str(exc.value) == message.replace("toy.", "")


def test_the_checks_accept_their_boundaries():
    t = _Toy({"n": 3})
    for name, value in [("d", 0.0), ("k", 1), ("nh", 1), ("br", 1.0), ("br", -1.0), ("word", "b c"), ("tag", "low")]:
        t.set(name, value)
    t.validate()
    assert positive_int(1) is None and positive_int(0) == "must be > 0"
    assert branch_check(1.0) is None and branch_check(-1.0) is None and branch_check(2.0) == "must be +1 or -1"


def test_sizes_for():
    assert sizes_for(3) == {"n": 3, "m": 1, "p": 2}
    with pytest.raises(ParameterError) as exc:
        sizes_for(1)
    assert str(exc.value) == "n = 1: the arm needs at least 2 joints"


def test_copy_is_independent_and_declaration_by_element_name():
    t = _Toy({"n": 3})
    c = t.copy()
    c.set("v[1]", 5.0)
    c.set("x", 9.0)
    assert t.v[0] == 0.0 and t.x == 1.0 and c.v[0] == 5.0 and c.x == 9.0
    assert type(c) is _Toy and c.sizes == {"n": 3}
    assert t.declaration("v[2]").name == "v" and t.declaration("k").kind == "integer"


def test_vectors_are_float_arrays_and_strings_are_kept_as_given():
    t = _Toy({"n": 3})
    assert t.iv.dtype == np.float64 and t.iv.tolist() == [1.0, 1.0, 1.0]    # even of integers
    t.set("tag", " padded ")                      # a string parameter's text is not stripped
    assert t.tag == " padded "


def test_get_update_repr_and_deepcopy():
    import copy
    t = _Toy({"n": 2})
    assert t.update({"x": 2.0, "v[2]": 4.0}) is t
    assert t.get("x") == 2.0 and t.get("v[2]") == 4.0 and type(t.get("v[2]")) is float
    assert t.get("v").tolist() == [0.0, 4.0]
    with pytest.raises(ParameterError, match="^unknown parameter toy.y$"):
        t.get("y")
    assert repr(t).startswith("_Toy(x=2.0, v[1]=0.0, v[2]=4.0, k=3, d=0.0, flag=False, word='a', ")
    back = copy.deepcopy(t)        # made without __init__: its lookups of "_..." must not recurse
    assert back.as_dict() == t.as_dict() and back.sizes == t.sizes


def test_no_effect_names_the_controlling_parameter():
    t = _Toy({"n": 2})
    assert t.no_effect("gain") is None            # word = 'a' is one of its values
    assert t.no_effect("x") is None and t.no_effect("nope") is None
    t.set("word", "b c")
    assert t.no_effect("gain") is None
    t._values["word"] = "zz"                      # past validation: only the rule is tested here
    assert t.no_effect("gain") == ("toy.gain has no effect: it acts only when toy.word = 'b c' or 'a' "
                                   "(it is 'zz')")
    b = _Bare({"n": 2})
    b._values["word"] = "zz"
    assert b.no_effect("gain") == "gain has no effect: it acts only when word = 'b c' or 'a' (it is 'zz')"
