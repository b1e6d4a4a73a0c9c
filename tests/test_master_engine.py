"""cosim.master's engine on the Probe FMU (tests/probe_fmu.py): algebraic loops solved,
delayed and refused, the Gauss-Seidel and Jacobi orders, linear extrapolation, the version
rule of copies, the instance pool and every failure's message, each against the Probe's
closed form (x' = u2 by forward Euler, y1 = a u1 + p u1^3 + u3 + x + c, y2 = x), in both the
C and the Python step loop, as FMI 2.0 and as FMI 3.0 (scalars and array elements). The Probe
is C and loads in milliseconds: these tests run the engine's every path at the speed mutation
testing needs (docs/mutation.md)."""

import re
from pathlib import Path

import numpy as np
import probe_fmu
import pytest

from cosim.ccompiler import NativeBuildError
from cosim.master import EXTRACTIONS, ComponentSpec, DivergenceError, InstancePool, Master, MasterError, SetupError
from cosim.observers import Recorder

LOOPS = [None, False]          # the C loop (where it builds) and the Python loop


@pytest.fixture(scope="module")
def probe(tmp_path_factory):
    try:
        return str(probe_fmu.build(tmp_path_factory.mktemp("probe")))
    except NativeBuildError as exc:
        pytest.skip(f"no C compiler for the Probe FMU: {exc}")


def specs(probe, *names):
    return [ComponentSpec(n, probe) for n in names]


def run(components, connections, h, T, parameters=(), extra=None, **kw):
    rec = Recorder(extra=extra)
    start = kw.pop("start", 0.0)
    m = Master(components, connections, h, start, start + T, parameters, observers=[rec], **kw).run()
    return rec.result(), m


def both(components, connections, h, T, parameters=(), extra=None, **kw):
    """The run in the C loop and in the Python loop, which must agree to the bit."""
    res, m = run(components, connections, h, T, parameters, extra, **kw)
    assert m.native_reason is None, m.native_reason
    res_py, m_py = run(components, connections, h, T, parameters, extra, native=False, **kw)
    np.testing.assert_array_equal(res_py.data, res.data)
    assert m_py.newton_iterations == m.newton_iterations
    return res, m


def run_quietly(components, connections, h, T, parameters=(), **kw):
    """A run with no observer: the only fmi2GetReal calls are the master's own."""
    return Master(components, connections, h, 0.0, T, parameters, **kw).run()


def fails(components, connections, h, T, parameters=(), error=MasterError, quiet=False, **kw):
    """The one-line message of a failing run, the same from both loops (``quiet``: with no
    observer, so that the only fmi2GetReal calls are the master's own)."""
    messages = []
    for native in LOOPS:
        with pytest.raises(error) as info:
            (run_quietly if quiet else run)(components, connections, h, T, parameters, native=native, **kw)
        messages.append(str(info.value))
    assert messages[0] == messages[1]
    assert EXTRACTIONS.folders() == []            # nothing left behind
    return messages[0]


def test_the_probe_is_a_valid_fmu_with_its_documented_structure(probe):
    from fmpy.validation import validate_fmu
    assert validate_fmu(probe) == []
    from cosim.master import FMUComponent
    c = FMUComponent("p", probe)
    try:
        assert c.inputs == ["u1", "u2", "u3"]
        assert c.outputs == ["y1", "y2", "steps", "sets", "time", "stop", "no_set_prior"]
        assert c.depends["y1"] == {"u1", "u3"} and c.depends["y2"] == set()
    finally:
        c.free()


def test_the_grid_is_exact_and_x_is_forward_euler(probe):
    """x' = u2 = 3 from x0 = 1: x_k = x_{k-1} + h 3, the same doubles; the Probe refuses a
    doStep from any other time than its own t_k (to 1e-12), so 1000 steps of h = 0.1 show
    the master's t_k = t0 + k h (never accumulated: the Probe's own time is)."""
    res, m = both(specs(probe, "p"), [], 0.1, 100.0, [("p", "x0", 1.0), ("p", "u2", 3.0)])
    x = [1.0]
    for _ in range(1000):
        x.append(x[-1] + 0.1 * 3.0)
    np.testing.assert_array_equal(res["p.y2"], x)
    np.testing.assert_array_equal(res.time, 0.1 * np.arange(1001))
    np.testing.assert_array_equal(res["p.steps"], np.arange(1001))
    assert m.k == m.n_steps == 1000 and m.time == 100.0


def _cubic_root(x, a, p):
    """u = a u + p u^3 + x: the real root of p u^3 + (a - 1) u + x = 0 (one for p <= 0, a < 1)."""
    roots = np.roots([p, 0.0, a - 1.0, x])
    real = roots[np.abs(roots.imag) < 1e-9].real
    assert len(real) == 1
    return real[0]


def test_a_nonlinear_self_loop_is_solved_at_every_point_to_newtons_tolerance(probe):
    """y1 -> u1 with a = 1/2, p = -1/10: at each point u = g(u) = u/2 - u^3/10 + x_k. The
    residual |g(u) - u| is below Newton's bound tol (1 + |u|) (the FMU holds the last map's
    u, so the recorded y1 - u1 is that residual), and the root is within that bound over
    min|1 - g'| = 1/2 of numpy's (1 - g'(u) = 1/2 + 3 u^2 / 10)."""
    params = [("p", "a", 0.5), ("p", "p", -0.1), ("p", "x0", 1.0), ("p", "u2", 2.0)]
    conns = [("p", "y1", "p", "u1")]
    for tol in (1e-10, 1e-3):
        res, m = both(specs(probe, "p"), conns, 0.1, 2.0, params, extra={"p": ["u1"]}, tol=tol)
        assert [lp.name for lp in m.loops] == ["p.u1"] and m.loops[0].tear == [("p", "u1")]
        y1, u1, x = res["p.y1"], res["p.u1"], res["p.y2"]
        bound = tol * (1 + np.abs(u1))
        assert np.all(np.abs(y1 - u1) <= bound)
        exact = np.array([_cubic_root(xk, 0.5, -0.1) for xk in x])
        assert np.all(np.abs(u1 - exact) <= 2 * bound)
        if tol == 1e-10:
            tight = m.newton_iterations
    # nonlinear: more than one iteration a point at 1e-10, and fewer at 1e-3
    assert tight > 21 and m.newton_iterations < tight


def test_an_affine_loop_through_two_components_is_solved_in_one_iteration_a_point(probe):
    """a.y1 -> b.u1, b.y1 -> a.u1: u_a = a_b u_b + x_b + c_b, u_b = a_a u_a + x_a + c_a,
    a 2x2 linear system at each point; one tear (a.u1: both components have one loop input,
    the first name wins). Affine, so each point takes one Newton step (two where round-off
    leaves the residual above tol)."""
    params = [("a", "a", 0.5), ("a", "c", 1.0), ("a", "u2", 1.0), ("b", "a", -0.25), ("b", "x0", 2.0),
              ("b", "u2", -1.0)]
    conns = [("a", "y1", "b", "u1"), ("b", "y1", "a", "u1")]
    res, m = both(specs(probe, "a", "b"), conns, 0.05, 1.0, params, extra={"a": ["u1"], "b": ["u1"]})
    assert [lp.name for lp in m.loops] == ["a.u1, b.u1"] and m.loops[0].tear == [("a", "u1")]
    xa, xb = res["a.y2"], res["b.y2"]
    np.testing.assert_allclose(xa, res.time, rtol=1e-12)             # x' = 1 from 0
    np.testing.assert_allclose(xb, 2.0 - res.time, rtol=1e-12)
    for k in range(len(res.time)):
        M = np.array([[1.0, 0.25], [-0.5, 1.0]])                     # [u_a, u_b]
        u = np.linalg.solve(M, [xb[k], xa[k] + 1.0])
        np.testing.assert_allclose([res["a.u1"][k], res["b.u1"][k]], u, rtol=1e-9, atol=1e-10)
    assert 21 <= m.newton_iterations <= 2 * 21


