"""The whole system through the project's master, libcosim and OMSimulator.

Tolerance between masters: Gauss-Seidel (ours: plant first, then the
controller sees q(t_{k+1})) and Jacobi (libcosim, OMSimulator: the controller
steps with q(t_k)) differ by a one-step shift of the measurement the
controller integrates its weights with, so their q trajectories differ by
about h * max|dq| (here 1e-3 * 0.5 rad/s = 5e-4 rad); the tests allow twice
that, 2 h max|dq|, computed from the run itself.
"""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from cosim.master import MasterError
from cosim.results import Results
from experiments.reference import simulate_reference
from experiments.runs import run_system
from experiments.scenarios import make_scenario
from experiments.summary import robot_view, summary
from ssp.package import SSP_NAME
from tests.conftest import bare_env


@pytest.fixture(scope="module")
def ssp(dist):
    return dist / SSP_NAME


def cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "nnhfc.cli", *args], capture_output=True, text=True,
                          cwd=cwd)


@pytest.mark.slow
def test_nnhfc_run_reproduces_the_default_scenario(ssp, tmp_path):
    out, js = tmp_path / "run.csv", tmp_path / "run.json"
    r = cli("run", str(ssp), "--out", str(out), "--json", str(js), "--quiet")
    assert r.returncode == 0, r.stderr
    assert "loops: none, steps in C" in r.stdout
    figs = json.loads(js.read_text())
    # it follows the monolithic reference of the same (sensor) system: q1 within the
    # coupling error of one step, 2 h max|dq[1]|
    res = robot_view(Results.from_csv(out))
    ref = simulate_reference(make_scenario("default"), output_interval=1e-3)
    ref_figs = summary(ref)
    h = 1e-3
    dev = np.max(np.abs(res["q[1]"] - ref["q[1]"]))
    assert dev < 2 * h * np.max(np.abs(ref["dq[1]"]))
    # and so do its figures: e = q1d - q1 with the same q1d, so |max|e| - max|e_ref|| and
    # |rms e - rms e_ref| are at most max|q1 - q1_ref| over the window (exact inequalities);
    # the old test asked only max|e| < 5e-3 of a 3.4e-3
    w = res.time >= 10.0
    dev_w = np.max(np.abs(res["q[1]"][w] - ref["q[1]"][w]))
    assert abs(figs["max_abs_e"] - ref_figs["max_abs_e"]) <= dev_w + 1e-12
    assert abs(figs["rms_e"] - ref_figs["rms_e"]) <= dev_w + 1e-12
    # the force: |rms x - rms y| <= rms(x - y) (the triangle inequality of the rms norm)
    lam_dev = np.sqrt(np.mean((res["lambda_true[1]"][w] - ref["lambda_true[1]"][w]) ** 2))
    assert abs(figs["rms_lambda_err"] - ref_figs["rms_lambda_err"]) <= lam_dev + 1e-12
    # point by point, lambda follows the reference's to the O(h) coupling error: rms 0.0226 N
    # measured at 1 ms (0.0113 at 0.5 ms, 0.0452 at 2 ms: first order); held below 0.03 N
    assert lam_dev < 0.03


@pytest.mark.slow
@pytest.mark.parametrize("settings, expected", [({}, 0.92), ({"ctrl.Kf": "0"}, 10.2)])
def test_ideal_sensing_loop_solved_reproduces_the_force_figures(ssp, settings, expected):
    """IdealSensing sets K_f = 10 by a system-level binding; --set overrides it."""
    res, master = run_system(ssp, "IdealSensing", settings)
    assert [sorted(lp["tear"]) for lp in master.loops] == [[("ctrl", "lambda[1]")]]
    figs = summary(robot_view(res))
    assert figs["rms_lambda_err"] == pytest.approx(expected, rel=0.10)
    assert figs["max_abs_e"] < 5e-3


