"""cosim.master and cosim.loops on FMUs with known answers (the Modelica Reference FMUs)."""

import math
from pathlib import Path

import numpy as np
import pytest

from cosim.loops import AlgebraicLoopError, newton, strongly_connected_components
from cosim.master import ComponentSpec, Master, MasterError
from cosim.observers import Recorder


def ref(tools, name, fmi="fmi2", as_name=None):
    return ComponentSpec(as_name or name.lower(), str(tools / "reference-fmus" / fmi / f"{name}.fmu"))


def run(components, connections, h, T, parameters=(), **kw):
    rec = Recorder()
    m = Master(components, connections, h, 0.0, T, parameters, observers=[rec], **kw).run()
    return rec.result(), m


def test_scc_finds_cycles_in_topological_order():
    succ = {"a": ["b"], "b": ["c"], "c": ["b", "d"], "d": []}
    comps = strongly_connected_components(["a", "b", "c", "d"], succ)
    assert comps[0] == ["a"] and sorted(comps[1]) == ["b", "c"] and comps[2] == ["d"]


def test_newton_solves_an_affine_loop_in_one_step_and_reports_failure():
    A = np.array([[0.0, -2.0], [0.5, 0.0]])
    b = np.array([1.0, 3.0])
    u, it = newton(lambda x: A @ x + b - x, np.zeros(2))
    # one step is exact up to the forward difference's round-off (~1e-9 here); a second polishes
    assert it <= 2
    np.testing.assert_allclose(u, np.linalg.solve(np.eye(2) - A, b), atol=1e-12)
    with pytest.raises(AlgebraicLoopError, match="no convergence after 3 Newton iterations"):
        newton(lambda x: np.array([x[0] ** 2 + 1.0]), np.array([0.5]), maxiter=3, describe="test")


def test_dahlquist_matches_forward_euler_and_converges_first_order(tools):
    """Dahlquist: x' = -k x, x(0) = 1. Its co-simulation doStep takes internal
    Euler steps of 0.1 s (a smaller communication step makes no progress), so
    its step is refined by scaling time: k -> k/2 with T -> 2T halves the
    dimensionless step k*dt while kT = 1 stays; the error at kT = 1 against
    exp(-1) must then halve (first order), and each value must equal Euler's
    (1 - k dt)^n exactly."""
    errors = []
    for k in (1.0, 0.5, 0.25, 0.125):
        T = 1.0 / k
        res, _ = run([ref(tools, "Dahlquist")], [], 0.1, T, [("dahlquist", "k", k)])
        x, t = res["dahlquist.x"], res.time
        np.testing.assert_allclose(t, 0.1 * np.arange(len(t)), rtol=0, atol=1e-12)   # exact grid
        np.testing.assert_allclose(x, (1 - k * 0.1) ** np.arange(len(t)), rtol=1e-12)
        errors.append(abs(x[-1] - math.exp(-1.0)))
    orders = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    assert np.all((orders > 0.9) & (orders < 1.1)), orders


def test_feedthrough_outputs_follow_inputs_at_the_same_point(tools):
    """VanDerPol.x0 -> A.in -> A.out -> B.in -> B.out: B.out equals x0 at every
    communication point, not one step late (the exchange follows ModelStructure)."""
    comps = [ref(tools, "VanDerPol"), ComponentSpec("a", ref(tools, "Feedthrough").path),
             ComponentSpec("b", ref(tools, "Feedthrough").path)]
    conns = [("vanderpol", "x0", "a", "Float64_continuous_input"),
             ("a", "Float64_continuous_output", "b", "Float64_continuous_input")]
    for algorithm in ("gauss-seidel", "jacobi"):
        res, m = run(comps, conns, 0.01, 1.0, algorithm=algorithm)
        assert m.loops == [] and m.native_reason is None          # the C loop
        np.testing.assert_array_equal(res["b.Float64_continuous_output"], res["vanderpol.x0"])
        assert np.ptp(res["vanderpol.x0"]) > 0.1
        # the Python loop makes the same calls: the same numbers, bit for bit
        res_py, m = run(comps, conns, 0.01, 1.0, algorithm=algorithm, native=False)
        assert m.native_reason == "native=False"
        np.testing.assert_array_equal(res_py.data, res.data)


def test_vanderpol_runs_to_its_limit_cycle(tools):
    res, _ = run([ref(tools, "VanDerPol")], [], 0.01, 20.0)
    x0 = res["vanderpol.x0"]
    assert np.all(np.isfinite(x0))
    # mu = 1: the limit cycle's amplitude is 2.01
    assert np.max(np.abs(x0[res.time > 10])) == pytest.approx(2.01, abs=0.03)


def test_master_rejects_bad_setups(tools):
    d = ref(tools, "Dahlquist")
    with pytest.raises(MasterError, match="step = -0.1: must be > 0"):
        Master([d], [], -0.1, 0.0, 1.0)
    with pytest.raises(MasterError, match="not a whole number of steps"):
        Master([d], [], 0.3, 0.0, 1.0)
    with pytest.raises(MasterError, match="has no variable 'nope'"):
        Master([d], [("dahlquist", "x", "dahlquist", "nope")], 0.1, 0.0, 1.0).run()
    with pytest.raises(MasterError, match="dahlquist has no variable 'kk'"):
        Master([d], [], 0.1, 0.0, 1.0, [("dahlquist", "kk", 1.0)]).run()