def test_a_delayed_loop_feeds_the_previous_points_map(probe):
    """loops="delay": the tear input at point k is g at point k-1 (the first point: its own
    value, here u1's start 0), as a naive master breaks the loop; no Newton iteration."""
    params = [("p", "a", 0.5), ("p", "x0", 1.0), ("p", "u2", 2.0)]
    res, m = both(specs(probe, "p"), [("p", "y1", "p", "u1")], 0.1, 1.0, params, extra={"p": ["u1"]},
                  loops="delay")
    u1, y1, x = res["p.u1"], res["p.y1"], res["p.y2"]
    assert u1[0] == 0.0
    np.testing.assert_array_equal(u1[1:], y1[:-1])
    np.testing.assert_array_equal(y1, 0.5 * u1 + x)
    assert m.newton_iterations == 0


def test_loop_failures_name_the_loop_the_time_and_the_reason(probe):
    conns = [("p", "y1", "p", "u1")]
    # g(u) = u + x: the residual does not depend on u
    msg = fails(specs(probe, "p"), conns, 0.1, 1.0, [("p", "a", 1.0), ("p", "x0", 1.0)], error=SetupError)
    assert msg.startswith("algebraic loop [p.u1] at t = 0: ") and "singular Jacobian" in msg
    # nonlinear, one iteration allowed: no convergence, the residual and tol in the message
    msg = fails(specs(probe, "p"), conns, 0.1, 1.0, [("p", "a", 0.5), ("p", "p", -0.1), ("p", "x0", 1.0)],
                maxiter=1, error=SetupError)
    assert msg.startswith("algebraic loop [p.u1] at t = 0: no convergence after 1 Newton iterations")
    assert "tol 1e-10" in msg
    # x grows to 4 at t = 1.5: the first point whose loop needs a second iteration at tol 1e-4
    msg = fails(specs(probe, "p"), conns, 0.5, 2.0, [("p", "a", 0.5), ("p", "p", -0.1), ("p", "u2", 2.0)],
                maxiter=1, tol=1e-4)
    assert msg.startswith("algebraic loop [p.u1] at t = 0.5: no convergence after 1 Newton iterations")


def _order_expected(order, h, n, algorithm, xa0, xb0):
    """a.y2 -> b.u2, b.y2 -> a.u2: x_a' = x_b, x_b' = x_a, stepped in ``order``."""
    x = {"a": xa0, "b": xb0}
    other = {"a": "b", "b": "a"}
    out = [dict(x)]
    for _ in range(n):
        if algorithm == "jacobi":
            x = {c: x[c] + h * x[other[c]] for c in x}
        else:
            for c in order:
                x[c] = x[c] + h * x[other[c]]
        out.append(dict(x))
    return out


@pytest.mark.parametrize("algorithm", ["gauss-seidel", "jacobi"])
def test_each_algorithm_steps_in_its_order_with_the_values_it_promises(probe, algorithm):
    """Two states fed to each other: Jacobi steps both from t_k's values; Gauss-Seidel the
    first of ``order`` from t_k's, the second from the first's new output. Each is its
    recurrence to the bit."""
    conns = [("a", "y2", "b", "u2"), ("b", "y2", "a", "u2")]
    params = [("a", "x0", 1.0), ("b", "x0", -0.5)]
    res, m = both(specs(probe, "a", "b"), conns, 0.1, 2.0, params, algorithm=algorithm)
    assert sorted(m.order) == ["a", "b"]
    expected = _order_expected(m.order, 0.1, 20, algorithm, 1.0, -0.5)
    np.testing.assert_array_equal(res["a.y2"], [e["a"] for e in expected])
    np.testing.assert_array_equal(res["b.y2"], [e["b"] for e in expected])
    other = _order_expected(m.order, 0.1, 20, "jacobi" if algorithm != "jacobi" else "gauss-seidel", 1.0, -0.5)
    assert res["a.y2"][-1] != other[-1]["a"]                # the algorithms differ here


def test_gauss_seidel_steps_a_sink_after_its_source(probe):
    """src.y2 -> sink.u2, nothing connected to the sink's outputs: the sink steps last and
    integrates the source's new output (x_sink' = x_src, x_src' = 1: x_src = t, and the
    sink's step from t_k uses x_src(t_{k+1}))."""
    conns = [("src", "y2", "sink", "u2")]
    res, m = both(specs(probe, "sink", "src"), conns, 0.1, 1.0, [("src", "u2", 1.0)])
    assert m.order == ["src", "sink"]
    xs, xk = res["src.y2"], res["sink.y2"]
    expected = [0.0]
    for k in range(10):
        expected.append(expected[-1] + 0.1 * xs[k + 1])
    np.testing.assert_array_equal(xk, expected)


def test_linear_extrapolation_holds_the_midpoint_of_the_last_two_points(probe):
    """Jacobi, src.y2 = t -> sink.u2: from the second step on the sink holds
    u(t_k) + (u(t_k) - u(t_{k-1})) / 2 over the step (the first step: u(t_0)); zoh holds
    u(t_k). Each the recurrence to the bit."""
    conns = [("src", "y2", "sink", "u2")]
    for extrapolation in ("linear", "zoh"):
        res, m = both(specs(probe, "src", "sink"), conns, 0.1, 1.0, [("src", "u2", 1.0)],
                      algorithm="jacobi", extrapolation=extrapolation)
        u = res["src.y2"]
        x = [0.0]
        for k in range(10):
            held = u[k] + 0.5 * (u[k] - u[k - 1]) if (k and extrapolation == "linear") else u[k]
            x.append(x[-1] + 0.1 * held)
        np.testing.assert_array_equal(res["sink.y2"], x)
        assert (len(m._held) == 1) == (extrapolation == "linear")


@pytest.mark.parametrize("algorithm", ["gauss-seidel", "jacobi"])
def test_a_copy_is_skipped_when_its_source_has_not_changed(probe, algorithm):
    """src.y2 -> sink.u2: one fmi2SetReal on the sink a step. Gauss-Seidel copies after
    the source's step, and the exchange's copy of the same outputs is skipped; Jacobi
    copies at the exchange. Before the first step: the parameter and the first exchange."""
    conns = [("src", "y2", "sink", "u2")]
    res, _ = both(specs(probe, "src", "sink"), conns, 0.1, 1.0, [("src", "u2", 1.0), ("sink", "c", 2.0)],
                  algorithm=algorithm)
    np.testing.assert_array_equal(res["sink.sets"], 2 + np.arange(11))
    np.testing.assert_array_equal(res["src.sets"], np.ones(11))


def test_later_parameters_win_and_reach_the_fmu(probe):
    res, _ = run(specs(probe, "p"), [], 0.5, 1.0, [("p", "c", 1.0), ("p", "x0", 0.25), ("p", "c", -2.0)])
    np.testing.assert_array_equal(res["p.y1"], [0.25 - 2.0] * 3)
    with pytest.raises(SetupError, match=r"^parameter q\.c: no component 'q'$"):
        run(specs(probe, "p"), [], 0.5, 1.0, [("q", "c", 1.0)])


@pytest.mark.parametrize("status, label", [(3, "ERROR"), (2, "DISCARD"), (4, "FATAL")])
def test_a_refused_step_names_the_fmu_the_call_the_time_and_its_message(probe, status, label):
    params = [("p", "fail_step", 3), ("p", "fail_status", status)]
    msg = fails(specs(probe, "p"), [], 0.1, 1.0, params)
    assert msg == f"p: fmi2DoStep at t = 0.3 failed ({label}): fail_step: doStep 3 at t = 0.3 refused"