def test_delay_broken_loop_diverges_and_the_command_says_so(ssp, tmp_path):
    r = cli("run", str(ssp), "--variant", "IdealSensing", "--loops", "delay", "--set", "ctrl.Kf=2",
            "--stop", "1", "--quiet", "--out", str(tmp_path / "x.csv"))
    assert r.returncode == 1
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("nnhfc: error: diverged at t = 0.0"), r.stderr
    # the same loop solved runs
    res, _ = run_system(ssp, "IdealSensing", {"ctrl.Kf": "2"}, stop=0.1)
    assert np.all(np.isfinite(res.data))


def test_unsolvable_loop_is_reported(ssp):
    with pytest.raises(MasterError, match=r"algebraic loop \[ctrl.lambda\[1\], plant.tau\[1\], "
                                          r"plant.tau\[2\]\] at t = 0: no convergence after 0"):
        run_system(ssp, "IdealSensing", stop=0.01, maxiter=0)


def test_bad_set_and_bad_file_exit_nonzero_with_one_line(ssp, tmp_path):
    for args, msg in ((["--set", "ctrl.Kv=-1"], "Kv = -1.0: must be > 0"),
                      (["--set", "robot.Kv=1"], "names are COMPONENT.NAME"),
                      (["--set", "ctrl.Kq=1"], "ctrl has no variable 'Kq'"),
                      (["--variant", "Nope"], "has no variant 'Nope'"),
                      (["--step", "0"], "--step 0.0: must be > 0")):
        r = cli("run", str(ssp), "--stop", "0.01", "--quiet", "--out", str(tmp_path / "x.csv"), *args)
        lines = r.stderr.strip().splitlines()
        assert r.returncode == 1 and len(lines) == 1 and msg in lines[0], (args, r.stderr)
    r = cli("run", str(tmp_path / "none.ssp"))
    assert r.returncode == 1 and "no such file" in r.stderr



@pytest.mark.parametrize("setting, message", [
    (("ctrl.N_h", "3"), "ctrl.N_h = '3': cannot be set, it is a constant (10)"),
    (("ctrl.tau", "1"), "ctrl.tau[1] = '1': cannot be set, it is an output variable (initial calculated)"),
    (("ctrl.weight_seed", "1.5"), "ctrl.weight_seed = '1.5': not an integer: '1.5'"),
    # 2^31 would wrap to -2^31 in ctypes' c_int and run with that seed
    (("ctrl.weight_seed", str(2**31)), "ctrl.weight_seed = '2147483648': outside fmi2Integer's range"),
    (("ctrl.weight_seed", "-1"), "ctrl.weight_seed = -1: must be >= 0"),
    (("ctrl.learning", "maybe"), "ctrl.learning = 'maybe': expected a Boolean, got 'maybe'"),
])
def test_settings_that_cannot_be_applied_are_refused_in_one_line(ssp, setting, message):
    with pytest.raises(MasterError) as err:
        run_system(ssp, settings=dict([setting]), stop=0.01)
    text = str(err.value)
    assert message in text and "\n" not in text


def test_an_fmu_refusing_a_set_call_is_reported_with_its_message(ssp, monkeypatch):
    """fmpy raises on a status above Warning; the master names the variable, the
    value, the call and the FMU's logged message instead of letting it through."""
    from fmpy.fmi1 import FMICallException

    from cosim.master import FMUComponent

    real = FMUComponent.instantiate

    def instantiate(self):
        real(self)
        if self.name == "ctrl":
            set_real, kf = self.fmu.setReal, self.vr("Kf")

            def refuse_kf(vrs, values):
                if list(vrs) != [kf] or list(values) != [3.0]:      # the SSP binds Kf = 2 first
                    return set_real(vrs, values)
                self.messages.append((3, "ctrl: Kf cannot be set now"))
                raise FMICallException(function="fmi2SetReal", status=3)
            self.fmu.setReal = refuse_kf

    monkeypatch.setattr(FMUComponent, "instantiate", instantiate)
    with pytest.raises(MasterError, match=r"^ctrl\.Kf = '3': fmi2SetReal failed \(ERROR\): "
                                          r"ctrl: Kf cannot be set now$"):
        run_system(ssp, settings={"ctrl.Kf": "3"}, stop=0.01)