@pytest.mark.parametrize("options, message", [
    ({"step": float("nan")}, "step = nan: must be > 0"),
    ({"stop": float("inf")}, "start = 0.0, stop = inf: must be finite"),
    ({"stop": 0.0}, "stop = 0.0: must be after start = 0.0"),
    ({"tol": -1e-10}, "tol = -1e-10: must be > 0"),
    ({"tol": float("nan")}, "tol = nan: must be > 0"),
    ({"maxiter": 2.5}, "maxiter = 2.5: must be an integer >= 0"),
    ({"maxiter": -1}, "maxiter = -1: must be an integer >= 0"),
    ({"algorithm": "euler"}, "algorithm = 'euler': must be gauss-seidel or jacobi"),
    ({"step": 0.0}, "step = 0.0: must be > 0"),
    ({"tol": 0.0}, "tol = 0.0: must be > 0"),
    ({"loops": "ignore"}, "loops = 'ignore': must be solve or delay"),
    ({"extrapolation": "cubic"}, "extrapolation = 'cubic': must be zoh or linear"),
    ({"start": 0.5, "stop": 1.55}, "stop - start = 1.05 is not a whole number of steps h = 0.1"),
])
def test_master_options_are_checked_before_any_fmu_is_loaded(options, message):
    kw = {"step": 0.1, "start": 0.0, "stop": 1.0, **options}
    with pytest.raises(MasterError) as err:
        Master([], [], kw.pop("step"), kw.pop("start"), kw.pop("stop"), **kw)
    assert str(err.value) == message


def test_master_defaults_and_the_grid_tolerance():
    """Start 0, stop 1, tol 1e-10, 20 iterations by default; maxiter 0 is allowed (the first
    residual only). A grid is a whole number of steps to 1e-9 relative to max(1, |stop|):
    10^5 steps of 0.1 to 10^4 (+ 10^-8 within it) and 1 + 10^-10 are; 1 + 1.5e-9 is not."""
    m = Master([], [], 0.1)
    assert (m.t0, m.stop, m.tol, m.maxiter, m.n_steps) == (0.0, 1.0, 1e-10, 20, 10)
    assert Master([], [], 0.1, maxiter=0).maxiter == 0
    assert Master([], [], 0.1, 0.0, 1e4).n_steps == 100000
    assert Master([], [], 0.1, 1e4, 2e4).n_steps == 100000
    assert Master([], [], 0.1, 0.0, 1e4 + 1e-8).n_steps == 100000
    assert Master([], [], 0.1, 0.0, 1.0 + 1e-10).n_steps == 10
    with pytest.raises(MasterError, match="not a whole number"):
        Master([], [], 0.1, 0.0, 1.0 + 1.5e-9)


def test_c_step_loop_makes_its_calls_in_order_skips_unchanged_copies_and_reports_failures():
    """cosim_step.c on fake FMI functions (ctypes callbacks): the order of the calls,
    the version rule of copies, reads into row k+1 at t_{k+1} = t0 + (k+1) h, and
    which call failed and after how many steps."""
    import ctypes

    from cosim.native_loop import OP_COPY, OP_READ, OP_STEP, OP_TIME, StepOp, address, library

    log, fail_at = [], {}
    DO = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.c_double, ctypes.c_double, ctypes.c_int)
    IO = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.POINTER(ctypes.c_uint), ctypes.c_size_t,
                          ctypes.POINTER(ctypes.c_double))

    @DO
    def do_step(c, t, h, _):
        log.append(("step", c, round(t, 12)))
        return fail_at.get(("step", c, round(t, 12)), 0)

    @IO
    def get(c, vr, n, v):
        for i in range(n):
            v[i] = 100 * c + vr[i] + len(log)
        log.append(("get", c))
        return fail_at.get(("get", c, len(log)), 0)

    @IO
    def set_(c, vr, n, v):
        log.append(("set", c, tuple(v[i] for i in range(n))))
        return 0

    vr = (ctypes.c_uint * 2)(1, 2)
    buf = (ctypes.c_double * 2)()
    ver = [ctypes.c_int64(0), ctypes.c_int64(0)]
    last = ctypes.c_int64(-1)
    rows = np.full((6, 3), np.nan)
    ops = (StepOp * 5)(
        StepOp(kind=OP_STEP, fn_a=address(do_step), comp_a=1, version_a=ctypes.addressof(ver[0])),
        StepOp(kind=OP_COPY, fn_a=address(get), comp_a=1, fn_b=address(set_), comp_b=2,
               vr_a=ctypes.addressof(vr), vr_b=ctypes.addressof(vr), n=2, buf=ctypes.addressof(buf),
               version_a=ctypes.addressof(ver[0]), version_b=ctypes.addressof(ver[1]),
               last=ctypes.addressof(last)),
        # after k := k + 1: the same copy again (skipped: the source is unchanged), time, a read
        StepOp(kind=OP_COPY, fn_a=address(get), comp_a=1, fn_b=address(set_), comp_b=2,
               vr_a=ctypes.addressof(vr), vr_b=ctypes.addressof(vr), n=2, buf=ctypes.addressof(buf),
               version_a=ctypes.addressof(ver[0]), version_b=ctypes.addressof(ver[1]),
               last=ctypes.addressof(last)),
        StepOp(kind=OP_TIME, buf=rows.ctypes.data, stride=rows.strides[0], rows=6),
        StepOp(kind=OP_READ, fn_a=address(get), comp_a=2, vr_a=ctypes.addressof(vr), n=2,
               buf=rows.ctypes.data + 8, stride=rows.strides[0], rows=6))
    run = library()
    out = np.zeros(4, dtype=np.int64)
    run(ops, 5, 2, 0.5, 0.1, 0, 2, out.ctypes.data, None)
    assert list(out) == [2, -1, 0, 0]
    assert log == [("step", 1, 0.5), ("get", 1), ("set", 2, (102.0, 103.0)), ("get", 2),
                   ("step", 1, 0.6), ("get", 1), ("set", 2, (106.0, 107.0)), ("get", 2)]
    np.testing.assert_array_equal(rows[1:3, 0], [0.5 + 0.1, 0.5 + 2 * 0.1])   # t0 + (k+1) h
    np.testing.assert_array_equal(rows[1:3, 1:], [[204.0, 205.0], [208.0, 209.0]])
    assert np.isnan(rows[0]).all() and np.isnan(rows[3:]).all()
    assert ver[0].value == 2 and ver[1].value == 2 and last.value == 2
    assert [op.calls for op in ops] == [2, 4, 0, 0, 2]
    # a failing step: one step completed, operation 0, its first call, the status
    del log[:]
    fail_at[("step", 1, 0.9)] = 3
    run(ops, 5, 2, 0.5, 0.1, 3, 2, out.ctypes.data, None)
    assert list(out) == [1, 0, 0, 3]
    # a failing read after k := k + 1 (operation 4): zero steps completed
    del log[:]
    fail_at[("get", 2, 4)] = 2
    run(ops, 5, 2, 0.5, 0.1, 0, 1, out.ctypes.data, None)
    assert list(out) == [0, 4, 0, 2]
    # a step that would write past the table's last row stops before writing (status 3)
    del fail_at[("step", 1, 0.9)], fail_at[("get", 2, 4)]
    before = rows.copy()
    run(ops, 5, 2, 0.5, 0.1, 5, 1, out.ctypes.data, None)
    assert list(out) == [0, 3, 0, 3]
    np.testing.assert_array_equal(rows, before)
    # a watch: the read of row 2 (208, 209) trips limit 206; the block ends at the next
    # point k with (k - origin) % every == 0, here k = 3 (origin 0, every 3), and clears
    from cosim.native_loop import Watch
    rows[:] = np.nan
    del log[:]
    watch = Watch(limit=206.0, every=3, origin=0)
    run(ops, 5, 2, 0.5, 0.1, 0, 5, out.ctypes.data, ctypes.addressof(watch))
    assert list(out) == [3, -1, 0, 0] and watch.tripped == 0
    np.testing.assert_array_equal(rows[1:4, 1:], [[204.0, 205.0], [208.0, 209.0], [212.0, 213.0]])
    assert np.isnan(rows[4:]).all()
    watch = Watch(limit=1e9, every=3, origin=0)          # never tripped: every step runs
    run(ops, 5, 2, 0.5, 0.1, 0, 5, out.ctypes.data, ctypes.addressof(watch))
    assert list(out) == [5, -1, 0, 0]
    rows[:] = np.nan
    nan_get = IO(lambda c, vr, n, v: [v.__setitem__(i, math.nan) for i in range(n)] and 0)
    ops[4].fn_a = address(nan_get)                        # a NaN trips any limit
    watch = Watch(limit=math.inf, every=2, origin=1)
    run(ops, 5, 2, 0.5, 0.1, 0, 5, out.ctypes.data, ctypes.addressof(watch))
    assert list(out) == [1, -1, 0, 0]                      # k = 1: (1 - 1) % 2 == 0