def test_a_warning_is_not_a_failure(probe):
    res, _ = both(specs(probe, "p"), [], 0.1, 1.0, [("p", "fail_step", 3), ("p", "fail_status", 1)])
    assert res["p.steps"][-1] == 10 and res.time[-1] == 1.0


def test_failed_reads_and_sets_are_reported_where_they_happen(probe):
    conns = [("src", "y2", "sink", "u2")]
    # the sink's fmi2SetReal calls: 0 the parameter, 1 the first exchange, 2 + k the copy of step k
    msg = fails(specs(probe, "src", "sink"), conns, 0.1, 1.0, [("src", "u2", 1.0), ("sink", "c", 1.0),
                                                                ("sink", "fail_set", 5)])
    assert msg == "sink: fmi2SetReal at t = 0.3 failed (ERROR): fail_set: SetReal call 5 refused"
    # in the first exchange: a setup error
    msg = fails(specs(probe, "src", "sink"), conns, 0.1, 1.0, [("sink", "fail_set", 0)], error=SetupError)
    assert msg == "sink: fmi2SetReal at t = 0 failed (ERROR): fail_set: SetReal call 0 refused"
    # a read of the source: after the exchange at t_4 began, so it is reported at t_4
    msg = fails(specs(probe, "src", "sink"), conns, 0.1, 1.0, [("src", "fail_get", 9)], algorithm="jacobi")
    assert msg.startswith("src: fmi2GetReal at t = ") and msg.endswith("fail_get: GetReal call 9 refused")


def test_initialization_failures_are_setup_errors_with_the_fmus_message(probe):
    msg = fails(specs(probe, "p"), [], 0.1, 1.0, [("p", "exit_status", 3)], error=SetupError)
    assert msg == "p: fmi2ExitInitializationMode at t = 0 failed (ERROR): exit_status: initialization refused"
    msg = fails(specs(probe, "p"), [], 0.1, 1.0, [("p", "init_error", 1)], error=SetupError)
    assert msg == "p: initialization failed: init_error: an error logged during initialization"


def test_an_observer_may_explain_a_failure_better(probe):
    class Explains:
        stride = None
        calls = 0

        def started(self, m): pass
        def stepped(self, m): pass
        def finished(self, m): pass

        def failing(self, m):
            Explains.calls += 1
            raise DivergenceError(f"diverged before t = {m.time:.6g}", time=m.time)

    for native in LOOPS:
        with pytest.raises(DivergenceError, match=r"^diverged before t = 0.3$"):
            Master(specs(probe, "p"), [], 0.1, 0.0, 1.0, [("p", "fail_step", 3)], observers=[Explains()],
                   native=native).run()
    assert Explains.calls == 2


def test_observers_are_called_at_their_stride(probe):
    class Counts:
        def __init__(self, stride):
            self.stride, self.points = stride, []

        def started(self, m): self.points.append(m.k)
        def stepped(self, m): self.points.append(m.k)
        def finished(self, m): self.points.append(("end", m.k))

    for native in LOOPS:
        obs = [Counts(7), Counts(None)]
        Master(specs(probe, "p"), [], 0.1, 0.0, 2.0, observers=obs, native=native).run()
        assert obs[0].points == [0, 7, 14, 20, ("end", 20)]
        assert obs[1].points == [0, 7, 14, 20, ("end", 20)]        # the master's smallest stride
        obs = [Counts(None)]
        m = Master(specs(probe, "p"), [], 0.1, 0.0, 2.0, observers=obs, native=native)
        m.max_block = 6
        m.run()
        assert obs[0].points == [0, 6, 12, 18, 20, ("end", 20)]


def test_stepping_by_hand_and_after_the_end(probe):
    m = Master(specs(probe, "p"), [], 0.25, 0.0, 1.0, [("p", "u2", 1.0)])
    m.setup()
    m.initialize()
    m.advance(3)
    assert m.k == 3 and m.get("p", ["y2", "steps"]) == [0.75, 3.0]
    m.advance(5)                                  # clipped at the end
    assert m.k == 4 and m.get("p", ["steps"]) == [4.0]
    m.advance(1)
    assert m.k == 4
    m._free()
    m = Master(specs(probe, "p"), [], 0.25, 0.0, 1.0)
    m.setup()
    m.initialize()
    m._free()
    with pytest.raises(MasterError) as info:
        m.advance(1)
    assert str(info.value) == ("advance: no FMU is instantiated (setup() and initialize() first; run() frees "
                               "them at the end)")


def test_the_pool_resets_and_hands_out_an_instance_again(probe):
    """A run from a pooled instance gives the same numbers as from a new one (fmi2Reset:
    the Probe's counters and parameters back to their start); an instance whose reset
    fails is freed, a full pool frees, and a run that failed hands on nothing broken."""
    pool = InstancePool(limit=1)
    params = [("p", "x0", 1.0), ("p", "u2", 2.0)]
    first, _ = run(specs(probe, "p"), [], 0.1, 1.0, params, instances=pool)
    second, _ = run(specs(probe, "p"), [], 0.1, 1.0, [("p", "u2", 2.0)], instances=pool)
    assert (pool.loaded, pool.reused) == (1, 1)
    fresh, _ = run(specs(probe, "p"), [], 0.1, 1.0, [("p", "u2", 2.0)])
    np.testing.assert_array_equal(second.data, fresh.data)           # x0 back to 0, counters too
    assert first["p.y2"][0] == 1.0 and second["p.y2"][0] == 0.0
    assert EXTRACTIONS.folders() != []                  # the pooled instance keeps its folder
    # a reset that fails: freed, the next run loads again
    run(specs(probe, "p"), [], 0.1, 1.0, [("p", "reset_status", 3)], instances=pool)
    assert (pool.loaded, pool.reused) == (1, 2)
    run(specs(probe, "p"), [], 0.1, 1.0, instances=pool)
    assert (pool.loaded, pool.reused) == (2, 2)
    # two instances of one name at once: the second is new, and only one is kept (limit 1)
    a = pool.take(ComponentSpec("p", probe))
    b = pool.take(ComponentSpec("p", probe))
    assert (pool.loaded, pool.reused) == (3, 3) and a is not b
    for c in (a, b):
        c.instantiate()
        pool.give(c)
    assert len(pool._idle[a.pool_key]) == 1
    for c in pool._idle.pop(a.pool_key):
        c.free()
    assert EXTRACTIONS.folders() == []


def test_a_pooled_instance_of_a_failed_run_is_reset_before_it_is_used_again(probe):
    pool = InstancePool()
    with pytest.raises(MasterError):
        run(specs(probe, "p"), [], 0.1, 1.0, [("p", "fail_step", 2)], instances=pool)
    res, _ = run(specs(probe, "p"), [], 0.1, 1.0, [("p", "u2", 1.0)], instances=pool)
    assert pool.reused == 1
    np.testing.assert_allclose(res["p.y2"], res.time, rtol=1e-12)
    np.testing.assert_array_equal(res["p.steps"], np.arange(11))
    for comps in pool._idle.values():
        for c in comps:
            assert c.messages == [] and c.version == 0
            c.free()