def test_output_files_are_checked_before_the_run(ssp, tmp_path):
    for args, msg in ((["--out", str(tmp_path / "no" / "x.csv")], f"--out {tmp_path / 'no' / 'x.csv'}: no folder"),
                      (["--json", str(tmp_path)], f"--json {tmp_path}: is a folder, not a file")):
        r = cli("run", str(ssp), "--stop", "0.01", "--quiet", "--out", str(tmp_path / "x.csv"), *args)
        lines = r.stderr.strip().splitlines()
        assert r.returncode == 1 and len(lines) == 1 and msg in lines[0], (args, r.stderr)
        assert "run: system" not in r.stdout          # refused before co-simulating


def test_orderings_and_extrapolation_agree_to_order_h(ssp):
    T = 1.0
    gs, m = run_system(ssp, stop=T)
    jac, _ = run_system(ssp, stop=T, algorithm="jacobi")
    lin, _ = run_system(ssp, stop=T, extrapolation="linear")
    q, tol = gs["plant.q[1]"], 2 * m.h * np.max(np.abs(gs["plant.dq[1]"]))
    for other in (jac, lin):
        d = np.max(np.abs(other["plant.q[1]"] - q))
        assert 0 < d < tol
    np.testing.assert_allclose(gs.time, np.arange(len(gs.time)) * 1e-3, rtol=0, atol=1e-15)


@pytest.mark.slow
def test_default_ssp_runs_unchanged_in_libcosim(ssp):
    pytest.importorskip("libcosimpy")
    from libcosimpy.CosimEnums import CosimVariableType
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimObserver import CosimObserver
    T = 5.0
    ex = CosimExecution.from_ssp_file(str(ssp), step_size=1_000_000)      # 1 ms in ns
    obs = CosimObserver.create_time_series()
    ex.add_observer(obs)
    pi = ex.slave_index_from_instance_name("plant")
    refs = {(v.name.decode() if isinstance(v.name, bytes) else v.name): v.reference
            for v in ex.slave_variables(pi)}
    obs.start_time_series(pi, refs["q[1]"], CosimVariableType.REAL)
    assert ex.simulate_until(int(T * 1e9))
    times, steps, values = obs.time_series_real_samples(pi, refs["q[1]"], from_step=0,
                                                        sample_count=int(T * 1000) + 1)
    q_lc = np.array(values)
    t_lc = np.array(times) * 1e-9
    ours, m = run_system(ssp, stop=T)
    q = np.interp(t_lc, ours.time, ours["plant.q[1]"])
    tol = 2 * m.h * np.max(np.abs(ours["plant.dq[1]"]))
    assert len(q_lc) > 4000 and t_lc[-1] > T - 2e-3
    assert np.max(np.abs(q_lc - q)) < tol


@pytest.mark.slow
def test_default_ssp_runs_unchanged_in_omsimulator(ssp, tools, tmp_path):
    pytest.importorskip("lxml")
    T = 5.0
    script = f"""
import sys
sys.path.insert(0, {str(tools / 'omsimulator' / 'lib' / 'x86_64-linux-gnu')!r})
from OMSimulator import SSP, CRef
model = SSP({str(ssp)!r})
sim = model.instantiate()
sim.setResultFile({str(tmp_path / 'oms.csv')!r}); sim.setStopTime({T}); sim.setFixedStepSize(1e-3)
sim.initialize(); sim.simulate()
print("W_norm", sim.getValue(CRef("default", "ctrl", "W_norm")))
sim.terminate(); sim.delete()
"""
    env = bare_env()
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, env=env,
                       cwd=tmp_path, timeout=900)
    assert r.returncode == 0, r.stderr[-3000:]
    rows = (tmp_path / "oms.csv").read_text().splitlines()
    header = [h.strip('"') for h in rows[0].split(",")]
    data = np.array([[float(v) for v in row.split(",")] for row in rows[1:]])
    t, q_oms = data[:, 0], data[:, header.index("default.plant.q[1]")]
    ours, m = run_system(ssp, stop=T)
    q = np.interp(t, ours.time, ours["plant.q[1]"])
    tol = 2 * m.h * np.max(np.abs(ours["plant.dq[1]"]))
    assert t[-1] == pytest.approx(T)
    assert np.max(np.abs(q_oms - q)) < tol