def test_the_c_loop_and_its_ctypes_mirror_agree_by_name(monkeypatch):
    """cosim_step.c says what its compiler made of its structures (every field's offset by
    name, every size) and its constants; cosim/native_loop.py's ctypes structures and
    constants are the same, and a mirror that differs (a field moved, a field missing, a
    constant changed) is refused in one line naming it."""
    import ctypes

    from cosim import native_loop as N
    lib = N.step_library()
    c = N.c_layout(lib)
    assert c == N.python_layout() and list(c) == list(N.python_layout())
    assert {"nnhfc_op", "nnhfc_loop", "nnhfc_watch", "nnhfc_elements", "nnhfc_op.fmi3",
            "nnhfc_loop.src_fmi3", "OP_HOLD_SET", "STEP_EARLY"} <= set(c)
    assert c["nnhfc_op"] == 16 * 8 and c["nnhfc_watch.tripped"] == 24
    N.check_layout(lib)

    class Swapped(ctypes.Structure):
        c_name = "nnhfc_watch"
        _fields_ = [("every", ctypes.c_int64), ("limit", ctypes.c_double), ("origin", ctypes.c_int64),
                    ("tripped", ctypes.c_int64)]

    class Short(ctypes.Structure):
        c_name = "nnhfc_watch"
        _fields_ = [("limit", ctypes.c_double), ("every", ctypes.c_int64), ("origin", ctypes.c_int64)]

    for watch, message in ((Swapped, r"nnhfc_watch\.limit is 0 in C, 8 in Python"),
                           (Short, r"nnhfc_watch is 32 in C, 24 in Python")):
        monkeypatch.setattr(N, "STRUCTS", (N.StepOp, N.LoopSpec, watch, N.ElementsStruct))
        with pytest.raises(N.LayoutError, match=rf"^cosim_step\.c and cosim/native_loop\.py differ: {message}$"):
            N.check_layout(lib)
    monkeypatch.setattr(N, "STRUCTS", (N.StepOp, N.LoopSpec, N.Watch, N.ElementsStruct))
    monkeypatch.setitem(N.CONSTANTS, "STEP_EARLY", 1004)
    with pytest.raises(N.LayoutError, match=r"STEP_EARLY is 1003 in C, 1004 in Python$"):
        N.check_layout(lib)