def test_taps_refuse_what_they_cannot_fill(probe):
    from cosim.master import RealPort
    m = Master(specs(probe, "p"), [], 0.5, 0.0, 1.0)
    m.setup()
    m.initialize()
    try:
        port = RealPort(m.comps["p"], [3, 4])
        frozen = np.zeros((3, 2))
        frozen.flags.writeable = False
        for rows, what in ((np.zeros((3, 3)), "float64 (3, 3)"), (np.zeros((3, 2), np.float32), "float32 (3, 2)"),
                           ([[0.0, 0.0]] * 3, "list"), (frozen, "float64 (3, 2) (read-only)")):
            with pytest.raises(MasterError) as info:
                m.tap(port, rows)
            assert str(info.value) == f"tap: need a writeable float64 array of shape (rows, 2), got {what}"
        with pytest.raises(MasterError, match="^tap: the 2 values of a row must be contiguous$"):
            m.tap(port, np.zeros((3, 4))[:, ::2])
        rows, column = np.full((3, 2), np.nan), np.full(3, np.nan)
        m.tap(port, rows)
        m.tap_time(column)
        m.advance(1)
        late = np.full((3, 2), np.nan)
        m.tap(port, late)                                   # from now on: row 1 at once
        np.testing.assert_array_equal(late[1], [0.0, 1.0])
        m.advance(1)
        np.testing.assert_array_equal(rows, [[0.0, 0.0], [0.0, 1.0], [0.0, 2.0]])
        np.testing.assert_array_equal(late[1:], [[0.0, 1.0], [0.0, 2.0]])
        assert np.isnan(late[0]).all()
        np.testing.assert_array_equal(column, [0.0, 0.5, 1.0])
    finally:
        m._free()


def test_a_failed_setup_frees_what_it_loaded(probe, tmp_path):
    assert EXTRACTIONS.folders() == []
    bad = tmp_path / "bad.fmu"
    bad.write_bytes(b"not a zip")
    with pytest.raises(SetupError, match=r"^q: bad\.fmu is not a readable FMU"):
        Master([ComponentSpec("p", probe), ComponentSpec("q", str(bad))], [], 0.1, 0.0, 1.0).run()
    assert EXTRACTIONS.folders() == []
    with pytest.raises(SetupError, match=r"^connection p\.y1 -> p\.nope: p has no variable 'nope'$"):
        Master(specs(probe, "p"), [("p", "y1", "p", "nope")], 0.1, 0.0, 1.0).run()
    with pytest.raises(SetupError, match=r"^connection p\.y1 -> r\.u1: no component 'r'$"):
        Master(specs(probe, "p"), [("p", "y1", "r", "u1")], 0.1, 0.0, 1.0).run()
    with pytest.raises(SetupError, match=r"^input p\.u1 is connected twice$"):
        Master(specs(probe, "p"), [("p", "y1", "p", "u1"), ("p", "y2", "p", "u1")], 0.1, 0.0, 1.0).run()
    with pytest.raises(SetupError, match=r"^connection p\.fail_step -> p\.u1: p\.fail_step is Integer; "
                                         r"only scalar Real \(Float64\) connections are supported$"):
        Master(specs(probe, "p"), [("p", "fail_step", "p", "u1")], 0.1, 0.0, 1.0).run()
    assert EXTRACTIONS.folders() == []


def test_an_fmu_without_co_simulation_or_output_dependencies(tmp_path):
    """Model Exchange only: refused by name. No ModelStructure outputs: each output is taken
    to depend on every input (the safe assumption), so y2 -> u2 becomes a loop."""
    from cosim.master import FMUComponent
    me = probe_fmu.build(tmp_path, "probe_me", cosimulation=False)
    with pytest.raises(MasterError, match=rf"^p: {re.escape(str(me))} is not a co-simulation FMU$"):
        FMUComponent("p", str(me))
    bare = str(probe_fmu.build(tmp_path, "probe_bare", structure=False))
    c = FMUComponent("p", bare)
    try:
        assert all(c.depends[o] == {"u1", "u2", "u3"} for o in c.outputs)
    finally:
        c.free()
    _, m = run(specs(bare, "p"), [("p", "y2", "p", "u2")], 0.1, 0.2)
    assert [lp.name for lp in m.loops] == ["p.u2"]


def test_a_run_from_a_later_start_keeps_the_grid_and_tells_the_fmu_its_stop(probe):
    res, m = both(specs(probe, "p"), [], 0.1, 1.0, [("p", "u2", 1.0)], start=0.5)
    np.testing.assert_array_equal(res.time, 0.5 + 0.1 * np.arange(11))
    np.testing.assert_allclose(res["p.time"], res.time, rtol=1e-15)     # the FMU accumulates its own
    assert res["p.stop"][0] == 1.5 and m.k == 10


@pytest.mark.parametrize("what, params, message", [
    # the tear input's value read before Newton (the only read of u1)
    ("the loop's first read", [("fail_get_vr", 0)],
     "p: fmi2GetReal at t = 0.3 failed (ERROR): fail_get_vr: GetReal of 0 at t = 0.3 refused"),
    # the loop map's read of the source (the only read of y1)
    ("the loop map's read", [("fail_get_vr", 2)],
     "p: fmi2GetReal at t = 0.3 failed (ERROR): fail_get_vr: GetReal of 2 at t = 0.3 refused"),
    # the loop map's set of the tear input
    ("the loop map's set", [("fail_set_vr", 0)],
     "p: fmi2SetReal at t = 0.3 failed (ERROR): fail_set_vr: SetReal of 0 at t = 0.3 refused"),
    # the loop turns singular at t = 0.3: g(u) = u + x
    ("a singular loop", [("late_a", 0.5)], "algebraic loop [p.u1] at t = 0.3: singular Jacobian"),
])
def test_a_loop_that_fails_later_says_where_in_either_loop(probe, what, params, message):
    base = [("p", "a", 0.5), ("p", "x0", 1.0), ("p", "u2", 1.0), ("p", "fail_after", 0.3)]
    msg = fails(specs(probe, "p"), [("p", "y1", "p", "u1")], 0.1, 1.0,
                base + [("p", k, v) for k, v in params], quiet=True)
    assert msg == message, what


def test_failed_extrapolation_calls_are_reported_at_their_step(probe):
    """Jacobi, src.y2 -> sink.u2, linear: the sink's fmi2GetReal calls are the
    extrapolation's alone (0 at the first step); its fmi2SetReal calls: 0 the first
    exchange, then per step k the extrapolation's (from k = 1) and the exchange's."""
    conns = [("src", "y2", "sink", "u2")]
    kw = dict(algorithm="jacobi", extrapolation="linear")
    msg = fails(specs(probe, "src", "sink"), conns, 0.1, 1.0, [("sink", "fail_get", 2)], quiet=True, **kw)
    assert msg == "sink: fmi2GetReal at t = 0.2 failed (ERROR): fail_get: GetReal call 2 refused"
    msg = fails(specs(probe, "src", "sink"), conns, 0.1, 1.0, [("sink", "fail_set", 4)], quiet=True, **kw)
    assert msg == "sink: fmi2SetReal at t = 0.2 failed (ERROR): fail_set: SetReal call 4 refused"
    msg = fails(specs(probe, "src", "sink"), conns, 0.1, 1.0, [("sink", "fail_set", 5)], quiet=True, **kw)
    assert msg == "sink: fmi2SetReal at t = 0.3 failed (ERROR): fail_set: SetReal call 5 refused"


def test_linear_extrapolation_of_several_inputs_from_a_start_that_is_not_zero(probe):
    """Two inputs held at once (u2 and u3, from two sources), their first values not 0:
    each its own now + (now - previous) / 2."""
    conns = [("s1", "y2", "sink", "u2"), ("s2", "y2", "sink", "u3")]
    params = [("s1", "u2", 1.0), ("s1", "x0", 2.0), ("s2", "u2", -3.0), ("s2", "x0", 0.5)]
    res, m = both(specs(probe, "s1", "s2", "sink"), conns, 0.1, 1.0, params, algorithm="jacobi",
                  extrapolation="linear", extra={"sink": ["u3"]})
    u2, u3 = res["s1.y2"], res["s2.y2"]
    x = [0.0]
    held3 = []
    for k in range(10):
        h2 = u2[k] + 0.5 * (u2[k] - u2[k - 1]) if k else u2[k]
        held3.append(u3[k] + 0.5 * (u3[k] - u3[k - 1]) if k else u3[k])
        x.append(x[-1] + 0.1 * h2)
    np.testing.assert_array_equal(res["sink.y2"], x)
    # y1 = u3 + x at the points: u3 is the exchange's value there, not the held one
    np.testing.assert_array_equal(res["sink.y1"], np.array(x) + u3)
    assert len(m._held) == 1 and m._held[0].n == 2