@pytest.mark.slow
def test_default_ssp_runs_in_omsimulators_command_line_with_nothing_preloaded(ssp, tools, tmp_path):
    """OMSimulator's command line, a C++ host with no Python: the FMUs' binary finds
    and loads one itself (no LD_PRELOAD, no PYTHONPATH). Over 5 s its q1 agrees
    with the project's master within 2 h max|dq[1]| (the two masters' coupling
    differs by at most a step of the fastest signal)."""
    T = 5.0
    r = subprocess.run([str(tools / "omsimulator" / "bin" / "OMSimulator"), f"--stopTime={T}",
                        "--resultFile=oms.csv", str(ssp)], capture_output=True, text=True,
                       env=bare_env(), cwd=tmp_path, timeout=900)
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    assert "warning:" not in r.stdout + r.stderr           # "Wrong/deprecated content" no more
    rows = (tmp_path / "oms.csv").read_text().splitlines()
    header = [h.strip('"') for h in rows[0].split(",")]
    data = np.array([[float(v) for v in row.split(",")] for row in rows[1:]])
    column = next(i for i, h in enumerate(header) if h.endswith("default.plant.q[1]"))   # system-qualified
    t, q_oms = data[:, 0], data[:, column]
    ours, m = run_system(ssp, stop=T)
    q = np.interp(t, ours.time, ours["plant.q[1]"])
    tol = 2 * m.h * np.max(np.abs(ours["plant.dq[1]"]))
    assert t[-1] == pytest.approx(T)
    assert np.max(np.abs(q_oms - q)) < tol


def test_the_c_and_python_loops_write_the_same_csv_over_the_whole_scenario(ssp, tmp_path):
    """The README's claim: over the default 20 s, `nnhfc run`'s CSV is the same file, byte
    for byte, whether the steps run in C or in Python."""
    paths = []
    for native in (True, False):
        res, m = run_system(ssp, native=native)
        assert (m.native_reason is None) == native and res.time[-1] == pytest.approx(20.0)
        paths.append(tmp_path / f"run_{native}.csv")
        res.to_csv(paths[-1])
    assert paths[0].read_bytes() == paths[1].read_bytes()
    assert paths[0].stat().st_size > 1_000_000


def test_runs_leave_no_extracted_archive_behind(ssp):
    import glob
    import tempfile
    pattern = os.path.join(tempfile.gettempdir(), "nnhfc_ssp_*")
    before = set(glob.glob(pattern))
    run_system(ssp, stop=0.01)
    with pytest.raises(MasterError):
        run_system(ssp, "IdealSensing", stop=0.01, maxiter=0)
    assert set(glob.glob(pattern)) == before