def _fake_loop(A, b, u0, maxiter=20, tol=1e-10, mode=0):
    """An OP_LOOP on fake FMI functions: the tear inputs u (component 1, value
    references 0..n-1, starting at u0) feed sources that output g(u) = A u + b."""
    import ctypes

    from cosim.native_loop import OP_LOOP, LoopSpec, StepOp, address, library
    n = len(b)
    state = {"u": list(map(float, u0)), "sets": 0}
    IO = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_void_p, ctypes.POINTER(ctypes.c_uint), ctypes.c_size_t,
                          ctypes.POINTER(ctypes.c_double))

    def g(u):
        return [sum(A[j][k] * u[k] for k in range(n)) + b[j] for j in range(n)]

    @IO
    def set_(c, vr, m, v):
        state["u"][vr[0]] = v[0]
        state["sets"] += 1
        return 0

    @IO
    def get(c, vr, m, v):
        v[0] = state["u"][vr[0]]
        return 0

    @IO
    def src_get(c, vr, m, v):
        v[0] = g(state["u"])[vr[0]]
        return 0

    ptrs = ctypes.c_void_p * n
    version = ctypes.c_int64(0)
    keep = {"in_set": ptrs(*[address(set_)] * n), "in_get": ptrs(*[address(get)] * n),
            "in_comp": ptrs(*[1] * n), "in_vr": (ctypes.c_uint * n)(*range(n)),
            "src_get": ptrs(*[address(src_get)] * n), "src_comp": ptrs(*[2] * n),
            "src_vr": (ctypes.c_uint * n)(*range(n)),
            "bump": (ctypes.c_void_p * 1)(ctypes.addressof(version)),
            "work": (ctypes.c_double * (5 * n + n * n))(), "previous": (ctypes.c_double * n)()}
    spec = LoopSpec(n=n, mode=mode, maxiter=maxiter, tol=tol, fd_rel=1e-6, n_bump=1, n_chain=0)
    for name, arr in keep.items():
        setattr(spec, name, ctypes.addressof(arr))
    ops = (StepOp * 1)(StepOp(kind=OP_LOOP, buf=ctypes.addressof(spec)))
    out = np.zeros(4, dtype=np.int64)
    library()(ops, 1, 0, 0.0, 0.1, 0, 1, out.ctypes.data, None)
    return out, spec, state, g, version.value


def test_c_loop_newton_is_the_python_newton_to_the_last_bit():
    """cosim_step.c's Newton on a 2-variable affine loop ends where cosim.loops.newton
    ends, bit for bit (the same algorithm, operation for operation), at the
    solution of (I - A) u = b; and it fails as newton does: no convergence
    within maxiter, a singular Jacobian, named by status."""
    A, b, u0 = [[0.0, -2.0], [0.5, 0.3]], [1.0, 3.0], [0.25, -4.0]
    out, spec, state, g, version = _fake_loop(A, b, u0)
    assert list(out) == [1, -1, 0, 0]
    u_py, it = newton(lambda x: np.array(g(list(x))) - x, np.array(u0))
    assert spec.iterations == it
    assert state["u"] == list(u_py)                                     # bit for bit
    np.testing.assert_allclose(state["u"], np.linalg.solve(np.eye(2) - np.array(A), b), atol=1e-12)
    # maps: the first residual, per iteration n = 2 for the Jacobian and one residual
    # (the last, at the solution); each sets n inputs, bumps once
    maps = 1 + 3 * it
    assert it in (1, 2) and state["sets"] == 2 * maps and version == maps   # affine: 1 step + round-off
    # no convergence: maxiter 0 reports the first residual
    out, spec, _, _, _ = _fake_loop(A, b, u0, maxiter=0)
    assert list(out) == [0, 0, 0, 1000] and spec.last_it == 0
    r0 = np.max(np.abs(np.array(g(u0)) - u0))
    assert spec.residual == r0
    with pytest.raises(AlgebraicLoopError, match=rf"no convergence after 0 Newton iterations \(residual {r0:.3g}"):
        newton(lambda x: np.array(g(list(x))) - x, np.array(u0), maxiter=0)
    # singular: g(u) = u + b has a constant residual
    out, _, _, _, _ = _fake_loop([[1.0, 0.0], [0.0, 1.0]], b, u0)
    assert list(out) == [0, 0, 0, 1001]
    with pytest.raises(AlgebraicLoopError, match="singular Jacobian"):
        newton(lambda x: x + np.array(b) - x, np.array(u0))
    # a one-step delay applies g once, to the inputs' current values
    out, spec, state, _, version = _fake_loop(A, b, u0, mode=1)
    assert list(out) == [1, -1, 0, 0] and state["u"] == u0 and state["sets"] == 2 and version == 1
    assert spec.has_previous == 1 and spec.iterations == 0


# -- FMI 3.0 components ---------------------------------------------------------------------
def test_fmi3_dahlquist_is_forward_euler_and_the_same_as_fmi2(tools):
    """The FMI 3.0 Dahlquist (x' = -k x, internal Euler steps of 0.1 s) in the master: each
    value Euler's (1 - k dt)^n, the error at kT = 1 against exp(-1) halving with the step
    (first order), every value the FMI 2.0 Dahlquist's, bit for bit (the same C code
    behind another API), and the C loop's the Python loop's."""
    errors = []
    for k in (1.0, 0.5, 0.25):
        T = 1.0 / k
        res3, m = run([ref(tools, "Dahlquist", "fmi3")], [], 0.1, T, [("dahlquist", "k", k)])
        assert m.native_reason is None                 # the C loop, with FMI 3.0's signatures
        res_py, m_py = run([ref(tools, "Dahlquist", "fmi3")], [], 0.1, T, [("dahlquist", "k", k)], native=False)
        np.testing.assert_array_equal(res_py.data, res3.data)
        x, t = res3["dahlquist.x"], res3.time
        np.testing.assert_allclose(x, (1 - k * 0.1) ** np.arange(len(t)), rtol=1e-12)
        res2, _ = run([ref(tools, "Dahlquist")], [], 0.1, T, [("dahlquist", "k", k)])
        np.testing.assert_array_equal(res3.data, res2.data)
        errors.append(abs(x[-1] - math.exp(-1.0)))
    orders = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    assert np.all((orders > 0.9) & (orders < 1.1)), orders