def test_setup_and_end_failures_name_the_call(probe):
    for name, call in (("no_instance", "fmi2Instantiate failed: instance name no_instance refused"),
                       ("no_setup", "fmi2SetupExperiment at t = 0 failed (ERROR): fmi2SetupExperiment "
                                    "refused for no_setup"),
                       ("no_enter", "fmi2EnterInitializationMode at t = 0 failed (ERROR): "
                                    "fmi2EnterInitializationMode refused for no_enter")):
        msg = fails(specs(probe, name), [], 0.1, 1.0, error=SetupError)
        assert msg == f"{name}: {call}"
    msg = fails(specs(probe, "p"), [], 0.1, 1.0, [("p", "terminate_status", 3)])
    assert msg == "p: fmi2Terminate at t = 1 failed (ERROR): terminate_status: fmi2Terminate refused"


def test_the_message_is_the_fmus_last_error_or_none(probe):
    """The FMU's last message of status >= fmi2Discard names the failure, even with info
    messages after it; a quiet FMU leaves the master's own line."""
    params = [("p", "fail_step", 3), ("p", "log_steps", 1)]
    assert fails(specs(probe, "p"), [], 0.1, 1.0, params + [("p", "fail_status", 2)]) == (
        "p: fmi2DoStep at t = 0.3 failed (DISCARD): fail_step: doStep 3 at t = 0.3 refused")
    assert fails(specs(probe, "p"), [], 0.1, 1.0, params + [("p", "quiet", 1)]) == (
        "p: fmi2DoStep at t = 0.3 failed (ERROR)")


def test_the_fmus_messages_are_kept_decoded_the_last_50(probe):
    m = Master(specs(probe, "p"), [], 0.1, 0.0, 6.0, [("p", "log_steps", 1)])
    m.setup()
    m.initialize()
    m.advance(60)
    msgs = m.comps["p"].messages
    assert len(msgs) == 50
    assert msgs[-1] == (0, "doStep 59 done \ufffd") and msgs[0] == (0, "doStep 10 done \ufffd")
    assert m.comps["p"].last_message() == "doStep 59 done \ufffd"
    m._free()


def test_the_pool_keys_instances_by_name_and_file(probe, tmp_path):
    """A copy of the FMU of the same size and time is another file: not handed out for it;
    another component name is another key; connectors are checked for a new instance; an
    instance that was never instantiated or that came from outside the pool is freed."""
    import os
    import shutil
    copy = tmp_path / "copy.fmu"
    shutil.copy(probe, copy)
    st = os.stat(probe)
    os.utime(copy, ns=(st.st_atime_ns, st.st_mtime_ns))
    pool = InstancePool()
    run_quietly(specs(probe, "p"), [], 0.5, 1.0, instances=pool)
    run_quietly(specs(str(copy), "p"), [], 0.5, 1.0, instances=pool)
    run_quietly(specs(probe, "q"), [], 0.5, 1.0, instances=pool)
    assert (pool.loaded, pool.reused) == (3, 0)
    with pytest.raises(MasterError) as info:
        run_quietly(specs(probe, "p"), [], 0.5, 1.0, [("p", "fail_step", 0)], instances=pool)
    assert str(info.value).startswith("p: fmi2DoStep at t = 0 failed") and pool.reused == 1
    with pytest.raises(MasterError, match="the SSD's connector 'nope'"):
        pool.take(ComponentSpec("r", probe, {"nope": "input"}))
    fresh = pool.take(ComponentSpec("r", probe))             # not instantiated: freed, not kept
    pool.give(fresh)
    from cosim.master import FMUComponent
    outside = FMUComponent("s", probe)                       # no pool key: freed
    outside.instantiate()
    pool.give(outside)
    assert set(k[0] for k in pool._idle) == {"p", "q"} and all(len(v) == 1 for v in pool._idle.values())
    for comps in pool._idle.values():
        for c in comps:
            c.free()
    assert EXTRACTIONS.folders() == []


def test_the_pool_keeps_eight_by_default():
    assert InstancePool().limit == 8


def test_plans_batch_copies_and_tear_the_component_with_fewest_loop_inputs(probe):
    """A chain a -> b -> c of direct feedthrough is one batch of transfers, a copy per pair; a
    loop b.y1 -> a.u1 and a.u3, a.y1 -> b.u1 tears b (one loop input against a's two), and
    its solution is the linear system's."""
    res, m = both(specs(probe, "a", "b", "c"), [("a", "y1", "b", "u1"), ("b", "y1", "c", "u1")], 0.5, 1.0,
                  [("a", "c", 1.0), ("b", "a", 2.0), ("c", "a", -1.0)])
    assert [step.kind for step in m.plan] == ["transfer"] and len(m.plan[0].item) == 2
    np.testing.assert_array_equal(res["c.y1"], [-2.0] * 3)
    conns = [("b", "y1", "a", "u1"), ("b", "y1", "a", "u3"), ("a", "y1", "b", "u1")]
    params = [("a", "a", 0.5), ("a", "c", 1.0), ("b", "a", 0.25), ("b", "c", 2.0)]
    res, m = both(specs(probe, "a", "b"), conns, 0.5, 1.0, params, extra={"a": ["u1"], "b": ["u1"]})
    assert m.loops[0].tear == [("b", "u1")]
    # u_a = y_b = 0.25 u_b + 2, u_b = y_a = 0.5 u_a + u_a + 1
    u = np.linalg.solve([[1.0, -0.25], [-1.5, 1.0]], [2.0, 1.0])
    np.testing.assert_allclose(res["a.u1"], u[0], rtol=1e-9)
    np.testing.assert_allclose(res["b.u1"], u[1], rtol=1e-9)


def test_a_loop_through_three_components_runs_its_chain_in_order(probe):
    """a.y1 -> b.u1 -> b.y1 -> c.u1 -> c.y1 -> a.u1: one tear, the other two inputs set in
    the loop's order; u_b = a_a u_a + c_a, u_c = a_b u_b + c_b, u_a = a_c u_c + c_c."""
    conns = [("a", "y1", "b", "u1"), ("b", "y1", "c", "u1"), ("c", "y1", "a", "u1")]
    gains, offsets = {"a": 0.5, "b": -2.0, "c": 0.75}, {"a": 1.0, "b": 0.5, "c": -1.0}
    params = [(n, "a", g) for n, g in gains.items()] + [(n, "c", c) for n, c in offsets.items()]
    res, m = both(specs(probe, "a", "b", "c"), conns, 0.5, 1.0, params,
                  extra={n: ["u1"] for n in "abc"})
    M = np.array([[1.0, 0.0, -0.75], [-0.5, 1.0, 0.0], [0.0, 2.0, 1.0]])
    u = np.linalg.solve(M, [-1.0, 1.0, 0.5])
    for i, n in enumerate("abc"):
        np.testing.assert_allclose(res[f"{n}.u1"], u[i], rtol=1e-9)
    assert len(m.loops) == 1 and len(m.loops[0]["chain"]) == 2
    assert m.newton_iterations <= 2 * 3