@pytest.mark.parametrize("native", [True, False], ids=["C loop", "Python loop"])
def test_each_step_copies_each_changed_output_once(ssp, monkeypatch, native):
    """Gauss-Seidel, plant first: after the plant steps its outputs go to the controller;
    the exchange at t_{k+1} then copies only the controller's torque (the plant's
    outputs are unchanged since): two copies per step. The recorder has each FMU
    read once per point, straight into its table, and the fixed lambda_d once per run.
    The C loop counts its own FMI calls; the Python loop's are counted here."""
    from cosim import master as M
    counts = {"copies": 0, "reads": 0, "fixed": 0}
    call, read_taps, read = M.Transfer.__call__, M.Master._read_taps, M.RealPort.read

    def counted_call(self):
        counts["copies"] += self._last.value != self.src._version.value
        return call(self)

    def counted_read_taps(self):
        counts["reads"] += len(self._taps)
        return read_taps(self)

    def counted_read(self):                 # reads of a transfer's port are its copies
        counts["fixed"] += not any(self is t.port for t in transfers)
        return read(self)

    monkeypatch.setattr(M.Transfer, "__call__", counted_call)
    monkeypatch.setattr(M.Master, "_read_taps", counted_read_taps)
    monkeypatch.setattr(M.RealPort, "read", counted_read)
    transfers = []
    bind = M.Master._bind

    def kept_bind(self, groups):
        out = bind(self, groups)
        transfers.extend(out)
        return out

    monkeypatch.setattr(M.Master, "_bind", kept_bind)
    res, m = run_system(ssp, stop=0.05, native=native)
    n = m.n_steps
    assert counts["fixed"] == 1
    if native:
        assert m.native_reason is None
        # plant step, plant -> ctrl, ctrl step; the exchange: plant -> ctrl (the same
        # copy, skipped), ctrl -> plant; the recorder's time and its two reads
        assert m.op_calls() == [("step", n), ("copy", 2 * n), ("step", n), ("copy", 0),
                                ("copy", 2 * n), ("time", 0), ("read", n), ("read", n)]
        assert counts["copies"] == 2 and counts["reads"] == 0     # the initial exchange only
    else:
        assert m.native_reason == "native=False" and m.op_calls() == []
        assert counts["copies"] == 2 + 2 * n
        assert counts["reads"] == 2 * n
    np.testing.assert_array_equal(res["ctrl.lambda_d[1]"], 10.0)
    assert np.all(np.isfinite(res.data))


@pytest.mark.parametrize("variant, options", [
    (None, {"algorithm": "gauss-seidel"}), (None, {"algorithm": "jacobi"}),
    (None, {"extrapolation": "linear"}),
    ("IdealSensing", {}),                                                   # Newton at every point
    ("IdealSensing", {"loops": "delay", "settings": {"ctrl.Kf": "0.5"}}),   # a one-step delay
], ids=["gauss-seidel", "jacobi", "linear extrapolation", "loop solved", "loop delayed"])
def test_c_loop_gives_the_python_loops_numbers_bit_for_bit(ssp, variant, options):
    """The C loop makes the Python loop's FMI calls in the same order on the same
    buffers, and solves algebraic loops by the same Newton iteration operation for
    operation: every recorded value is the same double, and so is the count of
    Newton iterations."""
    res_c, m_c = run_system(ssp, variant, stop=0.5, **options)
    assert m_c.native_reason is None
    res_py, m_py = run_system(ssp, variant, stop=0.5, native=False, **options)
    assert m_py.native_reason == "native=False"
    np.testing.assert_array_equal(res_c.data, res_py.data)
    assert m_c.newton_iterations == m_py.newton_iterations
    held = [calls for kind, calls in m_c.op_calls() if kind == "hold set"]
    # linear extrapolation: both components' inputs set at every step but the first
    assert held == ([m_c.n_steps - 1] * 2 if options.get("extrapolation") == "linear" else [])
    assert (m_c.newton_iterations >= 500) == (variant is not None and "loops" not in options)
    assert np.ptp(res_c["plant.q[1]"]) > 0.1


def test_c_loop_reports_a_failed_step_as_the_python_loop_does(ssp):
    """h = 0.05 s is beyond the stability limit: the plant refuses a step once the
    arm leaves the surface's reach. Both loops stop at the same point, with the
    same message, and keep the same rows."""
    from cosim.observers import Recorder
    from cosim.system import build_master
    from ssp.ssd import open_system

    seen = []
    for native in (True, False):
        with open_system(ssp) as ssd:
            rec = Recorder()
            m = build_master(ssd, step=0.05, stop=5.0, observers=[rec], native=native)
            with pytest.raises(MasterError, match=r"^plant: fmi2DoStep at t = 0\.6 failed "
                                                  r"\(DISCARD\): .*out of reach") as err:
                m.run()
            seen.append((m.k, str(err.value), rec.data[:m.k + 1]))
    (k_c, msg_c, rows_c), (k_py, msg_py, rows_py) = seen
    assert k_c == k_py == 12 and msg_c == msg_py
    np.testing.assert_array_equal(rows_c, rows_py)
    assert np.all(np.isfinite(rows_c))