def test_fmi3_feedthrough_between_fmi2_components(tools):
    """An FMI 2.0 VanDerPol -> FMI 3.0 Feedthrough -> FMI 2.0 Feedthrough: outputs follow
    inputs at the same communication point across the versions (ModelStructure of both),
    in the C loop and in the Python loop, to the bit."""
    comps = [ref(tools, "VanDerPol"), ref(tools, "Feedthrough", "fmi3", "a"), ref(tools, "Feedthrough", "fmi2", "b")]
    conns = [("vanderpol", "x0", "a", "Float64_continuous_input"),
             ("a", "Float64_continuous_output", "b", "Float64_continuous_input")]
    for algorithm in ("gauss-seidel", "jacobi"):
        res, m = run(comps, conns, 0.01, 1.0, algorithm=algorithm)
        assert m.loops == [] and m.native_reason is None
        np.testing.assert_array_equal(res["b.Float64_continuous_output"], res["vanderpol.x0"])
        np.testing.assert_array_equal(res["a.Float64_continuous_output"], res["vanderpol.x0"])
        assert np.ptp(res["vanderpol.x0"]) > 0.1
        res_py, _ = run(comps, conns, 0.01, 1.0, algorithm=algorithm, native=False)
        np.testing.assert_array_equal(res_py.data, res.data)     # the C loop's calls are the Python loop's


def test_fmi3_parameters_of_every_type_and_refusals(tools):
    """FMI 3.0 types set by name with their ranges (Int8 refuses 200, UInt8 refuses -1, Int32
    a fraction) and a Float32 connection refused, each in one line naming the variable."""
    ft = ref(tools, "Feedthrough", "fmi3", "ft")
    res, _ = run([ft], [], 0.1, 0.2, [("ft", "Float64_fixed_parameter", 2.5), ("ft", "Int32_input", "7"),
                                      ("ft", "Boolean_input", "true"), ("ft", "UInt64_input", 2 ** 63)])
    assert res["ft.Float64_continuous_output"][0] == 0.0
    for name, value, message in [("Int8_input", 200, "outside Int8's range"),
                                 ("UInt8_input", -1, "outside UInt8's range"),
                                 ("Int32_input", 1.5, "not an integer")]:
        with pytest.raises(MasterError, match=f"ft.{name} = {value!r}: {message}"):
            run([ft], [], 0.1, 0.2, [("ft", name, value)])
    with pytest.raises(MasterError, match="ft.Float32_continuous_output is Float32; only scalar Real"):
        Master([ft, ref(tools, "Feedthrough", "fmi3", "b")],
               [("ft", "Float32_continuous_output", "b", "Float32_continuous_input")], 0.1, 0.0, 1.0).run()


def test_an_fmi3_fmu_that_asks_to_terminate_stops_the_run_in_either_loop(tools):
    """The FMI 3.0 Stair counts the seconds and sets terminateSimulation when its counter
    reaches 10 (its model.c): fmi3DoStep returns fmi3OK with the flag, and the master stops
    there with one line, in the C loop and in the Python loop alike, after the same steps."""
    stair = ref(tools, "Stair", "fmi3")
    for native in (None, False):
        with pytest.raises(MasterError) as exc:
            run([stair], [], 0.5, 20.0, native=native)
        # counter = 1 + t reaches 10 at t = 9: in the step from 8.5 s
        assert str(exc.value) == ("stair: fmi3DoStep at t = 8.5: the FMU asks to terminate the "
                                  "simulation (lastSuccessfulTime = 9)"), native


def _elements(comp, **matrices):
    """``(comp, "A[i,j]", value)`` for every element of each named matrix (1-based, as the
    master names FMI 3.0 array elements)."""
    return [(comp, f"{name}[{i + 1},{j + 1}]", float(M[i, j])) for name, M in matrices.items()
            for i in range(M.shape[0]) for j in range(M.shape[1])]


def _euler_1ms(x, rate, h=0.1):
    """``x`` after one communication step ``h`` of the StateSpace FMU: forward Euler at its
    internal step of 1 ms, with ``rate(x)`` (the inputs held)."""
    for _ in range(int(round(h / 1e-3))):
        x = x + 1e-3 * rate(x)
    return x


def test_fmi3_state_space_through_the_array_elements(tools):
    """The FMI 3.0 StateSpace (x' = A x + B u, y = C x + D u, 3 x 3 arrays) with every element
    of A, B, C, D and u set by its name (``A[2,1]``, ``u[3]``) and y read element by element:
    y(t_k) = C x_k + D u with x_k forward Euler from 0 at the FMU's internal step of 1 ms (10 ms
    would be off by 1.5e-3 at t = 0.1 s), in the C loop and in the Python loop, equal to the bit."""
    A = np.array([[-1.0, 0.5, 0.0], [-0.25, -2.0, 0.1], [0.0, 0.3, -0.5]])
    B = np.array([[1.0, 0.0, 0.2], [0.0, 0.5, 0.0], [0.1, 0.0, 1.0]])
    C = np.array([[1.0, 2.0, 0.0], [0.0, 1.0, 0.0], [0.5, 0.0, 3.0]])
    D = np.array([[0.0, 0.1, 0.0], [0.0, 0.0, 0.0], [0.2, 0.0, 0.4]])
    u = np.array([0.3, 2.0, -1.0])
    pars = _elements("ss", A=A, B=B, C=C, D=D) + [("ss", f"u[{i + 1}]", float(u[i])) for i in range(3)]
    x, expected = np.zeros(3), []
    for _k in range(6):
        expected.append(C @ x + D @ u)
        x = _euler_1ms(x, lambda x: A @ x + B @ u)
    results = []
    for native in (True, False):
        res, m = run([ref(tools, "StateSpace", "fmi3", "ss")], [], 0.1, 0.5, pars, native=native)
        assert (m.native_reason is None) == native
        y = np.column_stack([res[f"ss.y[{i}]"] for i in (1, 2, 3)])
        np.testing.assert_allclose(y, np.array(expected), rtol=1e-12, atol=1e-14)
        results.append(res.data)
    np.testing.assert_array_equal(results[0], results[1])