def test_advancing_by_nothing_calls_no_observer(probe):
    class Counts:
        stride, calls = None, 0

        def started(self, m): pass
        def stepped(self, m): Counts.calls += 1
        def finished(self, m): pass
    m = Master(specs(probe, "p"), [], 0.25, 0.0, 1.0, observers=[Counts()])
    m.setup()
    m.initialize()
    m.advance(0)
    assert Counts.calls == 0 and m.op_calls() == []
    m.advance(1)
    assert Counts.calls == 1 and dict(m.op_calls())["step"] == 1
    m._free()
    assert dict(m.op_calls())["step"] == 1                   # kept when the FMUs are freed


@pytest.mark.parametrize("name, value, message", [
    ("version", 2, "p.version = 2: cannot be set, it is a constant (1)"),
    ("y1", 1.0, "p.y1 = 1.0: cannot be set, it is an output variable (initial calculated)"),
    ("x", 1.0, "p.x = 1.0: cannot be set, it is a local variable (initial calculated)"),
    ("label", "x", "p.label = 'x': fmi2SetString failed (ERROR): fmi2SetString is not supported"),
    ("c", 1.0, "p.c = 1.0: fmi2SetReal failed (ERROR): fail_set: SetReal call 0 refused"),
    ("c", "1.5e0", "p.c = '1.5e0': fmi2SetReal failed (ERROR): fail_set: SetReal call 0 refused"),
])
def test_a_parameter_the_fmu_refuses_is_a_setup_error_in_one_line(probe, name, value, message):
    msg = fails(specs(probe, "p"), [], 0.5, 1.0, [("p", "fail_set", 0), ("p", name, value)], error=SetupError)
    assert msg == message
    quiet = fails(specs(probe, "p"), [], 0.5, 1.0, [("p", "quiet", 1), ("p", "fail_set", 0), ("p", name, value)],
                  error=SetupError)
    assert quiet == message.split(": fail_set")[0].split(": fmi2SetString is")[0]


# -- FMI 3.0: the same Probe, through fmi3 calls (scalars) and through the array elements ------

@pytest.fixture(scope="module")
def probe3(probe, tmp_path_factory):
    """The Probe as FMI 3.0: ``arrays`` with w[3] and v[2] (reached through the master's
    elements), ``scalars`` without (fmi3GetFloat64/fmi3SetFloat64 called directly)."""
    folder = tmp_path_factory.mktemp("probe3")
    return {"arrays": str(probe_fmu.build3(folder, "probe3", arrays=True)),
            "scalars": str(probe_fmu.build3(folder, "probe3s", arrays=False))}


@pytest.mark.parametrize("kind", ["arrays", "scalars"])
def test_fmi3_runs_give_the_fmi2_numbers_to_the_bit(probe, probe3, kind):
    """A nonlinear self-loop and a Gauss-Seidel pair, in FMI 3.0 alone and mixed with
    FMI 2.0: the same doubles as the FMI 2.0 Probe's (one model, one binary)."""
    params = [("p", "a", 0.5), ("p", "p", -0.1), ("p", "x0", 1.0), ("p", "u2", 2.0), ("p", "fail_step", -1)]
    ref, m2 = both(specs(probe, "p"), [("p", "y1", "p", "u1")], 0.1, 1.0, params)
    res, m = both(specs(probe3[kind], "p"), [("p", "y1", "p", "u1")], 0.1, 1.0, params)
    assert m.newton_iterations == m2.newton_iterations > 10
    for name in ("p.y1", "p.y2", "p.steps", "p.stop"):
        np.testing.assert_array_equal(res[name], ref[name])
    if kind == "arrays":
        np.testing.assert_array_equal(res["p.v[1]"], ref["p.y2"])
        np.testing.assert_array_equal(res["p.v[2]"], ref["p.y1"])
    conns = [("a", "y2", "b", "u2"), ("b", "y2", "a", "u2")]
    pair = [("a", "x0", 1.0), ("b", "x0", -0.5)]
    ref, m2 = both(specs(probe, "a", "b"), conns, 0.1, 1.0, pair)
    mixed, m3 = both([ComponentSpec("a", probe3[kind]), ComponentSpec("b", probe)], conns, 0.1, 1.0, pair)
    assert m2.order == m3.order
    np.testing.assert_array_equal(mixed["a.y2"], ref["a.y2"])
    np.testing.assert_array_equal(mixed["b.y2"], ref["b.y2"])


@pytest.mark.parametrize("kind", ["arrays", "scalars"])
def test_fmi3_refusals_name_the_fmi3_call(probe3, kind):
    p3 = probe3[kind]
    assert fails(specs(p3, "p"), [], 0.1, 1.0, [("p", "early_at", 3)]) == (
        "p: fmi3DoStep at t = 0.3: returned early at 0.35 (earlyReturnAllowed is false)")
    assert fails(specs(p3, "p"), [], 0.1, 1.0, [("p", "terminate_at", 3)]) == (
        "p: fmi3DoStep at t = 0.3: the FMU asks to terminate the simulation (lastSuccessfulTime = 0.3)")
    assert fails(specs(p3, "p"), [], 0.1, 1.0, [("p", "fail_step", 3)]) == (
        "p: fmi3DoStep at t = 0.3 failed (ERROR): fail_step: doStep 3 at t = 0.3 refused")
    assert fails(specs(p3, "no_instance"), [], 0.1, 1.0, error=SetupError) == (
        "no_instance: fmi3InstantiateCoSimulation failed: instance name no_instance refused")
    assert fails(specs(p3, "no_instance_silently"), [], 0.1, 1.0, error=SetupError) == (
        "no_instance_silently: fmi3InstantiateCoSimulation failed")
    assert fails(specs(p3, "p"), [], 0.1, 1.0, [("p", "exit_status", 3)], error=SetupError) == (
        "p: fmi3ExitInitializationMode at t = 0 failed (ERROR): exit_status: initialization refused")
    assert fails(specs(p3, "p"), [], 0.1, 1.0, [("p", "fail_set", 0), ("p", "c", 1.0)], error=SetupError) == (
        "p.c = 1.0: fmi3SetFloat64 failed (ERROR): fail_set: SetReal call 0 refused")
    assert fails(specs(p3, "p"), [], 0.1, 1.0, [("p", "quiet", 1), ("p", "fail_set", 0), ("p", "c", 1.0)],
                 error=SetupError) == "p.c = 1.0: fmi3SetFloat64 failed (ERROR)"
    msg = fails(specs(p3, "src", "sink"), [("src", "y2", "sink", "u2")], 0.1, 1.0,
                [("sink", "fail_set_vr", 1), ("sink", "fail_after", 0.25)], quiet=True)
    assert msg == "sink: fmi3SetFloat64 at t = 0.3 failed (ERROR): fail_set_vr: SetReal of 1 at t = 0.3 refused"


def test_fmi3_array_elements_by_name_with_their_start_values(probe3, tmp_path):
    """w[1..3] start at the array's "1 2 3"; set by element and by the unindexed name; read
    with get. A start of another count than the array's is refused by name."""
    from cosim.master import FMUComponent
    c = FMUComponent("p", probe3["arrays"])
    try:
        assert [c.vars[f"w[{k}]"].start for k in (1, 2, 3)] == ["1", "2", "3"]
        assert c.vars["x0"].start == "0" and c.vars["time"].causality == "independent"
        assert c.outputs[-2:] == ["v[1]", "v[2]"] and c.depends["v[2]"] == {"u1", "u3"}
    finally:
        c.free()
    for params, expected in (([], [1.0, 2.0, 3.0]), ([("p", "w[2]", 7.0)], [1.0, 7.0, 3.0]),
                             ([("p", "w", -1.5)], [-1.5, -1.5, -1.5])):
        m = Master(specs(probe3["arrays"], "p"), [], 0.5, 0.0, 1.0, params)
        m.setup()
        m.initialize()
        assert m.get("p", ["w[1]", "w[2]", "w[3]"]) == expected
        assert m.get("p", ["x0"]) == [0.0]
        m._free()
    m = Master(specs(probe3["scalars"], "p"), [], 0.5, 0.0, 1.0, [("p", "x0", 2.5)])
    m.setup()
    m.initialize()
    assert m.get("p", ["x0", "y2"]) == [2.5, 2.5]
    m._free()
    text = probe_fmu.model_description3().replace('start="1 2 3"', 'start="1 2"')
    bad = probe_fmu.package(tmp_path, "bad3", text, fmi3=True)
    with pytest.raises(MasterError, match=r"^w: 2 start values for 3 elements$"):
        FMUComponent("p", str(bad))