def test_without_a_c_compiler_the_master_steps_in_python_and_says_why(ssp, monkeypatch):
    from cosim import native_loop
    from nnhfc.native import NativeBuildError

    def no_compiler():
        raise NativeBuildError("no C compiler found (tried 'cc', cc, gcc, clang)")

    monkeypatch.setattr(native_loop, "library", no_compiler)
    res, m = run_system(ssp, stop=0.02)
    assert m.native_reason == "the C loop is not available: no C compiler found (tried 'cc', cc, gcc, clang)"
    assert res.meta["stepping"].startswith("Python (the C loop is not available")
    assert np.all(np.isfinite(res.data)) and len(res.time) == 21
    with pytest.raises(MasterError, match="native=True: the C loop is not available: no C compiler"):
        run_system(ssp, stop=0.02, native=True)


def test_observers_are_called_after_blocks_of_their_stride(ssp):
    """run() steps in blocks of the smallest stride: an observer without one sees
    every point; with only strided ones, the master calls them every 7 steps."""
    class Seen:
        def __init__(self, stride=...):
            if stride is not ...:
                self.stride = stride
            self.points = []

        def started(self, master):
            self.points.append(master.k)

        def stepped(self, master):
            self.points.append(master.k)

        def finished(self, master):
            pass

    every, strided = Seen(), Seen(7)
    run_system(ssp, stop=0.05, observers=[every, strided])
    assert every.points == list(range(51)) == strided.points
    a, b = Seen(7), Seen(None)
    run_system(ssp, stop=0.05, observers=[a, b])
    assert a.points == [0, 7, 14, 21, 28, 35, 42, 49, 50] == b.points


def test_tap_refuses_a_table_of_the_wrong_shape_and_stepping_after_the_run_is_refused(ssp):
    import cosim.observers as obs

    class BadRecorder(obs.Recorder):
        def started(self, master):
            port = obs.RealPort(master.comps["plant"], [0, 1])
            master.tap(port, np.zeros((master.n_steps, 2)))

    # 10 rows for 11 points: a window that no observer moves on (Master.move_taps), refused
    # before the step that would write past it (point 10), not written out of bounds
    with pytest.raises(MasterError, match=r"^advance: the taps' rows end at point 9 \(an observer "
                                          r"must move_taps before the next step\)$"):
        run_system(ssp, stop=0.01, observers=[BadRecorder()])
    _, m = run_system(ssp, stop=0.01)
    m.k = 0                                     # the FMUs are freed: no call reaches them
    with pytest.raises(MasterError, match=r"advance: no FMU is instantiated"):
        m.step()


def test_divergence_is_reported_at_its_first_point_within_a_block():
    """The detector checks blocks of ``every`` points, and when the master reports a
    failed call: either way it names the first point that diverged."""
    from cosim.master import DivergenceError
    from cosim.observers import DivergenceDetector, Recorder

    class FakeMaster:
        k = 0

    def detector():
        rec = Recorder()
        rec.names = ["time", "a.x", "a.y"]
        rec.data = np.zeros((31, 3))
        rec.data[:, 0] = 0.1 * np.arange(31)
        rec.data[17, 2], rec.data[19, 1] = 2e6, np.nan
        d, m = DivergenceDetector(rec, limit=1e6, every=10), FakeMaster()
        d.started(m)
        return d, m

    d, m = detector()
    for k in range(1, 20):
        m.k = k
        d.stepped(m)                                 # checked at k = 10 only
    m.k = 20
    with pytest.raises(DivergenceError, match=r"diverged at t = 1\.7 s: a\.y = 2e\+06 \(\|value\| > 1e\+06\)"):
        d.stepped(m)
    d, m = detector()
    m.k = 19
    with pytest.raises(DivergenceError, match=r"at t = 1\.7 s"):
        d.failing(m)