def test_the_master_helpers_convert_and_refuse_by_the_standard():
    """Statuses by name, the fmi2 status check, what FMI 2.0 lets a master set, and the
    conversions of a value for each type with their ranges (32-bit fmi2Integer, FMI 3.0's
    Int8..UInt64) at the boundaries."""
    from types import SimpleNamespace as NS

    from cosim import master as M
    assert [M._label(s) for s in range(6)] == ["OK", "WARNING", "DISCARD", "ERROR", "FATAL", "PENDING"]
    assert M._label(6) == 6 and M._label(-1) == -1
    comp = NS(name="plant")
    M._ok(0, comp, "fmi2DoStep")
    M._ok(1, comp, "fmi2DoStep")
    with pytest.raises(M.CallFailed, match=r"^plant: fmi2DoStep returned 2$") as info:
        M._ok(2, comp, "fmi2DoStep")
    assert (info.value.comp, info.value.function, info.value.status) == (comp, "fmi2DoStep", 2)
    v = lambda var, cau, ini=None: M._settable(NS(variability=var, causality=cau, initial=ini))  # noqa: E731
    assert v("fixed", "parameter") and v("tunable", "parameter") and v("continuous", "input")
    assert v("continuous", "local", "exact") and v("continuous", "output", "approx")
    assert not v("constant", "parameter") and not v("constant", "output", "exact")
    assert not v("continuous", "output", "calculated") and not v("continuous", "local")
    assert [M._integer(x) for x in (3, True, "4", "5.0", 6.0, -2 ** 31, 2 ** 31 - 1)] == \
        [3, 1, 4, 5, 6, -2 ** 31, 2 ** 31 - 1]
    with pytest.raises(ValueError, match=r"^not an integer: 2\.5$"):
        M._integer(2.5)
    with pytest.raises(ValueError, match=r"^not an integer: '1e-3'$"):
        M._integer("1e-3")
    for bad in (2 ** 31, -2 ** 31 - 1):
        with pytest.raises(ValueError, match=rf"^outside fmi2Integer's range \[-2\^31, 2\^31\): {bad}$"):
            M._integer(bad)
    assert [M._boolean(x) for x in (True, False, "yes", "off", 1, "0")] == [True, False, True, False, True, False]
    assert type(M._boolean(1)) is bool
    with pytest.raises(ValueError, match=r"^expected a Boolean, got 'maybe'$"):
        M._boolean("maybe")
    # the engine's Boolean words are the core's (which it does not import)
    from plant_models.parameters import ParameterError, parse_value
    for word in list(M.BOOLEAN_WORDS) + [" TRUE ", "Off", "2", "maybe", ""]:
        try:
            core = parse_value(word, "boolean")
        except ParameterError as exc:
            with pytest.raises(ValueError) as mine:
                M._boolean(word)
            assert str(mine.value) == str(exc)
        else:
            assert M._boolean(word) is core
    assert M._signed(8)(-128) == -128 and M._signed(8)(127) == 127 and M._unsigned(8)(255) == 255
    assert M._signed(64)(-2 ** 63) == -2 ** 63 and M._unsigned(64)(2 ** 64 - 1) == 2 ** 64 - 1
    assert M._unsigned(16)(0) == 0
    for conv, bad, text in ((M._signed(8), 128, r"outside Int8's range \[-2\^7, 2\^7\): 128"),
                            (M._signed(8), -129, r"outside Int8's range \[-2\^7, 2\^7\): -129"),
                            (M._unsigned(8), 256, r"outside UInt8's range \[0, 2\^8\): 256"),
                            (M._unsigned(32), -1, r"outside UInt32's range \[0, 2\^32\): -1")):
        with pytest.raises(ValueError, match=rf"^{text}$"):
            conv(bad)
    assert M._SETTERS3["Enumeration"][0] == "Int64" and M._SETTERS["Enumeration"][0] == "Integer"
    # Dimensions: a start, or the structural parameter's start
    assert M._dimension(NS(start=4, variable=None)) == 4
    assert M._dimension(NS(start=None, variable=NS(start="3"))) == 3
    with pytest.raises(M.MasterError, match=r"^a Dimension without start or structural parameter"):
        M._dimension(NS(start=None, variable=None))


def test_named_variables_name_fmi3_elements_and_leave_fmi2_alone(tools):
    from fmpy import read_model_description

    from cosim.master import named_variables
    md3 = read_model_description(str(tools / "reference-fmus" / "fmi3" / "StateSpace.fmu"))
    names = list(named_variables(md3))
    assert names[:4] == ["time", "m", "n", "r"]
    assert names[4:7] == ["A[1,1]", "A[1,2]", "A[1,3]"] and "A[3,3]" in names and "A" not in names
    assert [n for n in names if n.startswith("u[")] == ["u[1]", "u[2]", "u[3]"]
    assert len([n for n in names if "[" in n]) == 4 * 9 + 5 * 3      # A..D, then x0, u, y, x, der(x)
    md2 = read_model_description(str(tools / "reference-fmus" / "fmi2" / "Dahlquist.fmu"))
    assert list(named_variables(md2)) == [v.name for v in md2.modelVariables]
    md3s = read_model_description(str(tools / "reference-fmus" / "fmi3" / "Dahlquist.fmu"))
    assert list(named_variables(md3s)) == [v.name for v in md3s.modelVariables]   # no arrays