def test_an_fmi3_array_of_another_type_is_neither_set_nor_connected(probe3):
    p3 = probe3["arrays"]
    assert fails(specs(p3, "p"), [], 0.5, 1.0, [("p", "iw", 1)], error=SetupError) == (
        "p.iw = 1: an array variable of Int32 (the master sets Float64 arrays element by element, others not)")
    assert fails(specs(p3, "p"), [("p", "iw", "p", "u1")], 0.5, 1.0, error=SetupError) == (
        "connection p.iw -> p.u1: p.iw is Int32 (an array); only scalar Real (Float64) connections are supported")


@pytest.mark.parametrize("status, refused", [(1, False), (2, True), (3, True)])
def test_an_fmi3_element_set_fails_above_a_warning(probe3, status, refused):
    params = [("p", "fail_status", status), ("p", "fail_set", 0), ("p", "c", 1.0)]
    if refused:
        label = {2: "DISCARD", 3: "ERROR"}[status]
        assert fails(specs(probe3["arrays"], "p"), [], 0.5, 1.0, params, error=SetupError) == (
            f"p.c = 1.0: fmi3SetFloat64 failed ({label}): fail_set: SetReal call 0 refused")
    else:
        res, _ = run(specs(probe3["arrays"], "p"), [], 0.5, 1.0, params)
        assert res["p.y1"][0] == 0.0                  # the FMU refused with a warning: c not set


def test_values_read_by_name_and_their_failures(probe, probe3):
    """Master.get by name (FMI 2.0, FMI 3.0 scalars and elements); a name the FMU lacks and
    an FMU that refuses the read say so."""
    from cosim.master import CallFailed
    for path in (probe, probe3["scalars"], probe3["arrays"]):
        m = Master(specs(path, "p"), [], 0.5, 0.0, 1.0, [("p", "x0", 0.5), ("p", "fail_get_vr", 13),
                                                           ("p", "fail_after", 0.5)])
        m.setup()
        m.initialize()
        assert m.get("p", ["x0", "y2"]) == [0.5, 0.5]
        with pytest.raises(MasterError, match=r"^p has no variable 'nope'$"):
            m.get("p", ["nope"])
        m.advance(1)
        if path == probe3["arrays"]:
            with pytest.raises(CallFailed, match=r"^p: fmi3GetFloat64 returned 3$"):
                m.get("p", ["x0"])
        else:
            with pytest.raises(Exception, match="GetReal|GetFloat64"):
                m.get("p", ["x0"])
        m._free()


def test_the_master_promises_no_rollback_in_every_step(probe, probe3):
    """noSetFMUStatePriorToCurrentPoint is true in each doStep of both loops and versions."""
    for path in (probe, probe3["scalars"], probe3["arrays"]):
        res, _ = both(specs(path, "p"), [], 0.5, 1.0)
        np.testing.assert_array_equal(res["p.no_set_prior"], [-1.0, 1.0, 1.0])


def test_a_refused_instance_without_a_message_and_an_fmu_folder_removed_behind_the_master(probe):
    import shutil

    from cosim.master import FMUComponent
    assert fails(specs(probe, "no_instance_silently"), [], 0.5, 1.0, error=SetupError) == (
        "no_instance_silently: fmi2Instantiate failed")
    c = FMUComponent("p", probe)
    shutil.rmtree(c.unzip)
    c.free()                                     # nothing to remove: no error
    assert EXTRACTIONS.folders() == []


def test_an_ssd_connector_the_fmu_lacks_is_a_setup_error(probe):
    with pytest.raises(SetupError, match=r"^p: the SSD's connector 'nope' \(input\) is no variable of probe\.fmu$"):
        Master([ComponentSpec("p", probe, {"nope": "input"})], [], 0.5, 0.0, 1.0).run()
    assert EXTRACTIONS.folders() == []


def test_without_the_c_loop_the_steps_run_in_python_and_say_why(probe, monkeypatch):
    import cosim.native_loop as native_loop

    def broken():
        raise OSError("no library here")
    monkeypatch.setattr(native_loop, "library", broken)
    res, m = run(specs(probe, "p"), [], 0.5, 1.0, [("p", "u2", 1.0)])
    assert m.native_reason == "the C loop is not available: no library here"
    np.testing.assert_array_equal(res["p.y2"], [0.0, 0.5, 1.0])
    with pytest.raises(MasterError) as info:
        run(specs(probe, "p"), [], 0.5, 1.0, native=True)
    assert str(info.value) == "native=True: the C loop is not available: no library here"


def test_an_observer_without_a_stride_sees_every_step(probe):
    class Every:
        def __init__(self):
            self.points = []

        def started(self, m): pass
        def stepped(self, m): self.points.append(m.k)
        def finished(self, m): pass

    class One(Every):
        stride = 1
    for obs in (Every(), One()):
        Master(specs(probe, "p"), [], 0.25, 0.0, 1.0, observers=[obs]).run()
        assert obs.points == [1, 2, 3, 4]


def test_fixed_variables_are_recorded_once_with_their_value(probe):
    res, _ = run(specs(probe, "p"), [], 0.5, 1.0, [("p", "c", 2.5)], extra={"p": ["c", "version"]})
    np.testing.assert_array_equal(res["p.c"], [2.5] * 3)
    np.testing.assert_array_equal(res["p.version"], [1.0] * 3)


def test_a_chain_against_the_order_of_names_is_run_in_the_loops_order(probe):
    """a.y1 -> c.u1 -> c.y1 -> b.u1 -> b.y1 -> a.u1: the tear a.u1, then c before b (not in
    the order of their names): one Newton step a point, the linear system's solution."""
    conns = [("a", "y1", "c", "u1"), ("c", "y1", "b", "u1"), ("b", "y1", "a", "u1")]
    gains, offsets = {"a": 0.5, "c": -2.0, "b": 0.75}, {"a": 1.0, "c": 0.5, "b": -1.0}
    params = [(n, "a", g) for n, g in gains.items()] + [(n, "c", c) for n, c in offsets.items()]
    res, m = both(specs(probe, "a", "b", "c"), conns, 0.5, 1.0, params, extra={n: ["u1"] for n in "abc"})
    # u_c = 0.5 u_a + 1, u_b = -2 u_c + 0.5, u_a = 0.75 u_b - 1
    M = np.array([[1.0, -0.75, 0.0], [0.0, 1.0, 2.0], [-0.5, 0.0, 1.0]])
    u = np.linalg.solve(M, [-1.0, 0.5, 1.0])
    for i, n in enumerate("abc"):
        np.testing.assert_allclose(res[f"{n}.u1"], u[i], rtol=1e-9)
    assert m.loops[0].tear == [("a", "u1")]
    assert m.newton_iterations <= 2 * 3


def test_a_held_component_that_feeds_another_is_copied_after_each_of_its_steps(probe):
    """src -> mid -> sink, all by state (y2 -> u2), Jacobi with linear extrapolation: mid's
    inputs are held and set each step, and its new outputs still reach the sink each step."""
    conns = [("src", "y2", "mid", "u2"), ("mid", "y2", "sink", "u2")]
    res, _ = both(specs(probe, "src", "mid", "sink"), conns, 0.1, 1.0, [("src", "u2", 1.0), ("src", "x0", 1.0)],
                  algorithm="jacobi", extrapolation="linear")
    for up, down in (("src", "mid"), ("mid", "sink")):
        u = res[f"{up}.y2"]
        x = [0.0]
        for k in range(10):
            x.append(x[-1] + 0.1 * (u[k] + 0.5 * (u[k] - u[k - 1]) if k else u[k]))
        np.testing.assert_array_equal(res[f"{down}.y2"], x)


@pytest.mark.parametrize("algorithm", ["gauss-seidel", "jacobi"])
def test_a_failed_read_of_a_copy_names_its_source(probe, algorithm):
    """src.y2 -> sink.u2, no observer: the copy's fmi2GetReal of y2 is the only read of it. The
    source reaches t = 0.3 in the step from 0.2: Gauss-Seidel's copy belongs to that step (the
    master's t = 0.2), Jacobi's to the exchange at 0.3."""
    msg = fails(specs(probe, "src", "sink"), [("src", "y2", "sink", "u2")], 0.1, 1.0,
                [("src", "fail_get_vr", 3), ("src", "fail_after", 0.25)], quiet=True, algorithm=algorithm)
    t = "0.2" if algorithm == "gauss-seidel" else "0.3"
    assert msg == f"src: fmi2GetReal at t = {t} failed (ERROR): fail_get_vr: GetReal of 3 at t = 0.3 refused"


def test_an_fmu_that_cannot_be_extracted_is_refused_in_one_line_leaving_nothing(probe, tmp_path):
    """A member with a backslash (fmpy refuses such paths): a setup error naming the FMU and
    fmpy's reason, and the folder made for it removed."""
    import glob
    import tempfile
    import zipfile
    bad = tmp_path / "backslash.fmu"
    with zipfile.ZipFile(probe) as src, zipfile.ZipFile(bad, "w") as dst:
        for item in src.infolist():
            dst.writestr(item, src.read(item))
        dst.writestr("resources\\\\evil.txt", "x")
    before = set(glob.glob(str(Path(tempfile.gettempdir()) / "nnhfc_fmu_*")))
    with pytest.raises(SetupError) as info:
        Master(specs(str(bad), "p"), [], 0.5, 0.0, 1.0).run()
    assert str(info.value).startswith("p: backslash.fmu cannot be extracted (Illegal path resources\\\\evil.txt")
    assert set(glob.glob(str(Path(tempfile.gettempdir()) / "nnhfc_fmu_*"))) == before
    assert EXTRACTIONS.folders() == []


def test_a_loop_whose_chain_needs_the_torn_graphs_order(probe):
    """a.y1 -> b.u1 and d.u1, d.y1 -> b.u3, b.y1 -> e.u1, e.y1 -> a.u1; the tear a.u1. A
    depth-first order would copy b.y1 to e.u1 before b.u3 is set: the chain must follow the
    torn graph (b.u1, d.u1, b.u3, then e.u1). One Newton step a point; the 5 x 5 system's
    solution."""
    conns = [("a", "y1", "b", "u1"), ("a", "y1", "d", "u1"), ("d", "y1", "b", "u3"), ("b", "y1", "e", "u1"),
             ("e", "y1", "a", "u1")]
    g = {"a": 0.5, "b": -0.25, "d": 2.0, "e": 0.75}
    c = {"a": 1.0, "b": -0.5, "d": 0.25, "e": 2.0}
    params = [(n, "a", v) for n, v in g.items()] + [(n, "c", v) for n, v in c.items()]
    extra = {"a": ["u1"], "b": ["u1", "u3"], "d": ["u1"], "e": ["u1"]}
    res, m = both(specs(probe, "a", "b", "d", "e"), conns, 0.5, 1.0, params, extra=extra)
    # unknowns [a.u1, b.u1, d.u1, b.u3, e.u1]
    M = np.array([[1, 0, 0, 0, -g["e"]], [-g["a"], 1, 0, 0, 0], [-g["a"], 0, 1, 0, 0],
                  [0, 0, -g["d"], 1, 0], [0, -g["b"], 0, -1, 1]], dtype=float)
    u = np.linalg.solve(M, [c["e"], c["a"], c["a"], c["d"], c["b"]])
    for value, name in zip(u, ["a.u1", "b.u1", "d.u1", "b.u3", "e.u1"]):
        np.testing.assert_allclose(res[name], value, rtol=1e-9)
    assert m.loops[0].tear == [("a", "u1")]
    order = [(t.src.name, t.dst.name) for t in m.loops[0]["chain"]] if m.comps else None
    assert m.newton_iterations <= 2 * 3, (m.newton_iterations, order)


@pytest.mark.parametrize("extra_stride, stop_k, calls", [
    (None, 60, (5, 0)), (100, 60, (5, 0)), (25, 60, (5, 2)), (7, 56, (7, 7)), (1, 60, (59, 59))])
def test_a_watched_divergence_stops_where_blocks_of_its_stride_stopped_it(probe, extra_stride, stop_k,
                                                                           calls):
    """x' = 1 from 0, h = 0.1: x passes the limit 5.05 at point 51; the divergence check
    looks every 10 points. Without the master's watch its stride made the master run blocks
    of 10 steps (one C call each), or of another observer's shorter stride; with it the
    blocks are as long as the other observers allow (a multiple of 10), and the loop ends
    the block at the first point of the check's schedule after the divergence. The same
    point, message and rows either way, in both loops; the other observer (stride None,
    100, 25, 7 or 1, listed after the check) is called less often, or as often where its
    stride is below 10 (the watch is off then)."""
    from cosim.observers import DivergenceDetector

    class Unwatched(DivergenceDetector):          # the detector as it was: stride 10, no watch
        def started(self, master):
            self._checked = master.k - 1
            self.recorder.before_flush.append(self.check)
            self.check(master)

        stride = property(lambda self: self.every)

    class Count:
        def __init__(self, stride):
            self.stride, self.calls = stride, 0

        def started(self, m): pass
        def stepped(self, m): self.calls += 1
        def finished(self, m): pass

    for native in LOOPS:
        seen = []
        for cls in (Unwatched, DivergenceDetector):
            rec = Recorder({"p": ["y2"]})
            count = Count(extra_stride)
            m = Master(specs(probe, "p"), [], 0.1, 0.0, 20.0, [("p", "x0", 0.0), ("p", "u2", 1.0)],
                       observers=[rec, cls(rec, limit=5.05, every=10), count], native=native)
            with pytest.raises(DivergenceError) as err:
                m.run()
            assert (m.native_reason is None) == (native is None)
            seen.append((m.k, str(err.value), rec.data[:m.k + 1].copy(), count.calls))
        for k, message, rows, _ in seen:
            assert (k, message) == (stop_k, "diverged at t = 5.1 s: p.y2 = 5.1 (|value| > 5.05)")
            np.testing.assert_array_equal(rows, seen[0][2])
        assert tuple(c for *_, c in seen) == calls


@pytest.mark.parametrize("limit, every", [(-1.0, 10), (float("nan"), 10), (1.0, 0), (1.0, 2.5), (1.0, True)])
def test_a_watch_refuses_what_it_cannot_keep_in_one_line(probe, limit, every):
    m = Master(specs(probe, "p"), [], 0.1, 0.0, 1.0)
    with pytest.raises(MasterError, match=r"^watch: limit = .* must be >= 0 and every = .* an integer >= 1$"):
        m.watch(limit, every)
    assert m._watch is None