def test_a_component_knows_its_inputs_outputs_and_their_dependencies(tools):
    """FMUComponent's inputs, outputs and output -> input dependencies against the
    ModelStructure read here with ElementTree (FMI 2.0: 1-based indices of the variables)."""
    import xml.etree.ElementTree as ET
    import zipfile

    from cosim.master import EXTRACTIONS, FMUComponent
    path = tools / "reference-fmus" / "fmi2" / "Feedthrough.fmu"
    with zipfile.ZipFile(path) as z:
        root = ET.fromstring(z.read("modelDescription.xml"))
    svs = root.find("ModelVariables").findall("ScalarVariable")
    names = [sv.get("name") for sv in svs]
    expected = {names[int(u.get("index")) - 1]: {names[int(i) - 1] for i in u.get("dependencies").split()}
                for u in root.find("ModelStructure").find("Outputs")}
    comp = FMUComponent("ft", str(path))
    try:
        assert comp.inputs == [sv.get("name") for sv in svs if sv.get("causality") == "input"]
        assert comp.outputs == [sv.get("name") for sv in svs if sv.get("causality") == "output"]
        assert comp.depends == expected and len(expected) == 6
        assert not comp.fmi3 and comp.elements is None and not comp.fmi3_values
        assert comp.function("GetReal") == "fmi2GetReal"
    finally:
        comp.free()
    comp3 = FMUComponent("ft3", str(tools / "reference-fmus" / "fmi3" / "Feedthrough.fmu"))
    try:
        assert comp3.fmi3 and comp3.elements is None and comp3.fmi3_values     # scalars only
        assert comp3.function("GetReal") == "fmi3GetFloat64" and comp3.function("DoStep") == "fmi3DoStep"
        assert comp3.depends["Int8_output"] == {"Int8_input"}
    finally:
        comp3.free()
    comp_ss = FMUComponent("ss", str(tools / "reference-fmus" / "fmi3" / "StateSpace.fmu"))
    try:      # arrays: reached through the element table, with FMI 2.0's signature
        assert comp_ss.elements is not None and not comp_ss.fmi3_values
        assert comp_ss.depends["y[2]"] == {"u[1]", "u[2]", "u[3]"}
    finally:
        comp_ss.free()
    assert EXTRACTIONS.folders() == []


def test_component_refusals_name_the_fmu_and_the_connector(tools, tmp_path):
    import zipfile

    from cosim.master import EXTRACTIONS, FMUComponent
    bad = tmp_path / "notes.fmu"
    bad.write_text("not a zip")
    with pytest.raises(MasterError, match=r"^c: notes\.fmu is not a readable FMU \(BadZipFile: "):
        FMUComponent("c", str(bad))
    dq = str(tools / "reference-fmus" / "fmi2" / "Dahlquist.fmu")
    with pytest.raises(MasterError, match=r"^d: the SSD's connector 'q' \(input\) is no variable of Dahlquist\.fmu$"):
        FMUComponent("d", dq, {"q": "input"})
    for kind, has in (("input", "output"), ("parameter", "output"), ("calculatedParameter", "output"),
                      ("output", "parameter")):
        name = "x" if has == "output" else "k"
        with pytest.raises(MasterError, match=rf"^d: the SSD declares '{name}' {kind}, but Dahlquist\.fmu has it {has}$"):
            FMUComponent("d", dq, {name: kind})
    FMUComponent("d", dq, {"x": "output", "k": "parameter", "der(x)": "inout"}).free()   # other kinds: unchecked
    nobin = tmp_path / "Dahlquist.fmu"          # the model description without its binaries
    with zipfile.ZipFile(dq) as src, zipfile.ZipFile(nobin, "w") as dst:
        for item in src.infolist():
            if not item.filename.startswith("binaries/"):
                dst.writestr(item, src.read(item))
    with pytest.raises(MasterError, match=r"^d: cannot load Dahlquist\.fmu's binary \("):
        FMUComponent("d", str(nobin))
    assert EXTRACTIONS.folders() == []               # nothing left extracted by the refusals


@pytest.mark.parametrize("cache", ["on", "off"])
def test_one_extraction_per_fmu_for_all_its_instances(tools, tmp_path, monkeypatch, cache):
    """Two instances of one FMU share its extracted folder, and a folder removed behind the
    master's back is extracted again. With the extraction cache (the default) the folder is
    the cache's, and stays after the last instance; without it, a temporary folder goes
    with the last instance."""
    import os
    import shutil
    import zipfile

    from fmpy import platform

    from cosim.master import EXTRACTIONS, FMUComponent
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "cache"))
    monkeypatch.setenv("NNHFC_EXTRACTION_CACHE", "1" if cache == "on" else "0")
    dq = str(tools / "reference-fmus" / "fmi2" / "Dahlquist.fmu")
    a, b = FMUComponent("a", dq), FMUComponent("b", dq)
    assert a.unzip == b.unzip and os.path.isdir(a.unzip) and EXTRACTIONS.folders() == [a.unzip]
    if cache == "on":
        assert Path(a.unzip).parent == (tmp_path / "cache" / "nnhfc" / "extracted").resolve()
    else:
        assert os.path.basename(a.unzip).startswith("nnhfc_fmu_")
    a.free()
    assert os.path.isdir(b.unzip)
    b.free()
    assert os.path.exists(b.unzip) == (cache == "on") and EXTRACTIONS.folders() == []
    EXTRACTIONS.release(dq)                           # a release too many: nothing happens
    folder = EXTRACTIONS.acquire(dq)
    shutil.rmtree(folder)
    again = EXTRACTIONS.acquire(dq)
    assert os.path.isfile(os.path.join(again, "modelDescription.xml"))
    wanted = {n for n in zipfile.ZipFile(dq).namelist() if not n.endswith("/") and (
        n == "modelDescription.xml" or n.startswith(("resources/", f"binaries/{platform}/")))}
    have = {os.path.relpath(os.path.join(d, f), again).replace(os.sep, "/")
            for d, _, files in os.walk(again) for f in files} - {".complete"}
    assert have == wanted and any(n.startswith("sources/") for n in zipfile.ZipFile(dq).namelist())
    EXTRACTIONS.release(dq)
    assert os.path.isdir(again)                       # still held by the second acquire
    EXTRACTIONS.release(dq)
    assert os.path.exists(again) == (cache == "on") and EXTRACTIONS.folders() == []


def test_set_value_refuses_in_one_line_naming_the_value(tools):
    from cosim.master import FMUComponent
    ft = FMUComponent("ft", str(tools / "reference-fmus" / "fmi2" / "Feedthrough.fmu"))
    try:
        ft.instantiate()
        ft.setup_experiment(0.0, 1.0)
        ft.enter_initialization_mode()
        for name, value, text in (
                ("nothing", 1.0, "ft has no variable 'nothing'"),
                ("Float64_continuous_output", 1.0, "ft.Float64_continuous_output = 1.0: cannot be set, "
                                                   "it is an output variable (initial calculated)"),
                ("Int32_input", 2.5, "ft.Int32_input = 2.5: not an integer: 2.5"),
                ("Int32_input", 2 ** 31, "ft.Int32_input = 2147483648: outside fmi2Integer's range"),
                ("Boolean_input", "maybe", "ft.Boolean_input = 'maybe': ")):
            with pytest.raises(MasterError) as info:
                ft.set_value(name, value)
            assert str(info.value).startswith(text), str(info.value)
        v0 = ft.version
        ft.set_value("Int32_input", "7")
        ft.set_value("Boolean_input", "yes")
        ft.set_value("Enumeration_input", 2.0)
        assert ft.version == v0 + 3
        assert ft.fmu.getInteger([ft.vr("Int32_input")]) == [7]
        assert ft.fmu.getBoolean([ft.vr("Boolean_input")]) == [True]
        assert ft.fmu.getInteger([ft.vr("Enumeration_input")]) == [2]
    finally:
        ft.free()


def test_an_unindexed_name_sets_every_element(tools):
    """``u`` for the FMI 3.0 StateSpace's u[1..3]: y(0) = D u with x(0) = 0, D its default I."""
    res, _ = run([ref(tools, "StateSpace", "fmi3", "ss")], [], 0.1, 0.1, [("ss", "u", 2.5)])
    np.testing.assert_array_equal([res[f"ss.y[{i}]"][0] for i in (1, 2, 3)], [2.5, 2.5, 2.5])
    with pytest.raises(MasterError, match=r"^ss has no variable 'v'$"):
        run([ref(tools, "StateSpace", "fmi3", "ss")], [], 0.1, 0.1, [("ss", "v", 2.5)])


def test_an_algebraic_loop_through_fmi3_array_elements_is_solved_at_each_point(tools):
    """VanDerPol.x0 -> ss.u[1] and ss.y[2] -> ss.u[2], with D[2,1] = 1, D[2,2] = 1/2 (C = A =
    B = I): y2 = x2 + u1 + u2/2 = u2 is the loop u2 = 2 (x2 + u1), solved at every
    communication point. x is forward Euler at the FMU's 1 ms with u held over each step,
    written here. To 1e-9 relative: ten times the master's Newton tolerance (1e-10; measured
    7.6e-11). One Newton iteration a point (the loop is affine), in both loops, equal to the bit."""
    comps = [ref(tools, "VanDerPol", as_name="vdp"), ref(tools, "StateSpace", "fmi3", "ss")]
    conns = [("vdp", "x0", "ss", "u[1]"), ("ss", "y[2]", "ss", "u[2]")]
    D = np.array([[0.0, 0.0, 0.0], [1.0, 0.5, 0.0], [0.0, 0.0, 1.0]])
    pars = _elements("ss", D=D)
    data = []
    for native in (True, False):
        res, m = run(comps, conns, 0.1, 0.5, pars, native=native)
        assert [(loop.name, loop.tear_comps) for loop in m.loops] == [("ss.u[2]", ["ss"])]
        assert m.newton_iterations == len(res.time)
        x, expected = np.zeros(3), []
        for u1 in res["vdp.x0"]:
            u = np.array([u1, 2 * (x[1] + u1), 0.0])
            expected.append(u[1])
            x = _euler_1ms(x, lambda x: x + u)
        np.testing.assert_allclose(res["ss.y[2]"], expected, rtol=1e-9)
        assert res["ss.y[2]"][0] == pytest.approx(2 * res["vdp.x0"][0], rel=1e-10)
        data.append(res.data)
    np.testing.assert_array_equal(data[0], data[1])
    # broken by a one-step delay instead: u2 lags, and the answer is another one
    res_d, m_d = run(comps, conns, 0.1, 0.5, pars, loops="delay")
    assert np.max(np.abs(res_d["ss.y[2]"] - np.array(expected))) > 0.1


@pytest.mark.parametrize("build, fmus", [("dist", ("NNHybridController.fmu", "ConstrainedArm.fmu")),
                                         ("dist3", ("NNHybridController.fmu", "ConstrainedArm.fmu"))])
def test_instances_after_the_first_bind_what_fmpy_binds(build, fmus, request):
    """The second and later instances of an fmpy class take their C functions' signatures
    from the first one's: each function the same symbol, argument names, argument types
    and result type as fmpy's own binding of the same library gives, FMI 2.0 and 3.0."""
    from fmpy.fmi2 import FMU2Slave
    from fmpy.fmi3 import FMU3Slave

    from cosim.master import FMUComponent, read_description
    folder = request.getfixturevalue(build)
    for fmu in fmus + fmus:                     # the first instance pays, the later ones replay
        comp = FMUComponent("x", str(folder / fmu))
        try:
            description = read_description(str(folder / fmu))
            own = (FMU3Slave if comp.fmi3 else FMU2Slave)(
                guid=description.guid, unzipDirectory=comp.unzip,
                modelIdentifier=description.coSimulation.modelIdentifier)
            assert type(comp.fmu).__name__ == type(own).__name__ and isinstance(comp.fmu, type(own))
            assert comp.fmu._functions.keys() == own._functions.keys() and len(own._functions) > 25
            for name, f in own._functions.items():
                g = comp.fmu._functions[name]
                assert (g.__name__, g.argnames, g.argtypes, g.restype) == (f.__name__, f.argnames, f.argtypes,
                                                                             f.restype), name
            own.freeLibrary()
        finally:
            comp.free()
